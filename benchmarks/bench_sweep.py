"""Sweep speed, side by side in one run: one job against two, the Ray backend against the process pool, and the
cost each adds per point.

    python benchmarks/bench_sweep.py [--cli-points 40] [--cli-duration 20] [--cli-only] [--points 16]
        [--seconds 1.0] [--short 60] [--repeats 2] [--no-ray]

0. The command, start-up included: ``python -m testbed run`` of ``--cli-points`` points of ``--cli-duration`` s
   (simulated) device runs with ``--jobs 1`` and with ``--jobs 2``, each timed from the command's start to its
   exit, interleaved (every ``--jobs 2`` run between two ``--jobs 1`` runs), best of ``--repeats`` and the median
   ratio of each ``--jobs 2`` run to the mean of the two ``--jobs 1`` runs around it; and the pool's start-up:
   when the first point started (its JSON's time less the point's own ``total_s``) after the command started,
   and after ``testbed.run`` was called in a process that has loaded the experiment (the first pool of that
   process). Targets: ``--jobs 2`` at least 1.7 x faster than ``--jobs 1`` (the median ratio); the first point
   started at most 1.5 s after the command started.

1. Parallel speed-up: ``--points`` points of about ``--seconds`` s of work each (the simulated duration is
   calibrated where the script runs first), run in one process (jobs = 1) and on the process pool with 2 jobs, the
   pool's start-up (the forkserver importing the testbed) counted once and also shown apart. Target: 2 jobs at
   least 1.7 x faster than 1 (on 2 free cores; the start-up is paid once per sweep, a 400-point map amortizes it).
2. Ray's local backend (2 CPUs, started before the timing) against the process pool on the same points, both
   warm. Target: at least 0.8 x the pool's throughput.
3. Per-point overhead: ``--short`` points of a single control step (no work): the extra worker time per point,
   (jobs x wall - serial wall) / points, of the pool and of Ray. Target: at most 20 % of a 1 s run (0.2 s).

The machine is shared: the load average is printed before and after; rerun when it is below the core count. With
Linux's autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``) a loaded machine shares the CPU
between sessions, not processes: the pool's workers (in this session) then share this session's part and 2 jobs
run no faster than 1, while Ray's workers (each in a session of its own) take more; the ratios mean what they say
only on a quiet machine, and the script says so when it is not.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import testbed  # noqa: E402

BASE = """name = "bench"
[run]
duration = {duration}
[input]
kind = "step"
time = 0.0
[delay]
kind = "constant"
value = {delay}
[output]
record = false
[sweep]
"plant.k" = [{ks}]
"""


def experiment(folder: Path, points: int, duration: float, delay: float = 0.03):
    ks = ", ".join(f"{1000.0 + i:.1f}" for i in range(points))
    path = folder / f"bench_{points}_{duration:g}.toml"
    path.write_text(BASE.format(duration=duration, ks=ks, delay=delay))
    return testbed.load_experiment(path)


def timed(exp, **kwargs) -> float:
    start = time.perf_counter()
    testbed.run(exp, **kwargs)
    return time.perf_counter() - start


def _cpu_of(pid: int) -> float:
    """utime + stime of a process from /proc (s), 0 when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _descendants(pid: int) -> list[int]:
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parts = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(parts[1]) == pid:
            child = int(stat.parent.name)
            children += [child, *_descendants(child)]
    return children


def cpu_timed(exp, **kwargs) -> tuple[float, float]:
    """(wall s, CPU s of this process and of every worker process it has, forkserver's included) of a run:
    the workers' CPU is sampled from /proc while they live (the load-independent part of the cost)."""
    import threading

    seen: dict[int, float] = {}
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            for pid in _descendants(os.getpid()):
                seen[pid] = max(seen.get(pid, 0.0), _cpu_of(pid))
            done.wait(0.05)

    before = {pid: _cpu_of(pid) for pid in _descendants(os.getpid())}
    watcher = threading.Thread(target=sample, daemon=True)
    start_cpu, start = time.process_time(), time.perf_counter()
    watcher.start()
    testbed.run(exp, **kwargs)
    wall, own = time.perf_counter() - start, time.process_time() - start_cpu
    done.set()
    watcher.join()
    return wall, own + sum(cpu - before.get(pid, 0.0) for pid, cpu in seen.items())


def calibrate(folder: Path, seconds: float) -> float:
    """The simulated duration whose run takes about ``seconds`` s here."""
    timed(experiment(folder, 1, 0.2), jobs=1)  # warm-up: imports, the first MuJoCo compile
    probe = 4.0
    per = timed(experiment(folder, 2, probe), jobs=1) / 2
    return max(0.05, round(probe * seconds / per, 2))


def _parent_of(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return 0


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def cli_timed(path: Path, out: Path, jobs: int, cpu_too: bool = False) -> dict[str, float]:
    """``python -m testbed run path --jobs N``: its wall s (``wall``), s from its start to its first point's start
    (``first``), and with ``cpu_too`` the CPU s (sampled from /proc while they live) of the command's own process
    (``driver``), of the forkserver (``server``, its imports) and of the workers (``workers``). The sampling is
    not free (a scan of /proc every 50 ms, about 5 % of a core): the walls of the ratio are timed without it."""
    import json
    import shutil
    import subprocess

    shutil.rmtree(out, ignore_errors=True)
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    start_wall, start = time.time(), time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "run", str(path), "--out", str(out), "--jobs",
                             str(jobs)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cpu: dict[int, float] = {}
    kind: dict[int, str] = {}
    while cpu_too and proc.poll() is None:
        for pid in [proc.pid, *_descendants(proc.pid)]:
            if pid not in kind:
                line = _cmdline(pid)
                parent = _parent_of(pid)
                kind[pid] = ("driver" if pid == proc.pid else "tracker" if "resource_tracker" in line
                             else "server" if parent == proc.pid else "workers")  # workers: the forkserver's
            cpu[pid] = max(cpu.get(pid, 0.0), _cpu_of(pid))
        time.sleep(0.05)
    proc.wait()
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"testbed run exited {proc.returncode}")
    first = min(js.stat().st_mtime - json.loads(js.read_text())["summary"]["timings"]["total_s"]
                for js in out.glob("*.json"))
    out_figures = {"wall": wall, "first": first - start_wall, "driver": 0.0, "server": 0.0, "workers": 0.0}
    for pid, seconds in cpu.items():
        if kind[pid] in out_figures:
            out_figures[kind[pid]] += seconds
    return out_figures


def first_start(exp, **kwargs) -> float:
    """s from the ``testbed.run`` call to its first point's start (the first finished point's end less its run)."""
    seen: list[float] = []

    def progress(i, n, result) -> None:
        if not seen:
            seen.append(time.perf_counter() - result.summary["timings"]["run_s"])

    start = time.perf_counter()
    testbed.run(exp, progress=progress, **kwargs)
    return seen[0] - start


def command(folder: Path, points: int, duration: float, repeats: int) -> None:
    """Section 0 (the module docstring): the command line, start-up included."""
    exp = experiment(folder, points, duration)
    path = folder / f"bench_{points}_{duration:g}.toml"
    print(f"{points} points of {duration:g} s simulated, `python -m testbed run` (start-up included)")
    first_api = first_start(exp, jobs=2)  # the first pool of this process: the forkserver starts here
    one: dict[str, float] = {}
    two: dict[str, float] = {}
    walls: dict[int, list[float]] = {1: [], 2: []}

    def once(best: dict[str, float], jobs: int) -> None:
        figures = cli_timed(path, folder / f"cli{jobs}", jobs)
        walls[jobs].append(figures["wall"])
        for key, value in figures.items():
            best[key] = min(best.get(key, math.inf), value)

    once(one, 1)
    for _ in range(repeats):  # interleaved: every --jobs 2 run between two --jobs 1 runs
        once(two, 2)
        once(one, 1)
    cpu: dict[int, dict[str, float]] = {1: {}, 2: {}}  # apart (cli_timed), the least of two interleaved pairs
    for _ in range(2):
        for jobs in (1, 2):
            for key, value in cli_timed(path, folder / f"cli{jobs}", jobs, cpu_too=True).items():
                cpu[jobs][key] = min(cpu[jobs].get(key, math.inf), value)
    # each --jobs 2 run against the mean of the --jobs 1 runs just before and after it: a shared machine's speed
    # drifts by tens of percent within a minute, and bracketing cancels the drift's first order
    paired = sorted((walls[1][i] + walls[1][i + 1]) / 2 / walls[2][i] for i in range(repeats))
    print(f"  --jobs 1: {one['wall']:.2f} s, --jobs 2: {two['wall']:.2f} s: speed-up {one['wall'] / two['wall']:.2f} x "
          f"(best of {repeats + 1} and {repeats}); each --jobs 2 run against the --jobs 1 runs around it: median "
          f"{statistics.median(paired):.2f} x, {paired[0]:.2f}-{paired[-1]:.2f} x (target >= 1.7 x)")
    print(f"  first point started {two['first']:.2f} s after the command started with --jobs 2 ({one['first']:.2f} s "
          f"with --jobs 1; target <= 1.5 s); {first_api:.2f} s after testbed.run() with a cold pool")
    # on 2 free cores: every CPU second of the command's process (imports, load, plan, its share of the points,
    # the table), of the forkserver (its imports) and of the worker, shared by two cores that never idle (a bound:
    # the last point may leave one core idle)
    one_cpu, two_cpu = cpu[1], cpu[2]
    free_two = (two_cpu["driver"] + two_cpu["server"] + two_cpu["workers"]) / 2
    print(f"  CPU s (less moved by the load; runs apart, the least of 2): --jobs 1 {one_cpu['driver']:.2f}; --jobs 2 "
          f"driver {two_cpu['driver']:.2f} (it runs points too), forkserver {two_cpu['server']:.2f}, worker "
          f"{two_cpu['workers']:.2f}: {100 * (2 * free_two / one_cpu['driver'] - 1):+.0f} % CPU, on 2 free cores "
          f"at most about {one_cpu['driver'] / free_two:.2f} x")


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--short", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--no-ray", action="store_true")
    parser.add_argument("--cli-points", type=int, default=40)
    parser.add_argument("--cli-duration", type=float, default=20.0, help="simulated s of each point")
    parser.add_argument("--cli-only", action="store_true", help="section 0 only")
    args = parser.parse_args()
    print(load())
    folder = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    command(folder, args.cli_points, args.cli_duration, args.repeats)
    if args.cli_only:
        print(load())
        return 0
    duration = calibrate(folder, args.seconds)
    exp = experiment(folder, args.points, duration)
    print(f"{args.points} points of {duration:g} s simulated (about {args.seconds:g} s of work each)")

    cold = timed(exp, jobs=2)  # the first pool of this process starts the forkserver
    serial, warm = math.inf, math.inf
    for _ in range(args.repeats):  # interleaved, best of the repeats: a shared machine's load comes and goes
        serial = min(serial, timed(exp, jobs=1))
        warm = min(warm, timed(exp, jobs=2))
    print(f"1 job: {serial:.2f} s; 2 jobs: {cold:.2f} s with the pool's start-up, {warm:.2f} s warm "
          f"(start-up about {cold - warm:.2f} s; best of {args.repeats})")
    print(f"  speed-up 2 jobs / 1 job: {serial / warm:.2f} x warm (target >= 1.7 x), {serial / cold:.2f} x with "
          "the start-up")
    _, cpu_serial = cpu_timed(exp, jobs=1)
    _, cpu_pool = cpu_timed(exp, jobs=2)
    print(f"  CPU per point (load-independent): 1 job {1e3 * cpu_serial / args.points:.0f} ms, 2 jobs "
          f"{1e3 * cpu_pool / args.points:.0f} ms (driver and workers): on 2 free cores 2 jobs would run "
          f"{2 * cpu_serial / cpu_pool:.2f} x faster than 1")

    short = experiment(folder, args.short, 0.001, delay=0.0005)  # a delay shorter than the run: no warning
    short_serial = timed(short, jobs=1)
    short_pool = timed(short, jobs=2)
    pool_overhead = (2 * short_pool - short_serial) / args.short
    print(f"{args.short} points of one control step: 1 job {short_serial:.2f} s, 2 jobs {short_pool:.2f} s: pool "
          f"overhead {1e3 * pool_overhead:.1f} ms per point ({100 * pool_overhead / args.seconds:.1f} % of a "
          f"{args.seconds:g} s run; target <= 20 %; the driver runs points too, most of points this short, so the "
          "figure may be below 0)")

    if not args.no_ray:
        import ray

        started = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        timed(short, backend="ray")  # the workers import the testbed once
        print(f"Ray: started and warmed in {time.perf_counter() - started:.2f} s")
        by_ray = timed(exp, backend="ray")
        print(f"Ray local (2 CPUs): {by_ray:.2f} s against the pool's {warm:.2f} s warm: throughput "
              f"{warm / by_ray:.2f} x the pool's (target >= 0.8 x)")
        _, cpu_ray = cpu_timed(exp, backend="ray")
        print(f"  CPU per point (load-independent): Ray {1e3 * cpu_ray / args.points:.0f} ms (driver, Ray's "
              f"processes, workers) against the pool's {1e3 * cpu_pool / args.points:.0f} ms: on free cores Ray's "
              f"throughput would be about {cpu_pool / cpu_ray:.2f} x the pool's")
        short_ray = timed(short, backend="ray")
        ray_overhead = (2 * short_ray - short_serial) / args.short
        print(f"  Ray overhead {1e3 * ray_overhead:.1f} ms per point ({100 * ray_overhead / args.seconds:.1f} % of "
              f"a {args.seconds:g} s run; target <= 20 %)")
        ray.shutdown()
    print(load())
    busy = os.getloadavg()[0] > (os.cpu_count() or 1)
    if busy and Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1":
        print("note: the machine is loaded and autogroup scheduling is on: the speed-up and the Ray ratio measure "
              "the scheduler's share per session, not the sweep (rerun on a quiet machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
