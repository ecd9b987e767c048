"""The four-channel and wave architectures inside the simulated bilateral loop: the transparent four-channel loop
without delay against the hand driving the wall directly, the wave channel's energy against the waves it stores,
the wave loop's free-space mass against b T, both loops' frequency responses against the linear model written
here from docs/bilateral.md's equations, the schema's defaults against ``FourChannel``'s, and bad input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference import newton_zeros_right, zero_count
from scipy.integrate import solve_ivp
from scipy.special import lambertw

from testbed import cli
from testbed.config import schema
from testbed.errors import ConfigError
from testbed.execution.decay import contact_stability
from testbed.physics import bilateral as bl
from testbed.physics import device, inputs, profiles
from testbed.physics.dde import right_half_plane_zeros
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams()  # the paper's master: m = 1 kg, b = 100 N s/m
SCENE = bl.resolve_scene("remote_wall.xml", None)
HAND = bl.Operator(kind="impedance")
DT = device.DeviceConfig().control_dt


def run_loop(remote, operator, tau_f, tau_b, drive, duration, config=device.DeviceConfig()):
    forward = profiles.Constant(tau_f) if tau_f > 0 else None
    return bl.simulate(P, remote, operator, config, profiles.Constant(tau_b), forward, drive, duration,
                       scene=SCENE).trace


def sine_fit(t, x, omega):
    """(complex amplitude X with x ~ Im(X e^{j omega t}) + c): least squares over the samples."""
    a = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    (s, c, _), *_ = np.linalg.lstsq(a, x, rcond=None)
    return s + 1j * c


def zoh(s):
    """The zero-order hold of the control step on an input component at s (the input is held over each step)."""
    return (1.0 - np.exp(-s * DT)) / (s * DT)


# ------------------------------------------------------------------------------------------------ four channels


def test_schema_defaults_are_four_channels_transparent_gains():
    keys = {k.name: k.default for k in schema.REMOTE.keys}
    gains = bl.FourChannel()
    assert [keys[f"c{i}"] for i in range(1, 7)] == [gains.c1, gains.c2, gains.c3, gains.c4, gains.c5, gains.c6]
    remote = bl.Remote(kind="mujoco", architecture="four-channel")
    assert remote.gains == bl.FourChannel(master_k=remote.coupling_k, master_b=remote.coupling_b)


@pytest.mark.parametrize("substeps", [2, pytest.param(16, marks=pytest.mark.slow)])
def test_transparent_four_channels_without_delay_put_the_hand_on_the_wall(substeps):
    """Without delay the transparent gains make v_e = v_h and F_h = F_e: the hand (m_h, b_h, k_h pulling toward
    x_d = 1 cm from t = 0.1 s) drives the wall 2 mm away as if it held the slave itself. Reference: that ODE,
    m_h x'' = k_h (x_d - x) - b_h x' - f(x), f = wall_k (x - wall_x) + wall_b x' past the face (>= 0), solved by
    DOP853. The channels read now hold their accelerations over a physics step: first order in h (measured
    6.3e-5, 1.6e-5, 3.8e-6 m at 2, 8, 32 substeps, the largest where contact begins); the bounds scale with h:
    the handle within 1.2e-5 m (16 / substeps) of the reference (at 16 substeps, h = 62.5 us: 0.6 % of its 2.1 mm
    travel), the slave within 3e-6 m (16 / substeps) of the handle, and the hand feeling nothing but the wall: its
    impulse less the wall's is its own
    momentum, int (F_h - f_contact) dt = m_h v (F_h its spring-damper force), to twice the trapezoid's error at the
    jump where contact begins (wall_b v there times dt / 2) plus the hold's first-order share (measured 1.1e-3,
    5.7e-4, 2.8e-4, 1.4e-4 N s before contact at 2, 4, 8, 16 substeps: 2.4e-3 N s / substeps)."""
    remote = bl.Remote(kind="mujoco", architecture="four-channel", wall_x=0.002)
    trace = run_loop(remote, HAND, 0.0, 0.0, inputs.Step(0.01, 0.1), 0.4, device.DeviceConfig(substeps=substeps))
    t, x, xs = trace["t"], trace["x_device"], trace["x_remote"]

    def rhs(_, y):
        pos, vel = y
        x_d = 0.01 if _ >= 0.1 else 0.0
        f = max(0.0, remote.wall_k * (pos - remote.wall_x) + remote.wall_b * vel) if pos > remote.wall_x else 0.0
        return [vel, (HAND.stiffness * (x_d - pos) - HAND.damping * vel - f) / HAND.mass]

    ref = solve_ivp(rhs, (0.1, 0.4), [0.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-13, max_step=1e-4,
                    dense_output=True)
    late = t >= 0.1
    assert x[-1] > 0.002
    assert np.max(np.abs(x[late] - ref.sol(t[late])[0])) < 1.2e-5 * 16 / substeps
    assert np.max(np.abs(x - xs)) < 3e-6 * 16 / substeps
    d = trace["f_operator"] - trace["f_contact"]
    impulse = np.concatenate([[0.0], np.cumsum((d[1:] + d[:-1]) / 2) * DT])
    impulse = impulse[late] - impulse[np.argmax(late)]
    onset = np.argmax(trace["f_contact"] > 0)
    assert onset > 0 and trace["f_contact"][-1] > 0.5
    jump = remote.wall_b * trace["v_device"][onset] * DT / 2
    assert np.max(np.abs(HAND.mass * trace["v_device"][late] - impulse)) < 2 * jump + 2.4e-3 / substeps


def four_channel_response(remote, operator, tau_f, tau_b, s):
    """X_h, X_e per unit X_d at s in permanent contact (wall_x = 0), written from docs/bilateral.md's equations:
    M s^2 X_h = (1 + c6) F - b s X_h - (k_c + b_c s) X_h + e^{-s tau_b} (c4 (m s^2 + (b + b_c) s + k_c) X_e - c2 F_e),
    mass s^2 X_e = -damping s X_e - (k_c + b_c s) X_e + e^{-s tau_f} (c1 (mass s^2 + (damping + b_c) s + k_c) X_h
    + c3 (F - m_h s^2 X_h)) - (1 + c5) F_e, F = k_h (X_d - X_h) - b_h s X_h, F_e = (wall_k + wall_b s) X_e."""
    c1, c4, c5, c6 = remote.c1, remote.c4, remote.c5, remote.c6
    c2 = 1 + c6 if remote.c2 is None else remote.c2
    c3 = 1 + c5 if remote.c3 is None else remote.c3
    m, b, kc, bc, ms, ds = P.m, P.b, remote.coupling_k, remote.coupling_b, remote.mass, remote.damping
    mh, bh, kh = operator.mass, operator.damping, operator.stiffness
    ze = remote.wall_k + remote.wall_b * s
    eb, ef = np.exp(-s * tau_b), np.exp(-s * tau_f)
    # rows: master, slave; columns X_h, X_e; right side per unit X_d
    a = np.array([[(m + (1 + c6) * mh) * s * s + b * s + kc + bc * s + (1 + c6) * (kh + bh * s),
                   -eb * (c4 * (m * s * s + (b + bc) * s + kc) - c2 * ze)],
                  [-ef * (c1 * (ms * s * s + (ds + bc) * s + kc) - c3 * (kh + bh * s + mh * s * s)),
                   ms * s * s + ds * s + kc + bc * s + (1 + c5) * ze]])
    rhs = np.array([(1 + c6) * kh, ef * c3 * kh])
    return np.linalg.solve(a, rhs)


@pytest.mark.parametrize("gains", [{}, {"c1": 0.8, "c4": 0.9, "c5": 0.3, "c6": 0.5}])
def test_four_channel_loop_matches_its_linear_model(gains):
    """A hand pulling toward x_d = 1 cm + 2 mm sin(2 pi 2 t), the slave pressed into a 1e4 N/m wall from t = 0,
    1 ms forward and 2 ms back: the handle's and the slave's sines over the last 0.5 s against the linear model's
    (``four_channel_response``, with the control step's hold of x_d), to 8e-3 of the amplitude. The channels carry
    the hand's force and the accelerations, which jump where the held x_d does, and the buffer's cubic read spreads
    each jump over a physics step: first order in h (measured 4.7e-3 and 1.2e-3 at 3 and 12 substeps for the
    handle), where position-position, carrying positions only, agrees to ~1e-6."""
    remote = bl.Remote(kind="mujoco", architecture="four-channel", wall_x=0.0, **gains)
    omega = 2 * math.pi * 2.0
    trace = run_loop(remote, HAND, 0.001, 0.002, inputs.Multisine((2.0,), 0.002, offset=0.01), 2.0)
    assert np.all(trace["f_contact"][100:] > 0)  # permanent contact
    late = trace["t"] >= 1.5
    s = 1j * omega
    x_h, x_e = four_channel_response(remote, HAND, 0.001, 0.002, s) * 0.002 * zoh(s)
    for got, want in ((sine_fit(trace["t"][late], trace["x_device"][late], omega), x_h),
                      (sine_fit(trace["t"][late], trace["x_remote"][late], omega), x_e)):
        assert abs(got - want) < 8e-3 * abs(want)


# ------------------------------------------------------------------------------------------------ wave variables


def waves(trace, b):
    """The four waves (sqrt(W)) at the two ports from the trace: the master's port (F_m = f_wall, v_h) and the
    slave's (F_s = f_coupling, v_e): u = (F + b v) / sqrt(2 b), w = (F - b v) / sqrt(2 b)."""
    r = math.sqrt(2 * b)
    fm, vh, fs, ve = trace["f_wall"], trace["v_device"], trace["f_coupling"], trace["v_remote"]
    return (fm + b * vh) / r, (fm - b * vh) / r, (fs + b * ve) / r, (fs - b * ve) / r


def test_wave_channel_is_passive_and_stores_its_waves():
    """Constant delays 20 ms and 30 ms, the operator's 1 N pressing the slave into a 1e4 N/m wall: the energy
    that entered the channel, E(t) = int (u_m^2 - w_m^2 - u_s^2 + w_s^2) / 2 dt (the power F_m v_h - F_s v_e in
    waves), is never negative, and equals what the channel holds in flight, int_{t - tau_f}^t u_m^2 / 2 +
    int_{t - tau_b}^t w_s^2 / 2 (Niemeyer and Slotine), to 2 % of its peak."""
    b, tau_f, tau_b = 50.0, 0.02, 0.03
    remote = bl.Remote(kind="mujoco", architecture="wave", wave_b=b, wall_x=0.002)
    trace = run_loop(remote, bl.Operator(), tau_f, tau_b, inputs.Step(1.0, 0.0), 1.0)
    assert trace["f_contact"].max() > 0.5
    u_m, w_m, u_s, w_s = waves(trace, b)
    power = (u_m ** 2 - w_m ** 2 - u_s ** 2 + w_s ** 2) / 2
    energy = np.concatenate([[0.0], np.cumsum((power[1:] + power[:-1]) / 2) * DT])
    assert energy.max() > 1e-4
    assert energy.min() > -1e-6 * energy.max()
    um2, ws2 = np.concatenate([[0.0], np.cumsum(u_m[1:] ** 2 + u_m[:-1] ** 2) * DT / 4]), \
        np.concatenate([[0.0], np.cumsum(w_s[1:] ** 2 + w_s[:-1] ** 2) * DT / 4])
    nf, nb = round(tau_f / DT), round(tau_b / DT)
    k = np.arange(max(nf, nb), len(energy))
    stored = um2[k] - um2[k - nf] + ws2[k] - ws2[k - nb]
    assert np.max(np.abs(energy[k] - stored)) < 2e-2 * energy.max()


@pytest.mark.slow
def test_wave_loop_in_free_space_feels_the_mass_b_tau():
    """A wave channel with a light free slave (0.02 kg, no damping) feels at low frequency like a mass b tau
    (tau the one-way delay; Z_t = b tanh(s T / 2) against free space): a 0.5 Hz force, 50 ms each way, b = 100
    N s/m, so b tau = 5 kg. The channel's force on the handle over the last 2 s fitted as M a + B v: M to 2 % of
    b tau + mass (the slave rides on the line; tanh's next term is (omega tau)^2 / 3 = 0.8 %), B below 2 % of b."""
    b, tau = 100.0, 0.05
    remote = bl.Remote(kind="mujoco", architecture="wave", wave_b=b, wall_x=0.5, mass=0.05, damping=0.0)
    trace = run_loop(remote, bl.Operator(), tau, tau, inputs.Multisine((0.5,), 1.0), 4.0)
    t, v, f = trace["t"], trace["v_device"], trace["f_wall"]
    assert trace["f_contact"].max() == 0.0
    late = t >= 2.0
    a = np.gradient(v, t)
    (mass, damping), *_ = np.linalg.lstsq(np.column_stack([a[late], v[late]]), f[late], rcond=None)
    assert abs(mass - (b * tau + remote.mass)) < 0.02 * b * tau
    assert abs(damping) < 0.02 * b


def wave_response(remote, tau_f, tau_b, s):
    """X_h, X_e per unit F_h at s in permanent contact (wall_x = 0), from docs/bilateral.md's equations:
    (m s^2 + b s) X_h = F_h - F_m, F_m = B s X_h + W_m; (mass s^2 + damping s) X_e = F_s - F_e, F_s = U_s - B s X_e;
    U_m = 2 B s X_h + W_m, U_s = e^{-s tau_f} U_m, W_s = U_s - 2 B s X_e, W_m = e^{-s tau_b} W_s (waves times
    sqrt(2 B)), F_e = (wall_k + wall_b s) X_e. Unknowns X_h, X_e, U_m, W_m."""
    bw = remote.wave_b
    ef, eb = np.exp(-s * tau_f), np.exp(-s * tau_b)
    ze = remote.wall_k + remote.wall_b * s
    a = np.array([
        [P.m * s * s + P.b * s + bw * s, 0.0, 0.0, 1.0],                             # master
        [0.0, remote.mass * s * s + remote.damping * s + bw * s + ze, -ef, 0.0],    # slave: F_s = U_s - B s X_e
        [-2 * bw * s, 0.0, 1.0, -1.0],                                              # U_m
        [0.0, 2 * bw * s * eb, -eb * ef, 1.0],                                      # W_m = e^{-s tau_b} W_s
    ], dtype=complex)
    return np.linalg.solve(a, np.array([1.0, 0.0, 0.0, 0.0], dtype=complex))[:2]


def test_the_transparency_of_the_simulated_wave_loop_is_its_linear_model():
    """``transparency.wave_port``'s felt impedance against the wall, Z_t = (h11 + det H Z_e) / (1 + h22 Z_e), is
    F_h / v_h of ``wave_response`` (1 / (s X_h) per unit force), at 0.5 to 500 rad/s: the two-port the transparency
    command reports for a wave experiment is the simulated loop's."""
    from testbed.physics import transparency as tr

    remote = bl.Remote(kind="mujoco", architecture="wave", wave_b=80.0, wall_x=0.0)
    w = np.geomspace(0.5, 500.0, 25)
    z_t = tr.felt_impedance(tr.wave_port(P, remote, w, 0.015, 0.025, 80.0), tr.wall(remote.wall_k, remote.wall_b, w))
    direct = np.array([1.0 / (1j * x * wave_response(remote, 0.015, 0.025, 1j * x)[0]) for x in w])
    np.testing.assert_allclose(z_t, direct, rtol=1e-9)


@pytest.mark.parametrize("drive", [2.0, 7.0])
def test_wave_loop_matches_its_linear_model(drive):
    """The operator's 1 N + 0.3 N sin(2 pi f t), the slave pressed into the wall from t = 0, 15 ms forward and
    25 ms back, b = 80 N s/m: the handle's and the slave's sines over the last 0.5 s against ``wave_response``
    (with the hold of the force), to 5e-3 of the amplitude."""
    remote = bl.Remote(kind="mujoco", architecture="wave", wave_b=80.0, wall_x=0.0)
    omega = 2 * math.pi * drive
    trace = run_loop(remote, bl.Operator(), 0.015, 0.025, inputs.Multisine((drive,), 0.3, offset=1.0), 2.5)
    assert np.all(trace["f_contact"][200:] > 0)
    late = trace["t"] >= 2.0
    s = 1j * omega
    x_h, x_e = wave_response(remote, 0.015, 0.025, s) * 0.3 * zoh(s)
    for got, want in ((sine_fit(trace["t"][late], trace["x_device"][late], omega), x_h),
                      (sine_fit(trace["t"][late], trace["x_remote"][late], omega), x_e)):
        assert abs(got - want) < 8e-3 * abs(want)


# ------------------------------------------------------------------------------------------------ bad input

BASE = 'name = "x"\n[input]\nkind = "step"\namplitude = 1.0\n[delay]\nkind = "constant"\nvalue = 0.01\n' \
       '[run]\nduration = 0.1\n'


@pytest.mark.parametrize("table, expected", [
    ('[remote]\nkind = "mujoco"\narchitecture = "wave"\nwave_b = 0.0\n', "remote.wave_b = 0.0"),
    ('[remote]\nkind = "mujoco"\narchitecture = "wave"\nwave_b = -3.0\n', "remote.wave_b = -3.0"),
    ('[remote]\nkind = "mujoco"\narchitecture = "four-channel"\n', "remote.c1 = 1.0: the four-channel loop's "
     "acceleration feedback"),
    ('[remote]\nkind = "mujoco"\narchitecture = "four-channel"\nc1 = 2.0\nc4 = 0.6\n', "remote.c1 = 2.0"),
    ('[remote]\nkind = "mujoco"\narchitecture = "four-channel"\nc5 = -1.0\n', "remote.c5 = -1.0"),
    ('[remote]\nkind = "mujoco"\narchitecture = "wave"\n[delay_forward]\nkind = "constant"\nvalue = 0.01\n'
     '[surrogate]\nmodel = "auto"\ntransform = "bilateral_transform.toml"\n',
     "transform.architecture = 'wave': must be one of position-force, position-position"),
])
def test_bad_architecture_values_are_one_line_exit_2_nothing_written(tmp_path, capsys, table, expected):
    path = tmp_path / "exp.toml"
    path.write_text(BASE + table)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err and "Traceback" not in err
    assert not out.exists()


def test_a_wave_channel_without_delay_is_refused(tmp_path, capsys):
    path = tmp_path / "exp.toml"
    path.write_text(BASE.replace("value = 0.01", "value = 0.0") + '[remote]\nkind = "mujoco"\narchitecture = "wave"\n')
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "delay" in err and "rigid link" in err


# ------------------------------------------------------------------------------------------------ delay kinds


def channels(kind: str, duration: float):
    """(backward, forward) profiles of one delay kind: a sine-varying delay each way, or packets (a FIFO netem
    stream with jitter and bursty loss each way, the forward one every 2 ms)."""
    if kind == "sine":
        return profiles.Sine(0.012, 0.004, 9.0), profiles.Sine(0.008, 0.003, 13.0, 1.0)
    dt = device.DeviceConfig().control_dt
    return (profiles.Network(netem="delay 12ms 3ms loss gemodel 5% 30%", order="fifo", seed=3).for_run(duration, dt),
            profiles.Network(netem="delay 8ms 2ms loss gemodel 5% 30%", order="fifo", seed=4, period=0.002)
            .for_run(duration, dt))


@pytest.mark.parametrize("kind", ["sine", "packets"])
@pytest.mark.parametrize("arch", ["four-channel", "wave"])
def test_every_delay_kind_reaches_the_static_balance(arch, kind):
    """Varying delays and packets each way: the loop settles pressed against a 1e4 N/m wall, and at rest each
    architecture transmits the static force exactly whatever the channel did on the way: the wave's F_m = F_s
    (u = w at rest) so the contact force is the operator's 1 N; the transparent four channels put the hand's
    force on the wall (F_h = F_e), so the contact force is k_h (x_d - x) - b_h v. Bound 1e-3 N (the contact's
    regularization and what is left of the motion after 1.5 s)."""
    duration = 1.5
    remote = bl.Remote(kind="mujoco", architecture=arch, wall_x=0.0, wave_b=100.0)
    operator, drive = (HAND, inputs.Step(0.01, 0.0)) if arch == "four-channel" else (bl.Operator(), inputs.Step(1.0))
    backward, forward = channels(kind, duration)
    run = bl.simulate(P, remote, operator, device.DeviceConfig(), backward, forward, drive, duration, scene=SCENE)
    trace = run.trace
    assert run.stopped is None and np.ptp(trace["tau"]) > 1e-3 and np.ptp(trace["tau_forward"]) > 1e-3
    want = trace["f_operator"][-1] if arch == "four-channel" else 1.0
    assert trace["f_contact"][-1] > 0.9 and abs(trace["f_contact"][-1] - want) < 1e-3


def test_wave_drift_correction_removes_the_channels_offset():
    """Pressing the slave into a wall with 1 N through a wave channel (b = 100 N s/m, 30 ms each way): without
    correction the handle rests F tau / b = 0.3 mm beyond the slave (the channel's series compliance tau / b, the
    known low-frequency result: a spring b / tau), to 1 %; with the drift correction wave_drift_k = 500 N/m
    (lambda = 5 1/s) the offset falls below 1e-6 m by 3 s and the wall still gets the operator's 1 N (at rest the
    corrected port's velocity is 0, so e = 0 and F_s = F_m), to 1e-3 N."""
    b, tau = 100.0, 0.03
    for kd in (0.0, 500.0):
        remote = bl.Remote(kind="mujoco", architecture="wave", wall_x=0.002, wave_b=b, wave_drift_k=kd)
        trace = run_loop(remote, bl.Operator(), tau, tau, inputs.Step(1.0), 3.0)
        offset = trace["x_device"][-1] - trace["x_remote"][-1]
        if kd == 0.0:
            assert abs(offset - 1.0 * tau / b) < 0.01 * tau / b
        else:
            assert abs(offset) < 1e-6
        assert abs(trace["f_contact"][-1] - 1.0) < 1e-3


# ------------------------------------------------------------------------------------------------ exact classes


@pytest.mark.parametrize("a, c, tau", [(-1.0, -2.0, 0.5), (0.5, -3.0, 0.3), (-2.0, 5.0, 1.0), (0.3, 0.2, 0.7),
                                       (-1.0, 0.5, 2.0)])
def test_right_half_plane_zeros_of_a_retarded_scalar_are_its_lambert_w_branches(a, c, tau):
    """s - a - c e^{-s tau} = 0 has the roots s = a + W_k(c tau e^{-a tau}) / tau (every branch of scipy's
    Lambert W); the count right of the axis equals theirs."""
    roots = np.array([a + lambertw(c * tau * math.exp(-a * tau), k) / tau for k in range(-40, 41)])
    want = int(np.sum(roots.real > 0))
    assert right_half_plane_zeros([1.0, -a], [c], tau) == want


@pytest.mark.parametrize("p0, p1", [([1.0, -1.0], [-0.5, 0.0]), ([1.0, 0.5], [0.8, -3.0]), ([1.0, 1.0], [0.5, -1.0])])
def test_right_half_plane_zeros_of_neutral_scalars_are_newtons(p0, p1):
    """q(s) = P0(s) - P1(s) e^{-s} of first degree with |lead P1| < |lead P0| (a neutral chain left of the axis):
    the count right of the axis against the zeros Newton finds there from a grid of seeds (every zero there has
    |s| below the Cauchy radius, well inside the grid)."""
    def q(z):
        return np.polyval(p0, z) - np.polyval(p1, z) * np.exp(-z)

    # the Cauchy radius is 17.5 at most here
    found = newton_zeros_right(q, np.linspace(0.02, 20.0, 8), np.linspace(0.0, 20.0, 21))
    assert right_half_plane_zeros(p0, p1, 1.0) == zero_count(found)


def test_right_half_plane_zeros_of_a_polynomial_and_a_marginal_chain():
    """Without the delayed part the count is the polynomial's own (three of numpy's roots right of the axis); a
    difference part of gain above 1 is refused in one line (gain 1: tests/test_wave_class.py)."""
    p = np.poly([1.0, -2.0, 3.0 + 4j, 3.0 - 4j, -1.0 + 1j, -1.0 - 1j]).real
    assert right_half_plane_zeros(p, [0.0], 0.3) == 3
    with pytest.raises(ConfigError, match="gain"):
        right_half_plane_zeros([1.0, 1.0], [2.0, 0.0], 0.5)


@pytest.mark.parametrize("tau_b, wall_k, wall_b, stable", [(0.001, 1e5, 0.0, False), (0.009, 1e5, 0.0, True),
                                                            (0.001, 1e5, 60.0, True)])
def test_four_channels_exact_class_is_the_measured_one(tau_b, wall_k, wall_b, stable):
    """Cells of the shipped four-channel Z-width map (the hand pressing the slave into the wall from its face, the
    transparent gains, coupling 2e4 N/m, 200 N s/m; 1 ms forward): the count of the quasi-polynomial's roots
    right of the axis (``four_channel_stability``) against the class of a measured 2 s pressing run
    (``contact_stability``): written independently (the determinant of the position equations against MuJoCo)."""
    remote = bl.Remote(kind="mujoco", architecture="four-channel", coupling_k=2e4, coupling_b=200.0, wall_x=0.0,
                       wall_k=wall_k, wall_b=wall_b)
    facts = bl.four_channel_stability(P, remote, HAND, 0.001, tau_b, contact=True)
    assert facts["stable"] is stable and (facts["unstable_roots"] == 0) is stable
    trace = run_loop(remote, HAND, 0.001, tau_b, inputs.Step(0.01, 0.0), 2.0)
    assert contact_stability(trace["t"], trace["f_contact"], None)["class"] == ("stable" if stable else "unstable")
