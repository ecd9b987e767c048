"""The PHANToM's TP model over the delay and the pose (kind ``phantom_pose``): the rotation argument behind the
choice of modes, the model's exactness at the grid points and its convex weights over the whole domain, the model
file of named modes, the identification at a grid point against the exact linearized loop, the surrogate in the
workspace frame against the closed form, and bad input."""

import json
import math

import numpy as np
import pytest

from testbed.cli import main
from testbed.config.load import shipped_experiment
from testbed.errors import ConfigError
from testbed.online import pose_surrogate
from testbed.physics import device3, phantom
from testbed.tp import pose_kind, tpmodel
from testbed.tp.kinds import load_config

SHIPPED = shipped_experiment("phantom_pose_transform.toml")
#: a tiny grid, built from the closed-form P (no device runs): 3 delays x 3 x 3 poses, 4 delay states per axis
TINY = ("transform.points=3", "transform.q2_points=3", "transform.q3_points=3", "transform.collocation=4",
        "transform.rel_tol=0.0")


def exact_grid(config):
    """P (M_tau, M_q2, M_q3, 3, 3) from the closed form (``phantom``), the same at every delay."""
    s = config.settings
    P = np.array([[pose_kind.inverse_inertia((0.0, q2, q3)) for q3 in s.axis("q3")] for q2 in s.axis("q2")])
    return np.broadcast_to(P, (len(s.axis("tau")),) + P.shape).copy()


@pytest.fixture(scope="session")
def tiny():
    config = load_config(SHIPPED, TINY)
    return config, pose_kind.build(config, identified=exact_grid(config))


def test_q1_only_rotates_the_tip_space_inverse_inertia():
    # M(q) does not depend on q1, and J M^-1 J^T at q1 is the q1 = 0 one turned about the vertical (closed form)
    for q1, q2, q3 in ((0.4, 0.1, 0.3), (-0.7, 0.45, 0.05), (1.2, -0.05, 0.5)):
        assert np.allclose(phantom.mass_matrix((q1, q2, q3)), phantom.mass_matrix((0.0, q2, q3)), rtol=0, atol=1e-15)
        R = pose_kind.rotation(q1)
        arm = pose_kind.inverse_inertia((0.0, q2, q3))
        np.testing.assert_allclose(pose_kind.inverse_inertia((q1, q2, q3)), R @ arm @ R.T, rtol=1e-12, atol=1e-12)
        # and the lateral axis (y of the arm's frame) decouples from the arm's plane: P_xy = P_yz = 0
        assert abs(arm[0, 1]) < 1e-12 and abs(arm[1, 2]) < 1e-12


def test_model_at_a_grid_point_is_its_lti_model_to_rounding(tiny):
    config, model = tiny
    S, _ = pose_kind.model_tensor(config, exact_grid(config))
    s = config.settings
    taus, q2s, q3s = s.axis("tau"), s.axis("q2"), s.axis("q3")
    n = model.states
    assert model.kept == model.rank  # rel_tol = 0: every singular value above rounding kept
    for i, j, m in ((0, 0, 0), (1, 2, 0), (2, 1, 2), (2, 2, 2)):
        A, B = model.system(taus[i], q2s[j], q3s[m])
        scale = np.max(np.abs(S[i, j, m]))
        assert np.max(np.abs(A - S[i, j, m][:, :n])) < 1e-12 * scale
        assert np.max(np.abs(B - S[i, j, m][:, n:])) < 1e-12 * scale
    # the delay's mode is exactly {1, 1/tau} (the closed-form P is the same at every delay): rank 2
    assert model.rank[0] == 2


def test_weights_are_convex_over_the_whole_domain(tiny):
    _, model = tiny
    rng = np.random.default_rng(3)
    points = [rng.uniform(*model.mode_domain(name), size=500) for name in model.parameters]
    W = model.weights(*points)
    assert W.shape == (500, model.n_vertices) and model.n_vertices == math.prod(model.vertex_counts)
    assert W.min() >= -1e-12
    np.testing.assert_allclose(W.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_the_model_file_records_its_modes_and_loads_back(tiny, tmp_path):
    _, model = tiny
    tpmodel.save(model, tmp_path / "m")
    header = json.loads((tmp_path / "m.json").read_text())
    assert header["format_version"] == tpmodel.FORMAT_VERSION_MODES
    assert [m["name"] for m in header["modes"]] == ["tau", "q2", "q3"]
    assert [m["vertices"] for m in header["modes"]] == list(model.vertex_counts)
    assert [m["points"] for m in header["modes"]] == [3, 3, 3]
    back = tpmodel.load(tmp_path / "m")
    assert isinstance(back, tpmodel.ModesTPModel) and back.content_hash == model.content_hash
    np.testing.assert_array_equal(back.vertices, model.vertices)
    assert back.parameters == model.parameters and back.units == ("s", "rad", "rad")


def test_off_grid_roots_follow_the_exact_linearized_loop(tiny):
    # between grid points the frozen TP model (4 delay states per axis) against the exact delayed loop's roots
    config, model = tiny
    p = config.plant
    for tau, q2, q3 in ((0.011, 0.07, 0.41), (0.03, 0.33, 0.12)):
        exact = device3.linearized_phantom((0.0, q2, q3), p.b, p.k).roots(tau, 2)
        A, _ = model.system(tau, q2, q3)
        eig = np.linalg.eigvals(A)
        rightmost = eig[np.argmax(eig.real)]
        assert abs(rightmost - exact[0]) < 0.05 * abs(exact[0])


def test_surrogate_in_the_workspace_frame_is_the_closed_form_at_q1(tiny):
    # the rotated arm-frame model at q1 = 0.5 against the model written directly with P(q1, q2, q3) (closed form)
    config, model = tiny
    s = config.settings
    q = np.array([0.5, s.axis("q2")[1], s.axis("q3")[2]])
    tau, dt, K = float(s.axis("tau")[1]), 0.001, 300
    force = np.column_stack([np.sin(np.arange(K) * 0.05 + k) for k in range(3)])
    sim = pose_surrogate.simulate(model, force, np.full(K, tau), np.tile(q, (K, 1)), dt)
    direct = pose_kind.transport(model.metadata["collocation_nodes"])
    y = pose_kind.simulate_transport(direct, pose_kind.inverse_inertia(q), config.plant.b, config.plant.k, tau,
                                     force[None], dt)[0]
    assert np.max(np.abs(sim.y - y)) < 1e-9 * np.max(np.abs(y))


@pytest.mark.slow
def test_identified_point_matches_the_closed_form_and_its_roots():
    # three short device runs at one grid point: P within 0.1 % of J M^-1 J^T, the rightmost roots of the
    # identified (collocated) model within 2 % of the exact linearized delayed loop's
    config = load_config(SHIPPED, ("transform.ident_duration=0.3",))
    tau, q2, q3 = 0.01, 0.3, 0.2
    fit = pose_kind.identify_point(pose_kind.point_runs(config, tau, q2, q3), tau, config.device.control_dt,
                                   config.plant.b, config.plant.k, nodes=8)
    exact = pose_kind.inverse_inertia((0.0, q2, q3))
    assert np.max(np.abs(fit.P - exact)) < 1e-3 * np.max(np.abs(exact))
    model = pose_kind.transport(pose_kind.collocation_nodes(8))
    eig = np.linalg.eigvals(model.slice(tau, fit.P, config.plant.b, config.plant.k)[:, :model.states])
    roots = device3.linearized_phantom((0.0, q2, q3), config.plant.b, config.plant.k).roots(tau, 2)
    rightmost = eig[np.argmax(eig.real)]
    assert abs(rightmost - roots[0]) < 0.02 * abs(roots[0])


@pytest.mark.parametrize("overrides, key", [
    (("transform.q2_hi=2.5",), "transform.q2_hi"),  # past the upper link's limit (119 degrees)
    (("transform.q3_hi=1.4", "transform.q2_lo=-0.1"), "transform.q3_hi"),  # the parallelogram's q3 - q2 limit
    (('transform.parameters="tau,q1,q3"',), "transform.parameters"),  # q1 is a rotation, not a mode
    (('transform.parameters="tau,q2,q4"',), "transform.parameters"),
    (('device.model="cartesian3"',), "device.model"),
    (('device.model="slider"',), "device.model"),
    (("transform.points=200", "transform.q2_points=50", "transform.q3_points=20"), "transform.points"),  # the cost
    (("transform.hi=0.2",), "transform.hi"),  # the linearized loop unstable at some grid pose
])
def test_bad_input_is_one_line_naming_the_key(overrides, key):
    with pytest.raises(ConfigError) as err:
        load_config(SHIPPED, overrides)
    assert key in str(err.value) and "\n" not in str(err.value)


def test_cli_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "model"
    assert main(["transform", str(SHIPPED), "--set", "transform.q2_lo=-3.0", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "transform.q2_lo" in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.slow
def test_the_shipped_surrogate_experiment_runs_beside_the_device_on_a_tiny_grid(tmp_path):
    # the shipped experiment, its transform shrunk to 3 x 3 x 3 points: the surrogate scheduled by the measured pose
    # and the timestamp estimate follows the handle better than the per-pose model of its start pose
    from testbed.execution.runner import SUMMARY_UNITS

    transform = tmp_path / "phantom_pose_transform.toml"
    text = SHIPPED.read_text()
    for key, value in (("points", 3), ("q2_points", 3), ("q3_points", 3), ("ident_duration", 0.3)):
        text = text.replace(f"\n{key} = ", f"\n{key} = {value} #", 1)
    transform.write_text(text)
    experiment = tmp_path / "exp.toml"
    experiment.write_text(shipped_experiment("phantom_pose_surrogate.toml").read_text()
                          .replace('transform = "phantom_pose_transform.toml"', f"transform = '{transform}'")
                          .replace("duration = 4.0", "duration = 2.0"))
    out = tmp_path / "out"
    assert main(["run", str(experiment), "--out", str(out), "--set", "output.record=false"]) == 0
    summary = json.loads((out / "phantom_pose_surrogate.json").read_text())
    summary = summary.get("summary", summary)
    sur = summary["surrogate"]
    assert sur["status"] == "completed" and sur["clamped"] == 0
    assert sur["pose"]["vertices_per_mode"] == [int(v) for v in sur["pose"]["vertices_per_mode"]]
    assert math.prod(sur["pose"]["vertices_per_mode"]) == sur["vertices"]
    peak = summary["axes3"]["peak_displacement"]
    assert sur["max_abs_error"] < 0.05 * peak
    assert sur["rms_error"] < sur["pose"]["frozen"]["rms_error"]
    for key in ("surrogate.pose.frozen.max_abs_error", "surrogate.pose.frozen.rms_error",
                "surrogate.pose.vertices_per_mode", "surrogate.pose.q2_range"):
        assert key in SUMMARY_UNITS


@pytest.mark.parametrize("device, transform, words", [
    ('model = "phantom_premium_1_5"\npose = [0.0, 0.2, 0.3]', "paper_transform.toml", "kind 'phantom_pose'"),
    ('model = "slider"', "phantom_pose_transform.toml", "device.model = 'phantom_premium_1_5'"),
])
def test_a_surrogate_of_the_other_loop_is_refused_at_planning(tmp_path, device, transform, words):
    from testbed import load_experiment
    from testbed.execution.plan import plan

    path = tmp_path / "exp.toml"
    path.write_text(f'name = "probe"\nrun = {{duration = 0.05}}\ninput = {{kind = "step", amplitude = 1.0}}\n'
                    f'delay = {{kind = "constant", value = 0.01}}\n[device]\n{device}\n[surrogate]\nmodel = "auto"\n'
                    f'transform = "{shipped_experiment(transform)}"\n')
    with pytest.raises(ConfigError) as err:
        plan(load_experiment(path))
    assert words in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("q", [(0.0, 0.2, 0.3), (0.0, -0.1, 0.6), (0.0, 0.5, 0.0)])
def test_the_checks_delay_margin_is_where_the_linearized_loops_rightmost_root_crosses(q):
    """The closed-form margin of the modal split against the exact rightmost root of the whole 6-state delayed loop
    (``device3.linearized_phantom``): stable 1 % below it, unstable 1 % above."""

    margin = pose_kind.linearized_margin(q, 100.0, 2000.0)
    loop = device3.linearized_phantom(q, 100.0, 2000.0)
    assert loop.roots(0.99 * margin, 1)[0].real < 0 < loop.roots(1.01 * margin, 1)[0].real
