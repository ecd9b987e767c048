"""A device's joint-space inertia (``testbed.physics.mass_matrix``) against closed forms, and a device file of the
user's (``[device] model = "path.xml"``) in the three-axis loop.

References, none computed by the code under test: the PHANToM's M(q) of Cavusoglu, Feygin and Tendick (2002)
(``testbed.physics.phantom``, pure numpy); m I for the Cartesian device and [[m]] for the slider; the three-link
arm of ``assets/mjcf/arm3.xml`` in closed form (point masses with small spheres' inertia, written out below); and
the shipped ``cartesian3`` in the loop against the same stage written by hand as a device file
(``tests/data/cartesian3_user.xml``): the same equation, two MuJoCo models built differently (joint damping and
joint actuators there, site actuators and a tip damper here).
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

import testbed.physics
from testbed import load_experiment
from testbed.cli import main
from testbed.errors import ConfigError
from testbed.physics import device, device3, devices3, inputs, phantom, profiles
from testbed.physics.plant import ImpedanceParams

ROOT = Path(__file__).resolve().parent.parent
STAGE = ROOT / "tests" / "data" / "cartesian3_user.xml"
ARM = ROOT / "assets" / "mjcf" / "arm3.xml"


def _rel(actual, expected):
    return float(np.abs(np.asarray(actual) - expected).max() / np.abs(expected).max())


def _poses(rng, count, params=phantom.PAPER):
    out = []
    while len(out) < count:
        q = rng.uniform(params.q_min, params.q_max)
        if phantom.within_limits(q, params):
            out.append(q)
    return out


def test_the_phantoms_inertia_is_the_papers_at_random_poses():
    """MuJoCo's closed chain projected to the paper's angles (G^T M G) against the closed form, by name and for a
    model built with other parameters (every number written through mjSpec)."""
    rng = np.random.default_rng(7)
    for q in _poses(rng, 12):
        assert _rel(testbed.physics.mass_matrix("phantom_premium_1_5", q), phantom.mass_matrix(q)) < 1e-12
    other = phantom.PhantomParams(l1=0.2, l2=0.18, m_a=0.03, m_c=0.02, I_a=(0.5e-4, 0.002e-4, 0.5e-4))
    model = devices3.build_phantom(other)
    for q in _poses(rng, 6, other):
        assert _rel(testbed.physics.mass_matrix(model, q), phantom.mass_matrix(q, other)) < 1e-12


def test_the_cartesian_devices_inertia_is_m_times_the_identity():
    model = devices3.build_cartesian(devices3.CartesianParams(mass=0.37))
    for q in ([0.0, 0.0, 0.0], [0.05, -0.03, 0.02]):
        assert np.array_equal(testbed.physics.mass_matrix(model, q), 0.37 * np.eye(3))
    assert np.array_equal(testbed.physics.mass_matrix("cartesian3", [0.0, 0.0, 0.0]), np.eye(3))  # the default 1 kg


def test_the_sliders_inertia_is_its_mass():
    plan = device.plan_physics(profiles.Constant(0.01), device.Environment(), device.DeviceConfig())
    model = device.build_model(ImpedanceParams(m=0.42), device.Environment(), plan)
    assert np.array_equal(testbed.physics.mass_matrix(model, [0.01]), [[0.42]])
    assert np.array_equal(testbed.physics.mass_matrix("slider", 0.0), [[1.0]])


def _arm_inertia(q):
    """The arm of assets/mjcf/arm3.xml in closed form (its comment): base Izz 3e-4 kg m^2, point masses m2 = 0.2 kg
    at l2 = 0.2 m and m3 = 0.15 kg at l3 = 0.18 m further, with isotropic inertias I2 = 2e-6, I3 = 1.5e-6 kg m^2."""
    _, q2, q3 = q
    izz, m2, m3, l2, l3, i2, i3 = 3e-4, 0.2, 0.15, 0.2, 0.18, 2e-6, 1.5e-6
    r2, r3 = l2 * math.cos(q2), l2 * math.cos(q2) + l3 * math.cos(q2 + q3)
    m11 = izz + m2 * r2 ** 2 + m3 * r3 ** 2 + i2 + i3
    m22 = m2 * l2 ** 2 + m3 * (l2 ** 2 + l3 ** 2 + 2 * l2 * l3 * math.cos(q3)) + i2 + i3
    m23 = m3 * (l3 ** 2 + l2 * l3 * math.cos(q3)) + i3
    return np.array([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m3 * l3 ** 2 + i3]])


def test_a_device_files_inertia_is_its_closed_form():
    rng = np.random.default_rng(3)
    for _ in range(8):
        q = rng.uniform([-1.5, -1.0, -2.5], [1.5, 1.5, 0.0])
        assert _rel(testbed.physics.mass_matrix(str(ARM), q), _arm_inertia(q)) < 1e-12
    assert _rel(testbed.physics.mass_matrix("arm3.xml", [0.0, 0.0, 0.0]), _arm_inertia([0, 0, 0])) < 1e-12  # shipped
    assert np.array_equal(testbed.physics.mass_matrix(str(STAGE), [0.01, 0.0, -0.02]), np.eye(3))


@pytest.mark.parametrize("model, q, words", [
    ("phantom_premium_1_5", [0.0, 0.0], "expected 3 finite joint values"),
    ("phantom_premium_1_5", [0.0, 2.5, 0.0], "joint 'q2' at 2.5, outside its range"),
    ("phantom_premium_1_5", [0.0, 0.0, 1.5], "joint 'a_rel' at 1.5, outside its range"),  # q3 - q2 above 55 degrees
    ("arm3.xml", [0.0, 0.0, 0.5], "joint 'j3' at 0.5, outside its range [-2.5, 0]"),
    ("cartesian3", [0.0, float("nan"), 0.0], "expected 3 finite joint values"),
    ("slider", [0.0, 0.0], "expected 1 finite joint values"),
])
def test_a_joint_vector_of_the_wrong_length_or_outside_the_limits_is_refused(model, q, words):
    with pytest.raises(ConfigError) as info:
        testbed.physics.mass_matrix(model, q)
    assert info.value.key == "q" and words in str(info.value) and "\n" not in str(info.value), str(info.value)


def _run(model, environment=device.Environment(), pose=(0.0, 0.0, 0.0)):
    params = ImpedanceParams(1.0, 100.0, 2000.0)
    setup = device3.Setup3(model, direction=(1.0, 2.0, -0.5), pose=pose, normal=(0.0, 0.6, 0.8))
    return device3.simulate3(params, environment, device.DeviceConfig(), profiles.Sine(0.02, 0.01, 2.0),
                             inputs.Step(1.0, 0.05), 0.4, setup).trace


@pytest.mark.parametrize("environment", [device.Environment(), device.Environment("wall", 0.0002, 5.0)],
                         ids=["spring", "plane"])
def test_a_device_file_equivalent_to_cartesian3_gives_its_trace(environment):
    """The hand-written stage (no damping of its own: the loop's tip damper is the plant's b) against the shipped
    cartesian3 (the plant's b as joint damping), under a varying delay, against the spring and a tilted plane."""
    mine, shipped = _run(str(STAGE), environment), _run("cartesian3", environment)
    assert set(mine) == set(shipped) | {"joint_positions"}  # a device file also records its joints
    assert np.allclose(mine["joint_positions"], mine["x_device"], atol=1e-12)  # the stage's slides: the tip's x, y, z
    peak = float(np.abs(shipped["x_device"]).max())
    assert peak > 1e-4 and float(np.abs(shipped["f_wall"]).max()) > 0.1  # it moved, the remote side pushed
    for key in ("x_device", "v_device", "f_operator", "f_wall"):
        scale = float(np.abs(shipped[key]).max())
        assert float(np.abs(mine[key] - shipped[key]).max()) <= 1e-13 * scale, key  # measured <= 4e-16


def _arm_jacobian(q):
    """d tip / dq (m/rad) of the arm by hand: the tip at the shoulder plus (r cos j1, r sin j1, h), with
    r = l2 cos j2 + l3 cos(j2 + j3), h = l2 sin j2 + l3 sin(j2 + j3)."""
    q1, q2, q3 = q
    l2, l3 = 0.2, 0.18
    r = l2 * math.cos(q2) + l3 * math.cos(q2 + q3)
    dr2, dh2 = -l2 * math.sin(q2) - l3 * math.sin(q2 + q3), l2 * math.cos(q2) + l3 * math.cos(q2 + q3)
    dr3, dh3 = -l3 * math.sin(q2 + q3), l3 * math.cos(q2 + q3)
    c, s = math.cos(q1), math.sin(q1)
    return np.array([[-r * s, dr2 * c, dr3 * c], [r * c, dr2 * s, dr3 * s], [0.0, dh2, dh3]])


@pytest.mark.parametrize("pose", [(0.2, 0.4, -1.2), (-0.6, 1.0, -2.0)])
def test_a_device_file_starts_at_its_pose_and_its_weight_is_compensated(pose):
    """The arm (gravity on in its file) at rest with no push stays where it starts (its weight compensated), and
    pushed from rest without damping, before the delayed spring arrives, its tip starts off with the acceleration
    J M^-1 J^T F of that pose (J by hand, M the closed form): x = a0 t^2 / 2 to second order."""
    setup = device3.Setup3("arm3.xml", direction=(0.5, 0.3, -1.0), pose=pose)
    rest = device3.simulate3(ImpedanceParams(1.0, 20.0, 800.0), device.Environment(), device.DeviceConfig(),
                             profiles.Constant(0.01), inputs.Step(0.0, 0.0), 0.3, setup).trace
    assert float(np.abs(rest["x_device"]).max()) < 1e-12
    pushed = device3.simulate3(ImpedanceParams(1.0, 0.0, 800.0), device.Environment(), device.DeviceConfig(),
                               profiles.Constant(0.01), inputs.Step(0.5, 0.0), 0.003, setup).trace
    j = _arm_jacobian(pose)
    a0 = j @ np.linalg.solve(_arm_inertia(pose), j.T @ (0.5 * np.array(setup.direction)))
    t = pushed["t"][2]
    assert _rel(pushed["x_device"][2], 0.5 * a0 * t ** 2) < 1e-4  # measured 2e-6, 6e-6; 0.4 at another pose


def test_the_shipped_user_device_experiment_settles_at_the_static_gain(tmp_path):
    """experiments/arm3_spring.toml: the spring per axis holds the push, x_final = F d / k."""
    assert main(["run", "experiments/arm3_spring.toml", "--out", str(tmp_path), "--set", "output.record=false"]) == 0
    summary = json.loads((tmp_path / "arm3_spring.json").read_text())["summary"]
    d = np.array([0.5, 0.3, -1.0]) / np.linalg.norm([0.5, 0.3, -1.0])
    assert np.allclose(summary["axes3"]["final_displacement"], 0.5 * d / 800.0, rtol=1e-4, atol=0)
    assert summary["axes3"]["model"] == "arm3.xml" and summary["verdict"]["class"] == "stable"


def test_a_relative_device_file_is_read_from_the_experiments_folder(tmp_path, monkeypatch):
    (tmp_path / "exp").mkdir()
    (tmp_path / "exp" / "mine.xml").write_text(STAGE.read_text())
    path = tmp_path / "exp" / "e.toml"
    path.write_text(_text("[device]\nmodel = 'mine.xml'\n"))
    monkeypatch.chdir(tmp_path)
    exp = load_experiment(path)
    assert exp.device.model == str((tmp_path / "exp" / "mine.xml").resolve())
    assert exp.config["device"]["model"] == exp.device.model  # the resolved configuration finds it from anywhere
    assert load_experiment(ROOT / "experiments" / "arm3_spring.toml").device.model == "arm3.xml"  # shipped: its name


def test_a_device_file_on_the_command_line_is_the_current_folders(tmp_path, monkeypatch, capsys):
    """``--set device.model=mine.xml``: found in the folder the command runs in (as ``--set remote.scene``), not
    beside the experiment file; a device's name stays a name."""
    (tmp_path / "here").mkdir()
    (tmp_path / "here" / "mine.xml").write_text(STAGE.read_text())
    (tmp_path / "exp").mkdir()
    path = tmp_path / "exp" / "e.toml"
    path.write_text(_text(""))
    monkeypatch.chdir(tmp_path / "here")
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--set", "device.model=mine.xml",
                 "--set", "output.record=false"]) == 0
    config = json.loads((tmp_path / "out" / "probe.json").read_text())["config"]
    assert config["device"]["model"] == str((tmp_path / "here" / "mine.xml").resolve())
    assert main(["run", str(path), "--out", str(tmp_path / "out2"), "--set", "device.model=cartesian3",
                 "--set", "output.record=false"]) == 0
    capsys.readouterr()


def _text(extra: str) -> str:
    return ('name = "probe"\n[run]\nduration = 0.05\n[input]\nkind = "step"\n[delay]\nkind = "constant"\n'
            'value = 0.01\n' + extra)


_STAGE = STAGE.read_text()
BAD = [
    (None, "", "device.model", "no such file"),
    ("<mujoco><worldbody>", "", "device.model", "not a valid MJCF file"),
    ("this is not XML", "", "device.model", "not a valid MJCF file"),
    (_STAGE.replace('<site name="tip" pos="0 0 0"/>', ""), "", "device.model", "no site named 'tip'"),
    (_STAGE.replace('name="j2"', 'name="y"'), "", "device.model", "no joint named 'j2'"),
    (_STAGE.replace('<joint name="j3" type="slide" axis="0 0 1"/>',
                    '<joint name="j3" type="slide" axis="0 0 1"/><joint name="j4" axis="0 0 1"/>'), "", "device.model",
     "4 degrees of freedom"),
    (_STAGE.replace('<site name="tip" pos="0 0 0"/>', '<site name="tip"/><site name="frame"/>'), "", "device.model",
     "the site name 'frame' is one the loop adds"),
    (_STAGE.replace('name="j1" type="slide" axis="1 0 0"', 'name="j1" type="slide" axis="1 0 0" range="-0.01 0.01"'),
     "pose = [0.02, 0.0, 0.0]\n", "device.pose", "joint 'j1' of"),
    (_STAGE, "sampled = true\n", "device.sampled", "a device file runs the continuous loop"),
    (_STAGE, "[remote]\nkind = 'mujoco'\nscene = 'remote3.xml'\n", "remote.kind", "not the bilateral loop yet"),
]


@pytest.mark.parametrize("xml, extra, key, words", BAD, ids=[b[3][:24] for b in BAD])
def test_a_bad_device_file_exits_2_in_one_line_and_writes_nothing(tmp_path, capsys, xml, extra, key, words):
    if xml is not None:
        (tmp_path / "dev.xml").write_text(xml)
    path = tmp_path / "exp.toml"
    path.write_text(_text("[device]\nmodel = 'dev.xml'\n" + extra))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and words in err and "Traceback" not in err, err
    assert str(path) in err, err
    if key in ("device.model", "device.pose"):  # the device file named beside the key
        assert ("'dev.xml'" if xml is None else str((tmp_path / "dev.xml").resolve())) in err, err
    assert not (tmp_path / "out").exists()


def test_a_device_model_that_is_neither_a_device_nor_a_file_is_refused(tmp_path, capsys):
    path = tmp_path / "exp.toml"
    path.write_text(_text("[device]\nmodel = 'phantom'\n"))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "device.model = 'phantom'" in err and "or the path of an MJCF device file ending in '.xml'" in err, err


def test_a_recording_of_a_device_file_verifies_only_against_the_same_file(tmp_path, capsys):
    """The summary keeps the file's sha256 (recomputed here with hashlib) beside its path; verify passes on the
    same file and, once the file is edited, refuses in one line naming it (exit 2), not a page of deviations."""
    import hashlib

    mine = tmp_path / "mine.xml"
    mine.write_text(STAGE.read_text())
    path = tmp_path / "e.toml"
    path.write_text(_text("[device]\nmodel = 'mine.xml'\n"))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "probe.json").read_text())["summary"]
    assert summary["axes3"]["device_file"]["content_hash"] == hashlib.sha256(mine.read_bytes()).hexdigest()
    rrd = str(tmp_path / "out" / "probe.rrd")
    assert main(["verify", rrd]) == 0
    capsys.readouterr()
    mine.write_text(STAGE.read_text().replace("<mujoco", "<!-- edited -->\n<mujoco", 1))
    assert main(["verify", rrd]) == 2
    err = capsys.readouterr().err.strip()
    assert "mine.xml changed since the recording" in err and len(err.splitlines()) == 1


def test_loading_a_device_file_compiles_nothing_and_the_plan_compiles_it_once(mujoco_compiles, tmp_path):
    """As a remote scene: the loader finds the file, the planning step compiles and checks it (once per file and
    process, not per point), and a bad start pose is still refused before anything runs, naming the file."""
    import testbed

    devices3._user_device.cache_clear()
    count = mujoco_compiles
    (tmp_path / "mine.xml").write_text(STAGE.read_text())
    path = tmp_path / "e.toml"
    path.write_text(_text("[device]\nmodel = 'mine.xml'\n[sweep]\n'input.amplitude' = [0.5, 1.0, 2.0]\n"))
    exp = load_experiment(path)
    assert len(exp.runs()) == 3 and count["n"] == 0
    testbed.plan(exp)
    assert count["n"] == 1
    testbed.plan(exp)
    assert count["n"] == 1
    (tmp_path / "narrow.xml").write_text(STAGE.read_text().replace(
        'name="j1" type="slide" axis="1 0 0"', 'name="j1" type="slide" axis="1 0 0" range="-0.01 0.01"'))
    path.write_text(_text("[device]\nmodel = 'narrow.xml'\npose = [0.02, 0.0, 0.0]\n"))
    narrow = load_experiment(path)  # found, not compiled
    assert count["n"] == 1
    with pytest.raises(ConfigError, match=r"e\.toml: device\.pose = \[0\.02, 0\.0, 0\.0\]: joint 'j1' of .*narrow"):
        testbed.plan(narrow)
