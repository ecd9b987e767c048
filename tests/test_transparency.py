"""The transparency of the bilateral loop: each architecture's hybrid matrix against hand-derived felt impedances at
zero delay, against a linear solve of the loop's frequency-domain equations written here from docs/bilateral.md,
against the characteristic roots of the loop's DDE; the four-channel scheme's transparency, the wave channel's
known mass and compliance, Llewellyn's eta of lossless and resistive two-ports, the low-frequency fit, and the
command's output and bad input.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from testbed import cli
from testbed.config.load import shipped_experiment
from testbed.physics import bilateral as bl
from testbed.physics import transparency as tr
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams(m=1.3, b=40.0)
R = bl.Remote(kind="mujoco", mass=0.7, damping=6.0, coupling_k=3000.0, coupling_b=45.0, wall_k=8000.0, wall_b=12.0)
W = np.array([0.3, 2.0, 17.0, 140.0, 900.0])


def _wall(w):
    return R.wall_b + R.wall_k / (1j * w)


def _parts(w):
    """The impedances of velocity, written out: master, slave, coupling (N s/m)."""
    s = 1j * w
    return P.m * s + P.b, R.mass * s + R.damping, R.coupling_b + R.coupling_k / s


# ------------------------------------------------------------------------------------------------ zero delay, by hand


def test_position_force_without_delay_is_the_master_plus_the_environment_through_the_coupling():
    """Zero delay, position-force. With V = s X and the impedances Z_m = m s + b, Z_s = mass s + damping,
    C = coupling_b + coupling_k / s, the equations of docs/bilateral.md read

        Z_m V_h = F_h - F_e                       (the master feels the contact force at once)
        Z_s V_e = C (V_h - V_e) - F_e,  F_e = Z_e V_e

    The second gives V_e = C V_h / (Z_s + C + Z_e), so F_h = Z_m V_h + Z_e V_e and

        Z_t = Z_m + C Z_e / (Z_s + C + Z_e)

    which tends to Z_m + Z_e as the channel becomes ideal (C -> infinity: the slave follows the master exactly):
    the operator feels the environment plus the master's own mass and damping."""
    zm, zs, c = _parts(W)
    ze = _wall(W)
    got = tr.felt_impedance(tr.position_force(P, R, W, 0.0, 0.0), ze)
    np.testing.assert_allclose(got, zm + c * ze / (zs + c + ze), rtol=1e-12)
    stiff = bl.Remote(kind="mujoco", mass=0.7, damping=6.0, coupling_k=1e9, coupling_b=1e7, wall_k=8000.0,
                      wall_b=12.0)
    near_ideal = tr.felt_impedance(tr.position_force(P, stiff, W[:3], 0.0, 0.0), ze[:3])
    np.testing.assert_allclose(near_ideal, zm[:3] + ze[:3], rtol=1e-3)


def test_position_position_without_delay_feels_slave_and_environment_through_the_coupling_spring():
    """Zero delay, position-position: the master feels the coupling force F_c = C (V_h - V_e) at once:

        Z_m V_h = F_h - C (V_h - V_e),   Z_s V_e = C (V_h - V_e) - Z_e V_e

    so V_e = C V_h / (Z_s + C + Z_e), and F_h = Z_m V_h + C (1 - C / (Z_s + C + Z_e)) V_h, i.e.

        Z_t = Z_m + C (Z_s + Z_e) / (Z_s + C + Z_e)

    the master, and the slave with its environment seen through the coupling spring in series. In free space
    (Z_e = 0) that is Z_m + C Z_s / (Z_s + C); against a rigid wall Z_m + C."""
    zm, zs, c = _parts(W)
    ze = _wall(W)
    h = tr.position_position(P, R, W, 0.0, 0.0)
    np.testing.assert_allclose(tr.felt_impedance(h, ze), zm + c * (zs + ze) / (zs + c + ze), rtol=1e-12)
    np.testing.assert_allclose(tr.z_t_min(h), zm + c * zs / (zs + c), rtol=1e-12)
    np.testing.assert_allclose(tr.z_t_max(h), zm + c, rtol=1e-9)


@pytest.mark.parametrize("c5, c6", [(0.0, 0.0), (0.5, 2.0), (-0.3, 1.0)])
def test_four_channel_with_the_transparent_gains_renders_the_environment_exactly(c5, c6):
    """Hashtrudi-Zaad and Salcudean: with C_1 = Z_s + C_s, C_4 = -(Z_m + C_m), C_2 = 1 + C_6, C_3 = 1 + C_5 the
    four-channel scheme is transparent without delay: subtracting, the slave's equation is
    Z_cs (V_e - V_h) = C_3 (F_h - F_e) and the master's Z_cm (V_h - V_e) = C_2 (F_h - F_e), so
    (V_e - V_h)(Z_cs / C_3 + Z_cm / C_2) = 0: V_e = V_h and F_h = F_e, H = [[0, 1], [-1, 0]], Z_t = Z_e for a
    spring-damper, a mass and free space alike (no master or slave term remains)."""
    gains = tr.FourChannel(master_k=1500.0, master_b=30.0, c5=c5, c6=c6)
    h = tr.four_channel(P, R, W, 0.0, 0.0, gains)
    np.testing.assert_allclose(h, np.broadcast_to([[0, 1], [-1, 0]], h.shape), atol=1e-12)
    for ze in (_wall(W), 2.5 * 1j * W, np.zeros_like(W)):
        assert np.all(np.abs(tr.felt_impedance(h, ze) - ze) <= 1e-9 * np.abs(_wall(W)))


# ------------------------------------------------------------------------------------------------ against a solve


def _solve_loop(w, tau_f, tau_b, architecture, P=P, R=R):
    """Z_t = F_h / V_h from docs/bilateral.md's equations in positions, Laplace-transformed at s = j w, solved for
    X_h = 1 (unknowns X_h, X_s, F_c, F_contact, F_fb, F_h):

        F_c = coupling_k (e^{-s tau_f} X_h - X_s) + coupling_b s (e^{-s tau_f} X_h - X_s)
        F_contact = (wall_k + wall_b s) X_s
        mass s^2 X_s = -damping s X_s + F_c - F_contact
        m s^2 X_h = F_h - b s X_h - e^{-s tau_b} F_fb,   F_fb = F_contact or F_c"""
    s = 1j * w
    ef, eb = np.exp(-s * tau_f), np.exp(-s * tau_b)
    a = np.zeros((6, 6), complex)
    rhs = np.zeros(6, complex)
    xh, xs, fc, fcon, ffb, fh = range(6)
    a[0, xh] = 1.0
    rhs[0] = 1.0
    a[1, fc], a[1, xh], a[1, xs] = 1.0, -(R.coupling_k + R.coupling_b * s) * ef, R.coupling_k + R.coupling_b * s
    a[2, fcon], a[2, xs] = 1.0, -(R.wall_k + R.wall_b * s)
    a[3, xs], a[3, fc], a[3, fcon] = R.mass * s**2 + R.damping * s, -1.0, 1.0
    a[4, ffb], a[4, fcon if architecture == "position-force" else fc] = 1.0, -1.0
    a[5, xh], a[5, fh], a[5, ffb] = P.m * s**2 + P.b * s, -1.0, eb
    x = np.linalg.solve(a, rhs)
    return x[fh] / (s * x[xh])


@pytest.mark.parametrize("architecture", ["position-force", "position-position"])
def test_felt_impedance_matches_a_direct_solve_of_the_loop_equations(architecture):
    tau_f, tau_b, w = 0.015, 0.02, 7.0
    h = tr.hybrid(architecture, P, R, w, tau_f, tau_b)
    np.testing.assert_allclose(tr.felt_impedance(h, _wall(np.array([w])))[0], _solve_loop(w, tau_f, tau_b,
                                                                                           architecture), rtol=1e-11)


@pytest.mark.parametrize("architecture", ["position-force", "position-position"])
def test_the_loops_characteristic_roots_are_zeros_of_the_felt_impedance(architecture):
    """With a force operator and F_h = 0 the loop's free motion has F_h / V_h = 0: the rightmost roots of the DDE
    (``bilateral.loop_roots``, from its own state-space matrices) are zeros of Z_t against the wall."""
    remote = bl.Remote(kind="mujoco", architecture=architecture, mass=0.7, damping=6.0, coupling_k=3000.0,
                       coupling_b=45.0, wall_k=8000.0, wall_b=12.0)
    roots = bl.loop_roots(P, remote, bl.Operator(), 0.015, 0.02, contact=True, count=3)
    for s in roots:
        z = tr.felt_impedance(tr.hybrid(architecture, P, remote, s / 1j, 0.015, 0.02),
                              np.array([remote.wall_b + remote.wall_k / s]))[0]
        assert abs(z) < 1e-7 * abs(P.m * s + P.b)


def test_four_channel_matches_a_direct_solve_of_its_equations_with_delay():
    """Lawrence's four channels with local force feedback, delayed, any gains (here C_2, C_3 off their transparent
    values), solved at s = j w for V_h = 1 with unknowns V_e, F_h, F_e, tau_m, tau_s:

        Z_m V_h = F_h + tau_m,  tau_m = -C_m V_h - C_4 e^{-s tau_b} V_e + C_6 F_h - C_2 e^{-s tau_b} F_e
        Z_s V_e = tau_s - F_e,  tau_s = -C_s V_e + C_1 e^{-s tau_f} V_h + C_3 e^{-s tau_f} F_h - C_5 F_e
        F_e = Z_e V_e,  C_1 = Z_s + C_s,  C_4 = -(Z_m + C_m)"""
    gains = tr.FourChannel(master_k=1500.0, master_b=30.0, c5=0.4, c6=0.7, c2=1.3, c3=0.9)
    tau_f, tau_b, w = 0.012, 0.021, 9.0
    s = 1j * w
    zm, zs, cs = _parts(np.array([w]))
    zm, zs, cs = zm[0], zs[0], cs[0]
    cm = gains.master_b + gains.master_k / s
    c1, c4 = zs + cs, -(zm + cm)
    ze = _wall(np.array([w]))[0]
    ef, eb = np.exp(-s * tau_f), np.exp(-s * tau_b)
    ve, fh, fe, tm, ts = range(5)
    a = np.zeros((5, 5), complex)
    rhs = np.zeros(5, complex)
    a[0, fh], a[0, tm], rhs[0] = 1.0, 1.0, zm
    a[1, tm], a[1, ve], a[1, fh], a[1, fe], rhs[1] = 1.0, c4 * eb, -gains.c6, gains.c2 * eb, -cm
    a[2, ve], a[2, ts], a[2, fe] = zs, -1.0, 1.0
    a[3, ts], a[3, ve], a[3, fh], a[3, fe], rhs[3] = 1.0, cs, -gains.c3 * ef, gains.c5, c1 * ef
    a[4, fe], a[4, ve] = 1.0, -ze
    x = np.linalg.solve(a, rhs)
    h = tr.four_channel(P, R, w, tau_f, tau_b, gains)
    assert tr.felt_impedance(h, np.array([ze]))[0] == pytest.approx(x[fh], rel=1e-11)


# ------------------------------------------------------------------------------------------------ wave variables


def test_the_wave_channel_feels_like_a_mass_in_free_space_and_a_series_compliance_against_a_spring():
    """Niemeyer and Slotine: through a wave channel of impedance b and one-way delay T the operator feels, in
    free space, h11 = b tanh(s T) ~ b T s (a mass b T), and against a spring k (Z_e = k / s)
    Z_t = b (Z_e + b tanh(s T)) / (b + Z_e tanh(s T)) (the lossless line's input impedance), at low frequency
    ~ (k / s) b / (b + k T): the spring in series with a compliance T / b, 1 / k_eff = 1 / k + T / b."""
    b, t, k = 40.0, 0.02, 5000.0
    w = np.array([0.05, 0.2, 0.5])
    h = tr.wave_channel(b, w, t, t)
    mass = tr.z_t_min(h) / (1j * w)
    np.testing.assert_allclose(mass, b * t, rtol=2.0 * (w.max() * t) ** 2)
    ze = k / (1j * w)
    zt = tr.felt_impedance(h, ze)
    th = np.tanh(1j * w * t)
    np.testing.assert_allclose(zt, b * (ze + b * th) / (b + ze * th), rtol=1e-12)
    k_eff = 1.0 / (1.0 / k + t / b)
    np.testing.assert_allclose((zt * 1j * w).real, k_eff, rtol=1e-3)
    fit = tr.perceived(lambda x: tr.felt_impedance(tr.wave_channel(b, x, t, t), k / (1j * x)))
    assert fit.stiffness == pytest.approx(k_eff, rel=1e-6)
    assert tr.perceived(lambda x: tr.z_t_min(tr.wave_channel(b, x, t, t))).mass == pytest.approx(b * t, rel=1e-4)


def test_wave_teleoperation_matches_a_direct_solve_of_its_waves():
    """The master on the channel, the slave's PD on its far end, solved at s = j w for V_h = 1 (unknowns F_h, F_m,
    v_s, F_s, V_e, F_e; waves in F and v):

        Z_m V_h = F_h - F_m,   F_s + b v_s = e^{-s tau_f} (F_m + b V_h),   F_m - b V_h = e^{-s tau_b} (F_s - b v_s)
        F_s = C (v_s - V_e),   Z_s V_e = F_s - F_e,   F_e = Z_e V_e"""
    b, tau_f, tau_b, w = 35.0, 0.018, 0.011, 6.0
    zm, zs, c = (z[0] for z in _parts(np.array([w])))
    ze = _wall(np.array([w]))[0]
    ef, eb = np.exp(-1j * w * tau_f), np.exp(-1j * w * tau_b)
    fh, fm, vs, fs, ve, fe = range(6)
    a = np.zeros((6, 6), complex)
    rhs = np.zeros(6, complex)
    a[0, fh], a[0, fm], rhs[0] = 1.0, -1.0, zm
    a[1, fs], a[1, vs], a[1, fm], rhs[1] = 1.0, b, -ef, ef * b
    a[2, fm], a[2, fs], a[2, vs], rhs[2] = 1.0, -eb, eb * b, b
    a[3, fs], a[3, vs], a[3, ve] = 1.0, -c, c
    a[4, ve], a[4, fs], a[4, fe] = zs, -1.0, 1.0
    a[5, fe], a[5, ve] = 1.0, -ze
    x = np.linalg.solve(a, rhs)
    h = tr.wave(P, R, w, tau_f, tau_b, b)
    assert tr.felt_impedance(h, np.array([ze]))[0] == pytest.approx(x[fh], rel=1e-11)


def test_wave_teleoperation_without_delay_is_position_position():
    """Without delay the wave channel is ideal (H = [[0, 1], [-1, 0]]), so the master on it and the slave's PD
    tracking its velocity are the position-position loop."""
    np.testing.assert_allclose(tr.wave(P, R, W, 0.0, 0.0, 30.0), tr.position_position(P, R, W, 0.0, 0.0),
                               rtol=1e-12)


# ------------------------------------------------------------------------------------------------ Llewellyn


def test_llewellyn_eta_of_a_lossless_line_is_one_and_of_a_lossy_passive_two_port_above_one():
    """A lossless transmission line of characteristic impedance z0 and electrical length g = s T, by its chain
    matrix [F_1; v_1] = [[cosh g, z0 sinh g], [sinh g / z0, cosh g]] [F_2; v_2], written in the hybrid form
    [F_1; -v_2] = H [v_1; F_2]: v_2 = (v_1 - sinh g F_2 / z0) / cosh g, F_1 = cosh g F_2 + z0 sinh g v_2, so
    h11 = z0 tanh g, h12 = 1 / cosh g, h21 = -1 / cosh g, h22 = tanh g / z0: eta = 1 at every frequency. A series
    resistor r and a shunt conductance q (F_1 = r v_1 + F_2, v_2 = v_1 - q F_2) are passive and lossy: eta =
    (2 r q + 1) / 1 > 1, and Re h11 = r, Re h22 = q."""
    z0, t = 25.0, 0.013
    w = np.geomspace(0.1, 2000.0, 40)
    w = w[np.abs(np.cos(w * t)) > 1e-3]
    g = 1j * w * t
    line = tr.matrix(z0 * np.tanh(g), 1 / np.cosh(g), -1 / np.cosh(g), np.tanh(g) / z0)
    np.testing.assert_allclose(tr.llewellyn_eta(line), 1.0, atol=1e-9)
    np.testing.assert_allclose(tr.llewellyn_eta(tr.wave_channel(z0, w, t / 2, t / 2)), 1.0, atol=1e-9)
    r, q = 3.0, 0.2
    lossy = tr.matrix(r, 1.0, -1.0, q)[None]
    assert tr.llewellyn_eta(lossy)[0] == pytest.approx(2 * r * q + 1)
    constants = {name: {"count": 0, "free": True, "method": "constant", "reason": None} for name in ("h11", "h22")}
    facts = tr.absolute_stability([1.0], lossy, constants)  # constant parameters: no poles
    assert facts["absolutely_stable"] is True and facts["re_h11_min"] == r and facts["re_h22_min"] == q
    assert tr.absolute_stability([1.0], lossy)["absolutely_stable"] is None  # the poles not checked: undecided
    active = tr.matrix(-r, 1.0, -1.0, q)[None]
    facts = tr.absolute_stability([1.0], active, constants)
    assert facts["absolutely_stable"] is False and facts["first_failing"] == "re_h11"


def test_position_force_real_parts_of_h11_and_h22_in_closed_form():
    """Position-force with a mass-damper master and slave: h11 = Z_m = m s + b, so Re h11 = b at every omega;
    h22 = 1 / (Z_s + C) = s / q_s with q_s = mass s^2 + (damping + coupling_b) s + coupling_k, so on the axis
    Re h22 = (damping + coupling_b) omega^2 / ((coupling_k - mass omega^2)^2 + (damping + coupling_b)^2 omega^2)
    (> 0): neither depends on the delay. Both are at their minimum at the grid's ends (Re h22 rises to the slave
    loop's resonance and falls after it)."""
    d = R.damping + R.coupling_b
    for w in (0.7, np.sqrt(R.coupling_k / R.mass), 2500.0):
        h = tr.position_force(P, R, [w], 0.013, 0.021)
        poles = tr.pole_conditions("position-force", P, R, 0.013, 0.021)
        facts = tr.absolute_stability([w], h, poles)
        ref = d * w ** 2 / ((R.coupling_k - R.mass * w ** 2) ** 2 + d ** 2 * w ** 2)
        assert facts["re_h11_min"] == pytest.approx(P.b, rel=1e-12)
        assert facts["re_h22_min"] == pytest.approx(ref, rel=1e-10)
        assert facts["conditions"]["re_h11"] and facts["conditions"]["re_h22"]
        assert facts["h11_rhp_poles"] == 0 and facts["h22_rhp_poles"] == 0  # Z_m: none; q_s: left for d > 0


def test_a_two_port_with_known_right_half_plane_poles_fails_on_its_poles_first():
    """A slave with negative net damping, q_s = 0.7 s^2 - 10 s + 3000: roots (10 +- sqrt(100 - 8400)) / 1.4, a
    pair with Re s = 10 / 1.4 > 0, so h22 = s / q_s (position-force's, built by hand) has two poles right of the
    axis while Re h11 = 40 > 0. And a retarded denominator with one: s + 1 - 2 e^{-s} is s - 1 at zero delay (a
    root at 1) and its roots cross the axis only where |j omega + 1| = 2, omega = sqrt(3), at the delays
    (2 pi k - pi / 3) / sqrt(3) >= 3.02 s: at 1 s exactly one root is right of the axis, the real one of
    r + 1 = 2 e^{-r}."""
    from scipy.optimize import brentq

    pair = tr.Denominator((0.7, -10.0, 3000.0), (0.0,), 0.02)
    facts = tr.closed_rhp_zeros(pair)
    assert facts["count"] == 2 and facts["free"] is False
    w = np.geomspace(0.1, 1e3, 50)
    s = 1j * w
    h = tr.matrix(P.m * s + P.b, np.exp(-0.01 * s), -np.exp(-0.01 * s), s / (0.7 * s ** 2 - 10.0 * s + 3000.0))
    poles = {"h11": {"count": 0, "free": True, "method": "polynomial", "reason": None}, "h22": facts}
    out = tr.absolute_stability(w, h, poles)
    assert out["first_failing"] == "h22_poles" and out["absolutely_stable"] is False and out["h22_rhp_poles"] == 2
    retarded = tr.Denominator((1.0, 1.0), (2.0,), 1.0)
    assert tr.closed_rhp_zeros(retarded) == {"count": 1, "free": False, "method": "argument principle",
                                             "reason": None}
    root = brentq(lambda r: r + 1.0 - 2.0 * np.exp(-r), 0.0, 1.0)
    assert 0.0 < root < 1.0  # the one right of the axis, real


def test_the_denominators_leave_entire_numerators():
    """At complex s, h22 times its denominator is the numerator derived by hand: position-force s / q_s -> s;
    the simulated wave loop H22 = h22 / (1 + h22 Z_s) with the channel's h22 = (1 - E) / (b (1 + E)) is
    (1 - E) / ((b + Z_s) + (b - Z_s) E) -> 1 - E. And the channel's poles (E = -1, s = j pi / T) cancel in the
    terminated wave loops: H11 stays finite there."""
    s = np.array([0.3 + 40.0j, -2.0 + 410.0j, 5.0 - 77.0j])
    omega = s / 1j
    den = tr.denominators("position-force", P, R, 0.01, 0.02)["h22"]
    q = np.polyval(den.p0, s) - np.polyval(den.p1, s) * np.exp(-s * den.delay)
    np.testing.assert_allclose(tr.position_force(P, R, omega, 0.01, 0.02)[:, 1, 1] * q, s, rtol=1e-12)
    b, trip = 80.0, 0.03
    den = tr.denominators("wave-port", P, R, trip / 2, trip / 2, wave_impedance=b)["h22"]
    e = np.exp(-s * trip)
    q = np.polyval(den.p0, s) - np.polyval(den.p1, s) * e
    h = tr.wave_port(P, R, omega, trip / 2, trip / 2, b)
    np.testing.assert_allclose(h[:, 1, 1] * q, 1.0 - e, rtol=1e-12)
    near = np.pi / trip * (1.0 + np.array([1e-6, -1e-6]))  # around the channel's first pole
    for arch in ("wave-port", "wave"):
        h11 = tr.hybrid(arch, P, R, near, trip / 2, trip / 2, wave_impedance=b)[:, 0, 0]
        assert np.all(np.abs(h11) < 1e4)
    # the channel alone: b tanh(s T / 2) ~ 2 b / (T (s - s_0)) = 160 / (0.03 pi / 0.03 1e-6) ~ 5e7 there
    assert np.abs(tr.wave_channel(b, near, trip / 2, trip / 2)[:, 0, 0]).min() > 1e7


def test_wave_port_poles_by_the_delay_independent_bound_and_on_the_axis_without_slave_damping():
    """The simulated wave loop's denominator (b + Z_s) + (b - Z_s) E has a difference part of gain 1. By hand:
    |mass s + damping + b|^2 - |mass s + damping - b|^2 = 4 b (mass Re s + damping) > 0 for Re s >= 0 and damping
    > 0, so |(b - Z_s) E / (b + Z_s)| < 1 there: no pole in the closed right half plane. Without slave damping the
    difference is 0 on the axis, where e^{-j omega T} = -(b + j mass omega) / (b - j mass omega) has unit modulus
    and a root at every turn: the poles sit on the axis (undecided: their residues are not checked)."""
    facts = tr.pole_conditions("wave-port", P, R, 0.02, 0.02, wave_impedance=60.0)
    assert facts["h11"] == facts["h22"] and facts["h22"]["count"] == 0 and facts["h22"]["free"] is True
    assert facts["h22"]["method"] == "delay-independent bound"
    lossless = bl.Remote(kind="mujoco", mass=0.7, damping=0.0, coupling_k=3000.0, coupling_b=45.0)
    facts = tr.pole_conditions("wave-port", P, lossless, 0.02, 0.02, wave_impedance=60.0)["h22"]
    assert facts["free"] is None and "imaginary axis" in facts["reason"]
    # one such pole by hand: -(b + j mass omega) / (b - j mass omega) = e^{j (pi + 2 atan(mass omega / b))}, so
    # e^{-j omega T} equals it where omega T + 2 atan(mass omega / b) = pi (the first turn), solved by bisection
    from scipy.optimize import brentq

    w0 = brentq(lambda w: w * 0.04 + 2.0 * np.arctan(0.7 * w / 60.0) - np.pi, 0.0, 100.0)
    den = tr.denominators("wave-port", P, lossless, 0.02, 0.02, wave_impedance=60.0)["h22"]
    s0 = 1j * w0
    assert abs(np.polyval(den.p0, s0) - np.polyval(den.p1, s0) * np.exp(-s0 * 0.04)) < 1e-9 * abs(
        np.polyval(den.p0, s0))


def test_four_channel_poles_a_chain_on_the_side_its_dampings_put_it():
    """The four-channel denominator s D = (1 + c6) q_s + c3 c4 s Z_cm E with the transparent gains and equal masses
    (1 kg) and stiffnesses (2000 N/m) is neutral of gain 1; on the axis |P0|^2 - |P1|^2 = ((damping + coupling_b)^2
    - (b + master_b)^2) omega^2 by hand: the shipped 60 against 150 N s/m put the chain right of the axis
    (infinitely many poles; one found here by Newton from the asymptote), a master without damping (0 N s/m against
    60) left of it, where the delay-independent bound counts none."""
    r = bl.Remote(kind="mujoco", architecture="four-channel")
    p = ImpedanceParams(1.0, 100.0, 2000.0)
    trip = 0.04
    facts = tr.pole_conditions("four-channel", p, r, trip / 2, trip / 2, gains=r.gains)["h11"]
    assert facts["free"] is False and "infinitely many" in facts["reason"]
    den = tr.denominators("four-channel", p, r, trip / 2, trip / 2, gains=r.gains)["h11"]

    def q(s):
        return np.polyval(den.p0, s) - np.polyval(den.p1, s) * np.exp(-s * trip)

    def dq(s):
        e = np.exp(-s * trip)
        return np.polyval(np.polyder(den.p0), s) - (np.polyval(np.polyder(den.p1), s) - trip
                                                      * np.polyval(den.p1, s)) * e

    s = 1j * (2 * np.pi * 40 + np.pi) / trip  # e^{-s T} = P0 / P1 -> -1 at large |s|
    for _ in range(50):
        s = s - q(s) / dq(s)
    assert abs(q(s)) < 1e-6 * abs(np.polyval(den.p0, s)) and s.real > 0
    soft = ImpedanceParams(1.0, 0.0, 2000.0)
    gains = bl.FourChannel(master_k=2000.0, master_b=0.0)
    facts = tr.pole_conditions("four-channel", soft, r, trip / 2, trip / 2, gains=gains)["h11"]
    assert facts["count"] == 0 and facts["method"] == "delay-independent bound"


def test_the_transparency_command_reports_each_llewellyn_condition(capsys):
    """bilateral_contact (position-force, 40 ms): h11 = Z_m has no pole, h22 = s / q_s none (q_s's roots left),
    Re h11 = 100 N s/m, Re h22 > 0, and eta below 1 at the grid's top: eta is the first condition to fail."""
    exp = str(shipped_experiment("bilateral_contact.toml"))
    assert cli.main(["transparency", exp, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["h11_rhp_poles"] == 0 and s["h22_rhp_poles"] == 0
    assert s["conditions"] == {"h11_poles": True, "h22_poles": True, "re_h11": True, "re_h22": True, "eta": False}
    assert s["first_failing"] == "eta" and s["absolutely_stable"] is False and s["re_h11_min"] == pytest.approx(100)
    assert s["omega_first_fails"]["eta"] is not None and s["omega_first_fails"]["re_h11"] is None


# ------------------------------------------------------------------------------------------------ the fit


def test_perceived_parameters_of_the_position_force_loop_in_free_space_and_on_a_rigid_wall():
    """Free space, position-force: Z_t,min = Z_m = m s + b exactly. The rigid wall: Z_t,max = Z_m + C e^{-s T},
    and C e^{-s T} = (coupling_b + coupling_k / s)(1 - s T + s^2 T^2 / 2 - ...) = coupling_k / s
    + (coupling_b - coupling_k T) + s (coupling_k T^2 / 2 - coupling_b T) + O(s^2): the delay takes
    coupling_k T from the damping the operator feels."""
    t = 0.03
    fit_min = tr.perceived(lambda x: tr.z_t_min(tr.position_force(P, R, x, t / 2, t / 2)))
    assert (fit_min.mass, fit_min.damping) == pytest.approx((P.m, P.b), rel=1e-12)
    assert abs(fit_min.stiffness) < 1e-9
    fit_max = tr.perceived(lambda x: tr.z_t_max(tr.position_force(P, R, x, t / 2, t / 2)))
    kc, bc = R.coupling_k, R.coupling_b
    assert fit_max.stiffness == pytest.approx(kc, rel=1e-6)
    assert fit_max.damping == pytest.approx(P.b + bc - kc * t, rel=1e-3)
    assert fit_max.mass == pytest.approx(P.m + kc * t**2 / 2 - bc * t, rel=1e-3)


def test_environment_values_take_callables_scalars_arrays_and_the_rigid_wall():
    w = np.array([1.0, 10.0])
    np.testing.assert_allclose(tr.environment_values(lambda x: 3.0 * x, w), [3.0, 30.0])
    np.testing.assert_allclose(tr.environment_values(5.0, w), [5.0, 5.0])
    h = tr.position_position(P, R, w, 0.01, 0.01)
    np.testing.assert_allclose(tr.felt_impedance(h, tr.environment_values(np.inf, w)), tr.z_t_max(h))
    np.testing.assert_allclose(tr.felt_impedance(h, tr.environment_values(0.0, w)), tr.z_t_min(h))
    np.testing.assert_allclose(tr.wall(R.wall_k, R.wall_b, w), _wall(w))
    err = tr.transparency_error(tr.felt_impedance(h, _wall(w)), _wall(w))
    assert np.all(err > 0) and np.all(np.isnan(tr.transparency_error(err, np.zeros(2))))


# ------------------------------------------------------------------------------------------------ the command


def test_transparency_command_json(capsys):
    """The shipped position-force contact experiment (20 ms each way): Z_e is its wall, Z_t,min the master's
    mass and damping, eta one per frequency; damping injection adds to the master's damping."""
    exp = str(shipped_experiment("bilateral_contact.toml"))
    assert cli.main(["transparency", exp, "--json", "--omega", "1", "10", "100"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["frequencies"]
    assert [r["omega"] for r in rows] == [1.0, 10.0, 100.0]
    assert rows[1]["z_e"] == pytest.approx([10.0, -1000.0])
    assert rows[1]["z_t_min"] == pytest.approx([100.0, 10.0])
    assert out["summary"]["z_t_min"]["mass"] == pytest.approx(1.0)
    shipped = bl.Remote(kind="mujoco", wall_k=1e4, wall_b=10.0)  # bilateral_contact.toml's remote side
    for r in rows:
        z = _solve_loop(r["omega"], 0.02, 0.02, "position-force", ImpedanceParams(), shipped)
        assert r["z_t"] == pytest.approx([z.real, z.imag], rel=1e-11)
    assert out["round_trip"] == pytest.approx(0.04)
    assert cli.main(["transparency", exp, "--json", "--set", "controller.kind='damping'",
                     "--set", "controller.damping=60.0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["summary"]["z_t_min"]["damping"] == pytest.approx(160.0)
    grid = [r["omega"] for r in out["frequencies"]]
    assert "default" in out["omega_grid"]
    np.testing.assert_allclose(grid[:11], np.logspace(-1, 0, 11), rtol=1e-12)  # tenths of a decade from 0.1
    # to 10 / T_remote, T_remote = sqrt(mass / (wall_k + coupling_k)) = sqrt(1 / 12000) s for the shipped remote
    assert grid[-1] == pytest.approx(10.0 * np.sqrt(12000.0), rel=1e-12) and grid[-2] == pytest.approx(1000.0)


def test_an_ideal_two_port_writes_null_for_its_infinite_rigid_wall(capsys):
    """The four-channel scheme with the transparent gains and no delay has h22 = 0: its rigid wall is infinite,
    written as null (valid JSON, no NaN), and it renders the shipped wall exactly (transparency error ~1e-16)."""
    exp = str(shipped_experiment("bilateral_contact.toml"))
    assert cli.main(["transparency", exp, "--json", "--architecture", "four-channel", "--set", "delay.value=0.0",
                     "--set", "delay_forward.value=0.0"]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    out = json.loads(text)
    assert all(r["z_t_max"] is None for r in out["frequencies"])
    assert max(b["max"] for b in out["summary"]["transparency_error"]) < 1e-12
    assert out["summary"]["z_t"]["stiffness"] == pytest.approx(1e4) and out["summary"]["eta_min"] == pytest.approx(1)


@pytest.mark.parametrize("args, key", [
    (["--omega", "-1"], "--omega"),
    (["--omega", "nan"], "--omega"),
    (["--architecture", "wave", "--wave-impedance", "0"], "--wave-impedance"),
    (["--set", "controller.kind='tdpa'"], "TDPA"),
    (["--set", "remote.wall_k=-1.0"], "remote.wall_k"),
    ("bilateral_network.toml", "delay.kind"),
    ("control_step.toml", "remote.kind"),
])
def test_transparency_command_bad_input_is_one_line_exit_2(capsys, args, key):
    """Bad flags and values, a packet delay (no constant delay: no exact two-port), TDPA (nonlinear) and the spring
    loop each get one line naming the key, exit 2, nothing on standard output."""
    name = args if isinstance(args, str) else "bilateral_contact.toml"
    extra = [] if isinstance(args, str) else args
    assert cli.main(["transparency", str(shipped_experiment(name)), *extra]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert cap.out == "" and len(err.splitlines()) == 1 and key in err, err
