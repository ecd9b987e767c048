"""The PHANToM's workspace map (testbed.execution.workspace, testbed.sweep.workspace, ``testbed workspace``): the
exact K_max of each cell against the delayed scalar loop's crossing written here, the agreement counted by hand,
bad input refused in one line, and the map through the sweep engine the same on one and two jobs."""

import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from testbed import cli
from testbed.execution import workspace
from testbed.execution.experiment import load_experiment, shipped_experiment
from testbed.physics import phantom

SHIPPED = shipped_experiment("workspace_phantom.toml")


def crossing_k(m, b, tau):
    """K_max of m s^2 + b s + k e^{-s tau}: at the first crossing s = j w, k e^{-j w tau} = m w^2 - j b w, so
    w tau = atan(b / (m w)) (the phase) and k = w sqrt(m^2 w^2 + b^2) (the modulus)."""
    w = brentq(lambda w: w * tau - math.atan(b / (m * w)), 1e-9, math.pi / (2 * tau), xtol=1e-14, rtol=1e-15)
    return w * math.hypot(m * w, b)


def heaviest_mode(q):
    """The largest tip-space effective mass (kg) at q: the largest eigenvalue of (J M^-1 J^T)^-1."""
    j = phantom.jacobian(q)
    return float(np.linalg.eigvalsh(np.linalg.inv(j @ np.linalg.inv(phantom.mass_matrix(q)) @ j.T)).max())


def test_a_cell_of_the_map_is_the_heaviest_modes_crossing_and_outside_the_limits_nan():
    """(q2, q3) = (0, -0.3) is within the limits: its K_max is the scalar crossing of the heaviest tip mode (the loop
    M s^2 + J^T J (b s + k e^{-s tau}) splits over the modes, the heaviest loses stability first); (1, -0.3) has
    q3 - q2 = -1.3 rad, past the parallelogram's -65 degrees: no K_max."""
    m = workspace.stiffness_map([0.0, 1.0], [-0.3], [0.02], 20.0)
    assert m.k_max[0, 0, 0] == pytest.approx(crossing_k(heaviest_mode((0.0, 0.0, -0.3)), 20.0, 0.02), rel=1e-7)
    assert math.isnan(m.k_max[1, 0, 0])
    assert m.tip[0, 0, 1] == pytest.approx(0.0, abs=1e-12)  # q1 = 0: the tip in the (x, z) plane


@pytest.mark.slow
def test_every_cell_of_a_small_map_is_its_heaviest_modes_crossing():
    """Three poses within the limits and one outside (q3 - q2 = -1.3 rad): each K_max (each bracket started from the
    last pose's K_max) is the crossing of its heaviest mode; NaN outside."""
    q2, q3, tau = [0.0, 1.0], [-0.3, 0.6], 0.005
    m = workspace.stiffness_map(q2, q3, [tau], 20.0)
    for i, a in enumerate(q2):
        for j, c in enumerate(q3):
            if phantom.within_limits((0.0, a, c)):
                assert m.k_max[i, j, 0] == pytest.approx(crossing_k(heaviest_mode((0.0, a, c)), 20.0, tau), rel=1e-7)
            else:
                assert (a, c) == (1.0, -0.3) and math.isnan(m.k_max[i, j, 0])
    assert int(np.isfinite(m.k_max).sum()) == 3


def test_agreement_counts_the_runs_away_from_the_boundary():
    """A hand-made map of one pose, one delay, factors 0.5, 0.95, 1.05, 2 (near 0.1: 0.95 and 1.05 are next to the
    boundary): measured stable, unstable, unstable, undecided -> away 2 runs, 1 agrees (0.5); next to it 2, 1
    agrees (1.05); an undecided run agrees with neither."""
    exact = workspace.StiffnessMap(np.array([0.0]), np.array([0.0]), np.array([0.01]), 20.0,
                                   np.full((1, 1, 1), 2400.0), np.zeros((1, 1, 3)))
    classes = np.array([[[["stable", "unstable", "unstable", "undecided"]]]])
    m = workspace.WorkspaceMap(exact, (0.5, 0.95, 1.05, 2.0), 0.1, classes, np.full(classes.shape, ""),
                               np.full(classes.shape, np.nan), np.full(classes.shape, "r"))
    a = m.agreement()
    assert (a["cells"], a["agree"], a["away"], a["agree_away"], a["near_cells"], a["agree_near"]) == (4, 2, 2, 1, 2, 1)
    assert a["fraction_away"] == 0.5 and a["by_delay"][0]["agree_away"] == 1
    assert m.disagree_away().tolist() == [[[True]]]
    assert [r["k"] for r in m.rows()] == pytest.approx([1200.0, 2280.0, 2520.0, 4800.0])


def test_the_shipped_map_is_valid_and_its_spec_read():
    spec = workspace.workspace_spec(load_experiment(SHIPPED))
    assert len(spec.poses()) == 37 and spec.delays == (0.005, 0.01, 0.02)
    assert spec.away().tolist() == [True, True, False, False, True, True]


@pytest.mark.parametrize(("override", "key"), [
    ("workspace.q2=[0.0, 2.5]", "workspace.q2 = 2.5"),         # past the shoulder's 119 degrees
    ("workspace.q3=[-0.6]", "workspace.q3 = -0.6"),            # below the elbow's -29 degrees
    ("workspace.q3=[]", "workspace.q3"),                       # an empty grid
    ("workspace.q2=[1.0];workspace.q3=[-0.3]", "workspace: no pose"),  # q3 - q2 past the parallelogram's range
    ("workspace.factors=[0.5, 1.0]", "workspace.factors"),     # on the boundary
    ("device.model=cartesian3", "device.model = 'cartesian3'"),
    ("environment.kind=wall", "environment.kind = 'wall'"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, override, key):
    out = tmp_path / "out"
    sets = [a for o in override.split(";") for a in ("--set", o)]
    assert cli.main(["workspace", str(SHIPPED), "--out", str(out), *sets]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and "Traceback" not in err[0], err
    assert not out.exists()


def test_a_map_experiment_without_its_table_or_with_a_sweep_is_refused(tmp_path):
    text = SHIPPED.read_text()
    bare = tmp_path / "bare.toml"
    bare.write_text(text[:text.index("[workspace]")])
    with pytest.raises(workspace.ConfigError, match=r"bare.toml: workspace: .*\[workspace\] table"):
        workspace.workspace_spec(load_experiment(bare))
    swept = tmp_path / "swept.toml"
    swept.write_text(text + '\n[sweep]\n"plant.b" = [10.0, 20.0]\n')
    with pytest.raises(workspace.ConfigError, match=r"swept.toml: sweep: .*makes its own runs"):
        workspace.workspace_spec(load_experiment(swept))
    varying = tmp_path / "varying.toml"
    constant = text[text.index('kind = "constant"'):text.index("[run]")]
    varying.write_text(text.replace(constant, 'kind = "uniform"\nlo = 0.005\nhi = 0.01\nseed = 1\n\n'))
    with pytest.raises(workspace.ConfigError, match=r"varying.toml: delay.kind: .*constant"):
        workspace.workspace_spec(load_experiment(varying))


@pytest.mark.slow
def test_testbed_workspace_on_one_and_two_jobs_is_the_same_map(tmp_path, capsys):
    """One pose, one delay, 0.5 and 2 K_max: the exact classes (stable, unstable) measured, the map the same on one
    job and on two worker processes, and --resume runs none of the pressing runs again."""
    args = ["workspace", str(SHIPPED), "--set", "workspace.q2=[0.3]", "--set", "workspace.q3=[0.6]",
            "--set", "workspace.delays=[0.01]", "--set", "workspace.factors=[0.5, 2.0]"]
    maps = []
    for jobs in ("1", "2"):
        out = tmp_path / jobs
        assert cli.main([*args, "--out", str(out), "--jobs", jobs]) == 0
        assert f"on {jobs} job(s)" in capsys.readouterr().err
        maps.append(json.loads((out / "workspace_phantom_workspace.json").read_text()))
        assert (out / "workspace_phantom_workspace.png").read_bytes()[:4] == b"\x89PNG"
        assert len((out / "workspace_phantom_workspace.csv").read_text().splitlines()) == 3
    assert maps[0] == maps[1]
    assert maps[0]["measured"] == [[[["stable", "unstable"]]]] and maps[0]["agreement"]["fraction_away"] == 1.0
    assert maps[0]["k_max"][0][0][0] == pytest.approx(crossing_k(heaviest_mode((0.0, 0.3, 0.6)), 20.0, 0.01),
                                                      rel=1e-7)
    assert cli.main([*args, "--out", str(tmp_path / "2"), "--jobs", "2", "--resume"]) == 0
    assert "0 pressing run(s)" in capsys.readouterr().err
    assert cli.main([*args, "--out", str(tmp_path / "2")]) == 2  # neither --resume nor --overwrite: refused at once
    err = capsys.readouterr().err
    assert "exists (an earlier run of this map)" in err and len(err.strip().splitlines()) == 2


def test_testbed_run_on_a_map_file_says_that_the_map_is_testbed_workspaces(tmp_path, capsys):
    """`testbed run` on the map's file runs its one base run (a short one here) and says where the grid goes."""
    assert cli.main(["run", str(SHIPPED), "--out", str(tmp_path), "--set", "run.duration=0.05",
                     "--set", "output.record=false"]) == 0
    err = capsys.readouterr().err
    assert "warning: [workspace] is read by `testbed workspace" in err
