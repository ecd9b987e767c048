"""The network probe, on the loopback address only: NTP's arithmetic against hand-computed exchanges,
the offset line against synthetic clocks, the fates of packets through a middlebox that drops, duplicates and
reorders on purpose, full sessions against a real listener (same clock; an offset and drifting clock), the trace
CSV parsed back independently, the bad input of ``testbed probe`` (one line, exit 2, nothing written), and the
listener under hostile datagrams (no answer to a bad one, no reply longer than its request, still serving)."""

import csv
import io
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_cli import _one_line_error

from testbed.cli import main
from testbed.errors import ConfigError, ProbeError
from testbed.network import probe

ROOT = Path(__file__).resolve().parent.parent
LOOPBACK = "127.0.0.1"
MS = 1_000_000  # ns


def read_trace(text: str) -> tuple[list[str], list[tuple[float, float | None]]]:
    """The trace format read independently of the probe's code: ``#`` lines, the header, rows of
    send_time,delay (an empty delay: lost)."""
    lines = text.splitlines()
    comments = [line for line in lines if line.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(line for line in lines if not line.startswith("#")))))
    assert rows[0] == ["send_time", "delay"]
    return comments, [(float(s), float(d) if d else None) for s, d in rows[1:]]


@pytest.fixture
def listener():
    """A real listener on a free loopback port, serving in a thread until the test ends."""
    lst = probe.Listener(0, LOOPBACK)
    stop = threading.Event()
    thread = threading.Thread(target=lst.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    yield lst
    stop.set()
    thread.join(2)
    lst.close()


# --- NTP's arithmetic -------------------------------------------------------------------------------------------


def test_ntp_offset_is_wrong_by_half_the_asymmetry():
    # by hand: the listener's clock is 2.5 s ahead; 30 ms out, 10 ms back, 1 ms in the listener
    t1 = 100_000 * MS
    t2 = t1 + 30 * MS + 2500 * MS
    t3 = t2 + 1 * MS
    t4 = t3 - 2500 * MS + 10 * MS
    theta, delta = probe.ntp([t1], [t2], [t3], [t4])
    assert theta[0] == 2500 * MS + 10 * MS  # 2.5 s + (30 - 10) / 2 ms
    assert delta[0] == 40 * MS  # 30 + 10 ms: the listener's 1 ms is not in it
    # the forward delay through that offset: 30 ms - 10 ms = 20 ms, half the round trip
    assert (t2 - t1) - theta[0] == 20 * MS


def _synthetic(count, *, offset, drift, forward, back, hold=20_000, queue=None, t0=7_000_000 * MS, period=MS):
    """A session through an exactly known clock: the listener's clock reads s + offset + drift (s - t0) at sender
    time s (ns); packet k leaves at t0 + k period, takes forward[k] out and back[k] back (ns) and waits ``hold``
    ns (listener clock) in the listener."""
    s1 = t0 + np.arange(count, dtype=np.int64) * period
    arrive = s1 + forward
    t2 = np.rint(arrive + offset + drift * (arrive - t0)).astype(np.int64)
    t3 = t2 + hold
    leave = t0 + (t3 - t0 - offset) / (1.0 + drift)  # the sender time at which the listener's clock reads t3
    t4 = np.rint(leave + back).astype(np.int64)
    seq = np.arange(count)
    echoes = np.column_stack([seq, seq, t2, t3, t4])
    return probe.Session(peer="synthetic:1", t1=s1, start=int(t0), period=period, echoes=echoes,
                         entries=np.zeros((0, 4)), rate=1e9 / period, duration=count * period / 1e9)


def test_asymmetric_path_shifts_every_delay_by_half_the_asymmetry():
    rng = np.random.default_rng(3)
    n = 3000  # 3 s at 1 kHz
    forward = 3 * MS + rng.integers(0, 2 * MS, n)
    back = 1 * MS + rng.integers(0, 2 * MS, n)
    forward[[100, 1500, 2900]] = 3 * MS  # each leg's fastest: the base delays 3 / 1 ms
    back[[100, 1500, 2900]] = 1 * MS
    result = probe.analyse(_synthetic(n, offset=2_500 * MS, drift=0.0, forward=forward, back=back))
    assert abs(result.clock.offset - (2.5 + 0.001)) < 1e-9  # wrong by (3 - 1) / 2 ms, exactly
    assert abs(result.clock.drift) < 1e-12
    log = result.packets
    np.testing.assert_allclose(log.delay * 1e9, forward - 1 * MS, rtol=0, atol=1.0)  # low by 1 ms
    np.testing.assert_allclose(result.return_packets.delay * 1e9, back + 1 * MS, rtol=0, atol=1.0)
    np.testing.assert_allclose(result.rtt * 1e9, forward + back, rtol=0, atol=1.0)  # the round trip is exact
    assert result.clock.margin == pytest.approx(0.002, abs=1e-9)  # both legs' fastest taken as (3 + 1) / 2 ms


def test_a_drifting_clock_is_fitted_along_both_legs_fastest_packets():
    rng = np.random.default_rng(4)
    n = 5000
    forward = 2 * MS + rng.integers(0, 3 * MS, n)
    back = 2 * MS + rng.integers(0, 3 * MS, n)
    fastest = np.arange(5) * 1000 + rng.integers(0, 1000, 5)
    forward[fastest] = back[fastest] = 2 * MS  # both legs' fastest packets equally fast, along the session
    drift = 80e-6  # 80 ppm: 0.4 ms over the session
    result = probe.analyse(_synthetic(n, offset=-123_456_789, drift=drift, forward=forward, back=back))
    assert result.clock.drift == pytest.approx(drift, rel=1e-6)
    assert abs(result.clock.offset - (-0.123456789)) < 2e-9
    np.testing.assert_allclose(result.packets.delay * 1e9, forward, rtol=0, atol=2.0)
    np.testing.assert_allclose(result.return_packets.delay * 1e9, back, rtol=0, atol=2.0)
    # a constant offset instead misses the drift: the delays then wander by drift x duration / 2
    constant = probe.analyse(_synthetic(n, offset=-123_456_789, drift=drift, forward=forward, back=back),
                             drift=False)
    assert constant.clock.drift == 0.0 and not constant.clock.drift_fitted
    assert np.abs(constant.packets.delay * 1e9 - forward).max() > 0.1 * MS


# --- fates: a middlebox that drops, duplicates and reorders on purpose --------------------------------------------

#: where the wire format puts the kind and the sequence number (docs: magic 4 | version 1 | kind 1 | entries 1 |
#: pad 1 | session 4 | seq 4 ...)
KIND_AT, SEQ_AT = 5, 12


class Middlebox(threading.Thread):
    """A UDP relay between the sender and a real listener that acts on each leg by sequence number: drop,
    duplicate, or hold one packet back until the next has passed (a swap)."""

    def __init__(self, listener_port, *, forward, back):
        super().__init__(daemon=True)
        self.rules = {"forward": forward, "back": back}
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind((LOOPBACK, 0))
        self.port = self.front.getsockname()[1]
        self.rear = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rear.connect((LOOPBACK, listener_port))
        self.stop = threading.Event()

    def run(self):
        client, held = None, {"forward": None, "back": None}
        while not self.stop.is_set():
            ready, _, _ = select.select([self.front, self.rear], [], [], 0.05)
            for sock in ready:
                if sock is self.front:
                    data, client = self.front.recvfrom(65536)
                    leg, out = "forward", self.rear.send
                else:
                    data = self.rear.recv(65536)
                    leg, out = "back", lambda d: self.front.sendto(d, client)
                if data[KIND_AT] not in (1, 2):  # hellos pass untouched
                    out(data)
                    continue
                seq = struct.unpack_from("!I", data, SEQ_AT)[0]
                rule = self.rules[leg]
                if seq in rule.get("drop", ()):
                    continue
                if seq in rule.get("hold", ()):
                    held[leg] = data
                    continue
                out(data)
                if seq in rule.get("duplicate", ()):
                    out(data)
                if held[leg] is not None:
                    out(held[leg])
                    held[leg] = None

    def close(self):
        self.stop.set()
        self.join(2)
        self.front.close()
        self.rear.close()


def test_losses_duplicates_and_reordering_on_each_leg(listener, tmp_path):
    box = Middlebox(listener.port,
                    forward={"drop": {3}, "duplicate": {7}, "hold": {1}},
                    back={"drop": {5, 20, 21, 22, 23, 24, 25}, "duplicate": {8}, "hold": {10}})
    box.start()
    try:
        out = tmp_path / "trace.csv"
        result = probe.run(f"{LOOPBACK}:{box.port}", rate=1000, duration=0.04, timeout=1.0, out=out)
    finally:
        box.close()
    # by hand: 3 never reaches the listener; the echoes of 5 and of 20..25 are lost, and the echo of 26 carries the
    # stamps of the three arrivals before it (23, 24, 25), so 5 and 23..25 keep their forward delay while 20..22
    # are known to have arrived only by the gap in the listener's arrival count
    assert result.sent == 40
    assert (result.lost_forward, result.lost_return, result.lost_unknown) == (1, 7, 3)
    assert (result.duplicates_forward, result.duplicates_return) == (1, 1)
    assert (result.reordered_forward, result.reordered_return) == (1, 1)
    fwd = result.packets
    assert len(fwd) == 41 and fwd.sequence[fwd.duplicate].tolist() == [7]
    assert fwd.sequence[fwd.lost].tolist() == [3, 20, 21, 22]
    # 40 arrivals at the listener (3 never came, 7 came twice), 37 of them heard of (not 20..22), and 8's copy
    assert len(result.return_packets) == 37 + 1
    comments, rows = read_trace(out.read_text())
    assert len(rows) == 40
    assert [i for i, (_, d) in enumerate(rows) if d is None] == [3, 20, 21, 22]
    send = [s for s, _ in rows]
    assert all(b > a for a, b in zip(send, send[1:], strict=False))
    assert rows[0][0] == 0.0 and all(d >= 0 for _, d in rows if d is not None)
    assert any("lost: forward 1, return 7, leg unknown 3" in c for c in comments)


# --- full sessions on loopback ----------------------------------------------------------------------------------


def test_a_loopback_session_with_one_clock(listener, tmp_path):
    out = tmp_path / "loop.csv"
    result = probe.run((LOOPBACK, listener.port), rate=1000, duration=0.3, timeout=2.0, out=out, drift=False)
    assert result.sent == 300
    assert (result.lost_forward, result.lost_return, result.lost_unknown) == (0, 0, 0)
    assert (result.duplicates_forward, result.duplicates_return, result.reordered_forward) == (0, 0, 0)
    s = result.session
    # paced by absolute deadlines: no packet before its deadline start + k / rate
    assert np.all(s.t1 >= s.start + np.arange(300) * 1_000_000)
    # one clock at both ends: the true forward delay is t2 - t1, and the estimate is off by the offset, a constant
    # that the stamps bound by half the fastest round trip
    ex = result.exchanges
    true = (ex.t2 - ex.t1)[np.argsort(ex.seq)] / 1e9
    _, rows = read_trace(out.read_text())
    estimate = np.array([d for _, d in rows])
    error = estimate - true
    assert np.ptp(error) <= 2e-9  # the same for every packet (rounding to ns)
    assert abs(error[0]) <= result.clock.margin + 1e-9 and result.clock.margin <= result.clock.min_rtt / 2
    np.testing.assert_allclose([t for t, _ in rows], (np.sort(ex.t1) - ex.t1.min()) / 1e9, rtol=0, atol=1e-12)


def _allowed(ex, x_ends):
    """What the stamps alone allow, by linear programming over every line theta(x) = base + a + b x (listener
    minus sender, us; x in s since the first send; b in us/s, i.e. ppm) that leaves both one-way delays >= 0:
    theta(t1) <= t2 - t1 for every packet that arrived, theta(t4) >= t3 - t4 for every echo. Returns the least and
    the greatest theta (ns) at each of ``x_ends``, the least and greatest slope (s/s), and the largest room (ns) a
    line can leave the fastest packet of either leg."""
    from scipy.optimize import linprog

    t0, r = int(ex.t1.min()), ex.returned
    xf, xb = (ex.t1 - t0) / 1e9, (ex.t4[r] - t0) / 1e9
    upper, lower = (ex.t2 - ex.t1) / 1e3, (ex.t3[r] - ex.t4[r]) / 1e3
    base = float(np.median(upper))
    a_ub = np.vstack([np.column_stack([np.ones_like(xf), xf]), -np.column_stack([np.ones_like(xb), xb])])
    b_ub = np.concatenate([upper - base, base - lower])

    def least(c):
        res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 2, method="highs")
        assert res.status == 0, res.message
        return float(res.fun)

    thetas = [((base + least([1.0, x])) * 1e3, (base - least([-1.0, -x])) * 1e3) for x in x_ends]
    # the largest room m any line leaves the fastest packet of either leg: theta(t1) + m <= t2 - t1 and
    # theta(t4) - m >= t3 - t4, m maximized
    with_room = np.hstack([a_ub, np.ones((len(a_ub), 1))])
    room = linprog([0.0, 0.0, -1.0], A_ub=with_room, b_ub=b_ub, bounds=[(None, None)] * 3, method="highs")
    assert room.status == 0, room.message
    return thetas, (least([0.0, 1.0]) * 1e-6, -least([0.0, -1.0]) * 1e-6), -room.fun * 1e3


def test_an_offset_and_drifting_listener_clock_is_recovered():
    base = time.perf_counter_ns()
    offset, drift = 7_300_000_000, 5e-4  # 7.3 s ahead, 500 ppm fast (five times a quartz's tolerance)

    def skewed() -> int:
        t = time.perf_counter_ns()
        return t + offset + int(drift * (t - base))

    lst = probe.Listener(0, LOOPBACK, clock=skewed)
    stop = threading.Event()
    thread = threading.Thread(target=lst.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        result = probe.run((LOOPBACK, lst.port), rate=1000, duration=0.6, timeout=2.0)
    finally:
        stop.set()
        thread.join(2)
        lst.close()
    ex, fit = result.exchanges, result.clock
    t0, r = int(ex.t1.min()), ex.returned
    true_theta = lambda x: offset + drift * (t0 + np.asarray(x, float) * 1e9 - base)  # noqa: E731  ns, x in s
    true_forward = (base + (ex.t2 - offset - base) / (1 + drift)) - ex.t1  # the listener's stamp on the sender's clock
    true_return = ex.t4[r] - (base + (ex.t3[r] - offset - base) / (1 + drift))
    assert true_forward.min() >= -2 and true_return.min() >= -2  # the reference itself: no negative delay
    # How well the stamps pin the line depends on how fast the fastest exchanges were, which a loaded host decides;
    # the tolerances are the stamps' own: the set of every line they allow, by linear programming.
    ends = (0.0, float((ex.t4[r].max() - t0) / 1e9))
    thetas, (b_lo, b_hi), room = _allowed(ex, ends)
    assert b_lo - 1e-9 <= drift <= b_hi + 1e-9 and b_lo - 1e-9 <= fit.drift <= b_hi + 1e-9
    assert b_lo > 0 and fit.drift_fitted  # the stamps do see the listener run fast (or the checks below could not fail)
    # the fitted line is the one farthest inside: its margin is the largest room, and it leaves that room to the
    # fastest packet of each leg (the delays it reports: both legs' least equal, the offset centred)
    assert abs(fit.margin * 1e9 - room) <= 1.0
    forward = result.packets.delay[~result.packets.duplicate & ~result.packets.lost] * 1e9
    back = result.return_packets.delay[~result.return_packets.duplicate & ~result.return_packets.lost] * 1e9
    assert abs(forward.min() - room) <= 2.0 + drift * room and abs(back.min() - room) <= 2.0 + drift * room
    # the one-way delays: off by the fitted line's error, which is linear in time and, like the true line, inside
    # the allowed band, so at most the band's reach from the true line at the session's two ends
    reach = max(max(hi - true_theta(x), true_theta(x) - lo) for x, (lo, hi) in zip(ends, thetas, strict=True))
    estimate = result.packets.delay[~result.packets.duplicate][ex.seq] * 1e9
    assert np.abs(estimate - true_forward).max() <= reach + 2
    # the fitted line leaves the fastest packets at least the room the true line leaves them (it maximizes it)
    assert fit.margin * 1e9 >= min(true_forward.min(), true_return.min()) - 2


# --- the command and its bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize("argv, named", [
    (["localhost"], "HOST:PORT = 'localhost'"),
    (["localhost:99999"], "'localhost:99999'"),
    (["localhost:http"], "'localhost:http'"),
    ([":9000"], "':9000'"),
    (["::1:9000"], "'::1:9000'"),
    (["no.such.host.invalid:9000"], "no.such.host.invalid: does not resolve"),
    (["127.0.0.1:9", "--rate", "0"], "rate = 0.0: must be in (0, 10000]"),
    (["127.0.0.1:9", "--rate", "1e6"], "rate = 1000000.0"),
    (["127.0.0.1:9", "--duration", "0"], "duration = 0.0"),
    (["127.0.0.1:9", "--duration", "-1"], "duration = -1.0"),
    (["127.0.0.1:9", "--duration", "1e5"], "duration = 100000.0"),
    (["127.0.0.1:9", "--rate", "10000", "--duration", "3600"], "36000000 packets (rate x duration)"),
    (["127.0.0.1:9", "--size", "64"], "size = 64: must be an integer in [116, 1472]"),
    (["127.0.0.1:9", "--timeout", "0"], "timeout = 0.0"),
    (["127.0.0.1:9", "--rate", "fast"], "'fast' is not a number"),
    (["127.0.0.1:9", "--listen", "9000"], "either HOST:PORT"),
    ([], "either HOST:PORT"),
    (["127.0.0.1:9", "--host", "127.0.0.1"], "--host is the listener's"),
    (["--listen", "70000"], "port = 70000"),
    (["--listen", "0", "--out", "trace.csv"], "--out is the sender's"),
    (["--listen", "9000", "--host", "no.such.host.invalid"], "does not resolve"),
])
def test_bad_input_is_one_line_and_writes_nothing(capsys, tmp_path, argv, named):
    out = [] if "--listen" in argv else ["--out", str(tmp_path / "trace.csv")]
    try:
        line = _one_line_error(capsys, ["probe", *argv, *out])
    except SystemExit as exit_:  # argparse's own errors (a non-number) exit 2 with one line too
        assert exit_.code == 2
        line = capsys.readouterr().err.strip()
        assert "\n" not in line
    assert named in line
    assert not any(tmp_path.iterdir())


def test_port_in_use_names_the_port(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((LOOPBACK, 0))
        port = taken.getsockname()[1]
        line = _one_line_error(capsys, ["probe", "--listen", str(port), "--host", LOOPBACK])
    assert f"UDP port {port} on {LOOPBACK} is in use" in line


def test_no_answer_names_the_peer_and_the_timeout(capsys, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # bound, never answers
        silent.bind((LOOPBACK, 0))
        port = silent.getsockname()[1]
        out = tmp_path / "trace.csv"
        line = _one_line_error(capsys, ["probe", f"{LOOPBACK}:{port}", "--timeout", "0.2", "--out", str(out)])
    assert f"no answer from {LOOPBACK}:{port} within 0.2 s" in line
    assert not any(tmp_path.iterdir())
    with pytest.raises(ProbeError, match="nothing listens"):  # closed: the port-unreachable error is named
        probe.run(f"{LOOPBACK}:{port}", timeout=0.2)


def test_an_existing_out_is_kept_unless_overwrite(capsys, tmp_path, listener):
    out = tmp_path / "trace.csv"
    out.write_text("mine\n")
    line = _one_line_error(capsys, ["probe", f"{LOOPBACK}:{listener.port}", "--out", str(out)])
    assert "exists; pass --overwrite" in line and out.read_text() == "mine\n"
    with pytest.raises(ConfigError, match="is a directory"):
        probe.run((LOOPBACK, listener.port), out=tmp_path)
    assert main(["probe", f"{LOOPBACK}:{listener.port}", "--duration", "0.05", "--out", str(out),
                 "--overwrite", "--direction", "return"]) == 0
    comments, rows = read_trace(out.read_text())
    assert len(rows) == 50 and any(c.startswith("# direction: return") for c in comments)


def test_sigterm_drops_the_session_and_the_listener_stops_cleanly(tmp_path):
    """Both ends as the command, in subprocesses: the listener reports its port, the sender is terminated
    mid-session (exit 143, no file, no temporary file), the listener stops on SIGINT with its summary (exit 0)."""
    cmd = [sys.executable, "-m", "testbed", "probe"]
    lst = subprocess.Popen([*cmd, "--listen", "0", "--host", LOOPBACK], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        first = lst.stderr.readline()
        port = int(first.split(":")[-1].split()[0])
        sender = subprocess.Popen([*cmd, f"{LOOPBACK}:{port}", "--duration", "30", "--out", str(tmp_path / "t.csv")],
                                  stderr=subprocess.PIPE, text=True, cwd=ROOT)
        assert "answers; probing" in sender.stderr.readline()  # its signal handlers are in place
        time.sleep(0.3)
        sender.send_signal(signal.SIGTERM)
        _, err = sender.communicate(timeout=10)
        assert sender.returncode == 143, err
        assert "interrupted (SIGTERM)" in err and "nothing written" in err
        assert not any(tmp_path.iterdir())
        lst.send_signal(signal.SIGINT)
        _, err = lst.communicate(timeout=10)
        assert lst.returncode == 0
        assert "echoed" in err and "1 session" in err
    finally:
        for p in (lst,):
            if p.poll() is None:
                p.kill()


def test_a_trace_has_one_row_per_packet_sent():
    from testbed.network.packets import PacketLog

    log = PacketLog(send=[0.0, 0.001, 0.001, 0.002], arrival=[0.0205, 0.0213, 0.0301, np.nan],
                    duplicate=[False, False, True, False], sequence=[0, 1, 1, 2])
    text = probe.trace_csv(log, ["made by hand"])
    assert text == ("# made by hand\nsend_time,delay\n0.000000000,0.020500000\n0.001000000,0.020300000\n"
                    "0.002000000,\n")


def test_a_queue_filling_through_the_session_is_not_taken_for_drift():
    # one clock, the forward queue grows by 2 ms per s from the first packet on (a rate above the path's): every
    # slope from 0 to 2000 ppm keeps both legs' fastest packets equally far from the line, so the stamps cannot
    # tell that ramp from drift; the search reaches its edge and the offset stays a constant
    n = 2000
    ramp = (np.arange(n) * 2_000).astype(np.int64)  # ns: 2 us more per 1-ms packet
    result = probe.analyse(_synthetic(n, offset=0, drift=0.0, forward=1 * MS + ramp, back=np.full(n, 1 * MS)))
    assert not result.clock.drift_fitted and result.clock.drift == 0.0 and "queue filling" in result.clock.note
    np.testing.assert_allclose(result.packets.delay * 1e9, 1 * MS + ramp, rtol=0, atol=1.0)
    assert any("queue filling" in c for c in result.comments())


def test_the_shipped_loopback_trace_is_a_trace():
    from testbed.store.provenance import package_file

    path = package_file("testbed.experiments", "experiments", "traces/loopback_probe.csv")
    assert path is not None
    comments, rows = read_trace(path.read_text())
    assert any("127.0.0.1" in c for c in comments) and any(c.startswith("# bias:") for c in comments)
    send = np.array([s for s, _ in rows])
    delay = np.array([np.nan if d is None else d for _, d in rows])
    assert len(rows) == 10_000 and send[0] == 0.0 and np.all(np.diff(send) > 0)
    assert np.all(delay[np.isfinite(delay)] >= 0)
    assert np.median(np.diff(send)) == pytest.approx(1e-3, rel=0.01)  # 1000 packets/s


# --- the listener under hostile datagrams ----------------------------------------------------------------------
# The wire format written here from docs/probe.md ("What is on the wire"), not from the probe's structs:
# magic 4s | version B | kind B | entries B | pad x | session I | seq I | n I | t1 q | t2 q | t3 q, then the cookie
# (u64) where the first entry goes. Every test sends a bounded number of datagrams on loopback, then a proper probe
# of its own session (the sentinel): the listener answers in order, so once the sentinel's echo is back, every
# answer to what came before it is back too (no waiting for silence).

WIRE_HEAD = struct.Struct("!4sBBBxIIIqqq")
WIRE_COOKIE = struct.Struct("!Q")
HELLO_KIND, PROBE_KIND, ECHO_KIND, HELLO_ECHO_KIND = 3, 1, 2, 4
SMALLEST = 44 + 3 * 24  # the header and its three entries: docs/probe.md's 116 bytes
LARGEST = 1472  # a 1500-byte Ethernet MTU less the IPv4 and UDP headers


def wire(kind, session, seq=0, *, size=SMALLEST, cookie=0, magic=b"TBPR", version=2):
    data = bytearray(size)
    WIRE_HEAD.pack_into(data, 0, magic, version, kind, 0, session, seq, 0, 123456789, 0, 0)
    if size >= WIRE_HEAD.size + WIRE_COOKIE.size:
        WIRE_COOKIE.pack_into(data, WIRE_HEAD.size, cookie)
    return bytes(data)


class Client:
    """A socket on loopback with a proper session of its own on the listener (its hello answered)."""

    def __init__(self, port, session):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(2.0)  # bounded: a test never hangs on a lost answer
        self.to, self.session, self.seq = (LOOPBACK, port), session, 0
        self.sock.sendto(wire(HELLO_KIND, session), self.to)
        answer = self.sock.recv(65536)
        kind, session_back = answer[5], struct.unpack_from("!I", answer, 8)[0]
        assert (kind, session_back, len(answer)) == (HELLO_ECHO_KIND, session, SMALLEST)
        self.cookie = WIRE_COOKIE.unpack_from(answer, WIRE_HEAD.size)[0]

    def send(self, data):
        self.sock.sendto(data, self.to)

    def answers_until_sentinel(self, size=SMALLEST):
        """Send a proper probe of this session; every datagram received before its echo, and the echo."""
        self.seq += 1
        self.send(wire(PROBE_KIND, self.session, self.seq, size=size, cookie=self.cookie))
        before = []
        while True:
            data = self.sock.recv(65536)
            if data[5] == ECHO_KIND and struct.unpack_from("!II", data, 8) == (self.session, self.seq):
                return before, data
            before.append(data)

    def close(self):
        self.sock.close()


@pytest.fixture
def served():
    """A listener on a free loopback port serving in a thread; ``served.stats()`` stops it and returns its
    counts."""
    lst = probe.Listener(0, LOOPBACK)
    stop, out = threading.Event(), {}
    thread = threading.Thread(target=lambda: out.update(stats=lst.serve(stop=stop)), daemon=True)
    thread.start()

    def stats():
        stop.set()
        thread.join(5)
        return out["stats"]

    lst.stats = stats
    clients = []
    lst.client = lambda session: clients.append(Client(lst.port, session)) or clients[-1]
    yield lst
    stop.set()
    thread.join(5)
    for c in clients:
        c.close()
    lst.close()


def _no_answer_to(served, datagrams, *, session=0x5E55):
    """Send ``datagrams`` from a client, then its sentinel: nothing but the sentinel's echo comes back, and the
    listener counts every datagram as ignored."""
    client = served.client(session)
    for data in datagrams:
        client.send(data)
    before, echo = client.answers_until_sentinel()
    assert before == [], [b[:12] for b in before]
    assert len(echo) == SMALLEST  # the sentinel's echo, no longer than its request
    assert served.stats().ignored == len(datagrams)


def test_random_bytes_get_no_answer(served):
    rng = np.random.default_rng(16)
    datagrams = [rng.bytes(int(n)) for n in rng.integers(1, 2000, 300)]
    datagrams += [b"TBPR" + rng.bytes(int(n)) for n in rng.integers(0, 300, 100)]  # the right magic, then noise
    assert not any(d[:6] in (b"TBPR\x02\x01", b"TBPR\x02\x03") for d in datagrams)  # none a real kind by chance
    _no_answer_to(served, datagrams)


def test_truncated_and_oversized_datagrams_get_no_answer(served):
    hello = wire(HELLO_KIND, 7)
    datagrams = [b""] + [hello[:n] for n in range(1, SMALLEST)]  # every truncation of a proper hello
    datagrams += [wire(HELLO_KIND, 7, size=n) for n in (LARGEST + 1, 4096, 65507)]
    _no_answer_to(served, datagrams)


def test_another_magic_version_or_kind_gets_no_answer(served):
    datagrams = [wire(HELLO_KIND, 7, magic=b"TBPX"), wire(HELLO_KIND, 7, magic=b"\0\0\0\0")]
    datagrams += [wire(HELLO_KIND, 7, version=v) for v in (0, 1, 3, 255)]
    # an echo or a hello's answer sent to a listener is never answered: two listeners cannot be set to loop
    datagrams += [wire(kind, 7) for kind in (0, ECHO_KIND, HELLO_ECHO_KIND, 5, 255)]
    _no_answer_to(served, datagrams)


def test_a_forged_or_replayed_session_gets_no_answer(served):
    owner = served.client(0xA11CE)  # a proper session, whose probes an attacker replays from another address
    good = wire(PROBE_KIND, owner.session, 1, cookie=owner.cookie)
    datagrams = [wire(PROBE_KIND, 0xF00D, 1, cookie=0)]  # a probe without a hello
    datagrams += [wire(PROBE_KIND, 0xF00D, 1, cookie=c) for c in (1, 2**63, 2**64 - 1)]  # guessed cookies
    datagrams += [wire(PROBE_KIND, 0xF00D, 1, cookie=owner.cookie)]  # another session's cookie
    datagrams += [good] * 3  # the owner's probe, replayed from the attacker's address
    attacker = served.client(0xBAD)
    for data in datagrams:
        attacker.send(data)
    before, _ = attacker.answers_until_sentinel()
    assert before == []
    wrong = wire(PROBE_KIND, owner.session, 2, cookie=owner.cookie ^ 1)  # the owner's session, a wrong cookie
    owner.send(wrong)
    before, _ = owner.answers_until_sentinel()
    assert before == []
    assert served.stats().ignored == len(datagrams) + 1


def test_a_proper_hello_and_probe_get_a_reply_no_longer_than_the_request(served):
    client = served.client(0xC0FFEE)
    for size in (SMALLEST, 128, 500, LARGEST):
        client.send(wire(HELLO_KIND, client.session, size=size))
        answer = client.sock.recv(65536)
        assert answer[5] == HELLO_ECHO_KIND and len(answer) == size
        assert WIRE_COOKIE.unpack_from(answer, WIRE_HEAD.size)[0] == client.cookie  # the same session's cookie
        before, echo = client.answers_until_sentinel(size)
        assert before == [] and len(echo) == size


def test_a_flood_is_bounded_and_the_listener_keeps_serving(served):
    """A flood of garbage, of forged probes and of hellos from one address: no answer to the first two, at most
    the hello budget (its burst, and its rate over the flood's time) to the last; then a whole session runs."""
    client = served.client(0xF100D)
    start = time.monotonic()
    garbage = [b"\xff" * 200] * 3000 + [wire(PROBE_KIND, 0xF00D, k, cookie=k) for k in range(3000)]
    hellos = [wire(HELLO_KIND, 0xF00D, k) for k in range(3000)]
    for data in garbage + hellos:
        client.send(data)
    before, _ = client.answers_until_sentinel()
    elapsed = time.monotonic() - start
    answered = [d for d in before if d[5] == HELLO_ECHO_KIND]
    assert len(answered) == len(before)  # nothing but answers to hellos
    bound = probe.Listener.HELLO_BURST + probe.Listener.HELLO_RATE * elapsed
    assert 1 <= len(answered) <= bound, (len(answered), bound)
    assert all(len(d) == SMALLEST for d in answered)
    session = probe.record((LOOPBACK, served.port), rate=500, duration=0.1, timeout=2.0)
    assert len(session.t1) == 50 and len({int(seq) for seq in session.echoes[:, 0]}) == 50
    stats = served.stats()
    assert stats.ignored >= len(garbage) + len(hellos) - len(answered)
    assert stats.echoed >= 1 + 50


def test_the_listener_binds_the_loopback_unless_told():
    import inspect

    assert inspect.signature(probe.Listener).parameters["host"].default == LOOPBACK
    assert inspect.signature(probe.listen).parameters["host"].default == LOOPBACK
    with probe.Listener(0) as lst:
        assert lst._sock.getsockname()[0] == LOOPBACK
    text = subprocess.run([sys.executable, "-m", "testbed", "probe", "--help"], capture_output=True, text=True,
                          cwd=ROOT, check=True).stdout
    assert "default 127.0.0.1" in " ".join(text.split()) and "0.0.0.0 every IPv4 interface" in " ".join(text.split())
