"""The sweep engine: the same numbers for any job count and order, resumable after SIGKILL, a locked
output folder, failures that do not stop the others, replicates spawned from the seed and their spread, bad
input in one line. The references are independent: numpy's own SeedSequence.spawn, the sweep's points run
alone, an uninterrupted run, Student's t and hand-computed quantiles, the uniform distribution's moments."""

import json
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import testbed
from testbed.cli import main
from testbed.errors import ConfigError
from testbed.execution.plan import Plan, plan
from testbed.recording.record import load_trace
from testbed.store.lock import LOCK_NAME, folder_lock
from testbed.sweep import engine, spread

#: every random kind of today in one sweep: a uniform delay, a PRBS input, estimator noise (its seeds derived
#: from the top-level seed)
SEEDED = textwrap.dedent("""\
    name = "seeded"
    seed = 7
    [run]
    duration = 0.15
    [input]
    kind = "prbs"
    amplitude = 1.0
    hold = 0.01
    [delay]
    kind = "uniform"
    lo = 0.01
    hi = 0.03
    [estimator]
    kind = "timestamp"
    noise = 0.001
    [output]
    scene = false
    [sweep]
    "delay.hi" = [0.03, 0.04]
    "plant.k" = [1500.0, 2500.0]
    """)


def _write(tmp_path, text=SEEDED, name="seeded.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _same_trace(a, b) -> None:
    assert list(a) == list(b)
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key]), equal_nan=True), key


def _numbers(summary: dict) -> dict:
    """A summary without its wall-clock timings (the only part that depends on the machine and the moment)."""
    return {k: v for k, v in summary.items() if k != "timings"}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The seeded sweep run in one process, one point after another, into a folder."""
    folder = tmp_path_factory.mktemp("serial")
    exp = testbed.load_experiment(_write(folder))
    return exp, testbed.run(exp, folder / "out", jobs=1)


# ------------------------------------------------------------------------------- the same numbers


@pytest.mark.slow  # a pool of two workers started and stopped
def test_two_jobs_give_the_numbers_of_one_bit_for_bit(serial, tmp_path):
    exp, one = serial
    two = testbed.run(exp, tmp_path / "out", jobs=2)
    assert [r.name for r in two] == [r.name for r in one] == [p.name for p in exp.runs()]  # ordered by point
    for a, b in zip(one, two, strict=True):
        _same_trace(a.trace, b.trace)
        assert _numbers(a.summary) == _numbers(b.summary)
        _same_trace(a.trace, load_trace(b.recording))  # the file a worker wrote holds the same numbers
    assert (tmp_path / "out" / "seeded.csv").read_text() == (one[0].json_path.parent / "seeded.csv").read_text()



@pytest.mark.slow  # a pool of one worker started and stopped
def test_the_driver_runs_points_from_the_back_while_the_worker_takes_the_front(serial, tmp_path, monkeypatch):
    """jobs = 2 is one worker and the driver: every point runs once, the driver's are a block at the back (taken
    last first), and the numbers are the serial run's. The worker (a fresh process) does not see the patch."""
    from testbed.sweep import point

    exp, one = serial
    real, in_driver = point.execute, []

    def counted(index, run_plan, model, out_dir, **kwargs):
        in_driver.append(index)
        return real(index, run_plan, model, out_dir, **kwargs)

    monkeypatch.setattr(point, "execute", counted)
    seen: list[str] = []
    two = testbed.run(exp, tmp_path / "out", jobs=2, progress=lambda i, n, r: seen.append(r.name))
    n = len(one)
    assert 1 <= len(in_driver) <= n - 1  # the worker (pool) ran at least the first point
    assert in_driver == list(range(n - 1, n - 1 - len(in_driver), -1))  # from the back, one after another
    assert sorted(seen) == sorted(r.name for r in one)  # every point reported once
    for a, b in zip(one, two, strict=True):
        _same_trace(a.trace, b.trace)
        assert _numbers(a.summary) == _numbers(b.summary)


def test_a_point_draws_the_same_numbers_alone_and_in_any_order(serial, tmp_path):
    exp, one = serial
    planned = plan(exp)
    order = list(planned.runs)
    random.Random(3).shuffle(order)
    shuffled = {r.name: r for r in testbed.run(Plan(tuple(order), experiment=exp), jobs=1)}
    for r in one:
        _same_trace(r.trace, shuffled[r.name].trace)
    # the last point run alone, as a single experiment with the swept values pinned
    last = one[-1]
    values = [f"delay.hi={last.experiment.delay.hi!r}", f"plant.k={last.experiment.plant.k!r}"]
    (alone,) = testbed.run(testbed.load_experiment(one[0].json_path.parent.parent / "seeded.toml", values))
    _same_trace(last.trace, alone.trace)
    assert last.trace["tau"].std() > 0 and last.trace["f_operator"].std() > 0  # random draws, not constants


# ---------------------------------------------------------------------------------------- replicates


def test_replicates_spawn_their_seeds_from_the_experiments_seed(tmp_path):
    text = SEEDED.replace('"delay.hi" = [0.03, 0.04]\n"plant.k" = [1500.0, 2500.0]\n', "replicates = 5\n")
    five = testbed.load_experiment(_write(tmp_path, text)).runs()
    children = np.random.SeedSequence(7).spawn(5)  # numpy's own spawn, the independent reference
    assert [p.seed for p in five] == [int(c.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for c in children]
    three = testbed.load_experiment(_write(tmp_path, text.replace("= 5", "= 3"))).runs()
    assert [p.config for p in three] == [p.config for p in five[:3]]  # replicate i does not depend on the count
    assert [p.name for p in three] == [f"seeded__replicate={i}" for i in (1, 2, 3)]
    assert len({p.config["delay"]["seed"] for p in five}) == 5  # each replicate derives its own component seeds


def test_the_spread_of_a_measure_against_hand_computed_numbers():
    s = spread.spread([1.0, 2.0, 3.0, 4.0, 5.0])
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)  # t_{0.975, 4} (tables) * s / sqrt(n)
    assert s["n"] == 5 and s["mean"] == 3.0 and s["std"] == pytest.approx(math.sqrt(2.5), rel=1e-15)
    assert (s["mean_lo"], s["mean_hi"]) == pytest.approx((3 - half, 3 + half), rel=1e-12)
    assert (s["q025"], s["q975"]) == pytest.approx((1.1, 4.9), rel=1e-12)  # 1 + 0.025 * 4, 5 - 0.025 * 4
    assert spread.spread([2.0, None])["std"] is None  # one defined value: no spread


def test_monte_carlo_over_seeds_matches_the_uniform_delays_moments(tmp_path):
    """The mean delay of a run of n uniform draws in [lo, hi] has mean (lo + hi) / 2 and standard deviation
    (hi - lo) / sqrt(12 n): 12 replicates' spread must hold both (the bounds are the chi-square 99.9 % ones)."""
    text = SEEDED.replace('"delay.hi" = [0.03, 0.04]\n"plant.k" = [1500.0, 2500.0]\n', "replicates = 12\n")
    text = text.replace("duration = 0.15", "duration = 0.1").replace('[output]\nscene = false',
                                                                       '[output]\nrecord = false')
    exp = testbed.load_experiment(_write(tmp_path, text))
    results = testbed.run(exp, tmp_path / "mc", jobs=1)
    rows = list(csv_rows(tmp_path / "mc" / "seeded_spread.csv"))
    (row,) = [r for r in rows if r["measure"] == "delay_mean"]
    n = len(results[0].trace["t"])
    mean, sd = 0.02, 0.02 / math.sqrt(12 * n)
    assert int(row["replicates"]) == 12 and float(row["mean_lo"]) < mean < float(row["mean_hi"])
    ratio = float(row["std"]) ** 2 / sd ** 2  # (n - 1) s^2 / sigma^2 is chi-square with 11 degrees of freedom
    assert 1.83 / 11 < ratio < 31.26 / 11, ratio
    assert float(row["q025"]) < mean < float(row["q975"])


def csv_rows(path: Path):
    import csv

    with open(path) as fh:
        yield from csv.DictReader(fh)


# ------------------------------------------------------------------------------------------- resume


@pytest.mark.slow  # a pool of two workers started and stopped
def test_a_sweep_killed_mid_way_resumes_without_redoing_a_point(tmp_path, capsys):
    text = SEEDED.replace("duration = 0.15", "duration = 1.5").replace('"plant.k" = [1500.0, 2500.0]',
                                                                      '"plant.k" = [1500.0, 2000.0, 2500.0]')
    exp_path = _write(tmp_path, text)
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "run", str(exp_path), "--out", str(out), "--jobs", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while len(list(out.glob("*.json"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    time.sleep(1.0)  # the workers see their driver gone (a watchdog, every 0.2 s) and drop their points
    kept = sorted(p.name for p in out.glob("*.json"))
    assert 2 <= len(kept) < 6, kept
    for name in kept:  # every finished point is whole: its JSON parses, its recording is there
        assert json.loads((out / name).read_text())["summary"]["status"] == "completed"
        assert (out / name.replace(".json", ".rrd")).exists()
    mtimes = {name: (out / name).stat().st_mtime_ns for name in kept}
    time.sleep(0.2)  # the workers die with their driver: nothing is written after this
    assert sorted(p.name for p in out.glob("*.json")) == kept

    assert main(["run", str(exp_path), "--out", str(out), "--jobs", "1", "--resume"]) == 0
    err = capsys.readouterr().err
    assert f"{6 - len(kept)} run(s)" in err and f"{len(kept)} finished run(s) kept" in err
    assert {name: (out / name).stat().st_mtime_ns for name in kept} == mtimes  # not redone
    assert not list(out.glob(".*.tmp"))

    reference = testbed.run(testbed.load_experiment(exp_path), tmp_path / "whole", jobs=1)
    for r in reference:
        _same_trace(r.trace, load_trace(out / f"{r.name}.rrd"))
        assert _numbers(json.loads((out / f"{r.name}.json").read_text())["summary"]) == _numbers(r.summary)
    assert (out / "seeded.csv").read_text() == (tmp_path / "whole" / "seeded.csv").read_text()



def _descendants(pid: int) -> set[int]:
    """Every live process under ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(parent, []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _in_progress(folder: Path) -> dict[str, int]:
    """Point name -> the pid that writes its temporary recording (``.NAME.rrd.PID.tmp``)."""
    found = {}
    for tmp in folder.glob(".*.rrd.*.tmp"):
        name, _, pid, _ = tmp.name[1:].rsplit(".", 3)
        found[name] = int(pid)
    return found


@pytest.mark.slow  # a pool of one worker started and stopped
@pytest.mark.parametrize("to", ["the driver", "the process group"])
def test_sigterm_on_two_jobs_drops_both_points_in_progress_and_leaves_no_process(tmp_path, to):
    """The driver runs points too: a SIGTERM while it and the worker each run one (sent to the driver, or to the
    whole process group as `timeout` and batch schedulers do) drops both (no temporary file, no JSON), keeps every
    finished point whole, exits 143 without calling the stopped worker failed, and no worker outlives the command."""
    # points of about 1 s, so that the two seen running are still running when the signal comes
    text = SEEDED.replace("duration = 0.15", "duration = 100.0").replace('"plant.k" = [1500.0, 2500.0]',
                                                                        '"plant.k" = [1500.0, 2000.0, 2500.0]')
    out = tmp_path / "stopped"
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "run", str(_write(tmp_path, text)), "--out", str(out),
                             "--jobs", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline, seen, running = time.monotonic() + 120, set(), {}
    while len(set(running.values())) < 2 and time.monotonic() < deadline and proc.poll() is None:
        seen |= _descendants(proc.pid)  # the forkserver and its worker
        running = _in_progress(out)
        time.sleep(0.02)
    assert len(set(running.values())) == 2, "the driver and the worker did not both start a point"
    if to == "the driver":
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "terminated (SIGTERM)" in err and "Traceback" not in err
    assert "worker process" not in err and "failed" not in err
    assert not list(out.glob(".*.tmp"))
    # the points in progress were dropped (one may have been in its last milliseconds as the signal came: whole)
    dropped = [name for name in running if not (out / f"{name}.json").exists()]
    assert dropped and not [name for name in dropped if (out / f"{name}.rrd").exists()]
    for js in out.glob("*.json"):  # the points that finished before the stop are whole
        assert json.loads(js.read_text())["summary"]["status"] == "completed" and js.with_suffix(".rrd").exists()
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{pid}").exists() for pid in seen) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert seen and not [pid for pid in seen if Path(f"/proc/{pid}").exists()]


@pytest.mark.parametrize("jobs", [1, pytest.param(2, marks=pytest.mark.slow)])  # 2: a pool started and stopped
def test_a_stop_that_comes_as_a_point_writes_its_files_stops_the_sweep_after_it(tmp_path, monkeypatch, jobs):
    """A SIGTERM whose handler runs while the driver's point writes its recording (after the point's last block)
    is not lost: that point ends whole, and the sweep stops after it (the request does not linger either)."""
    from testbed.execution import runner
    from testbed.recording import record
    from testbed.sweep import point

    real_finish, real_execute, started = record.RecordingWriter.finish, point.execute, []

    def finish_under_a_signal(self, **kwargs):
        runner.request_stop()  # what the SIGTERM handler does, here between the last block and the files
        return real_finish(self, **kwargs)

    def counted(index, *args, **kwargs):
        started.append(index)
        return real_execute(index, *args, **kwargs)

    monkeypatch.setattr(record.RecordingWriter, "finish", finish_under_a_signal)  # in this process only
    monkeypatch.setattr(point, "execute", counted)
    exp = testbed.load_experiment(_write(tmp_path))
    out = tmp_path / "out"
    with pytest.raises(runner.Terminated):
        testbed.run(exp, out, jobs=jobs)
    assert len(started) == 1  # no point started here after the stop (it would stop at its first block)
    assert not runner.stop_requested()
    done = sorted(out.glob("*.json"))
    assert 1 <= len(done) < 4 and not list(out.glob(".*.tmp"))
    assert out / f"{exp.runs()[started[0]].name}.json" in done  # the point that took the stop ended whole
    for js in done:
        assert json.loads(js.read_text())["summary"]["status"] == "completed" and js.with_suffix(".rrd").exists()


@pytest.mark.slow  # pools of workers started and killed
@pytest.mark.parametrize("jobs", [2, 3])
def test_a_killed_worker_fails_its_points_and_the_others_run(tmp_path, jobs):
    """SIGKILL to a worker mid-point: the points its pool held (at most ``jobs``) fail in one line each ("a worker
    process died"), the killed one among them; a new pool (a new worker) and the driver run every other point
    whole, and the sweep ends (PointsFailed) instead of hanging."""
    import threading

    # points of about 0.3 s: points are left for a new pool after the driver's (the broken pool's reports wait
    # sweep.local.STOP_NOTICE_S for a stop first)
    text = SEEDED.replace("duration = 0.15", "duration = 30.0").replace(
        '"plant.k" = [1500.0, 2500.0]', '"plant.k" = [1500.0, 1750.0, 2000.0, 2250.0, 2500.0]')
    exp = testbed.load_experiment(_write(tmp_path, text))
    out = tmp_path / "out"
    killed: dict[str, int] = {}
    writers: set[int] = set()  # every process seen writing a point (the look is every 5 ms)
    ended = threading.Event()

    def kill_a_worker() -> None:
        while not ended.is_set():
            for name, pid in _in_progress(out).items():
                writers.add(pid)
                if not killed and pid != os.getpid():
                    os.kill(pid, signal.SIGKILL)
                    killed[name] = pid
            time.sleep(0.005)

    caught: list[BaseException] = []

    def sweep() -> None:
        try:
            testbed.run(exp, out, jobs=jobs)
        except BaseException as err:  # noqa: BLE001 - checked below
            caught.append(err)

    killer = threading.Thread(target=kill_a_worker, daemon=True)
    killer.start()
    runner_thread = threading.Thread(target=sweep, daemon=True)
    runner_thread.start()
    runner_thread.join(timeout=180)
    ended.set()
    assert not runner_thread.is_alive(), "the sweep hung after a worker died"
    killer.join(timeout=5)
    assert killed and len(caught) == 1 and isinstance(caught[0], engine.PointsFailed)
    failures, results = caught[0].failures, caught[0].results
    assert 1 <= len(failures) <= jobs and all("a worker process died" in why for _, _, why in failures)
    assert set(killed) <= {name for _, name, _ in failures}
    assert len(failures) + len(results) == 10  # every other point ran
    for r in results:
        assert r.summary["status"] == "completed" and r.recording.exists() and r.json_path.exists()
    assert writers - set(killed.values()) - {os.getpid()}, "no worker of a new pool ran a point"  # (it gets the
    # point the feeder submits as it starts the pool, which the driver cannot take)


def test_resume_on_another_configuration_is_refused_naming_the_key(serial, tmp_path, capsys):
    exp, one = serial
    folder = one[0].json_path.parent
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert main(["run", str(folder.parent / "seeded.toml"), "--out", str(folder), "--resume", "--set",
                 "plant.b=90.0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "--resume" in err and "plant.b = 100.0 there, 90.0 here" in err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing lost, nothing written
    # the same configuration: every point kept, none run again
    assert main(["run", str(folder.parent / "seeded.toml"), "--out", str(folder), "--resume"]) == 0
    assert "0 run(s)" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.suffix != ".csv"} == \
        {k: v for k, v in before.items() if not k.endswith(".csv")}


# --------------------------------------------------------------------------------------------- lock


def test_a_second_run_into_a_locked_folder_is_refused_with_the_holders_pid(tmp_path, capsys):
    out = tmp_path / "locked"
    exp_path = _write(tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom testbed.store.lock import folder_lock\n"
                               f"with folder_lock({str(out)!r}):\n    print('locked', flush=True)\n    time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main(["run", str(exp_path), "--out", str(out), "--set", "sweep.plant.k=[1500.0]"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(out) in err and f"pid {holder.pid}" in err
        assert [p.name for p in out.iterdir()] == [LOCK_NAME]  # nothing written
    finally:
        holder.kill()  # SIGKILL: the kernel releases the lock with the process
        holder.wait()
    assert main(["run", str(exp_path), "--out", str(out), "--set", "sweep.plant.k=[1500.0]", "--jobs", "1"]) == 0


def test_the_lock_is_exclusive_within_one_process_too(tmp_path):
    with folder_lock(tmp_path / "a"):
        with pytest.raises(ConfigError, match=f"pid {os.getpid()}"):
            with folder_lock(tmp_path / "a"):
                pass
    with folder_lock(tmp_path / "a"):  # released on exit
        pass


# --------------------------------------------------------------------------------------- failures


def test_a_failed_point_does_not_stop_the_others(tmp_path, monkeypatch, capsys):
    from testbed.sweep import point

    real = point.run_one

    def flaky(run_plan, out_dir=None, **kwargs):
        if "plant.k=1500" in run_plan.name and "delay.hi=0.03" in run_plan.name:
            raise RuntimeError("the device's driver crashed")
        return real(run_plan, out_dir, **kwargs)

    monkeypatch.setattr(point, "run_one", flaky)
    out = tmp_path / "out"
    assert main(["run", str(_write(tmp_path)), "--out", str(out), "--jobs", "1"]) == 1
    err = capsys.readouterr().err
    assert "1 of 4 run(s) failed" in err and "[1] seeded__delay.hi=0.03__plant.k=1500: RuntimeError: the device's " \
        "driver crashed" in err
    assert len(list(out.glob("*.json"))) == 3 and len((out / "seeded.csv").read_text().splitlines()) == 1 + 3
    with pytest.raises(engine.PointsFailed) as caught:
        testbed.run(testbed.load_experiment(_write(tmp_path)), tmp_path / "api", jobs=1)
    assert [f[0] for f in caught.value.failures] == [1] and len(caught.value.results) == 3


# ------------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize("jobs", ["0", "-2", "two"])
def test_a_job_count_that_is_not_positive_is_one_line(tmp_path, capsys, jobs):
    with pytest.raises(SystemExit) as caught:
        main(["run", str(_write(tmp_path)), "--out", str(tmp_path / "o"), "--jobs", jobs])
    assert caught.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--jobs" in err and not (tmp_path / "o").exists()


def test_bad_sweep_options_are_refused_naming_the_key(tmp_path):
    exp = testbed.load_experiment(_write(tmp_path))
    with pytest.raises(ConfigError, match="jobs = 0: expected a positive whole number"):
        testbed.run(exp, tmp_path / "o", jobs=0)
    for option, expected in (("jobs = 0", "sweep.jobs = 0"), ('backend = "cluster"', "sweep.backend = 'cluster'"),
                             ("replicates = 0", "sweep.replicates = 0")):
        with pytest.raises(ConfigError, match=expected):
            testbed.load_experiment(_write(tmp_path, SEEDED + option + "\n", "bad.toml"))
    with pytest.raises(ConfigError, match="delay.seed = 4: a fixed seed draws the same numbers in every replicate"):
        testbed.load_experiment(_write(tmp_path, SEEDED.replace("hi = 0.03\n", "hi = 0.03\nseed = 4\n")
                                       + "replicates = 2\n", "bad.toml"))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("where", ["--backend", "[sweep] backend"])
def test_the_ray_backend_without_ray_says_how_to_install_it(tmp_path, monkeypatch, capsys, where):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails, as where it is not installed
    if where == "--backend":
        args = [str(_write(tmp_path)), "--backend", "ray"]
    else:
        args = [str(_write(tmp_path, SEEDED + 'backend = "ray"\n'))]
    assert main(["run", *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'testbed[ray]'" in err and not (tmp_path / "o").exists()


def test_an_unreachable_ray_address_is_one_line_within_the_timeout(tmp_path, monkeypatch, capsys):
    import socket

    with socket.socket() as s:  # a local port that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    start = time.monotonic()
    assert main(["run", str(_write(tmp_path)), "--out", str(tmp_path / "o"), "--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert time.monotonic() - start < 15
    assert err.count("\n") == 1 and f"RAY_ADDRESS = '127.0.0.1:{port}'" in err and "cannot be reached" in err
    assert not list((tmp_path / "o").glob("*.json"))
