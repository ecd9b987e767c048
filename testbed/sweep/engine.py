"""The sweep engine: every point of an experiment run on a backend, into a locked output folder, resumable.

``run(experiment, out_dir, jobs=..., backend=..., resume=...)`` (``testbed.run``, behind ``testbed run``) plans
every point (``execution.plan``: every check before the first point), takes the output folder's lock
(``store.lock``), checks the files again under it, resolves what the points share once (the TP models are built
or loaded, a ``tp`` controller's design made: ``prepare``), then runs the points:

- in this process, one after another, for one job (or a single point): what ``execution.runner.run`` does;
- ``local``: on a pool of worker processes and in this process, ``jobs`` points at once (``sweep.local``);
- ``ray``: as Ray tasks, on a cluster or a local Ray (``sweep.ray_backend``).

The numbers do not depend on the backend, the job count or the order the points finish in: a point's random
streams come from the experiment's seed and the point alone (a component's seed is derived from the top-level
seed and the component's table, ``config.load.derive_seed``; a replicate's top-level seed is spawned from the
experiment's, ``execution.experiment.replicate_seed``), and a point reads nothing another point wrote. The
results, the sweep's table and its spread are ordered by point.

A point that fails does not stop the others: the failures are raised at the end (``PointsFailed``, after the
table of the finished points is written). A stop (SIGTERM through ``runner.request_stop``, Ctrl-C) drops the
points in progress and keeps the finished ones whole (each point's files are renamed into place, the JSON last);
the table is rebuilt from the finished points' JSON. ``resume=True`` skips the points whose JSON (and recording)
exist with the same resolved configuration and runs the rest; a point whose files hold another configuration is
refused (before anything runs), naming the first key that differs. A point is known by its run name: a resumed
sweep whose lists changed reuses the points it shares with the earlier one and runs the new ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.config.load import first_difference
from testbed.errors import ConfigError
from testbed.execution.experiment import REPLICATE_KEY, Experiment
from testbed.execution.plan import Plan, RunPlan, check_outputs, plan, prepare
from testbed.execution.runner import RunResult, _clean, check_stop, clear_stop, sweep_csv, sweep_rows
from testbed.recording.trace import Trace
from testbed.store.lock import folder_lock
from testbed.store.provenance import write_atomic
from testbed.sweep.point import Outcome
from testbed.sweep.spread import spread_rows

BACKENDS = ("local", "ray")
#: seconds a worker process takes to start (a fresh interpreter importing MuJoCo, Rerun, SciPy): a sweep whose
#: estimated serial time is below twice this runs in this process when the job count is not given
WORKER_START_S = 1.5


class PointsFailed(Exception):
    """Some points of a sweep failed (the others finished). ``failures``: (point number from 1, run name, one-line
    reason), in point order; ``results``: the finished points' results, in point order."""

    def __init__(self, failures: list[tuple[int, str, str]], results: list[RunResult]) -> None:
        self.failures, self.results = failures, results
        total = len(failures) + len(results)
        super().__init__(f"{len(failures)} of {total} point(s) failed: "
                         + "; ".join(f"{name}: {why}" for _, name, why in failures[:3])
                         + (" ..." if len(failures) > 3 else ""))


def available_cores() -> int:
    """The cores this process may run on (its affinity mask, as ``os.process_cpu_count`` of Python 3.13)."""
    counter = getattr(os, "process_cpu_count", None)
    if counter is not None:
        return int(counter() or 1)
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def check_jobs(jobs: Any, where: str = "jobs") -> int | None:
    """A job count: None (not given) or an integer >= 1, else ConfigError naming ``where``."""
    if jobs is None:
        return None
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError("expected a positive whole number of jobs (points run at once)", key=where, value=jobs)
    return jobs


def check_backend(backend: Any, where: str = "backend") -> str | None:
    if backend is None or backend in BACKENDS:
        return backend
    raise ConfigError(f"must be one of {', '.join(BACKENDS)}", key=where, value=backend)


def resolved_jobs(jobs: int | None, points: int, estimated_s: float) -> int:
    """The worker count: the one given (at most one per point), else all cores, or 1 for a short sweep."""
    if points <= 1:
        return 1
    if jobs is not None:
        return min(jobs, points)
    if estimated_s < 2 * WORKER_START_S:
        return 1
    return min(available_cores(), points)


# ------------------------------------------------------------------------------------------ resume


def _finished(run_plan: RunPlan) -> dict[str, Any] | None:
    """The JSON of a point whose files are all in place, else None."""
    if not run_plan.outputs:
        return None
    js = run_plan.outputs[-1]
    if not all(p.exists() for p in run_plan.outputs):
        return None
    try:
        return json.loads(js.read_text())
    except (OSError, ValueError):
        return None  # not ours, or damaged: run again


def _resumed(run_plan: RunPlan) -> dict[str, Any] | None:
    """The finished point's JSON if it holds this point's configuration; ConfigError naming the difference if
    it holds another one; None if the point is still to run."""
    found = _finished(run_plan)
    if found is None:
        return None
    ours = _clean(run_plan.config)
    diff = first_difference(found.get("config", {}), ours)
    if diff is not None:
        raise ConfigError(f"--resume: {run_plan.outputs[-1]} was run with another configuration: {diff}; resume "
                          "with the same file and --set values, or choose another folder")
    return found


def _on_disk(run_plan: RunPlan) -> dict[str, Any] | None:
    """The JSON of a finished point in the folder that holds this point's configuration, else None."""
    found = _finished(run_plan)
    if found is None or first_difference(found.get("config", {}), _clean(run_plan.config)) is not None:
        return None
    return found


def _result_of(run_plan: RunPlan, found: Mapping[str, Any], models: Mapping[Path, Any], load_trace: bool) -> RunResult:
    trace = packets = None
    rrd = run_plan.outputs[0] if len(run_plan.outputs) == 2 else None
    if load_trace and rrd is not None:
        from testbed.network.packets import PacketLog
        from testbed.recording.record import load_packets
        from testbed.recording.record import load_trace as _load

        trace = _load(rrd)
        stored = load_packets(rrd)  # a packet delay's log, as the run returned it
        if stored is not None:
            packets = PacketLog(stored["send"], stored["arrival"], stored["duplicate"].astype(bool),
                                stored["sequence"].astype(np.int64))
    model = models.get(run_plan.model.path) if run_plan.model is not None else None
    return RunResult(run_plan.name, typing.cast(Trace, trace), dict(found["summary"]), run_plan.experiment, rrd,
                     run_plan.outputs[-1], dict(found["config"]), model, packets)


# ------------------------------------------------------------------------------------------------- run


@dataclass
class _Collector:
    """Outcomes in, results by point index; files a backend shipped written into the folder."""

    planned: Plan
    models: Mapping[Path, Any]
    progress: Callable[[int, int, RunResult], None] | None
    total: int
    results: dict[int, RunResult]
    failures: dict[int, tuple[str, str]]
    done: int = 0

    def __call__(self, outcome: Outcome) -> None:
        run_plan = self.planned.runs[outcome.index]
        self.done += 1
        if outcome.error is not None:
            self.failures[outcome.index] = (outcome.name, outcome.error)
            if self.progress is not None:
                self.progress(self.done, self.total, _failed_result(run_plan, outcome.error))
            return
        out = self.planned.out_dir
        paths: dict[str, Path] = {}
        for name, content in outcome.files:  # the recording first, the JSON (the mark of a whole point) last
            assert out is not None  # files are shipped only into an output folder
            paths[name] = write_atomic(out / name, content)
        rrd = json_path = None
        if out is not None:
            json_path = out / f"{run_plan.name}.json"
            rrd = out / f"{run_plan.name}.rrd" if run_plan.experiment.output.record else None
        model = self.models.get(run_plan.model.path) if run_plan.model is not None else None
        result = RunResult(run_plan.name, typing.cast(Trace, outcome.trace), typing.cast(dict, outcome.summary),
                           run_plan.experiment, rrd, json_path, outcome.config, model, outcome.packets)
        self.results[outcome.index] = result
        if self.progress is not None:
            self.progress(self.done, self.total, result)


def _failed_result(run_plan: RunPlan, error: str) -> RunResult:
    """A stand-in result for a failed point, for a progress line (never returned)."""
    return RunResult(run_plan.name, Trace({}), {"name": run_plan.name, "status": "failed", "stop_reason": error},
                     run_plan.experiment)


def _prepare_controllers(planned: Plan) -> dict[Any, Path]:
    """Design every ``tp`` controller the points share once, before the workers start (cached by content):
    controller spec -> its design folder."""
    designs: dict[Any, Path] = {}
    for r in planned.runs:
        spec = r.experiment.controller
        if spec is not None and spec.kind == "tp" and spec not in designs:
            designs[spec] = spec.resolve_design()
    return designs


def rows(planned: Plan, results: list[RunResult]) -> list[dict[str, Any]]:
    """The sweep's table: ``runner.sweep_rows`` and, after its columns, the device's peak |x| (m), the mean delay
    (s), under a packet delay the largest age (s), the packets lost, the loss fraction and the mean one-way delay
    (s), and with ``[stability]`` the measured decay rate and the exact rightmost root's real part (1/s)."""
    out = sweep_rows(planned.sweep_keys, results)
    for row, r in zip(out, results, strict=True):
        row["peak_abs_x"] = r.summary.get("peak_abs_x")
        row["delay_mean"] = (r.summary.get("delay") or {}).get("mean")
        net = r.summary.get("network")
        if net is not None:  # a packet delay: what the channel did, for Monte Carlo over its seeds
            row["delay_max"] = (r.summary.get("delay") or {}).get("max")
            row["packets_lost"] = net.get("lost")
            row["loss_fraction"] = net.get("loss_fraction")
            row["one_way_delay_mean"] = (net.get("one_way_delay") or {}).get("mean")
        st = r.summary.get("stability")
        if st is not None:
            row["decay_rate"] = st.get("decay_rate")
            row["exact_rate"] = st["exact_root"][0] if st.get("exact_root") else None
        row.update(network_columns(r.summary))
    columns = dict.fromkeys(key for row in out for key in row)  # points that add different columns: one header
    return [{key: row.get(key) for key in columns} for row in out]


#: a local controller's measures in a sweep's table (``control_measures``), in column order
CONTROL_COLUMNS = ("bounded", "decay_rate", "settling_time", "transparency_force_rel_rms", "energy_generated")


def network_columns(summary: dict[str, Any]) -> dict[str, Any]:
    """The columns a run under packets adds: the packets sent and applied; with a deadband its
    packet-rate reduction and the felt-force error against the same run without it (``runner.deadband_reference``);
    with a controller its measures (``CONTROL_COLUMNS``). Empty for a run without packets."""
    net = summary.get("network")
    if not net:
        return {}
    out: dict[str, Any] = {"packets_sent": net.get("sent"), "packets_applied": net.get("applied")}
    band = net.get("deadband")
    if band is not None:
        out["rate_reduction"] = band.get("packet_reduction")
        out["force_rel_rms"] = band.get("force_rel_rms")
    control = summary.get("control")
    if control is not None:
        out.update({key: control.get(key) for key in CONTROL_COLUMNS})
    return out


def write_tables(planned: Plan, results: list[RunResult]) -> list[Path]:
    """The sweep's table ``<name>.csv`` (one row per finished point, in point order) and, with replicates, the
    spread ``<name>_spread.csv``: rebuilt from the finished points, atomically."""
    if planned.summary_csv is None:
        return []
    table = rows(planned, results)
    written = [write_atomic(planned.summary_csv, sweep_csv(table))]
    if REPLICATE_KEY in planned.sweep_keys:
        spread = spread_rows(table, [k for k in planned.sweep_keys if k != REPLICATE_KEY])
        written.append(write_atomic(spread_path(planned), sweep_csv(spread)))
    return written


def spread_path(planned: Plan) -> Path:
    assert planned.summary_csv is not None
    return planned.summary_csv.with_name(f"{planned.summary_csv.stem}_spread.csv")


def run(experiment: Experiment | Plan, out_dir: str | Path | None = None, *, overwrite: bool = False,
        progress: Callable[[int, int, RunResult], None] | None = None,
        build_progress: Callable[[str, int, int], None] | None = None, jobs: int | None = None,
        backend: str | None = None, resume: bool = False, load_traces: bool = True,
        on_start: Callable[[int, int, int, str], None] | None = None) -> list[RunResult]:
    """Run every point of ``experiment`` (or of a ``Plan``) and return one ``RunResult`` per point, in point order.

    jobs: points at once (None: ``[sweep] jobs``, else all cores, or one process for a short sweep); backend:
    "local" or "ray" (None: ``[sweep] backend``, else "local"); resume: skip the points already in ``out_dir``
    with the same configuration (their traces are read back from their recordings when ``load_traces``; without
    a recording, or without ``load_traces``, their ``trace`` is None). progress(i, n, result) after each point
    run here, in the order they finish (on the local backend with jobs > 1 it may be called from a thread of this
    process that watches the pool, never two calls at once); build_progress(stage, done, total) while a TP model
    is built; on_start(to_run, skipped, jobs, backend) once the work is known. Raises ``PointsFailed`` after the others
    finished if some points failed; ConfigError for bad input (nothing written).
    """
    if isinstance(experiment, Plan):
        planned = experiment
    else:
        planned = plan(experiment, out_dir, overwrite=overwrite or resume)
    clear_stop()  # a request an earlier run left unhonoured is not this sweep's
    options = planned.experiment.sweep_options if planned.experiment is not None else None
    jobs = check_jobs(jobs) if jobs is not None else (options.jobs if options is not None else None)
    backend = check_backend(backend) or (options.backend if options is not None else None) or "local"
    cluster: contextlib.AbstractContextManager[Any] = contextlib.nullcontext()
    if backend == "ray":  # connected first: a missing Ray or an unreachable cluster is one line, nothing written
        from testbed.sweep.ray_backend import session

        cluster = session(jobs)
    lock = folder_lock(planned.out_dir) if planned.out_dir is not None else contextlib.nullcontext()
    with cluster as ray, lock:
        if planned.out_dir is not None and not resume:
            check_outputs(planned)  # again, under the lock: another run may have written the folder since
        found = {i: f for i, r in enumerate(planned.runs) if resume and (f := _resumed(r)) is not None}
        todo = [(i, r) for i, r in enumerate(planned.runs) if i not in found]
        estimated = sum(r.estimated_s for _, r in todo)
        workers = resolved_jobs(jobs, len(todo), estimated) if backend == "local" else jobs
        if backend == "local" and (workers or 1) > 1:  # its imports overlap the TP models' build or load
            from testbed.sweep.local import start_workers

            start_workers()
        models = prepare(planned, progress=build_progress)
        designs = _prepare_controllers(planned)
        results = {i: _result_of(planned.runs[i], f, models, load_traces) for i, f in found.items()}
        if on_start is not None:
            on_start(len(todo), len(found), workers or 0, backend)
        failures: dict[int, tuple[str, str]] = {}
        collect = _Collector(planned, models, progress, len(todo), results, failures)
        try:
            _dispatch(todo, planned, models, ray if backend == "ray" else None, workers, collect, designs)
        finally:  # also after a stop: the table of every finished point, from the files in the folder
            if planned.out_dir is not None:
                table = dict(results)
                for i, r in enumerate(planned.runs):
                    if i not in table and (done := _on_disk(r)) is not None:  # finished as the stop came
                        table[i] = _result_of(r, done, models, False)
                if table:
                    write_tables(planned, [table[i] for i in sorted(table)])
    ordered = [results[i] for i in sorted(results)]
    if failures:
        raise PointsFailed([(i + 1, *failures[i]) for i in sorted(failures)], ordered)
    return ordered


def _dispatch(todo: list[tuple[int, RunPlan]], planned: Plan, models: Mapping[Path, Any], ray: Any,
              workers: int | None, collect: _Collector, designs: Mapping[Any, Path]) -> None:
    if not todo:
        return
    if ray is not None:
        from testbed.sweep.ray_backend import run_ray

        run_ray(ray, todo, dict(models), planned.out_dir, collect, designs)
    elif workers == 1:
        from testbed.sweep.point import execute

        for index, run_plan in todo:
            model = models[run_plan.model.path] if run_plan.model is not None else None
            collect(execute(index, run_plan, model, str(planned.out_dir) if planned.out_dir else None))
            check_stop()  # a stop that came after the point's last block
    else:
        from testbed.sweep.local import run_local

        run_local(todo, dict(models), planned.out_dir, workers or 1, collect)


__all__ = ["PointsFailed", "available_cores", "rows", "run", "write_tables"]
