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

from testbed import load_experiment
from testbed.cli import main
from testbed.physics import bilateral, device, device3, inputs, phantom, profiles, remote3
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
    ("[remote]\nkind = 'mujoco'\nscene = 'remote3.xml'\narchitecture = 'wave'\n", "remote.architecture"),
    ("[remote]\nkind = 'mujoco'\nscene = 'remote3.xml'\narchitecture = 'four-channel'\nc1 = 0.5\n",
     "remote.architecture"),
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


# ------------------------------------------------------------------------------------------------ exact roots


def characteristic_matrix(s: complex, mass: np.ndarray, b: float, remote, tau_f: float, tau_b: float,
                          normal=None) -> np.ndarray:
    """The three-axis loop's characteristic matrix in the positions (x, x_s), written from its equations (the
    module docstring of remote3), three delays as they are (no shift): a root makes it singular."""
    eye = np.eye(3)
    n = np.zeros(3) if normal is None else np.asarray(normal) / np.linalg.norm(normal)
    wall = (remote.wall_k + remote.wall_b * s) * np.outer(n, n)
    c = remote.coupling_k + remote.coupling_b * s
    slave = (remote.mass * s ** 2 + (remote.damping + remote.coupling_b) * s + remote.coupling_k) * eye + wall
    master = mass * s ** 2 + b * s * eye
    if remote.position_force:  # the contact force on the slave, tau_b late
        top = [master, wall * np.exp(-s * tau_b)]
    else:  # -F_c, tau_b late: the master itself tau_f + tau_b late, the slave tau_b late
        top = [master + c * np.exp(-s * (tau_f + tau_b)) * eye, -c * np.exp(-s * tau_b) * eye]
    return np.block([top, [-c * np.exp(-s * tau_f) * eye, slave]])


def singular(matrix: np.ndarray) -> float:
    sv = np.linalg.svd(matrix, compute_uv=False)
    return float(sv[-1] / sv[0])


@pytest.mark.parametrize("architecture", ["position-force", "position-position"])
@pytest.mark.parametrize("contact", [False, True])
def test_cartesian_roots_zero_the_hand_written_characteristic_function(architecture, contact):
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture=architecture)
    setup = device3.Setup3("cartesian3")
    n = remote3.plane_normal()
    facts = remote3.loop_roots3(P, remote, setup, TAU_F, TAU_B, normal=n if contact else None)
    assert facts["drift_mode"]  # free space, or the plane's tangents: s = 0 at every delay
    s = complex(*facts["rightmost"])
    m = characteristic_matrix(s, P.m * np.eye(3), P.b, remote, TAU_F, TAU_B, n if contact else None)
    assert singular(m) < 1e-10
    # the test tells a root from a near miss: 0.1 % off, the matrix is far from singular
    assert singular(characteristic_matrix(s * 1.001, P.m * np.eye(3), P.b, remote, TAU_F, TAU_B,
                                          n if contact else None)) > 1e-7


def test_position_force_free_space_roots_are_the_slaves_and_the_masters_by_hand():
    """Free space, position-force: nothing comes back, the slave is m_s s^2 + (d_s + b_c) s + k_c = 0 and the
    master m s^2 + b s = 0 (s = 0, the drift, and -b/m): the rightmost root by the quadratic formula."""
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture="position-force")
    facts = remote3.loop_roots3(P, remote, device3.Setup3("cartesian3"), TAU_F, TAU_B)
    a, b, c = remote.mass, remote.damping + remote.coupling_b, remote.coupling_k
    slave = (-b + np.sqrt(complex(b * b - 4 * a * c))) / (2 * a)
    expected = max([slave, complex(-P.b / P.m)], key=lambda r: r.real)
    assert facts["rightmost"] == pytest.approx([expected.real, abs(expected.imag)], rel=1e-12)
    assert facts["stable"] and facts["drift_mode"]


def test_pressed_on_the_plane_the_contact_decays_at_the_exact_rate():
    """Position-force pressed on the tilted plane (the run of test_the_tilted_plane_...): the contact force's
    oscillation decays at the rightmost root's real part (measured -16.7 1/s against the exact -16.15)."""
    from testbed.execution.runner import contact_stability

    _, remote, result = run((0.3, -0.6, -0.8))
    t, f = result.trace["t"], np.linalg.norm(result.trace["f_contact3"], axis=1)
    assert np.all(f[np.argmax(f > 0):] > 0)  # pressed without leaving the plane: the contact loop is the linear one
    measured = contact_stability(t, f, None)["decay_rate"]
    exact = remote3.loop_roots3(P, remote, device3.Setup3("cartesian3"), TAU_F, TAU_B,
                                normal=remote3.plane_normal())["rightmost"][0]
    assert measured == pytest.approx(exact, rel=0.1)


def test_phantom_coupled_plane_roots_zero_the_characteristic_function():
    """The PHANToM at a pose where the plane's normal is no eigenvector of its tip inertia: the 12 coupled states
    (position-force); its linearized loop's root makes the hand-written matrix with (J M^-1 J^T)^-1 singular."""
    pose = (0.0, 0.2, 0.3)
    setup = device3.Setup3("phantom_premium_1_5", pose=pose)
    params = ImpedanceParams(1.0, 20.0, 800.0)
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture="position-force")
    n = remote3.plane_normal()
    j = phantom.PAPER_TO_WORLD @ phantom.jacobian(pose)
    mass = np.linalg.inv(j @ np.linalg.inv(phantom.mass_matrix(pose)) @ j.T)
    facts = remote3.loop_roots3(params, remote, setup, 0.005, 0.01, normal=n)
    assert facts["split"] is None  # coupled: solved as one 12-state loop
    s = complex(*facts["rightmost"])
    assert singular(characteristic_matrix(s, mass, params.b, remote, 0.005, 0.01, n)) < 1e-10
    assert not facts["stable"]  # this light master chatters on the contact in position-force (see above)


def test_the_summary_has_the_exact_roots_and_says_why_not_for_the_sphere_and_the_edge(tmp_path):
    import json

    assert main(["run", "experiments/cartesian3_contact.toml", "--out", str(tmp_path), "--set", "run.duration=0.2",
                 "--set", "output.record=false"]) == 0
    summary = json.loads((tmp_path / "cartesian3_contact.json").read_text())
    summary = summary.get("summary", summary)
    facts = summary["axes3"]["bilateral"]
    exp = load_experiment("experiments/cartesian3_contact.toml").runs()[0]
    plane = facts["roots_contact"]["plane"]
    m = characteristic_matrix(complex(*plane["rightmost"]), exp.plant.m * np.eye(3), exp.plant.b, exp.remote, 0.01,
                              0.02, plane["normal"])
    assert singular(m) < 1e-10
    assert facts["roots_free"]["stable"] is True
    for name in ("ball", "block"):
        assert facts["roots_contact"][name]["exact"] is None
        assert "nonlinear contact geometry" in facts["roots_contact"][name]["reason"]
    assert "contact_stability" in facts  # the measured verdict stays
    assert summary["units"]["axes3.bilateral.roots_contact.plane.rightmost"] == "1/s"


# ------------------------------------------------------------------------------------------------ packets


LOSSY = "delay 15ms 4ms loss gemodel 5% 30%"


def packet_channels(duration: float, forward_netem: str = LOSSY):
    """Both channels netem streams with fixed seeds: back FIFO with jitter and bursty loss, forward every 2 ms
    (by default the same kind of stream; FIFO unless it reorders)."""
    dt = device.DeviceConfig().control_dt
    backward = profiles.Network(netem="delay 20ms 5ms loss gemodel 5% 30%", order="fifo", seed=3).for_run(duration, dt)
    order = "netem" if "reorder" in forward_netem else "fifo"
    forward = profiles.Network(netem=forward_netem, order=order, seed=4, period=0.002).for_run(duration, dt)
    return backward, forward


@pytest.mark.parametrize("architecture, forward_netem", [
    ("position-position", LOSSY), ("position-force", LOSSY), ("position-position", "delay 10ms reorder 25% 50%")])
def test_free_space_under_packets_is_the_one_axis_bilateral_loop_per_axis(architecture, forward_netem):
    """Both channels carry packets (one a sample, the 3-vector): pulled away from every obstacle, each axis of the
    three-axis loop is the one-axis bilateral loop (``bilateral.simulate``, its own model and stepper) driven by
    that axis's share of the push through the same two packet streams: the master and the slave per axis, and the
    backward force as it reaches the master (measured: equal to the last bit; bound 1e-12 m, 1e-9 N). A reordering
    forward stream sends some packets at once: a sample of age 0, read by the coupling the step it is taken."""
    duration = 0.5
    backward, forward = packet_channels(duration, forward_netem)
    d = np.array([-1.0, -0.5, 0.5]) / np.linalg.norm([-1.0, -0.5, 0.5])
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture=architecture, wall_x=0.5)
    result = remote3.simulate(P, remote, device.DeviceConfig(), backward, forward, inputs.Step(1.0, 0.1), duration,
                              device3.Setup3("cartesian3", direction=tuple(d)))
    assert result.stopped is None and np.max(np.abs(result.trace["f_contact3"])) == 0.0
    assert np.isnan(backward.packets()[0].arrival).any()  # lost packets
    if "reorder" in forward_netem:  # some sent at once: arriving the instant they leave
        log = forward.packets()[0]
        assert np.any(log.arrival == log.send)
    else:
        assert np.isnan(forward.packets()[0].arrival).any()
    one_axis_scene = bilateral.resolve_scene("remote_wall.xml", None)  # its wall 0.5 m away: never reached
    for i in range(3):
        ref = bilateral.simulate(P, remote, bilateral.Operator(), device.DeviceConfig(), backward, forward,
                                 inputs.Step(float(d[i]), 0.1), duration, scene=one_axis_scene).trace
        assert np.max(np.abs(ref["x_device"])) > 1e-3  # it moved: a comparison of something
        assert np.max(np.abs(result.trace["x_device"][:, i] - ref["x_device"])) < 1e-12
        assert np.max(np.abs(result.trace["slave_position"][:, i] - ref["x_remote"])) < 1e-12
        assert np.max(np.abs(result.trace["f_wall"][:, i] - ref["f_wall"])) < 1e-9
    if architecture == "position-position":  # the held samples matter: not the loop of the mean delays
        still = remote3.simulate(P, remote, device.DeviceConfig(), profiles.Constant(0.02),
                                 profiles.Constant(0.015), inputs.Step(1.0, 0.1), duration,
                                 device3.Setup3("cartesian3", direction=tuple(d)))
        assert np.max(np.abs(still.trace["f_wall"] - result.trace["f_wall"])) > 1e-3


@pytest.mark.parametrize("architecture", ["position-force", "position-position"])
def test_pressed_on_the_plane_under_packets_is_the_one_axis_contact_loop_along_its_normal(architecture):
    """The same packet streams, the master pushed onto the tilted plane: the loop is isotropic (the Cartesian
    handle m I, the slave, the coupling) and the contact frictionless, and a packet holds the whole 3-vector, so in
    the plane's frame (-n, x, the tangent (0, 0.8, -0.6)) the normal is the one-axis bilateral loop pressed on its
    wall at the gap the scene gives (9.6 mm to the plane less the 4 mm tip: wall_x = 5.6 mm) and both tangents are
    free one-axis loops, each driven by its share of the push. Measured: 2e-13 m, 1.3e-9 N (the plane's normal is
    rounded: 1e-12 m bound, and wall_k = 1e4 N/m times it for the forces, 1e-8 N)."""
    import dataclasses

    duration = 1.0
    backward, forward = packet_channels(duration)
    n = np.array([0.0, 0.6, 0.8])
    basis = np.array([-n, [1.0, 0.0, 0.0], [0.0, 0.8, -0.6]])
    share = np.array([1.0, -0.3, -0.2]) / np.linalg.norm([1.0, -0.3, -0.2])  # the push in the plane's frame
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture=architecture)
    result = remote3.simulate(P, remote, device.DeviceConfig(), backward, forward, inputs.Step(2.0, 0.1), duration,
                              device3.Setup3("cartesian3", direction=tuple(share @ basis)))
    f = result.trace["f_contact3"]
    assert result.stopped is None and np.mean(np.linalg.norm(f, axis=1) > 0) > 0.5  # pressed over half the run
    assert np.max(np.abs(f - np.outer(f @ n, n))) < 1e-12  # the plane's force only (the sphere, the box untouched)
    one_axis_scene = bilateral.resolve_scene("remote_wall.xml", None)
    for i, wall_x in enumerate((0.0096 - 0.004, 0.5, 0.5)):  # the normal pressed, the tangents' wall never reached
        ref = bilateral.simulate(P, dataclasses.replace(remote, wall_x=wall_x), bilateral.Operator(),
                                 device.DeviceConfig(), backward, forward, inputs.Step(2.0 * share[i], 0.1), duration,
                                 scene=one_axis_scene).trace
        assert np.max(np.abs(ref["x_device"])) > 1e-3
        assert np.max(np.abs(result.trace["x_device"] @ basis[i] - ref["x_device"])) < 1e-12
        assert np.max(np.abs(result.trace["slave_position"] @ basis[i] - ref["x_remote"])) < 1e-12
        assert np.max(np.abs(result.trace["f_wall"] @ basis[i] - ref["f_wall"])) < 1e-8
        assert np.max(np.abs(f @ -basis[i] - ref["f_contact"])) < 1e-8  # the one-axis wall pushes along -x
    assert np.max(np.abs(f @ n)) > 1.0  # the normal's contact force was compared: it pressed


def test_packet_counts_in_the_summary_are_the_channels_own(tmp_path):
    """``testbed run`` of the shipped contact experiment with both channels as netem streams: the summary's counts
    of each stream (sent, lost, and every fate summing to sent) are those of ``network.channel.simulate_channel``
    for that netem line, period and seed, simulated here without any physics."""
    import json

    from testbed.network.channel import simulate_channel

    duration, netem = 0.3, "delay 20ms 5ms loss gemodel 5% 30%"
    shipped = open("experiments/cartesian3_contact.toml").read()
    channels = (f'[delay]\nkind = "network"\nnetem = "{netem}"\norder = "fifo"\nseed = 11\n\n'
                f'[delay_forward]\nkind = "network"\nnetem = "{netem}"\norder = "fifo"\nseed = 12\nperiod = 0.002\n\n')
    path = tmp_path / "cartesian3_contact.toml"
    path.write_text(shipped[:shipped.index("[delay]")] + channels + shipped[shipped.index("[run]"):])
    assert main(["run", str(path), "--out", str(tmp_path), "--set", "run.duration=0.3", "--set",
                 "output.record=false"]) == 0
    summary = json.loads((tmp_path / "cartesian3_contact.json").read_text())["summary"]
    for key, seed, period in (("network", 11, 0.001), ("network_forward", 12, 0.002)):
        log = simulate_channel(netem, period=period, duration=duration, seed=seed, order="fifo")
        counts = summary[key]
        assert counts["sent"] == len(log.send) == round(duration / period) + 1
        assert counts["lost"] == int(np.count_nonzero(np.isnan(log.arrival))) > 0
        assert sum(counts[fate] for fate in ("applied", "lost", "duplicate", "late", "stale", "in_flight")) == \
            counts["sent"]
        arrived = log.arrival - log.send
        assert counts["one_way_delay"]["mean"] == pytest.approx(float(np.nanmean(arrived)), rel=1e-12)


@pytest.mark.parametrize("model", ["cartesian3", "slider"])
@pytest.mark.parametrize("table", ["delay", "delay_forward"])
def test_a_deadband_on_the_bilateral_loop_names_its_key(tmp_path, table, model):
    """Refused at load in one line, before the channels are planned (a deadband's packets do not exist before its
    run): on the three-axis loop and on the one-axis one."""
    from testbed.errors import ConfigError

    path = tmp_path / "exp.toml"
    other = "delay_forward" if table == "delay" else "delay"
    path.write_text('name = "probe"\n[run]\nduration = 0.05\n[input]\nkind = "step"\n[device]\n'
                    f"model = '{model}'\n[remote]\nkind = 'mujoco'\n"
                    + ("scene = 'remote3.xml'\n" if model == "cartesian3" else "")
                    + f'[{table}]\nkind = "network"\nnetem = "delay 10ms"\nseed = 1\ndeadband = "weber"\n'
                    f'[{other}]\nkind = "constant"\nvalue = 0.01\n')
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert info.value.key == f"{table}.deadband" and "\n" not in str(info.value), str(info.value)
