"""The three-axis bilateral loop (testbed.physics.remote3): the Cartesian master and a MuJoCo slave tip among the
obstacles of assets/mjcf/remote3.xml, against independent references.

- Free space: each axis is the one-axis bilateral loop's delayed equations (tests/reference.py solve_bilateral,
  the method of steps from docs/bilateral.md's equations, no MuJoCo), master and slave, both architectures.
- Contact, from the scene's geometry by hand: on the sphere the force is radial and the tip rests on its surface
  (r_ball + r_tip less the calibrated penetration |f| / wall_k); on the tilted plane the force is along its normal
  and balances the operator's normal push; on the box's vertical edge it is horizontal, perpendicular to the edge.
"""

import numpy as np
import pytest
from reference import solve_bilateral, step_force

from testbed.physics import bilateral, device, device3, inputs, profiles, remote3
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams(1.0, 100.0, 2000.0)
TAU_B, TAU_F = 0.02, 0.01


def run(direction, architecture="position-force", amplitude=2.0, duration=1.5):
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture=architecture)
    result = remote3.simulate(P, remote, device.DeviceConfig(), profiles.Constant(TAU_B), profiles.Constant(TAU_F),
                              inputs.Step(amplitude, 0.1), duration, device3.Setup3("cartesian3", direction=tuple(d)))
    assert result.stopped is None
    return d, remote, result


@pytest.mark.parametrize("architecture", ["position-position", "position-force"])
def test_free_space_is_the_one_axis_bilateral_loop_per_axis(architecture):
    """Pulled away from every obstacle (-x, -y, +z: no contact), master and slave follow the one-axis equations per
    axis (measured 9e-9 m of a 2.9 mm motion: the one-axis loop's own agreement)."""
    d, remote, result = run((-1.0, -0.5, 0.5), architecture, amplitude=1.0, duration=0.5)
    assert np.max(np.abs(result.trace["f_contact3"])) == 0.0
    t = result.trace["t"]
    for i in range(3):
        ref = solve_bilateral(m=P.m, b=P.b, ms=remote.mass, ds=remote.damping, kc=remote.coupling_k,
                              bc=remote.coupling_b, tau_f=TAU_F, tau_b=TAU_B, architecture=architecture,
                              force=step_force(d[i], 0.1), t_end=0.5, breakpoints=[0.1])
        z = np.array([ref(float(s)) for s in t])
        assert np.max(np.abs(result.trace["x_device"][:, i] - z[:, 0])) < 2e-8
        assert np.max(np.abs(result.trace["slave_position"][:, i] - z[:, 2])) < 2e-8


def test_the_sphere_pushes_radially_from_its_surface():
    d, remote, result = run((1.0, 0.3, 0.0))
    xs, f = result.trace["slave_position"][-1], result.trace["f_contact3"][-1]
    radius = xs - np.array([0.03, 0.0, 0.0])  # the ball's centre (the scene)
    assert np.linalg.norm(f) > 0.5
    assert np.linalg.norm(np.cross(radius, f)) < 1e-12 * np.linalg.norm(radius) * np.linalg.norm(f)
    assert f @ radius > 0  # outward: it pushes, never pulls
    # r_ball + r_tip = 0.014 m, less the penetration the calibration gives (|f| / wall_k, within its residual)
    assert np.linalg.norm(radius) == pytest.approx(0.014 - np.linalg.norm(f) / remote.wall_k, abs=1e-6)


def test_the_tilted_plane_pushes_along_its_normal_against_the_normal_push():
    d, _, result = run((0.3, -0.6, -0.8))
    n = np.array([0.0, 0.6, 0.8])
    f = result.trace["f_contact3"][-1]
    assert np.linalg.norm(f - (f @ n) * n) < 1e-12
    assert f @ n == pytest.approx(-2.0 * (d @ n), rel=1e-6)  # frictionless: the normal push balanced, the slide free


def test_the_box_edge_pushes_perpendicular_to_the_edge():
    """The block turned 45 degrees about z shows the slave a vertical edge at x = 0: the force is along -y (no z
    part: the tip slides up the edge under the push's z part), balancing the push's y part."""
    d, _, result = run((0.0, 1.0, 0.3))
    f = result.trace["f_contact3"][-1]
    assert abs(f[0]) < 1e-9 and f[2] == 0.0
    assert -f[1] == pytest.approx(2.0 * d[1], rel=1e-5)  # measured 2.4e-6 at 1.5 s: still settling
    assert result.trace["slave_position"][-1][1] < 0.03 - 0.01 * np.sqrt(2) - 0.004 + 1e-3  # at the edge


def test_the_shipped_contact_experiment_runs_end_to_end(tmp_path):
    """experiments/cartesian3_contact.toml through ``testbed run``: the slave rests on the sphere, the contact force
    radial (the scene's centre) and balancing the push's component along it; the verdict is the contact force's."""
    import json

    from testbed.cli import main

    assert main(["run", "experiments/cartesian3_contact.toml", "--out", str(tmp_path), "--set",
                 "output.record=false"]) == 0
    summary = json.loads((tmp_path / "cartesian3_contact.json").read_text())["summary"]
    bilateral_part = summary["axes3"]["bilateral"]
    f = np.array(bilateral_part["contact"]["final_force_vector"])
    radius = np.array(bilateral_part["slave_final_displacement"]) - np.array([0.03, 0.0, 0.0])
    assert np.linalg.norm(np.cross(radius, f)) < 1e-9 * np.linalg.norm(radius) * np.linalg.norm(f)
    assert summary["verdict"]["judged_on"] == "f_contact" and summary["verdict"]["class"] == "stable"
    assert "margin" not in summary  # no one-axis margin stands for this loop


def test_the_phantom_as_master_presses_the_plane_along_its_normal():
    """The PHANToM (tip damper 20 N s/m) pushes 1 N straight into the plane through a soft position-position
    coupling (200 N/m, 10 N s/m; 10 ms back, 5 ms forward): the slave stays on the plane, the force along its
    normal, balancing the push (0.997 N at 1 s, settling). With the default 2000 N/m coupling, or
    position-force, this light master (0.03 .. 0.05 kg at the tip) chatters on the contact instead."""
    d = np.array([0.0, -0.6, -0.8])
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture="position-position", coupling_k=200.0,
                              coupling_b=10.0)
    result = remote3.simulate(ImpedanceParams(1.0, 20.0, 800.0), remote, device.DeviceConfig(),
                              profiles.Constant(0.01), profiles.Constant(0.005), inputs.Step(1.0, 0.05), 1.0,
                              device3.Setup3("phantom_premium_1_5", direction=tuple(d), pose=(0.0, 0.2, 0.3)))
    assert result.stopped is None
    n = np.array([0.0, 0.6, 0.8])
    f = result.trace["f_contact3"]
    assert np.all(np.linalg.norm(f[500:], axis=1) > 0)  # in contact throughout the second half
    assert np.linalg.norm(f[-1] - (f[-1] @ n) * n) < 1e-12 * np.linalg.norm(f[-1])
    assert f[-1] @ n == pytest.approx(1.0, rel=1e-2)


@pytest.mark.parametrize("extra, key", [
    ("[remote]\nkind = 'mujoco'\n", "remote.scene"),
    ("[remote]\nkind = 'mujoco'\nscene = 'remote3.xml'\n[operator]\nkind = 'impedance'\n", "operator.kind"),
])
def test_bad_three_axis_bilateral_input_names_the_key(tmp_path, extra, key):
    from testbed import load_experiment
    from testbed.errors import ConfigError

    path = tmp_path / "exp.toml"
    path.write_text('name = "probe"\n[run]\nduration = 0.05\n[input]\nkind = "step"\n[delay]\nkind = "constant"\n'
                    "value = 0.01\n[device]\nmodel = 'cartesian3'\n" + extra)
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert info.value.key == key and "\n" not in str(info.value), str(info.value)
