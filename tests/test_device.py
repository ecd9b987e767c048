"""The device scene and loop: parameters from the experiment, MuJoCo's native buffer on the force path, the
physics-step rule, and runs past the delay margin."""

import math

import mujoco
import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.physics import device, inputs, profiles
from testbed.physics.plant import ImpedanceParams, impedance_roots

P = ImpedanceParams()


def test_scene_parameters_come_from_the_experiment_not_the_xml():
    params = ImpedanceParams(m=2.5, b=40.0, k=700.0)
    env = device.Environment("wall", x_wall=0.003, damping=5.0)
    plan = device.plan_physics(profiles.Constant(0.02), env, device.DeviceConfig(control_dt=0.002))
    model = device.build_model(params, env, plan, tau0=0.02)
    assert model.body("handle").mass[0] == 2.5
    assert model.dof_damping[0] == 40.0
    assert model.opt.timestep == 0.002
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.body("wall").pos[0] == 0.003
    wall = model.actuator("wall").id
    nsample, interp = model.actuator_history[wall]
    assert model.actuator_delay[wall] == 0.02 and nsample >= math.ceil(0.02 / 0.002) and interp == 2  # cubic
    # the XML on disk still has its placeholders
    text = device.scene_path().read_text()
    assert 'damping="100"' in text and 'mass="1"' in text


def test_scene_has_named_sensors_and_actuators():
    model = device.build_model(P, device.Environment(), device.plan_physics(
        profiles.Constant(0.01), device.Environment(), device.DeviceConfig()))
    for name in device.SENSORS:
        assert model.sensor(name).id >= 0
    assert model.actuator("operator").id == 0 and model.actuator("wall").id == 1


def test_force_path_is_mujocos_buffer_read_at_time_minus_delay():
    """With a delay of exactly 20 control steps, the wall force at step k is k x at step k - 20, to round-off."""
    run = device.simulate(P, device.Environment(), device.DeviceConfig(), profiles.Constant(0.02),
                          inputs.Step(1.0, 0.1), 0.5)
    x, f = run.trace["x_device"], run.trace["f_wall"]
    assert np.max(np.abs(f[20:] - P.k * x[:-20])) < 1e-12 * P.k
    model = device.build_model(P, device.Environment(), run.plan, tau0=0.02)
    assert model.actuator_history[1][0] == run.plan.nsample > 0  # the delay lives in mjData.history
    assert model.nhistory > 0


@pytest.mark.parametrize("tau, substeps", [(0.07 / 136, 6), (0.001, 3), (0.0015, 2), (0.003, 1), (0.05, 1)])
def test_physics_step_rule(tau, substeps):
    plan = device.plan_physics(profiles.Constant(tau), device.Environment(), device.DeviceConfig())
    assert plan.substeps == substeps  # ceil(3 * 1 ms / tau), by hand
    assert plan.resolved and tau >= 3 * plan.dt * (1 - 1e-9)
    assert plan.capacity == tau and plan.nsample * plan.dt >= tau


def test_undelayed_spring_uses_a_continuous_spring():
    plan = device.plan_physics(profiles.Constant(0.0), device.Environment(), device.DeviceConfig())
    assert not plan.delayed and plan.substeps == 1 and plan.nsample == 0


def test_buffer_capacity_follows_the_profile_maximum_and_rejects_more():
    plan = device.plan_physics(profiles.Sine(0.03, 0.025, math.pi), device.Environment(), device.DeviceConfig())
    assert plan.capacity == pytest.approx(0.055) and plan.nsample * plan.dt >= 0.055
    with pytest.raises(ConfigError, match="buffer_capacity"):
        device.plan_physics(profiles.Constant(0.08), device.Environment(), device.DeviceConfig(buffer_capacity=0.07))


def test_time_varying_delay_is_applied_every_step():
    profile = profiles.Table((0.0, 0.5), (0.01, 0.05))
    run = device.simulate(P, device.Environment(), device.DeviceConfig(), profile, inputs.Step(1.0, 0.0), 0.5)
    assert np.allclose(run.trace["tau"], np.interp(run.trace["t"], [0, 0.5], [0.01, 0.05]))


def test_growth_past_the_margin_matches_the_rightmost_root():
    """At tau = 0.075 s > tau* the oscillation grows like exp(Re(lambda_1) t) at Im(lambda_1) rad/s."""
    tau = 0.075
    run = device.simulate(P, device.Environment(), device.DeviceConfig(), profiles.Constant(tau),
                          inputs.Step(1.0, 0.1), 3.0)
    assert run.stopped is None
    t, e = run.trace["t"], run.trace["x_device"] - 1.0 / P.k
    lam = impedance_roots(P, tau, count=2)[0]
    assert lam.real > 0
    late = t > 1.0  # after the fast roots have died out
    peaks = [i for i in np.flatnonzero(late)[1:-1] if e[i] > e[i - 1] and e[i] >= e[i + 1] and e[i] > 0]
    growth = np.polyfit(t[peaks], np.log(e[peaks]), 1)[0]
    period = np.mean(np.diff(t[peaks]))
    assert growth == pytest.approx(lam.real, rel=0.03)
    assert 2 * math.pi / period == pytest.approx(lam.imag, rel=0.01)


def test_unstable_run_stops_cleanly_at_the_position_bound():
    run = device.simulate(P, device.Environment(), device.DeviceConfig(position_bound=0.01),
                          profiles.Constant(0.075), inputs.Step(1.0, 0.1), 60.0)
    assert run.stopped is not None and "position_bound" in run.stopped
    x = run.trace["x_device"]
    assert abs(x[-1]) >= 0.01 and np.all(np.abs(x[:-1]) < 0.01)  # stops at the first sample past the bound
    assert len(run.trace["t"]) == len(x) < 60001
    assert all(len(v) == len(x) for v in run.trace.values())


def test_a_run_on_a_kept_mjdata_is_the_run_on_a_new_one():
    # the loop keeps a finished run's MjData for the next run of its scene, reset by mj_resetData: after a run
    # that stopped past its bound mid-swing (its state, buffers and histories far from rest), the next run of the
    # scene must give the bits of the same run on a newly allocated MjData
    args = (P, device.Environment(), device.DeviceConfig(position_bound=0.01), profiles.Constant(0.075))
    device._DATA.free.clear()
    unstable = device.simulate(*args, inputs.Step(1.0, 0.1), 60.0)
    assert unstable.stopped is not None
    (kept,) = [data for _, _, data in device._DATA.free.values()]
    after = device.simulate(*args, inputs.PRBS(0.5, seed=2), 1.5)
    assert [data for _, _, data in device._DATA.free.values()] == [kept]  # the same MjData served the second run
    device._DATA.free.clear()
    new = device.simulate(*args, inputs.PRBS(0.5, seed=2), 1.5)
    assert [data for _, _, data in device._DATA.free.values()] != [kept]
    for key in new.trace:
        assert np.array_equal(after.trace[key], new.trace[key]), key


def test_a_kept_model_gets_the_next_runs_delay_back():
    # the kept model is the one a varying delay wrote its delays into, step by step (ending at 0.03 s): the next
    # run of the same compiled scene at a constant 0.06 s writes no delay as it goes, and must read its own
    env, cfg = device.Environment(), device.DeviceConfig()
    varying, constant = profiles.Table((0.0, 0.5), (0.06, 0.03)), profiles.Constant(0.06)
    assert device.plan_physics(varying, env, cfg) == device.plan_physics(constant, env, cfg)  # one scene
    device._DATA.free.clear()
    device.simulate(P, env, cfg, varying, inputs.Step(1.0, 0.1), 0.5)
    (model,) = [m for _, m, _ in device._DATA.free.values()]
    assert model.actuator_delay[model.actuator("wall").id] == pytest.approx(0.03, abs=1e-4)
    run = device.simulate(P, env, cfg, constant, inputs.Step(1.0, 0.1), 0.5)
    assert [m for _, m, _ in device._DATA.free.values()] == [model]  # the kept model served the run
    x, f = run.trace["x_device"], run.trace["f_wall"]
    assert np.max(np.abs(f[60:] - P.k * x[:-60])) < 1e-12 * P.k  # k x of 60 control steps before: 0.06 s


def test_same_inputs_same_numbers():
    args = (P, device.Environment(), device.DeviceConfig(), profiles.Uniform(0.001, 0.07, seed=3),
            inputs.PRBS(1.0, seed=5), 0.5)
    a, b = device.simulate(*args), device.simulate(*args)
    for key in a.trace:
        assert np.array_equal(a.trace[key], b.trace[key])


def _step_by_step(params, env, device_config, tau, force, duration):
    """The loop by its definition, on the same compiled scene: before every physics step the operator's force and
    the spring's command k x of the current position, one ``mj_step`` at a time; the sensors of each control instant
    (those of the step's first forward pass), and the last instant's after a forward pass."""
    plan = device.plan_physics(profiles.Constant(tau), env, device_config)
    model = device.build_model(params, env, plan, interp=device_config.interp, tau0=tau)
    data = mujoco.MjData(model)
    t = device.control_times(duration, device_config.control_dt)
    fh = force.sample(t, device_config.control_dt)
    rows = np.empty((len(t), len(device.SENSORS)))
    for k in range(len(t) - 1):
        data.ctrl[0] = fh[k]
        for i in range(plan.substeps):
            data.ctrl[1] = params.k * data.qpos[0]
            mujoco.mj_step(model, data)
            if i == 0:
                rows[k] = data.sensordata
    data.ctrl[0], data.ctrl[1] = fh[-1], params.k * data.qpos[0]
    mujoco.mj_forward(model, data)
    rows[-1] = data.sensordata
    return rows


@pytest.mark.parametrize("tau, interp, chunk", [(0.0205, "cubic", 17), (0.02, "cubic", 17), (0.0199999, "linear", 16),
                                                (0.04752, "cubic", 44), (0.007, "zoh", 4), (0.0045, "cubic", 1)])
def test_the_loop_in_chunks_leaves_the_bits_of_the_step_by_step_loop(tau, interp, chunk):
    # a constant delay and a step: the loop steps MuJoCo in chunks shorter than the delay and writes the spring's
    # command k x of each step into the buffer after each chunk; the buffer, so the run, must be bit for bit the
    # loop that writes it before every step (20.5 ms: a chunk at the edge of its length, 4.5 ms: steps one by one)
    cfg = device.DeviceConfig(interp=interp)
    run = device.simulate(P, device.Environment(), cfg, profiles.Constant(tau), inputs.Step(1.0, 0.1), 1.5)
    reference = _step_by_step(P, device.Environment(), cfg, tau, inputs.Step(1.0, 0.1), 1.5)
    assert device.chunk_steps(tau, 0.001, 1000) == chunk  # the delay's whole steps less 3, by hand
    for col, name in enumerate(("x_device", "v_device", "f_operator", "f_wall")):
        assert np.array_equal(run.trace[name], reference[:, col]), name


def test_a_chunk_as_long_as_the_delay_would_read_what_it_has_not_written(monkeypatch):
    # the room CHUNK_ROOM keeps between a chunk and the delay is needed: at tau = 20.5 steps a chunk of 20 reads,
    # in its last step's cubic, a sample the chunk wrote with a stale command; the run then leaves the reference
    cfg = device.DeviceConfig()
    reference = _step_by_step(P, device.Environment(), cfg, 0.0205, inputs.Step(1.0, 0.1), 1.5)
    monkeypatch.setattr(device, "CHUNK_ROOM", 0)
    run = device.simulate(P, device.Environment(), cfg, profiles.Constant(0.0205), inputs.Step(1.0, 0.1), 1.5)
    assert not np.array_equal(run.trace["x_device"], reference[:, 0])
    monkeypatch.setattr(device, "CHUNK_ROOM", 1)  # floor(tau / h) - 1: the measured edge, still the same bits
    run = device.simulate(P, device.Environment(), cfg, profiles.Constant(0.0205), inputs.Step(1.0, 0.1), 1.5)
    assert np.array_equal(run.trace["x_device"], reference[:, 0])
