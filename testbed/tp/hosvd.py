"""HOSVD of the sampled system tensor over the parameter (delay) mode, rank and truncation.

The sampled system tensor ``S^D`` has shape ``(M, n, n+1)``: slice ``i`` is ``[A_i | B_i]`` of the LTI model
identified at the grid delay ``tau_i`` (A in 1/s, B in the input-to-state-rate unit of the model, e.g. m/s^2/N).
Only the parameter mode is decomposed (the system modes are kept whole, as in TPtool):

    S^D = core x_1 U,    U (M, r) orthonormal,   core (r, n, n+1)

i.e. the mode-1 unfolding ``X = S^D.reshape(M, n(n+1))`` is factored by a thin SVD ``X = U diag(s) V^T`` and
``core = U^T x_1 S^D``. Keeping fewer columns than the rank is the reduced HOSVD (RHOSVD): by Eckart-Young the
Frobenius error of the reconstruction is ``sqrt(sum of the squared discarded singular values)``.
Singular values carry the units of the tensor entries (mixed A and B units: they are only compared to each
other). The columns of ``U`` are dimensionless discretised weighting functions, before any convex hull.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigError

__all__ = ["HOSVD", "check_tensor", "hosvd", "numerical_tol", "rank", "reconstruct"]


@dataclass(frozen=True)
class HOSVD:
    """Parameter-mode HOSVD of a sampled system tensor (arrays are read-only).

    U: (M, r) orthonormal columns, the discretised weighting functions before hulls (dimensionless); the sign
       of each column is fixed so that its entry of largest magnitude is positive (deterministic output).
    singular_values: ALL singular values of the tau-mode unfolding, descending, length min(M, n(n+1)),
       in the units of the tensor entries.
    core: (r, n, n+1) with S^D = core x_1 U (exactly for r = rank, in the least-squares sense otherwise).
    """

    U: np.ndarray
    singular_values: np.ndarray
    core: np.ndarray


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def check_tensor(SD, name: str = "SD") -> np.ndarray:
    """Return ``SD`` as a float array of shape (M, n, m), or raise ConfigError naming ``name``.

    Rejects non-numeric input, a wrong number of dimensions, empty modes and non-finite entries (NaN/inf:
    typically a failed identification at one grid point).
    """
    try:
        a = np.asarray(SD, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}: not a numeric array ({exc})") from None
    if a.ndim != 3 or 0 in a.shape:
        raise ConfigError(f"{name}: shape {a.shape}, expected (M, n, n+1) with every mode non-empty")
    bad = ~np.isfinite(a)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ConfigError(
            f"{name}: {int(bad.sum())} non-finite entries (first at index {first}, grid point {first[0]}); "
            "every slice must be a finite [A | B]"
        )
    return a


def _check_tol(tol, name: str = "tol") -> float:
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name}={tol!r}: must be a real number")
    t = float(tol)
    if not np.isfinite(t) or t < 0:
        raise ConfigError(f"{name}={tol!r}: must be finite and >= 0")
    return t


def numerical_tol(singular_values, shape: tuple[int, int]) -> float:
    """Numerical-rank threshold ``max(M, p) * eps * s[0]`` for an (M, p) unfolding (units of s)."""
    s = np.asarray(singular_values, dtype=float)
    top = float(s[0]) if s.size else 0.0
    return max(shape) * np.finfo(float).eps * top


def rank(singular_values, tol) -> int:
    """Number of singular values strictly greater than ``tol`` (absolute, units of the singular values)."""
    s = np.asarray(singular_values, dtype=float)
    if s.ndim != 1 or not np.all(np.isfinite(s)):
        raise ConfigError("singular_values: must be a finite 1-D array")
    return int(np.count_nonzero(s > _check_tol(tol)))


def hosvd(SD, *, keep: int | None = None, tol: float | None = None) -> HOSVD:
    """HOSVD of ``SD`` (M, n, n+1) over the parameter mode.

    Columns kept: ``keep`` of them if given (1 <= keep <= numerical rank), else those with singular value
    ``> tol`` (absolute, units of the tensor entries), else the numerical rank (``s > max(M, p) eps s[0]``,
    p = n(n+1)). Giving both ``keep`` and ``tol`` is an error. Columns below the numerical rank are rounding
    noise, so a ``keep`` or ``tol`` that would include them is rejected rather than silently honoured.
    """
    a = check_tensor(SD)
    M = a.shape[0]
    X = a.reshape(M, -1)
    Uall, s, _ = np.linalg.svd(X, full_matrices=False)
    numerical = rank(s, numerical_tol(s, X.shape))
    if numerical == 0:
        raise ConfigError("SD: every slice is zero (rank 0): there is no TP structure to extract")
    if keep is not None and tol is not None:
        raise ConfigError(f"keep={keep!r}, tol={tol!r}: give at most one of keep and tol")
    if keep is not None:
        if isinstance(keep, bool) or not isinstance(keep, (int, np.integer)):
            raise ConfigError(f"keep={keep!r}: must be an integer number of singular values")
        if not 1 <= keep <= numerical:
            raise ConfigError(f"keep={keep}: must be between 1 and the numerical rank {numerical} of SD")
        r = int(keep)
    elif tol is not None:
        r = rank(s, tol)
        if r == 0:
            raise ConfigError(f"tol={tol!r}: keeps no singular value (the largest is {s[0]:.6g})")
        if r > numerical:
            raise ConfigError(
                f"tol={tol!r}: keeps {r} singular values but only {numerical} are above the rounding "
                f"level {numerical_tol(s, X.shape):.3g}"
            )
    else:
        r = numerical
    U = Uall[:, :r].copy()
    peak = U[np.argmax(np.abs(U), axis=0), np.arange(r)]
    U *= np.where(peak < 0, -1.0, 1.0)
    core = (U.T @ X).reshape((r,) + a.shape[1:])
    return HOSVD(U=_frozen(U), singular_values=_frozen(s), core=_frozen(core))


def reconstruct(core, W) -> np.ndarray:
    """``core x_1 W``: (M', n, n+1) slices ``sum_r W[i, r] core[r]`` for weights W (M', r) on any grid."""
    c = check_tensor(core, "core")
    try:
        w = np.asarray(W, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"W: not a numeric array ({exc})") from None
    if w.ndim != 2 or w.shape[1] != c.shape[0]:
        raise ConfigError(f"W: shape {w.shape}, expected (M', {c.shape[0]}) to match core {c.shape}")
    return (w @ c.reshape(c.shape[0], -1)).reshape((w.shape[0],) + c.shape[1:])
