"""Rightmost characteristic roots of retarded systems z'(t) = A0 z(t) + sum_k A_k z(t - tau_k) (roots in rad/s,
delays in s), computed by Chebyshev collocation of the infinitesimal generator (Breda, Maset, Vermiglio; the delayed
values interpolated in the collocation polynomial) and polished by Newton's method on
det(s I - A0 - sum_k A_k e^{-s tau_k}). ``characteristic_roots`` is the one-delay case, ``characteristic_roots_multi``
the general one.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from testbed.errors import ConfigError, ConvergenceError

__all__ = ["characteristic_roots", "characteristic_roots_multi"]



_N_START_MIN = 12  # smallest starting collocation degree
_SIZE_CAP = 2400  # largest collocation matrix size n + r N tried before giving up (eigenvalues: ~10 s at the cap)
_NEWTON_ITERATIONS = 40
_WANDER = 1e-2  # Newton may move a start by this much (scaled like _RAW_TOL) before it is dropped
_NEWTON_TOL = 1e-13  # on |step| tau / (1 + |s| tau)
_MATCH_TOL = 1e-9  # two polished roots are the same root (scaled like _NEWTON_TOL)
_RAW_TOL = 1e-3  # an eigenvalue of A_N is resolved when Newton moves it by less than this (scaled)
_MARGIN = 0.1  # the checked half disk reaches 0.1 / tau left of the count-th root
_STALL = 3  # pairs of degrees without a new root before giving up
_UNRESOLVED = 40.0  # delay roots beyond Re s tau = -40 are lost to rounding (a tau too small): ConvergenceError
_BRANCH_SIZE = 400  # past this collocation size a one-delay rank-one system tries ``_branch_roots`` first
_BAND_RADII = 96  # radii sampled by ``_band`` (ratio 1.1 between neighbours)
_BAND_ANGLES = 48  # angles sampled on each
_RESOLVED = 0.5  # degree N resolves the roots with |s| tau <= 0.5 N (measured: about N and more)
_CERTIFY_SAMPLES = 257  # first samples per edge of ``_certified_zeros``'s rectangle
_CERTIFY_MAX = 1_000_000  # samples per edge past which ``_certified_zeros`` gives up
_CERTIFY_FLOOR = 1e-9  # |f| on that edge must exceed this times the size of its terms (rounding of f, q0, q1)


def _as_matrix(name: str, value: object) -> np.ndarray:
    try:
        array = np.asarray(value)
    except Exception as exc:  # noqa: BLE001 - anything numpy cannot take is bad input
        raise ConfigError(f"{name}: not an array ({exc})") from None
    real_numeric = np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
    if array.dtype == bool or not real_numeric:
        raise ConfigError(f"{name}: must be a real numeric matrix, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[0] != array.shape[1] or array.shape[0] == 0:
        raise ConfigError(f"{name}: must be a non-empty square matrix, got shape {array.shape}")
    array = array.astype(float)
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{name}: entries must be finite")
    return array


def _cheb(N: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev differentiation matrix on x_j = cos(j pi / N), j = 0..N (x_0 = 1 first), and the nodes."""
    j = np.arange(N + 1)
    x = np.cos(np.pi * j / N)
    c = np.where((j == 0) | (j == N), 2.0, 1.0) * (-1.0) ** j
    dx = x[:, None] - x[None, :]
    d = np.outer(c, 1.0 / c) / (dx + np.eye(N + 1))
    d -= np.diag(d.sum(axis=1))
    return d, x


class _System(NamedTuple):
    """z' = A0 z + sum_k A_k z(t - tau_k): ``terms`` the (A_k, tau_k) with distinct tau_k > 0, ``tau`` the largest
    (the collocation interval [-tau, 0] and the scale of every tolerance)."""

    a0: np.ndarray
    terms: tuple[tuple[np.ndarray, float], ...]

    @property
    def tau(self) -> float:
        return max(t for _, t in self.terms)

    def shifted(self, mu: float) -> _System:
        """The system of p = s - mu: z' = (A0 - mu I) z + sum_k A_k e^{-mu tau_k} z(t - tau_k)."""
        n = self.a0.shape[0]
        return _System(self.a0 - mu * np.eye(n), tuple((a * math.exp(-mu * t), t) for a, t in self.terms))


def _lagrange_row(x: np.ndarray, point: float) -> np.ndarray:
    """Values at ``point`` of the Lagrange basis on the Chebyshev nodes ``x`` (barycentric, second kind)."""
    hit = np.flatnonzero(x == point)
    if hit.size:
        row = np.zeros(x.size)
        row[hit[0]] = 1.0
        return row
    w = (-1.0) ** np.arange(x.size)
    w[0] *= 0.5
    w[-1] *= 0.5
    q = w / (point - x)
    return q / q.sum()


def _delayed_columns(system: _System) -> np.ndarray:
    """The state components whose past the system reads (the columns of some A_k that are not zero)."""
    return np.flatnonzero(np.any(np.stack([a != 0.0 for a, _ in system.terms]), axis=(0, 1)))


def _generator(system: _System, N: int) -> np.ndarray:
    """Collocation A_N of the infinitesimal generator on theta_j = tau (x_j - 1) / 2 in [-tau, 0].

    Only the past of the delayed components w = P z (``_delayed_columns``, r of the n) is collocated: the state is
    [z(0) (n), w(theta_1) ... w(theta_N) (r each)], size n + r N (the undelayed components' past adds no root, only
    spurious eigenvalues). Rows of w(theta_j), j >= 1: d/dtheta = (2 / tau) d/dx on the collocation polynomial
    through w(theta_0) = P z(0); rows of z(0): the DDE itself, A0 z(0) plus each A_k P^T times the polynomial's
    value at -tau_k (its value at theta_N = -tau for the largest delay).
    """
    a0, tau = system.a0, system.tau
    n = a0.shape[0]
    cols = _delayed_columns(system)
    r = cols.size
    d, x = _cheb(N)
    d = d * (2.0 / tau)
    select = np.eye(n)[cols]  # P, r x n
    big = np.zeros((n + r * N, n + r * N))
    big[:n, :n] = a0
    for a, t in system.terms:
        g = a[:, cols]
        row = np.zeros(N + 1) if t == tau else _lagrange_row(x, 1.0 - 2.0 * t / tau)
        if t == tau:
            row[N] = 1.0
        big[:n, :n] += row[0] * (g @ select)
        big[:n, n:] += np.kron(row[None, 1:], g)
    big[n:, :n] = np.kron(d[1:, :1], select)
    big[n:, n:] = np.kron(d[1:, 1:], np.eye(r))
    return big


def _newton(system: _System, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Newton on det(s I - A0 - sum_k A_k e^{-s tau_k}) from every start in ``s0``: step = 1 / trace(M^{-1} M').

    Returns (roots, converged mask). Starts that overflow, do not settle, or move farther than 1 % (relative to
    1/tau + |s|) are marked not converged.
    """
    a0, tau = system.a0, system.tau
    n = a0.shape[0]
    s0 = np.asarray(s0, dtype=complex)
    s = s0.copy()
    ok = np.zeros(s.shape, dtype=bool)
    active = np.isfinite(s)
    eye = np.eye(n)
    with np.errstate(all="ignore"):
        for _ in range(_NEWTON_ITERATIONS):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            z = s[idx]
            m = z[:, None, None] * eye - a0
            mp = np.broadcast_to(eye, m.shape)
            for a, t in system.terms:
                e = np.exp(-z * t)
                m = m - a * e[:, None, None]
                mp = mp + (t * a) * e[:, None, None]
            # Newton step det(M) / (d/ds det M), d/ds det M = trace(adj(M) M'); an exact root gives step 0
            if n == 1:
                step = m[:, 0, 0] / mp[:, 0, 0]
            elif n == 2:
                det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
                tr = (m[:, 1, 1] * mp[:, 0, 0] - m[:, 0, 1] * mp[:, 1, 0]
                      - m[:, 1, 0] * mp[:, 0, 1] + m[:, 0, 0] * mp[:, 1, 1])
                step = np.where(det == 0, 0.0, det / np.where(tr == 0, np.nan, tr))
            else:
                step = _newton_step(m, mp)
            z_new = z - step
            # a start that wanders off is no polish of a resolved eigenvalue: drop it early
            bad = ~np.isfinite(z_new) | (np.abs(z_new - s0[idx]) * tau > _WANDER * (1.0 + np.abs(s0[idx]) * tau))
            step = np.where(bad, 0.0, step)
            z_new = np.where(bad, z, z_new)
            scale = 1.0 + np.abs(z_new) * tau
            done = (np.abs(step) * tau <= _NEWTON_TOL * scale) & ~bad
            s[idx] = z_new
            ok[idx[done]] = True
            active[idx[done | bad]] = False
    ok &= np.isfinite(s)
    return s, ok


def _newton_step(m: np.ndarray, mp: np.ndarray) -> np.ndarray:
    """1 / trace(M^{-1} M') for a stack of matrices; 0 where M is exactly singular (already a root)."""
    try:
        g = np.trace(np.linalg.solve(m, mp), axis1=1, axis2=2)
    except np.linalg.LinAlgError:
        g = np.empty(m.shape[0], dtype=complex)
        for i in range(m.shape[0]):
            try:
                g[i] = np.trace(np.linalg.solve(m[i], mp[i]))
            except np.linalg.LinAlgError:
                g[i] = np.inf
    return np.where(np.isinf(g), 0.0, 1.0 / np.where(g == 0, np.nan, g))


def _unique_upper(roots: np.ndarray, tau: float) -> np.ndarray:
    """Distinct roots with Im >= 0 (real A0, A1: the others are their conjugates); near-real ones made real."""
    if roots.size == 0:
        return roots
    r = np.where(roots.imag < 0, roots.conj(), roots)
    scale = 1.0 + np.abs(r) * tau
    r = np.where(np.abs(r.imag) * tau <= _MATCH_TOL * scale, r.real + 0j, r)
    r = r[np.lexsort((-r.imag, -r.real))]
    keep: list[complex] = []
    for z in r:
        if not _contains(np.array(keep, dtype=complex), z, tau):
            keep.append(complex(z))
    return np.array(keep, dtype=complex)


def _expand(upper: np.ndarray) -> np.ndarray:
    """Roots with Im >= 0 -> full sorted list: real part descending, each pair as (positive imag, conjugate)."""
    order = np.lexsort((-upper.imag, -upper.real))
    out: list[complex] = []
    for z in upper[order]:
        out.append(complex(z))
        if z.imag != 0.0:
            out.append(complex(z.conjugate()))
    return np.array(out, dtype=complex)


def _contains(pool: np.ndarray, z: complex, tau: float) -> bool:
    return pool.size > 0 and bool(np.any(np.abs(pool - z) * tau <= _MATCH_TOL * (1.0 + abs(z) * tau)))


#: LAPACK's bounds of the scaling (dgebal): DLAMCH('S') / DLAMCH('P') (the safe minimum over eps times the radix,
#: 2^-970), its inverse, and both one radix in
_SFMIN1 = float(np.finfo(float).tiny / np.finfo(float).eps)
_SFMAX1, _SFMIN2 = 1.0 / _SFMIN1, 2.0 * _SFMIN1
_SFMAX2 = 1.0 / _SFMIN2
#: entries (absolute, nonzero) within which a row's or column's 2-norm as sqrt of the sum of squares neither
#: overflows nor underflows, as LAPACK's scaled dnrm2 does not: outside, ``balance_scale`` asks SciPy
_PLAIN_NORMS = (1e-140, 1e140)


def balance_scale(matrix: np.ndarray) -> np.ndarray:
    """The diagonal scaling (powers of 2) that balances the rows and columns of a square matrix: LAPACK's dgebal
    without permutation (``scipy.linalg.matrix_balance(A, permute=False, separate=True)[1][0]``, the same factors:
    its loop, the 2-norms of whole rows and columns, the 0.95 test), in NumPy, so that a run's summary, whose exact
    margin asks ``_polynomial_only``, needs no SciPy (its import is 0.3 s: each sweep worker and each ``testbed
    run`` paid it). Checked against SciPy's in the tests. Entries outside ``_PLAIN_NORMS`` (where LAPACK's norms
    rescale and these would not) go to SciPy itself; a non-finite one is refused, as SciPy refuses it."""
    a = np.array(matrix, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError("balance_scale: the matrix has a non-finite entry")
    size = np.abs(a[a != 0.0])
    if size.size and (size.min() < _PLAIN_NORMS[0] or size.max() > _PLAIN_NORMS[1]):
        import scipy.linalg

        with np.errstate(invalid="ignore"):  # SciPy casts the factors to ints for its permutation, unused here
            return scipy.linalg.matrix_balance(a, permute=False, separate=True)[1][0]
    n = a.shape[0]
    scale = np.ones(n)
    moved = True
    while moved:
        moved = False
        for i in range(n):
            c, r = float(np.linalg.norm(a[:, i])), float(np.linalg.norm(a[i, :]))
            ca, ra = float(np.abs(a[:, i]).max()), float(np.abs(a[i, :]).max())
            if c == 0.0 or r == 0.0:
                continue
            g, f, s = r / 2.0, 1.0, c + r
            while c < g and max(f, c, ca) < _SFMAX2 and min(r, g, ra) > _SFMIN2:
                f, c, ca, r, g, ra = f * 2.0, c * 2.0, ca * 2.0, r / 2.0, g / 2.0, ra / 2.0
            g = c / 2.0
            while g >= r and max(r, ra) < _SFMAX2 and min(f, c, g, ca) > _SFMIN2:
                f, c, g, ca, r, ra = f / 2.0, c / 2.0, g / 2.0, ca / 2.0, r * 2.0, ra * 2.0
            if c + r >= 0.95 * s:
                continue
            if f < 1.0 and scale[i] < 1.0 and f * scale[i] <= _SFMIN1:
                continue
            if f > 1.0 and scale[i] > 1.0 and scale[i] >= _SFMAX1 / f:
                continue
            scale[i] *= f
            moved = True
            a[i, :] *= 1.0 / f
            a[:, i] *= f
    return scale


def _polynomial_only(system: _System) -> bool:
    """True when det(s I - A0 - sum_k z_k A_k) does not depend on the z_k (e.g. every A_k = 0): finitely many roots,
    eig(A0)."""
    if not any(np.any(a) for a, _ in system.terms):
        return True
    # a diagonal similarity (det unchanged) balances the entries first, so that the tolerance below is not set by
    # the largest entry of a badly scaled system (stiffnesses next to unit rows) and misses a smaller z term
    scale = balance_scale(np.abs(system.a0) + sum(np.abs(a) for a, _ in system.terms))
    ratio = scale[None, :] / scale[:, None]
    a0 = system.a0 * ratio
    terms = [(a * ratio, t) for a, t in system.terms]
    n = a0.shape[0]
    c = np.linalg.norm(a0, 2) + sum(np.linalg.norm(a, 2) for a, _ in terms)
    rng = np.random.default_rng(12345)
    eye = np.eye(n)
    for _ in range(4):
        s = c * complex(*rng.normal(size=2))
        zs = [complex(*rng.normal(size=2)) for _ in terms]
        f0 = np.linalg.det(s * eye - a0)
        f1 = np.linalg.det(s * eye - a0 - sum(z * a for z, (a, _) in zip(zs, terms, strict=True)))
        size = (c * (1.0 + abs(s) / c + sum(abs(z) for z in zs))) ** n
        if abs(f1 - f0) > 1e-11 * size:
            return False
    return True


def _sorted_eigs(matrix: np.ndarray, count: int) -> np.ndarray:
    """The eigenvalues (with multiplicity) sorted like the roots: real part descending, Im > 0 first."""
    ev = np.linalg.eigvals(matrix).astype(complex)
    return ev[np.lexsort((-ev.imag, -ev.real))][:count]


def _modulus_bound(system: _System, sigma: float) -> float:
    """Radius R (rad/s) with |s| <= R for every root with Re s >= sigma.

    Several delays: s is an eigenvalue of M(s) = A0 + sum_k A_k e^{-s tau_k}, so |s| <= rho(|M(s)|) (Wielandt)
    <= rho(|A0| + sum_k |A_k| e^{-sigma tau_k}) (rho is monotone on non-negative matrices). One delay:

    A root s is a root of the monic polynomial det(s I - A0 - z A1) = s^n + c_1(z) s^(n-1) + ... + c_n(z)
    with z = e^{-s tau}, |z| <= Z = e^{-sigma tau}. Cauchy: |s| <= the positive root of
    rho^n - sum_k C_k rho^(n-k), C_k >= max_{|z| <= Z} |c_k(z)| (maximum modulus: sampled on |z| = Z,
    with 10 % headroom for the sampling).
    """
    a0 = system.a0
    n = a0.shape[0]
    if len(system.terms) > 1:
        with np.errstate(over="ignore", invalid="ignore"):
            bound = np.abs(a0) + sum(np.abs(a) * math.exp(min(-sigma * t, 700.0)) for a, t in system.terms)
            if not np.all(np.isfinite(bound)):
                return math.inf
            return float(np.max(np.abs(np.linalg.eigvals(bound))))
    ((a1, tau),) = system.terms
    with np.errstate(over="ignore"):
        big_z = math.exp(min(-sigma * tau, 700.0))
    zs = big_z * np.exp(2j * np.pi * np.arange(16 * (n + 1)) / (16 * (n + 1)))
    with np.errstate(all="ignore"):
        if n == 1:
            coeffs = np.abs(a0[0, 0] + zs * a1[0, 0])[:, None]
        elif n == 2:
            mats = a0 + zs[:, None, None] * a1
            trace = mats[:, 0, 0] + mats[:, 1, 1]
            det = mats[:, 0, 0] * mats[:, 1, 1] - mats[:, 0, 1] * mats[:, 1, 0]
            coeffs = np.abs(np.stack([trace, det], axis=1))
        else:
            coeffs = np.abs(np.array([np.poly(a0 + z * a1)[1:] for z in zs]))
    cmax = coeffs.max(axis=0)
    if not np.all(np.isfinite(cmax)):
        return math.inf
    if not np.any(cmax):
        return 0.0
    return float(np.max(np.abs(np.roots(np.concatenate([[1.0], -1.1 * cmax])))))


def _band(system: _System, sigma: float, crude: float) -> float:
    """A tighter radius R (rad/s) than ``crude`` (``_modulus_bound``) with |s| <= R for every root with Re s >= sigma:
    the frequency band the collocation must resolve.

    det(s I - A0 - sum_k z_k A_k) = q_0(s) + sum_{alpha != 0} q_alpha(s) z^alpha, a polynomial in the z_k of degree
    <= n in each (its coefficients by an FFT over |z_k| = Z_k = e^{-sigma tau_k}, exact up to rounding); at a root
    |z_k| <= Z_k, so a point with |q_0(s)| > sum_{alpha != 0} |q_alpha(s)| Z^alpha is no root. Sampled on arcs
    |s| = r in Re s >= sigma (``_BAND_RADII`` radii from crude / 1e4 to crude, ``_BAND_ANGLES`` angles each, the upper
    half: the roots come in conjugate pairs); R is the sampled radius next above the last one where the test
    fails. Unlike ``_modulus_bound`` it knows that A0's own roots (q_0's, a damped pole far left) are no roots
    right of sigma: for the impedance model about 19 rad/s against 127.
    """
    a0 = system.a0
    n = a0.shape[0]
    if not math.isfinite(crude) or crude <= 0.0:
        return crude
    K = len(system.terms)
    with np.errstate(over="ignore"):
        big_z = [math.exp(min(-sigma * t, 700.0)) for _, t in system.terms]
    unit = np.exp(2j * np.pi * np.arange(n + 1) / (n + 1))
    grids = np.meshgrid(*([unit] * K), indexing="ij")
    pencil = np.zeros(grids[0].shape + (n, n), dtype=complex)
    for g, (a, _), z in zip(grids, system.terms, big_z, strict=True):
        pencil += z * g[..., None, None] * a
    radii = np.geomspace(crude * 1e-4, crude, _BAND_RADII)
    # every radius at once (in groups that keep the stack under ~2e6 matrix entries): the same numbers as one
    # radius at a time, without its dozen NumPy calls per radius (4.8 s of the report's 90 s of CPU)
    live = [i for i, r in enumerate(radii) if not sigma > r]  # Re s >= sigma on |s| = r: phi in [0, top]
    tops = np.array([math.acos(max(-1.0, min(1.0, sigma / radii[i]))) for i in live])
    eye = np.eye(n)
    group = max(1, 2_000_000 // (_BAND_ANGLES * pencil[..., 0, 0].size * n * n))
    last = -1
    with np.errstate(all="ignore"):
        for start in range(0, len(live), group):
            rows = live[start:start + group]
            top = tops[start:start + group]
            phi = np.arange(_BAND_ANGLES) * (top / (_BAND_ANGLES - 1))[:, None]  # np.linspace(0, top, ...) each
            phi[:, -1] = top
            s = radii[rows][:, None] * np.exp(1j * phi)
            mats = (s[..., None, None] * eye - a0)[(slice(None), slice(None)) + (None,) * K] - pencil[None, None]
            axes = tuple(range(2, K + 2))
            coef = np.abs(np.fft.fftn(np.linalg.det(mats), axes=axes)) / (n + 1) ** K
            q0 = coef[(slice(None), slice(None)) + (0,) * K]
            rest = coef.reshape(len(rows), _BAND_ANGLES, -1).sum(axis=2) - q0
            fails = ~np.all(np.isfinite(rest), axis=1) | np.any(rest >= q0, axis=1)
            if fails.any():
                last = rows[int(np.flatnonzero(fails)[-1])]
    if last + 1 >= len(radii):
        return crude
    return float(radii[last + 1])


def characteristic_roots(
    A0: ArrayLike, A1: ArrayLike, tau: float, count: int = 6, *, nodes: int | None = None
) -> np.ndarray:
    """Rightmost ``count`` roots (rad/s) of det(s I - A0 - A1 e^{-s tau}) = 0, z'(t) = A0 z(t) + A1 z(t - tau).

    A0, A1: real n x n matrices (1/s); tau: delay (s), finite, >= 0; count: int >= 1; nodes: starting
    collocation degree N (int >= 2; default min(max(12, ceil(9 count / n)), 48)). Bad input: ConfigError (a ValueError).
    Returns a complex array sorted by real part descending, a conjugate pair as (Im > 0, Im < 0); if ``count``
    cuts a pair, only its Im > 0 member is returned. For tau > 0 a repeated root is returned once.

    Method (Breda, Maset, Vermiglio): eigenvalues of the Chebyshev collocation A_N of the infinitesimal
    generator (theta_j = tau (x_j - 1) / 2, x_j = cos(j pi / N)), each polished by Newton on the determinant
    (step det M / trace(adj(M) M'), i.e. 1 / trace(M^{-1} M')). Degrees are compared in pairs N < N' ~ 1.5 N;
    a root counts when the polished sets of both hold it. The pair is accepted when, with sigma the real part
    of the count-th such root less 0.1 / tau and R >= |s| for every root with Re s >= sigma (Cauchy bound of the
    polynomial det(s I - A0 - z A1) in s over |z| <= e^{-sigma tau}): R tau <= N' / 2 (degree N' resolves that
    half disk) and every eigenvalue of A_N' in it is moved by Newton by less than 1e-3 (relative) onto a counted
    root, i.e. no root right of sigma is missed. Otherwise the degree grows (straight to what R asks for); past
    matrix size n (N + 1) = 1200, or when three more pairs find no new root, ConvergenceError (a ValueError).
    The rightmost root alone (count = 1) of a delay term of rank one (q0(s) + e^{-s tau} q1(s), every loop a run
    runs) is accepted first by a cheaper proof (``_certified``): the zeros of the determinant in a rectangle that
    holds every root right of the found ones, counted by the argument principle with each phase step bounded
    (``_certified_zeros``), equal the roots found there. It answers with the same polished values as the test
    above (it replaces the band, about 5 ms of the 6 ms of the summary's root) and falls back to it when it cannot
    prove the count.

    Small delays: the delay roots then lie far left (impedance model: Re s tau from -11 at tau = 1e-3 s to -36
    at 1e-8 s), where rounding loses the eigenfunctions e^{s theta}; when the bound puts them beyond
    Re s tau = -12 the collocation is shifted (s = mu + p, see ``_shift``) and the resolution test uses
    (R + |mu|) tau. For the paper's impedance model this works down to tau ~ 1e-8 s; below, ConvergenceError.

    Finitely many roots: for tau = 0 the system is the ODE z' = (A0 + A1) z, and when the determinant does not
    depend on e^{-s tau} at all (e.g. A1 = 0, or k = 0 in the impedance model) it is det(s I - A0); both have n
    roots only, so then the (at most n) eigenvalues, with multiplicity, are returned even if ``count`` > n.
    """
    a0 = _as_matrix("A0", A0)
    a1 = _as_matrix("A1", A1)
    if a0.shape != a1.shape:
        raise ConfigError(f"A0 and A1 must have the same shape, got {a0.shape} and {a1.shape}")
    if isinstance(tau, (bool, np.bool_)) or not isinstance(tau, numbers.Real) or not math.isfinite(tau):
        raise ConfigError("must be a finite real number (s)", key="tau", value=tau)
    tau = float(tau)
    if tau < 0.0:
        raise ConfigError("must be >= 0 (s)", key="tau", value=tau)
    count, N = _check_count_nodes(count, nodes, a0.shape[0])

    if tau == 0.0:
        return _sorted_eigs(a0 + a1, count)
    return _roots(_System(a0, ((a1, tau),)), count, N)


def _check_count_nodes(count: object, nodes: object, n: int) -> tuple[int, int]:
    """(count, starting degree N), checked (see ``characteristic_roots``)."""
    if isinstance(count, (bool, np.bool_)) or not isinstance(count, numbers.Integral) or count < 1:
        raise ConfigError("must be an int >= 1", key="count", value=count)
    count = int(count)
    if nodes is None:
        return count, min(max(_N_START_MIN, -(-9 * count // n)), 48)
    if isinstance(nodes, (bool, np.bool_)) or not isinstance(nodes, numbers.Integral) or nodes < 2:
        raise ConfigError("must be an int >= 2", key="nodes", value=nodes)
    return count, int(nodes)


def _roots(system: _System, count: int, N: int) -> np.ndarray:
    """The ``count`` rightmost roots of a system with at least one positive delay (see ``characteristic_roots``)."""
    a0 = system.a0
    n = a0.shape[0]
    if _polynomial_only(system):
        return _sorted_eigs(a0, count)

    mu = _shift(system)
    small = _level(system, N, mu)
    r = _delayed_columns(system).size
    largest = (_SIZE_CAP - n) // r  # largest degree allowed
    best, stalled, wanted, tried = -1, 0, 0, False
    certify = count == 1 and _rank_one(system)  # the rightmost root of a run's loop: proved by the winding
    while True:
        big_n = _next_degree(small.degree)
        if big_n > largest or stalled >= _STALL or wanted > largest:  # the band beyond the cap: give up at once
            delays = ", ".join(repr(t) for _, t in system.terms)
            need = (f"; the band of those roots asks for degree {wanted} (matrix size {n + r * wanted})"
                    if wanted > largest else "")
            raise ConvergenceError(
                f"characteristic_roots: the {count} rightmost roots did not converge up to collocation degree "
                f"{small.degree} (matrix size {n + r * small.degree}"
                + (f", cap {_SIZE_CAP}{need}" if big_n > largest or wanted > largest
                   else f", {best} roots found, no progress")
                + f"); tau = {delays} s"
            )
        big = _level(system, big_n, mu)
        if certify:
            result = _certified(system, count, small, big)
            if result is not None:
                return result
        result, wanted, found = _accept(system, count, small, big, mu)
        if result is not None:
            return result
        if found < count:  # too few roots: give up when more degree stops finding new ones
            best, stalled = (found, 0) if found > best else (best, stalled + 1)
        if not tried and n + r * max(_next_degree(big_n), wanted) > _BRANCH_SIZE and _rank_one(system):
            tried = True  # a long delay, a wide band: the branches, counted by the argument principle
            found_roots = _branch_roots(system, count, big.roots)
            if found_roots is not None:
                return found_roots
        # next pair (N, ~1.5 N): from the present larger degree, or straight to what the modulus bound asks for
        jump = min(-(-2 * wanted // 3), largest)
        small = _level(system, jump, mu) if jump > big_n else big


def _rank_one(system: _System) -> bool:
    """One delay whose matrix has rank one: det(s I - A0 - z A1) = q0(s) + z q1(s), linear in z (every loop of the
    testbed: the delayed force enters one row)."""
    return len(system.terms) == 1 and int(np.linalg.matrix_rank(system.terms[0][0])) == 1


def _rank_one_polynomials(system: _System) -> tuple[np.ndarray, np.ndarray]:
    """(q0, q1), the coefficients (highest power first) of det(s I - A0 - z A1) = q0(s) + z q1(s) (``_rank_one``)."""
    ((a1, _),) = system.terms
    q0 = np.poly(system.a0)
    return q0, np.poly(system.a0 + a1) - q0  # linear in z: det at z = 1 less det at z = 0


def _certified_zeros(q0: np.ndarray, q1: np.ndarray, tau: float, re0: float, re1: float,
                     im1: float) -> int | None:
    """Zeros of f(s) = q0(s) + e^{-s tau} q1(s) in the rectangle [re0, re1] x [-im1, im1] by the argument principle,
    each phase step proved rather than sampled; None when an edge passes too close to a zero.

    Each edge is sampled (``_CERTIFY_SAMPLES`` points, halved where needed) until between every two neighbours
    s_j, s_j+1: |s_j+1 - s_j| L_j <= max(|f(s_j)|, |f(s_j+1)|) / 2, where L_j bounds |f'| on the segment between
    them: |f'(s)| <= |q0'(s)| + e^{-tau Re s} (|q1'(s)| + tau |q1(s)|), each |p(s)| <= sum_i |p_i| rho^i with rho
    the larger |s_j|, |s_j+1| (|s| is convex) and Re s at least the smaller real part. Then, along the segment, f
    stays inside the disk about that endpoint's value of radius |f| / 2: it does not vanish there and its phase
    moves by the principal angle of f(s_j+1) / f(s_j), so the sum of those angles is exactly 2 pi times the zeros
    inside. The factor 1/2 and the floor (|f| above ``_CERTIFY_FLOOR`` times the size of its terms) leave room
    for the rounding of f and of q0, q1."""
    def absolute(p: np.ndarray) -> np.ndarray:
        return np.abs(np.atleast_1d(p))

    c0, c1 = absolute(q0), absolute(q1)
    d0, d1 = absolute(np.polyder(q0)), absolute(np.polyder(q1))

    def f(s: np.ndarray) -> np.ndarray:
        return np.polyval(q0, s) + np.exp(-s * tau) * np.polyval(q1, s)

    corners = [complex(re0, -im1), complex(re1, -im1), complex(re1, im1), complex(re0, im1)]
    total = 0.0
    with np.errstate(all="ignore"):
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            s = a + (b - a) * np.linspace(0.0, 1.0, _CERTIFY_SAMPLES)
            w = f(s)
            while True:
                size = np.abs(s)
                terms = np.polyval(c0, size) + np.exp(-tau * s.real) * np.polyval(c1, size)
                rho = np.maximum(size[1:], size[:-1])
                lipschitz = np.polyval(d0, rho) + np.exp(-tau * np.minimum(s.real[1:], s.real[:-1])) * (
                    np.polyval(d1, rho) + tau * np.polyval(c1, rho))
                value = np.maximum(np.abs(w[1:]), np.abs(w[:-1]))
                if not (np.all(np.isfinite(value)) and np.all(np.isfinite(lipschitz))):
                    return None
                if np.any(value <= _CERTIFY_FLOOR * np.maximum(terms[1:], terms[:-1])):
                    return None
                bad = np.flatnonzero(np.abs(s[1:] - s[:-1]) * lipschitz > 0.5 * value)
                if bad.size == 0:
                    break
                if s.size + bad.size > _CERTIFY_MAX:
                    return None
                mid = 0.5 * (s[bad] + s[bad + 1])
                s = np.insert(s, bad + 1, mid)
                w = np.insert(w, bad + 1, f(mid))
            total += float(np.angle(w[1:] / w[:-1]).sum())
    winding = total / (2.0 * math.pi)
    return round(winding) if abs(winding - round(winding)) < 1e-6 else None


def _certified(system: _System, count: int, small: _Level, big: _Level) -> np.ndarray | None:
    """The ``count`` rightmost roots of a rank-one system (``_rank_one``) from the roots both degrees found, when
    the argument principle proves there is no other right of them (``_certified_zeros``), else None.

    With sigma between 0.05 / tau and 0.3 / tau left of the count-th such root (as far from every found root's real
    part as it can be) and R the modulus bound there (``_modulus_bound``: every root with Re s >= sigma has
    |s| <= R), the rectangle [sigma, E] x [-E, E], E = 1.05 R + 1 / tau, holds every root right of sigma; when it
    holds exactly as many zeros as found roots, those are all of them and the count rightmost are exact. It takes
    the place of the band test (``_band``) and the resolution test of ``_accept``, and returns the same roots
    (the same polished values) whenever both accept the pair."""
    tau = system.tau
    full = _expand(_confirmed(small, big, tau))
    if full.size < count:
        return None
    edges = full[count - 1].real - np.linspace(0.05, 0.3, 64) / tau
    sigma = float(edges[np.argmax(np.min(np.abs(edges[:, None] - full.real[None, :]), axis=1))])
    radius = _modulus_bound(system, sigma)
    if not math.isfinite(radius):
        return None
    edge = 1.05 * radius + 1.0 / tau
    q0, q1 = _rank_one_polynomials(system)
    inside = _certified_zeros(q0, q1, tau, sigma, edge, edge)
    here = full[(full.real > sigma) & (full.real < edge) & (np.abs(full.imag) < edge)]
    return full[:count] if inside is not None and inside == here.size else None


def _branch_roots(system: _System, count: int, seeds: np.ndarray) -> np.ndarray | None:
    """The ``count`` rightmost roots of q0(s) + e^{-s tau} q1(s) = 0 (``_rank_one``) for a delay too long for the
    collocation's cap, or None when they are not all found.

    Starts: on each branch k = -1 .. K, the fixed point of s = (Log(-q1(s) / q0(s)) + 2 pi i k) / tau (a contraction
    once |s| tau is large: its derivative is (q1'/q1 - q0'/q0) / tau), and the collocation's roots ``seeds``; each
    polished by Newton on the determinant. Completeness: with sigma the count-th root's real part less 0.1 / tau
    and R the band (``_band``), the zeros in the rectangle [sigma, R] x [-R, R], counted by the argument principle
    on its edge (sampled until no step of the phase exceeds 0.3 rad), are exactly the roots found there."""
    tau = system.tau
    q0, q1 = _rank_one_polynomials(system)

    def f(z: np.ndarray) -> np.ndarray:
        return np.polyval(q0, z) + np.exp(-z * tau) * np.polyval(q1, z)

    found = np.asarray(seeds, dtype=complex)
    sigma = 0.0
    for _ in range(3):
        crude = _modulus_bound(system, sigma - 1.0 / tau)
        radius = _band(system, sigma - 1.0 / tau, crude)
        k = np.arange(-1, int(radius * tau / (2 * math.pi)) + 3)
        z = 2j * math.pi * k / tau + sigma + 1j / tau
        with np.errstate(all="ignore"):
            for _ in range(60):
                z = (np.log(-np.polyval(q1, z) / np.polyval(q0, z)) + 2j * math.pi * k) / tau
        z = z[np.isfinite(z)]
        # and a grid of starts a quarter of the branches' spacing apart on a few lines (a fixed point may settle
        # on a neighbouring branch and leave one out)
        lines = sigma + np.array([-1.0, 0.0, 1.0, 4.0]) / tau
        heights = np.arange(0.0, radius + 2 * math.pi / tau, 0.5 * math.pi / tau)
        grid = (lines[:, None] + 1j * heights[None, :]).ravel()
        polished, ok = _newton(system, np.concatenate([z, grid, found]))
        found = _unique_upper(np.concatenate([found, polished[ok]]), tau)
        full = _expand(found)
        if full.size < count:
            return None
        # the left edge between 0.05 / tau and 0.3 / tau left of the count-th root, as far from every root's real
        # part as it can be (the phase along it is then followed with few samples)
        edges = full[count - 1].real - np.linspace(0.05, 0.3, 64) / tau
        sigma = float(edges[np.argmax(np.min(np.abs(edges[:, None] - full.real[None, :]), axis=1))])
        radius = _band(system, sigma, _modulus_bound(system, sigma))
        for grow in (1.0, 1.013, 1.031, 1.057):  # an edge too close to a root: one a little farther out
            edge = grow * radius + 1.0 / tau
            inside = _zeros_inside(f, sigma, edge, edge)
            if inside is not None:
                break
        if inside is None:
            return None
        here = full[(full.real > sigma) & (full.real < edge) & (np.abs(full.imag) < edge)]
        if inside == here.size:
            return full[:count]
    return None


def _zeros_inside(f, re0: float, re1: float, im1: float) -> int | None:
    """Zeros of the analytic f in the rectangle [re0, re1] x [-im1, im1] by the winding of f along its edge, or None
    when the edge passes too close to one (the phase cannot be followed)."""
    corners = [complex(re0, -im1), complex(re1, -im1), complex(re1, im1), complex(re0, im1)]
    total = 0.0
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        t = np.linspace(0.0, 1.0, 4097)
        w = f(a + (b - a) * t)
        for _ in range(60):  # halve only the steps of the phase that are too large
            steps = np.angle(w[1:] / w[:-1])
            if not np.all(np.isfinite(steps)):
                return None
            bad = np.flatnonzero(np.abs(steps) >= 0.3)
            if bad.size == 0:
                break
            mid = 0.5 * (t[bad] + t[bad + 1])
            t = np.insert(t, bad + 1, mid)
            w = np.insert(w, bad + 1, f(a + (b - a) * mid))
            if t.size > 4_000_000:
                return None
        else:
            return None
        total += float(np.angle(w[1:] / w[:-1]).sum())
    winding = total / (2.0 * math.pi)
    return round(winding) if abs(winding - round(winding)) < 1e-6 else None


def characteristic_roots_multi(A0: ArrayLike, terms, count: int = 6, *, nodes: int | None = None) -> np.ndarray:
    """Rightmost ``count`` roots (rad/s) of det(s I - A0 - sum_k A_k e^{-s tau_k}) = 0, the characteristic equation
    of z'(t) = A0 z(t) + sum_k A_k z(t - tau_k).

    A0: real n x n matrix (1/s); terms: a sequence of (A_k, tau_k), A_k real n x n (1/s), tau_k finite >= 0 (s);
    count, nodes and the result as in ``characteristic_roots``. Terms of equal delay are added, a zero delay joins
    A0; with one delay left this is ``characteristic_roots`` itself (same numbers), with none the eigenvalues of A0.

    Several delays (Breda, Maset, Vermiglio): the collocation runs on [-tau_max, 0] and each delayed value
    z(-tau_k) is the collocation polynomial's value there (the Lagrange basis on the Chebyshev nodes, barycentric);
    Newton polishes on the determinant above; acceptance as in ``characteristic_roots``, the half disk bounded by
    |s| <= rho(|A0| + sum_k |A_k| e^{-sigma tau_k}) (s is an eigenvalue of A0 + sum_k A_k e^{-s tau_k}; Wielandt).
    """
    a0 = _as_matrix("A0", A0)
    try:
        items = list(terms)
    except TypeError:
        raise ConfigError("terms: expected a sequence of (A_k, tau_k) pairs", value=terms) from None
    merged: dict[float, np.ndarray] = {}
    for i, item in enumerate(items):
        if not isinstance(item, (tuple, list)) or len(item) != 2:
            raise ConfigError(f"terms[{i}]: expected a pair (A_k, tau_k)")
        a = _as_matrix(f"terms[{i}] A_k", item[0])
        if a.shape != a0.shape:
            raise ConfigError(f"terms[{i}]: A_k must have the shape of A0 {a0.shape}, got {a.shape}")
        t = item[1]
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, numbers.Real) or not math.isfinite(t) or t < 0:
            raise ConfigError("must be a finite real number >= 0 (s)", key=f"terms[{i}] tau_k", value=t)
        t = float(t)
        if t == 0.0:
            a0 = a0 + a
        else:
            merged[t] = merged[t] + a if t in merged else a
    count, N = _check_count_nodes(count, nodes, a0.shape[0])
    if not merged:
        return _sorted_eigs(a0, count)
    return _roots(_System(a0, tuple(sorted(((a, t) for t, a in merged.items()), key=lambda p: p[1]))), count, N)


class _Level(NamedTuple):
    degree: int  # N
    eigenvalues: np.ndarray  # of A_N
    polished: np.ndarray  # Newton from each eigenvalue (nan where not polished)
    converged: np.ndarray  # bool mask
    roots: np.ndarray  # distinct polished roots with Im >= 0


def _next_degree(N: int) -> int:
    """The larger collocation degree compared with degree N: about 1.5 N."""
    return max(-(-3 * N // 2), N + 2)


def _level(system: _System, N: int, mu: float) -> _Level:
    """Eigenvalues of A_N for the system shifted by mu (s = mu + p), polished on the original determinant.

    Only eigenvalues with |lambda - mu| tau <= N are polished: farther ones are not resolved at degree N
    (the spurious eigenvalues sit near |lambda - mu| tau ~ 1.7 N).
    """
    tau = system.tau
    ev = np.linalg.eigvals(_generator(system.shifted(mu), N)) + mu
    near = np.abs(ev - mu) * tau <= N
    polished = np.full(ev.shape, np.nan, dtype=complex)
    ok = np.zeros(ev.shape, dtype=bool)
    polished[near], ok[near] = _newton(system, ev[near])
    return _Level(N, ev, polished, ok, _unique_upper(polished[ok], tau))


def _shift(system: _System) -> float:
    """Real shift mu (rad/s) of the collocation: 0, unless the delay roots start far left.

    The collocation resolves the roots with Re (s - mu) tau >~ -10 well and those right of mu well for
    Re (s - mu) tau up to about 30, while an eigenfunction e^{s theta} with Re s tau << -10 is lost to
    rounding. For small tau the delay roots (chains with |e^{-s tau}| huge) start near the a = -Re s tau where
    the modulus bound reaches R tau = pi; when a > 12 (e.g. tau < ~1e-4 s for the paper's impedance model)
    the collocation is done for s = mu + p with mu tau = -min(a, 30), i.e. on
    p: z' = (A0 - mu I) z + A1 e^{-mu tau} z(t - tau).
    """
    tau = system.tau

    def reach(a: float) -> float:
        return _modulus_bound(system, -a / tau) * tau - math.pi

    if reach(12.0) >= 0.0:
        return 0.0
    lo, hi = 12.0, 30.0
    if reach(_UNRESOLVED) < 0.0:  # the delay roots lie beyond Re s tau = -40: lost to rounding at any shift
        raise ConvergenceError(
            f"characteristic_roots: tau = {tau!r} s is too small to resolve (its delay roots lie beyond "
            f"Re s tau = -{_UNRESOLVED:g}, where rounding loses them): the roots did not converge; treat the "
            "loop as undelayed (tau = 0)")
    if reach(hi) < 0.0:
        return -hi / tau
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if reach(mid) < 0.0 else (lo, mid)
    return -hi / tau


def _confirmed(small: _Level, big: _Level, tau: float) -> np.ndarray:
    """The polished roots (Im >= 0) of the larger degree that the smaller one found too."""
    return np.array([z for z in big.roots if _contains(small.roots, z, tau)], dtype=complex)


def _accept(system: _System, count: int, small: _Level, big: _Level, mu: float):
    """(roots, wanted, found): the ``count`` rightmost roots when degrees N < N' settle them (see
    characteristic_roots), else None; the degree N' the modulus bound asks for (0 when that is not the
    reason); the number of roots that both degrees found."""
    tau = system.tau
    confirmed = _confirmed(small, big, tau)
    full = _expand(confirmed)
    if full.size < count:
        return None, 0, full.size
    sigma = full[count - 1].real - _MARGIN / tau
    radius = _band(system, sigma, _modulus_bound(system, sigma))
    reach = (radius + abs(mu)) * tau  # bounds |s - mu| tau over the half disk
    if not reach <= _RESOLVED * big.degree:
        return None, math.ceil(min(reach / _RESOLVED, 1e9)), full.size
    for pool in (small.roots, big.roots):
        for z in pool[pool.real >= sigma]:
            if not _contains(confirmed, z, tau):
                return None, 0, full.size
    region = (big.eigenvalues.real >= sigma) & (np.abs(big.eigenvalues) <= radius)
    raw, pol = big.eigenvalues[region], big.polished[region]
    if np.any(~big.converged[region]) or np.any(
        np.abs(raw - pol) * tau > _RAW_TOL * (1.0 + np.abs(pol) * tau)
    ):
        return None, 0, full.size
    if not all(_contains(confirmed, z.conjugate() if z.imag < 0 else z, tau) for z in pol):
        return None, 0, full.size
    return full[:count], 0, full.size


def right_half_plane_zeros(p0: ArrayLike, p1: ArrayLike, delay: float, *, origin: bool = False) -> int:
    """How many zeros (with multiplicity) q(s) = P0(s) - P1(s) e^{-s delay} has in the closed right half plane:
    P0, P1 polynomials (coefficients, highest power first), delay >= 0 (s). The quasi-polynomial of a retarded
    (deg P1 < deg P0) or a neutral equation whose difference part is stable (deg P1 = deg P0, |lead P1| <
    |lead P0|): where Re s >= 0, |e^{-s delay}| <= 1, so |q| >= |P0| - |P1| > 0 outside the radius R where
    (|a_n| - |b_n|) R^n = sum_{k<n} (|a_k| + |b_k|) R^k (a Cauchy bound), and the zeros are counted by the
    winding of q along the rectangle [0, R] x [-R, R] (the argument principle, ``_zeros_inside``). A difference
    part of gain exactly 1 (|lead P1| = |lead P0|, the wave loop) is counted too when its chain of zeros lies
    left of the axis (``unit_gain_chain`` > 0; R from ``_unit_gain_radius``). ConfigError for a quasi-polynomial
    outside that class (gain above 1, or a chain on or right of the axis); ConvergenceError when a zero lies on
    the imaginary axis (a marginal loop: the winding cannot be followed there). ``origin``: s = 0 is a known zero
    (P0(0) = P1(0), a drift mode) left out of the count: the rectangle less the square of side ORIGIN_SIDE / max(1,
    delay, 1 / R) about 0 (three rectangles: above, below and right of it)."""
    a = np.trim_zeros(np.atleast_1d(np.asarray(p0, dtype=float)), "f")
    b = np.trim_zeros(np.atleast_1d(np.asarray(p1, dtype=float)), "f")
    n = a.size - 1
    if n < 0 or b.size - 1 > n:
        raise ConfigError("the quasi-polynomial P0(s) - P1(s) e^{-s tau} needs deg P1 <= deg P0 (a retarded or "
                          "neutral equation)")
    b = np.concatenate([np.zeros(a.size - b.size), b])
    radius = _right_radius(a, b)

    def q(s: np.ndarray) -> np.ndarray:
        return np.polyval(a, s) - np.polyval(b, s) * np.exp(-s * delay)

    if origin:
        side = ORIGIN_SIDE / max(1.0, delay, 1.0 / radius)
        centre, half = 0.5 * (radius + side), 0.5 * (radius - side)
        parts = [_zeros_inside(lambda s, c=c: q(s + 1j * c), 0.0, radius, half) for c in (centre, -centre)]
        parts.append(_zeros_inside(q, side, radius, side))
        count = None if any(p is None for p in parts) else sum(p for p in parts if p is not None)
    else:
        count = _zeros_inside(q, 0.0, radius, radius)
    if count is None:
        raise ConvergenceError("a characteristic root on (or within rounding of) the imaginary axis: the loop is "
                               "marginal, its zeros right of the axis cannot be counted")
    return count


def _right_radius(a: np.ndarray, b: np.ndarray) -> float:
    """The radius (rad/s) outside which P0 - P1 e^{-s tau} has no zero with Re s >= 0 (``right_half_plane_zeros``;
    a, b the coefficients of P0 and P1 padded to one length), ConfigError where there is none."""
    n = a.size - 1
    gap = abs(a[0]) - abs(b[0])
    if abs(gap) <= UNIT_GAIN * abs(a[0]) and n > 0:
        side = unit_gain_chain(a, b)
        if not side > 0.0:
            where = "on" if side == 0.0 else "right of"
            raise ConfigError(f"the quasi-polynomial's difference part has gain 1 and its chain of zeros lies {where} "
                              f"the imaginary axis (kappa - 1/2 = {side:.6g}): infinitely many zeros there")
        radius = 1.05 * max(_unit_gain_radius(a, b), 1.0)
    elif gap <= UNIT_GAIN * abs(a[0]):
        raise ConfigError(f"the quasi-polynomial's difference part has gain |b_n / a_n| = {abs(b[0] / a[0]):.6g} "
                          ">= 1: a chain of zeros on or right of the imaginary axis")
    else:
        radius = 1.05 * max(_positive_root(np.concatenate([[gap], -(np.abs(a[1:]) + np.abs(b[1:]))])), 1.0)
    return radius


#: the side (rad/s, divided by max(1, delay, 1 / R)) of the square about s = 0 a known zero there is left out by
ORIGIN_SIDE = 1e-3
#: |lead P1| within this (relative) of |lead P0|: a difference part of gain 1 (``right_half_plane_zeros``)
UNIT_GAIN = 1e-12


def _positive_root(bound: np.ndarray) -> float:
    """The largest positive real root of a Cauchy polynomial (a positive lead, the rest <= 0: one sign change, one
    positive root), 0 when it has none (degree 0)."""
    roots = np.roots(bound) if bound.size > 1 else np.array([])
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))].real
    return float(real.max()) if real.size else 0.0


def _unit_gain_parts(p0: ArrayLike, p1: ArrayLike) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
    """(a, N, mu, kappa, R_m) of P0 - P1 e^{-s tau} with |lead P1| = |lead P0| (both of degree n): with eps the
    sign of lead P1 / lead P0, N = P0 - eps P1 of degree n - 1 (its lead dropped), and P0 = N (mu s + kappa) +
    R_m (deg R_m <= n - 2). ConfigError when N is of lower degree (the chain's side is decided past this order)."""
    a = np.trim_zeros(np.atleast_1d(np.asarray(p0, dtype=float)), "f")
    b = np.atleast_1d(np.asarray(p1, dtype=float))
    b = np.concatenate([np.zeros(max(a.size - b.size, 0)), np.trim_zeros(b, "f")])
    eps = math.copysign(1.0, b[0] / a[0])
    full = a - eps * b
    scale = float(np.max(np.abs(a)))
    if a.size < 2 or abs(full[1]) <= 1e-12 * scale:
        raise ConfigError("the quasi-polynomial's difference part has gain 1 and P0 - P1 drops two degrees: the side "
                          "of its chain of zeros is not decided at first order")
    n_poly = full[1:]
    quotient, rest = np.polydiv(a, n_poly)
    return a, n_poly, float(quotient[0]), float(quotient[1]), np.atleast_1d(rest)


def unit_gain_chain(p0: ArrayLike, p1: ArrayLike) -> float:
    """Which side of the imaginary axis the chain of zeros of q(s) = P0(s) - P1(s) e^{-s tau} lies on when its
    difference part has gain 1 (|lead P1| = |lead P0|, degree n; 1): kappa - 1/2 from P0 / N = mu s + kappa +
    O(1/s), N = P0 - eps P1 (``_unit_gain_parts``). Along the chain, e^{-s tau} = eps P0 / P1 = eps / (1 - N / P0)
    puts the zeros at Re s ~ -(kappa - 1/2) / (tau mu^2 omega^2) (the log's first two terms at s ~ j omega): > 0
    left of the axis (decaying, approaching it), < 0 right (infinitely many unstable zeros), 0 undecided at this
    order (a lossless chain). A zero mu (N of degree n - 1 absent) raises ConfigError; a mu < 0 returns -inf
    (the bound of ``_unit_gain_radius`` needs mu > 0: not certified, said as not left)."""
    _, _, mu, kappa, _ = _unit_gain_parts(p0, p1)
    return kappa - 0.5 if mu > 0.0 else -math.inf


def _unit_gain_radius(p0: ArrayLike, p1: ArrayLike) -> float:
    """R (rad/s) beyond which q(s) = P0(s) - P1(s) e^{-s tau} has no zero with Re s >= 0, for a difference part of
    gain 1 whose chain lies left of the axis (``unit_gain_chain`` > 0). A zero there needs |P1| >= |P0| (as
    |e^{-s tau}| <= 1); with N = P0 - eps P1, |P1| < |P0| is Re(P0 / N) > 1/2, and Re(P0 / N) = mu Re s + kappa
    + Re(R_m / N) >= kappa - |R_m / N| for Re s >= 0 (mu > 0). For |s| = r, |R_m(s)| <= sum |r_k| r^k and
    |N(s)| >= |c_lead| r^{n-1} - sum_{k<n-1} |c_k| r^k, so |R_m / N| < kappa - 1/2 beyond the positive root R of
    (kappa - 1/2) |c_lead| r^{n-1} = sum_{k<n-1} ((kappa - 1/2) |c_k| + |r_k|) r^k (the ratio's bound falls
    with r): no zero with |s| >= R there."""
    _, n_poly, _, kappa, rest = _unit_gain_parts(p0, p1)
    margin = kappa - 0.5
    low = np.abs(n_poly[1:]) * margin
    tail = np.concatenate([np.zeros(max(low.size - rest.size, 0)), np.abs(rest)])[-low.size:] if low.size else low
    return _positive_root(np.concatenate([[margin * abs(n_poly[0])], -(low + tail)]))



def decay_margin(p0: ArrayLike, p1: ArrayLike, delay: float, *, band: float, cap: float, steps: int = 24) -> float:
    """The largest sigma in [0, cap] (1/s) such that no zero of q(s) = P0(s) - P1(s) e^{-s delay} with
    |Im s| <= ``band`` (rad/s) has Re s >= -sigma, to a bisection's ``steps`` halvings (the lower end of the last
    interval); 0 when a zero lies in the closed right half plane. Each step counts the zeros in the rectangle
    [-sigma, R] x [-band, band] by the argument principle (``_zeros_inside``; R the radius of
    ``right_half_plane_zeros``, past which no zero lies right of the axis), the band's edge nudged outward when
    it passes too close to a zero. The band makes it defined for a difference part of gain 1 too, whose chain of
    zeros approaches the axis (no rate bounds them all). ConfigError as ``right_half_plane_zeros``."""
    a = np.trim_zeros(np.atleast_1d(np.asarray(p0, dtype=float)), "f")
    b = np.trim_zeros(np.atleast_1d(np.asarray(p1, dtype=float)), "f")
    b = np.concatenate([np.zeros(a.size - b.size), b])
    radius = _right_radius(a, b)

    def q(s: np.ndarray) -> np.ndarray:
        return np.polyval(a, s) - np.polyval(b, s) * np.exp(-s * delay)

    def clear(sigma: float) -> bool:
        for grow in (1.0, 1.013, 1.031, 1.057):
            count = _zeros_inside(q, -sigma, radius, grow * band)
            if count is not None:
                return count == 0
        return False

    if not clear(0.0):
        return 0.0
    lo, hi = 0.0, cap
    if clear(hi):
        return hi
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if clear(mid) else (lo, mid)
    return lo
