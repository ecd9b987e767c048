"""HOSVD and convex hulls of TP models, checked against independent references.

References used (never the code's output recomputed):
- tensors built by hand from a known TP structure S(p) = sum_r w_r(p) S_r (weights chosen, vertices random);
- the SVD of a hand-built unfolding (eigenvalues of X^T X) and Eckart-Young for truncation;
- hand-computed SN / SNNN results (formulas in the comments);
- exact geometry: hat weights fill a triangle whose vertices are data points, so the minimum-volume and the
  close-to-normal simplex ARE that triangle; the family span{1, p, p^2} puts the grid on a parabolic arc,
  whose minimum-area enclosing triangle is known in closed form (below);
- two-column weights: the normal pair (1 - p, p) is the only normal hull of a segment.
"""

from __future__ import annotations

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.tp.hosvd import hosvd, rank, reconstruct
from testbed.tp.hull import cno, hull, mvs, ones_in_span, properties, sn, snnn, vertices

M = 137
P = np.linspace(0.0, 1.0, M)


def bernstein(p: np.ndarray) -> np.ndarray:
    return np.column_stack([(1 - p) ** 2, 2 * p * (1 - p), p**2])


def hats(p: np.ndarray) -> np.ndarray:
    """Piecewise-linear hats with nodes 0, 1/2, 1: every point lies on an edge of the weight triangle."""
    return np.column_stack([np.clip(1 - 2 * p, 0, None), 1 - np.abs(2 * p - 1), np.clip(2 * p - 1, 0, None)])


def vertex_systems(seed: int = 7, R: int = 3) -> np.ndarray:
    """Random [A | B] vertex systems with the paper's orders of magnitude (A ~ 1e3, B ~ 1e-3)."""
    rng = np.random.default_rng(seed)
    S = rng.normal(size=(R, 2, 3))
    S[:, :, :2] *= 1e3
    S[:, :, 2] *= 1e-3
    return S


def tp_tensor(W: np.ndarray, S: np.ndarray) -> np.ndarray:
    """S^D_i = sum_r W_ir S_r, by explicit loops."""
    SD = np.zeros((W.shape[0],) + S.shape[1:])
    for i in range(W.shape[0]):
        for r in range(W.shape[1]):
            SD[i] += W[i, r] * S[r]
    return SD


def impedance_family(p: np.ndarray) -> np.ndarray:
    """A(p) = [[-100, -2000 (1 + p)], [1, p^2]], B = [1, 0]^T: entries in span{1, p, p^2} (rank 3)."""
    SD = np.zeros((p.size, 2, 3))
    SD[:, 0, 0] = -100.0
    SD[:, 0, 1] = -2000.0 * (1.0 + p)
    SD[:, 0, 2] = 1.0
    SD[:, 1, 0] = 1.0
    SD[:, 1, 1] = p**2
    return SD


def smooth_rank6_family(p: np.ndarray) -> np.ndarray:
    """Generic smooth family (full rank 6): keeping 3 singular values leaves 1 outside span(U)."""
    SD = np.zeros((p.size, 2, 3))
    SD[:, 0, 0] = -100.0 * np.exp(-p)
    SD[:, 0, 1] = -2000.0 * np.cos(3 * p)
    SD[:, 0, 2] = np.sin(2 * p)
    SD[:, 1, 0] = 1.0 + 0.3 * p**3
    SD[:, 1, 1] = p**2
    SD[:, 1, 2] = np.exp(p) - 1
    return SD


def unfold_by_hand(SD: np.ndarray) -> np.ndarray:
    X = np.zeros((SD.shape[0], SD.shape[1] * SD.shape[2]))
    for i in range(SD.shape[0]):
        X[i] = [SD[i, a, b] for a in range(SD.shape[1]) for b in range(SD.shape[2])]
    return X


def hand_singular_values(SD: np.ndarray) -> np.ndarray:
    X = unfold_by_hand(SD)
    ev = np.linalg.eigvalsh(X.T @ X)[::-1]  # p x p Gram matrix: squares of the singular values
    return np.sqrt(np.clip(ev, 0, None))[: min(X.shape)]


def cost(W: np.ndarray) -> float:
    """CNO objective -sum_r log max_i W_ir (0 = normal)."""
    return float(-np.log(W.max(axis=0)).sum())


def simplex_volume(W: np.ndarray, coords: np.ndarray) -> float:
    """d-volume of the simplex whose barycentric coordinates are W, in the affine coordinates `coords` of the
    data points (vertices V solve coords = W V; Gram determinant of the edges)."""
    V = np.linalg.lstsq(W, coords, rcond=None)[0]
    E = V[1:] - V[0]
    d = E.shape[0]
    return float(np.sqrt(abs(np.linalg.det(E @ E.T))) / np.prod(np.arange(1, d + 1)))


def check_convex(W: np.ndarray, tol: float = 1e-9) -> None:
    pr = properties(W)
    assert pr.min_weight >= -tol
    assert pr.max_row_sum_error <= tol
    assert np.all(pr.column_max <= 1 + tol)


def same_columns(W: np.ndarray, Wref: np.ndarray, atol: float) -> np.ndarray:
    """Permutation perm with W[:, perm[r]] ~ Wref[:, r] (asserts it exists)."""
    perm = []
    for r in range(Wref.shape[1]):
        err = np.abs(W - Wref[:, [r]]).max(axis=0)
        perm.append(int(np.argmin(err)))
        assert err.min() <= atol, f"column {r} of the reference not found (best error {err.min():.3g})"
    assert sorted(perm) == list(range(W.shape[1]))
    return np.array(perm)


# ------------------------------------------------------------------------------------------------- HOSVD


def test_hosvd_of_known_tp_structure_has_rank_3_and_reconstructs():
    S = vertex_systems()
    SD = tp_tensor(bernstein(P), S)
    h = hosvd(SD)
    s_ref = hand_singular_values(SD)
    assert h.singular_values.shape == (6,)
    assert rank(h.singular_values, 1e-9 * s_ref[0]) == 3
    assert h.U.shape == (M, 3) and h.core.shape == (3, 2, 3)
    np.testing.assert_allclose(h.U.T @ h.U, np.eye(3), atol=1e-13)
    assert np.abs(reconstruct(h.core, h.U) - SD).max() <= 1e-12 * np.abs(SD).max()
    np.testing.assert_allclose(h.singular_values[:3], s_ref[:3], rtol=1e-10)
    assert np.all(h.singular_values[3:] <= 1e-12 * s_ref[0])


def test_singular_values_equal_svd_of_hand_unfolding_generic_tensor():
    SD = smooth_rank6_family(P)
    h = hosvd(SD)
    s_ref = hand_singular_values(SD)
    np.testing.assert_allclose(h.singular_values, s_ref, rtol=1e-6)  # Gram route: squares lose digits
    np.testing.assert_allclose(h.singular_values, np.linalg.svd(unfold_by_hand(SD), compute_uv=False), rtol=1e-12)
    assert np.all(np.diff(h.singular_values) <= 0)
    # fewer grid points than entries: min(M, n(n+1)) values
    assert hosvd(SD[:4]).singular_values.shape == (4,)


def test_truncation_error_is_eckart_young():
    S = vertex_systems()
    SD = tp_tensor(bernstein(P), S)
    s = np.linalg.svd(unfold_by_hand(SD), compute_uv=False)
    h2 = hosvd(SD, keep=2)
    err = np.linalg.norm(reconstruct(h2.core, h2.U) - SD)
    assert err == pytest.approx(s[2], rel=1e-9)
    # spectral norm of the unfolded error is the same third singular value
    E = unfold_by_hand(reconstruct(h2.core, h2.U) - SD)
    assert np.linalg.norm(E, 2) == pytest.approx(s[2], rel=1e-9)
    # generic tensor: keep 4 of 6
    SD6 = smooth_rank6_family(P)
    s6 = np.linalg.svd(unfold_by_hand(SD6), compute_uv=False)
    h4 = hosvd(SD6, keep=4)
    err4 = np.linalg.norm(reconstruct(h4.core, h4.U) - SD6)
    assert err4 == pytest.approx(np.sqrt(s6[4] ** 2 + s6[5] ** 2), rel=1e-7)


def test_tol_selects_singular_values_above_it():
    SD = smooth_rank6_family(P)
    s = np.linalg.svd(unfold_by_hand(SD), compute_uv=False)
    for k in (1, 3, 5):
        h = hosvd(SD, tol=np.sqrt(s[k - 1] * s[k]))  # geometric midpoint between s_k and s_{k+1}
        assert h.U.shape == (M, k)
    assert rank([3.0, 2.0, 1e-13, 0.0], 1e-10) == 2
    assert rank([3.0, 2.0, 1e-13, 0.0], 2.0) == 1


def test_reconstruct_is_the_tp_model_on_any_grid():
    S = vertex_systems()
    p = np.array([0.0, 0.123, 0.5, 0.987])
    out = reconstruct(S, bernstein(p))
    for i, pi in enumerate(p):
        expected = (1 - pi) ** 2 * S[0] + 2 * pi * (1 - pi) * S[1] + pi**2 * S[2]
        np.testing.assert_allclose(out[i], expected, rtol=1e-14, atol=1e-12)


# ---------------------------------------------------------------------------------------------------- SN


def _orthonormal(*cols: np.ndarray) -> np.ndarray:
    Q, _ = np.linalg.qr(np.column_stack(cols))
    return Q


def test_sn_in_span_keeps_columns_and_sums_to_one():
    rot = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    U = _orthonormal(np.ones(M), P, P**2) @ rot  # no column is constant
    assert ones_in_span(U)
    W = sn(U)
    assert W.shape == (M, 3)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-13)
    T = np.linalg.lstsq(U, W, rcond=None)[0]  # W = U T with a square, invertible T
    np.testing.assert_allclose(U @ T, W, atol=1e-13)
    assert np.linalg.cond(T) < 1e3


def test_sn_leaves_sum_normalised_weights_unchanged():
    Wtrue = hats(P)
    np.testing.assert_allclose(sn(Wtrue), Wtrue, atol=1e-14)


def test_sn_appends_column_when_one_is_outside_the_span():
    U = _orthonormal(P, P**2)  # every function vanishes at p = 0: 1 is not in the span
    assert not ones_in_span(U)
    W = sn(U)
    assert W.shape == (M, 3)
    np.testing.assert_array_equal(W[:, :2], U)
    np.testing.assert_allclose(W[:, 2], 1.0 - U[:, 0] - U[:, 1], atol=0)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-14)


def test_sn_tolerance_decides_near_span():
    # 1 is in span{1 + 1e-7 p^3, p, p^2} only up to a residual of about 1e-7 (RMS)
    U = _orthonormal(1 + 1e-7 * P**3, P, P**2)
    assert not ones_in_span(U, tol=1e-10)
    assert ones_in_span(U, tol=1e-6)
    assert sn(U, tol=1e-10).shape == (M, 4)
    assert sn(U, tol=1e-6).shape == (M, 3)


# -------------------------------------------------------------------------------------------------- SNNN


def test_snnn_hand_checked_c1_branch():
    # rows sum to one, so SN is the identity. n = 2: umin = -0.5, umax = max(1.5, 2/2) = 1.5,
    # c1 = 1/(1 + 2*0.5) = 0.5, c2 = 1/(1 - 2*1.5) = -0.5; c1 < -c2 is false -> c = 0.5, d = (1 - 0.5)/2 = 0.25.
    # W = U (d 1 1^T + c I) = 0.5 U + 0.25 (rows sum to one).
    U = np.array([[1.5, -0.5], [0.5, 0.5], [-0.2, 1.2]])
    expected = np.array([[1.0, 0.0], [0.5, 0.5], [0.15, 0.85]])
    np.testing.assert_allclose(snnn(U), expected, atol=1e-14)


def test_snnn_hand_checked_c2_branch():
    # n = 3: umin = -0.5 -> c1 = 1/(1 + 1.5) = 0.4; umax = max(0.75, 2/3) = 0.75 -> c2 = 1/(1 - 2.25) = -0.8.
    # c1 = 0.4 < -c2 = 0.8 -> c = -0.8, d = (1 + 0.8)/3 = 0.6; W = -0.8 U + 0.6.
    U = np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5], [-0.5, 0.75, 0.75]])
    expected = np.array([[0.2, 0.2, 0.6], [0.6, 0.2, 0.2], [0.2, 0.6, 0.2], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(snnn(U), expected, atol=1e-14)


def test_snnn_is_convex_on_hosvd_output():
    for SD in (impedance_family(P), tp_tensor(bernstein(P), vertex_systems())):
        W = snnn(hosvd(SD).U)
        check_convex(W, 1e-12)


# ------------------------------------------------------------------------------------------ CNO and MVS


def test_hulls_recover_the_triangle_of_hat_weights():
    """The data contain the three vertices of the weight triangle: both the minimum-volume and the
    close-to-normal enclosing simplex are that triangle, so the hat weights come back exactly."""
    S = vertex_systems(11)
    SD = tp_tensor(hats(P), S)
    U = hosvd(SD).U
    for W in (mvs(U), cno(U, seed=0)):
        check_convex(W)
        perm = same_columns(W, hats(P), atol=1e-9)
        np.testing.assert_allclose(properties(W).column_max, 1.0, atol=1e-9)
        np.testing.assert_allclose(vertices(SD, W)[perm], S, rtol=1e-8, atol=1e-6 * np.abs(S).max())


def test_mvs_of_parabolic_arc_is_the_analytic_minimum_triangle():
    """Grid points (p, p^2), p in [0, 1]: the minimum-area enclosing triangle has one side on the chord y = x
    and two sides tangent at p = 1/2 -+ t; area (1 + 4t^2)^2 / (32 t) is least at t^2 = 1/12, giving the
    vertices (1/2 -+ 1/sqrt(3)) (1, 1) and (1/2, 1/6), area sqrt(12)/18, and weight maxima 1/2 + sqrt(3)/4
    (at p = 0 and p = 1) and 3/4 (at p = 1/2). Affine maps keep all of this, so it holds in U's coordinates."""
    p = np.linspace(0.0, 1.0, 1001)
    W = mvs(hosvd(impedance_family(p)).U)
    check_convex(W)
    coords = np.column_stack([p, p**2])
    assert simplex_volume(W, coords) == pytest.approx(np.sqrt(12) / 18, rel=1e-5)
    V = np.linalg.lstsq(W, coords, rcond=None)[0]
    V = V[np.argsort(V[:, 0])]
    a = 1 / np.sqrt(3)
    np.testing.assert_allclose(V, [[0.5 - a, 0.5 - a], [0.5, 1 / 6], [0.5 + a, 0.5 + a]], atol=1e-3)
    top = 0.5 + np.sqrt(3) / 4
    np.testing.assert_allclose(np.sort(properties(W).column_max), [0.75, top, top], atol=1e-3)


def test_cno_and_mvs_on_impedance_family():
    U = hosvd(impedance_family(P)).U  # the realistic case: M = 137, r = 3
    W_snnn, W_mvs, W_cno = snnn(U), mvs(U), cno(U, seed=0)
    coords = np.column_stack([P, P**2])
    for W in (W_mvs, W_cno):
        check_convex(W)
        assert W.shape == (M, 3)
    # measured: CNO column maxima 0.929, 0.757, 0.929; MVS 0.934, 0.748, 0.934; SNNN 0.70, 0.65, 0.48
    assert np.all(properties(W_cno).column_max >= 0.75)
    assert np.sort(properties(W_cno).column_max)[1:].min() >= 0.9
    # CNO must do better on its own objective than the MVS hull (a feasible point) and the Bernstein
    # control triangle (the generating simplex of these points, cost log 2), and strictly improve on MVS
    assert cost(W_cno) < cost(W_mvs) - 1e-4
    assert cost(W_cno) < np.log(2)
    # MVS: the smallest of all enclosing simplices at hand
    v_mvs = simplex_volume(W_mvs, coords)
    assert v_mvs <= simplex_volume(W_snnn, coords)
    assert v_mvs <= simplex_volume(W_cno, coords)
    assert v_mvs <= simplex_volume(bernstein(P), coords)  # control triangle: area 1/4
    assert simplex_volume(bernstein(P), coords) == pytest.approx(0.25, rel=1e-12)


def test_cno_is_reproducible_and_mvs_deterministic():
    U = hosvd(impedance_family(P)).U
    np.testing.assert_array_equal(cno(U, seed=5), cno(U, seed=5))
    np.testing.assert_array_equal(mvs(U), mvs(U))
    # other seeds reach the same optimum on this simple case
    assert cost(cno(U, seed=6)) == pytest.approx(cost(cno(U, seed=5)), abs=1e-6)


def test_four_vertex_hull_after_sn_appends_a_column():
    SD = smooth_rank6_family(P)
    U = hosvd(SD, keep=3).U
    assert not ones_in_span(U)
    W_snnn, W_mvs, W_cno = snnn(U), mvs(U), cno(U, seed=1)
    for W in (W_snnn, W_mvs, W_cno):
        assert W.shape == (M, 4)
        check_convex(W)
    assert simplex_volume(W_mvs, U) <= simplex_volume(W_snnn, U)
    assert simplex_volume(W_mvs, U) <= simplex_volume(W_cno, U)
    assert cost(W_cno) <= cost(W_mvs) + 1e-12
    # measured: CNO 0.93, 0.68, 0.67, 0.94; MVS 0.92, 0.68, 0.69, 0.91
    assert np.all(properties(W_cno).column_max >= 0.6)
    assert np.all(properties(W_mvs).column_max >= 0.6)


def test_two_columns_closed_form_is_exactly_normal():
    U = _orthonormal(np.ones(M), P)  # span{1, p}: the only normal hull is (1 - p, p)
    for W in (cno(U, seed=0), mvs(U), hull(U, "cno")):
        np.testing.assert_allclose(W, np.column_stack([1 - P, P]), atol=1e-12)
        np.testing.assert_allclose(properties(W).column_max, 1.0, atol=1e-14)
    # one non-constant column: SN appends 1 - u, the extremes become the vertices
    u = np.sin(3 * P)[:, None]
    W = cno(u, seed=0)
    assert W.shape == (M, 2)
    check_convex(W, 1e-12)
    np.testing.assert_allclose(properties(W).column_max, 1.0, atol=1e-12)
    np.testing.assert_allclose(W.min(axis=0), 0.0, atol=1e-12)


# ----------------------------------------------------------------------------------- vertices, properties


def test_vertex_systems_reproduce_every_slice():
    S = vertex_systems()
    SD = tp_tensor(bernstein(P), S)
    U = hosvd(SD).U
    for kind in ("snnn", "cno", "mvs"):
        W = hull(U, kind, seed=2)
        Sr = vertices(SD, W)
        assert Sr.shape == (3, 2, 3)
        recon = np.einsum("ir,rab->iab", W, Sr)
        assert np.abs(recon - SD).max() <= 1e-10 * np.abs(SD).max(), kind
    # with the generating weights, the generating vertices come back
    np.testing.assert_allclose(vertices(SD, bernstein(P)), S, rtol=1e-9, atol=1e-9 * np.abs(S).max())


def test_vertex_systems_of_truncated_model_reproduce_to_truncation_error():
    SD = smooth_rank6_family(P)
    s = np.linalg.svd(unfold_by_hand(SD), compute_uv=False)
    U = hosvd(SD, keep=3).U
    W = mvs(U)
    recon = np.einsum("ir,rab->iab", W, vertices(SD, W))
    # span(W) = span(U, 1) contains span(U): the error is at most the discarded singular values
    assert np.linalg.norm(recon - SD) <= np.sqrt((s[3:] ** 2).sum()) * (1 + 1e-9)


def test_properties_hand_computed():
    pr = properties(np.array([[0.2, 0.7], [1.0, 0.0], [0.6, 0.4]]))
    assert pr.min_weight == 0.0
    assert pr.max_row_sum_error == pytest.approx(0.1)
    np.testing.assert_array_equal(pr.column_max, [1.0, 0.7])


# ------------------------------------------------------------------------------------------- bad input


def test_bad_input_raises_config_error():
    SD = tp_tensor(bernstein(P), vertex_systems())
    with pytest.raises(ConfigError, match="keep"):
        hosvd(SD, keep=4)  # rank is 3
    with pytest.raises(ConfigError, match="keep"):
        hosvd(SD, keep=0)
    with pytest.raises(ConfigError, match="tol"):
        hosvd(SD, tol=-1.0)
    with pytest.raises(ConfigError, match="tol"):
        hosvd(SD, tol=0.0)  # would keep rounding-noise singular values
    bad = SD.copy()
    bad[17, 1, 2] = np.nan
    with pytest.raises(ConfigError, match=r"SD: 1 non-finite entries \(first at index \(17, 1, 2\)\)"):
        hosvd(bad)
    with pytest.raises(ConfigError, match="SD"):
        vertices(bad, bernstein(P))
    with pytest.raises(ConfigError, match="SD"):
        hosvd(SD[:, :, 0])
    U = hosvd(SD).U
    with pytest.raises(ConfigError, match="kind"):
        hull(U, "cnO")
    with pytest.raises(ConfigError, match="U"):
        mvs(np.column_stack([U, U[:, 0]]))  # dependent columns
    with pytest.raises(ConfigError, match="W"):
        vertices(SD, bernstein(P)[:-1])
    with pytest.raises(ConfigError, match="seed"):
        cno(U, seed=-1)
