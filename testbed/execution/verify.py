"""Regression checks on recorded traces: re-run the scenario a recording describes and compare, series by series.

A recording is self-describing (``record.load_metadata``): its resolved configuration rebuilds the experiment
(the TP model of a surrogate run included: its transform configuration is stored inline). ``verify(path)``
re-runs it without writing anything and compares every recorded series with the new one: a sample matches when
|new - recorded| <= atol + rtol |recorded| (units of the series: m, m/s, N, s).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed.io import record
from testbed.errors import ConfigError, ModelFileError, RecordingError
from testbed.config.experiment import from_config
from testbed.execution.runner import run_one

#: defaults of ``testbed verify``: same code, same machine -> identical traces; these leave room for rounding only
RTOL = 1e-9
ATOL = 1e-12


@dataclass(frozen=True)
class Deviation:
    """The largest deviation of one series: max |new - recorded|, at which time (s), and whether it is within
    tolerance; ``note`` explains a series that could not be compared (missing, other length)."""

    key: str
    max_abs: float
    at_time: float | None
    ok: bool
    note: str = ""


@dataclass(frozen=True)
class Verification:
    """The outcome: ``ok`` when every series matches; ``deviations`` per series; the recording's run name."""

    name: str
    ok: bool
    deviations: tuple[Deviation, ...]
    model_note: str = ""


def verify(path: str | Path, *, rtol: float = RTOL, atol: float = ATOL) -> Verification:
    """Re-run the recording's scenario and compare (see module docstring).

    Raises RecordingError for a file that is unreadable, truncated, not self-describing or of another layout
    version (including a configuration that no longer rebuilds an experiment).
    """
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
    fresh = run_one(exp, None)
    deviations = []
    t = recorded["t"]
    for key, old in recorded.items():
        new = fresh.trace.get(key)
        if new is None:
            deviations.append(Deviation(key, float("inf"), None, False, "missing from the re-run"))
            continue
        if len(new) != len(old):
            deviations.append(Deviation(key, float("inf"), None, False,
                                        f"{len(new)} samples re-run, {len(old)} recorded"))
            continue
        diff = np.abs(new - old)
        bad = ~(diff <= atol + rtol * np.abs(old))  # NaN counts as a deviation
        i = int(np.nanargmax(np.where(np.isnan(diff), np.inf, diff))) if len(diff) else 0
        deviations.append(Deviation(key, float(diff[i]) if len(diff) else 0.0,
                                    float(t[i]) if len(t) > i else None, not bool(bad.any())))
    note = ""
    recorded_hash = meta["summary"].get("surrogate", {}).get("model_hash")
    fresh_hash = fresh.summary.get("surrogate", {}).get("model_hash")
    if recorded_hash and recorded_hash != fresh_hash:
        note = f"the TP model was rebuilt with another content hash ({fresh_hash[:12]} vs {recorded_hash[:12]})"
    return Verification(exp.name, all(d.ok for d in deviations), tuple(deviations), note)
