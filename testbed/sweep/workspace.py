"""The PHANToM's workspace map on the sweep engine: the exact K_max over the grid of poses per delay
(``execution.workspace.stiffness_map``), then every pressing run beside it a point of ``testbed.run`` (process
pool or Ray, resumable, into a locked folder), classed and set beside the exact map."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from testbed.execution import workspace as _workspace
from testbed.sweep import engine as _engine


def run_map(exp, out_dir: str | Path | None = None, *, jobs: int | None = None, backend: str | None = None,
            resume: bool = False, overwrite: bool = False, progress: Callable | None = None,
            on_start: Callable | None = None) -> _workspace.WorkspaceMap:
    """Run a workspace-map experiment (``execution.workspace.workspace_spec``): its exact map (the tip damper is
    ``[plant] b``), then its pressing runs on the sweep engine (``testbed.sweep.engine.run``: jobs, backend,
    resume, progress, on_start as there; traces not kept: a run's class is in its summary). Returns the
    ``WorkspaceMap``. A failed run raises ``PointsFailed`` after the others finished, as a sweep does; bad input a
    ConfigError before anything is written."""
    spec = _workspace.workspace_spec(exp)
    if out_dir is not None and not (resume or overwrite):  # refused before anything is computed
        earlier = sorted(Path(out_dir).glob(f"{exp.name}__q2=*")) if Path(out_dir).is_dir() else []
        if earlier:
            from testbed.errors import ConfigError

            raise ConfigError(f"{earlier[0]}: exists (an earlier run of this map); choose another output folder, "
                              "pass --overwrite to replace the runs, or --resume to keep the finished ones and run "
                              "the rest")
    exact = _workspace.stiffness_map(spec.q2, spec.q3, spec.delays, exp.plant.b)
    runs, cells = _workspace.pressing_runs(exp, spec, exact)
    results = _engine.run(runs, out_dir, overwrite=overwrite, progress=progress, jobs=jobs, backend=backend,
                          resume=resume, load_traces=False, on_start=on_start)
    return _workspace.map_of(exact, spec, cells, {r.name: r.summary for r in results})
