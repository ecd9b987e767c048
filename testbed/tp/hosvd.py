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

from testbed.config.schema import finite_array, integer, number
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
    """Return ``SD`` as a float array of shape (M, n, m), or raise ConfigError naming ``name``
    (``schema.finite_array``): non-numeric input, a wrong number of dimensions, empty modes and non-finite entries
    (NaN/inf: typically a failed identification at one grid point, the first index of the message)."""
    return finite_array(name, SD, ndim=3)


def numerical_tol(singular_values, shape: tuple[int, int]) -> float:
    """Numerical-rank threshold ``max(M, p) * eps * s[0]`` for an (M, p) unfolding (units of s)."""
    s = np.asarray(singular_values, dtype=float)
    top = float(s[0]) if s.size else 0.0
    return max(shape) * np.finfo(float).eps * top


def rank(singular_values, tol) -> int:
    """Number of singular values strictly greater than ``tol`` (absolute, units of the singular values)."""
    s = finite_array("singular_values", singular_values, ndim=1)
    return int(np.count_nonzero(s > number("tol", tol, lo=0.0)))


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
        raise ConfigError("every slice is zero (rank 0): there is no TP structure to extract", key="SD")
    if keep is not None and tol is not None:
        raise ConfigError("give at most one of keep and tol", key="keep")
    if keep is not None:
        r = integer("keep", keep, lo=1)
        if r > numerical:
            raise ConfigError(f"must be between 1 and the numerical rank {numerical} of SD", key="keep", value=keep)
    elif tol is not None:
        r = rank(s, tol)
        if r == 0:
            raise ConfigError(f"keeps no singular value (the largest is {s[0]:.6g})", key="tol", value=tol)
        if r > numerical:
            raise ConfigError(f"keeps {r} singular values but only {numerical} are above the rounding level "
                              f"{numerical_tol(s, X.shape):.3g}", key="tol", value=tol)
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
    w = finite_array("W", W, ndim=2)
    if w.shape[1] != c.shape[0]:
        raise ConfigError(f"shape {w.shape}, expected (M', {c.shape[0]}) to match core {c.shape}", key="W")
    return (w @ c.reshape(c.shape[0], -1)).reshape((w.shape[0],) + c.shape[1:])
