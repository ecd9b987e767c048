"""The local backend: the points of a sweep on a pool of worker processes on the host that runs the sweep, and in
the driver: ``jobs`` points at once are ``jobs - 1`` workers and the driver itself. The driver is warm (its imports
done, the models in memory), so its first point starts at once while the worker is forked, one worker fewer has to
start, and on N cores the driver does not sit idle beside N workers; it takes its points from the back while the
pool takes them from the front (``_Share``), so neither waits for the other, and near the end no point waits in the
pool's queue while the driver could run it.

Workers are forked from a ``forkserver`` (a fresh interpreter started once per driver process, which imports MuJoCo,
Rerun and the testbed once: no lock, thread or recording state is copied from the driver, and a second sweep of the
same process starts its workers at once). The forkserver is started early (``start_workers``: by the command line
before it loads the experiment, by the engine as soon as it knows the pool is used), so that its imports overlap the
driver's own work instead of delaying the first point. Workers receive the TP models once, when they start (the
pool's initializer), not with every point. They write each point's files straight into the output folder (the same
machine), atomically, the JSON last. A worker ignores SIGINT (the driver handles Ctrl-C for all), turns SIGTERM into
the runner's cooperative stop (the point in progress is dropped, its temporary files removed) and then exits, and
stops itself the same way when the driver dies (even by SIGKILL: a watchdog thread looks for the driver's pid every
``WATCH_S`` s), so that no orphan goes on writing. (A forkserver's workers cannot rely on the parent-death signal:
their parent is the forkserver, which lives as long as they do, and the queues they read never reach end-of-file
while any worker holds them.)
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import signal
import threading
import time
import typing
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

if typing.TYPE_CHECKING:  # the driver imports this module light: the workers import the point's modules
    from testbed.execution.plan import RunPlan
    from testbed.sweep.point import Outcome

#: the modules the forkserver imports once, before it forks a worker: this one and everything a point runs
#: (``sweep.point`` imports the runner, the physics, MuJoCo, Rerun and SciPy's parts it uses; the others are
#: what a device run's first point imported on top of those, measured: NumPy's random generators, the closed
#: loop's margin, the parser of the packages' metadata its versions are read from; 20 ms of every worker's first
#: point)
PRELOAD = ("testbed.sweep.local", "testbed.sweep.point", "numpy.random", "testbed.control.closedloop",
           "email.parser")

#: seconds a worker is given to drop its point after SIGTERM before the driver stops waiting for it
STOP_GRACE_S = 10.0

#: seconds between a worker's looks for its driver
WATCH_S = 0.2

_MODELS: dict[Path, Any] = {}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _watch(driver: int) -> None:
    """Stop this worker once the driver is gone: a SIGTERM of its own (``_on_sigterm`` ends it, at most
    ``STOP_GRACE_S`` later)."""
    while _alive(driver):
        time.sleep(WATCH_S)
    os.kill(os.getpid(), signal.SIGTERM)


def _on_sigterm(signum, frame) -> None:
    from testbed.execution.runner import Terminated, request_stop

    try:
        request_stop()  # inside a run: it stops at its next block, or after its files (``_task``)
    except Terminated:
        os._exit(143)  # between points: nothing to drop
    # and whatever it waits on then (a result nobody reads any more, once the pool broke), it ends
    threading.Timer(STOP_GRACE_S, os._exit, (143,)).start()


def _init(models: dict[Path, Any], driver: int) -> None:
    _MODELS.update(models)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    threading.Thread(target=_watch, args=(driver,), name="testbed-watch-driver", daemon=True).start()


def _task(index: int, run_plan: RunPlan, out_dir: str | None) -> Outcome:
    from testbed.execution.runner import Terminated, stop_requested
    from testbed.sweep.point import execute

    model = _MODELS[run_plan.model.path] if run_plan.model is not None else None
    try:
        outcome = execute(index, run_plan, model, out_dir)
    except Terminated:  # the point was dropped (its temporary files removed): this worker is done
        os._exit(143)
    if stop_requested():  # the stop came after the point's last block: its files are whole, nobody needs more
        os._exit(143)
    return outcome


WORKER_DIED = ("a worker process died (killed, out of memory, or a script that starts a sweep with jobs > 1 "
               "without `if __name__ == \"__main__\":`)")
WORKER_STOPPED = "a worker process was terminated (SIGTERM) while the sweep went on"

#: pools started again in a row after a worker died with no point of the new pool finished in between; then the
#: driver runs the rest (a worker that cannot start would otherwise fail the sweep a pool at a time)
POOL_RESTARTS = 3

#: seconds the driver waits for a stop of its own before it reports what a broken pool held, or starts a new one:
#: a SIGTERM to the whole process group (as `timeout` and batch schedulers send) reaches the workers and the
#: forkserver too, so a pool that breaks may be a stop, not a failure (the exit status does not say: the
#: forkserver that reports it is stopped as well)
STOP_NOTICE_S = 0.5


def _context() -> Any:
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    return context


def start_workers() -> None:
    """Start the forkserver now, and return at once: it imports ``PRELOAD`` (seconds: MuJoCo, Rerun, SciPy)
    while the driver goes on (importing the same, loading, planning, building TP models), so that the pool's
    first worker forks from a warm process when the points are dispatched. Idempotent (one forkserver per
    driver process: a second sweep forks from the same one); the command line calls it before it loads the
    experiment when ``--jobs`` asks for more than one, ``sweep.engine.run`` as soon as it knows."""
    from multiprocessing import forkserver

    _context()
    forkserver.ensure_running()


class _Share:
    """The points split between the pool and the driver. The feeder thread submits them to the pool from the front
    (the first ``submit`` waits for the forkserver to fork the worker: in a thread, the driver does not wait), one
    per worker and one more queued while more than two rounds are left (so that no worker waits between two
    points; near the end none is queued, so that no point waits in the pool's queue while the driver has nothing
    to do); the driver takes them from the back. A pool that breaks (a worker died) fails the points it held and is
    started again for the rest (``POOL_RESTARTS``), unless the break was a stop: a SIGTERM to the process group
    reaches the workers too, so what a broken pool held is reported, and a new pool started, only once the driver
    has gone on for ``STOP_NOTICE_S`` without a stop of its own. One reentrant lock orders everything; ``on_done``
    calls, from the pool's thread and the driver's, never overlap."""

    def __init__(self, points: Sequence[tuple[int, RunPlan]], on_done: Callable[[Outcome], None], workers: int,
                 new_pool: Callable[[], ProcessPoolExecutor]) -> None:
        self.points, self.on_done, self.workers, self.new_pool = points, on_done, workers, new_pool
        self.pools = [new_pool()]  # the current one last (every one is stopped on a stop)
        self.lock = threading.Condition(threading.RLock())
        self.front, self.back = 0, len(points)  # points[:front] went to the pool, points[back:] to the driver
        self.in_pool = 0  # submitted and not yet reported (a future's waiters wake before its callbacks run,
        self.feeding = True  # so the driver waits for this count, not for the futures)
        self.stopped = False
        self.restarts = 0  # pools started again since the last point a pool finished
        self.broken: dict[int, tuple[float, str]] = {}  # id of a broken pool -> (when its break is no stop, why)
        self.held: list[tuple[float, Outcome]] = []  # a broken pool's points, failed once the break is no stop
        self.failed: list[BaseException] = []  # what on_done or a submit raised off the driver's thread

    def _room(self) -> bool:
        """Whether the pool takes one more point now (``_Share``)."""
        queued = 1 if self.back - self.front > 2 * (self.workers + 1) else 0
        return self.in_pool < self.workers + queued

    def _break_of(self, pool: ProcessPoolExecutor) -> tuple[float, str]:
        """(until when, why) of a broken pool, decided at its first report (under the lock)."""
        if id(pool) not in self.broken:
            why = WORKER_STOPPED if _terminated(pool) else WORKER_DIED
            self.broken[id(pool)] = (time.monotonic() + STOP_NOTICE_S, why)
        return self.broken[id(pool)]

    def _no_stop_until(self, deadline: float) -> bool:
        """Wait (the lock released) until ``deadline`` for a stop: True if none came (under the lock)."""
        from testbed.execution.runner import stop_requested

        while not (self.stopped or stop_requested()) and (left := deadline - time.monotonic()) > 0:
            self.lock.wait(min(left, 0.01))
        return not (self.stopped or stop_requested())

    def feed(self, out: str | None) -> None:
        """The feeder thread: submit the points from the front until they meet the driver's."""
        try:
            while True:
                with self.lock:
                    while not self._room() and self.feeding and not self.failed:
                        self.lock.wait()
                    if self.failed or not self.feeding or self.front >= self.back:
                        return
                    place, pool = self.front, self.pools[-1]
                    self.front += 1
                    self.in_pool += 1
                index, run_plan = self.points[place]
                try:
                    future = pool.submit(_task, index, run_plan, out)
                except BrokenProcessPool:  # a worker died: this point goes back, to a new pool or the driver
                    with self.lock:
                        self.front -= 1
                        self.in_pool -= 1
                        self.lock.notify_all()
                        deadline, _ = self._break_of(pool)
                        if not self._no_stop_until(deadline) or self.restarts >= POOL_RESTARTS:
                            return  # a stop: nothing more to start; or the driver runs the rest
                        self.restarts += 1
                        self.pools.append(self.new_pool())
                    continue
                future.add_done_callback(functools.partial(self._finished, pool=pool, index=index,
                                                           name=run_plan.name))
        except BaseException as err:  # noqa: BLE001 - raised again in the driver's thread
            with self.lock:
                self.failed.append(err)
        finally:
            with self.lock:
                self.feeding = False
                self.lock.notify_all()

    def _finished(self, future: Future, pool: ProcessPoolExecutor, index: int, name: str) -> None:
        from testbed.sweep.point import Outcome

        with self.lock:
            try:
                if future.cancelled() or self.stopped or self.failed:  # cancelled: dropped by a stop
                    return
                try:
                    outcome = future.result()
                except BrokenProcessPool:  # reported by the driver once it knows the break was no stop
                    deadline, why = self._break_of(pool)
                    self.held.append((deadline, Outcome(index, name, error=why)))
                    return
                if outcome.error is None:
                    self.restarts = 0
                self.on_done(outcome)
            except BaseException as err:  # noqa: BLE001 - raised again in the driver's thread
                self.failed.append(err)
            finally:
                self.in_pool -= 1
                self.lock.notify_all()

    def take(self) -> tuple[int, RunPlan] | None:
        """The driver's next point, from the back (one the feeder has not taken); None once the pool has reported
        every point it took. Reports a broken pool's points first, once its break was no stop (else raises
        ``Terminated``); raises what failed off this thread."""
        from testbed.execution.runner import Terminated, check_stop

        with self.lock:
            while not self.failed:
                while self.held:
                    deadline, outcome = self.held[0]
                    if not self._no_stop_until(deadline):
                        check_stop()  # the break was this stop's: raises Terminated
                        raise Terminated()
                    self.held.pop(0)
                    self.on_done(outcome)
                if self.back > self.front:
                    self.back -= 1
                    self.lock.notify_all()  # the feeder's room depends on what is left
                    return self.points[self.back]
                if not self.feeding and self.in_pool == 0 and not self.held:
                    return None
                self.lock.wait()  # a report, or the feeder's end (a point given back when the pool broke)
            raise self.failed[0]

    def report(self, outcome: Outcome) -> None:
        """``on_done`` of a point the driver ran."""
        with self.lock:
            self.on_done(outcome)

    def stop(self) -> None:
        """No more submits, and no more reports: a point a worker finishes after the stop is not reported (the
        caller is already past the points; the finished files are on disk)."""
        with self.lock:
            self.feeding, self.stopped = False, True
            self.lock.notify_all()


def _terminated(pool: ProcessPoolExecutor) -> bool:
    """Whether a worker of ``pool`` ended as a stopped worker does (exit 143: SIGTERM turned into a stop)."""
    processes = getattr(pool, "_processes", None) or {}  # None once the pool is shut down
    return any(p.exitcode in (143, -signal.SIGTERM) for p in list(processes.values()))


def run_local(points: Sequence[tuple[int, RunPlan]], models: dict[Path, Any], out_dir: Path | None, jobs: int,
              on_done: Callable[[Outcome], None]) -> None:
    """Run ``points`` (index, plan), ``jobs`` (>= 2) at once: on ``jobs - 1`` worker processes and in this process
    (the pool takes the points from the front, the driver from the back); ``on_done(outcome)`` in the order they
    finish, never two at once (from this thread or the pool's). A stop (``Terminated`` or KeyboardInterrupt
    raised in the driver, or a stop requested while the driver's point wrote its files) stops the workers and is
    re-raised. A worker that dies fails the points its pool held (``WORKER_DIED``, at most ``jobs``: ``--resume``
    runs them again), and a new pool runs the rest."""
    from testbed.execution.runner import check_stop, stop_requested
    from testbed.sweep.point import execute

    context = _context()
    start_workers()
    out = str(out_dir) if out_dir is not None else None
    share = _Share(points, on_done, jobs - 1, functools.partial(
        ProcessPoolExecutor, max_workers=jobs - 1, mp_context=context, initializer=_init,
        initargs=(models, os.getpid())))
    feeder = threading.Thread(target=share.feed, args=(out,), name="testbed-feed-pool", daemon=True)
    try:
        feeder.start()
        while (taken := share.take()) is not None:
            index, run_plan = taken
            model = models[run_plan.model.path] if run_plan.model is not None else None
            share.report(execute(index, run_plan, model, out))
            if stop_requested():  # a stop that came after the point's last block: no report after it
                share.stop()
                check_stop()
        feeder.join()
        for pool in share.pools:  # a broken one is stopped (its workers may wait on a result nobody reads)
            if id(pool) in share.broken:
                _stop(pool)
            else:
                pool.shutdown(wait=True)
    except BaseException:
        share.stop()
        feeder.join(STOP_GRACE_S)  # a submit in progress (a worker's fork) ends first: its worker is then stopped
        for pool in share.pools:
            _stop(pool)
        raise


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop the workers: SIGTERM to each (its point in progress is dropped), then wait for them."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        if process.is_alive() and process.pid is not None:
            os.kill(process.pid, signal.SIGTERM)
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.join(STOP_GRACE_S)
        if process.is_alive():  # past its grace (blocked, not stopping): ended
            process.kill()
            process.join(STOP_GRACE_S)
