"""The map commands' shared driver (``testbed zwidth`` and ``testbed workspace``): a failed pressing run exits 1 and
lists it, SIGTERM exits 143 and says the finished runs are kept, and the SIGTERM handler is restored either way."""

import signal

import pytest

from testbed import cli
from testbed.execution.runner import Terminated
from testbed.sweep.engine import PointsFailed


def _raise(err):
    def start(started, progress):
        started(3, 1, 2, "local")
        raise err
    return start


@pytest.mark.parametrize("err, code, words", [
    (PointsFailed([(2, "cell_2", "diverged")], []), 1, ["1 pressing run(s) failed", "[2] cell_2: diverged"]),
    (Terminated(), 143, ["terminated (SIGTERM)", "finished runs are kept in", "--resume runs the rest"]),
])
def test_a_failed_or_terminated_map_says_so_and_restores_sigterm(capsys, tmp_path, err, code, words):
    before = signal.getsignal(signal.SIGTERM)
    got = cli._pressing_runs("workspace", "demo", tmp_path / "runs", _raise(err), "--resume runs the rest")
    assert got == code
    text = capsys.readouterr().err
    assert "running demo: 3 pressing run(s)" in text and "1 finished run(s) kept (--resume)" in text
    for w in words:
        assert w in text
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_finished_map_returns_its_result():
    assert cli._pressing_runs("zwidth", "demo", "runs", lambda started, progress: {"maps": 1}, "") == {"maps": 1}
