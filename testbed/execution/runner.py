"""Headless experiment runs: device loop, optional TP surrogate beside it, summary, recording and JSON per run.

``run(experiment, out_dir)`` is the Python API behind ``testbed run``: it returns one ``RunResult`` per run of the
experiment (one per sweep point) and, with an output directory, writes ``<run>.rrd`` and ``<run>.json`` there.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from testbed.physics import device as _device
from testbed.execution import metrics as _metrics
from testbed.io import record as _record
from testbed.online import surrogate as _surrogate
from testbed.config.experiment import Experiment
from testbed.physics.inputs import Step
from testbed.physics.plant import delay_margin
from testbed.io.provenance import versions, write_json

@dataclass(frozen=True)
class RunResult:
    """One run: its name, trace (dict of arrays, see ``device.DeviceRun``), summary (JSON-able dict), the
    experiment it ran, and the files written (None without an output directory)."""

    name: str
    trace: dict[str, np.ndarray]
    summary: dict[str, Any]
    experiment: Experiment
    recording: Path | None = None
    json_path: Path | None = None


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def summarize(exp: Experiment, dev: _device.DeviceRun, trace: dict[str, np.ndarray]) -> dict[str, Any]:
    """The device part of a run's summary: status, step-response metrics, delay statistics, physics plan."""
    t, x = trace["t"], trace["x_device"]
    margin = delay_margin(exp.plant)
    summary: dict[str, Any] = {
        "name": exp.name,
        "status": "completed" if dev.stopped is None else "stopped",
        "stop_reason": dev.stopped,
        "samples": int(len(t)),
        "simulated_time": float(t[-1]),
        "peak_abs_x": float(np.max(np.abs(x))),
        "peak_abs_f_wall": float(np.max(np.abs(trace["f_wall"]))),
        "delay": {"min": float(np.min(trace["tau"])), "max": float(np.max(trace["tau"])),
                  "mean": float(np.mean(trace["tau"]))},
        "margin": {"tau_star": margin.tau_star, "omega_c": margin.omega_c,
                   "beyond_margin": bool(exp.delay.hi >= margin.tau_star)},
        "physics": {"integrator": "RK4", "dt": dev.plan.dt, "substeps": dev.plan.substeps, "rule": dev.plan.rule,
                    "delayed": dev.plan.delayed, "buffer_nsample": dev.plan.nsample,
                    "buffer_capacity": dev.plan.capacity, "interp": exp.device.interp,
                    "delay_resolved": dev.plan.resolved},
    }
    if isinstance(exp.input, Step) and exp.environment.kind == "spring" and exp.plant.k > 0:
        # the delayed loop's static gain is 1/k at any delay (e^{-s tau} = 1 at s = 0)
        summary["step"] = _metrics.step_response(t, x, step_time=exp.input.time,
                                                 x_final=exp.input.amplitude / exp.plant.k,
                                                 band=exp.run.settling_band)
    return summary


def _scene_geometry(exp: Experiment, plan: _device.PhysicsPlan) -> dict:
    """Handle and wall boxes for the 3D view, from the compiled scene (m)."""
    import mujoco

    model = _device.build_model(exp.plant, exp.environment, plan, interp=exp.device.interp)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    wall = model.geom("wall")
    return {
        "handle_half_size": model.geom("handle").size.tolist(),
        "wall_center": data.geom("wall").xpos.tolist(),
        "wall_half_size": wall.size.tolist(),
    }


@functools.lru_cache(maxsize=8)
def _model_for(spec):
    from testbed.tp import tpmodel
    from testbed.tp.transform import build_or_load

    if spec.transform is not None:
        return build_or_load(spec.transform)
    return tpmodel.load(spec.model_path)


def surrogate_model(exp: Experiment):
    """The TP model of the experiment's surrogate (built or loaded once per process), or None."""
    return _model_for(exp.surrogate) if exp.surrogate is not None else None


class _SurrogateStage:
    """The surrogate beside the device: tau_hat for the whole run up front (the estimator is a function of the
    delay path), then each block of the device loop advanced and compared as it completes (lockstep at the
    control rate, block by block)."""

    def __init__(self, exp: Experiment, model, plan: _device.PhysicsPlan) -> None:
        self.exp, self.model = exp, model
        dt = exp.device.control_dt
        t = _device.control_times(exp.duration, dt)
        self.tau_hat = exp.estimator.estimate(t, exp.delay.sample(t, dt), plan.dt, dt)
        self.x = None
        self.clamped = 0
        self.parts: list[dict[str, np.ndarray]] = []

    def __call__(self, block: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        k0 = int(round(block["t"][0] / self.exp.device.control_dt)) if len(block["t"]) else 0
        tau_hat = self.tau_hat[k0:k0 + len(block["t"])]
        out = dict(block)
        out["tau_hat"] = tau_hat
        if self.model is not None:
            sim = _surrogate.simulate(self.model, block["f_operator"], tau_hat, self.exp.device.control_dt, self.x)
            self.x, self.clamped = sim.x_end, self.clamped + sim.clamped
            out["x_surrogate"] = sim.y
            out["error_x"] = block["x_device"] - sim.y
            for r in range(sim.weights.shape[1]):
                out[f"weight_{r + 1}"] = sim.weights[:, r]
        self.parts.append({k: np.array(v) for k, v in out.items() if k not in block})
        return out

    def series(self) -> dict[str, np.ndarray]:
        keys = self.parts[0].keys() if self.parts else ()
        return {k: np.concatenate([p[k] for p in self.parts]) for k in keys}

    def summary(self, trace: dict[str, np.ndarray]) -> dict[str, Any]:
        est = {**{f: getattr(self.exp.estimator, f) for f in ("kind", "bias", "noise", "quantization", "filter")},
               "max_abs_error_s": float(np.max(np.abs(trace["tau_hat"] - trace["tau"])))}
        out: dict[str, Any] = {"estimator": est}
        if self.model is not None:
            m = self.model
            out["surrogate"] = {
                "model_hash": m.content_hash, "hull": m.hull, "vertices": m.n_vertices, "kept": m.kept,
                "domain": list(m.domain), "clamped": self.clamped,
                "clamped_fraction": self.clamped / max(len(trace["t"]), 1),
                **_metrics.error_norms(trace["error_x"], self.exp.device.control_dt),
            }
        return out


def _controller(exp: Experiment, plan: _device.PhysicsPlan, stage):
    """The run's local controller (testbed.control.laws), or None without one (or with kind = "none")."""
    if exp.controller is None or exp.controller.kind == "none":
        return None
    from testbed.control.laws import build

    n = len(_device.control_times(exp.duration, exp.device.control_dt)) - 1
    return build(exp.controller, n, exp.device.control_dt, plan.dt, stage.tau_hat if stage is not None else None)


def run_one(exp: Experiment, out_dir: str | Path | None = None) -> RunResult:
    """Run a single experiment (no sweep) and write its files into ``out_dir`` if given.

    The recording is streamed while the device loop runs (Rerun encodes and writes on its own threads), then
    completed with the summary and renamed into place; the JSON is written last, atomically too.
    """
    if exp.sweep:
        raise ValueError("run_one takes a single run: use run() or experiment.runs() for a sweep")
    started = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    model = surrogate_model(exp)
    plan = _device.plan_physics(exp.delay, exp.environment, exp.device)
    stage = _SurrogateStage(exp, model, plan) if exp.estimator is not None else None
    control = _controller(exp, plan, stage)
    keys = set(_device.TRACE_KEYS)
    if control is not None:
        keys |= control.keys()
    if stage is not None:
        keys |= {"tau_hat"}
        if model is not None:
            keys |= {"x_surrogate", "error_x"} | {f"weight_{r + 1}" for r in range(model.n_vertices)}
    writer = None
    if out is not None and exp.output.record:
        out.mkdir(parents=True, exist_ok=True)
        writer = _record.RecordingWriter(out / f"{exp.name}.rrd", name=exp.name, control_dt=exp.device.control_dt,
                                         keys=keys, scene=_scene_geometry(exp, plan) if exp.output.scene else None)

    def on_block(block):
        if control is not None:
            block = control.block(block, exp.device.control_dt)
        if stage is not None:
            block = stage(block)
        if writer is not None:
            writer.send(block)

    try:
        dev = _device.simulate(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration,
                               on_block=on_block if (stage or writer) else None,
                               controller=control.law if control is not None else None)
        trace = dict(dev.trace)
        if stage is not None:
            trace.update(stage.series())
        if control is not None:
            trace.update(control.series(len(trace["t"])))
        summary = summarize(exp, dev, trace)
        if stage is not None:
            summary.update(stage.summary(trace))
        if control is not None:
            from testbed.control.measures import run_measures

            summary["control"] = {"kind": exp.controller.kind, **control.info, **run_measures(exp, trace)}
        summary["timings"] = {
            "device_loop_s": dev.wall_time,
            "per_physics_step_us": dev.wall_time / max(dev.steps, 1) * 1e6,
            "real_time_factor": float(trace["t"][-1]) / dev.wall_time if dev.wall_time > 0 else None,
            "run_s": time.perf_counter() - started,
        }
        summary = _clean(summary)
        config = _clean(dict(exp.config))
        vers = versions()
        rrd = writer.finish(config=config, summary=summary, versions=vers) if writer is not None else None
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    js = None
    if out is not None:
        summary["timings"]["total_s"] = time.perf_counter() - started
        js = write_json(out / f"{exp.name}.json", {"name": exp.name, "config": config, "summary": summary,
                                                   "versions": vers,
                                                   "recording": rrd.name if rrd is not None else None})
    return RunResult(exp.name, trace, summary, exp, rrd, js)


def run(experiment: Experiment, out_dir: str | Path | None = None, *,
        progress: Callable[[int, int, RunResult], None] | None = None) -> list[RunResult]:
    """Run every run of ``experiment`` (its sweep points, in order); see ``run_one``.

    progress(i, n, result) is called after each run, for a command-line progress line.
    """
    runs = experiment.runs()
    for single in runs:  # resolve every TP model first: a bad model file stops the run before any output
        surrogate_model(single)
    results = []
    for i, single in enumerate(runs):
        result = run_one(single, out_dir)
        results.append(result)
        if progress is not None:
            progress(i + 1, len(runs), result)
    return results
