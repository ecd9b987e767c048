"""Lyapunov-Krasovskii LMIs for a polytopic linear system with an interval time-varying delay and no bound on the
delay's rate (the fast-varying case): the theorem the network certificate implements (docs/control.md, "A
certificate that covers the network"), on plain matrices.

System: z'(t) = A0(t) z(t) + A1(t) z(t - tau(t)), (A0, A1)(t) in conv{(A0_i, A1_i)} (any measurable switching
between the vertices), tau(t) in [h1, h2] measurable (jumps allowed, no rate bound). Functional, with decay rate
alpha >= 0 (V' + 2 alpha V <= 0 along solutions):

    V = zeta' P zeta + int_{t-h1}^t e^{2a(s-t)} z'S1 z + int_{t-h2}^{t-h1} e^{2a(s-t)} z'S2 z
        + h1 int_{-h1}^0 int_{t+th}^t e^{2a(s-t)} z''R1 z' + (h2-h1) int_{-h2}^{-h1} int_{t+th}^t e^{2a(s-t)} z''R2 z'

zeta = z (``"jensen"``) or zeta = [z; int_{t-h1}^t z; int_{t-h2}^{t-h1} z] (``"wirtinger"``: the integrals over
the fixed windows, whose derivatives z - z(t-h1), z(t-h1) - z(t-h2) need no tau'). No term of V integrates over
a window that ends at t - tau(t), so no (1 - tau') appears: the theorem holds for every delay signal in
[h1, h2]. The integral terms are bounded by Jensen's inequality (Gu 2000) or the Wirtinger-based inequality
(Seuret and Gouaisbaut, Automatica 49(9), 2013, Lemma 3), the two pieces [t-h2, t-tau] and [t-tau, t-h1] joined
by the reciprocally convex combination (Park, Ko and Jeong, Automatica 47(1), 2011, Theorem 1). The result is an
LMI Phi(tau) that is convex in tau (affine but for 2 alpha zeta'P zeta, convex), so Phi(h1) < 0 and Phi(h2) < 0
at every vertex cover the whole interval and the whole polytope (Phi is affine in A0, A1 apart from the term
z''(h1^2 R1 + (h2-h1)^2 R2) z', which is matrix-convex in them).

Solved with cvxpy (clarabel) in scaled time (t / h2) and balanced state coordinates, then checked again with numpy
eigenvalues (``LKResult.residual`` < 0), independently of the solver's own report.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

SOLVER = "CLARABEL"
INEQUALITIES = ("jensen", "wirtinger")
#: the slack t of Phi_i <= -t I (all variables normalised to total trace 1) the solver must reach to call it
#: feasible; the numpy re-check decides in the end
SLACK_TOL = 1e-9
#: positivity margins imposed in the SDP, relative to the trace normalisation: the re-check by eigenvalues then
#: sees strictly positive matrices instead of solver-tolerance zeros
POSITIVITY = 1e-9


@dataclass(frozen=True)
class LKResult:
    """Outcome of the LMIs at one (h1, h2, alpha): ``feasible`` (solver slack > SLACK_TOL and the re-check holds),
    the slack, the numpy re-check (largest eigenvalue of the negativity blocks relative to the scale of the
    solution, and the smallest of the positivity blocks; residual < 0 means every LMI holds), solver status."""

    feasible: bool
    slack: float
    residual: float
    status: str
    h1: float
    h2: float
    alpha: float
    inequality: str


def _balance(A: np.ndarray) -> np.ndarray:
    """Diagonal state scaling d (z = D zh) that balances the sizes of the off-diagonal couplings of the stacked
    vertex matrices A (N, n, n) (geometric mean of |a_ij| and |a_ji|, as ``lmi._scaling``)."""
    n = A.shape[-1]
    mag = np.abs(A).max(axis=0)
    d = np.ones(n)
    for i in range(1, n):
        up, down = mag[i - 1, i], mag[i, i - 1]
        if up > 0 and down > 0:
            d[i] = d[i - 1] * math.sqrt(down / up)
    return d


class _Blocks:
    """Selector matrices of the extended vector xi = [z, z(t-h1), z(t-tau), z(t-h2), nu0, nu_a, nu_b], with
    aliasing for the degenerate intervals: h1 = 0 makes z(t-h1) = z (no nu0), h2 = h1 makes z(t-tau) = z(t-h2) =
    z(t-h1) (no nu_a, nu_b)."""

    def __init__(self, n: int, h1: float, h12: float, wirtinger: bool) -> None:
        names = ["x"]
        alias = {}
        if h1 > 0:
            names.append("x1")
        else:
            alias["x1"] = "x"
        if h12 > 0:
            names += ["xt", "x2"]
        else:
            alias["xt"] = alias["x2"] = "x1" if h1 > 0 else "x"
        if wirtinger and h1 > 0:
            names.append("nu0")
        if wirtinger and h12 > 0:
            names += ["nua", "nub"]
        self.n, self.names, self.alias = n, names, alias
        self.size = n * len(names)

    def __call__(self, name: str) -> np.ndarray:
        name = self.alias.get(name, name)
        e = np.zeros((self.n, self.size))
        if name in self.names:
            i = self.names.index(name)
            e[:, i * self.n:(i + 1) * self.n] = np.eye(self.n)
        return e


def _terms(blocks: _Blocks, A0: np.ndarray, A1: np.ndarray, h1: float, h2: float, tau: float, alpha: float,
           wirtinger: bool):
    """The terms of Phi(tau) at one vertex (module docstring), as items (L (r, size), name, R (r, size), both):
    each stands for L' V R symmetrised, V the decision matrix ``name``, counted twice (He(.)) when ``both``."""
    e = blocks
    h12 = h2 - h1
    ex, e1, et, e2 = e("x"), e("x1"), e("xt"), e("x2")
    ed = A0 @ ex + A1 @ et  # z'(t)
    if wirtinger:
        zeta = [ex]
        zdot = [ed]
        if h1 > 0:
            zeta.append(h1 * e("nu0"))
            zdot.append(ex - e1)
        if h12 > 0:
            zeta.append((tau - h1) * e("nua") + (h2 - tau) * e("nub"))
            zdot.append(e1 - e2)
        zeta_m, zdot_m = np.vstack(zeta), np.vstack(zdot)
    else:
        zeta_m, zdot_m = ex, ed
    k1, k2 = math.exp(-2 * alpha * h1), math.exp(-2 * alpha * h2)
    items = [(zeta_m, "P", zdot_m, True), (zeta_m, "P", 2 * alpha * zeta_m, False)]
    if h1 > 0:
        items += [(ex, "S1", ex, False), (e1, "S1", -k1 * e1, False)]
        items += [(h1 * ed, "R1", h1 * ed, False)]
        if wirtinger:
            om0 = np.vstack([ex - e1, ex + e1 - 2 * e("nu0")])
            items.append((om0, "R1w", -k1 * om0, False))
        else:
            items.append((ex - e1, "R1", -k1 * (ex - e1), False))
    if h12 > 0:
        items += [(e1, "S2", k1 * e1, False), (e2, "S2", -k2 * e2, False)]
        items += [(h12 * ed, "R2", h12 * ed, False)]
        if wirtinger:
            om = np.vstack([e1 - et, e1 + et - 2 * e("nua"), et - e2, et + e2 - 2 * e("nub")])
        else:
            om = np.vstack([e1 - et, et - e2])
        items.append((om, "RC", -k2 * om, False))
    return items


def _assemble(items, var) -> Any:
    """Phi = sum L' V R (+ its transpose for the marked items, and symmetrised) from ``var(name)``."""
    total = 0
    for left, name, right, both in items:
        term = left.T @ var(name) @ right
        total = total + (term + term.T if both else (term + term.T) / 2)
    return total


class _Unknowns:
    """The decision matrices as linear maps of one vector y: P (nz, nz) and S1, S2, R1, R2 (n, n) symmetric, X
    (kr n, kr n) full, and the derived R1w = diag(R1, 3 R1), RC = [[R2t, X], [X', R2t]] (R2t = diag(R2, 3 R2)
    for Wirtinger, R2 for Jensen). ``value(name, y)`` gives a matrix; ``basis(name)`` its (size^2, len(y)) map."""

    def __init__(self, n: int, nz: int, wirtinger: bool) -> None:
        self.n, self.nz, self.kr = n, nz, 2 if wirtinger else 1
        self.shapes = {"P": (nz, True), "S1": (n, True), "S2": (n, True), "R1": (n, True), "R2": (n, True),
                       "X": (self.kr * n, False)}
        self.offset, k = {}, 0
        for name, (m, sym) in self.shapes.items():
            self.offset[name] = k
            k += m * (m + 1) // 2 if sym else m * m
        self.size = k

    def value(self, name: str, y: np.ndarray) -> np.ndarray:
        kr = self.kr
        if name == "R1w":
            r = self.value("R1", y)
            return np.kron(np.diag([1.0, 3.0]), r) if kr == 2 else r
        if name in ("R2t", "RC"):
            r = self.value("R2", y)
            r2t = np.kron(np.diag([1.0, 3.0]), r) if kr == 2 else r
            if name == "R2t":
                return r2t
            x = self.value("X", y)
            return np.block([[r2t, x], [x.T, r2t]])
        m, sym = self.shapes[name]
        k0 = self.offset[name]
        if sym:
            out = np.zeros((m, m))
            iu = np.triu_indices(m)
            out[iu] = y[k0:k0 + m * (m + 1) // 2]
            return out + np.triu(out, 1).T
        return np.asarray(y[k0:k0 + m * m], float).reshape(m, m)

    def linear_map(self, f) -> np.ndarray:
        """The (r, c) matrix function f(value) of the unknowns, linear in them, as an (r c, size) matrix."""
        return np.stack([np.asarray(f(b.__getitem__), float).ravel() for b in _basis(self.n, self.nz, self.kr)],
                        axis=1)


@functools.lru_cache(maxsize=16)
def _basis(n: int, nz: int, kr: int) -> list[dict[str, np.ndarray]]:
    """Every decision matrix at each unit vector of the unknowns (the columns of ``_Unknowns.linear_map``)."""
    u = _Unknowns(n, nz, kr == 2)
    eye = np.eye(u.size)
    names = ("P", "S1", "S2", "R1", "R2", "X", "R1w", "RC")
    return [{name: u.value(name, eye[k]) for name in names} for k in range(u.size)]


@functools.lru_cache(maxsize=16)
def _basis_stacks(n: int, nz: int, kr: int) -> dict[str, np.ndarray]:
    """Each decision matrix at every unit vector of the unknowns, stacked: name -> (size, m, m)."""
    cols = _basis(n, nz, kr)
    return {name: np.stack([c[name] for c in cols]) for name in cols[0]}


def _items_map(items, stacks: dict[str, np.ndarray]) -> np.ndarray:
    """The linear map y -> vec(Phi) of ``_assemble(items, .)`` as an (size^2, len(y)) matrix, vectorised over
    the unknowns (the same sum of L' V R terms, symmetrised)."""
    total: np.ndarray | None = None
    for left, name, right, both in items:
        term = np.einsum("ai,kij,jb->kab", left.T, stacks[name], right, optimize=True)
        part = (term + term.transpose(0, 2, 1)) * (1.0 if both else 0.5)
        total = part if total is None else total + part
    assert total is not None
    k = total.shape[0]
    return total.reshape(k, -1).T


def lk_certificate(A0: np.ndarray, A1: np.ndarray, h1: float, h2: float, alpha: float = 0.0, *,
                   inequality: str = "wirtinger") -> LKResult:
    """Solve the LMIs of the module docstring for the vertices A0 (N, n, n), A1 (N, n, n) (or (n, n), shared),
    delay interval [h1, h2] (s, 0 <= h1 <= h2, h2 > 0) and decay rate alpha (1/s, >= 0).

    Every LMI is a linear map of one vector of unknowns (built numerically, column by column), which keeps
    cvxpy's compilation to one product per LMI; the solution is then re-checked by assembling each LMI again
    from the solved matrices and taking numpy eigenvalues."""
    import cvxpy as cp

    if inequality not in INEQUALITIES:
        raise ValueError(f"inequality {inequality!r}: one of {', '.join(INEQUALITIES)}")
    if not (0.0 <= h1 <= h2 and h2 > 0 and alpha >= 0):
        raise ValueError(f"interval [{h1}, {h2}] s, alpha = {alpha}: need 0 <= h1 <= h2, h2 > 0, alpha >= 0")
    A0 = np.asarray(A0, float)
    A0 = A0[None] if A0.ndim == 2 else A0
    A1 = np.asarray(A1, float)
    A1 = np.broadcast_to(A1[None] if A1.ndim == 2 else A1, A0.shape)
    n = A0.shape[-1]
    wirtinger = inequality == "wirtinger"
    # scaled time t / h2 and balanced coordinates z = D zh: delays <= 1, entries of comparable size
    T = float(h2)
    d = _balance(np.concatenate([A0, A1]))
    A0s = T * (A0 * d[None, None, :]) / d[None, :, None]
    A1s = T * (A1 * d[None, None, :]) / d[None, :, None]
    g1, g2, a = h1 / T, h2 / T, alpha * T
    g12 = g2 - g1
    blocks = _Blocks(n, g1, g12, wirtinger)
    nz = n * (1 + (g1 > 0) + (g12 > 0)) if wirtinger else n
    unknowns = _Unknowns(n, nz, wirtinger)
    cases = [(i, tau) for i in range(len(A0s)) for tau in sorted({g1, g2})]
    items = [_terms(blocks, A0s[i], A1s[i], g1, g2, tau, a, wirtinger) for i, tau in cases]
    used = {"P"} | {name for its in items for _, name, _, _ in its}
    positive = ["P"] + [name for name in ("S1", "S2") if name in used]
    positive += ["R1"] if "R1" in used or "R1w" in used else []
    positive += ["R2", "RC"] if "RC" in used else []

    y = cp.Variable(unknowns.size)
    t = cp.Variable()

    def square(f, m):
        M = cp.reshape(unknowns.linear_map(f) @ y, (m, m), order="C")
        return (M + M.T) / 2

    stacks = _basis_stacks(n, nz, unknowns.kr)
    cons = []
    for its in items:
        M = cp.reshape(_items_map(its, stacks) @ y, (blocks.size, blocks.size), order="C")
        cons.append((M + M.T) / 2 << -t * np.eye(blocks.size))
    norm = 0
    for name in positive:
        m = unknowns.value(name, np.zeros(unknowns.size)).shape[0]
        M = square(lambda v, name=name: v(name), m)
        cons.append(M >> POSITIVITY * np.eye(m))
        if name != "RC":
            norm = norm + cp.trace(M)
    cons += [norm == 1, t <= 1]
    prob = cp.Problem(cp.Maximize(t), cons)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=SOLVER, ignore_dpp=True)
    except cp.error.SolverError as exc:
        return LKResult(False, float("nan"), float("inf"), f"solver failed ({exc})", h1, h2, alpha, inequality)
    if prob.status not in ("optimal", "optimal_inaccurate") or t.value is None:
        return LKResult(False, float("nan"), float("inf"), prob.status, h1, h2, alpha, inequality)
    # the re-check with numpy: every LMI assembled again from the solved matrices, eigenvalues taken
    yv = np.asarray(y.value, float)
    values = {name: unknowns.value(name, yv) for name in ("P", "S1", "S2", "R1", "R2", "R1w", "RC")}
    worst = max(float(np.linalg.eigvalsh(_sym_np(_assemble(its, values.__getitem__))).max()) for its in items)
    pos = [_sym_np(values[name]) for name in positive]
    least = min(float(np.linalg.eigvalsh(M).min()) for M in pos)
    scale = max(float(np.abs(np.linalg.eigvalsh(M)).max()) for M in pos)
    residual = max(worst, -least) / scale
    slack = float(t.value)
    return LKResult(bool(slack > SLACK_TOL and residual < 0), slack, float(residual), prob.status, h1, h2, alpha,
                    inequality)


def _sym_np(M: np.ndarray) -> np.ndarray:
    return (M + M.T) / 2


def largest_h2(A0, A1, h1: float, hi: float, *, alpha: float = 0.0, inequality: str = "wirtinger",
               tol: float = 1e-4) -> float | None:
    """The largest h2 in [h1, hi] (s) for which ``lk_certificate`` is feasible, by bisection to ``tol`` s; None
    when not even the shortest interval [h1, h1 + tol] is. The bisection takes feasibility as monotone in h2, as
    the literature's tables do (a certificate for [h1, h2] is one for every delay signal in a smaller interval,
    but the LMIs at a smaller h2 are a different problem)."""
    return largest_feasible(lambda h2: lk_certificate(A0, A1, h1, h2, alpha, inequality=inequality).feasible, h1,
                            hi, tol)


def largest_feasible(ok: Callable[[float], bool], lo: float, hi: float, tol: float) -> float | None:
    """The largest h2 in (lo, hi] (s) with ok(h2), by bisection to ``tol`` s: hi if ok(hi); None when not even
    ok(lo + tol). ok is taken as monotone (true up to some h2, false past it)."""
    if ok(hi):
        return float(hi)
    a, b = lo + tol, hi
    if not ok(a):
        return None
    while b - a > tol:
        mid = 0.5 * (a + b)
        a, b = (mid, b) if ok(mid) else (a, mid)
    return float(a)
