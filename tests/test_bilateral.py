"""The bilateral loop: MuJoCo's contact calibrated against the configured wall, the
device, the slave and the contact against an independent method-of-steps reference, the multi-delay roots
against Lambert W and the argument principle, the physics-step rule, the shipped experiments and bad input.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from reference import solve_bilateral, step_force
from scipy.optimize import least_squares
from scipy.special import lambertw

import testbed
from testbed import cli
from testbed.config.load import shipped_experiment
from testbed.physics import bilateral as bl
from testbed.physics import device, inputs, profiles
from testbed.physics.dde import characteristic_roots, characteristic_roots_multi
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams()  # the paper's master: m = 1 kg, b = 100 N s/m
SCENE = bl.resolve_scene("remote_wall.xml", None)
D = bl.IMPEDANCE


def run_loop(remote, *, tau_f=0.015, tau_b=0.02, operator=bl.Operator(), force=inputs.Step(1.0, 0.1),
             duration=0.4, config=device.DeviceConfig()):
    return bl.simulate(P, remote, operator, config, profiles.Constant(tau_b), profiles.Constant(tau_f), force,
                       duration, scene=SCENE)


# ------------------------------------------------------------------------------------------ roots, several delays


def test_multi_delay_roots_of_a_decoupled_system_are_lambert_w_branches():
    """diag(z1' = a1 z1 + c1 z1(t - t1), z2' = a2 z2 + c2 z2(t - t2)): each scalar DDE's roots are
    s = a + W_k(c tau e^{-a tau}) / tau (scipy's Lambert W, all branches), and the system's are their union."""
    a1, c1, t1, a2, c2, t2 = -1.0, -2.0, 0.5, 0.5, -3.0, 0.3
    roots = characteristic_roots_multi(np.diag([a1, a2]), [(np.diag([c1, 0.0]), t1), (np.diag([0.0, c2]), t2)], 8)
    exact = np.array([a + lambertw(c * t * math.exp(-a * t), k) / t
                      for a, c, t in ((a1, c1, t1), (a2, c2, t2)) for k in range(-8, 9)])
    exact = exact[np.argsort(-exact.real)][:8]
    for r in roots:
        assert np.min(np.abs(exact - r)) < 1e-9 * (1 + abs(r))
    assert np.allclose(np.sort(roots.real), np.sort(exact.real), atol=1e-9)


def test_multi_delay_with_one_delay_is_the_one_delay_method():
    a0, a1 = np.array([[-100.0, 0.0], [1.0, 0.0]]), np.array([[0.0, -2000.0], [0.0, 0.0]])
    one = characteristic_roots(a0, a1, 0.04, 6)
    # two terms of the same delay add up; a zero delay joins A0
    split = characteristic_roots_multi(a0 - np.eye(2), [(0.5 * a1, 0.04), (0.5 * a1, 0.04), (np.eye(2), 0.0)], 6)
    assert np.array_equal(one, characteristic_roots_multi(a0, [(a1, 0.04)], 6))
    assert np.allclose(split, one, rtol=1e-12)


def test_multi_delay_roots_leave_none_out_by_the_argument_principle():
    """A coupled two-state system with three delays: the number of zeros of det(s I - A0 - sum A_k e^{-s tau_k})
    in a rectangle, counted by the winding of the determinant along its edge, is the number of returned roots
    in it."""
    a0 = np.array([[-2.0, 1.0], [-0.5, -1.0]])
    terms = [(np.array([[-1.5, 0.0], [0.7, 0.0]]), 0.3), (np.array([[0.0, 0.8], [0.0, -1.2]]), 0.7),
             (np.array([[0.4, -0.3], [0.2, 0.1]]), 1.0)]
    roots = characteristic_roots_multi(a0, terms, 12)
    re = np.unique(np.round(roots.real, 9))[::-1]
    sigma = 0.5 * (re[-2] + re[-3])  # between two real parts of the returned roots: complete right of it
    height = 60.0
    corners = [complex(sigma, -height), complex(8.0, -height), complex(8.0, height), complex(sigma, height)]
    path = np.concatenate([np.linspace(a, b, 20000, endpoint=False) for a, b in zip(corners, corners[1:] + corners[:1],
                                                                                     strict=True)])
    matrices = path[:, None, None] * np.eye(2) - a0 - sum(a * np.exp(-path * t)[:, None, None] for a, t in terms)
    det = np.linalg.det(matrices)
    winding = np.sum(np.diff(np.unwrap(np.angle(np.append(det, det[0]))))) / (2 * np.pi)
    inside = np.sum((roots.real > sigma) & (np.abs(roots.imag) < height))
    assert round(winding) == inside and abs(winding - round(winding)) < 1e-6
    assert inside >= 6


# ------------------------------------------------------------------------------------------ the contact


@pytest.mark.parametrize(("wall_k", "wall_b"), [(1e4, 10.0), (1e5, 50.0)])
def test_contact_force_matches_the_configured_wall_within_one_percent(wall_k, wall_b):
    """A pressing run (position-force, 1 N from t = 0, the wall 2 mm away): MuJoCo's contact force against the
    penetration delta and its rate, fitted by least squares over the contact, gives wall_k and wall_b within 1 %;
    and the hand-derived rest state: f = F_h = 1 N and wall_k delta = (1 - d) f, d = 1e-4 (docs/bilateral.md)."""
    remote = bl.Remote(kind="mujoco", wall_x=0.002, wall_k=wall_k, wall_b=wall_b)
    run = run_loop(remote, tau_f=0.02, force=inputs.Step(1.0, 0.0), duration=2.0)
    f, delta, rate = run.trace["f_contact"], run.trace["x_remote"] - 0.002, run.trace["v_remote"]
    touch = f > 0
    assert touch.sum() > 1500 and f.min() >= 0.0
    (k, b), *_ = np.linalg.lstsq(np.column_stack([delta[touch], rate[touch]]), f[touch], rcond=None)
    assert abs(k / wall_k - 1) < 0.01 and abs(b / wall_b - 1) < 0.01
    assert abs(f[-1] - 1.0) < 1e-6
    assert abs(wall_k * delta[-1] - (1 - D) * f[-1]) < 1e-6


def test_contact_force_at_rest_is_the_hand_derived_regularized_spring():
    """The slave held at rest 0.1 mm into a 1e4 N/m wall, the master at 0: MuJoCo's normal force is
    wall_k delta + d F_push with F_push = the unconstrained push = -coupling_k delta (the coupling pulls back):
    1 N - 1e-4 * 0.2 N (docs/bilateral.md, "The contact and its calibration")."""
    import mujoco

    remote = bl.Remote(kind="mujoco", wall_x=0.0)
    plan = bl.plan_channels(profiles.Constant(0.02), profiles.Constant(0.02), remote, device.DeviceConfig())
    model = bl.build_model(P, remote, bl.Operator(), plan, scene=SCENE)
    data = mujoco.MjData(model)
    data.qpos[model.jnt_qposadr[model.joint(bl.PREFIX + "slave_slide").id]] = 1e-4
    mujoco.mj_forward(model, data)
    force = np.zeros(6)
    mujoco.mj_contactForce(model, data, 0, force)
    assert data.ncon == 1 and abs(force[0] - (1e4 * 1e-4 + D * (-2000.0 * 1e-4))) < 1e-12


def test_physics_step_rule_resolves_delays_and_the_stiff_wall():
    """Hand-computed: a 1e5 N/m wall on a 1 kg slave (coupling 2000 N/m) has T = sqrt(1 / 102000) = 3.13 ms:
    ceil(10 * 1 ms / 3.13 ms) = 4 substeps; a 0.5 ms forward delay asks ceil(3 * 1 / 0.5) = 6."""
    stiff = bl.Remote(kind="mujoco", wall_k=1e5)
    plan = bl.plan_channels(profiles.Constant(0.02), profiles.Constant(0.02), stiff, device.DeviceConfig())
    assert plan.physics.substeps == 4 and plan.physics.resolved
    assert abs(plan.time_constant - math.sqrt(1 / 102000)) < 1e-15
    short = bl.plan_channels(profiles.Constant(0.02), profiles.Constant(0.0005), stiff, device.DeviceConfig())
    assert short.physics.substeps == 6 and short.forward_nsample == math.ceil(0.0005 / (1e-3 / 6)) + 3
    none = bl.plan_channels(profiles.Constant(0.02), None, stiff, device.DeviceConfig())
    assert not none.physics.resolved and not none.forward_delayed and "forward channel" in none.physics.rule


# ------------------------------------------------------------------------------------------ exact in the linear cases

T = np.arange(401) * 1e-3


def reference(remote, architecture, *, wall, tau_f=0.015, tau_b=0.02, hand=None):
    sol = solve_bilateral(m=P.m, b=P.b, ms=remote.mass, ds=remote.damping, kc=remote.coupling_k,
                          bc=remote.coupling_b, tau_f=tau_f, tau_b=tau_b, architecture=architecture,
                          force=step_force(0.01 if hand else 1.0, 0.1), t_end=0.4, breakpoints=[0.1],
                          wall=(remote.wall_x, remote.wall_k, remote.wall_b) if wall else None, hand=hand)
    return np.array([sol(float(t)) for t in T])


def test_free_space_matches_the_method_of_steps():
    """Free space (the wall out of reach), position-position: a linear DDE with delays tau_f, tau_b and
    tau_f + tau_b (measured ~1e-8 m; bound 1e-7 m)."""
    remote = bl.Remote(kind="mujoco", architecture="position-position", wall_x=0.5)
    run = run_loop(remote)
    z = reference(remote, "position-position", wall=False)
    assert np.max(np.abs(run.trace["x_device"] - z[:, 0])) < 1e-7
    assert np.max(np.abs(run.trace["x_remote"] - z[:, 2])) < 1e-7
    assert np.all(run.trace["f_contact"] == 0.0)


@pytest.mark.parametrize("architecture", ["position-position", "position-force"])
def test_permanent_contact_matches_the_method_of_steps(architecture):
    """The wall's face at the slave's start, pressed from the first motion on: the linear spring-damper of the
    reference never releases (f >= 0 throughout) and MuJoCo's contact follows it to ~1e-8 m, the size of its
    regularization d F_push / wall_k (bound 1e-6 m)."""
    remote = bl.Remote(kind="mujoco", architecture=architecture, wall_x=0.0, wall_k=1e4, wall_b=10.0)
    run = run_loop(remote)
    z = reference(remote, architecture, wall=True)
    f_ref = remote.wall_k * z[:, 2] + remote.wall_b * z[:, 3]
    assert f_ref.min() > -1e-9  # permanent contact
    assert np.max(np.abs(run.trace["x_device"] - z[:, 0])) < 1e-6
    assert np.max(np.abs(run.trace["x_remote"] - z[:, 2])) < 1e-6
    assert np.max(np.abs(run.trace["f_contact"] - np.clip(f_ref, 0, None))) < 1e-3 * np.max(f_ref)


def test_the_hand_operator_matches_the_method_of_steps():
    """The impedance operator (the published hand: 0.554 kg on the handle, 6.45 N s/m, 135 N/m) pulling toward
    x_d = 1 cm from t = 0.1 s, position-position, free space."""
    remote = bl.Remote(kind="mujoco", architecture="position-position", wall_x=0.5)
    hand = bl.Operator(kind="impedance")
    run = run_loop(remote, operator=hand, force=inputs.Step(0.01, 0.1))
    z = reference(remote, "position-position", wall=False, hand=(hand.mass, hand.damping, hand.stiffness))
    assert np.max(np.abs(run.trace["x_device"] - z[:, 0])) < 1e-7
    fh = hand.stiffness * (np.where(T >= 0.1 - 1e-9, 0.01, 0.0) - z[:, 0]) - hand.damping * z[:, 1]
    assert np.max(np.abs(run.trace["f_operator"] - fh)) < 1e-5


def test_the_rightmost_contact_root_is_the_device_s_oscillation():
    """Position-force against a 1e5 N/m wall without contact damping: the rightmost root of the loop's DDE in
    contact is the frequency and decay of MuJoCo's contact force late in the pressing run (fitted, 1 %)."""
    remote = bl.Remote(kind="mujoco", wall_x=0.0, wall_k=1e5, wall_b=0.0)
    root = bl.loop_roots(P, remote, bl.Operator(), 0.02, 0.02, contact=True, count=2)[0]
    run = run_loop(remote, tau_f=0.02, force=inputs.Step(1.0, 0.0), duration=1.6)
    late = run.trace["t"] >= 0.8
    t, f = run.trace["t"][late] - 0.8, run.trace["f_contact"][late]
    spectrum = np.abs(np.fft.rfft(f - f.mean()))
    omega0 = 2 * np.pi * np.fft.rfftfreq(len(f), 1e-3)[np.argmax(spectrum)]

    def residual(p):
        c, s, w, a, b = p
        return c + np.exp(s * t) * (a * np.cos(w * t) + b * np.sin(w * t)) - f

    fit = least_squares(residual, [f.mean(), 0.0, omega0, 0.1, 0.1], xtol=1e-14, ftol=1e-14)
    sigma, omega = fit.x[1], fit.x[2]
    assert root.real < 0 and abs(omega - root.imag) < 0.01 * root.imag
    assert abs(sigma - root.real) < 0.01 * abs(root.real)


# ------------------------------------------------------------------------------------------ shipped, recorded


@pytest.fixture(scope="module")
def step_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bilateral_step")
    (result,) = testbed.run(testbed.load_experiment(shipped_experiment("bilateral_step.toml")), out)
    return result


def test_shipped_step_drifts_at_the_hand_derived_velocity(step_run):
    """Position-position in free space: at rest in the end both move at F_h / (b + damping) = 1 / 110 m/s and
    the coupling force is damping * v = 10 / 110 N (hand-derived)."""
    tr = step_run.trace
    v = 1.0 / (P.b + step_run.experiment.remote.damping)
    assert abs(tr["v_device"][-1] - v) < 1e-6 and abs(tr["v_remote"][-1] - v) < 1e-6
    assert abs(tr["f_coupling"][-1] - 10 * v) < 1e-4
    assert step_run.summary["bilateral"]["contact"]["time_in_contact"] == 0.0
    assert "margin" not in step_run.summary


def test_shipped_step_recording_has_the_remote_side_and_verifies(step_run):
    from testbed.execution.verify import verify
    from testbed.recording.record import load_recording

    meta, trace = load_recording(step_run.recording)
    assert {"x_remote", "v_remote", "f_contact", "f_coupling", "tau_forward"} <= set(trace)
    assert np.array_equal(trace["x_remote"], step_run.trace["x_remote"])
    assert meta["config"]["remote"]["architecture"] == "position-position"
    assert verify(step_run.recording).ok
    from rerun.chunk import RrdReader

    entities = {chunk.entity_path for chunk in RrdReader(str(step_run.recording)).stream()}
    assert {"/scene/slave", "/scene/remote_wall", "/force/contact", "/remote/x"} <= entities


def test_shipped_contact_presses_into_the_wall():
    exp = testbed.load_experiment(shipped_experiment("bilateral_contact.toml"), ["run.duration=1.0"])
    (result,) = testbed.run(exp)
    facts = result.summary["bilateral"]
    assert facts["architecture"] == "position-force" and facts["contact"]["first_time"] > 0.1
    assert facts["contact"]["peak_force"] > 1.0 and facts["roots_contact"]["stable"]
    assert facts["decay"]["decaying"]


# ------------------------------------------------------------------------------------------ bad input

BASE = """
[input]
kind = "step"
[delay]
kind = "constant"
value = 0.02
"""


@pytest.mark.parametrize(("table", "expected"), [
    ('[remote]\nkind = "mujoco"\nscene = "nowhere.xml"\n', "remote.scene = 'nowhere.xml': no such file"),
    ('[remote]\nkind = "mujoco"\nscene = "broken.xml"\n', "broken.xml': not a valid MJCF scene: XML parse error"),
    ('[remote]\nkind = "mujoco"\nscene = "no_tip.xml"\n', "no geom named 'tip'"),
    ('[remote]\nkind = "mujoco"\nscene = "box_tip.xml"\n', "geom 'tip' must be a sphere"),
    ('[remote]\nkind = "mujoco"\nmass = 0.0\n', "remote.mass = 0.0: must be in [1e-06, 1e+06] (kg)"),
    ('[remote]\nkind = "mujoco"\nwall_k = -5.0\n', "remote.wall_k = -5.0: must be in [1e-09, 1e+07]"),
    ('[remote]\nkind = "mujoco"\narchitecture = "force-force"\n', "remote.architecture"),
    ('[delay_forward]\nkind = "constant"\nvalue = 0.01\n', "delay_forward: a forward channel needs a remote scene"),
    ('[operator]\nkind = "impedance"\n', "operator.kind = 'impedance': the hand's impedance drives the bilateral"),
    ('[remote]\nkind = "mujoco"\n[delay_forward]\nkind = "sine"\noffset = 0.01\namplitude = 0.02\nomega = 1.0\n',
     "delay_forward.offset"),
    ('[remote]\nkind = "mujoco"\n[delay_forward]\nkind = "network"\nnetem = "delay 10ms"\nseed = 1\nperiod = 0.00037\n',
     "delay_forward.period = 0.00037"),
    ('[remote]\nkind = "mujoco"\n[delay_forward]\nkind = "network"\nnetem = "delay 10ms lose 1%"\nseed = 1\n',
     "delay_forward.netem"),
])
def test_bad_remote_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, table, expected):
    (tmp_path / "broken.xml").write_text("<mujoco><worldbody><body name='slave'></worldbody></mujoco>")
    scene = SCENE.read_text()
    (tmp_path / "no_tip.xml").write_text(scene.replace('name="tip"', 'name="nib"'))
    (tmp_path / "box_tip.xml").write_text(scene.replace('name="tip" type="sphere" size="0.004"',
                                                          'name="tip" type="box" size="0.004 0.004 0.004"'))
    path = tmp_path / "exp.toml"
    path.write_text(BASE + table)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err and "Traceback" not in err
    assert str(path) in err or "remote.scene" in err
    assert not out.exists()


def test_bilateral_roots_command(capsys):
    assert cli.main(["bilateral-roots", str(shipped_experiment("bilateral_contact.toml")), "--json",
                     "--count", "2"]) == 0
    data = json.loads(capsys.readouterr().out)
    remote = bl.Remote(kind="mujoco", wall_x=0.002)
    expected = bl.loop_roots(P, remote, bl.Operator(), 0.02, 0.02, contact=True, count=2)
    assert np.allclose([complex(*r) for r in data["contact"]["roots"]], expected, rtol=1e-12)
    assert data["contact"]["stable"] and data["architecture"] == "position-force"


def test_a_wall_on_an_offset_body_is_refused_by_the_plan(tmp_path, capsys):
    """(MuJoCo itself refuses a plane on a moving body, with its own message.) Loading reads no scene; the
    planning step compiles it and refuses it, before anything is written."""
    scene = SCENE.read_text().replace(
        '<geom name="wall" type="plane" size="0.02 0.02 0.001" pos="0.01 0 0" rgba="0.75 0.3 0.25 1"/>',
        '<body name="stand" pos="0.1 0 0">'
        '<geom name="wall" type="plane" size="0.02 0.02 0.001" rgba="0.75 0.3 0.25 1"/></body>')
    (tmp_path / "cart.xml").write_text(scene)
    path = tmp_path / "exp.toml"
    path.write_text(BASE + '[remote]\nkind = "mujoco"\nscene = "cart.xml"\n')
    exp = testbed.load_experiment(path)
    with pytest.raises(testbed.errors.ConfigError, match="geom 'wall' must be fixed"):
        testbed.plan(exp)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "geom 'wall' must be fixed" in err and str(path) in err
    assert not out.exists()


# ------------------------------------------------------------------------------------------ where scenes compile


@pytest.fixture
def compiles(mujoco_compiles):
    """Every MuJoCo compile of a scene in this process counted (``conftest.mujoco_compiles``), the scene caches
    emptied first."""
    for cached in (bl._compiled, bl._checked_scene, bl._checked_assembly, device._compiled):
        cached.cache_clear()
    return mujoco_compiles


SHIPPED_BILATERAL = ("bilateral_step.toml", "bilateral_contact.toml", "bilateral_network.toml",
                     "zwidth_position_force.toml", "zwidth_position_position.toml")


@pytest.mark.parametrize("name", SHIPPED_BILATERAL)
def test_loading_a_bilateral_experiment_compiles_no_scene(compiles, name):
    exp = testbed.load_experiment(shipped_experiment(name))
    assert exp.runs()[0].bilateral and compiles["n"] == 0


def test_the_plan_compiles_a_sweeps_one_scene_once(compiles):
    """990 points over one remote scene (wall stiffness x damping x delay x controller): the plan reads the
    scene once (its own compile) and assembles it with the device once (a second compile), not 990 times."""
    exp = testbed.load_experiment(shipped_experiment("zwidth_position_force.toml"))
    assert len(exp.runs()) == 990 and compiles["n"] == 0
    testbed.plan(exp)
    assert compiles["n"] == 2
    testbed.plan(exp)  # the same scene again in this process: nothing compiled
    assert compiles["n"] == 2


def test_a_runs_points_over_one_scene_compile_it_once_per_process(compiles, tmp_path):
    """Three points that differ in the operator's force only: one scene (the plan's two compiles, the run's one)."""
    path = tmp_path / "amp.toml"
    path.write_text(BASE.replace("kind = \"step\"", "kind = \"step\"\ntime = 0.0") +
                    '[remote]\nkind = "mujoco"\n[run]\nduration = 0.01\n[output]\nrecord = false\n'
                    '[sweep]\n"input.amplitude" = [0.5, 1.0, 2.0]\n')
    results = testbed.run(testbed.load_experiment(path), jobs=1)
    assert len(results) == 3 and compiles["n"] == 3
    assert results[2].trace["x_device"][-1] == pytest.approx(4 * results[0].trace["x_device"][-1], rel=1e-9)


def test_a_mass_mujoco_refuses_is_refused_before_anything_is_written(tmp_path, capsys):
    """remote.mass = 1e-20 kg is below MuJoCo's mjMINVAL (1e-15) and below the kilogram's scale (1e-6 kg): the
    sweep point that has it is refused at load, in one line naming the key, exit 2, before any point runs or
    writes (the schema's scale keeps every mass MuJoCo would refuse out of the plan's compile)."""
    from testbed.errors import ConfigError

    path = tmp_path / "light.toml"
    path.write_text(BASE + '[remote]\nkind = "mujoco"\n[sweep]\n"remote.mass" = [1.0, 1e-20]\n')
    with pytest.raises(ConfigError, match="remote.mass"):
        testbed.load_experiment(path)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--jobs", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "remote.mass" in err and "Traceback" not in err
    assert not out.exists()


# ------------------------------------------------------------------------------------------ packet channels


def held_samples_reference(remote, backward, forward, *, dt, sub, n, force):
    """The bilateral loop in free space with both channels carrying packets, written from the equations alone:
    between two physics steps every input is constant (F_h over its control step, each channel's held sample), so
    z = [x', x, x_s', x_s] advances by the exact zero-order-hold discretization. The receiver's rule, written here
    from the packet logs: at a physics step's start the sample held is the one with the newest send stamp among
    those arrived by then (0 before the first); a sample is the sender's value at its send instant."""
    from scipy.linalg import expm

    h = dt / sub
    ms, ds, kc, bc = remote.mass, remote.damping, remote.coupling_k, remote.coupling_b
    a = np.array([[-P.b / P.m, 0, 0, 0], [1, 0, 0, 0], [0, 0, -(ds + bc) / ms, -kc / ms], [0, 0, 1, 0]])
    bmat = np.array([[1 / P.m, -1 / P.m, 0], [0, 0, 0], [0, 0, 1 / ms], [0, 0, 0]])
    big = np.zeros((7, 7))
    big[:4, :4], big[:4, 4:] = a * h, bmat * h
    e = expm(big)
    ad, bd = e[:4, :4], e[:4, 4:]

    def holder(profile):
        log = profile.packets()[0]
        arrived = np.isfinite(log.arrival)
        send, arrival = log.send[arrived], log.arrival[arrived]
        return lambda t: send[arrival <= t + 1e-12].max(initial=-1.0)

    held_b, held_f = holder(backward), holder(forward)
    steps = n * sub
    z = np.zeros(4)
    command = np.zeros(steps + 1)  # the master's k_c x + b_c v at each step (the forward samples)
    coupling = np.zeros(steps + 1)  # the slave's coupling force F_c at each step (the backward samples)
    x = np.zeros((n + 1, 2))
    for i in range(steps + 1):
        t = i * h
        command[i] = kc * z[1] + bc * z[0]
        s_f = held_f(t)
        c_held = command[round(s_f / h)] if s_f >= 0 else 0.0
        coupling[i] = c_held - kc * z[3] - bc * z[2]
        s_b = held_b(t)
        f_held = coupling[round(s_b / h)] if s_b >= 0 else 0.0
        if i % sub == 0:
            x[i // sub] = z[1], z[3]
        if i < steps:
            z = ad @ z + bd @ np.array([force(t), f_held, c_held])
    return x


def test_both_channels_as_packets_match_the_held_sample_loop():
    """Position-position in free space, each channel a FIFO netem stream with jitter and bursty loss (each channel
    any delay kind, the packet channel included): the handle and the slave match the exact held-sample
    loop, built from the packet logs and the equations, to RK4's error (measured ~1e-12 m; bound 1e-9 m)."""
    remote = bl.Remote(kind="mujoco", architecture="position-position", wall_x=0.5)
    config, duration = device.DeviceConfig(), 0.4
    backward = profiles.Network(netem="delay 20ms 5ms loss gemodel 5% 30%", order="fifo", seed=3).for_run(
        duration, config.control_dt)
    forward = profiles.Network(netem="delay 15ms 4ms loss gemodel 5% 30%", order="fifo", seed=4,
                               period=0.002).for_run(duration, config.control_dt)
    plan = bl.plan_channels(backward, forward, remote, config)
    run = bl.simulate(P, remote, bl.Operator(), config, backward, forward, inputs.Step(1.0, 0.0), duration,
                      scene=SCENE)
    n = len(run.trace["t"]) - 1
    x = held_samples_reference(remote, backward, forward, dt=config.control_dt, sub=plan.physics.substeps, n=n,
                               force=lambda t: 1.0)
    assert backward.packets()[0].arrival.size > 300 and np.isnan(backward.packets()[0].arrival).any()
    assert np.max(np.abs(x[:, 0])) > 1e-3  # the handle moved: a comparison of something
    assert np.max(np.abs(run.trace["x_device"] - x[:, 0])) < 1e-9
    assert np.max(np.abs(run.trace["x_remote"] - x[:, 1])) < 1e-9


def test_packet_channel_plan_makes_each_period_whole_steps():
    """A packet period of 1.5 control steps needs an even number of substeps: the plan raises the contact's count
    to the next that fits (hand-derived: the contact rule asks for ceil(10 ms / T_remote), then even)."""
    remote = bl.Remote(kind="mujoco", wall_k=1e4)
    config = device.DeviceConfig()
    forward = profiles.Network(netem="delay 10ms", period=0.0015).for_run(0.2, config.control_dt)
    plan = bl.plan_channels(profiles.Constant(0.02), forward, remote, config)
    need = math.ceil(bl.STEPS_PER_TIME_CONSTANT * config.control_dt / bl.time_constant(remote) * (1 - 1e-9))
    sub = plan.physics.substeps
    assert sub >= need and sub % 2 == 0 and sub - need < 2
    assert plan.forward_capacity >= 0.0115 - 1e-12


# ------------------------------------------------------------------------------------------ the run's loop, long delays


def hand_characteristic(s, remote, *, b, round_trip, m=1.0):
    """The loop in permanent contact written out by hand from the equations of docs/bilateral.md (not from
    loop_matrices): P_m = m s^2 + b s, P_s = mass s^2 + damping s, C = coupling_k + coupling_b s, Z = wall_k +
    wall_b s, E = e^{-s T}; position-force P_m (P_s + C + Z) + E C Z, position-position adds E C P_s."""
    pm = m * s * s + b * s
    ps = remote.mass * s * s + remote.damping * s
    c = remote.coupling_k + remote.coupling_b * s
    z = remote.wall_k + remote.wall_b * s
    e = np.exp(-s * round_trip)
    extra = e * c * ps if not remote.position_force else 0.0
    return pm * (ps + c + z) + e * c * z + extra


def hand_scale(s, remote, *, b, round_trip, m=1.0):
    a = np.abs(s)
    return ((m * a * a + b * a) * (remote.mass * a * a + 400.0 * a + 1e5) + np.abs(np.exp(-s * round_trip))
            * (remote.coupling_k + remote.coupling_b * a) * (remote.wall_k + remote.wall_b * a + a * a))


@pytest.mark.parametrize("architecture", ["position-force", "position-position"])
@pytest.mark.parametrize("tau_f, tau_b, b_c", [(0.005, 0.015, 0.0), (0.005, 0.015, 100.0), (2.0, 2.0, 0.0),
                                               (0.5, 1.5, 100.0)])
def test_contact_roots_with_damping_injection_solve_the_hand_equation(architecture, tau_f, tau_b, b_c):
    remote = bl.Remote(kind="mujoco", architecture=architecture, coupling_k=2e4, coupling_b=200.0, wall_x=0.0,
                       wall_k=2e4, wall_b=10.0)
    roots = bl.loop_roots(P, remote, bl.Operator(), tau_f, tau_b, contact=True, count=4, gains=(0.0, b_c))
    kw = {"b": 100.0 + b_c, "round_trip": tau_f + tau_b}
    residual = np.abs(hand_characteristic(roots, remote, **kw)) / hand_scale(roots, remote, **kw)
    assert residual.max() < 1e-10
    # none missed right of the fourth: the winding of the hand-written function on a rectangle around them
    sigma = roots[-1].real - 1e-3
    height = 400.0
    corners = [complex(sigma, -height), complex(60.0, -height), complex(60.0, height), complex(sigma, height)]
    path = np.concatenate([np.linspace(a, b, 400000, endpoint=False)
                           for a, b in zip(corners, corners[1:] + corners[:1], strict=True)])
    f = hand_characteristic(path, remote, **kw)
    winding = np.sum(np.diff(np.unwrap(np.angle(np.append(f, f[0]))))) / (2 * np.pi)
    assert abs(winding - round(winding)) < 1e-6 and round(winding) == np.sum(roots.real > sigma)


def test_the_round_trip_form_keeps_the_characteristic_function():
    # det(s I - A0 - sum_k A_k e^{-s tau_k}) at random s: the three-delay loop and its one-delay form agree
    rng = np.random.default_rng(3)
    s = rng.normal(size=20) * 30 + 1j * rng.normal(size=20) * 100
    for architecture in ("position-force", "position-position"):
        remote = bl.Remote(kind="mujoco", architecture=architecture, wall_x=0.0)
        mats = bl.loop_matrices(P, remote, bl.Operator(), 0.013, 0.031, contact=True)
        a0, ((a1, T),) = bl.round_trip_system(mats, 0.044)
        for z in s:
            full = np.linalg.det(z * np.eye(4) - mats.A0 - sum(a * np.exp(-z * t) for a, t in mats.terms))
            one = np.linalg.det(z * np.eye(4) - a0 - a1 * np.exp(-z * T))
            assert abs(full - one) <= 1e-9 * abs(full)


def test_bilateral_roots_include_the_controller_and_tdpa_says_why_not(capsys):
    exp = str(shipped_experiment("zwidth_position_force.toml"))
    cell = ["--set", "delay.value=0.015", "--set", "remote.wall_k=2e4", "--set", "remote.wall_b=0"]
    out = {}
    for kind in ("none", "damping", "tdpa"):
        assert cli.main(["bilateral-roots", exp, *cell, "--set", f"controller.kind={kind!r}", "--json",
                         "--count", "1"]) == 0
        out[kind] = json.loads(capsys.readouterr().out)
    remote = bl.Remote(kind="mujoco", coupling_k=2e4, coupling_b=200.0, wall_x=0.0, wall_k=2e4, wall_b=0.0)
    for kind, b in (("none", 100.0), ("damping", 200.0)):
        re_, im = out[kind]["contact"]["rightmost"]
        s = complex(re_, im)
        assert abs(hand_characteristic(s, remote, b=b, round_trip=0.02)) < 1e-10 * hand_scale(s, remote, b=b,
                                                                                                round_trip=0.02)
    assert not out["none"]["contact"]["stable"] and out["damping"]["contact"]["stable"]
    assert out["tdpa"]["exact"] is None and "TDPA is nonlinear" in out["tdpa"]["reason"]
    assert "contact" not in out["tdpa"]


def test_a_bilateral_run_at_one_second_each_way_keeps_its_summary_and_warns(tmp_path, capsys):
    path = tmp_path / "far.toml"
    path.write_text('name = "far"\n[remote]\nkind = "mujoco"\nwall_x = 0.0\n[input]\nkind = "step"\ntime = 0.0\n'
                    '[delay]\nkind = "constant"\nvalue = 1.0\n[delay_forward]\nkind = "constant"\nvalue = 1.0\n'
                    '[run]\nduration = 0.5\n[output]\nrecord = false\n')
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert len([line for line in err.splitlines() if "nothing arrives" in line]) == 1
    summary = json.loads((tmp_path / "out" / "far.json").read_text())["summary"]["bilateral"]
    re_, im = summary["roots_contact"]["rightmost"]
    remote = bl.Remote(kind="mujoco", wall_x=0.0)
    s = complex(re_, im)
    assert abs(hand_characteristic(s, remote, b=100.0, round_trip=2.0)) < 1e-10 * hand_scale(s, remote, b=100.0,
                                                                                              round_trip=2.0)


@pytest.mark.parametrize("each_way", [0.1, 0.5, 2.0])
def test_position_position_free_space_at_long_delays_none_missed(each_way):
    """In free space the position-position loop keeps a chain of lightly damped roots near 140 rad/s: a band the
    collocation cannot afford at long delays; the branches and the argument principle take over. Checked against
    P_m (P_s + C) + E C P_s = 0 written by hand and its own winding count."""
    remote = bl.Remote(kind="mujoco", architecture="position-position", coupling_k=2e4, coupling_b=200.0, wall_x=0.0)
    roots = bl.loop_roots(P, remote, bl.Operator(), each_way, each_way, contact=False, count=7)
    T = 2 * each_way

    def g(s):
        pm, ps = s * s + 100.0 * s, remote.mass * s * s + remote.damping * s
        c = remote.coupling_k + remote.coupling_b * s
        return pm * (ps + c) + np.exp(-s * T) * c * ps

    a = np.abs(roots)  # the size of the terms of g (and a floor: g's slope at s = 0 is of order 1e6)
    scale = (a * a + 100.0 * a) * (a * a + 210.0 * a + 2e4) + (2e4 + 200.0 * a) * (a * a + 10.0 * a) + 1e3
    assert np.max(np.abs(g(roots)) / scale) < 1e-9
    assert abs(roots[0]) < 1e-6  # the drift mode s = 0
    sigma = 0.5 * (roots[4].real + roots[5].real)  # between the second and the third pair
    assert roots[5].real < sigma < roots[4].real
    height, right = 2000.0, 50.0
    corners = [complex(sigma, -height), complex(right, -height), complex(right, height), complex(sigma, height)]
    total = 0.0
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        t = np.linspace(0.0, 1.0, 200_001)
        w = g(a + (b - a) * t)
        while True:  # bisect the samples where the phase jumps (a root close to the edge), nowhere else
            big = np.flatnonzero(np.abs(np.angle(w[1:] / w[:-1])) >= 0.2)
            if big.size == 0:
                break
            mid = 0.5 * (t[big] + t[big + 1])
            t, w = np.insert(t, big + 1, mid), np.insert(w, big + 1, g(a + (b - a) * mid))
            assert t.size < 5_000_000, "the edge passes too close to a root"
        total += np.angle(w[1:] / w[:-1]).sum()
    winding = total / (2 * np.pi)
    assert abs(winding - round(winding)) < 1e-6 and round(winding) == np.sum(roots.real > sigma) == 5
