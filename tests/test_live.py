"""The live loop (``testbed live``, testbed/live/): the pacer's arithmetic on a fake clock; the safety layer on a
recording device; the packet logs on hand-made entries; "live equals simulated given its network" (a live run's
round trips replayed as a trace in a simulated run give the same trajectory, bit for bit); the udp device against
the exact solution of the handle it simulates; a remote side that dies; the watchdog; the vendors' adapters on fakes
of their documented calls; bad input, ports and peers refused in one line. Live runs here last 0.2-0.3 s."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import types
from pathlib import Path

import numpy as np
import pytest

from testbed.cli import main
from testbed.errors import LiveError
from testbed.execution.experiment import load_experiment
from testbed.live import devices, loop, pacer, remote, wire
from testbed.live.loop import replay_experiment, run_live
from testbed.physics.haptic import DeviceSpec, DeviceState

ROOT = Path(__file__).resolve().parents[1]

WALL = """
name = "live_wall"
[plant]
m = 1.0
b = 100.0
[environment]
kind = "virtual_wall"
k = 20000.0
damping = 20.0
x_wall = 0.0
[device]
control_dt = 0.001
encoder = 1e-5
velocity = "filtered"
velocity_cutoff = 100.0
force_limit = 10.0
[run]
duration = 0.3
[input]
kind = "step"
amplitude = 2.0
time = 0.0
[delay]
kind = "constant"
value = 0.0
[output]
record = false
"""

SPRING_NETEM = """
name = "live_spring"
[plant]
m = 1.0
b = 100.0
k = 2000.0
[run]
duration = 0.3
[input]
kind = "square"
amplitude = 1.0
frequency = 5.0
[delay]
kind = "network"
netem = "delay 20ms 5ms loss 5%"
seed = 3
[output]
record = false
"""


def _exp(tmp_path: Path, text: str, *overrides):
    """The experiment, with the safety rules out of the way unless a test sets them: the machine the tests run on
    is shared, and a loop descheduled for 50 ms must not stop (watchdog) or zero a force (stale) by accident."""
    path = tmp_path / "exp.toml"
    path.write_text(text)
    return load_experiment(path, ["live.max_misses=1000000", "live.stale_after=60.0", *overrides])


# ------------------------------------------------------------------------------------------------ the pacer


def test_pacer_counts_late_ticks_as_missed_and_keeps_its_deadlines():
    """A fake clock: polls advance it by their timeout (sleep) or 1 us (spin); ticks 3 and 4 start 2.5 ms late
    (something held the loop), so with T = 1 ms tick 3 is late by 2.5 ms, tick 4 (due 1 ms later) by 1.5 ms: both
    missed, one run of two; tick 5 (due at 5 ms, the clock at 5.5 ms) is late by 0.5 ms, not missed."""
    now = [0]

    def poll(timeout: float) -> None:
        now[0] += max(round(timeout * 1e9), 1000)

    p = pacer.Pacer(1e-3, 0, spin=200e-6, clock=lambda: now[0])
    late = []
    for k in range(8):
        start = p.wait(k, poll)
        late.append(start - p.deadline(k))
        if k == 2:
            now[0] += 3_500_000  # tick 2 ran 3.5 ms: tick 3 is due at 3 ms, the clock reads 5.5 ms + ...
    # tick 2 starts on time; the clock then reads 2 ms + 3.5 ms = 5.5 ms: ticks 3, 4 and 5 (due 3, 4, 5 ms) start
    # at once, late by 2.5, 1.5 and 0.5 ms; from tick 6 on the pacer is back on its deadlines
    assert late[3:6] == [2_500_000, 1_500_000, 500_000]
    assert all(0 <= x < 1000 + 1 for i, x in enumerate(late) if i not in (3, 4, 5))
    result = p.lateness()
    assert (result.missed, result.longest_run) == (2, 2)
    assert result.summary()["lateness_max_s"] == pytest.approx(2.5e-3)
    assert p.misses == 0


# ------------------------------------------------------------------------------------------------ safety


class _Recorder:
    """A device that records the forces it is given and reports a fixed state."""

    def __init__(self, max_force: float = math.inf) -> None:
        self.spec = DeviceSpec("recorder", 1, 1e-3, max_force=max_force)
        self.forces: list[float] = []
        self.zeroed = 0

    def open(self) -> DeviceState:
        return DeviceState(0.0, (0.0,), (0.0,))

    def tick(self, force):
        self.forces.append(force[0])
        return DeviceState(0.0, (0.0,), (0.0,))

    def zero(self) -> None:
        self.zeroed += 1

    def close(self) -> None:
        pass


def test_safe_device_clamps_to_the_least_limit_zeroes_on_stale_data_and_after_stop():
    dev = _Recorder(max_force=1.5)
    safe = devices.SafeDevice(dev, force_limit=2.0)
    for f in (1.0, 3.0, -7.0):
        safe.tick((f,))
    safe.stale = True
    safe.tick((1.0,))
    safe.stale = False
    safe.tick((0.5,))
    safe.stop()
    safe.tick((1.0,))
    assert dev.forces == [1.0, 1.5, -1.5, 0.0, 0.5, 0.0]
    assert dev.zeroed == 1
    assert devices.SafeDevice(_Recorder(), force_limit=0.0).limit == 0.0  # neither limits: none
    assert devices.SafeDevice(_Recorder(max_force=4.0), force_limit=0.0).limit == 4.0


# ------------------------------------------------------------------------------------------------ the logs


def test_leg_log_marks_the_lost_and_the_duplicates_in_sending_order():
    send = {0: 0, 1: 1_000_000, 2: 2_000_000, 3: 3_000_000}
    arrivals = [(0, 500_000), (2, 2_100_000), (1, 2_200_000), (2, 2_300_000)]  # 1 overtaken, 2 twice, 3 lost
    log = loop.leg_log(send, arrivals)
    assert log.send.tolist() == [0.0, 1e-3, 2e-3, 2e-3, 3e-3]
    assert log.arrival[:4].tolist() == [5e-4, 2.2e-3, 2.1e-3, 2.3e-3] and math.isnan(log.arrival[4])
    assert log.duplicate.tolist() == [False, False, False, True, False]
    assert log.sequence.tolist() == [0, 1, 2, 2, 3]


def test_loop_log_sends_each_force_at_the_tick_of_its_reading():
    """(seq, reading's tick, stamp, arrival ns) -> rows sent at p T, sorted by p, a repeated p a duplicate."""
    forces = [(0, 2, 0, 4_000_000), (1, 5, 0, 6_000_000), (1, 5, 0, 6_500_000), (2, 4, 0, 7_000_000)]
    log = loop.loop_log(forces, 1_000_000)
    assert log.send.tolist() == [2e-3, 4e-3, 5e-3, 5e-3]
    assert log.arrival.tolist() == [4e-3, 7e-3, 6e-3, 6.5e-3]
    assert log.duplicate.tolist() == [False, False, False, True]


# ------------------------------------------------------------------------------------------------ live = simulated


def _replayed(exp, result):
    from testbed.execution.runner import run_one

    return run_one(replay_experiment(exp, result.files["loop"])).trace


def test_live_equals_simulated_given_its_network_virtual_wall(tmp_path):
    """The virtual wall computed by the remote process from readings that travel over UDP, replayed: the device's
    trajectory and the forces it held are the simulated run's to the last bit (the same model, the same held forces
    in the same ticks, the same arithmetic: the replay's tolerance is 0). The wall is pressed: it is felt."""
    exp = _exp(tmp_path, WALL)
    result = run_live(exp, duration=0.3, out=tmp_path / "out")
    sim = _replayed(exp, result)
    assert len(result.trace["t"]) == len(sim["t"]) == 301
    np.testing.assert_array_equal(result.trace["x_device"], sim["x_device"])
    np.testing.assert_array_equal(result.trace["f_wall"], sim["f_wall"])
    assert np.max(result.trace["f_wall"]) > 1.0  # the wall pushed back
    live = result.summary["live"]
    assert live["stale_ticks"] == 0 and live["stopped"] is None and live["samples_sent"] == 301
    for leg in ("forward", "backward", "loop"):  # each leg a trace the simulated channel reads
        from testbed.network.measured import read_trace

        assert len(read_trace(result.files[leg])) > 0


@pytest.mark.slow
def test_live_equals_simulated_given_its_network_netem_spring(tmp_path):
    """The paper's spring under netem's jitter and loss, emulated before the sockets of both processes: packets
    are lost and overtaken, and the replay still gives the live trajectory bit for bit."""
    exp = _exp(tmp_path, SPRING_NETEM)
    result = run_live(exp, duration=0.3, out=tmp_path / "out")
    sim = _replayed(exp, result)
    np.testing.assert_array_equal(result.trace["x_device"], sim["x_device"])
    from testbed.network.measured import read_trace

    forward = read_trace(result.files["forward"])
    assert np.isnan(forward.delay).sum() > 0  # lost on the way
    assert np.nanmin(forward.delay) > 0.0149  # netem's 20 ms - 5 ms, at least
    assert result.summary["live"]["forces_received"] < result.summary["live"]["samples_sent"]


# ------------------------------------------------------------------------------------------------ the udp device


def _client(*args: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, str(ROOT / "testbed" / "live" / "udp_client.py"), "0", *args],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    return proc, int(line.split()[1])


@pytest.mark.slow
def test_udp_device_client_in_its_own_process_is_the_exact_handle(tmp_path):
    """The docs' client (a 1 kg, 100 N s/m handle pushed by 1 N, exact zero-order hold) as the device: the wall is
    out of reach (x_wall = 1 m), so x(t) = (F / b) (t - (m / b)(1 - exp(-b t / m))) at every tick."""
    proc, port = _client("1.0", "100.0", "1.0", "0.001")
    try:
        exp = _exp(tmp_path, WALL.replace("x_wall = 0.0", "x_wall = 1.0").replace("encoder = 1e-5", "encoder = 0.0"),
                   "device.backend=\"udp\"")
        result = run_live(exp, duration=0.2, device_address=("127.0.0.1", port))
    finally:
        proc.wait(5)
    t = result.trace["t"]
    exact = (1.0 / 100.0) * (t - 0.01 * (1 - np.exp(-100.0 * t)))
    np.testing.assert_allclose(result.trace["x_device"], exact, rtol=0, atol=1e-14)
    assert proc.returncode == 0  # the testbed's close ended it


def test_the_docs_show_the_client_that_the_tests_run():
    text = (ROOT / "docs" / "live.md").read_text()
    source = (ROOT / "testbed" / "live" / "udp_client.py").read_text()
    assert source.strip() in text
    assert len(source.splitlines()) <= 40


# ------------------------------------------------------------------------------------------------ failures


def _serve_in_thread(law, *, sessions: int = 1) -> tuple[int, threading.Thread]:
    sock = remote.bind(0)
    thread = threading.Thread(target=lambda: [remote.serve_session(sock, law) for _ in range(sessions)],
                              daemon=True)
    thread.start()
    return sock.getsockname()[1], thread


@pytest.mark.slow
def test_a_remote_side_that_dies_is_survived_with_zero_force(tmp_path):
    """The remote side answers 1 N for 60 samples and dies: from the tick whose newest sample is older than
    stale_after = 20 ms, the device commands 0 N; stale_ticks counts those ticks; the run ends and its
    recording reads back."""
    calls, dead = [0], threading.Event()

    def law(x, reading, v):
        calls[0] += 1
        if calls[0] > 60:
            dead.wait(5.0)  # the remote side hangs here: it answers nothing more
        return 1.0

    port, _ = _serve_in_thread(law)
    exp = _exp(tmp_path, WALL.replace("record = false", "record = true"), "live.stale_after=0.02")
    try:
        result = run_live(exp, duration=0.25, remote=("127.0.0.1", port), out=tmp_path / "out")
    finally:
        dead.set()
    tr, live = result.trace, result.summary["live"]
    age = tr["tau"]
    held = np.isfinite(age)
    stale = held & (age > 0.02 * (1 + 1e-9))
    assert stale.sum() > 100 and live["stale_ticks"] == stale.sum()
    assert np.all(tr["f_applied"][stale] == 0.0)
    assert np.all(tr["f_applied"][held & ~stale][:-1] == -1.0)  # the 1 N held, towards -x, until stale
    assert not live["remote_logs"]  # it died before handing its logs over: no forward leg is written
    from testbed.recording.record import load_recording

    meta, trace = load_recording(result.files["rrd"])
    assert len(trace["t"]) == 251


def test_the_watchdog_stops_a_loop_that_keeps_missing_its_deadlines(tmp_path):
    class Slow(_Recorder):
        def tick(self, force):
            import time

            time.sleep(2.5e-3)  # each tick takes 2.5 periods
            return super().tick(force)

    port, _ = _serve_in_thread(lambda x, r, v: 0.5)
    exp = _exp(tmp_path, WALL, "live.max_misses=4")
    dev = Slow(max_force=3.0)
    result = run_live(exp, duration=0.3, remote=("127.0.0.1", port), device=dev)
    live = result.summary["live"]
    assert result.status == loop.EXIT_WATCHDOG and live["stopped"] == "watchdog"
    assert live["longest_miss_run"] == 4 and len(dev.forces) <= 8
    assert dev.zeroed >= 1


def test_bad_live_values_are_one_line_and_write_nothing(tmp_path, capsys):
    path = tmp_path / "exp.toml"
    path.write_text(WALL + "[live]\nstale_after = -1.0\n")
    out = tmp_path / "out"
    assert main(["live", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "live.stale_after" in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("name", ["cartesian3_spring.toml", "phantom_wall.toml"])
def test_a_three_axis_device_is_refused_on_both_sides_in_one_line(name, tmp_path, capsys):
    # the live loop's safety layer, wire format and remote side are one-axis: a three-axis experiment used to run
    # as the slider without a word
    path = ROOT / "experiments" / name
    out = tmp_path / "out"
    for extra in (["--out", str(out)], ["--serve", "0"]):
        assert main(["live", str(path), *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "device.model" in err[0] and "one-axis" in err[0], err
    assert not out.exists()


def _free_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def test_a_port_in_use_and_an_unanswering_device_are_one_line(tmp_path, capsys):
    path = tmp_path / "exp.toml"
    path.write_text(WALL)
    taken = _free_port()
    port = taken.getsockname()[1]
    try:
        assert main(["live", str(path), "--serve", str(port)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f":{port}" in err[0]
        out = tmp_path / "out"
        assert main(["live", str(path), "--set", "device.backend=\"udp\"", "--device", f"127.0.0.1:{port}",
                     "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"udp device 127.0.0.1:{port}" in err[0] and "no answer" in err[0]
        assert list(out.iterdir()) == []
    finally:
        taken.close()


@pytest.mark.slow
def test_an_unanswering_remote_side_is_one_line_and_nothing_moves(tmp_path, capsys):
    path = tmp_path / "exp.toml"
    path.write_text(WALL)
    taken = _free_port()
    port = taken.getsockname()[1]
    dev = _Recorder()
    try:
        with pytest.raises(LiveError, match=f"remote side 127.0.0.1:{port}: no answer"):
            run_live(_exp(tmp_path, WALL), remote=("127.0.0.1", port), device=dev, out=tmp_path / "out")
        assert dev.forces == [] and list((tmp_path / "out").iterdir()) == []
        assert main(["live", str(path), "--remote", f"127.0.0.1:{port}"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"127.0.0.1:{port}" in err[0]
    finally:
        taken.close()


# ------------------------------------------------------------------------------------------------ vendors


def _fake_dhd(opened: int = 0):
    """A fake of ``forcedimension_core.dhd`` with the calls of the package's documented example: ``open()`` (ID or
    -1), ``enableForce(enable, ID)``, ``getPosition(out, ID)`` / ``getLinearVelocity(out, ID)`` (fill ``out``; 0 or
    -1), ``setForce(f, ID)``, ``close(ID)``, ``errorGetLastStr()``; a handle at x = 0.01 m moving at 0.2 m/s."""
    calls: list[tuple] = []
    dhd = types.SimpleNamespace(calls=calls)
    dhd.open = lambda: (calls.append(("open",)), opened)[1]
    dhd.enableForce = lambda enable, ID=-1: (calls.append(("enableForce", enable, ID)), 0)[1]

    def fill(values):
        def get(out, ID=-1):
            out[:] = values
            calls.append(("get", ID))
            return 0
        return get

    dhd.getPosition, dhd.getLinearVelocity = fill([0.01, 0.0, 0.0]), fill([0.2, 0.0, 0.0])
    dhd.setForce = lambda f, ID=-1: (calls.append(("setForce", list(f), ID)), 0)[1]
    dhd.close = lambda ID=-1: (calls.append(("close", ID)), 0)[1]
    dhd.errorGetLastStr = lambda: "no device found"
    package = types.ModuleType("forcedimension_core")
    package.dhd = dhd  # type: ignore[attr-defined]
    return package, dhd


def test_forcedimension_adapter_on_a_fake_of_its_documented_calls(monkeypatch):
    package, dhd = _fake_dhd(opened=3)
    monkeypatch.setitem(sys.modules, "forcedimension_core", package)
    monkeypatch.setitem(sys.modules, "forcedimension_core.dhd", dhd)
    dev = devices.SafeDevice(devices.ForceDimension(1e-3), force_limit=2.0)
    assert dev.open().position == (0.01,)
    state = dev.tick((5.0,))
    assert (state.position, state.velocity) == ((0.01,), (0.2,))
    dev.close()
    sets = [c for c in dhd.calls if c[0] == "setForce"]
    assert sets[0] == ("setForce", [2.0, 0.0, 0.0], 3)  # clamped, on the device's first axis, to device 3
    assert sets[-1] == ("setForce", [0.0, 0.0, 0.0], 3) and dhd.calls[-1] == ("close", 3)
    assert ("enableForce", True, 3) in dhd.calls


def test_forcedimension_missing_device_or_package_is_one_line(monkeypatch, tmp_path, capsys):
    package, dhd = _fake_dhd(opened=-1)
    monkeypatch.setitem(sys.modules, "forcedimension_core", package)
    monkeypatch.setitem(sys.modules, "forcedimension_core.dhd", dhd)
    with pytest.raises(LiveError, match="no device found"):
        devices.ForceDimension(1e-3).open()
    monkeypatch.setitem(sys.modules, "forcedimension_core", None)  # not installed: import fails
    monkeypatch.delitem(sys.modules, "forcedimension_core.dhd")
    path = tmp_path / "exp.toml"
    path.write_text(WALL)
    assert main(["live", str(path), "--set", "device.backend=\"forcedimension\""]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "forcedimension-core" in err[0]


def test_haply_adapter_on_a_fake_of_its_documented_calls(monkeypatch):
    """A fake of ``HaplyHardwareAPI`` with the calls of Haply's Python samples: ``detect_inverse3s()``,
    ``SerialStream(port)``, ``Inverse3(stream)``, ``device_wakeup_dict()``, ``end_effector_force(forces) ->
    (position, velocity)``."""
    sent: list[list[float]] = []

    class Inverse3:
        def __init__(self, stream):
            assert stream == ("stream", "/dev/ttyACM0")

        def device_wakeup_dict(self):
            return {"device_id": 7}

        def end_effector_force(self, forces):
            sent.append(list(forces))
            return [0.03, -0.1, 0.2], [0.5, 0.0, 0.0]

    api = types.ModuleType("HaplyHardwareAPI")
    api.detect_inverse3s = lambda: ["/dev/ttyACM0"]  # type: ignore[attr-defined]
    api.SerialStream = lambda port: ("stream", port)  # type: ignore[attr-defined]
    api.Inverse3 = Inverse3  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "HaplyHardwareAPI", api)
    dev = devices.SafeDevice(devices.Haply(1e-3), force_limit=1.0)
    assert dev.open().position == (0.03,)
    assert dev.tick((-4.0,)).velocity == (0.5,)
    dev.close()
    assert sent[:2] == [[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]  # opened at zero force; clamped to 1 N
    assert len(sent) > 2 and all(f == [0.0, 0.0, 0.0] for f in sent[2:])  # closed at zero force
    api.detect_inverse3s = lambda: []  # type: ignore[attr-defined]
    with pytest.raises(LiveError, match="no Inverse3 found"):
        devices.Haply(1e-3).open()


# ------------------------------------------------------------------------------------------------ the viewer


def test_view_streams_every_tick_to_the_viewer_function(tmp_path, monkeypatch):
    """--view is wired: the loop hands its blocks to ``record.live_view``'s sender (here a stream without a
    viewer), every tick once."""
    from testbed.recording import record

    seen: list[np.ndarray] = []
    real = record.live_view

    def fake(name, control_dt, spawn=True):
        send = real(name, control_dt, spawn=False)

        def capture(block):
            seen.append(block["t"])
            send(block)
        return capture

    monkeypatch.setattr(record, "live_view", fake)
    port, _ = _serve_in_thread(lambda x, r, v: 0.0)
    exp = _exp(tmp_path, WALL)
    run_live(exp, duration=0.25, remote=("127.0.0.1", port), view=True)
    t = np.concatenate(seen)
    np.testing.assert_array_equal(np.rint(t / 1e-3), np.arange(251))


def test_wire_refuses_other_datagrams():
    assert wire.unpack(b"TBPR" + bytes(40)) is None
    assert wire.unpack(b"short") is None
    kind, seq, stamp, body = wire.unpack(wire.pack(wire.SAMPLE, 7, -5, b"xy"))
    assert (kind, seq, stamp, body) == (wire.SAMPLE, 7, -5, b"xy")


@pytest.mark.slow
def test_sigint_zeroes_the_force_and_keeps_what_was_run(tmp_path):
    """``testbed live`` in its own process, interrupted: exit 130, the run's files written and readable, the last
    force the device was given zero."""
    import json
    import os
    import signal
    import time

    path = tmp_path / "exp.toml"
    path.write_text(WALL.replace("record = false", "record = true"))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "live", str(path), "--duration", "30", "--out",
                             str(out)], stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    assert "live at" in proc.stderr.readline()
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(20) == 130
    summary = json.loads((out / "live_wall.json").read_text())["summary"]
    assert summary["live"]["stopped"] == "SIGINT" and 100 < summary["samples"] < 30_000
    from testbed.recording.record import load_recording

    _, trace = load_recording(out / "live_wall.rrd")
    assert len(trace["t"]) == summary["samples"] and trace["f_applied"][-1] == 0.0


def test_a_device_that_stops_answering_mid_run_stops_the_loop(tmp_path):
    """The docs' client answering its first state and 50 commands, then gone: the 51st tick gets no state within
    0.5 s, the loop stops with zero force (exit status 4) and keeps the 50 ticks it ran, the exact handle's."""
    proc = subprocess.Popen([sys.executable, str(ROOT / "testbed" / "live" / "udp_client.py"), "0", "1.0", "100.0",
                             "1.0", "0.001", "50"], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    port = int(proc.stdout.readline().split()[1])
    remote_port, _ = _serve_in_thread(lambda x, r, v: 0.0)
    exp = _exp(tmp_path, WALL.replace("x_wall = 0.0", "x_wall = 1.0").replace("encoder = 1e-5", "encoder = 0.0"),
               "device.backend=\"udp\"")
    result = run_live(exp, duration=0.3, remote=("127.0.0.1", remote_port), device_address=("127.0.0.1", port))
    proc.wait(5)
    assert result.status == loop.EXIT_DEVICE and result.summary["live"]["stopped"] == "device"
    t = result.trace["t"]
    assert len(t) == 50
    np.testing.assert_allclose(result.trace["x_device"], 0.01 * (t - 0.01 * (1 - np.exp(-100.0 * t))), atol=1e-14)


@pytest.mark.slow
def test_the_remote_process_killed_mid_run_is_survived(tmp_path):
    """``testbed live`` in its own process, its remote process killed (SIGKILL) mid-run: the device goes to zero
    force once the newest sample is older than stale_after, the run ends normally (exit 0) and its recording reads
    back; the forward leg's arrivals died with the remote process (no forward CSV)."""
    import json
    import os
    import signal
    import time

    path = tmp_path / "exp.toml"
    path.write_text(WALL.replace("record = false", "record = true") + "[live]\nstale_after = 0.05\n"
                    "max_misses = 1000000\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "live", str(path), "--duration", "0.6", "--out",
                             str(out)], stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.stderr is not None
    assert "live at" in proc.stderr.readline()
    time.sleep(0.2)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    assert len(children) == 1  # the remote process this test's command started
    os.kill(int(children[0]), signal.SIGKILL)
    assert proc.wait(20) == 0
    summary = json.loads((out / "live_wall.json").read_text())["summary"]
    assert summary["live"]["stale_ticks"] > 100 and not summary["live"]["remote_logs"]
    assert not (out / "live_wall_forward.csv").exists()
    from testbed.recording.record import load_recording

    _, trace = load_recording(out / "live_wall.rrd")
    assert len(trace["t"]) == 601 and np.all(trace["f_applied"][-100:] == 0.0)


def test_view_without_a_display_is_one_line_before_anything_moves(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = tmp_path / "exp.toml"
    path.write_text(WALL)
    assert main(["live", str(path), "--view", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--view: no display" in err[0]
    assert list((tmp_path / "out").iterdir()) == []
