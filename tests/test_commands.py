"""The commands keep their word: the console line's verdict against the exact roots, the shipped experiments by
name, paths on the command line taken from the current folder (``--set``, ``certify DIR --device``), and netem's
effective loss beside the configured one, against hand-derived values and a long simulation of its recursion."""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from testbed.cli import main
from testbed.network.netem import correlated_loss_rate
from testbed.network.netem import parse as parse_netem
from testbed.physics.plant import ImpedanceParams, impedance_roots

ROOT = Path(__file__).resolve().parent.parent
EXP = ROOT / "experiments"


def _run_line(capsys) -> str:
    err = capsys.readouterr().err
    (line,) = [ln for ln in err.splitlines() if ln.startswith("[1/1]")]
    return line


@pytest.mark.parametrize("tau, word", [(0.03, "stable"), (0.1, "unstable")])
def test_the_run_line_gives_the_verdict_and_the_decay_rate_of_the_exact_root(tau, word, tmp_path, capsys):
    """No controller, a constant delay, 3 s: the verdict's decay rate is the real part of the exact rightmost root
    of m s^2 + b s + k e^{-s tau} (-12.04 1/s at 30 ms, +2.106 1/s at 100 ms, past the 70.2 ms margin) to 2 %."""
    exact = impedance_roots(ImpedanceParams(1.0, 100.0, 2000.0), tau, count=1)[0].real
    assert main(["run", str(EXP / "control_compare.toml"), "--out", str(tmp_path), "--set", "controller.kind=none",
                 "--set", f"delay.value={tau}", "--set", "run.duration=3"]) == 0
    line = _run_line(capsys)
    verdict = json.loads((tmp_path / "control_compare.json").read_text())["summary"]["verdict"]
    assert verdict["class"] == word and line.startswith(f"[1/1] control_compare: {word} (decay rate ")
    assert verdict["decay_rate"] == pytest.approx(exact, rel=0.02)
    assert "completed" not in line


def test_a_diverged_run_is_unstable_and_a_surrogate_run_gives_its_max_error(paper_transform, tmp_path, capsys):
    assert main(["run", str(EXP / "control_compare.toml"), "--out", str(tmp_path / "a"), "--set",
                 "controller.kind=none", "--set", "delay.value=0.1", "--set", "run.duration=3", "--set",
                 "device.position_bound=0.002"]) == 0
    assert _run_line(capsys).startswith("[1/1] control_compare: unstable (diverged")
    assert main(["run", str(EXP / "table2_constant.toml"), "--out", str(tmp_path / "b"), "--set", "delay.value=0.03",
                 "--set", "run.duration=0.5"]) == 0
    line = _run_line(capsys)
    error = json.loads((tmp_path / "b" / "table2_constant.json").read_text())["summary"]["surrogate"]["max_abs_error"]
    assert line.startswith("[1/1] table2_constant: stable (decay rate ")
    assert f"surrogate max error {error:.3g} m" in line


def test_experiments_lists_every_shipped_file_with_its_description(capsys):
    assert main(["experiments", "--json"]) == 0
    listed = {row["name"]: row for row in json.loads(capsys.readouterr().out)}
    files = sorted(EXP.glob("*.toml"))
    assert set(listed) == {p.stem for p in files} and len(files) > 30
    for path in files:
        raw = tomllib.loads(path.read_text())
        assert listed[path.stem]["description"] == raw.get("description", "")
    assert listed["paper_transform"]["kind"] == "transform" and listed["tp_design"]["kind"] == "design"
    assert listed["table2_constant"]["kind"] == "sweep" and listed["bilateral_step"]["kind"] == "experiment"


def test_the_shipped_folder_is_found_when_installed_as_a_namespace_package(tmp_path, monkeypatch):
    """Installed (not from a checkout), ``testbed.experiments`` has no __init__.py: importlib hands back a
    MultiplexedPath, whose str() is no path. The listing must still find the folder (it listed nothing)."""
    import importlib.resources
    from importlib.resources.readers import MultiplexedPath

    from testbed.config import load

    (tmp_path / "one.toml").write_text('name = "one"\ndescription = "installed"\n')
    real = importlib.resources.files
    def files(package):
        return MultiplexedPath(tmp_path) if package == "testbed.experiments" else real(package)

    monkeypatch.setattr(importlib.resources, "files", files)
    assert load.shipped_folder() == tmp_path
    assert load.shipped_experiments() == [("one", "experiment", "installed")]


def test_run_finds_a_shipped_experiment_by_name_and_a_local_file_first(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("bilateral_step", "bilateral_step.toml"):
        assert main(["run", name, "--plan"]) == 0
        err = capsys.readouterr().err
        assert "no " + name + " in this folder: the shipped bilateral_step.toml" in err
    (tmp_path / "bilateral_step.toml").write_text((EXP / "bilateral_step.toml").read_text().replace(
        'name = "bilateral_step"', 'name = "mine"'))
    assert main(["run", "bilateral_step.toml", "--plan"]) == 0
    out = capsys.readouterr()
    assert "shipped" not in out.err and "runs/mine" in out.out
    assert main(["run", "no_such_experiment"]) == 2
    assert "no_such_experiment" in capsys.readouterr().err


@pytest.fixture(scope="module")
def design_dir(paper_design, tmp_path_factory):
    from testbed.control.closedloop import save

    out = tmp_path_factory.mktemp("cwd") / "mydesign"
    save(paper_design[1], out)
    return out


def test_set_paths_and_certify_dir_are_taken_from_the_current_folder(design_dir, capsys, monkeypatch):
    """A relative design directory given on the command line, from another folder than the experiment's: ``run
    --set controller.design=DIR`` runs that design, ``certify DIR --device N`` runs it on the device (its runs
    are built on the shipped control_step.toml, whose folder holds no such design)."""
    monkeypatch.chdir(design_dir.parent)
    assert not (EXP / design_dir.name).exists()
    assert main(["run", "control_step", "--out", "out", "--set", f"controller.design={design_dir.name}",
                 "--set", "run.duration=0.3"]) == 0
    config = json.loads(Path("out/control_step.json").read_text())["config"]
    assert Path(config["controller"]["design"]) == design_dir.resolve()
    capsys.readouterr()
    assert main(["certify", design_dir.name, "--device", "0.3", "--out", "cert.json"]) == 0
    rows = json.loads(Path("cert.json").read_text())["device"]
    assert len(rows) >= 6 and all(row["bounded"] for row in rows)


# ---------------------------------------------------------------------------------------------- netem's loss


def test_effective_loss_of_an_uncorrelated_and_a_gilbert_elliott_channel_is_the_hand_derived_rate():
    assert parse_netem("delay 20ms loss random 2%").effective_loss_rate() == 0.02  # rho = 0: P itself
    assert correlated_loss_rate(0.02, 0.0) == 0.02
    # Gilbert-Elliott p = 2 %, r = 25 %, 1-h = 80 %, 1-k = 1 %: pi_B = p / (p + r), pi_G (1-k) + pi_B (1-h)
    p, r, bad, good = 0.02, 0.25, 0.8, 0.01
    pi_b = p / (p + r)
    netem = parse_netem("delay 20ms loss gemodel 2% 25% 80% 1%")
    assert netem.effective_loss_rate() == pytest.approx((1 - pi_b) * good + pi_b * bad, rel=1e-12)
    assert netem.loss_warning() is None


@pytest.mark.parametrize("p, rho", [(0.3, 0.25), (0.02, 0.01), (0.5, 0.4)])
def test_correlated_loss_where_its_distribution_is_linear_is_the_hand_derived_rate(p, rho):
    """u = (1 - rho) U + rho u': for rho <= p <= 1 - rho, p - rho u' stays in [0, 1 - rho], so
    P(u < p) = E[(p - rho u') / (1 - rho)] = (p - rho / 2) / (1 - rho)."""
    assert correlated_loss_rate(p, rho) == pytest.approx((p - rho / 2) / (1 - rho), abs=1e-9)


@pytest.mark.parametrize("p, rho", [(0.02, 0.25), (0.1, 0.5), (0.05, 0.8)])
def test_correlated_loss_matches_a_long_simulation_of_netems_recursion(p, rho):
    """4e6 draws of u_k = (1 - rho) U_k + rho u_{k-1}, lost when u_k < p: within 4.5 binomial standard errors
    (the draws are correlated: the error is widened by the lag correlation of the loss indicator, bounded here
    by (1 + rho) / (1 - rho))."""
    n = 4_000_000
    u = np.random.default_rng(11).random(n)
    draws, _ = scipy.signal.lfilter([1 - rho], [1, -rho], u, zi=[rho * 0.5])
    simulated = float(np.mean(draws[1000:] < p))
    se = np.sqrt(simulated * (1 - simulated) / n * (1 + rho) / (1 - rho))
    assert abs(correlated_loss_rate(p, rho) - simulated) < 4.5 * se + 1e-7


def test_a_correlated_loss_is_reported_beside_the_configured_rate_and_warned_about(tmp_path, capsys):
    """``loss 2% 25%`` (a lab's tc line) loses 5.7e-5 of the packets: the summary says so under ``network``, and
    ``testbed run`` warns in one line; ``loss random 5%`` warns nothing."""
    argv = ["run", str(EXP / "network_tdpa_loss.toml"), "--set", "run.duration=0.2"]
    assert main([*argv, "--out", str(tmp_path / "a"), "--set", "delay.netem=delay 20ms loss 2% 25%"]) == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "5.71e-05" in warnings[0] and "0.02" in warnings[0]
    (js,) = (tmp_path / "a").glob("*.json")
    network = json.loads(js.read_text())["summary"]["network"]
    assert network["configured_loss"] == 0.02
    assert network["effective_loss"] == pytest.approx(correlated_loss_rate(0.02, 0.25), rel=1e-12)
    assert main([*argv, "--out", str(tmp_path / "b"), "--set", "delay.netem=delay 20ms loss random 5%"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert os.path.isdir(tmp_path / "b")


def test_a_distribution_table_given_with_set_is_the_current_folders(tmp_path, capsys, monkeypatch):
    """``--set 'delay.netem=... distribution mine.dist'`` reads mine.dist of the current folder, not one beside the
    shipped experiment (where there is none)."""
    from testbed.cli import _overrides
    from testbed.network.tables import TABLE_DIR

    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.dist").write_text((TABLE_DIR / "normal.dist").read_text())
    netem = "delay.netem=delay 20ms 2ms distribution mine.dist"
    assert not (EXP / "mine.dist").exists()
    assert main(["run", "network_tdpa_loss", "--set", netem, "--plan"]) == 0
    assert _overrides([netem]) == [("delay.netem", f"delay 20ms 2ms distribution {tmp_path / 'mine.dist'}")]
