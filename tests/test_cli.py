"""The ``testbed`` command line: start-up without the heavy modules, --version, errors that point the way.
Start-up time itself is a benchmark (``benchmarks/bench_cli.py``)."""

import importlib.metadata
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import testbed
from testbed.cli import VERIFY_ATOL, VERIFY_RTOL, main

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = ("run", "transform", "report", "verify", "plot", "margin", "roots", "probe", "schema", "transparency")
HEAVY = ("mujoco", "rerun", "scipy", "matplotlib", "control", "numpy", "tqdm")


def test_help_loads_no_heavy_module():
    code = ("import sys\nfrom testbed.cli import main\n"
            f"for argv in [['--help'], ['--version'], *([c, '--help'] for c in {COMMANDS!r})]:\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert done.stdout.strip().splitlines()[-1] == "[]"



@pytest.mark.parametrize("chosen", [None, "egl"])
def test_the_command_turns_mujocos_gl_off_unless_the_user_chose_one(chosen):
    """No command renders with MuJoCo: its GL context is off (no GLFW library search, which starts a Python
    subprocess at ``import mujoco``), and a user's own MUJOCO_GL is kept."""
    code = ("import os, sys\nfrom testbed.cli import main\nmain(['schema', '--json'])\nimport mujoco\n"
            "print(os.environ.get('MUJOCO_GL'), hasattr(mujoco, 'GLContext'), 'glfw' in sys.modules, file=sys.stderr)")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"} | ({"MUJOCO_GL": chosen} if chosen else {})
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT, env=env)
    gl, context, glfw = done.stderr.split()
    assert gl == (chosen or "disable")
    assert (context, glfw) == (("True", "False") if chosen == "egl" else ("False", "False"))

def test_every_command_has_help(capsys):
    for command in COMMANDS:
        with pytest.raises(SystemExit) as exit_:
            main([command, "--help"])
        assert exit_.value.code == 0
        assert f"usage: testbed {command}" in capsys.readouterr().out


def test_version_in_one_place(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"testbed {testbed.__version__}"
    assert importlib.metadata.version("testbed") == testbed.__version__
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "testbed.__version__"}


def test_verify_defaults_are_the_verifiers():
    from testbed.execution.verify import ATOL, RTOL

    assert (VERIFY_RTOL, VERIFY_ATOL) == (RTOL, ATOL)


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_run_of_a_transform_config_points_to_transform(capsys, tmp_path):
    line = _one_line_error(capsys, ["run", str(ROOT / "experiments" / "paper_transform.toml"), "--out", str(tmp_path)])
    assert line.startswith("testbed run: error:") and "testbed transform" in line and "paper_transform.toml" in line
    assert not any(tmp_path.iterdir())


def test_transform_of_an_experiment_points_to_run(capsys, tmp_path):
    line = _one_line_error(capsys, ["transform", str(ROOT / "experiments" / "table2_constant.toml"),
                                    "--out", str(tmp_path)])
    assert "testbed run" in line and "table2_constant.toml" in line


def test_unknown_command_and_option(capsys):
    for argv in (["nonsense"], ["report", "--nonsense"]):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


SMALL_SWEEP = """\
name = "bar_check"
seed = 1
[run]
duration = 0.05
[input]
kind = "step"
amplitude = 1.0
time = 0.01
[delay]
kind = "constant"
value = 0.01
[output]
record = false
[sweep]
"delay.value" = [0.01, 0.02, 0.03]
"""


def test_run_off_a_terminal_says_one_line_per_finished_point_and_draws_no_bar(tmp_path):
    """stderr a pipe (a log, CI): no bar, no carriage return or escape, one line per point as it finishes."""
    import os
    import re

    exp = tmp_path / "bar_check.toml"
    exp.write_text(SMALL_SWEEP)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TESTBED_CACHE": str(tmp_path / "cache")}
    done = subprocess.run([sys.executable, "-m", "testbed", "run", str(exp), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr and "\033" not in done.stderr and "it/s" not in done.stderr
    lines = done.stderr.splitlines()
    assert lines[0] == f"running bar_check: 3 run(s) -> {tmp_path / 'out'} on 1 job(s)"
    points = [line for line in lines if re.match(r"\[\d/3\] ", line)]
    assert [p.split(":")[0] for p in points] == [f"[{i}/3] bar_check__delay.value=0.0{i}" for i in (1, 2, 3)]
    # each line carries the run's verdict (a stable spring loop at 10-30 ms: tau* = 0.0702 s)
    assert all(p.split(": ", 1)[1].startswith("stable (decay rate -") for p in points), points


class _Terminal:
    """A stderr that says it is a terminal and keeps what is written."""

    def __init__(self) -> None:
        self.text = ""

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self.text += text
        return len(text)

    def flush(self) -> None:
        pass


def test_the_bar_draws_on_a_terminal_and_stays_silent_off_it(monkeypatch):
    from testbed.cli import _Bar

    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    bar = _Bar()
    for done in range(4):
        bar("points", done, 3)
    assert bar.bar is None  # closed at 3/3
    assert "points" in terminal.text and "3/3" in terminal.text and "100%" in terminal.text
    bar.write("[2/3] failed")
    assert "[2/3] failed\n" in terminal.text
    off = _Terminal()
    off.isatty = lambda: False  # type: ignore[method-assign]
    monkeypatch.setattr(sys, "stderr", off)
    quiet = _Bar()
    for done in range(4):
        quiet("points", done, 3)
    assert off.text == ""


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path):
    """``testbed schema --json | head -c 20``: the pipe closes under the writer; exit 141, no traceback. The pipe is
    made one page small, so that the 60 kB document cannot fit in it before the reader leaves."""
    import fcntl
    import os

    read_end, write_end = os.pipe()
    fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, 4096)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "schema", "--json"], stdout=write_end,
                            stderr=subprocess.PIPE, env=env)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as reader:
        head = reader.read(20)
    assert proc.stderr is not None
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert head.startswith(b"{") and "Traceback" not in err and "BrokenPipe" not in err
