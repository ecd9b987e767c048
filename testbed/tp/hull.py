"""Convex hulls of the weighting functions: SN, NN (SNNN), CNO, minimum-volume simplex; vertex systems.

Input is ``U`` (M, r): discretised weighting functions on the delay grid, typically the orthonormal columns of
the parameter-mode HOSVD (``testbed.hosvd``). Every hull returns ``W`` (M, R), dimensionless weights with
``W = U T`` for a square ``T`` (R = r), or ``W = [U, 1 - rowsum(U)] T`` when sum-normalisation had to append a
column (R = r + 1). The rows of ``W`` sum to one and, for the convex hulls, are >= 0: row i is the barycentric
coordinate of grid point i in the simplex spanned by the R vertex systems ``S_r = S^D x_1 pinv(W)``.

Geometry used throughout: after SN, the rows of W0 are points on the affine plane ``sum = 1`` of R^R, i.e.
points ``y_i`` of R^d, d = R - 1. A simplex enclosing them is R half-spaces ``n_k . y >= b_k`` (unit inward
normals n_k); "pushing" a face means ``b_k = min_i n_k . y_i`` so that it touches the data. With
``sum_k alpha_k n_k = 0`` (alpha > 0, which is what makes the half-spaces a bounded simplex) the weights are
``w_k(y) = alpha_k (n_k . y - b_k) / C``, ``C = -sum_k alpha_k b_k``: affine in y, zero on face k, one at the
opposite vertex, summing to one. CNO searches normals (Nelder-Mead, seeded random starts) for column maxima
closest to 1; MVS minimises the simplex volume (log-barrier Newton on the barycentric map, deterministic
starts). Both work in whitened coordinates (they are affine invariant), on the extreme points only.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, QhullError

from testbed.config.schema import finite_array, integer, number
from testbed.errors import ConfigError
from testbed.tp.hosvd import check_tensor

__all__ = [
    "HULL_KINDS",
    "HullProperties",
    "cno",
    "hull",
    "mvs",
    "ones_in_span",
    "properties",
    "sn",
    "snnn",
    "vertices",
]

HULL_KINDS = ("snnn", "cno", "mvs")
_PENALTY = 1e6  # CNO cost of normals whose half-spaces are not a bounded simplex
_MVS_LEVELS = 7  # barrier levels of the MVS Newton method (mu from 1/(K R) down by 50^6)


# --------------------------------------------------------------------------------------------------- checks


def _matrix(U, name: str = "U") -> np.ndarray:
    return finite_array(name, U, ndim=2)


def _weights_input(U) -> np.ndarray:
    u = _matrix(U)
    s = np.linalg.svd(u, compute_uv=False)
    k = int(np.count_nonzero(s > max(u.shape) * np.finfo(float).eps * s[0]))
    if k < u.shape[1]:
        raise ConfigError(f"shape {u.shape} has linearly dependent columns (rank {k}); pass independent columns",
                          key="U")
    return u


def _nonneg(value, name: str) -> float:
    return number(name, value, lo=0.0)


def _count(value, name: str, low: int) -> int:
    return integer(name, value, lo=low)


# ------------------------------------------------------------------------------------------------------- SN


def _sum_map(c: np.ndarray) -> np.ndarray:
    """Square T with T 1 = c: a scaled rotation taking the direction of 1 to that of +-c (well conditioned,
    and the identity when c = 1, so weights that already sum to one are left unchanged)."""
    r = c.size
    a = np.full(r, 1.0 / np.sqrt(r))
    norm = float(np.linalg.norm(c))
    b = c / norm
    sign = 1.0
    if a @ b < 0:  # rotate onto -c instead (angle <= 90 degrees) and flip: still T 1 = c
        b, sign = -b, -1.0
    K = np.outer(b, a) - np.outer(a, b)
    rot = np.eye(r) + K + K @ K / (1.0 + a @ b)
    return sign * norm / np.sqrt(r) * rot


def _span_fit(U, tol, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """U checked, and c with U c = 1 if the constant lies in span(U) (RMS residual <= tol), else None."""
    u = _weights_input(U)
    tol = _nonneg(tol, name)
    ones = np.ones(u.shape[0])
    c = np.linalg.lstsq(u, ones, rcond=None)[0]
    inside = np.linalg.norm(u @ c - ones) <= tol * np.sqrt(u.shape[0])
    return u, (c if inside else None)


def _sn(U, tol, name: str = "sn_tol") -> tuple[np.ndarray, bool]:
    u, c = _span_fit(U, tol, name)
    if c is not None:
        # rows sum to 1 up to the residual of the fit (<= tol RMS); divide it out so that they sum to 1 exactly
        W0 = u @ _sum_map(c)
        return W0 / W0.sum(axis=1, keepdims=True), False
    return np.column_stack([u, 1.0 - u.sum(axis=1)]), True


def ones_in_span(U, tol: float = 1e-10) -> bool:
    """True if the constant 1 lies in span(U): least-squares residual <= tol * sqrt(M) (RMS residual <= tol).

    This is the test ``sn`` uses: True means SN keeps r columns, False means it appends one.
    """
    return _span_fit(U, tol, "tol")[1] is not None


def sn(U, tol: float = 1e-10) -> np.ndarray:
    """Sum-normalise U (M, r): rows of the result sum to one.

    If ``ones_in_span(U, tol)``: W = U T with T (r, r) a scaled rotation such that T 1 = c, U c = 1 (r
    columns), each row then divided by its sum, which differs from 1 by the residual of that fit (at most tol
    RMS): the rows sum to one exactly and W = U T up to that residual. Otherwise the column
    ``1 - rowsum(U)`` is appended (r + 1 columns, rows sum to one exactly). Which happened is visible in the
    column count and is what ``ones_in_span(U, tol)`` returns.
    """
    return _sn(U, tol, "tol")[0]


# ------------------------------------------------------------------------------------------------------- NN


def _nn(W0: np.ndarray) -> np.ndarray:
    n = W0.shape[1]
    umin = min(float(W0.min()), 0.0)
    umax = max(float(W0.max()), 2.0 / n)
    c1 = 1.0 / (1.0 - n * umin)
    c2 = 1.0 / (1.0 - n * umax)
    c = c2 if c1 < -c2 else c1
    d = (1.0 - c) / n
    return d * np.ones((n, n)) + c * np.eye(n)


def snnn(U, *, sn_tol: float = 1e-10) -> np.ndarray:
    """TPtool's SNNN: SN (see ``sn``), then NN: W = W0 (d 1 1^T + c I) with the TPtool constants
    (n columns, umin = min(min W0, 0), umax = max(max W0, 2/n), c1 = 1/(1 - n umin), c2 = 1/(1 - n umax),
    c = c2 if c1 < -c2 else c1, d = (1 - c)/n), i.e. W = c W0 + (1 - c)/n: an affine map of the entries that
    keeps row sums and sends umin (c = c1 > 0) or umax (c = c2 < 0) to 0, so W >= 0 always (up to rounding):
    every entry lies in [umin, umax]."""
    W0, _ = _sn(U, sn_tol)
    return W0 @ _nn(W0)


# ------------------------------------------------------------------------------------------ simplex geometry


@dataclass(frozen=True)
class _Frame:
    """Whitened affine coordinates of the rows of W0 (M, R): y = (w0 - m) @ G, identity covariance.

    CNO and MVS are affine invariant, so whitening changes no result, only the conditioning of the search
    (a point cloud that is flat in one direction makes face normals hypersensitive)."""

    W0: np.ndarray
    m: np.ndarray  # (R,) centroid of the rows
    G: np.ndarray  # (R, d)
    Ginv: np.ndarray  # (d, R): w0 - m = y @ Ginv for rows with sum 1
    Yall: np.ndarray  # (M, d)
    Y: np.ndarray  # (K, d): the points that can touch a face (convex-hull vertices for d <= 3)


def _extreme(Y: np.ndarray) -> np.ndarray:
    """Indices of the points that can touch a face: the convex-hull vertices for d <= 3; all points above
    (qhull's cost grows steeply with dimension: seconds for 137 points in 6-D, while extra points cost the
    searches little)."""
    K, d = Y.shape
    if d == 1:
        return np.unique([np.argmin(Y[:, 0]), np.argmax(Y[:, 0])])
    if K <= d + 1 or d > 3:
        return np.arange(K)
    try:
        return np.sort(ConvexHull(Y).vertices)
    except QhullError:  # degenerate point set: fall back to all points (correct, only slower)
        return np.arange(K)


def _frame(W0: np.ndarray) -> _Frame:
    M, R = W0.shape
    Q, _ = np.linalg.qr(np.column_stack([np.ones(R), np.eye(R)[:, : R - 1]]))
    B = Q[:, 1:]  # orthonormal basis of the plane directions (1-perp)
    m = W0.mean(axis=0)
    _, s, Vt = np.linalg.svd((W0 - m) @ B, full_matrices=False)
    s = s / np.sqrt(M)
    G = B @ Vt.T / s
    Ginv = (Vt.T * s).T @ B.T
    Yall = (W0 - m) @ G
    return _Frame(W0=W0, m=m, G=G, Ginv=Ginv, Yall=Yall, Y=Yall[_extreme(Yall)])


def _alpha(N: np.ndarray) -> np.ndarray | None:
    """alpha > 0 with sum_k alpha_k n_k = 0, alpha_R = 1 (signed minors of the normals N (R, d), R = d + 1);
    None if the half-spaces are not a bounded simplex."""
    d = N.shape[1]
    if d == 2:  # the hot path of CNO for three vertices, in scalars
        (a, b), (e, f), (g, h) = N.tolist()
        det = a * f - e * b
        if det == 0.0:
            return None
        alpha = np.array([(e * h - g * f) / det, (g * b - a * h) / det, 1.0])
    else:
        rows, signs = _minors(d)
        minors = np.linalg.det(N[rows])
        if minors[-1] == 0.0:
            return None
        alpha = signs * minors / minors[-1]
    return alpha if alpha.min() > 1e-12 else None


@functools.cache
def _minors(d: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the d + 1 leave-one-out minors of a (d + 1, d) matrix, and their cofactor signs."""
    rows = np.array([[j for j in range(d + 1) if j != k] for k in range(d + 1)])
    return rows, (-1.0) ** (d - np.arange(d + 1))


def _pushed(N: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Faces with unit inward normals N (R, d) pushed to touch Y: weights w = Y A^T + c, or None if the
    half-spaces do not form a bounded simplex around Y."""
    alpha = _alpha(N)
    if alpha is None:
        return None
    b = (Y @ N.T).min(axis=0)
    C = -float(alpha @ b)
    if not C > 0:
        return None
    return (alpha / C)[:, None] * N, -(alpha / C) * b


def _unit_rows(A: np.ndarray) -> np.ndarray:
    return A / np.linalg.norm(A, axis=1, keepdims=True)


def _T(fr: _Frame, A: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Square T with W0 T = the affine weights w = A y + c of the whitened coordinates (uses rowsum(W0) = 1)."""
    GA = fr.G @ A.T
    return GA + np.outer(np.ones(fr.W0.shape[1]), c - fr.m @ GA)


def _normals_of(fr: _Frame, T: np.ndarray) -> np.ndarray:
    """Inward face normals, in the frame's coordinates, of the hull W = W0 T."""
    return _unit_rows(T.T @ fr.Ginv.T)


def _finish(fr: _Frame, N: np.ndarray) -> np.ndarray:
    """W of the simplex with normals N pushed against every point, columns ordered by where they peak."""
    ac = _pushed(N, fr.Yall)
    if ac is None:  # the searches only return normals already checked to form a simplex
        raise RuntimeError("hull: internal error, final normals do not form a simplex")
    W = fr.W0 @ _T(fr, *ac)
    peak = np.argmax(W, axis=0)
    order = sorted(range(W.shape[1]), key=lambda k: (peak[k], -W[:, k].sum()))
    return W[:, order]


def _two_vertex(W0: np.ndarray) -> np.ndarray:
    """Closed form for R = 2: the two extreme rows are the vertices, so both weights reach exactly 1."""
    hi, lo = int(np.argmax(W0[:, 0])), int(np.argmin(W0[:, 0]))
    W = W0 @ np.linalg.inv(W0[[hi, lo]])
    return W if hi <= lo else W[:, ::-1]


def _vca_normals(Y: np.ndarray) -> np.ndarray | None:
    """Normals of the simplex of d + 1 greedily chosen extreme points (VCA-like; pushed out afterwards)."""
    d = Y.shape[1]
    chosen = [int(np.argmax(np.linalg.norm(Y - Y.mean(axis=0), axis=1)))]
    for _ in range(d):
        D = Y[chosen] - Y[chosen[0]]
        rel = Y - Y[chosen[0]]
        if len(chosen) > 1:
            Qd, _ = np.linalg.qr(D[1:].T)
            rel = rel - (rel @ Qd) @ Qd.T
        chosen.append(int(np.argmax(np.linalg.norm(rel, axis=1))))
    Z = np.column_stack([Y[chosen], np.ones(d + 1)])
    try:
        Zi = np.linalg.inv(Z)
    except np.linalg.LinAlgError:
        return None
    return _unit_rows(Zi[:d].T)


def _prepare(U, sn_tol) -> tuple[np.ndarray, _Frame | None]:
    W0, _ = _sn(U, sn_tol)
    if W0.shape[1] <= 2:
        return W0, None
    return W0, _frame(W0)


# ------------------------------------------------------------------------------------------------------ MVS


def _mvs_newton(N0: np.ndarray, Y: np.ndarray, levels: int, inner: int = 30) -> np.ndarray | None:
    """Log-barrier Newton for  max log|det L|  s.t.  L z_i > 0,  1^T L = e_R^T  (z_i = [y_i; 1]).

    L (R, R) is the barycentric map w = L z of a simplex (its volume is proportional to 1/|det L|), started
    strictly inside from the simplex N0 pushed to the data and inflated by 5 %. The barrier weight mu starts
    at 1/(K R) and drops 50-fold per level. Newton directions live in the null space of the equality
    (columns of the step sum to zero); where the exact Hessian is indefinite (log|det| is not concave on
    general matrices) the PSD surrogate ||L^-1 E||^2 replaces the objective's curvature. All products are
    at most (R^2, R^2) or (R, K): small enough for OpenBLAS to stay single-threaded (SLSQP's internal
    products are not, and ran 10-30x slower on a loaded 2-core machine).
    """
    ac = _pushed(N0, Y)
    if ac is None:
        return None
    K, d = Y.shape
    R = d + 1
    eR = np.eye(R)[-1]
    L = (np.column_stack(ac) + (0.05 / R) * np.outer(np.ones(R), eR)) / 1.05
    Z = np.vstack([Y.T, np.ones(K)])
    Q, _ = np.linalg.qr(np.column_stack([np.ones(R), np.eye(R)[:, :d]]))
    P = np.kron(Q[:, 1:], np.eye(R))  # vec(E) = P vec(F): every column of E sums to zero

    def phi(L: np.ndarray, mu: float) -> float:
        S = L @ Z
        sign, logdet = np.linalg.slogdet(L)
        if S.min() <= 0 or sign == 0:
            return np.inf
        return -logdet - mu * float(np.log(S).sum())

    mu = 1.0 / (K * R)
    for _ in range(levels):
        for _ in range(inner):
            S = L @ Z
            Li = np.linalg.inv(L)
            g = P.T @ (-Li.T - mu * (1.0 / S) @ Z.T).ravel()
            Hbar = np.zeros((R * R, R * R))
            for k in range(R):
                Hbar[k * R : (k + 1) * R, k * R : (k + 1) * R] = mu * (Z / S[k] ** 2) @ Z.T
            Hred = P.T @ (np.einsum("jk,li->ijkl", Li, Li).reshape(R * R, R * R) + Hbar) @ P
            try:
                np.linalg.cholesky(Hred)
            except np.linalg.LinAlgError:
                Hred = P.T @ (np.kron(Li.T @ Li, np.eye(R)) + Hbar) @ P
            step = -np.linalg.solve(Hred, g)
            decrement = -float(g @ step)
            if not decrement > 1e-12:
                break
            D = (P @ step).reshape(R, R)
            f0, t = phi(L, mu), 1.0
            while not phi(L + t * D, mu) <= f0 - 0.25 * t * decrement:  # Armijo, staying strictly inside
                t *= 0.5
                if t < 1e-10:
                    break
            else:
                L = L + t * D
                continue
            break  # no acceptable step: this barrier level is as good as it gets
        mu *= 0.02
    if not np.all(np.isfinite(L)):
        return None
    return _unit_rows(L[:, :d])


def mvs(U, *, levels: int = _MVS_LEVELS, sn_tol: float = 1e-10) -> np.ndarray:
    """Minimum-volume enclosing simplex of the rows of SN(U) (MVES/MVSA style, as Kuti, Galambos and Baranyi
    apply to TP models): weights W (M, R) >= 0, rows summing to one, no randomness.

    Barycentric map w = L [y; 1] in whitened affine coordinates y: maximise log|det L| (volume ~ 1/|det L|)
    subject to w >= 0 at the extreme points and 1^T L = e_R^T, by a log-barrier Newton method (``levels``
    barrier levels, see ``_mvs_newton``) from two deterministic enclosing starts: the SNNN hull and a VCA-like
    simplex of extreme points, faces pushed to the data. The smaller result, starts included, has its faces
    pushed against every point (tight, and exactly enclosing). R = 2: the two extreme rows (same as CNO).
    """
    levels = _count(levels, "levels", 1)
    W0, fr = _prepare(U, sn_tol)
    if W0.shape[1] == 1:
        return W0
    if fr is None:
        return _two_vertex(W0)
    return _finish(fr, _mvs_normals(fr, W0, levels))


def _mvs_normals(fr: _Frame, W0: np.ndarray, levels: int) -> np.ndarray:
    d = W0.shape[1] - 1
    best_N, best_vol = None, np.inf
    for N0 in (_normals_of(fr, _nn(W0)), _vca_normals(fr.Y)):
        if N0 is None:
            continue
        for N in (N0, _mvs_newton(N0, fr.Y, levels)):
            if N is not None and (ac := _pushed(N, fr.Y)) is not None:
                vol = 1.0 / abs(np.linalg.det(ac[0][:d]))
                if vol < best_vol:
                    best_N, best_vol = N, vol
    if best_N is None:  # cannot happen: the pushed SNNN start is always a valid simplex
        raise RuntimeError("hull: internal error, no enclosing simplex found for the MVS hull")
    return best_N


# ------------------------------------------------------------------------------------------------------ CNO


def _chart(N0: np.ndarray) -> np.ndarray:
    """Block-diagonal (R d, R (d-1)) orthonormal tangent bases at the unit normals N0: normals near N0 are
    normalise(N0 + (T t).reshape(R, d)), a chart without the poles of angle coordinates."""
    R, d = N0.shape
    T = np.zeros((R * d, R * (d - 1)))
    for k in range(R):
        Q, _ = np.linalg.qr(np.column_stack([N0[k], np.eye(d)]))
        T[k * d : (k + 1) * d, k * (d - 1) : (k + 1) * (d - 1)] = Q[:, 1:d]
    return T


def _chart_normals(t: np.ndarray, N0: np.ndarray, T: np.ndarray) -> np.ndarray:
    N = N0 + (T @ t).reshape(N0.shape)
    return N / np.sqrt((N * N).sum(axis=1))[:, None]


def _cno_cost(t: np.ndarray, N0: np.ndarray, T: np.ndarray, Yt: np.ndarray) -> float:
    """-sum_k log max_i w_ik of the simplex with normals at chart point t, faces pushed to the points Yt (d, K).

    Same weights as ``_pushed`` without forming them: max_i w_ik = alpha_k (max - min)_i(n_k . y_i) / C."""
    N = _chart_normals(t, N0, T)
    alpha = _alpha(N)
    if alpha is None:
        return _PENALTY
    P = N @ Yt
    lo = P.min(axis=1)
    C = -float(alpha @ lo)
    top = alpha * (P.max(axis=1) - lo)
    if not C > 0 or top.min() <= 0.0:
        return _PENALTY
    return N0.shape[0] * np.log(C) - float(np.log(top).sum())


def _nelder_mead(N0: np.ndarray, Yt: np.ndarray, step: float, max_iter: int) -> tuple[np.ndarray, float]:
    """Nelder-Mead on the chart at N0 (initial simplex of edge ``step`` radians): best normals and cost."""
    T = _chart(N0)
    p = T.shape[1]
    x0 = np.zeros(p)
    res = minimize(
        _cno_cost,
        x0,
        args=(N0, T, Yt),
        method="Nelder-Mead",
        options={
            "initial_simplex": np.vstack([x0, x0 + step * np.eye(p)]),
            "maxiter": max_iter,
            "xatol": 1e-9,
            "fatol": 1e-12,
        },
    )
    return _chart_normals(res.x, N0, T), float(res.fun)


def cno(
    U, *, seed: int, starts: int = 4, max_iter: int = 300, polish: int = 3, sn_tol: float = 1e-10
) -> np.ndarray:
    """Close-to-normal hull: weights W (M, R) >= 0, rows summing to one, column maxima as close to 1 as found.

    Searches the R face normals of enclosing simplices whose faces are pushed to touch the data (so every
    weighting function has minimum 0), minimising ``-sum_k log max_i W_ik`` (0 = normal) by Nelder-Mead
    (``max_iter`` iterations per run) in whitened affine coordinates. Starts: the MVS hull, the SNNN hull and
    ``starts - 2`` random perturbations (N(0, 0.1^2) per normal component) of the MVS normals drawn from
    ``np.random.default_rng(seed)``; then up to ``polish`` restarts from the best point, while they improve.
    The cost never exceeds that of ``mvs(U)``. Deterministic for a given seed. R = 2: closed form (the two
    extreme rows are the vertices, exactly normal).
    """
    seed = _count(seed, "seed", 0)
    starts = _count(starts, "starts", 1)
    max_iter = _count(max_iter, "max_iter", 1)
    polish = _count(polish, "polish", 0)
    W0, fr = _prepare(U, sn_tol)
    R = W0.shape[1]
    if R == 1:
        return W0
    if fr is None:
        return _two_vertex(W0)
    Yt = np.ascontiguousarray(fr.Y.T)
    N_mvs = _mvs_normals(fr, W0, _MVS_LEVELS)
    rng = np.random.default_rng(seed)
    x0s = [N_mvs, _normals_of(fr, _nn(W0))][:starts]
    while len(x0s) < starts:
        x0s.append(_unit_rows(N_mvs + 0.1 * rng.standard_normal(N_mvs.shape)))
    best_N, best_f = N_mvs, _cno_cost(np.zeros(R * (R - 2)), N_mvs, _chart(N_mvs), Yt)
    for N0 in x0s:
        if _alpha(N0) is None:  # a perturbation that is no simplex: nothing to search from
            continue
        N, f = _nelder_mead(N0, Yt, 0.2, max_iter)
        if f < best_f:
            best_N, best_f = N, f
    for _ in range(polish):
        N, f = _nelder_mead(best_N, Yt, 0.05, max_iter)
        improved = f < best_f - 1e-9
        if f < best_f:
            best_N, best_f = N, f
        if not improved:
            break
    return _finish(fr, best_N)


# ------------------------------------------------------------------------------------ properties, vertices


@dataclass(frozen=True)
class HullProperties:
    """Checks of a hull W (M, R), all dimensionless.

    min_weight: min over the grid of all weights (>= 0 up to rounding for a convex hull).
    max_row_sum_error: max_i |sum_r W_ir - 1|.
    column_max: (R,) maximum of each weighting function over the grid; 1 = normal.
    """

    min_weight: float
    max_row_sum_error: float
    column_max: np.ndarray


def properties(W) -> HullProperties:
    """Hull properties of the weights W (M, R)."""
    w = _matrix(W, "W")
    top = w.max(axis=0)
    top.setflags(write=False)
    return HullProperties(
        min_weight=float(w.min()),
        max_row_sum_error=float(np.abs(w.sum(axis=1) - 1.0).max()),
        column_max=top,
    )


def vertices(SD, W) -> np.ndarray:
    """Vertex systems (R, n, n+1) ``S_r = S^D x_1 pinv(W)`` (least squares), same units as SD.

    Consistent with the weights: ``sum_r W_ir S_r`` reproduces ``S^D_i`` up to the part of SD outside span(W)
    (the truncation error of the HOSVD when W comes from a truncated U).
    """
    a = check_tensor(SD)
    w = _matrix(W, "W")
    if w.shape[0] != a.shape[0]:
        raise ConfigError(f"{w.shape[0]} rows but SD has {a.shape[0]} grid points", key="W")
    S = np.linalg.lstsq(w, a.reshape(a.shape[0], -1), rcond=None)[0]
    return S.reshape((w.shape[1],) + a.shape[1:])


def hull(U, kind: str, *, seed: int = 0, sn_tol: float = 1e-10) -> np.ndarray:
    """Weights of the hull ``kind`` ("snnn" | "cno" | "mvs"); ``seed`` is used by "cno" only."""
    if kind == "snnn":
        return snnn(U, sn_tol=sn_tol)
    if kind == "cno":
        return cno(U, seed=seed, sn_tol=sn_tol)
    if kind == "mvs":
        return mvs(U, sn_tol=sn_tol)
    raise ConfigError(f"unknown hull, expected one of {', '.join(HULL_KINDS)}", key="kind", value=kind)
