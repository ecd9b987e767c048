"""Regression checks on recorded traces: re-run the scenario a recording describes and compare, series by series.

A recording is self-describing (``record.load_metadata``): its resolved configuration rebuilds the experiment
(the TP model of a surrogate run included: its transform configuration is stored inline). ``verify(path)``
re-runs it without writing anything and compares every recorded series with the new one, each at the bound its
declaration in ``trace.SERIES`` derives from its conditioning (``trace.tolerance``; the table is in the
docstring of ``testbed.recording.trace``): a sample matches when |new - recorded| <= bound + rtol |recorded|
(units of the series: m, m/s, N, s), NaN matching NaN. ``rtol`` and ``atol`` (default 0) widen every bound for
a comparison across code changes; they are never needed for the same code on another machine. A packet delay's
log (every packet's send, arrival, stamp, copy flag, sequence and fate) is compared too, entry by entry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import ConfigError, ModelFileError, RecordingError
from testbed.execution.experiment import from_config
from testbed.recording import record
from testbed.recording import trace as _trace

#: defaults of ``testbed verify``: no widening beyond each series' derived bound
RTOL = 0.0
ATOL = 0.0


@dataclass(frozen=True)
class Deviation:
    """The largest deviation of one series: max |new - recorded|, at which time (s), the bound it was held to
    and whether it is within; ``note`` explains a series that could not be compared (missing, other length,
    not compared by its declaration)."""

    key: str
    max_abs: float
    at_time: float | None
    ok: bool
    note: str = ""
    bound: float = 0.0


@dataclass(frozen=True)
class Verification:
    """The outcome: ``ok`` when every compared series matches; ``deviations`` per series; the run name."""

    name: str
    ok: bool
    deviations: tuple[Deviation, ...]
    model_note: str = ""


def model_output_bound(model, u: np.ndarray, tau_hat: np.ndarray, dt: float, *,
                       output: Callable[[Any], np.ndarray] | None = None) -> float:
    """First-order bound (m) on the surrogate output's change when every non-structural entry of the model's
    system S = [A | B] moves by sqrt(eps) relative (the accuracy of the identified slices, optimizer end points):
    sum over entries of max_k |y(S + sqrt(eps) S_ij E_ij) - y(S)|, over the samples given (those before a
    stopped surrogate's stop). Structural entries (equal in every vertex, the canonical form's 1 and 0) are
    exact and left out. ``output(model)``: the surrogate's output y (m) of a model, as the run drove it (default:
    scheduled by tau_hat alone, ``online.surrogate.simulate``; ``surrogate_output`` builds the one of a run); a
    network model's flow vertices are the ones perturbed (its jump is the collocation's, exact)."""
    from testbed.online.surrogate import simulate

    if not len(u):
        return 0.0
    if output is None:
        def output(m):
            return simulate(m, u, tau_hat, dt).y
    rho = float(np.sqrt(_trace.EPS))
    V = np.array(model.vertices)
    with np.errstate(over="ignore", invalid="ignore"):
        y0 = output(model)
        total = np.zeros_like(y0)
        for i in range(V.shape[1]):
            for j in range(V.shape[2]):
                if np.all(V[:, i, j] == V[0, i, j]):
                    continue
                Vp = V.copy()
                Vp[:, i, j] *= 1 + rho
                total += np.abs(output(_with_vertices(model, Vp)) - y0)
    finite = total[np.isfinite(total)]
    return float(np.max(finite)) if finite.size else 0.0


def _with_vertices(model, vertices: np.ndarray):
    """The model with other (flow) vertices: a network model's are its flow's."""
    if hasattr(model, "jump_vertices"):
        return dataclasses.replace(model, flow=dataclasses.replace(model.flow, vertices=vertices))
    return dataclasses.replace(model, vertices=vertices)


def surrogate_output(exp, run_plan, recorded, until: int) -> Callable[[Any], np.ndarray]:
    """The surrogate's output y (m) of a model over the first ``until`` control steps of a recorded run, driven
    as the run drove it: by the recorded tau_hat (and rate_hat of a rate model, tau_forward_hat of a bilateral
    one), or, for a network model, by the receiver's schedule of the run's packet channel."""
    from testbed.online import network_surrogate, surrogate

    dt = exp.device.control_dt
    u = np.asarray(recorded["f_operator"][:until], dtype=float)
    tau_hat = np.asarray(recorded["tau_hat"][:until], dtype=float)
    rate_hat = recorded.get("rate_hat")
    tau_f_hat = recorded.get("tau_forward_hat")
    rate_hat = None if rate_hat is None else np.asarray(rate_hat[:until], dtype=float)
    tau_f_hat = None if tau_f_hat is None else np.asarray(tau_f_hat[:until], dtype=float)
    sub = run_plan.physics.substeps
    schedule = None

    def output(model) -> np.ndarray:
        nonlocal schedule
        if hasattr(model, "jump_vertices"):  # a network model: the receiver's arrivals and ages
            if schedule is None:
                schedule = network_surrogate.run_schedule(exp.delay, exp.estimator, len(recorded["t"]), dt,
                                                          sub).schedule[:until * sub]
            return network_surrogate.simulate(model, u, schedule, dt, substeps=sub).y
        if hasattr(model, "vertex_counts"):  # the PHANToM's pose model: the recorded joint angles too
            from testbed.online import pose_surrogate

            q = np.asarray(recorded["joint_angles"][:until], dtype=float)
            return pose_surrogate.simulate(model, u, tau_hat, q, dt).y
        return surrogate.simulate(model, u, tau_hat, dt, None, rate_hat, tau_f_hat).y

    return output


def _largest(new: np.ndarray, old: np.ndarray, t: np.ndarray, bound: float, rtol: float):
    """(max deviation, time of it, within bound); NaN matches NaN, inf matches the same inf."""
    same = (new == old) | (np.isnan(new) & np.isnan(old))
    with np.errstate(invalid="ignore"):
        diff = np.where(same, 0.0, np.abs(new - old))
    diff = np.where(np.isnan(diff), np.inf, diff)  # NaN against a number: a deviation
    flat_diff = diff.reshape(len(diff), -1).max(axis=1) if diff.ndim > 1 else diff
    limit = bound + rtol * np.abs(np.where(np.isfinite(old), old, 0.0))
    ok = bool(np.all(diff <= limit))
    if not len(flat_diff):
        return 0.0, None, ok
    i = int(np.argmax(flat_diff))
    return float(flat_diff[i]), float(t[i]) if len(t) > i else None, ok


def _packet_deviations(path: Path, run_plan, fresh=None) -> list[Deviation]:
    """A packet delay's log compared entry by entry (``trace.PACKET_SERIES``: each at its declared bound), as
    ``packets.<name>``; nothing for a recording without one (a missing or extra log is a deviation). ``fresh``: the
    re-run, whose packets are the log a deadband decided."""
    from testbed.execution.runner import packet_table

    recorded = record.load_packets(path)
    table = packet_table(run_plan, fresh)
    if recorded is None and table is None:
        return []
    if recorded is None or table is None:
        which = "the recording has no packet log" if recorded is None else "the re-run has no packet log"
        return [Deviation("packets", float("inf"), None, False, which)]
    out = []
    for series in _trace.PACKET_SERIES:
        old, new = np.asarray(recorded[series.name], dtype=float), np.asarray(table[series.name], dtype=float)
        key = f"packets.{series.name}"
        if old.shape != new.shape:
            out.append(Deviation(key, float("inf"), None, False, f"{new.shape} re-run, {old.shape} recorded"))
            continue
        bound = _trace.tolerance(series, recorded, steps=1, substeps=1)
        largest, _, ok = _largest(new, old, np.asarray(recorded["send"]), bound, 0.0)
        out.append(Deviation(key, largest, None, ok, "", bound))
    return out


def _check_device_file(path: Path, summary) -> None:
    """A recording of a user's device file (``axes3.device_file``) verifies only against the same file: its sha256
    now against the recorded one, else RecordingError naming the file (a re-run of another device would differ
    for that reason alone)."""
    from testbed.physics.devices3 import device_file
    from testbed.store.provenance import content_hash

    recorded = (summary.get("axes3") or {}).get("device_file") if isinstance(summary, dict) else None
    if not recorded:
        return
    try:
        now = content_hash(device_file(recorded["path"]).read_bytes())
    except ConfigError as err:
        raise RecordingError(f"{path}: its device file is gone: {err}") from None
    if now != recorded["content_hash"]:
        raise RecordingError(f"{path}: its device file {recorded['path']} changed since the recording (sha256 "
                             f"{recorded['content_hash'][:12]}.. recorded, {now[:12]}.. now): verify re-runs the "
                             "same device only")


def verify(path: str | Path, *, rtol: float = RTOL, atol: float = ATOL) -> Verification:
    """Re-run the recording's scenario and compare (see module docstring).

    Raises RecordingError for a file that is unreadable, truncated, not self-describing or of another layout
    version (including a configuration that no longer rebuilds an experiment).
    """
    from testbed.execution.plan import plan
    from testbed.execution.runner import run_one

    if not (rtol >= 0 and atol >= 0):
        raise ConfigError(f"--rtol {rtol}, --atol {atol}: tolerances must be >= 0")
    path = Path(path)
    meta, recorded = record.load_recording(path)
    try:
        exp = from_config(meta["config"], str(path))
    except (ConfigError, ModelFileError) as err:
        raise RecordingError(f"{path}: its configuration does not rebuild an experiment: {err}") from None
    if exp.sweep:
        raise RecordingError(f"{path}: its configuration is a sweep, not a single run")
    try:
        (run_plan,) = plan(exp).runs
    except ConfigError as err:
        raise RecordingError(f"{path}: its configuration does not plan a run: {err}") from None
    _check_device_file(path, meta.get("summary", {}))
    fresh = run_one(run_plan)
    t = recorded["t"]
    steps = max(len(t) - 1, 1)
    substeps = run_plan.physics.substeps
    model_bound = 0.0
    if "x_surrogate" in recorded and fresh.model is not None:
        finite = np.isfinite(recorded["x_surrogate"])
        until = int(np.argmin(finite)) if not finite.all() else len(finite)  # a stopped surrogate: up to its stop
        model_bound = model_output_bound(fresh.model, np.asarray(recorded["f_operator"][:until]),
                                         np.asarray(recorded["tau_hat"][:until]), exp.device.control_dt,
                                         output=surrogate_output(exp, run_plan, recorded, until))
    deviations = []
    for key, old in recorded.items():
        series = _trace.spec(key)
        new = fresh.trace.get(key)
        if series.compare == "none":
            deviations.append(Deviation(key, 0.0, None, True, f"not compared: {series.why}"))
            continue
        if new is None:
            deviations.append(Deviation(key, float("inf"), None, False, "missing from the re-run"))
            continue
        if new.shape != old.shape:
            deviations.append(Deviation(key, float("inf"), None, False,
                                        f"{new.shape} re-run, {old.shape} recorded"))
            continue
        bound = _trace.tolerance(series, recorded, steps=steps, substeps=substeps, model_bound=model_bound) + atol
        largest, at, ok = _largest(np.asarray(new), np.asarray(old), t, bound, rtol)
        deviations.append(Deviation(key, largest, at, ok, "", bound))
    deviations += _packet_deviations(path, run_plan, fresh)
    note = ""
    recorded_hash = (meta["summary"].get("surrogate") or {}).get("model_hash")
    fresh_hash = (fresh.summary.get("surrogate") or {}).get("model_hash")
    if recorded_hash and fresh_hash and recorded_hash != fresh_hash:
        note = (f"the TP model was rebuilt with another content hash ({fresh_hash[:12]} vs {recorded_hash[:12]}): "
                "its hull is not unique to rounding, its S(tau) is (compared through x_surrogate)")
    return Verification(exp.name, all(d.ok for d in deviations), tuple(deviations), note)
