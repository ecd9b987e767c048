"""Headless experiment runs: execute a plan (``testbed.execution.plan``): device loop, optional TP surrogate
beside it, summary, recording and JSON per run, and a sweep's table.

``run(experiment, out_dir)`` is the Python API behind ``testbed run``: it plans every run (every check before
the first one), builds or loads the TP models, then runs them and returns one ``RunResult`` per run. With an
output folder it writes ``<run>.rrd`` and ``<run>.json`` per run and, for a sweep, ``<name>.csv``; files of
an earlier run of the same name are refused unless ``overwrite``. Nothing is built in the middle of running.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from testbed.execution import metrics as _metrics
from testbed.execution import sampled as _sampled
from testbed.execution.decay import contact_stability
from testbed.execution.experiment import Experiment
from testbed.execution.plan import Plan, RunPlan, plan, prepare
from testbed.execution.stability import exact_loop
from testbed.online import network_surrogate as _network
from testbed.online import pose_surrogate as _pose_surrogate
from testbed.online import surrogate as _surrogate
from testbed.physics import bilateral as _bilateral
from testbed.physics import device as _device
from testbed.physics import device3 as _device3
from testbed.physics import devices3 as _devices3
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics import profiles as _profiles
from testbed.physics import remote3 as _remote3
from testbed.physics.inputs import Step
from testbed.recording import trace as _trace
from testbed.store.provenance import versions, write_atomic, write_json


class Terminated(Exception):
    """A stop was requested (SIGTERM): the run in progress is dropped (its temporary files removed)."""


class _StopRequest:
    """Cooperative stop (``request_stop``, e.g. from a SIGTERM handler): honoured between blocks of a run, where
    nothing is half-done (raising inside the recorder's calls could leave its locks taken); outside a run the
    request raises at once."""

    active = False
    requested = False


def request_stop() -> None:
    """Ask the run in progress to stop at its next block (or raise ``Terminated`` now when none is)."""
    if not _StopRequest.active:
        raise Terminated()
    _StopRequest.requested = True


def clear_stop() -> None:
    """Forget a stop request left by an earlier run (one that came after its last block and nobody honoured):
    called as a sweep starts, when no run is in progress (a request outside a run raises at once)."""
    _StopRequest.requested = False


def stop_requested() -> bool:
    """Whether a stop was requested and not yet honoured (``request_stop`` during a run)."""
    return _StopRequest.requested


def check_stop() -> None:
    """Raise ``Terminated`` if a stop was requested and not yet honoured: between blocks of a run, and after each
    run of a sweep (a request that came after a run's last block, while it wrote its summary and files, is
    honoured before the next run instead of being lost)."""
    if _StopRequest.requested:
        _StopRequest.requested = False
        raise Terminated()


@dataclass(frozen=True)
class RunResult:
    """One run: its name, trace (``trace.Trace``), summary (JSON-able dict), the experiment it ran, the files
    written (None without an output folder), the configuration it recorded, its TP model (or None) and, for a
    packet delay, its packet log (``testbed.network.PacketLog``; ``testbed.recording.record.load_packets`` reads
    it back from the recording)."""

    name: str
    trace: _trace.Trace
    summary: dict[str, Any]
    experiment: Experiment
    recording: Path | None = None
    json_path: Path | None = None
    config: dict[str, Any] | None = None
    model: Any = None
    packets: Any = None  # testbed.network.PacketLog of a packet delay (delay.kind = network, trace), else None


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


def summarize(exp: Experiment, dev: _device.DeviceRun, trace: _trace.Trace, one_axis=None) -> dict[str, Any]:
    """The device part of a run's summary: status, step-response metrics, delay statistics, physics plan. A
    three-axis device's one-axis keys are those of its components along the operator's direction
    (``trace.along``; ``one_axis``: that trace when the caller has it, ``_one_axis``); its ``axes3`` section has
    the vectors."""
    setup = _device3.setup_of(exp.device, exp.environment)
    full, trace = trace, _one_axis(exp, trace) if one_axis is None else one_axis
    t, x = trace["t"], trace["x_device"]
    summary: dict[str, Any] = {
        "name": exp.name,
        "status": "completed" if dev.stopped is None else "stopped",
        "stop_reason": dev.stopped,
        "samples": len(t),
        "simulated_time": float(t[-1]),
        "peak_abs_x": float(np.max(np.abs(x))),
        "peak_abs_f_wall": float(np.max(np.abs(trace["f_wall"]))),
        "delay": {"min": float(np.min(trace["tau"])), "max": float(np.max(trace["tau"])),
                  "mean": float(np.mean(trace["tau"]))},
        "margin": exact_margin(exp),
        "physics": {"integrator": "RK4", "dt": dev.plan.dt, "substeps": dev.plan.substeps, "rule": dev.plan.rule,
                    "delayed": dev.plan.delayed, "buffer_nsample": dev.plan.nsample,
                    "buffer_capacity": dev.plan.capacity,
                    "interp": "zoh" if dev.plan.network else exp.device.interp,  # packets: held samples
                    "delay_resolved": dev.plan.resolved},
    }
    if exp.bilateral and setup is not None:  # a three-axis master and a slave among MuJoCo's obstacles
        del summary["margin"]  # the one-axis loops' margins are not this loop's
        summary["axes3"] = _device3.summary3(setup, exp.plant, exp.delay, full, "mujoco")
        summary["axes3"]["bilateral"] = _remote3.summary(trace, exp.remote)
        # the linear loop's exact roots: free space, and pressed on the plane along its normal
        summary["axes3"]["bilateral"].update(_remote3.exact_roots(exp.plant, exp.remote, setup, exp.delay,
                                                                  exp.delay_forward))
        force = np.linalg.norm(np.asarray(trace["f_contact3"]), axis=1)
        summary["axes3"]["bilateral"]["contact_stability"] = contact_stability(t, force, dev.stopped)
        return summary
    if exp.bilateral:  # the remote side is MuJoCo's slave and wall: their facts, not the spring's step metrics
        channels = _bilateral.plan_channels(exp.delay, exp.delay_forward, exp.remote, exp.device)
        loop = exact_loop(exp)
        summary["bilateral"] = _bilateral.summary(trace, exp.remote, exp.operator, exp.plant, channels, exp.delay,
                                                  exp.delay_forward, dev.stopped,
                                                  gains=(loop.kx, loop.kv + loop.damping), exact_reason=loop.reason)
        # the measured class of a Z-width map's cell (docs/bilateral.md, "Z-width maps")
        summary["bilateral"]["contact_stability"] = contact_stability(t, trace["f_contact"], dev.stopped)
        summary["physics"]["forward_buffer_nsample"] = channels.forward_nsample
        del summary["margin"]  # the margin of the spring loop m s^2 + b s + k e^{-s tau}: not this loop's
    elif isinstance(exp.input, Step) and exp.environment.kind == "spring" and exp.plant.k > 0:
        # the delayed loop's static gain is 1/k at any delay (e^{-s tau} = 1 at s = 0)
        summary["step"] = _metrics.step_response(t, x, step_time=exp.input.time,
                                                 x_final=exp.input.amplitude / exp.plant.k,
                                                 band=exp.run.settling_band, stopped=dev.stopped)
    servo = _sampled.servo_summary(exp, trace)
    if servo is not None:
        summary["servo"] = servo
    if setup is not None:  # a three-axis device (docs/devices.md, "In the loop")
        summary["axes3"] = _device3.summary3(setup, exp.plant, exp.delay, full, exp.environment.kind,
                                             sampled=exp.device.servo(exp.environment) is not None)
        if exp.environment.kind == "spring":  # a pressing run of the workspace map (docs/devices.md, "Stability
            # across the workspace"): classed by the decay of the spring's force along the push
            summary["axes3"]["spring_stability"] = contact_stability(t, trace["f_wall"], dev.stopped)
    return summary


def _one_axis(exp: Experiment, trace: Any) -> Any:
    """The trace the one-axis summaries and the verdict read: a three-axis device's components along the
    operator's direction (``trace.along``), the slider's trace itself."""
    setup = _device3.setup_of(exp.device, exp.environment)
    return trace if setup is None else _trace.along(trace, setup.direction)


#: the unit of every numeric key of a run's summary (key path -> unit; a list's unit is its entries'; the table of
#: definitions is docs/recordings.md, "The summary's keys"). "count": a number of samples, packets, steps or
#: points; "1": a dimensionless ratio or fraction; "-": a label (a seed). ``network_forward`` has ``network``'s keys.
SUMMARY_UNITS: dict[str, str] = {
    "samples": "count", "simulated_time": "s", "peak_abs_x": "m", "peak_abs_f_wall": "N",
    "delay.min": "s", "delay.max": "s", "delay.mean": "s",
    "margin.tau_star": "s", "margin.omega_c": "rad/s", "margin.rightmost": "1/s", "margin.scanned_to": "s",
    "margin.scan_step": "s", "margin.k_max": "N/m", "margin.k_passive": "N/m", "margin.spectral_radius": "1",
    "margin.delay_periods": "periods", "margin.hulin.alpha": "1", "margin.hulin.beta": "1", "margin.hulin.delta": "1",
    "margin.hulin.d": "periods",
    "physics.dt": "s", "physics.substeps": "count", "physics.buffer_nsample": "count",
    "physics.buffer_capacity": "count", "physics.forward_buffer_nsample": "count",
    "step.x_final": "m", "step.overshoot_percent": "%", "step.peak_time": "s", "step.settling_time": "s",
    "step.rise_time": "s",
    "verdict.decay_rate": "1/s",
    "estimator.bias": "s", "estimator.noise": "s", "estimator.quantization": "s", "estimator.filter": "s",
    "estimator.max_abs_error_s": "s",
    "surrogate.vertices": "count", "surrogate.kept": "count", "surrogate.domain": "s",
    "surrogate.forward_domain": "s", "surrogate.clamped": "count", "surrogate.clamped_fraction": "1",
    "surrogate.regime.outside_fraction": "1", "surrogate.regime.outside_time": "s",
    "surrogate.regime.first_outside": "s",
    "surrogate.max_abs_error": "m", "surrogate.l2_error_samples": "m", "surrogate.l2_error_continuous": "m s^1/2",
    "surrogate.rms_error": "m", "surrogate.pose.vertices_per_mode": "count", "surrogate.pose.q1_range": "rad",
    "surrogate.pose.q2_range": "rad", "surrogate.pose.q3_range": "rad",
    "surrogate.pose.frozen.max_abs_error": "m", "surrogate.pose.frozen.rms_error": "m",
    "surrogate.unstable_frozen.tau_lo": "s", "surrogate.unstable_frozen.tau_hi": "s",
    "surrogate.unstable_frozen.max_abscissa": "1/s",
    "control.certified_alpha": "1/s", "control.max_damping": "N s/m",
    "control.decay_rate": "1/s", "control.max_abs_u": "N", "control.rms_u": "N", "control.energy_generated": "J",
    "control.transparency_force_rel_rms": "1", "control.position_error_rms": "m", "control.position_error_max": "m",
    "control.max_drift": "m", "control.final_x": "m", "control.settling_time": "s", "control.static_gain_ratio": "1",
    "control.port_energy_min": "J",
    "stability.decay_rate": "1/s", "stability.fitted_points": "count", "stability.exact_root": "1/s",
    "bilateral.contact.first_time": "s", "bilateral.contact.time_in_contact": "s", "bilateral.contact.peak_force": "N",
    "bilateral.contact.max_penetration": "m", "bilateral.contact.final_penetration": "m",
    "bilateral.contact.final_force": "N", "bilateral.delay_forward.min": "s", "bilateral.delay_forward.max": "s",
    "bilateral.delay_forward.mean": "s", "bilateral.remote_time_constant": "s",
    "bilateral.contact_model.solref": "s, 1", "bilateral.contact_model.impedance": "1",
    "bilateral.decay.ratio": "1", "bilateral.roots_free.rightmost": "1/s", "bilateral.roots_contact.rightmost": "1/s",
    "bilateral.roots_free.unstable_roots": "count", "bilateral.roots_contact.unstable_roots": "count",
    "bilateral.contact_stability.decay_rate": "1/s", "bilateral.contact_stability.late_from": "s",
    "bilateral.contact_stability.window": "s", "bilateral.contact_stability.dead_zone": "1/s",
    "network.period": "s", "network.sent": "count", "network.applied": "count", "network.lost": "count",
    "network.duplicate": "count", "network.late": "count", "network.stale": "count", "network.in_flight": "count",
    "network.loss_fraction": "1", "network.configured_loss": "1", "network.effective_loss": "1",
    "network.one_way_delay.mean": "s", "network.one_way_delay.min": "s", "network.one_way_delay.max": "s",
    "network.seed": "-", "network.rows": "count", "network.clocks.remote_offset": "s",
    "network.clocks.remote_drift_ppm": "ppm", "network.clocks.device_offset": "s",
    "network.clocks.device_drift_ppm": "ppm", "network.deadband.k": "1", "network.deadband.floor": "N",
    "network.deadband.max_interval": "s", "network.deadband.samples": "count", "network.deadband.samples_sent": "count",
    "network.deadband.rate_reduction": "1", "network.deadband.packet_reduction": "1",
    "network.deadband.reference_sent": "count", "network.deadband.reference_applied": "count",
    "network.deadband.force_rel_rms": "1", "network.deadband.force_max_abs_diff": "N",
    "servo.period": "s", "servo.rate": "Hz", "servo.encoder": "m", "servo.velocity_cutoff": "Hz",
    "servo.filter_pole": "1", "servo.force_limit": "N", "servo.coulomb": "N", "servo.compute_delay": "count",
    "servo.virtual_wall.k": "N/m", "servo.virtual_wall.damping": "N s/m", "servo.virtual_wall.x_wall": "m",
    "servo.saturated_ticks": "count", "servo.peak_abs_f_applied": "N", "servo.energy_to_handle": "J",
    "servo.port_energy_min": "J", "servo.wall_energy_min": "J", "servo.counts": "count",
    "servo.growth_factor": "1", "servo.growth_window": "count",
    "servo.contact.first_contact_at": "s", "servo.contact.left_wall_at": "s", "servo.contact.growth_factor": "1",
    "servo.contact.growth_window": "count",
    "axes3.direction": "1", "axes3.final_displacement": "m", "axes3.peak_displacement": "m",
    "axes3.peak_abs_f_remote": "N", "axes3.pose": "rad", "axes3.effective_masses": "kg",
    "axes3.isotropic_tip_force": "N", "axes3.joint_torque_peak_share": "1", "axes3.over_peak_instants": "count",
    "axes3.bilateral.contact.first_time": "s", "axes3.bilateral.contact.time_in_contact": "s",
    "axes3.bilateral.contact.peak_force": "N", "axes3.bilateral.contact.final_force": "N",
    "axes3.bilateral.contact.final_force_vector": "N",
    "axes3.bilateral.slave_final_displacement": "m", "axes3.bilateral.contact_stability.decay_rate": "1/s",
    "axes3.bilateral.contact_stability.late_from": "s", "axes3.bilateral.contact_stability.window": "s",
    "axes3.bilateral.contact_stability.dead_zone": "1/s",
    "axes3.bilateral.roots_free.rightmost": "1/s", "axes3.bilateral.roots_free.split.masses": "kg",
    "axes3.bilateral.roots_contact.plane.rightmost": "1/s", "axes3.bilateral.roots_contact.plane.split.masses": "kg",
    "axes3.bilateral.roots_contact.plane.normal": "1",
    "axes3.spring_stability.decay_rate": "1/s", "axes3.spring_stability.late_from": "s",
    "axes3.spring_stability.window": "s", "axes3.spring_stability.dead_zone": "1/s",
    "axes3.linearized.tau": "s", "axes3.linearized.rightmost_real": "1/s", "axes3.linearized.rightmost_imag": "rad/s",
    "timings.device_loop_s": "s", "timings.per_physics_step_us": "us", "timings.real_time_factor": "1",
    "timings.run_s": "s", "timings.total_s": "s",
    "live.period_s": "s", "live.lateness_p50_s": "s", "live.lateness_p99_s": "s", "live.lateness_max_s": "s",
    "live.missed": "count", "live.stale_ticks": "count", "live.stale_after_s": "s", "live.max_misses": "count",
    "live.longest_miss_run": "count", "live.samples_sent": "count", "live.forces_sent": "count",
    "live.forces_received": "count", "live.work_p50_s": "s", "live.work_p99_s": "s",
}


def unit_of(path: str) -> str | None:
    """The unit of a summary key path (``SUMMARY_UNITS``; ``network_forward.*`` as ``network.*``), or None."""
    if path.startswith("network_forward."):
        path = "network." + path[len("network_forward."):]
    return SUMMARY_UNITS.get(path)


def numeric_paths(summary: Any, prefix: str = "") -> list[str]:
    """The key paths of a summary's numeric values (numbers and lists of numbers; booleans are no numbers)."""
    if isinstance(summary, dict):
        return [p for k, v in summary.items() if k != "units"
                for p in numeric_paths(v, f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(summary, (list, tuple)):
        return [prefix] if any(numeric_paths(v, prefix) for v in summary) else []
    if isinstance(summary, (int, float, np.integer, np.floating)) and not isinstance(summary, (bool, np.bool_)):
        return [prefix]
    return []


def summary_units(summary: dict[str, Any]) -> dict[str, str]:
    """The summary's ``units`` map: every numeric key path it holds -> its unit (a key without one: "?", which
    tests/test_verify_kinds.py refuses)."""
    return {path: unit_of(path) or "?" for path in numeric_paths(summary)}


def run_verdict(exp: Experiment, trace: _trace.Trace, stopped: str | None,
                contact: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run's measured stability class (``decay.CLASSES``), the first word of its console line: ``class``,
    ``reason``, ``decay_rate`` (1/s, negative decaying, or None) and ``judged_on`` (the series judged). In order:
    a stopped run (|x| past ``device.position_bound``) is unstable (diverged); a bilateral run in contact is
    classed by its contact force (``contact``, ``decay.contact_stability``); a bilateral run without contact is
    undecided (its free-space drift has no decay: ``testbed bilateral-roots`` gives the exact class); a run that is
    not a step into the spring never settles to a known value (undecided); else the decay rate of |x - x_final|
    at its peaks after the step (``stability.peak_decay_rate``, Theil-Sen; x_final = F / k, exact at any delay
    without a controller or with damping injection, else the mean x over the run's last tenth) against the dead
    zone of ``decay.CLASSIFIER`` (+-0.5 1/s): below stable, above unstable, inside undecided; a response that fell
    below 1e-9 |x_final| too fast for a fit and stayed there is stable (settled)."""
    from testbed.execution.decay import CLASSIFIER
    from testbed.execution.stability import decayed_below, peak_decay_rate

    out: dict[str, Any] = {"class": "undecided", "reason": None, "decay_rate": None, "judged_on": "x_device"}
    if stopped is not None:
        return {**out, "class": "unstable", "reason": "diverged"}
    if contact is not None:
        if contact.get("reason") == "no contact":
            exact = ("the summary's axes3.bilateral.roots_free" if exp.device.model != "slider"
                     else "testbed bilateral-roots")
            return {**out, "reason": f"no contact: the free-space loop drifts, no decay to judge; {exact} gives the "
                                     "exact class", "judged_on": "f_contact"}
        return {**out, "class": contact["class"], "reason": contact["reason"], "decay_rate": contact["decay_rate"],
                "judged_on": "f_contact"}
    sampled_final = _sampled.settle_position(exp) if exp.device.servo(exp.environment) is not None else None
    if sampled_final is None and not (isinstance(exp.input, Step) and exp.environment.kind == "spring"
                                      and exp.plant.k > 0):
        from testbed.physics.inputs import KINDS

        kind = next((k for k, cls in KINDS.items() if isinstance(exp.input, cls)), "operator's")
        what = f"the {kind} input does not settle" if not isinstance(exp.input, Step) else "no spring to settle on"
        return {**out, "reason": f"bounded; {what}: no decay to judge"}
    assert isinstance(exp.input, Step)  # settle_position is None for other inputs
    t, x = trace["t"], trace["x_device"]
    if sampled_final is not None and (exp.controller is None or exp.controller.kind in ("none", "damping")):
        x_final = sampled_final
    elif exp.controller is None or exp.controller.kind in ("none", "damping"):
        x_final = exp.input.amplitude / exp.plant.k
    else:
        x_final = float(np.mean(x[-max(len(x) // 10, 1):]))
    start, floor = exp.input.time + 0.02, 1e-9
    rate, _, why = peak_decay_rate(t, x, x_final, start, floor)
    if rate is None:
        if x_final != 0 and decayed_below(t, x, x_final, start, floor):
            return {**out, "class": "stable", "reason": "settled below 1e-9 |x_final|"}
        return {**out, "reason": f"no decay rate: {why}"}
    if rate < -CLASSIFIER.dead_zone:
        return {**out, "class": "stable", "reason": "decaying", "decay_rate": rate}
    if rate > CLASSIFIER.dead_zone:
        return {**out, "class": "unstable", "reason": "growing", "decay_rate": rate}
    return {**out, "reason": f"dead zone: |decay rate| <= {CLASSIFIER.dead_zone:g} 1/s", "decay_rate": rate}
def exact_margin(exp: Experiment) -> dict[str, Any]:
    """The summary's ``margin``: that of the loop the run runs, its controller included
    (``execution.stability.margin_summary``), or why there is no exact one; never the loop without its controller."""
    from testbed.execution.stability import margin_summary

    return {} if exp.bilateral else margin_summary(exp)  # (a three-axis bilateral run: none, summarize)


def warn_late_delay(exp: Experiment) -> str | None:
    """The one warning line of a run whose delay is never shorter than its duration (nothing arrives), else None."""
    lo = min(float(p.lo) for p in (exp.delay, exp.delay_forward) if p is not None)
    if lo < exp.duration:
        return None
    return (f"warning: {exp.name}: the delay (at least {lo:g} s) is not shorter than the run's duration "
            f"{exp.duration:g} s: nothing arrives through it")


def _scene_geometry(exp: Experiment, plan_: _device.PhysicsPlan) -> dict:
    """Handle and wall boxes for the 3D view, from the compiled scene (m)."""
    if exp.device.model != "slider":  # a three-axis device: its scene's own geoms, moved by the recorded joints
        setup = _device3.setup_of(exp.device, exp.environment)
        assert setup is not None
        start = _device3.phantom_rest_tip(setup.pose) if setup.model == "phantom_premium_1_5" else np.zeros(3)
        if exp.bilateral:
            channels = _bilateral.plan_channels(exp.delay, exp.delay_forward, exp.remote, exp.device)
            return {"bodies": _remote3.scene_view(exp.plant, exp.remote, setup, channels), "tip_start": start.tolist()}
        return {"bodies": _device3.scene_view(exp.plant, exp.environment, setup), "tip_start": start.tolist()}
    if exp.bilateral:  # the remote wall is MuJoCo's own, on the remote side: the device's drawn wall is left out
        channels = _bilateral.plan_channels(exp.delay, exp.delay_forward, exp.remote, exp.device)
        model = _bilateral.build_model(exp.plant, exp.remote, exp.operator, channels, interp=exp.device.interp,
                                       scene=exp.remote_scene)
        return {"handle_half_size": _boxes(model)["handle_half_size"], **_bilateral.scene_geometry(model)}
    # the compiled scene the loop itself uses, read, not copied (no second compile), its boxes computed once
    plain = exp.controller is None or exp.controller.kind == "none"
    model = _device.loop_scene(exp.plant, exp.environment, exp.device, plan_, exp.duration, plain)
    return dict(_boxes_of_loop_scene(model))


def _boxes(model) -> dict:
    """The handle's and the wall's boxes of a compiled one-axis scene (m)."""
    import mujoco

    data = mujoco.MjData(model)  # (0.5 ms: the scene's delay and sensor histories)
    mujoco.mj_kinematics(model, data)
    return {"handle_half_size": model.geom("handle").size.tolist(), "wall_center": data.geom("wall").xpos.tolist(),
            "wall_half_size": model.geom("wall").size.tolist()}


#: ``_boxes`` per compiled scene of the device loop's cache (``device.loop_scene``), which it keeps alive
_boxes_of_loop_scene = functools.lru_cache(maxsize=16)(_boxes)


class _SurrogateStage:
    """The surrogate beside the device: tau_hat for the whole run up front (the estimator is a function of the
    delay path), then each block of the device loop advanced and compared as it completes (lockstep at the
    control rate, block by block). A surrogate that diverges (|x| past ``device.position_bound`` or not finite)
    is stopped like the device: its series are NaN from there on, its status and reason say why."""

    def __init__(self, exp: Experiment, model, physics: _device.PhysicsPlan) -> None:
        self.exp, self.model = exp, model
        dt = exp.device.control_dt
        t = _device.control_times(exp.duration, dt)
        self.tau_hat = self.rate_hat = self.tau_f_hat = self.network = self.online = None
        self.window = 0.0
        self.x = None
        self.clamped = 0
        self.stopped: str | None = None
        self.parts: list[dict[str, np.ndarray]] = []
        self.memo: dict = {}  # the last block's transitions (surrogate.transitions): a constant delay's, computed once
        assert exp.estimator is not None  # every caller builds this stage only for an experiment with an estimator
        if getattr(exp.delay, "decided_by_run", False):
            # a deadband: the ages are known only as the loop runs, tau_hat follows them instant by instant (the
            # experiment refuses a surrogate beside it: there is no model to schedule)
            self.online = exp.estimator.online(len(t), physics.dt, dt, link=exp.delay)
            return
        tau = exp.delay.sample(t, dt)
        link = exp.delay if getattr(exp.delay, "network", False) else None  # packets: stamps read on the clocks
        self.tau_hat = exp.estimator.estimate(t, tau, physics.dt, dt, link=link)
        # a model scheduled by the delay and its rate (tpmodel.RateTPModel) is fed the estimated rate too
        self.rate_hat = (exp.estimator.estimate_rate(t, tau, physics.dt, dt, link=link)
                         if hasattr(model, "rate_grid") else None)
        # a model that follows packets (tpmodel.NetworkTPModel) is driven by the receiver's arrivals and ages
        self.network = (_network.run_schedule(exp.delay, exp.estimator, len(t), dt, physics.substeps)
                        if hasattr(model, "jump_vertices") else None)
        # a model of the bilateral loop (tpmodel.BilateralTPModel) is scheduled by the forward delay too, estimated
        # by the same estimator from the forward stream (docs/bilateral.md, "The TP model of the bilateral loop")
        if hasattr(model, "forward_grid"):
            forward = exp.delay_forward.sample(t, dt) if exp.delay_forward is not None else np.zeros_like(t)
            forward_link = exp.delay_forward if getattr(exp.delay_forward, "network", False) else None
            self.tau_f_hat = exp.estimator.estimate(t, forward, physics.dt, dt, link=forward_link)

    def _advance(self, block: dict[str, np.ndarray], tau_hat: np.ndarray, rate_hat: np.ndarray | None = None,
                 tau_f_hat: np.ndarray | None = None) -> dict[str, np.ndarray]:
        n, R = len(block["t"]), self.model.n_vertices
        if self.stopped is not None:
            return {"x_surrogate": np.full(n, np.nan), "error_x": np.full(n, np.nan),
                    "weights": np.full((n, R), np.nan)}
        with np.errstate(over="ignore", invalid="ignore"):
            if self.network is not None:
                k0, sub = round(block["t"][0] / self.exp.device.control_dt), self.network.substeps
                schedule = self.network.schedule[k0 * sub:(k0 + n) * sub]
                held = _network.simulate(self.model, block["f_operator"], schedule, self.exp.device.control_dt,
                                         substeps=sub, x0=self.x, window0=self.window)
                self.window = held.window_end
                sim: Any = held
            elif hasattr(self.model, "vertex_counts"):  # the PHANToM's, scheduled by the delay and the measured pose
                sim = _pose_surrogate.simulate(self.model, block["f_operator"], tau_hat, block["joint_angles"],
                                               self.exp.device.control_dt, self.x)
            else:
                sim = _surrogate.simulate(self.model, block["f_operator"], tau_hat, self.exp.device.control_dt,
                                          self.x, rate_hat, tau_f_hat, self.memo)
        y, weights = np.array(sim.y), np.array(sim.weights)
        bound = self.exp.device.position_bound
        size = np.linalg.norm(y, axis=1) if y.ndim == 2 else np.abs(y)  # three axes: the tip's distance
        bad = ~(size < bound)
        if bad.any():
            k = int(np.argmax(bad))
            value = size[k]
            what = "not finite" if not math.isfinite(value) else f"|x| = {abs(value):.3g} m"
            self.stopped = (f"surrogate stopped at t = {block['t'][k]:.3f} s: {what} passed device.position_bound "
                            f"= {bound:g} m (the TP model diverges)")
            y[k:], weights[k:] = np.nan, np.nan
        self.x, self.clamped = sim.x_end, self.clamped + sim.clamped
        return {"x_surrogate": y, "error_x": block["x_device"] - y, "weights": weights}

    def __call__(self, block: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        k0 = round(block["t"][0] / self.exp.device.control_dt) if len(block["t"]) else 0
        if self.online is not None:  # the values the loop's controller used, or computed now from the ages
            at = self.online.at
            tau_hat = np.array([at(k0 + j, tau) for j, tau in enumerate(block["tau"].tolist())])
        else:
            assert self.tau_hat is not None  # __init__ estimates it up front whenever the run does not decide it
            tau_hat = self.tau_hat[k0:k0 + len(block["t"])]
        added: dict[str, np.ndarray] = {"tau_hat": tau_hat}
        rate_hat = None
        if self.rate_hat is not None:
            rate_hat = added["rate_hat"] = self.rate_hat[k0:k0 + len(block["t"])]
        tau_f_hat = None
        if self.tau_f_hat is not None:
            tau_f_hat = added["tau_forward_hat"] = self.tau_f_hat[k0:k0 + len(block["t"])]
        if self.model is not None:
            added.update(self._advance(block, tau_hat, rate_hat, tau_f_hat))
        self.parts.append({k: np.array(v) for k, v in added.items()})
        return {**block, **added}

    def series(self) -> dict[str, np.ndarray]:
        return _trace.concatenate(self.parts)

    def summary(self, trace: _trace.Trace, model_plan) -> dict[str, Any]:
        est = {**{f: getattr(self.exp.estimator, f) for f in ("kind", "bias", "noise", "quantization", "filter")},
               "max_abs_error_s": float(np.max(np.abs(trace["tau_hat"] - trace["tau"])))}
        out: dict[str, Any] = {"estimator": est}
        if self.model is not None:
            m = self.model
            error = np.asarray(trace["error_x"])
            norms = _metrics.error_norms(np.linalg.norm(error, axis=1) if error.ndim == 2 else error,
                                         self.exp.device.control_dt)
            if self.stopped is not None:
                norms = {key: None for key in norms}
                norms["undefined_reason"] = "the surrogate was stopped: its error is not defined past the stop"
            out["surrogate"] = {
                "status": "completed" if self.stopped is None else "stopped", "stop_reason": self.stopped,
                "model_hash": m.content_hash, "model_source": model_plan.source, "model_path": str(model_plan.path),
                "hull": m.hull, "vertices": m.n_vertices, "kept": m.kept,
                "domain": list(m.domain), "clamped": self.clamped,
                **({"forward_domain": list(m.forward_domain)} if hasattr(m, "forward_domain") else {}),
                "clamped_fraction": self.clamped / max(len(trace["t"]), 1),
                "linearized_for": model_plan.linearized_for, "mismatches": list(model_plan.mismatches),
                "unstable_frozen": (dict(zip(("tau_lo", "tau_hi", "max_abscissa"), model_plan.unstable, strict=True))
                                    if model_plan.unstable is not None else None),
                **norms,
            }
            if hasattr(m, "vertex_counts") and self.stopped is None:  # beside the per-pose model of the start pose
                out["surrogate"]["pose"] = _pose_surrogate.pose_summary(m, trace, self.exp.device.control_dt)
            if "f_contact" in trace:  # a bilateral model built for one regime, the run in the other: it says so
                regime = _surrogate.contact_regime(m, trace["t"], trace["f_contact"], trace["x_remote"],
                                                   self.exp.remote.wall_x)
                if regime is not None:
                    out["surrogate"]["regime"] = regime
        return out


def replay_surrogate(result: RunResult, model, estimator=None) -> dict[str, Any]:
    """Another TP model beside a finished run's device, fed exactly as the run's own surrogate is (the same
    ``_SurrogateStage``: tau_hat, the rate, or a network model's receiver schedule, from the run's experiment and
    its physics plan, ``estimator`` defaulting to the run's). The device does not depend on the surrogate beside
    it (the surrogate is open loop), so this is what a run with ``model`` as its surrogate would give, without
    running the device again: ``x_surrogate``, ``error_x`` (m, at the control instants), ``weights``,
    ``clamped`` (count) and ``stopped`` (None, or why the surrogate was stopped). Delays outside the model's
    domain are clamped and counted, whatever the run's ``surrogate.clamp``."""
    import dataclasses
    import warnings

    from testbed.tp.tpmodel import DomainWarning

    exp = result.experiment
    if estimator is not None:
        exp = dataclasses.replace(exp, estimator=estimator)
    if exp.estimator is None:
        raise ValueError(f"{result.name}: no [estimator] to schedule a surrogate with: pass estimator=")
    stage = _SurrogateStage(exp, model, exp.physics_plan())
    tr = result.trace
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DomainWarning)
        out = stage({"t": tr["t"], "f_operator": tr["f_operator"], "x_device": tr["x_device"]})
    return {"x_surrogate": out["x_surrogate"], "error_x": out["error_x"], "weights": out["weights"],
            "clamped": stage.clamped, "stopped": stage.stopped}


class _PacketStage:
    """A packet delay's receiver beside the device loop (the rule itself: ``testbed.network.receiver``): the stamp
    and the arrival of the packet held at each control instant, added to each block as it completes; the packet
    log with every packet's fate, for the recording; the counts, for the summary."""

    KEYS = ("packet_stamp", "packet_arrival")

    def __init__(self, exp: Experiment, physics: _device.PhysicsPlan, link=None, delay: Any = None) -> None:
        self.exp, self.physics, self.link = exp, physics, link
        # a packet kind (``network`` or ``trace``): the backward stream's, or ``delay`` (the forward stream's)
        self.delay: Any = cast(Any, exp.delay if delay is None else delay)
        self.reception: Any = None
        if link is None:
            self._receive(self.delay)

    def _receive(self, delay) -> None:
        n = round(self.exp.duration / self.exp.device.control_dt)
        sub = self.physics.substeps
        self.reception = delay.reception(self.physics.dt, n * sub)
        held = self.reception.held[::sub]
        self.stamp = np.where(held >= 0, self.reception.held_stamp()[::sub], np.nan)
        self.arrival = self.reception.held_arrival()[::sub]

    def decided(self, exp: Experiment) -> None:
        """After a deadband's run: the experiment whose delay holds the samples sent (``LiveLink.decided``); the log,
        the fates and the counts are then its packets'."""
        self.exp, self.delay = exp, cast(Any, exp.delay)
        self._receive(self.delay)

    def __call__(self, block: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not len(block["t"]):
            return block
        k0 = round(block["t"][0] / self.exp.device.control_dt)
        k1 = k0 + len(block["t"])
        if self.reception is None:  # a deadband's run in progress: what its receiver held at the instants
            sub = self.physics.substeps
            return {**block, "packet_stamp": self.link.stamps[k0 * sub:k1 * sub:sub],
                    "packet_arrival": self.link.arrivals[k0 * sub:k1 * sub:sub]}
        return {**block, "packet_stamp": self.stamp[k0:k1], "packet_arrival": self.arrival[k0:k1]}

    def series(self, count: int) -> dict[str, np.ndarray]:
        return {"packet_stamp": self.stamp[:count].copy(), "packet_arrival": self.arrival[:count].copy()}

    def packets(self) -> dict[str, np.ndarray]:
        """The log and the fates, by ``trace.PACKET_SERIES`` name."""
        r = self.reception
        return {"send": r.log.send, "arrival": r.log.arrival, "stamp": r.stamp, "duplicate": r.log.duplicate,
                "sequence": r.log.sequence, "fate": r.fate}

    def summary(self) -> dict[str, Any]:
        delay = self.delay
        log = self.reception.log
        counts = self.reception.counts()
        arrived = log.delay[~log.lost]
        out: dict[str, Any] = {"kind": "network" if isinstance(delay, _profiles.Network) else "trace",
                               "period": delay.period, **counts,
                               "loss_fraction": counts["lost"] / max(counts["sent"], 1),
                               "one_way_delay": {"mean": float(np.mean(arrived)) if len(arrived) else None,
                                                 "min": float(np.min(arrived)) if len(arrived) else None,
                                                 "max": float(np.max(arrived)) if len(arrived) else None}}
        if isinstance(delay, _profiles.Network):
            netem = delay.channel().netem
            out.update(netem=netem.text, order=delay.order, seed=netem.seed if netem.seed is not None else delay.seed,
                       configured_loss=netem.loss_rate(),
                       effective_loss=netem.effective_loss_rate())  # what netem's generator really loses
        else:
            measured = delay.measured()
            out.update(file=delay.file, content_hash=measured.content_hash, rows=len(measured),
                       loop=delay.loop)
        remote, device = delay.clocks()
        out["clocks"] = {"remote_offset": remote.offset, "remote_drift_ppm": remote.drift,
                         "device_offset": device.offset, "device_drift_ppm": device.drift}
        rule = delay.deadband_rule()
        if rule is not None:
            mask = delay.sent_mask()
            offered, sent = delay.opportunities(), int(np.count_nonzero(mask))
            out["deadband"] = {"kind": delay.deadband, "k": rule.k, "floor": rule.floor,
                               "max_interval": rule.max_interval, "samples": offered, "samples_sent": sent,
                               "rate_reduction": 1.0 - sent / max(offered, 1)}
        return out


def felt_force(trace) -> np.ndarray:
    """The force the operator feels at the control instants (N): the delayed remote force minus the local
    controller's (``control_measures``' F_felt = F_d - u)."""
    u = trace.get("u_control") if hasattr(trace, "get") else None
    return np.asarray(trace["f_wall"]) - (np.asarray(u) if u is not None else 0.0)


def deadband_reference(run_plan: RunPlan, trace, network: dict[str, Any]) -> dict[str, Any]:
    """A deadband's run against the same run without it (``delay.deadband = "off"``: the same channel, seed,
    controller and input, every sample sent; simulated here, nothing recorded): the reference's packets sent and
    applied, the packet-rate reduction against them, and the felt-force error ``force_rel_rms`` =
    RMS(F_felt - F_felt,ref) / RMS(F_felt,ref) (and its largest size, N) over the control instants both ran."""
    exp = run_plan.experiment
    delay: Any = exp.delay
    off = dataclasses.replace(exp, delay=dataclasses.replace(delay, deadband="off", sent=None))
    physics = _device.plan_physics(off.delay, off.environment, off.device)
    stage = _SurrogateStage(off, None, physics) if off.estimator is not None else None
    control = _controller(off, physics, stage)
    dev = _device.simulate(off.plant, off.environment, off.device, off.delay, off.input, off.duration,
                           controller=control.law if control is not None else None)
    ref = dict(dev.trace)
    if control is not None:
        ref.update(control.series(len(ref["t"])))
    steps = round(off.duration / off.device.control_dt) * physics.substeps
    counts = cast(Any, off.delay).reception(physics.dt, steps).counts()
    n = min(len(ref["t"]), len(trace["t"]))
    felt, felt_ref = felt_force(trace)[:n], felt_force(ref)[:n]
    rms_ref = float(np.sqrt(np.mean(felt_ref ** 2))) if n else 0.0
    diff = felt - felt_ref
    sent = int(network["sent"])
    return {"reference_sent": int(counts["sent"]), "reference_applied": int(counts["applied"]),
            "packet_reduction": 1.0 - sent / max(int(counts["sent"]), 1),
            "force_rel_rms": float(np.sqrt(np.mean(diff ** 2))) / rms_ref if rms_ref > 0 else None,
            "force_max_abs_diff": float(np.max(np.abs(diff))) if n else None,
            "reference_stopped": dev.stopped}


def packet_table(run_plan: RunPlan, result: RunResult | None = None) -> dict[str, np.ndarray] | None:
    """A planned run's packet log and fates by ``trace.PACKET_SERIES`` name (what its recording stores), or None
    when its delay is no packet stream: from the seeded channel (or the trace) alone, no physics; a deadband's,
    whose packets the run decides, from the ``result`` of that run (ValueError without one)."""
    exp = run_plan.experiment
    if not getattr(exp.delay, "network", False):
        return None
    if getattr(exp.delay, "decided_by_run", False):
        if result is None:
            raise ValueError("packet_table: a deadband's packets are decided by its run: give its result")
        exp = result.experiment
    return _PacketStage(exp, run_plan.physics).packets()


def _keys(run_plan: RunPlan, stage: _SurrogateStage | None, control=None, packets=None) -> set[str]:
    keys = set(_trace.DEVICE)
    if packets is not None:
        keys |= set(_PacketStage.KEYS)
    if stage is not None:
        keys.add("tau_hat")
        if stage.tau_f_hat is not None:
            keys.add("tau_forward_hat")
        if stage.rate_hat is not None:
            keys.add("rate_hat")
        if stage.model is not None:
            keys |= {"x_surrogate", "error_x", "weights"}
    if control is not None:
        keys |= control.keys()
    if run_plan.experiment.bilateral and run_plan.experiment.device.model == "slider":
        keys |= set(_bilateral.REMOTE_SERIES)
    if run_plan.experiment.device.model != "slider":
        keys |= set(_remote3.SERIES) if run_plan.experiment.bilateral else set()
        if run_plan.experiment.device.model == "phantom_premium_1_5":
            keys |= set(_device3.PHANTOM_SERIES)
            if run_plan.experiment.device.servo(run_plan.experiment.environment) is not None:
                keys |= {"joint_counts", "motor_current"}
        elif _devices3.is_device_file(run_plan.experiment.device.model):
            keys.add("joint_positions")
    return keys


def _controller(exp: Experiment, physics: _device.PhysicsPlan, stage):
    """The run's local controller (testbed.control.laws), or None without one (or with kind = "none")."""
    if exp.controller is None or exp.controller.kind == "none":
        return None
    from testbed.control.laws import build

    n = len(_device.control_times(exp.duration, exp.device.control_dt)) - 1
    return build(exp.controller, n, exp.device.control_dt, physics.dt, stage.tau_hat if stage is not None else None,
                 mass=exp.plant.m, online=stage.online if stage is not None else None)


def _execute(run_plan: RunPlan, out: Path | None, stage, config: dict, started: float, control=None,
             packets: _PacketStage | None = None):
    """The device loop with the surrogate beside it, streamed into the recording: (summary, trace, recording
    path or None, versions). A failure or a stop request aborts the recording (nothing left on disk)."""
    exp, physics = run_plan.experiment, run_plan.physics
    writer = None
    try:
        check_stop()
        if out is not None and exp.output.record:
            from testbed.recording import record as _record  # here: an unrecorded run never imports Rerun

            out.mkdir(parents=True, exist_ok=True)
            writer = _record.RecordingWriter(out / f"{exp.name}.rrd", name=exp.name,
                                             control_dt=exp.device.control_dt,
                                             keys=_keys(run_plan, stage, control, packets),
                                             scene=_scene_geometry(exp, physics) if exp.output.scene else None)

        def on_block(block):
            check_stop()
            if packets is not None:
                block = packets(block)
            if control is not None:
                block = control.block(block, exp.device.control_dt)
            if stage is not None:
                block = stage(block)
            if writer is not None:
                writer.send(block)

        if exp.bilateral and exp.device.model != "slider":
            dev = _remote3.simulate(exp.plant, exp.remote, exp.device, exp.delay, exp.delay_forward, exp.input,
                                    exp.duration, on_block=on_block)
        elif exp.bilateral:
            dev = _bilateral.simulate(exp.plant, exp.remote, exp.operator, exp.device, exp.delay, exp.delay_forward,
                                      exp.input, exp.duration, scene=exp.remote_scene, on_block=on_block,
                                      controller=control.law if control is not None else None)
        elif exp.device.model != "slider" and exp.device.servo(exp.environment) is not None:
            from testbed.physics.servo3 import simulate_servo3

            dev = simulate_servo3(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration,
                                  on_block=on_block)
        elif exp.device.model != "slider":
            dev = _device3.simulate3(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration,
                                     on_block=on_block)
        else:
            dev = _device.simulate(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration,
                                   on_block=on_block, controller=control.law if control is not None else None,
                                   live=packets.link if packets is not None else None)
        check_stop()
        if writer is not None:  # the trace's columns to Rerun's threads, encoded while the summary is computed
            writer.send_queued()
        if dev.link is not None:  # a deadband: from here on the experiment's delay holds the samples it sent
            exp = dataclasses.replace(exp, delay=dev.link.decided())
            assert packets is not None
            packets.decided(exp)
        series = {**dev.trace, **(stage.series() if stage is not None else {})}
        if control is not None:
            series.update(control.series(len(dev.trace["t"])))
        if packets is not None:
            series.update(packets.series(len(dev.trace["t"])))
        trace = _trace.Trace.of(series)
        one_axis = _one_axis(exp, trace)
        summary = _mujoco_warnings.mark(summarize(exp, dev, trace, one_axis))  # "diverged" where MuJoCo reset its state
        if stage is not None:
            summary.update(stage.summary(trace, run_plan.model))
        if control is not None:
            from testbed.execution.control_measures import bilateral_measures, run_measures

            measures = bilateral_measures(exp, trace) if exp.bilateral else run_measures(exp, trace)
            summary["control"] = {"kind": exp.controller.kind, **control.info, **measures}
        if exp.stability is not None:  # [stability]: the decay rate measured beside the exact rightmost root
            from testbed.execution.stability import stability_measures

            summary["stability"] = stability_measures(exp, trace["t"], trace["x_device"])
        summary["verdict"] = run_verdict(exp, one_axis, dev.stopped,
                                         (summary.get("bilateral") or (summary.get("axes3") or {}).get("bilateral")
                                          or {}).get("contact_stability"))
        if packets is not None:
            summary["network"] = packets.summary()
            if "deadband" in summary["network"]:  # the felt force against the same run without the deadband
                summary["network"]["deadband"].update(deadband_reference(run_plan, trace, summary["network"]))
        if getattr(exp.delay_forward, "network", False):  # the forward stream's packets: its counts and channel
            summary["network_forward"] = _PacketStage(exp, run_plan.physics, delay=exp.delay_forward).summary()
        summary["timings"] = {
            "device_loop_s": dev.wall_time,
            "per_physics_step_us": dev.wall_time / max(dev.steps, 1) * 1e6,
            "real_time_factor": float(trace["t"][-1]) / dev.wall_time if dev.wall_time > 0 else None,
            "run_s": time.perf_counter() - started,
        }
        summary = _clean(summary)
        summary["units"] = summary_units(summary)
        vers = versions()
        if writer is not None and packets is not None:
            writer.send_packets(packets.packets())
        rrd = writer.finish(config=config, summary=summary, versions=vers) if writer is not None else None
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    return summary, trace, rrd, vers, exp


def run_one(run_plan: RunPlan | Experiment, out_dir: str | Path | None = None, *, model=None,
            overwrite: bool = False) -> RunResult:
    """Run one planned run and write its files into ``out_dir`` if given.

    run_plan: a ``RunPlan`` (from ``plan``), or a single-run experiment (planned here); model: its TP model
    (default: loaded, or built when the plan says so). The recording is streamed while the device loop runs
    (Rerun encodes and writes on its own threads), then completed with the summary and renamed into place; the
    JSON is written last, atomically too.
    """
    loaded: dict = {}  # the TP model the planning read: not read again
    if isinstance(run_plan, Experiment):
        if run_plan.sweep:
            raise ValueError("run_one takes a single run: use run() or experiment.runs() for a sweep")
        planned = plan(run_plan, out_dir, overwrite=overwrite)
        (run_plan,), loaded = planned.runs, planned.loaded
    exp = run_plan.experiment
    if run_plan.model is not None and model is None:
        model = next(iter(prepare(Plan((run_plan,), loaded=loaded)).values()))
    started = time.perf_counter()
    late = warn_late_delay(exp)
    if late is not None:
        print(late, file=sys.stderr)
    out = Path(out_dir) if out_dir is not None else None
    stage = _SurrogateStage(exp, model, run_plan.physics) if exp.estimator is not None else None
    control = _controller(exp, run_plan.physics, stage)
    packets = None
    if getattr(exp.delay, "network", False):
        physics = run_plan.physics
        delay: Any = exp.delay
        link = (delay.live(physics.dt, round(exp.duration / exp.device.control_dt) * physics.substeps,
                           _device.sampling_steps(delay, physics, exp.device.control_dt))
                if delay.decided_by_run else None)  # a deadband: the packets the loop decides, as it runs
        packets = _PacketStage(exp, physics, link)
    config = _clean(run_plan.config)
    # a stop request now waits for the next block, where the recording is aborted; after the last block, until the
    # JSON is in place, it waits for the run's end (``check_stop`` after the run): the run ends whole
    _StopRequest.active = True
    try:
        with _mujoco_warnings.recording():  # MuJoCo's warnings into the summary, none into MUJOCO_LOG.TXT
            summary, trace, rrd, vers, exp = _execute(run_plan, out, stage, config, started, control, packets)
        _warn_regime(exp.name, summary)
        js = None
        if out is not None:
            summary["timings"]["total_s"] = time.perf_counter() - started
            summary["units"]["timings.total_s"] = "s"
            js = write_json(out / f"{exp.name}.json", {"name": exp.name, "config": config, "summary": summary,
                                                       "versions": vers,
                                                       "recording": rrd.name if rrd is not None else None})
    finally:
        _StopRequest.active = False
    return RunResult(exp.name, trace, summary, exp, rrd, js, config, model,
                     packets.reception.log if packets is not None else None)


def _warn_regime(name: str, summary: dict[str, Any]) -> None:
    """One line on stderr for a run whose surrogate's model was built for a regime the run left (the summary's
    ``surrogate.regime.warning``), once per run, from wherever the run runs (a worker's stderr is the terminal's)."""
    warning = ((summary.get("surrogate") or {}).get("regime") or {}).get("warning")
    if warning:
        print(f"testbed: warning: {name}: {warning}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------- sweep table

#: step metrics and error norms in a sweep's table, in column order
STEP_COLUMNS = ("overshoot_percent", "peak_time", "settling_time", "rise_time")
ERROR_COLUMNS = ("max_abs_error", "l2_error_samples", "l2_error_continuous", "rms_error")


def sweep_rows(sweep_keys: tuple[str, ...], results: list[RunResult]) -> list[dict[str, Any]]:
    """One row per run: its name, the swept values, status (and the surrogate's), step metrics (s, %), error
    norms (m), and why a metric is undefined (empty when all are defined)."""
    rows = []
    for r in results:
        s = r.summary
        row: dict[str, Any] = {"run": r.name}
        for key in sweep_keys:
            if key == "replicate":  # [sweep] replicates: the index is in the run's name, not in its configuration
                row[key] = int(r.name.rpartition("__replicate=")[2])
                continue
            node: Any = r.experiment.config
            for part in key.split("."):
                node = node.get(part) if isinstance(node, dict) else None
            row[key] = node
        row["status"] = s["status"]
        sur = s.get("surrogate") or {}
        row["surrogate_status"] = sur.get("status", "")
        step = s.get("step") or {}
        for key in STEP_COLUMNS:
            row[key] = step.get(key)
        for key in ERROR_COLUMNS:
            row[key] = sur.get(key)
        reasons = [text for text in (step.get("undefined_reason"), sur.get("undefined_reason"), s.get("stop_reason"))
                   if text]
        row["undefined_reason"] = "; ".join(dict.fromkeys(reasons))
        rows.append(row)
    return rows


def sweep_csv(rows: list[dict[str, Any]]) -> str:
    """The rows as CSV text; undefined values are empty cells."""
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else f"{v:.6g}" if isinstance(v, float) else v)
                             for k, v in row.items()})
    return buffer.getvalue()


def sweep_table(rows: list[dict[str, Any]]) -> str:
    """The rows as an aligned text table for a terminal; undefined values are "-" (the reason is its column)."""
    if not rows:
        return ""
    keys = [k for k in rows[0] if k != "run"]
    cells = [[("-" if r[k] is None or r[k] == "" else f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]))
              for k in keys] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    lines = ["  ".join(k.ljust(w) for k, w in zip(keys, widths, strict=True))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(line.rstrip() for line in lines)


# ------------------------------------------------------------------------------------------------- run


def run(experiment: Experiment | Plan, out_dir: str | Path | None = None, *, overwrite: bool = False,
        progress: Callable[[int, int, RunResult], None] | None = None,
        build_progress: Callable[[str, int, int], None] | None = None) -> list[RunResult]:
    """Run every run of ``experiment`` (its sweep points, in order), or of a ``Plan``; see ``run_one``.

    Every run is planned and checked first (``plan``: destinations, earlier files unless ``overwrite``, models,
    domains), then every TP model is built or loaded (``prepare``), then the runs go. progress(i, n, result)
    is called after each run; build_progress(stage, done, total) while a TP model is built.
    """
    planned = experiment if isinstance(experiment, Plan) else plan(experiment, out_dir, overwrite=overwrite)
    clear_stop()
    models = prepare(planned, progress=build_progress)
    results = []
    n = len(planned.runs)
    for i, run_plan in enumerate(planned.runs):
        model = models[run_plan.model.path] if run_plan.model is not None else None
        result = run_one(run_plan, planned.out_dir, model=model)
        results.append(result)
        if progress is not None:
            progress(i + 1, n, result)
        check_stop()
    if planned.summary_csv is not None:
        write_atomic(planned.summary_csv, sweep_csv(sweep_rows(planned.sweep_keys, results)))
    return results
