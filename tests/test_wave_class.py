"""The exact class of the wave loop (testbed/physics/bilateral.py ``wave_quasi_polynomial``, ``wave_stability``;
testbed/physics/dde.py ``unit_gain_chain``, ``right_half_plane_zeros`` at gain 1, ``decay_margin``): the count of
right-half-plane zeros of neutral quasi-polynomials of gain 1 with known answers, the side of the chain against
its closed form, the quasi-polynomial against the scattering relation and the wave two-port written here, and
the class against measured pressing runs."""

from __future__ import annotations

import cmath
import dataclasses
import math

import numpy as np
import pytest
from reference import newton_zeros_right, zero_count
from scipy.special import lambertw

from testbed.errors import ConfigError, ConvergenceError
from testbed.execution.decay import contact_stability
from testbed.physics import bilateral as bl
from testbed.physics import device, inputs, profiles
from testbed.physics import transparency as tr
from testbed.physics.dde import _unit_gain_radius, decay_margin, right_half_plane_zeros, unit_gain_chain
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams()  # the paper's master: m = 1 kg, b = 100 N s/m
FORCE = bl.Operator()
SCENE = bl.resolve_scene("remote_wall.xml", None)
#: the shipped wave Z-width map's remote side (experiments/zwidth_wave.toml): b = 200 N s/m, the slave at the wall
WAVE = bl.Remote(kind="mujoco", architecture="wave", wave_b=200.0, wall_x=0.0)


# ------------------------------------------------------------------------------------------------ gain 1


@pytest.mark.parametrize("factor, unstable", [([1.0], 0), ([1.0, -2.0], 1), ([1.0, -2.0, 5.0], 2),
                                              ([1.0, 2.0, 5.0], 0)])
def test_gain_one_count_is_the_known_factor_s(factor, unstable):
    """q = F(s) ((s + 3) - (s - 0.5) e^{-0.7 s}): the bracket's reflection (s - 0.5) / (s + 3) has modulus < 1
    everywhere right of the axis, so its zeros are all left (a chain approaching the axis); q's zeros right of
    the axis are F's (numpy's roots of F: none, 2, 1 +- 2j, -1 +- 2j)."""
    p0, p1 = np.polymul(factor, [1.0, 3.0]), np.polymul(factor, [1.0, -0.5])
    assert unit_gain_chain(p0, p1) == pytest.approx(3.0 / 3.5 - 0.5)  # kappa = alpha / (alpha + alpha')
    assert right_half_plane_zeros(p0, p1, 0.7) == unstable


def test_gain_one_chain_on_or_right_of_the_axis_is_refused_in_one_line():
    """(s + 1) - (s - 1) e^{-s T}: an all-pass reflection, every zero on the axis (e^{-j w T} = (1 + jw) / (jw - 1)
    has modulus 1); (s + 1) - (s - 3) e^{-s T}: |r| > 1 on the axis, the chain right of it."""
    assert unit_gain_chain([1.0, 1.0], [1.0, -1.0]) == 0.0
    assert unit_gain_chain([1.0, 1.0], [1.0, -3.0]) == pytest.approx(-0.25)
    with pytest.raises(ConfigError, match="chain of zeros lies on the imaginary axis"):
        right_half_plane_zeros([1.0, 1.0], [1.0, -1.0], 0.5)
    with pytest.raises(ConfigError, match="right of the imaginary axis"):
        right_half_plane_zeros([1.0, 1.0], [1.0, -3.0], 0.5)


@pytest.mark.parametrize("p0, p1", [([1.0, 3.0, 2.0], [1.0, -0.5, 4.0]), ([1.0, 2.0, 9.0], [1.0, 0.2, 8.0]),
                                    ([2.0, 5.0, 1.0, 4.0], [2.0, 1.0, -3.0, 0.5])])
def test_gain_one_count_against_newton_inside_the_certified_radius(p0, p1):
    """Gain-1 quasi-polynomials without a factor structure: the count right of the axis against the zeros Newton
    finds there from a grid of seeds over the half disk of ``_unit_gain_radius`` (no zero right of the axis
    beyond it: checked on its arc too)."""
    tau = 1.0

    def q(z):
        return np.polyval(p0, z) - np.polyval(p1, z) * np.exp(-z * tau)

    assert unit_gain_chain(p0, p1) > 0
    radius = _unit_gain_radius(p0, p1)
    arc = radius * np.exp(1j * np.linspace(-math.pi / 2, math.pi / 2, 2001))
    assert np.all(np.abs(np.polyval(p1, arc)) < np.abs(np.polyval(p0, arc)))  # no zero can sit there
    found = newton_zeros_right(q, np.linspace(0.02, radius, 6), np.linspace(0.0, radius, 15))
    assert right_half_plane_zeros(p0, p1, tau) == zero_count(found)


def test_decay_margin_is_the_rightmost_lambert_w_root_of_a_retarded_scalar():
    """s + 2 - 0.5 e^{-s}: its rightmost root is -2 + W_0(0.5 e^2) (Lambert W); the margin is minus its real part."""
    root = -2.0 + lambertw(0.5 * math.exp(2.0), 0).real
    assert decay_margin([1.0, 2.0], [0.5], 1.0, band=50.0, cap=2.0, steps=16) == pytest.approx(-root, abs=1e-4)
    assert decay_margin([1.0, -1.0], [0.5], 1.0, band=50.0, cap=2.0) == 0.0  # a root right of the axis



def test_decay_margin_of_a_gain_one_chain_is_the_rightmost_of_its_roots_in_the_band():
    """(s + 3) - (s - 0.5) e^{-0.7 s}: its chain s_k = (Log((s - 0.5) / (s + 3)) + 2 pi j k) / 0.7 (the fixed point,
    a contraction along the chain) approaches the axis as k grows; the margin over |Im s| <= band is minus the real
    part of the highest root inside the band (k = 1 below 15 rad/s, k = 2 below 20)."""
    def chain(k):
        s = complex(-1.0, 2 * math.pi * k / 0.7)
        for _ in range(500):
            s = (cmath.log((s - 0.5) / (s + 3.0)) + 2j * math.pi * k) / 0.7
        return s

    for band, k in ((15.0, 1), (20.0, 2)):
        root = chain(k)
        assert abs((root + 3.0) - (root - 0.5) * cmath.exp(-0.7 * root)) < 1e-12 and abs(root.imag) < band
        assert decay_margin([1.0, 3.0], [1.0, -0.5], 0.7, band=band, cap=5.0) == pytest.approx(-root.real, abs=1e-5)


# ------------------------------------------------------------------------------------------------ the wave loop


def scattering(s, remote, contact, tau):
    """1 - r_m r_s e^{-s T}, r = (Z - b) / (Z + b) at each end (written here from the wave equations of
    docs/bilateral.md: the master Z_M = m s + b_m on the channel's first port, the slave body Z_S = mass s +
    damping (+ the wall's wall_b + wall_k / s) on the second)."""
    b = remote.wave_b
    z_m = P.m * s + P.b
    z_s = remote.mass * s + remote.damping + ((remote.wall_b + remote.wall_k / s) if contact else 0.0)
    return 1.0 - (z_m - b) / (z_m + b) * (z_s - b) / (z_s + b) * cmath.exp(-s * tau)


def chain_root(remote, contact, tau, k):
    """The k-th root of the scattering relation: the fixed point of s = (Log(r_m r_s) + 2 pi j k) / T (a
    contraction along the chain), polished by Newton on 1 - r_m r_s e^{-s T}."""
    s = complex(0.0, 2 * math.pi * k / tau)
    for _ in range(200):
        s = (cmath.log(1.0 - scattering(s, remote, contact, 0.0)) + 2j * math.pi * k) / tau
    for _ in range(30):
        h = 1e-7 * abs(s)
        s -= scattering(s, remote, contact, tau) / ((scattering(s + h, remote, contact, tau)
                                                     - scattering(s - h, remote, contact, tau)) / (2 * h))
    assert abs(scattering(s, remote, contact, tau)) < 1e-10
    return s


@pytest.mark.parametrize("contact", [False, True])
def test_wave_quasi_polynomial_vanishes_at_the_scattering_relations_roots(contact):
    """Roots of the scattering relation (four of its chain, 40 ms round trip) are zeros of
    ``wave_quasi_polynomial``'s P0 - P1 e^{-s T} and of the felt impedance of ``transparency.wave_port`` (a free
    mode of the closed loop: the operator's force 0 with the handle moving), three writings of the same loop."""
    remote = dataclasses.replace(WAVE, wall_k=1e4, wall_b=10.0)
    tau = 0.04
    p0, p1 = bl.wave_quasi_polynomial(P, remote, FORCE, contact=contact)
    assert p0[0] == p1[0] == P.m * remote.mass  # gain 1
    for k in (1, 3, 10, 40):
        root = chain_root(remote, contact, tau, k)
        assert root.real < 0  # passive ends: left of the axis
        q = np.polyval(p0, root) - np.polyval(p1, root) * cmath.exp(-root * tau)
        assert abs(q) < 1e-9 * abs(np.polyval(p0, root))
        h = tr.wave_port(P, remote, root / 1j, tau / 2, tau / 2, remote.wave_b)
        z_e = (remote.wall_b + remote.wall_k / root) if contact else 0.0
        z_t = tr.felt_impedance(h, np.array([z_e]))[0]
        assert abs(z_t) < 1e-9 * abs(P.m * root + P.b)  # against the master's own impedance there


def test_the_chain_side_of_the_wave_loop_is_its_closed_form():
    """kappa - 1/2 = ((m^2 d + M^2 b_m) / (m + M) - m M k_d / b) / (2 b (m + M)) with d = damping + wall_b, derived
    by hand from P0 / (P0 - P1) = mu s + kappa + O(1/s) (the scattering relation's ends; m the handle's mass, M the
    slave's, b_m the handle's damping): passive ends put the chain left of the axis, a drift spring past
    b (m^2 d + M^2 b_m) / (m M (m + M)) right of it."""
    for kd, wall_b in ((0.0, 0.0), (0.0, 300.0), (5000.0, 10.0), (20000.0, 0.0)):
        remote = dataclasses.replace(WAVE, wave_drift_k=kd, wall_k=1e4, wall_b=wall_b)
        m, big, d, b = P.m, remote.mass, remote.damping + wall_b, remote.wave_b
        want = ((m * m * d + big * big * P.b) / (m + big) - m * big * kd / b) / (2 * b * (m + big))
        p0, p1 = bl.wave_quasi_polynomial(P, remote, FORCE, contact=True)
        assert unit_gain_chain(p0, p1) == pytest.approx(want, rel=1e-9)


def test_passive_ends_are_stable_at_every_delay_and_the_free_loop_has_no_zero_at_rest():
    """Niemeyer and Slotine: a wave channel between passive ends is stable for any constant delay; the count is 0
    over the shipped map's walls and round trips (and long delays), pressed and free."""
    for tau in (0.01, 0.04, 0.3):
        for wall_k, wall_b in ((1e3, 0.0), (1e5, 0.0), (1e5, 300.0)):
            remote = dataclasses.replace(WAVE, wall_k=wall_k, wall_b=wall_b)
            for contact in (False, True):
                facts = bl.wave_stability(P, remote, FORCE, tau / 2, tau / 2, contact=contact)
                assert facts["stable"] and facts["unstable_roots"] == 0 and facts["drift_mode"]


def run_pressing(remote, tau_f, tau_b, duration=2.0):
    return bl.simulate(P, remote, FORCE, device.DeviceConfig(), profiles.Constant(tau_b), profiles.Constant(tau_f),
                       inputs.Step(1.0, 0.0), duration, scene=SCENE).trace


@pytest.mark.parametrize("tau_b, wall_k, wall_b, stable", [
    (0.035, 1e3, 100.0, True), (0.035, 1e5, 100.0, False),
    pytest.param(0.015, 1e5, 300.0, False, marks=pytest.mark.slow)])
def test_wave_loop_with_drift_correction_exact_class_is_the_measured_one(tau_b, wall_k, wall_b, stable):
    """Cells of the shipped wave map with a stiff drift correction (k_d = 12000 N/m, b = 200 N s/m; 5 ms forward):
    the count of ``wave_stability`` (2 roots right of the axis where unstable) against the class of a measured
    2 s pressing run (``contact_stability``)."""
    remote = dataclasses.replace(WAVE, wave_drift_k=12000.0, wall_k=wall_k, wall_b=wall_b)
    facts = bl.wave_stability(P, remote, FORCE, 0.005, tau_b, contact=True)
    assert facts["stable"] is stable and facts["unstable_roots"] == (0 if stable else 2)
    assert facts["drift_mode"] is False  # the drift spring ties the master to the slave, the wall the slave
    trace = run_pressing(remote, 0.005, tau_b)
    assert contact_stability(trace["t"], trace["f_contact"], None)["class"] == ("stable" if stable else "unstable")


def test_a_known_zero_at_the_origin_is_left_out_of_the_count():
    """q = F(s) (P(s) - Q(s) e^{-s T}) with F = s - 2, P = s^2 + 4 s + 3, Q = s^2 - s + 3: P(0) = Q(0), so s = 0 is a
    zero (the plain count refuses it, on the axis); with ``origin`` it is left out, and the count right of the
    axis is Newton's (among them F's 2), the chain left (kappa = 4 / 5 > 1/2)."""
    p, q = np.array([1.0, 4.0, 3.0]), np.array([1.0, -1.0, 3.0])
    assert np.polyval(p, 0.0) == np.polyval(q, 0.0)
    p0, p1 = np.polymul([1.0, -2.0], p), np.polymul([1.0, -2.0], q)
    with pytest.raises(ConvergenceError, match="imaginary axis"), np.errstate(all="ignore"):
        right_half_plane_zeros(p0, p1, 0.2)  # q = 0 exactly at a corner of the contour
    count = right_half_plane_zeros(p0, p1, 0.2, origin=True)
    # Newton over the half disk finds the zeros right of the axis (0 excluded) independently
    def f(z):
        return np.polyval(p0, z) - np.polyval(p1, z) * np.exp(-0.2 * z)

    found = newton_zeros_right(f, np.linspace(0.05, 30.0, 8), np.linspace(0.0, 30.0, 12), tol=1e-8, re_min=1e-6)
    assert count == zero_count(found) and (2.0, 0.0) in found


def test_a_hand_pressing_the_wall_through_the_wave_channel_has_its_force_level_drift_left_out():
    """Both ends hold a spring (the hand's k_h, the wall's): a constant wave is an equilibrium for every force
    level, s = 0 is a zero of q itself (P0(0) = P1(0) = k_h wall_k); it is reported as the drift mode and left out,
    and the passive ends count 0 right of the axis."""
    hand = bl.Operator(kind="impedance")
    remote = dataclasses.replace(WAVE, wall_k=1e4, wall_b=10.0)
    p0, p1 = bl.wave_quasi_polynomial(P, remote, hand, contact=True)
    assert p0[-1] == p1[-1] == pytest.approx(hand.stiffness * 1e4)
    facts = bl.wave_stability(P, remote, hand, 0.005, 0.015, contact=True)
    assert facts["stable"] and facts["unstable_roots"] == 0 and facts["drift_mode"]
