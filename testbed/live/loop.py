"""The device side of a live loop: the servo (``testbed.physics.servo.ServoLoop``, unchanged) over a backend at the
wall-clock servo rate (``testbed.live.pacer``), one datagram a tick to the remote side and its forces back, the
receiver rule of the simulated channel (the newest sample by the reading it was computed from wins, held between
arrivals), the safety layer (clamp, zero on stale data, the watchdog, signals), and what a run writes: the summary's
``live`` section, both legs' packet logs and the loop's round trips as trace CSVs, the recording.

"Live equals simulated given its network": ``replay_experiment`` is the same experiment with its delay the run's
``<run>_loop.csv`` (each force sample's round trip: sent at the tick of the reading it was computed from, arrived
when the device took it, clamped to the tick that applied it), a simulated run of which gives the live run's
trajectory with the simulated device (docs/live.md says why and how closely)."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError, LiveError
from testbed.live import wire
from testbed.live.devices import SafeDevice, open_backend
from testbed.live.pacer import SPIN, Pacer
from testbed.live.remote import Emulator, emulated_log, environment_law
from testbed.network.packets import PacketLog
from testbed.physics.servo import ServoConfig, ServoLoop

#: exit statuses of ``testbed live`` beside the CLI's own (0, 2, 130, 143): the watchdog stopped the loop; the
#: device stopped answering mid-run (the force zeroed, what was run written)
EXIT_WATCHDOG = 3
EXIT_DEVICE = 4
#: s the device waits for the remote side's answer to its hello (and for the remote process to say its port)
HELLO_TIMEOUT = 1.0
START_TIMEOUT = 30.0
#: ticks between two blocks streamed to the viewer (``--view``)
VIEW_EVERY = 100


@dataclass(frozen=True)
class LiveConfig:
    """``[live]``: stale_after (s), max_misses (consecutive missed deadlines), udp_port (0: a free one)."""

    stale_after: float = 0.1
    max_misses: int = 50
    udp_port: int = 0


def live_config(exp) -> LiveConfig:
    """The experiment's ``[live]`` table (checked at load; the defaults where absent)."""
    values = schema.check_table(schema.LIVE, dict(exp.config.get("live", {})), "live")
    return LiveConfig(float(values["stale_after"]), int(values["max_misses"]), int(values["udp_port"]))


@dataclass(frozen=True)
class LiveResult:
    """A live run: its name, summary (with the ``live`` section), trace (the sampled run's series), the files
    written (name -> path) and the exit status (0; ``EXIT_WATCHDOG``; ``EXIT_DEVICE``; 130 / 143 after SIGINT /
    SIGTERM)."""

    name: str
    summary: dict[str, Any]
    trace: dict[str, np.ndarray]
    files: dict[str, Path] = field(default_factory=dict)
    status: int = 0


class _Remote:
    """The remote side as the device sees it: the process started on this machine (None for ``--remote``) and
    the address it answers at."""

    def __init__(self, exp, address: tuple[str, int] | None, port: int) -> None:
        self.process: subprocess.Popen | None = None
        if address is not None:
            self.address = address
            return
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.process = subprocess.Popen([sys.executable, "-m", "testbed.live.remote", str(port)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        env=env, text=True)
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(json.dumps(exp.config))
        self.process.stdin.close()
        ready, _, _ = select.select([self.process.stdout], [], [], START_TIMEOUT)
        line = self.process.stdout.readline() if ready else ""
        if not line.startswith("port "):
            self.stop()
            why = (self.process.stderr.read() if self.process.stderr else "").strip().splitlines()
            raise LiveError(f"the remote process did not start: {why[-1] if why else 'no answer'}")
        self.address = ("127.0.0.1", int(line.split()[1]))

    def exit_code(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def stop(self, wait: float = 2.0) -> None:
        if self.process is None:
            return
        try:
            self.process.wait(wait)
        except subprocess.TimeoutExpired:
            self.process.kill()  # the process this object started, by its handle
            self.process.wait()


def _hello(sock: socket.socket, address, t0: int, period: float, duration: float) -> None:
    """Send the hello until the remote side answers (``HELLO_TIMEOUT``), or LiveError naming its address."""
    body = wire.HELLO_BODY.pack(t0, period, duration)
    end = time.monotonic() + HELLO_TIMEOUT
    while time.monotonic() < end:
        try:
            sock.sendto(wire.pack(wire.HELLO, 0, 0, body), address)
        except OSError as err:
            raise LiveError(f"remote side {address[0]}:{address[1]}: unreachable ({err.strerror or err})") from None
        ready, _, _ = select.select([sock], [], [], 0.1)
        if ready:
            try:
                msg = wire.unpack(sock.recv(2048))
            except OSError:
                continue
            if msg is not None and msg[0] == wire.HELLO_ACK:
                return
    raise LiveError(f"remote side {address[0]}:{address[1]}: no answer within {HELLO_TIMEOUT:g} s")


def _collect_logs(sock: socket.socket, address) -> dict[int, list[tuple[int, int]]] | None:
    """After the bye: the remote side's two logs, chunk by chunk (missing chunks asked again); None if it does not
    answer (it died: the forward leg's arrivals are unknown)."""
    chunks: dict[int, dict[int, bytes]] = {wire.ARRIVALS: {}, wire.SENDS: {}}
    totals: dict[int, int] = {}
    for attempt in range(6):
        try:
            sock.sendto(wire.pack(wire.BYE, attempt, 0), address)
            if attempt:
                for which in (wire.ARRIVALS, wire.SENDS):
                    for c in range(totals.get(which, 1)):
                        if c not in chunks[which]:
                            sock.sendto(wire.pack(wire.LOG_ASK, which << 24 | c, 0), address)
        except OSError:
            return None
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            ready, _, _ = select.select([sock], [], [], max(0.0, end - time.monotonic()))
            if not ready:
                break
            try:
                msg = wire.unpack(sock.recv(4096))
            except OSError:
                continue
            if msg is None or msg[0] != wire.LOG or len(msg[3]) < wire.LOG_BODY.size:
                continue
            which, c, n = wire.LOG_BODY.unpack_from(msg[3])
            totals[which] = n
            chunks[which][c] = msg[3][wire.LOG_BODY.size:]
        if totals and all(len(chunks[w]) == totals.get(w, -1) for w in (wire.ARRIVALS, wire.SENDS)):
            return {w: [wire.LOG_ENTRY.unpack_from(b, i) for c in sorted(chunks[w])
                        for b in (chunks[w][c],) for i in range(0, len(b), wire.LOG_ENTRY.size)]
                    for w in chunks}
    return None


def _csv(log: PacketLog, comment: str) -> str:
    """A leg's log as the trace CSV ``delay.kind = "trace"`` reads (``send_time,receive_time``, 9 decimals: ns)."""
    lines = [f"# {comment}", "send_time,receive_time"]
    for s, a in zip(log.send.tolist(), log.arrival.tolist(), strict=True):
        lines.append(f"{s:.9f},{a:.9f}" if a == a else f"{s:.9f},")
    return "\n".join(lines) + "\n"


def leg_log(send_ns: dict[int, int], arrivals: list[tuple[int, int]]) -> PacketLog:
    """One leg's packet log from the sender's send stamps (seq -> ns) and the receiver's arrivals (seq, ns), in
    sending order; a packet that never arrived is lost, a second arrival of one is its duplicate (netem's)."""
    by_seq: dict[int, list[int]] = {}
    for seq, t in arrivals:
        by_seq.setdefault(seq, []).append(t)
    send, arrival, duplicate, sequence = [], [], [], []
    for rank, seq in enumerate(sorted(send_ns)):
        times: list[int | None] = [*sorted(by_seq.get(seq, []))] or [None]
        for i, when in enumerate(times):
            send.append(send_ns[seq] / 1e9)
            arrival.append(math.nan if when is None else max(when, send_ns[seq]) / 1e9)
            duplicate.append(i > 0)
            sequence.append(rank)
    return PacketLog(np.array(send), np.array(arrival), np.array(duplicate, dtype=bool), np.array(sequence))


def loop_log(forces: list[tuple[int, int, int, int]], period_ns: int) -> PacketLog:
    """The loop's round trips, the trace a simulated run of the same experiment replays: one row per force sample
    the device received (seq, the reading's tick p, its stamp, arrival ns), sent at p T (the tick of the reading it
    was computed from: a trace packet carries the latest sample at or before its send time) and arrived when the
    device took it; a repeat of one sample (netem's duplicate) is its duplicate."""
    rows = sorted((p, arrival) for _, p, _, arrival in forces)
    send = np.array([p * period_ns / 1e9 for p, _ in rows])
    arrival = np.array([a / 1e9 for _, a in rows])
    dup = np.concatenate([[False], np.diff(send) == 0]) if len(rows) else np.zeros(0, dtype=bool)
    seq = np.cumsum(~dup) - 1 if len(rows) else np.zeros(0, dtype=np.int64)
    return PacketLog(send, np.maximum(arrival, send), dup, seq)


def replay_experiment(exp, loop_csv: str | Path):
    """The experiment with its delay the live run's round trips (``<run>_loop.csv``, trace time = run time) and its
    device sampled, for a simulated run that replays the live run's network."""
    from testbed.execution.experiment import from_config

    config = json.loads(json.dumps(exp.config))
    config["delay"] = {"kind": "trace", "file": str(Path(loop_csv).resolve()), "offset": 0.0}
    config["device"]["sampled"] = True
    for table in ("live", "sweep", "surrogate", "estimator"):  # none of them moves the device
        config.pop(table, None)
    return from_config(config, str(loop_csv))


def check_out(out: str | Path | None, name: str) -> Path | None:
    """The output folder, checked before anything moves: a folder (made if missing) that can be written."""
    if out is None:
        return None
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ConfigError("not a folder", key="--out", value=str(path))
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot be made ({err.strerror})", key="--out", value=str(path)) from None
    if not os.access(path, os.W_OK):
        raise ConfigError("cannot be written", key="--out", value=str(path))
    return path


def check_live(exp) -> None:
    """What the live loop does not run, refused in one line naming the key (nothing has moved)."""
    if exp.sweep:
        raise ConfigError("a sweep: the live loop runs one point (pin the swept keys with --set)", key="sweep")
    if exp.bilateral:
        raise ConfigError("the live loop runs the single-channel loop (spring or virtual wall)", key="remote.kind")
    if exp.device.model != "slider":  # its safety layer, wire format and remote side carry one axis
        raise ConfigError("the live loop runs the one-axis slider: its safety layer, wire format and remote side "
                          "are one-axis (three-axis devices run simulated: testbed run)", key="device.model",
                          value=exp.device.model)
    if exp.controller is not None:
        raise ConfigError("a local controller is not in the live loop yet", key="controller.kind")
    if exp.environment.kind == "wall":
        raise ConfigError("the live device is sampled: use kind = 'virtual_wall' (its k, damping, x_wall)",
                          key="environment.kind", value="wall")
    if getattr(exp.delay, "decided_by_run", False):
        raise ConfigError("a deadband decides its packets as the loop runs: not in the live loop yet",
                          key="delay.deadband")


def run_live(exp, *, duration: float | None = None, remote: tuple[str, int] | None = None,
             out: str | Path | None = None, view: bool = False, device_address: tuple[str, int] | None = None,
             device=None, spin: float = SPIN, install_signals: bool = True,
             started: Callable[[str], None] | None = None) -> LiveResult:
    """Run ``exp`` live for ``duration`` s (default its ``run.duration``): the device loop here at the wall-clock
    servo rate, the remote side at ``remote`` (host, port) or, by default, in a process started on this machine.

    device: a ``HapticDevice`` to drive instead of ``device.backend``'s (tests); device_address: the udp device's;
    out: the folder of ``<run>.json``, ``<run>.rrd`` (``output.record``), ``<run>_forward.csv``,
    ``<run>_backward.csv`` and ``<run>_loop.csv``; view: stream to the Rerun viewer. Bad input, a port in use, a
    remote side or device that does not answer: ConfigError / LiveError before anything moves."""
    check_live(exp)
    cfg = live_config(exp)
    T = exp.device.control_dt
    duration = exp.duration if duration is None else schema.number("--duration", duration, lo=T, hi=86_400.0,
                                                                    unit="s")
    n = max(1, round(duration / T))
    folder = check_out(out, exp.name)
    law = environment_law(exp.environment, exp.plant)  # refuses what the remote side cannot run, here and now
    del law
    servo = exp.device.servo(exp.environment) or ServoConfig(T)
    viewer = None
    if view:  # the viewer first: no display is one line before anything moves
        from testbed.recording import record as _record

        viewer = _record.live_view(exp.name, T)
    fh = exp.input.sample(np.arange(n + 1) * T, T) if exp.device.backend == "mujoco" or device is not None \
        else np.zeros(n + 1)
    backend = device if device is not None else open_backend(exp, servo, fh.tolist(), device_address=device_address)
    safe = SafeDevice(backend, servo.force_limit)
    try:
        safe.open()  # a device that does not answer: LiveError now, before the remote side starts
    except BaseException:
        backend.close()
        raise
    sock = socket.socket(socket.AF_INET6 if remote is not None and ":" in remote[0] else socket.AF_INET,
                         socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    side = None
    try:
        side = _Remote(exp, remote, cfg.udp_port)
        clock = time.monotonic_ns
        t0 = clock() + 100_000_000  # tick 0, after the hello and the device's opening
        _hello(sock, side.address, t0, T, n * T)
        sock.setblocking(False)
        return _loop(exp, safe, servo, sock, side, cfg, fh, n, t0, clock, folder, viewer, spin, install_signals,
                     started)
    finally:
        safe.close()
        sock.close()
        if side is not None:
            side.stop()


def _loop(exp, safe: SafeDevice, servo: ServoConfig, sock, side: _Remote, cfg: LiveConfig, fh: np.ndarray, n: int,
          t0: int, clock, folder: Path | None, viewer, spin: float, install_signals: bool,
          started) -> LiveResult:
    T = exp.device.control_dt
    T_ns = round(T * 1e9)
    peer = side.address
    forward = Emulator(sock, emulated_log(exp.delay, T, n * T, "forward"))
    sent: dict[int, int] = {}  # the samples' send stamps (ns since t0)
    forces: list[tuple[int, int, int, int]] = []  # (seq, the reading's tick, its stamp, arrival ns since t0)
    held = [-1, 0.0]  # the tick of the reading the held force was computed from, and the force (N)
    clamp = [0]  # the deadline of the tick being waited for (ns since t0): an arrival is the tick's at the latest
    tau = np.full(n + 1, np.nan)
    stale_ticks = [0]

    def drain() -> None:
        while True:
            try:
                data = sock.recv(2048)
            except (BlockingIOError, ConnectionRefusedError):
                return
            msg = wire.unpack(data)
            if msg is None or msg[0] != wire.FORCE or len(msg[3]) < wire.FORCE_BODY.size:
                continue
            force, p, stamp = wire.FORCE_BODY.unpack_from(msg[3])
            arrival = min(clock() - t0, clamp[0])
            forces.append((msg[1], p, stamp, arrival))
            if p > held[0]:  # newest wins, by the reading it was computed from
                held[0], held[1] = p, force

    def poll(timeout: float) -> None:
        due = forward.next_due()
        if due is not None:
            timeout = min(timeout, max(0.0, (due - clock()) * 1e-9))
        if timeout > 0:
            select.select([sock], [], [], timeout)
        forward.flush(clock())
        drain()

    def remote(k: int) -> float:
        x, v_est = float(loop.x[k]), float(loop.v_estimate[k])
        reading = float(loop.counts[k]) * servo.encoder if servo.encoder > 0 else x
        stamp = clock() - t0
        sent[k] = stamp
        forward.send(k, wire.pack(wire.SAMPLE, k, stamp, wire.SAMPLE_BODY.pack(x, reading, v_est)), peer, clock())
        p = held[0]
        age = (k - p) * T if p >= 0 else k * T
        if p >= 0:
            tau[k] = (k - p) * T
        safe.stale = age > cfg.stale_after * (1 + 1e-9) and not (p < 0 and k * T <= cfg.stale_after)
        if safe.stale:
            stale_ticks[0] += 1
        return float(held[1]) if p >= 0 else 0.0

    loop = ServoLoop(safe, servo, n, fh.tolist(), remote=remote)
    caught: list[int] = []

    def on_signal(signum, frame) -> None:
        safe.stop()  # zero force first
        caught.append(signum)

    previous = {}
    if install_signals and threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    pacer = Pacer(T, t0, spin=spin, clock=clock)
    work: list[int] = []  # ns from each tick's start to its force commanded: the loop's own cost
    stopped, last, sent_view = None, n, 0
    if started is not None:
        started(f"live at {1 / T:g} Hz for {n * T:g} s, remote side {peer[0]}:{peer[1]}")
    try:
        for k in range(n):
            clamp[0] = k * T_ns
            begun = pacer.wait(k, poll)
            drain()
            if caught:
                stopped, last = ("SIGTERM" if caught[-1] == signal.SIGTERM else "SIGINT"), k
                break
            try:
                loop.run(k, k + 1)
            except LiveError:
                safe.stop()
                stopped, last = "device", k
                break
            loop.f_applied[k] = safe.commanded
            work.append(clock() - begun)
            if pacer.misses >= cfg.max_misses:
                safe.stop()
                stopped, last = "watchdog", k + 1
                break
            if viewer is not None and k + 1 - sent_view >= VIEW_EVERY:
                viewer(_block(loop, fh, tau, T, sent_view, k + 1))
                sent_view = k + 1
        else:
            clamp[0] = n * T_ns
            pacer.wait(n, poll)
            drain()
            loop.last(n)
            loop.f_applied[n] = 0.0
    finally:
        safe.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    if stopped in ("SIGINT", "SIGTERM", "watchdog"):  # the tick it stopped at: its reading, and the zero force
        loop.last(last)
        loop.f_applied[last] = 0.0
    end = max(last - 1, 0) if stopped == "device" else last  # a device that failed mid-tick: its last good one
    logs = _collect_logs(sock, peer)
    trace = _block(loop, fh, tau, T, 0, end + 1)
    if viewer is not None and end + 1 > sent_view:
        viewer(_block(loop, fh, tau, T, sent_view, end + 1))
    lateness = pacer.lateness()
    received = {seq for seq, _, _, _ in forces}
    busy = np.asarray(work if work else [0], dtype=float) / 1e9
    live: dict[str, Any] = {**lateness.summary(), "stale_ticks": stale_ticks[0],
                            "work_p50_s": float(np.percentile(busy, 50)), "work_p99_s": float(np.percentile(busy, 99)),
                            "stale_after_s": cfg.stale_after, "max_misses": cfg.max_misses,
                            "longest_miss_run": lateness.longest_run, "backend": exp.device.backend,
                            "stopped": stopped, "remote": "process" if side.process is not None else
                            f"{peer[0]}:{peer[1]}", "samples_sent": len(sent), "forces_received": len(received),
                            "remote_logs": logs is not None,
                            "emulated": emulated_log(exp.delay, T, T, "forward") is not None}
    if logs is not None:
        live["forces_sent"] = len(logs[wire.SENDS])
    summary: dict[str, Any] = {"samples": int(len(trace["t"])), "simulated_time": float(trace["t"][-1]),
                               "peak_abs_x": float(np.max(np.abs(trace["x_device"]))),
                               "peak_abs_f_wall": float(np.max(np.abs(trace["f_wall"]))), "live": live}
    status = {None: 0, "device": EXIT_DEVICE, "watchdog": EXIT_WATCHDOG, "SIGINT": 130, "SIGTERM": 143}[stopped]
    files = _write(exp, folder, trace, summary, sent, forces, logs, T_ns) if folder is not None else {}
    return LiveResult(exp.name, summary, trace, files, status)


def _block(loop: ServoLoop, fh: np.ndarray, tau: np.ndarray, T: float, k0: int, k1: int) -> dict[str, np.ndarray]:
    """Ticks k0..k1-1 as trace series (the sampled run's: ``device._simulate_servo``'s keys)."""
    return {"t": np.arange(k0, k1) * T, "x_device": loop.x[k0:k1].copy(), "v_device": loop.v[k0:k1].copy(),
            "f_operator": np.asarray(fh[k0:k1], dtype=float), "f_wall": loop.f_env[k0:k1].copy(),
            "tau": tau[k0:k1].copy(), "encoder_count": loop.counts[k0:k1].copy(),
            "v_estimate": loop.v_estimate[k0:k1].copy(), "f_command": loop.f_command[k0:k1].copy(),
            "f_applied": loop.f_applied[k0:k1].copy()}


def _write(exp, folder: Path, trace, summary, sent, forces, logs, T_ns: int) -> dict[str, Path]:
    """The run's files, each written atomically: the packet logs, the summary, the recording."""
    from testbed.store.provenance import write_atomic

    files: dict[str, Path] = {}
    name = exp.name
    backward_send = ({seq: t for seq, t in logs[wire.SENDS]} if logs is not None
                     else {seq: stamp for seq, _, stamp, _ in forces})
    backward = leg_log(backward_send, [(seq, a) for seq, _, _, a in forces])
    files["backward"] = folder / f"{name}_backward.csv"
    write_atomic(files["backward"], _csv(backward, "the forces, remote side -> device; send by the remote side's "
                                         "clock, receive by the device's (run time, s)"))
    if logs is not None:
        forward = leg_log(sent, logs[wire.ARRIVALS])
        files["forward"] = folder / f"{name}_forward.csv"
        write_atomic(files["forward"], _csv(forward, "the readings, device -> remote side; send by the device's "
                                            "clock, receive by the remote side's (run time, s)"))
    files["loop"] = folder / f"{name}_loop.csv"
    write_atomic(files["loop"], _csv(loop_log(forces, T_ns), "the loop's round trips: each force sample sent at the "
                                     "tick of the reading it was computed from, received when the device applied it"))
    from testbed.execution.runner import summary_units

    summary["units"] = summary_units(summary)
    files["json"] = folder / f"{name}.json"
    write_atomic(files["json"], json.dumps({"name": name, "config": exp.config, "summary": summary}, indent=2,
                                           sort_keys=True, default=str) + "\n")
    if exp.output.record:
        from testbed.recording import record as _record
        from testbed.store.provenance import versions

        files["rrd"] = _record.write_recording(folder / f"{name}.rrd", trace, name=name, config=dict(exp.config),
                                               summary=summary, versions=versions(),
                                               control_dt=exp.device.control_dt)
    return files
