"""Discretization of linear parameter-varying models over a trace: batched matrix exponentials (the zero-order-hold
transitions of many frozen models at once) and the affine scan that chains them (states of x_{k+1} = Phi_k x_k + g_k).
Shared by the surrogate (``testbed.online.surrogate``) and the structured model builder (``testbed.tp.structured``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["affine_scan", "expm_batch"]


def expm_batch(M: np.ndarray) -> np.ndarray:
    """expm of a stack of small matrices (K, p, p): scaling and squaring with a degree-16 Taylor polynomial.

    Used for whole traces, where scipy's per-matrix overhead dominates; agrees with scipy.linalg.expm to ~1e-14
    (tests). Scaling brings every norm below 1/4, where 16 terms leave a remainder below 1e-20.
    """
    norm = float(np.max(np.abs(M).sum(axis=-1))) if M.size else 0.0
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    X = M / (2.0**squarings)
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    result, term = eye.copy(), eye.copy()
    for k in range(1, 17):
        term = term @ X / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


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
