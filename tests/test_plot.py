"""``testbed plot``: PNGs of any recording, from the recording alone."""

import struct
from pathlib import Path

import pytest

from testbed import load_experiment, run
from testbed.cli import main
from testbed.config.load import shipped_experiment

DATA = Path(__file__).resolve().parent / "data"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    return struct.unpack(">II", data[16:24])


def test_plot_a_surrogate_recording(tmp_path, capsys):
    assert main(["plot", str(DATA / "fig11_random_delay.rrd"), "--out", str(tmp_path / "png")]) == 0
    printed = capsys.readouterr().out.split()
    views = {"position", "error", "forces", "delay", "weights"}
    assert sorted(printed) == sorted(str(tmp_path / "png" / f"fig11_random_delay_{v}.png") for v in views)
    for path in printed:
        width, height = _png_size(Path(path))
        assert width > 300 and height > 150


def test_plot_a_device_only_recording(tmp_path, capsys):
    exp = load_experiment(shipped_experiment("fig4_step_delays.toml"), ["delay.value=0.02", "run.duration=0.2"])
    (result,) = run(exp, tmp_path / "run")
    assert main(["plot", str(result.recording), "--out", str(tmp_path / "png")]) == 0
    names = {Path(p).name.rsplit("_", 1)[1] for p in capsys.readouterr().out.split()}
    assert names == {"position.png", "forces.png", "delay.png"}  # no surrogate: no error, no weights


@pytest.mark.parametrize("case", ["not a recording", "missing", "out is a file"])
def test_plot_bad_input(tmp_path, capsys, case):
    rrd = tmp_path / "x.rrd"
    out = tmp_path / "png"
    if case == "not a recording":
        rrd.write_text("hello")
    elif case == "out is a file":
        rrd = DATA / "table2_constant.rrd"
        out.write_text("")
    assert main(["plot", str(rrd), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("testbed plot: error:")
    assert not list(tmp_path.glob("png/*.png"))
