"""Discretization of linear parameter-varying models over a trace: batched matrix exponentials (the zero-order-hold
transitions of many frozen models at once) and the affine scan that chains them (states of x_{k+1} = Phi_k x_k + g_k).
Shared by the surrogate (``testbed.online.surrogate``) and the structured model builder (``testbed.tp.structured``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["affine_scan", "expm_batch"]


#: 1/k!, k = 0..16: the Taylor coefficients of ``expm_batch``
_TAYLOR = tuple(1.0 / math.factorial(k) for k in range(17))


def expm_batch(M: np.ndarray) -> np.ndarray:
    """expm of a stack of small matrices (K, p, p): scaling and squaring with a degree-16 Taylor polynomial.

    Used for whole traces, where scipy's per-matrix overhead dominates; agrees with scipy.linalg.expm to ~1e-14
    (tests). Scaling brings every norm below 1/4, where 16 terms leave a remainder below 1e-20. The polynomial is
    evaluated by Paterson and Stockmeyer's scheme (powers X^2, X^3, X^4, then Horner's rule in X^4 over blocks of
    four terms): 6 batched products instead of 16, half the time for the surrogate's 3 x 3 stacks, as accurate.
    """
    norm = float(np.max(np.abs(M).sum(axis=-1))) if M.size else 0.0
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    X = M / (2.0**squarings)
    eye = np.eye(M.shape[-1])
    X2 = X @ X
    X3, X4 = X2 @ X, X2 @ X2
    c = _TAYLOR

    def block(j: int) -> np.ndarray:  # the terms 4j .. 4j + 3 over X^4j
        return c[4 * j] * eye + c[4 * j + 1] * X + c[4 * j + 2] * X2 + c[4 * j + 3] * X3
    result = block(3) + c[16] * X4
    for j in (2, 1, 0):
        result = block(j) + X4 @ result
    for _ in range(squarings):
        result = result @ result
    return result


#: states up to which ``affine_scan`` multiplies its stacks entry by entry (NumPy's products and sums, in index
#: order) rather than by batched matmul: a 2 x 2 product is then 12 vector operations over the stack, 3x faster
#: than a BLAS call per matrix; at 4 states the 112 operations are slower than the calls (docs/benchmarks.md)
SMALL_STATES = 3


def _products(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B for stacks of small matrices (K, p, p), entry by entry (each one the same sum on every machine)."""
    p = A.shape[-1]
    out = np.empty(A.shape)
    for i in range(p):
        for j in range(p):
            acc = A[:, i, 0] * B[:, 0, j]
            for m in range(1, p):
                acc += A[:, i, m] * B[:, m, j]
            out[:, i, j] = acc
    return out


def _images(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A_k b_k for a stack of small matrices (K, p, p) and vectors (K, p), entry by entry."""
    p = A.shape[-1]
    out = np.empty(b.shape)
    for i in range(p):
        acc = A[:, i, 0] * b[:, 0]
        for m in range(1, p):
            acc += A[:, i, m] * b[:, m]
        out[:, i] = acc
    return out


def affine_scan(Phi: np.ndarray, g: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States x_0..x_{K-1} of x_{k+1} = Phi_k x_k + g_k from x_0 = x0, and x_K.

    A parallel prefix (Hillis-Steele) scan of the affine maps (Phi_k, g_k) with x0 folded into g_0: log2(K)
    rounds of batched compositions (A2, b2) o (A1, b1) = (A2 A1, A2 b1 + b2) instead of K Python iterations.
    With one transition for the whole block (a constant delay) the rounds are single matrix products. The maps
    are contractions (stable surrogates), so the products are well conditioned; the result agrees with the
    sequential recursion to rounding (tests).
    """
    K = len(Phi)
    if K == 0:
        return np.empty((0, len(x0))), x0.copy()
    b = g.copy()
    b[0] += Phi[0] @ x0
    shift = 1
    if np.all(Phi == Phi[0]):
        power = Phi[0].copy()  # Phi^shift
        while shift < K:
            b[shift:] += b[:-shift] @ power.T
            power = power @ power
            shift *= 2
    elif len(x0) <= SMALL_STATES:
        A = Phi.copy()
        while shift < K:
            A_later = A[shift:]
            b[shift:] += _images(A_later, b[:-shift])
            A[shift:] = _products(A_later, A[:-shift])
            shift *= 2
    else:
        A = Phi.copy()
        while shift < K:
            A_later = A[shift:]
            b[shift:] += np.einsum("kij,kj->ki", A_later, b[:-shift])
            A[shift:] = A_later @ A[:-shift]
            shift *= 2
    states = np.empty((K, len(x0)))
    states[0] = x0
    states[1:] = b[:-1]
    return states, b[-1].copy()
