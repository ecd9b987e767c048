"""The batched discretization of ``testbed.tp.lti`` against independent references: scipy's matrix exponential
and the affine recursion stepped one sample at a time."""

import math

import numpy as np
import pytest
import scipy.linalg

from testbed.tp import lti


@pytest.mark.parametrize("p", [1, 2, 3, 7])
@pytest.mark.parametrize("scale", [0.05, 1.0, 5.0])
def test_the_batched_exponential_is_scipys(p, scale):
    # norms from below the scaling threshold (no squaring) to about 2^5 of it, the range of a control step's
    # M dt; relative to the largest entry, the error of s squarings grows like 2^s u (u = 1.1e-16)
    rng = np.random.default_rng(p)
    M = rng.normal(size=(64, p, p)) * scale / p
    mine = lti.expm_batch(M)
    ref = np.array([scipy.linalg.expm(m) for m in M])
    norm = np.abs(M).sum(axis=-1).max()  # the batch's infinity norm, which sets the squarings s
    squarings = max(0, math.ceil(math.log2(norm / 0.25)))
    bound = 200 * np.finfo(float).eps / 2 * 2.0**squarings
    assert np.max(np.abs(mine - ref) / np.maximum(np.abs(ref).max(axis=(1, 2)), 1.0)[:, None, None]) < bound


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_the_affine_scan_is_the_recursion_stepped_sample_by_sample(n):
    # up to SMALL_STATES states the scan multiplies entry by entry, above by batched products: both must be the
    # recursion x_{k+1} = Phi_k x_k + g_k to rounding (contractions: the error stays near the unit roundoff)
    rng = np.random.default_rng(10 + n)
    K = 777  # not a power of two: the scan's last round is partial
    Phi = rng.normal(size=(K, n, n))
    Phi *= 0.9 / np.abs(np.linalg.eigvals(Phi)).max(axis=1)[:, None, None]  # spectral radius 0.9 each
    Phi /= np.maximum(np.linalg.norm(Phi, 2, axis=(1, 2)), 1.0)[:, None, None]  # and norm <= 1: contractions
    g, x0 = rng.normal(size=(K, n)), rng.normal(size=n)
    states, end = lti.affine_scan(Phi, g, x0)
    x, ref = x0.copy(), []
    for k in range(K):
        ref.append(x.copy())
        x = Phi[k] @ x + g[k]
    assert np.max(np.abs(states - np.array(ref))) < 1e-13 * max(1.0, np.abs(ref).max())
    assert np.max(np.abs(end - x)) < 1e-13 * max(1.0, np.abs(x).max())


def test_entry_by_entry_products_are_the_matrix_products():
    rng = np.random.default_rng(3)
    for p in (1, 2, 3):
        A, B, b = rng.normal(size=(50, p, p)), rng.normal(size=(50, p, p)), rng.normal(size=(50, p))
        assert np.allclose(lti._products(A, B), A @ B, rtol=0, atol=1e-14)
        assert np.allclose(lti._images(A, b), np.einsum("kij,kj->ki", A, b), rtol=0, atol=1e-14)
