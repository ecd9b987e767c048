"""A three-axis run's recording and figures: its 3D scene drawn from the MJCF's own geoms and moved per frame, its
joint angles, and ``testbed plot``'s three-axis views, against independent references.

- The bodies' poses read back from the ``.rrd`` against MuJoCo's ``xpos`` / ``xquat`` recomputed here by
  ``mj_forward`` on a model loaded straight from the MJCF file (not the testbed's spec), with the recorded joint
  angles (the parallelogram closed by hand: a_rel = q3 - q2, c_rel = q2 - q3), and the tip against the PHANToM's
  closed-form kinematics (``phantom.forward_kinematics``, Cavusoglu et al.). Rerun stores a translation as
  float32: the bound is one float32 ulp of the value.
- The Cartesian handle and the slave at the recorded displacements (the slave's scene placed ``OFFSET_Y`` along
  y), the remote scene's sphere, box and plane drawn as the MJCF declares them.
"""

import struct

import mujoco
import numpy as np
import pytest

from testbed.cli import main
from testbed.physics import device3, phantom, remote3
from testbed.physics.device import scene_path
from testbed.recording import record

#: one float32 ulp, relative: Rerun's Vec3D is float32
F32 = 2.0 ** -23


def run(tmp_path, experiment: str, duration: float = 0.2, *extra: str):
    assert main(["run", f"experiments/{experiment}.toml", "--out", str(tmp_path), "--set",
                 f"run.duration={duration}", *(a for e in extra for a in ("--set", e))]) == 0
    path = tmp_path / f"{experiment}.rrd"
    return path, record.load_trace(path), record.load_metadata(path)


@pytest.fixture(scope="module")
def phantom_run(tmp_path_factory):
    return run(tmp_path_factory.mktemp("phantom"), "phantom_wall")


@pytest.fixture(scope="module")
def bilateral_run(tmp_path_factory):
    return run(tmp_path_factory.mktemp("bilateral"), "cartesian3_contact", 0.3)


def frames_of(n_samples: int) -> np.ndarray:
    return np.arange(0, n_samples, record.SCENE_EVERY)


def test_phantom_bodies_are_mujocos_poses_of_the_recorded_angles(phantom_run):
    path, trace, meta = phantom_run
    poses = record.load_body_poses(path)
    assert set(poses) == {"base", "be", "a", "df", "c"}
    steps = frames_of(len(trace["t"]))
    model = mujoco.MjModel.from_xml_path(str(scene_path("phantom_premium_1_5.xml")))
    data = mujoco.MjData(model)
    start = phantom.PAPER_TO_WORLD @ phantom.forward_kinematics(meta["config"]["device"]["pose"])
    for pose in poses.values():
        assert np.array_equal(pose["step"], steps)  # one frame every SCENE_EVERY steps, none missing
    for f, k in enumerate(steps):
        q1, q2, q3 = trace["joint_angles"][k]
        for name, value in zip(("q1", "q2", "q3", "a_rel", "c_rel"), (q1, q2, q3, q3 - q2, q2 - q3), strict=True):
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
        mujoco.mj_forward(model, data)
        for body, pose in poses.items():
            expected = data.xpos[model.body(body).id]
            assert np.all(np.abs(pose["translation"][f] - expected) <= F32 * np.abs(expected) + 1e-12), body
            quat = data.xquat[model.body(body).id]
            assert min(np.abs(pose["quaternion"][f] - quat).max(), np.abs(pose["quaternion"][f] + quat).max()) < 1e-6
        # link l2's end (body a's frame, 0.17 m down its axis) is the tip of the closed-form kinematics and the
        # recorded tip (its displacement plus the start), within the closure's softness in the simulation
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, poses["a"]["quaternion"][f])
        end = poses["a"]["translation"][f] + rotation.reshape(3, 3) @ np.array([0.0, 0.0, -phantom.PAPER.l2])
        assert np.abs(end - phantom.PAPER_TO_WORLD @ phantom.forward_kinematics([q1, q2, q3])).max() < 1e-7
        assert np.abs(end - (trace["x_device"][k] + start)).max() < 1e-7


def test_phantom_shapes_are_its_mjcf_geoms_and_the_plane(phantom_run):
    path, _, _ = phantom_run
    shapes = record.load_shapes(path)
    # the MJCF: a cylinder on the base, capsules l1, l2, crank, l1_rear on their bodies; the environment's plane
    assert shapes == {"/scene/bodies/base/base": "Cylinders3D", "/scene/bodies/be/l1": "Capsules3D",
                      "/scene/bodies/a/l2": "Capsules3D", "/scene/bodies/df/crank": "Capsules3D",
                      "/scene/bodies/c/l1_rear": "Capsules3D", "/scene/world/wall": "Boxes3D"}


def test_a_capsule_is_drawn_from_its_fromto():
    """Link l1 is declared fromto="-0.03 0 0 0.215 0 0": Rerun's capsule, from its start along its frame's z for
    its length, covers that segment (either way round)."""
    model = device3.devices3.build_phantom()
    (shape,) = [s for s in device3.devices3.scene_shapes(model) if s.name == "l1"]
    assert shape.body == "be" and shape.kind == "capsule" and shape.size[0] == 0.005
    start = shape.axis_start()
    end = start + 2 * shape.size[1] * device3.devices3.rotate(shape.quat, np.array([0.0, 0.0, 1.0]))
    ends = sorted([tuple(np.round(start, 15)), tuple(np.round(end, 15))])
    assert np.allclose(ends, [(-0.03, 0.0, 0.0), (0.215, 0.0, 0.0)], atol=1e-15)


def test_bilateral_scene_moves_the_handle_and_the_slave_among_the_obstacles(bilateral_run):
    path, trace, _ = bilateral_run
    poses = record.load_body_poses(path)
    steps = frames_of(len(trace["t"]))
    assert set(poses) == {"handle", "remote_slave"}
    handle, slave = poses["handle"], poses["remote_slave"]
    assert np.array_equal(handle["step"], steps) and np.array_equal(slave["step"], steps)
    expected = trace["x_device"][steps]  # the Cartesian handle starts at the origin
    assert np.all(np.abs(handle["translation"] - expected) <= F32 * np.abs(expected) + 1e-15)
    expected = trace["slave_position"][steps] + np.array([0.0, remote3.OFFSET_Y, 0.0])
    assert np.all(np.abs(slave["translation"] - expected) <= F32 * np.abs(expected) + 1e-15)
    assert np.abs(trace["x_device"][-1]).max() > 1e-3  # it moved
    assert record.load_shapes(path) == {
        "/scene/bodies/handle/handle": "Ellipsoids3D", "/scene/world/floor": "Boxes3D",
        "/scene/bodies/remote_slave/remote_tip": "Ellipsoids3D", "/scene/world/remote_plane": "Boxes3D",
        "/scene/world/remote_ball": "Ellipsoids3D", "/scene/world/remote_block": "Boxes3D"}


def test_the_plane_of_any_normal_faces_its_normal():
    n = np.array([0.0, 0.3, -1.0]) / np.linalg.norm([0.0, 0.3, -1.0])
    (plane,) = device3.devices3.environment_shapes("wall", np.array([0.1, 0.0, 0.2]), n, 0.005)
    assert np.allclose(device3.devices3.rotate(plane.quat, np.array([0.0, 0.0, 1.0])), n, atol=1e-15)
    assert np.allclose(plane.pos, np.array([0.1, 0.0, 0.2]) + 0.005 * n, atol=1e-15)
    (anchor,) = device3.devices3.environment_shapes("spring", np.array([0.1, 0.0, 0.2]))
    assert anchor.kind == "sphere" and anchor.pos == (0.1, 0.0, 0.2)


def png_height(data: bytes) -> int:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">I", data[20:24])[0]


def test_plot_panels_are_the_tip_its_forces_and_the_errors_per_axis(bilateral_run):
    from testbed.report.plot import THREE_AXIS, _three_axis, tip_panels

    _, trace, _ = bilateral_run
    tr = {k: np.asarray(v) for k, v in trace.items()}
    tip = _three_axis(tr)
    assert set(tip) == set(THREE_AXIS)  # a bilateral run has every role: tip, slave, and the four forces
    panels = tip_panels(tr["t"], tip, tr)
    assert [len(panels[view]) for view in ("tip", "tip_forces", "tip_error")] == [3, 3, 3]
    for i in range(3):  # panel i is axis i: its lines are the trace's column i (mm, N, um)
        assert np.array_equal(panels["tip"][i]["lines"][0][1], tr["x_device"][:, i] * 1e3)
        assert np.array_equal(panels["tip"][i]["lines"][1][1], tr["slave_position"][:, i] * 1e3)
        assert np.array_equal(panels["tip_forces"][i]["lines"][1][1], tr["f_wall"][:, i])
        error = panels["tip_error"][i]["lines"][0][1]
        assert np.array_equal(error, (tr["x_device"][:, i] - tr["slave_position"][:, i]) * 1e6)
    assert np.abs(tr["x_device"][-1] - tr["slave_position"][-1]).max() > 0  # the delayed slave lags: errors drawn


@pytest.mark.slow
def test_plot_writes_the_three_panel_pngs(bilateral_run, tmp_path):
    from testbed.report.plot import plot_recording

    files = {p.name: p for p in plot_recording(bilateral_run[0], tmp_path / "bilateral")}
    # figures.traces: 2.2 in per panel + 0.6 in at 100 dpi: three panels are 720 px high
    for name in ("tip", "tip_forces", "tip_error"):
        assert png_height(files[f"cartesian3_contact_{name}.png"].read_bytes()) == 720


def views_of(container, out=None):
    """(name, origin) of every view in a blueprint's container tree."""
    out = [] if out is None else out
    for child in getattr(container, "contents", None) or []:
        views_of(child, out)
    if hasattr(container, "origin"):
        out.append((container.name, container.origin))
    return out


def test_the_default_blueprint_plots_the_phantoms_joint_angles():
    from testbed.recording import trace

    with_angles = views_of(record.blueprint(set(trace.DEVICE) | {"joint_angles"}).root_container)
    assert ("Joint angles q1, q2, q3 (rad)", trace.BY_NAME["joint_angles"].entity) in with_angles
    assert ("Device", "/scene") in with_angles  # the 3D view
    slider = views_of(record.blueprint(set(trace.DEVICE)).root_container)
    assert not any(origin == trace.BY_NAME["joint_angles"].entity for _, origin in slider)


def test_a_device_files_bodies_are_mujocos_poses_of_its_recorded_joints(tmp_path):
    """A device file of the user's (the shipped arm) records its joints j1..j3, and the bodies' poses read back are
    MuJoCo's forward kinematics of them on the file loaded straight from disk; the tip site there is the start tip
    plus the recorded displacement (to the float32 of Rerun's translations and the integration's rounding)."""
    path, trace, _ = run(tmp_path, "arm3_spring")
    poses = record.load_body_poses(path)
    model = mujoco.MjModel.from_xml_path(str(scene_path("arm3.xml")))
    data = mujoco.MjData(model)
    assert set(poses) == {model.body(b).name for b in range(1, model.nbody)}
    adr = [model.jnt_qposadr[model.joint(name).id] for name in ("j1", "j2", "j3")]
    steps = frames_of(len(trace["t"]))
    data.qpos[adr] = trace["joint_positions"][0]
    mujoco.mj_forward(model, data)
    start = data.site("tip").xpos.copy()
    for f, k in enumerate(steps):
        data.qpos[adr] = trace["joint_positions"][k]
        mujoco.mj_forward(model, data)
        for body, pose in poses.items():
            expected = data.xpos[model.body(body).id]
            assert np.all(np.abs(pose["translation"][f] - expected) <= F32 * np.abs(expected) + 1e-12), body
        assert np.allclose(data.site("tip").xpos - start, trace["x_device"][k], atol=1e-9)


def test_a_pose_surrogate_run_plots_its_errors_per_axis_and_the_surrogate_beside_the_tip():
    """A (K, 3) surrogate (the PHANToM's pose-scheduled one): one error panel per axis, the trace's column in um, and
    the surrogate's column in mm beside the tip's (a synthetic trace: the panels are the columns, nothing else)."""
    from testbed.report.plot import _three_axis, tip_panels

    t = np.linspace(0.0, 1.0, 11)
    rng = np.random.default_rng(3)
    tr = {"t": t, "x_device": rng.normal(size=(11, 3)), "f_operator": rng.normal(size=(11, 3)),
          "f_wall": rng.normal(size=(11, 3)), "x_surrogate": rng.normal(size=(11, 3))}
    tr["error_x"] = tr["x_device"] - tr["x_surrogate"]
    panels = tip_panels(t, _three_axis(tr), tr)
    assert len(panels["tip_error"]) == 3
    for i in range(3):
        assert np.array_equal(panels["tip_error"][i]["lines"][0][1], tr["error_x"][:, i] * 1e6)
        assert np.array_equal(panels["tip"][i]["lines"][-1][1], tr["x_surrogate"][:, i] * 1e3)
