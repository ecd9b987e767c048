"""The three-axis devices in the loop (testbed.physics.device3) against independent references.

- The Cartesian device against the spring per axis: each axis is the scalar delayed equation
  m x_i'' + b x_i' + k x_i(t - tau) = d_i F_h(t), solved per axis by the method of steps (tests/reference.py,
  scipy DOP853, no MuJoCo); against a plane of any normal: the normal coordinate is the unilateral wall's delayed
  equation (the event-located reference), the tangential motion the free mass-damper's closed form.
- The PHANToM linearized at a pose: the linear delayed loop z' = A0 z + A1 z(t - tau) + B F, built here from the
  closed-form M(q0) and J(q0) (testbed.physics.phantom, checked against MuJoCo in tests/test_phantom.py) and solved
  by the method of steps in this file; its roots against the scalar loops at q = 0 (hand-decoupled) and the
  3 x 3 determinant of M s^2 + J^T J (b s + k e^{-s tau}) elsewhere.
"""

import bisect
import itertools
import math

import numpy as np
import pytest
from reference import solve_delayed, solve_wall, step_force
from scipy.integrate import solve_ivp

from testbed import load_experiment
from testbed.cli import main
from testbed.errors import ConfigError
from testbed.physics import device, device3, inputs, phantom, plant, profiles, servo3
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams(1.0, 100.0, 2000.0)
T = np.arange(1001) * 1e-3
D = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])


def cartesian(profile, environment=device.Environment(), direction=(1.0, 2.0, -0.5), operator=inputs.Step(1.0, 0.1),
              duration=1.0, normal=(1.0, 0.0, 0.0)):
    setup = device3.Setup3("cartesian3", direction=direction, normal=normal)
    return device3.simulate3(P, environment, device.DeviceConfig(), profile, operator, duration, setup)


@pytest.mark.parametrize("tau, duration", [(0.03, 0.5), pytest.param(0.0025, 1.0, marks=pytest.mark.slow),
                                           pytest.param(0.0699, 1.0, marks=pytest.mark.slow)])
def test_cartesian_spring_per_axis_matches_the_method_of_steps(tau, duration):
    run = cartesian(profiles.Constant(tau), duration=duration)
    tip = run.trace["x_device"]
    t = T[: len(tip)]
    assert tip.shape == (round(duration * 1000) + 1, 3)
    for i in range(3):
        ref = solve_delayed(P.m, P.b, P.k, tau=lambda t: tau, force=step_force(D[i], 0.1), t_end=duration,
                            interval=tau, breakpoints=[0.1])
        error = np.max(np.abs(tip[:, i] - ref.x(t)))
        assert error < 1e-9, f"axis {'xyz'[i]}, tau = {tau}: {error:.2e} m"
        # the remote force F_e = k x_i(t - tau) (the tip feels -F_e), read back from the axis's own delayed channel
        f_error = np.abs(run.trace["f_wall"][:, i] - P.k * ref.x(t - tau))
        assert np.max(f_error[np.abs(t - (0.1 + tau)) > 3e-3]) < 1e-5
    # the velocity per axis, and the operator's force F_h(t) d, are (K, 3) too
    assert run.trace["v_device"].shape == run.trace["f_operator"].shape == (len(t), 3)
    assert np.array_equal(run.trace["f_operator"], np.outer(np.where(t >= 0.1, 1.0, 0.0), D))


@pytest.mark.slow
def test_cartesian_sine_delay_per_axis_matches_the_method_of_steps():
    run = cartesian(profiles.Sine(0.03, 0.025, np.pi), direction=(0.0, -1.0, 1.0))
    d = np.array([0.0, -1.0, 1.0]) / math.sqrt(2.0)
    for i in (1, 2):
        ref = solve_delayed(P.m, P.b, P.k, tau=lambda t: 0.03 + 0.025 * np.sin(np.pi * t),
                            force=step_force(d[i], 0.1), t_end=1.0, interval=0.005, breakpoints=[0.1])
        assert np.max(np.abs(run.trace["x_device"][:, i] - ref.x(T))) < 1e-9
    assert np.max(np.abs(run.trace["x_device"][:, 0])) < 1e-20  # no force along x, nothing moves there


def test_cartesian_against_a_tilted_plane_normal_is_the_wall_tangent_is_free():
    """A plane of normal n = (0, 0.6, 0.8) 1 mm from the start, pushed along d = (1, 1, 1)/sqrt 3: the normal
    coordinate n . x obeys the slider's unilateral wall with force (d . n) F_h; the motion in the plane is the free
    mass-damper's under the tangential force (closed form)."""
    n, x_wall, tau = np.array([0.0, 0.6, 0.8]), 1e-3, 0.01
    d = np.ones(3) / math.sqrt(3.0)
    run = cartesian(profiles.Constant(tau), environment=device.Environment("wall", x_wall, 0.0, normal=tuple(n)),
                    direction=tuple(d), normal=tuple(n))
    tip = run.trace["x_device"]
    ref, events = solve_wall(P.m, P.b, P.k, x_wall, 0.0, tau=tau, force=step_force(float(d @ n), 0.1), t_end=1.0,
                             breakpoints=[0.1])
    assert events and 0.1 < events[0] < 0.5  # contact made
    assert np.max(np.abs(tip @ n - ref.x(T))) < 1e-7
    tangential = d - (d @ n) * n
    s = np.clip(T - 0.1, 0, None)
    free = (s - P.m / P.b * (1 - np.exp(-P.b * s / P.m))) / P.b
    assert np.max(np.abs(tip - np.outer(tip @ n, n) - np.outer(free, tangential))) < 1e-9
    force = -run.trace["f_wall"]  # the remote force on the tip
    assert np.max(np.abs(force - np.outer(force @ n, n))) < 1e-15  # the plane pushes along its normal only
    assert (force @ n).max() <= 0.0  # along -n: it pushes, never pulls


def linear_step(loop: device3.LinearizedLoop, tau: float, force: np.ndarray, t_step: float, t: np.ndarray):
    """The tip displacement J0 dq(t) (m) of the linear delayed loop under a force step F H(t - t_step), by the
    method of steps (DOP853 at rtol 1e-12 on pieces no longer than tau, cut at the step), zero history."""
    starts: list[float] = []
    pieces: list = []

    def z(s: float) -> np.ndarray:
        if s <= 0.0 or not pieces:
            return np.zeros(6)
        return pieces[max(bisect.bisect_right(starts, s) - 1, 0)](s)

    end = float(t[-1])
    grid = sorted({*np.arange(0.0, end, tau).tolist(), t_step, end})
    z0 = np.zeros(6)
    for a, c in itertools.pairwise(grid):
        f = force if 0.5 * (a + c) >= t_step else np.zeros(3)
        piece = solve_ivp(lambda s, y: loop.A0 @ y + loop.A1 @ z(s - tau) + loop.B @ f, (a, c), z0,
                          method="DOP853", rtol=1e-12, atol=1e-16, dense_output=True)
        starts.append(a)
        pieces.append(piece.sol)
        z0 = piece.y[:, -1]
    return np.array([loop.J0 @ z(float(s))[3:] for s in t])


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.3, 0.2, 0.4), pytest.param((-0.5, 0.6, 0.1),
                                                                                marks=pytest.mark.slow)])
def test_phantom_small_motion_matches_the_linearized_delayed_loop(pose):
    """A 0.1 N tip step (0.125 mm at 800 N/m): MuJoCo's closed chain, gravity compensated, against the loop
    linearized at the pose, within 1e-3 of the response's peak (measured 2e-5 .. 4e-5: the nonlinearity)."""
    b, k, tau = 20.0, 800.0, 0.01
    params = ImpedanceParams(1.0, b, k)
    direction = np.array([0.3, -1.0, 0.5])
    setup = device3.Setup3("phantom_premium_1_5", direction=tuple(direction), pose=pose)
    run = device3.simulate3(params, device.Environment(), device.DeviceConfig(), profiles.Constant(tau),
                            inputs.Step(0.1, 0.05), 0.3, setup)
    t = run.trace["t"]
    x = run.trace["x_device"]  # the tip's displacement from its rest at the pose
    ref = linear_step(device3.linearized_phantom(pose, b, k), tau, 0.1 * direction / np.linalg.norm(direction),
                      0.05, t)
    assert np.max(np.abs(x - ref)) < 1e-3 * np.max(np.abs(ref))
    assert np.allclose(run.trace["joint_angles"][0], pose, rtol=0, atol=1e-12)  # it started at rest at the pose


def test_phantom_linearized_roots_at_home_are_the_three_scalar_loops():
    """At q = 0, J = diag(l1, l1, l2) (paper's frame) and M is diagonal: the loop splits into three scalar loops
    m_i s^2 + b s + k e^{-s tau} with m_i = M_ii / J_ii^2 (hand-decoupled)."""
    b, k, tau = 20.0, 800.0, 0.01
    roots = device3.linearized_phantom((0.0, 0.0, 0.0), b, k).roots(tau, 6)
    m = phantom.mass_matrix((0.0, 0.0, 0.0))
    p = phantom.PAPER
    scalar = np.concatenate([plant.impedance_roots(ImpedanceParams(m[i, i] / length ** 2, b, k), tau, 6)
                             for i, length in enumerate((p.l1, p.l1, p.l2))])
    scalar = scalar[np.argsort(-scalar.real)]
    for r in roots:
        assert np.min(np.abs(scalar - r)) < 1e-8 * abs(r)
    assert np.isclose(roots[0].real, scalar[0].real, rtol=1e-10)


def test_phantom_linearized_roots_zero_the_joint_space_determinant():
    q0, b, k, tau = (0.3, 0.2, 0.4), 20.0, 800.0, 0.02
    m = phantom.mass_matrix(q0)
    j = phantom.jacobian(q0)  # the paper's frame: J^T J does not depend on the frame (a rotation)
    for s in device3.linearized_phantom(q0, b, k).roots(tau, 6):
        matrix = m * s ** 2 + j.T @ j * (b * s + k * np.exp(-s * tau))
        scale = np.linalg.norm(m * s ** 2) ** 3
        assert abs(np.linalg.det(matrix)) < 1e-9 * scale


def test_phantom_joint_torques_are_j_transpose_f_against_the_motors_peaks():
    """At q = 0 a force toward the operator (world x, the paper's z) loads joint 3 only, by l2 F: the motor's
    peak 0.0234 N m/A x 5.5 A x 11.2 = 1.441 N m is reached at 8.48 N (hand-computed)."""
    q = np.zeros((2, 3))
    forces = np.array([[8.4, 0.0, 0.0], [8.6, 0.0, 0.0]])
    limits = device3.tip_force_limits(q, forces)
    assert np.allclose(limits["torques"][:, :2], 0.0, atol=1e-15)
    assert np.allclose(limits["torques"][:, 2], 0.170 * forces[:, 0], rtol=1e-14)
    assert limits["over_peak"] == 1
    assert limits["peak_share"] == pytest.approx(8.6 * 0.170 / (0.0234 * 5.5 * 11.2), rel=1e-12)


def test_cartesian_spring_runs_end_to_end(tmp_path):
    """The shipped experiment: its step settles at d / k per axis (the delayed loop's static gain 1/k)."""
    result = main(["run", "experiments/cartesian3_spring.toml", "--out", str(tmp_path), "--set", "output.record=false",
                   "--set", "run.duration=0.6"])
    assert result == 0
    import json

    summary = json.loads((tmp_path / "cartesian3_spring.json").read_text())["summary"]
    assert np.allclose(summary["axes3"]["final_displacement"], D / P.k, rtol=0, atol=2e-7)
    assert summary["step"]["x_final"] == pytest.approx(1.0 / P.k)
    assert summary["margin"]["tau_star"] == pytest.approx(0.0701636, abs=1e-7)  # each axis is the paper's loop
    assert set(summary["units"]) >= {"axes3.final_displacement", "axes3.peak_displacement"}


BAD = [
    ("[device]\nmodel = 'cartesian3'\ndirection = [1.0, 2.0]\n", "device.direction", "must hold 3 numbers"),
    ("[device]\nmodel = 'cartesian4'\n", "device.model", "must be one of slider, cartesian3"),
    ("[device]\ndirection = [0.0, 1.0, 0.0]\n", "device.direction", "applies to a three-axis model only"),
    ("[device]\nmodel = 'cartesian3'\npose = [0.1, 0.0, 0.0]\n", "device.pose", "applies to model"),
    ("[device]\nmodel = 'phantom_premium_1_5'\npose = [0.0, 3.0, 0.0]\n", "device.pose", "joint limits"),
    ("[device]\nmodel = 'cartesian3'\n[environment]\nkind = 'wall'\nnormal = [0.0, 0.0]\n", "environment.normal",
     "must hold 3 numbers"),
    ("[device]\nmodel = 'cartesian3'\n[environment]\nnormal = [0.0, 0.0, 1.0]\n", "environment.normal",
     "applies to kind = 'wall' only"),
    ("[device]\nmodel = 'cartesian3'\nsampled = true\n", "device.sampled", "the joint servo is the PHANToM's"),
    ("[device]\nmodel = 'phantom_premium_1_5'\nsampled = true\nencoder = 1e-4\n", "device.encoder",
     "a slider's servo key"),
    ("[device]\nmodel = 'phantom_premium_1_5'\njoint_encoders = true\n", "device.joint_encoders", "sampled = true"),
    ("[device]\nmodel = 'cartesian3'\n[controller]\nkind = 'damping'\ndamping = 10.0\n", "controller",
     "not on a three-axis"),
]


def _text(extra: str) -> str:
    return ('name = "probe"\n[run]\nduration = 0.05\n[input]\nkind = "step"\n[delay]\nkind = "constant"\n'
            'value = 0.01\n' + extra)


@pytest.mark.parametrize("extra, key, reason", BAD, ids=[b[1] + ":" + b[2][:12] for b in BAD])
def test_bad_three_axis_input_names_the_key(tmp_path, extra, key, reason):
    path = tmp_path / "exp.toml"
    path.write_text(_text(extra))
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert info.value.key == key and reason in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("extra, key, reason", BAD[:2], ids=["direction", "model"])
def test_bad_three_axis_input_at_the_cli_exits_2_in_one_line(tmp_path, capsys, extra, key, reason):
    path = tmp_path / "exp.toml"
    path.write_text(_text(extra))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and reason in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()


def test_phantom_wall_runs_end_to_end_and_says_it_has_no_one_axis_margin(tmp_path):
    """experiments/phantom_wall.toml: the tip pressed onto the tilted plane; the summary's margin refuses the
    one-axis answer; the plane pushes along its normal only; the remote force asks for less than a motor's peak."""
    import json

    assert main(["run", "experiments/phantom_wall.toml", "--out", str(tmp_path), "--set", "output.record=false",
                 "--set", "run.duration=0.4"]) == 0
    summary = json.loads((tmp_path / "phantom_wall.json").read_text())["summary"]
    assert summary["margin"]["exact"] is None and "PHANToM" in summary["margin"]["reason"]
    axes3 = summary["axes3"]
    assert axes3["model"] == "phantom_premium_1_5" and axes3["pose"] == [0.2, 0.3, 0.4]
    n = np.array([0.0, 0.3, -1.0]) / np.linalg.norm([0.0, 0.3, -1.0])
    peak = np.array(axes3["peak_abs_f_remote"])
    assert peak[0] == 0.0 and peak[1] / peak[2] == pytest.approx(abs(n[1] / n[2]), rel=1e-12)
    assert 0.0 < axes3["joint_torque_peak_share"] < 1.0 and axes3["over_peak_instants"] == 0
    assert axes3["linearized"]["exact"] is None


def sampled_linear(loop: device3.LinearizedLoop, period: float, lag: int, force: np.ndarray, step_tick: int,
                   n: int) -> np.ndarray:
    """The tip displacement J0 dq_k (m) at the ticks of the PHANToM's joint servo, linearized at the pose: the exact
    zero-order-hold map of z' = A0 z + [M0^-1; 0] u (the tip damper continuous) under the joint torques held over
    each period, u_k = J0^T (F_h,k d + F_k), F_k = -k J0 dq_{k - lag} (0 before), from the matrix exponential."""
    from scipy.linalg import expm

    b_tau = np.vstack([np.linalg.inv(loop.M0), np.zeros((3, 3))])
    big = np.zeros((9, 9))
    big[:6, :6], big[:6, 6:] = loop.A0, b_tau
    e = expm(big * period)
    phi, gamma = e[:6, :6], e[:6, 6:]
    z = np.zeros((n + 1, 6))
    for i in range(n):
        dq_old = z[i - lag, 3:] if i - lag >= 0 else None
        f = -800.0 * loop.J0 @ dq_old if dq_old is not None else np.zeros(3)
        u = loop.J0.T @ ((force if i >= step_tick else 0.0) + f)
        z[i + 1] = phi @ z[i] + gamma @ u
    return z[:, 3:] @ loop.J0.T


def test_phantom_joint_servo_matches_the_linearized_sampled_loop():
    """The PHANToM's joint servo (exact angles, the spring from the reading 10 ticks old, J(q)^T F to the motors,
    held) under a 0.1 N step: the exact zero-order-hold map of the loop linearized at the pose, within 1e-3 of the
    peak; through its encoders the counts are the nearest of the true angles'."""
    b, k, tau, pose = 20.0, 800.0, 0.01, (0.3, 0.2, 0.4)
    direction = np.array([0.3, -1.0, 0.5])
    setup = device3.Setup3("phantom_premium_1_5", direction=tuple(direction), pose=pose)
    config = device.DeviceConfig(sampled=True, model="phantom_premium_1_5", pose=pose)
    run = servo3.simulate_servo3(ImpedanceParams(1.0, b, k), device.Environment(), config, profiles.Constant(tau),
                                 inputs.Step(0.1, 0.05), 0.3, setup)
    assert run.plan.substeps == 26  # ceil(40 x (20 N s/m / 0.03156 kg) x 1 ms) = ceil(25.35): h b / m_tip <= 0.025
    x = run.trace["x_device"]  # the tip's displacement from its rest at the pose
    ref = sampled_linear(device3.linearized_phantom(pose, b, k), 1e-3, 10, 0.1 * direction / np.linalg.norm(direction),
                         50, len(x) - 1)
    assert np.max(np.abs(x - ref)) < 1e-3 * np.max(np.abs(ref))
    counted = device.DeviceConfig(sampled=True, model="phantom_premium_1_5", pose=pose, joint_encoders=True)
    coarse = servo3.simulate_servo3(ImpedanceParams(1.0, b, k), device.Environment(), counted,
                                    profiles.Constant(tau), inputs.Step(2.0, 0.05), 0.3, setup)
    q = coarse.trace["joint_angles"]
    delta = 2 * np.pi / (1024 * np.array([13.3, 11.2, 11.2]))
    assert np.array_equal(coarse.trace["joint_counts"], np.floor((q - np.array(pose)) / delta + 0.5))
    assert np.max(np.abs(coarse.trace["joint_counts"])) >= 3  # it moved by counts


@pytest.mark.parametrize("netem, plane", [("delay 20ms 5ms", False),
                                          ("delay 30ms 10ms 25% distribution normal loss gemodel 1% 10% 70% 0.1% "
                                           "duplicate 1% reorder 25% 50%", True)])
def test_cartesian_under_packets_matches_the_held_force_reference_per_axis(netem, plane):
    """One packet a sample of the force vector (netem's jitter, loss, duplicates, reordering): each axis against
    the spring, or the normal coordinate against a tilted plane, is the one-axis handle under the same packet stream
    integrated exactly (tests/reference.py held_force_reference, no receiver of the testbed's): measured 1e-10 m."""
    from reference import held_force_reference

    from testbed.execution.experiment import from_config

    n_ = np.array([0.0, 0.6, 0.8])
    env = {"kind": "wall", "x_wall": 2e-4, "normal": n_.tolist()} if plane else {}
    direction = [0.0, 0.6, 0.8] if plane else [1.0, 2.0, -0.5]
    exp = from_config({"name": "p3", "run": {"duration": 0.6},
                       "input": {"kind": "square", "amplitude": 1.0, "frequency": 4.0},
                       "delay": {"seed": 5, "kind": "network", "netem": netem},
                       "device": {"model": "cartesian3", "direction": direction}, "environment": env})
    result = device3.simulate3(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration)
    log, _ = exp.delay.packets()
    sub, h, n = result.plan.substeps, result.plan.dt, len(result.trace["t"]) - 1
    tip = result.trace["x_device"]
    axes = [(n_, (2e-4, 0.0))] if plane else [(np.eye(3)[i], None) for i in range(3)]
    for axis, wall in axes:
        ref = held_force_reference(P.m, P.b, P.k, send=log.send, arrival=log.arrival, period=exp.delay.period, step=h,
                                   steps=n * sub, operator=result.trace["f_operator"] @ axis, substeps=sub,
                                   wall=wall)[::sub]
        assert np.max(np.abs(tip @ axis - ref[:, 0])) < 1e-9


def test_a_three_axis_recording_reads_back_its_columns(tmp_path):
    """The recording of a three-axis run holds the x, y, z columns of its tip (``x_device`` at /device/x/1..3; and
    the 3D view's tip, force arrow and trail), reads back into the run's own (K, 3) trace and verifies."""
    from testbed.execution.verify import verify
    from testbed.recording import record

    assert main(["run", "experiments/cartesian3_spring.toml", "--out", str(tmp_path), "--set",
                 "run.duration=0.2"]) == 0
    trace = record.load_trace(tmp_path / "cartesian3_spring.rrd")
    tip = trace["x_device"]
    assert tip.shape == (201, 3)
    assert trace["v_device"].shape == trace["f_operator"].shape == trace["f_wall"].shape == (201, 3)
    # the step (at 0.1 s) moves the tip along d from the origin: its components keep the direction's ratios
    assert np.allclose(tip[-1] / np.linalg.norm(tip[-1]), D, rtol=0, atol=1e-12)
    assert np.array_equal(trace["f_operator"][-1], D)  # the 1 N step along d
    result = verify(tmp_path / "cartesian3_spring.rrd")
    assert result.ok and {"x_device", "f_wall"} <= {d.key for d in result.deviations}


@pytest.mark.parametrize("command", ["bilateral-roots", "zwidth", "transparency"])
def test_one_axis_analyses_refuse_a_three_axis_device_in_one_line(command, tmp_path, capsys):
    """The slider's analyses would answer with the slider's numbers for a three-axis device: refused, naming the key."""
    from testbed.config.load import shipped_experiment

    argv = [command, str(shipped_experiment("cartesian3_contact.toml"))] + (["--out", str(tmp_path / "o")]
                                                                           if command == "zwidth" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "device.model" in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


def test_the_trace_takes_a_device_series_as_one_or_three_axes_only():
    """``x_device`` is (K,) on the slider or (K, 3) on a three-axis device; two columns are refused, naming it."""
    from testbed.recording.trace import Trace

    t = np.arange(4) * 1e-3
    for shape in ((4,), (4, 3)):
        assert Trace.of({"t": t, "x_device": np.zeros(shape)})["x_device"].shape == shape
    with pytest.raises(ValueError, match="series x_device: shape"):
        Trace.of({"t": t, "x_device": np.zeros((4, 2))})
