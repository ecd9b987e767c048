"""Tests of testbed.identify against independent references: known systems, hand-computed ZOH pairs, theory."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from scipy.signal import cont2discrete, lfilter

from testbed.errors import ConfigError, IdentificationError
from testbed.ident.identify import (
    OEModel,
    arx,
    continuous_model,
    d2c,
    discrete_model,
    nrmse_fit,
    oe,
)

TS = 1e-3  # s
N = 2000


def _poly(roots) -> np.ndarray:
    """Monic polynomial coefficients without the leading 1."""
    return np.real(np.poly(roots))[1:]


# known discrete systems, nk = 1: y = (b1 q^-1 + b2 q^-2) / (1 + f1 q^-1 + f2 q^-2) u
COMPLEX = dict(b=np.array([1e-3, 5e-4]), f=_poly([0.97 + 0.02j, 0.97 - 0.02j]))  # f = [-1.94, 0.9413]
REAL = dict(b=np.array([2e-3, -1e-3]), f=_poly([0.995, 0.9]))  # f = [-1.895, 0.8955]


def _binary(n: int, seed: int = 0) -> np.ndarray:
    """Random binary (PRBS-like) input, +-1."""
    return np.sign(np.random.default_rng(seed).standard_normal(n))


def _response(b, f, u, nk=1) -> np.ndarray:
    """Output of the difference equation y(t) = -sum f_i y(t-i) + sum b_i u(t-nk-i+1), written out by hand."""
    y = np.zeros(len(u))
    for t in range(len(u)):
        acc = 0.0
        for i, fi in enumerate(f, start=1):
            if t - i >= 0:
                acc -= fi * y[t - i]
        for i, bi in enumerate(b):
            if t - nk - i >= 0:
                acc += bi * u[t - nk - i]
        y[t] = acc
    return y


# ------------------------------------------------------------------------------------------------- the model


def test_simulate_matches_hand_written_difference_equation():
    u = _binary(200, seed=3)
    model = OEModel(b=[0.3, -0.1, 0.05], f=[-1.2, 0.5], nk=2, Ts=TS)
    np.testing.assert_allclose(model.simulate(u), _response([0.3, -0.1, 0.05], [-1.2, 0.5], u, nk=2), atol=1e-13)


def test_model_properties_and_immutability():
    model = OEModel(b=COMPLEX["b"], f=COMPLEX["f"], nk=1, Ts=TS)
    assert (model.nb, model.nf) == (2, 2)
    np.testing.assert_allclose(np.sort_complex(model.poles), [0.97 - 0.02j, 0.97 + 0.02j], atol=1e-12)
    np.testing.assert_allclose(model.f, [-1.94, 0.9413], atol=1e-15)
    assert model.stable
    assert not OEModel(b=[1.0], f=[-1.01], nk=1, Ts=TS).stable
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.nk = 2
    with pytest.raises(ValueError):
        model.b[0] = 1.0
    assert math.isnan(model.fit_percent) and not model.converged


# ------------------------------------------------------------------------------------------ exact recovery


@pytest.mark.parametrize("system", [COMPLEX, REAL], ids=["complex-poles", "real-poles"])
def test_exact_recovery_cold_start(system):
    u = _binary(N)
    y = lfilter(np.r_[0.0, system["b"]], np.r_[1.0, system["f"]], u)
    model = oe(y, u, 2, 2, 1, TS)
    np.testing.assert_allclose(model.b, system["b"], rtol=1e-8, atol=0)
    np.testing.assert_allclose(model.f, system["f"], rtol=0, atol=1e-10)
    assert model.converged and model.stable
    assert model.fit_percent == pytest.approx(100.0, abs=1e-6)
    assert model.loss < 1e-20
    assert (model.nk, model.Ts) == (1, TS)


@pytest.mark.parametrize("system", [COMPLEX, REAL], ids=["complex-poles", "real-poles"])
def test_exact_recovery_from_perturbed_warm_start(system):
    u = _binary(N, seed=1)
    y = lfilter(np.r_[0.0, system["b"]], np.r_[1.0, system["f"]], u)
    start = (system["b"] * np.array([1.3, 0.7]), system["f"] + np.array([0.004, -0.004]))
    assert np.all(np.abs(np.roots(np.r_[1.0, start[1]])) < 1)  # a stable but clearly wrong start
    model = oe(y, u, 2, 2, 1, TS, init=start)
    np.testing.assert_allclose(model.b, system["b"], rtol=1e-8, atol=0)
    np.testing.assert_allclose(model.f, system["f"], rtol=0, atol=1e-10)
    assert model.converged and model.iterations > 1
    # a neighbouring model as the warm start
    neighbour = OEModel(b=start[0], f=start[1], nk=1, Ts=TS)
    again = oe(y, u, 2, 2, 1, TS, init=neighbour)
    np.testing.assert_allclose(again.f, system["f"], rtol=0, atol=1e-10)


def test_unstable_start_is_reflected_and_still_converges():
    u = _binary(N, seed=2)
    y = lfilter(np.r_[0.0, REAL["b"]], np.r_[1.0, REAL["f"]], u)
    unstable = _poly([1.05, 0.9])  # reflected to 1/1.05 = 0.952: simulating from 1.05 would grow 1.05^2000
    model = oe(y, u, 2, 2, 1, TS, init=(REAL["b"], unstable))
    np.testing.assert_allclose(model.f, REAL["f"], rtol=0, atol=1e-10)
    assert model.converged


def test_direct_feedthrough_nk0_and_longer_delay():
    u = _binary(N, seed=4)
    b, f = np.array([0.4, -0.2, 0.1]), _poly([0.8, 0.5])
    for nk in (0, 3):
        y = lfilter(np.r_[np.zeros(nk), b], np.r_[1.0, f], u)
        model = oe(y, u, 3, 2, nk, TS)
        np.testing.assert_allclose(model.b, b, atol=1e-10)
        np.testing.assert_allclose(model.f, f, atol=1e-10)


def test_unstable_result_is_reported_not_converged():
    """An unstable data-generating F: the estimate is right but flagged (converged False, stable False)."""
    u = _binary(300, seed=1)
    f_true = _poly([1.005, 0.9])
    y = lfilter([0.0, 0.01, 0.005], np.r_[1.0, f_true], u)
    model = oe(y, u, 2, 2, 1, TS)
    np.testing.assert_allclose(model.f, f_true, atol=1e-8)
    assert not model.stable
    assert not model.converged
    assert model.fit_percent == pytest.approx(100.0, abs=1e-6)


def test_arx_is_exact_on_arx_data():
    u = _binary(N, seed=5)
    e = 0.01 * np.random.default_rng(6).standard_normal(N)
    a_true, b_true = np.array([-1.5, 0.7]), np.array([1.0, 0.5])
    y_noise_free = lfilter(np.r_[0.0, b_true], np.r_[1.0, a_true], u)
    a, b = arx(y_noise_free, u, 2, 2, 1)
    np.testing.assert_allclose(a, a_true, atol=1e-12)
    np.testing.assert_allclose(b, b_true, atol=1e-12)
    # equation-error (ARX) noise: least squares is consistent, the error is of order sigma / sqrt(N)
    a, b = arx(lfilter(np.r_[0.0, b_true], np.r_[1.0, a_true], u) + lfilter([1.0], np.r_[1.0, a_true], e), u, 2, 2, 1)
    np.testing.assert_allclose(a, a_true, atol=5e-3)


# ------------------------------------------------------------------- static-gain constraint and p-norms

# a third-order system seen through a second-order model: the fit is a compromise, so criteria differ
THIRD = dict(b=np.array([1e-3, 5e-4, 2e-4]), f=_poly([0.97 + 0.02j, 0.97 - 0.02j, 0.5]))


def _gain(b, f) -> float:
    return float(np.sum(b) / (1.0 + np.sum(f)))


def _misspecified(seed: int = 11, n: int = 600):
    u = np.repeat(_binary(n // 50, seed=seed), 50)  # held bits, as the transform's excitation
    return lfilter(np.r_[0.0, THIRD["b"]], np.r_[1.0, THIRD["f"]], u), u


def test_static_gain_constraint_is_exact_and_keeps_exact_recovery():
    u = _binary(N, seed=5)
    y = lfilter(np.r_[0.0, REAL["b"]], np.r_[1.0, REAL["f"]], u)
    truth = _gain(REAL["b"], REAL["f"])  # 1e-3 / 0.0005 = 2, by hand
    assert truth == pytest.approx(2.0, rel=1e-12)
    model = oe(y, u, 2, 2, 1, TS, static_gain=truth)
    np.testing.assert_allclose(model.b, REAL["b"], rtol=1e-8)
    np.testing.assert_allclose(model.f, REAL["f"], atol=1e-10)
    wrong = oe(y, u, 2, 2, 1, TS, static_gain=1.1 * truth)  # a wrong gain is imposed, not ignored
    assert _gain(wrong.b, wrong.f) == pytest.approx(1.1 * truth, rel=1e-12)
    assert wrong.loss > 1e-10 and wrong.converged


def test_constrained_fit_is_the_constrained_least_squares_optimum():
    """Against Nelder-Mead on another elimination of the constraint B(1) = gain F(1): f2 = B(1)/gain - 1 - f1."""
    y, u = _misspecified()
    gain = 0.9 * _gain(THIRD["b"], THIRD["f"])
    model = oe(y, u, 2, 2, 1, TS, static_gain=gain)
    free = oe(y, u, 2, 2, 1, TS)

    def full(z):
        b1, b2, f1 = z * np.r_[free.b, free.f[0]]  # z = 1: the free fit, with f2 from the constraint
        return np.array([b1, b2]), np.array([f1, (b1 + b2) / gain - 1.0 - f1])

    def loss(z):
        b, f = full(z)
        if np.any(np.abs(np.roots(np.r_[1.0, f])) >= 1):
            return math.inf
        return float(np.mean((y - lfilter(np.r_[0.0, b], np.r_[1.0, f], u)) ** 2)) / free.loss

    reference = scipy.optimize.minimize(loss, np.ones(3), method="Nelder-Mead",
                                        options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 20000, "maxfev": 20000})
    b_ref, f_ref = full(reference.x)
    assert model.loss <= reference.fun * free.loss * (1 + 1e-6)
    np.testing.assert_allclose(np.r_[model.b, model.f], np.r_[b_ref, f_ref], rtol=1e-4)
    assert model.loss > free.loss  # a constraint the free optimum does not meet costs fit


def test_p_norm_fit_is_the_p_norm_optimum():
    """norm = 4 minimises sum e^4 (checked against Nelder-Mead on that criterion), which the least-squares fit
    does not: each fit is best in its own criterion."""
    y, u = _misspecified(seed=12)
    l2 = oe(y, u, 2, 2, 1, TS)
    l4 = oe(y, u, 2, 2, 1, TS, norm=4)

    def criterion(b, f, p):
        if np.any(np.abs(np.roots(np.r_[1.0, f])) >= 1):
            return math.inf
        return float(np.sum(np.abs(y - lfilter(np.r_[0.0, b], np.r_[1.0, f], u)) ** p))

    scale = np.abs(np.r_[l2.b, l2.f])
    reference = scipy.optimize.minimize(
        lambda z: criterion(z[:2] * scale[:2], z[2:] * scale[2:], 4) / criterion(l2.b, l2.f, 4), np.ones(4),
        method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-15, "maxiter": 20000, "maxfev": 20000})
    best = criterion(reference.x[:2] * scale[:2], reference.x[2:] * scale[2:], 4)
    assert criterion(l4.b, l4.f, 4) <= best * (1 + 1e-6)
    assert criterion(l4.b, l4.f, 4) < 0.99 * criterion(l2.b, l2.f, 4)
    assert criterion(l2.b, l2.f, 2) < criterion(l4.b, l4.f, 2)
    assert l4.converged and l4.loss == pytest.approx(criterion(l4.b, l4.f, 2) / len(y), rel=1e-9)
    # on exact data every norm finds the system itself
    u = _binary(N, seed=6)
    exact = oe(lfilter(np.r_[0.0, COMPLEX["b"]], np.r_[1.0, COMPLEX["f"]], u), u, 2, 2, 1, TS, norm=4)
    np.testing.assert_allclose(exact.f, COMPLEX["f"], atol=1e-8)


# ------------------------------------------------------------------------------------------------ noise


def _asymptotic_std(b, f, u, sigma) -> np.ndarray:
    """Standard deviations of the OE estimate from theory, P = sigma^2 (Psi^T Psi)^-1, with the sensitivity
    Psi = d y_hat / d theta by central finite differences of the simulation (not the code's Jacobian)."""
    theta = np.r_[b, f]

    def sim(th):
        return lfilter(np.r_[0.0, th[:2]], np.r_[1.0, th[2:]], u)

    psi = np.empty((len(u), 4))
    for k in range(4):
        h = 1e-7 * max(abs(theta[k]), 1e-3)
        step = np.zeros(4)
        step[k] = h
        psi[:, k] = (sim(theta + step) - sim(theta - step)) / (2 * h)
    return np.sqrt(np.diag(sigma**2 * np.linalg.inv(psi.T @ psi)))


def _noisy_estimates(n: int, seeds, sigma: float):
    b, f = COMPLEX["b"], COMPLEX["f"]
    u = _binary(n, seed=100)
    y0 = lfilter(np.r_[0.0, b], np.r_[1.0, f], u)
    oe_est, arx_est = [], []
    for seed in seeds:
        y = y0 + sigma * np.random.default_rng(seed).standard_normal(n)
        model = oe(y, u, 2, 2, 1, TS)
        assert model.converged
        oe_est.append(np.r_[model.b, model.f])
        a_arx, b_arx = arx(y, u, 2, 2, 1)
        arx_est.append(np.r_[b_arx, a_arx])
    return np.array(oe_est), np.array(arx_est), _asymptotic_std(b, f, u, sigma)


def test_consistency_under_white_output_noise_and_arx_bias():
    truth = np.r_[COMPLEX["b"], COMPLEX["f"]]
    sigma = 0.05  # the noise-free output std is about 0.12: noise at 40 % of the signal amplitude
    seeds = range(40)
    est, est_arx, std = _noisy_estimates(N, seeds, sigma)
    k = len(seeds)
    # unbiased: the mean is within 4 standard errors of the truth
    assert np.all(np.abs(est.mean(axis=0) - truth) < 4 * std / math.sqrt(k))
    # efficient: the spread matches the Cramer-Rao (asymptotic) standard deviation (measured 0.78 .. 0.87)
    ratio = est.std(axis=0, ddof=1) / std
    assert np.all((ratio > 0.5) & (ratio < 1.5)), ratio
    # plain ARX under the same noise is biased by many standard errors (poles near z = 1)
    arx_bias = np.abs(est_arx.mean(axis=0) - truth)
    assert np.all(arx_bias[2:] > 50 * std[2:]), (arx_bias, std)
    assert np.all(arx_bias[2:] > 0.05)
    # four times the data halves the error (1 / sqrt(N); measured ratios 0.55 .. 0.68); ARX stays biased
    est4, est_arx4, std4 = _noisy_estimates(4 * N, seeds, sigma)
    rms = np.sqrt(np.mean((est - truth) ** 2, axis=0))
    rms4 = np.sqrt(np.mean((est4 - truth) ** 2, axis=0))
    assert np.all(rms4 / rms < 0.8), rms4 / rms
    assert np.all(np.abs(est4.mean(axis=0) - truth) < 4 * std4 / math.sqrt(k))
    assert np.all(np.abs(est_arx4.mean(axis=0) - truth)[2:] > 0.05)


def test_fit_and_loss_statistics_under_noise():
    b, f = COMPLEX["b"], COMPLEX["f"]
    u = _binary(N, seed=7)
    y0 = lfilter(np.r_[0.0, b], np.r_[1.0, f], u)
    sigma = 0.05
    e = sigma * np.random.default_rng(8).standard_normal(N)
    y = y0 + e
    model = oe(y, u, 2, 2, 1, TS)
    # OE minimises ||y - y_hat||: it fits at least as well as the true system, by about sigma^2 p / N
    truth_fit = 100 * (1 - np.linalg.norm(e) / np.linalg.norm(y - y.mean()))
    assert truth_fit <= model.fit_percent < truth_fit + 0.5
    gain = np.mean(e**2) - model.loss
    assert 0 <= gain < 10 * sigma**2 * 4 / N
    assert model.loss == pytest.approx(np.mean((y - model.simulate(u)) ** 2), rel=1e-12)


def test_nrmse_fit_hand_values():
    # mean 2, ||y - mean|| = sqrt(2), ||y - y_hat|| = 1
    assert nrmse_fit([1.0, 2.0, 3.0], [1.0, 2.0, 4.0]) == pytest.approx(100 * (1 - 1 / math.sqrt(2)))
    assert nrmse_fit([1.0, 2.0, 3.0], [2.0, 2.0, 2.0]) == pytest.approx(0.0)
    assert nrmse_fit([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) == 100.0


def test_warm_start_needs_few_iterations():
    """A neighbour's model is a start within a few Gauss-Newton steps of the optimum: fewer Jacobian evaluations
    than the cold (IV) start, and the same optimum. (The time per call is measured by
    benchmarks/bench_identify.py, warm against cold, side by side.)"""
    u = _binary(N, seed=9)
    y = lfilter(np.r_[0.0, COMPLEX["b"]], np.r_[1.0, COMPLEX["f"]], u)
    y = y + 0.05 * np.random.default_rng(10).standard_normal(N)
    neighbour = (COMPLEX["b"] * 1.1, COMPLEX["f"] + np.array([0.002, -0.002]))
    warm = oe(y, u, 2, 2, 1, TS, init=neighbour)
    cold = oe(y, u, 2, 2, 1, TS)
    assert warm.converged and cold.converged
    assert warm.iterations <= 10
    np.testing.assert_allclose(np.r_[warm.b, warm.f], np.r_[cold.b, cold.f], rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("static_gain", [None, 2.0])
def test_criterion_jacobian_is_the_derivative_of_the_simulation(static_gain):
    """The analytic Jacobian of the OE criterion (filtered signals, through the static-gain elimination) against
    central differences of a simulation written independently (lfilter of B q^-1 / F with b_nb from the
    constraint), at a point that is not the cached one and at one that is."""
    from testbed.ident.identify import _OECriterion

    u = _binary(400, seed=13)
    y = lfilter(np.r_[0.0, REAL["b"]], np.r_[1.0, REAL["f"]], u)
    criterion = _OECriterion(y, u, 2, 2, 1, static_gain)
    theta = np.array([2.1e-3, -1.88, 0.89]) if static_gain else np.array([2.1e-3, -0.9e-3, -1.88, 0.89])

    def simulate(th):
        f = th[-2:]
        b = np.r_[th[0], static_gain * (1 + f.sum()) - th[0]] if static_gain else th[:2]
        return lfilter(np.r_[0.0, b], np.r_[1.0, f], u)

    numeric = np.empty((len(u), theta.size))
    for k in range(theta.size):
        h = 1e-6 * max(abs(theta[k]), 1e-3)
        step = np.zeros(theta.size)
        step[k] = h
        numeric[:, k] = (simulate(theta + step) - simulate(theta - step)) / (2 * h)
    scale = np.max(np.abs(numeric), axis=0)
    fresh = criterion.jacobian(theta)  # nothing cached at theta yet
    np.testing.assert_allclose(fresh / scale, numeric / scale, atol=1e-6)
    np.testing.assert_allclose(criterion.residual(theta), simulate(theta) - y, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(criterion.jacobian(theta), fresh)  # the cached simulation gives the same


# ----------------------------------------------------------------------------------------------------- d2c


def test_d2c_inverts_zoh_of_hand_system():
    ac = np.array([[-100.0, -2000.0], [1.0, 0.0]])
    bc = np.array([[1.0], [0.0]])
    ad, bd, _, _, _ = cont2discrete((ac, bc, np.eye(2), np.zeros((2, 1))), TS, method="zoh")
    a_back, b_back = d2c(ad, bd, TS)
    np.testing.assert_allclose(a_back, ac, atol=1e-8)
    np.testing.assert_allclose(b_back, bc, atol=1e-10)
    # the same through the augmented-matrix exponential, with a 1-D B and a longer sample time
    m = scipy.linalg.expm(np.block([[ac, bc], [np.zeros((1, 3))]]) * 0.01)
    a_back, b_back = d2c(m[:2, :2], m[:2, 2], 0.01)
    assert b_back.shape == (2,)
    np.testing.assert_allclose(a_back, ac, atol=1e-7)
    np.testing.assert_allclose(b_back, bc[:, 0], atol=1e-10)


def test_closed_form_2x2_logarithm_by_hand():
    """The n = 2 fast path of d2c against logarithms known in closed form, and scipy's logm elsewhere."""
    from testbed.ident.identify import _log2x2

    np.testing.assert_allclose(_log2x2(np.diag([math.exp(-1), math.exp(-2)])), np.diag([-1.0, -2.0]), atol=1e-15)
    theta, r = 0.3, 0.9  # a scaled rotation: log = log(r) I + theta J
    rot = r * np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    np.testing.assert_allclose(_log2x2(rot), [[math.log(r), -theta], [theta, math.log(r)]], atol=1e-15)
    z = 0.97  # a Jordan block: log [[z, 1], [0, z]] = [[log z, 1/z], [0, log z]]
    np.testing.assert_allclose(_log2x2(np.array([[z, 1.0], [0.0, z]])), [[math.log(z), 1 / z], [0, math.log(z)]],
                               rtol=1e-15)
    for eps in (1e-9, 1e-5, 1e-3):  # nearly double real and nearly double complex eigenvalues
        for a in (np.array([[z, 1.0], [0.0, z + eps]]), np.array([[z, 1.0], [-eps**2, z]])):
            np.testing.assert_allclose(_log2x2(a), np.real(scipy.linalg.logm(a)), rtol=1e-9, atol=1e-12)
    ad = np.array([[1.94, 1.0], [-0.9413, 0.0]])
    bd = np.array([1e-3, 5e-4])
    ac, bc = d2c(ad, bd, TS)  # the augmented-matrix logarithm, the general path's definition
    augmented = np.block([[ad, bd[:, None]], [np.zeros((1, 2)), np.ones((1, 1))]])
    reference = np.real(scipy.linalg.logm(augmented)) / TS
    np.testing.assert_allclose(ac, reference[:2, :2], rtol=1e-10)
    np.testing.assert_allclose(bc, reference[:2, 2], rtol=1e-8)


def test_d2c_first_order_by_hand():
    # dx/dt = -2 x + u, Ts = 0.1: Ad = e^-0.2, Bd = (1 - e^-0.2) / 2
    ac, bc = d2c([[math.exp(-0.2)]], [[(1 - math.exp(-0.2)) / 2]], 0.1)
    np.testing.assert_allclose(ac, [[-2.0]], atol=1e-12)
    np.testing.assert_allclose(bc, [[1.0]], atol=1e-12)


def test_d2c_errors():
    with pytest.raises(IdentificationError, match=r"z = -0.5 is negative real"):
        d2c([[-0.5]], [1.0], 0.1)
    with pytest.raises(IdentificationError, match=r"near zero"):
        d2c(np.diag([0.5, 1e-10]), [1.0, 1.0], 0.1)
    with pytest.raises(ConfigError, match=r"Ts = 0(\.0)?: must be > 0 \(s\)"):
        d2c([[0.5]], [1.0], 0)
    with pytest.raises(IdentificationError, match=r"square"):
        d2c([[0.5, 0.1]], [1.0], 0.1)


# ------------------------------------------------------------------------------------- continuous model


def test_continuous_model_recovers_known_canonical_coefficients():
    # G(s) = (s + 3) / (s^2 + 100 s + 2000): observable canonical A = [[-100, 1], [-2000, 0]], B = [1, 3]
    num, den, _ = cont2discrete(([1.0, 3.0], [1.0, 100.0, 2000.0]), TS, method="zoh")
    num = np.ravel(num)
    assert abs(num[0]) < 1e-15  # strictly proper: one sample of delay, nk = 1
    model = OEModel(b=num[1:], f=den[1:], nk=1, Ts=TS)
    sys = continuous_model(model)
    assert sys.dt == 0
    np.testing.assert_allclose(sys.A, [[-100.0, 1.0], [-2000.0, 0.0]], rtol=1e-8)
    np.testing.assert_allclose(sys.B, [[1.0], [3.0]], rtol=1e-7)
    np.testing.assert_array_equal(sys.C, [[1.0, 0.0]])
    np.testing.assert_array_equal(sys.D, [[0.0]])
    np.testing.assert_allclose(np.sort(sys.poles().real), [-50 - math.sqrt(500), -50 + math.sqrt(500)], rtol=1e-9)


def test_continuous_model_feedthrough_first_order_by_hand():
    # G(z) = (0.5 + 0.1 z^-1) / (1 - 0.5 z^-1) = 0.5 + 0.35 / (z - 0.5); Ts = 0.01
    # ZOH inverse: a = ln(0.5) / Ts, Bc = a * 0.35 / (0.5 - 1); D = 0.5 unchanged
    sys = continuous_model(OEModel(b=[0.5, 0.1], f=[-0.5], nk=0, Ts=0.01))
    a = math.log(0.5) / 0.01
    np.testing.assert_allclose(sys.A, [[a]], rtol=1e-12)
    np.testing.assert_allclose(sys.B, [[a * 0.35 / -0.5]], rtol=1e-10)
    np.testing.assert_array_equal(sys.C, [[1.0]])
    np.testing.assert_allclose(sys.D, [[0.5]], rtol=1e-15)


def test_continuous_model_resampled_by_python_control_reproduces_the_discrete_model():
    model = OEModel(b=REAL["b"], f=REAL["f"], nk=1, Ts=TS)
    resampled = control.sample_system(continuous_model(model), TS, method="zoh")
    for w in (0.1, 3.0, 100.0, 1000.0):  # rad/s
        z = np.exp(1j * w * TS)
        expected = np.polyval(REAL["b"][::-1], 1 / z) * z**-1 / np.polyval(np.r_[1.0, REAL["f"]][::-1], 1 / z)
        assert complex(resampled(z)) == pytest.approx(expected, rel=1e-8)


def test_discrete_model_frequency_response_and_form():
    b, f, nk = np.array([0.3, -0.1, 0.05]), np.array([-1.2, 0.5]), 1
    sys = discrete_model(OEModel(b=b, f=f, nk=nk, Ts=TS))
    assert sys.dt == TS and sys.nstates == 3  # n = max(nf, nk + nb - 1) = 3: one pole at z = 0
    np.testing.assert_array_equal(sys.C, [[1.0, 0.0, 0.0]])
    for z in (np.exp(0.3j), np.exp(2.0j), 0.5 + 0.2j):
        expected = z**-nk * (b[0] + b[1] / z + b[2] / z**2) / (1 + f[0] / z + f[1] / z**2)
        assert complex(sys(z)) == pytest.approx(expected, rel=1e-12)


def test_continuous_model_errors():
    with pytest.raises(IdentificationError, match=r"near zero.*nk=2 with nb=2, nf=2 puts 1 pole"):
        continuous_model(OEModel(b=[0.01, 0.005], f=REAL["f"], nk=2, Ts=TS))
    with pytest.raises(IdentificationError, match=r"z = -0.5 is negative real"):
        continuous_model(OEModel(b=[1.0], f=[0.5], nk=1, Ts=TS))


# --------------------------------------------------------------------------------------------- bad input


def _data():
    u = _binary(N, seed=11)
    return lfilter(np.r_[0.0, COMPLEX["b"]], np.r_[1.0, COMPLEX["f"]], u), u


@pytest.mark.parametrize(
    ("orders", "message"),
    [
        ((0, 2, 1), r"nb = 0: must be an integer >= 1"),
        ((2, 0, 1), r"nf = 0: must be an integer >= 1"),
        ((2, 2, -1), r"nk = -1: must be an integer >= 0"),
        ((2.0, 2, 1), r"nb = 2.0: expected an integer"),
        ((2, True, 1), r"nf = True: expected an integer"),
    ],
)
def test_bad_orders(orders, message):
    y, u = _data()
    with pytest.raises(ConfigError, match=message):
        oe(y, u, *orders, TS)


def test_bad_signals():
    y, u = _data()
    bad = u.copy()
    bad[5] = np.nan
    with pytest.raises(IdentificationError, match=r"u\[5\] = nan is not finite"):
        oe(y, bad, 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"y\[7\] = inf"):
        oe(np.where(np.arange(N) == 7, np.inf, y), u, 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"2000 samples but u has 1999"):
        oe(y, u[:-1], 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"shape \(2, 1000\)"):
        oe(y.reshape(2, -1), u.reshape(2, -1), 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"30 samples are too few"):
        oe(y[:30], u[:30], 2, 2, 1, TS)
    with pytest.raises(ConfigError, match=r"Ts = -0.001: must be > 0"):
        oe(y, u, 2, 2, 1, -TS)
    with pytest.raises(IdentificationError, match=r"output has no variance"):
        oe(np.full(N, 2.0), u, 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"init has nb=1, nf=2"):
        oe(y, u, 2, 2, 1, TS, init=([0.1], [0.1, 0.2]))


@pytest.mark.parametrize("kwargs, message", [
    (dict(norm=1.5), r"norm = 1.5: must be >= 2"),
    (dict(norm=math.inf), r"norm = inf: must be finite"),
    (dict(norm=True), r"norm = True: expected a number"),
    (dict(static_gain=math.nan), r"static_gain = nan: must be finite"),
    (dict(static_gain="2"), r"static_gain = '2': expected a number"),
])
def test_bad_criterion_settings(kwargs, message):
    y, u = _data()
    with pytest.raises(ConfigError, match=message):
        oe(y, u, 2, 2, 1, TS, **kwargs)


def test_no_excitation():
    y, _ = _data()
    with pytest.raises(IdentificationError, match=r"excitation has no energy: u is all zero"):
        oe(y, np.zeros(N), 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"excitation has no energy beyond its mean"):
        oe(y, np.full(N, 3.0), 2, 2, 1, TS)
    with pytest.raises(IdentificationError, match=r"excitation has no energy"):
        arx(y, np.zeros(N), 2, 2, 1)
    # a single sinusoid is persistently exciting of order 2 only: not enough for nb + nf = 4
    sine = np.sin(0.05 * np.arange(N))
    with pytest.raises(IdentificationError, match=r"not persistently exciting of order 4"):
        oe(y, sine, 2, 2, 1, TS)
