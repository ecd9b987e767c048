"""The measured stability class of a pressing run of the bilateral loop, from the decay of its contact force
(docs/bilateral.md, "Z-width maps"): pure functions of a trace, used by the runner's summary and by the
Z-width maps (``execution.zwidth``).

The measured class of a run (``contact_stability``), from its contact force f over the late part of the run
(t >= ``late`` x its duration), in this order:

1. the run was stopped (|x| or |x_s| passed ``device.position_bound``): **unstable** (``diverged``);
2. no contact at all in the late part: **undecided** (``no contact``: nothing to judge);
3. f = 0 anywhere in the late part: **unstable** (``lost contact``): the slave still leaves the wall after the
   transient, a wall that chatters. An unstable contact loop's oscillation grows until the slave leaves the wall;
   the flight and the next impact then bound it in a limit cycle, which a bound or a decay test alone would call
   stable. A stable loop may bounce once when the push begins and then settle: only the late part counts;
4. the envelope: the peak-to-peak of f over consecutive windows of ``window`` s (no reference level to estimate:
   the mean of a slowly decaying oscillation over a finite stretch is biased by its amplitude); the floor:
   ``floor`` times the mean of f over the late part (MuJoCo's contact solver leaves a peak-to-peak of ~2e-9 of it
   at rest);
5. the decay rate sigma (1/s): the least-squares slope of log(envelope) against the windows' centres, over the
   windows up to the first whose envelope falls below the floor (fewer than 3: **stable**, ``settled``):
   sigma < -``dead_zone``: **stable**; sigma > ``dead_zone``: **unstable**; in between **undecided**
   (``dead zone``).

Failure modes (where a measured class can differ from the exact one): a rightmost root with |Re s| below the dead
zone (undecided; only next to the boundary, where Re s crosses 0); a stable loop still bouncing in the late part
after a large first impact (unstable: near the boundary, where the decay is slow); an oscillation slower than a
window (its peak-to-peak depends on the phase: the slope jitters); two modes of nearly equal real part beating (the
envelope is not one exponential); a nonlinear limit cycle of the unilateral contact around a stable linear loop
(lost contact: the exact map of the permanent contact cannot see it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

CLASSES = ("stable", "unstable", "undecided")


@dataclass(frozen=True)
class Classifier:
    """The measured classifier's settings (module docstring): late (fraction of the run's duration where the late
    part starts), window (s, of the envelope), dead_zone (1/s), floor (the envelope's floor, relative to the mean
    contact force over the late part: MuJoCo's constraint solver leaves a peak-to-peak of ~2e-9 of it, its
    tolerance ``mjOption.tolerance`` = 1e-8, where the loop has settled)."""

    late: float = 0.5
    window: float = 0.1
    dead_zone: float = 0.5
    floor: float = 1e-6


CLASSIFIER = Classifier()


def window_envelope(t: np.ndarray, y: np.ndarray, start: float, window: float) -> tuple[np.ndarray, np.ndarray]:
    """(centres s, peak-to-peak of y) over consecutive windows of ``window`` s from ``start`` to the end of the
    trace (a last partial window dropped)."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    sel = t >= start - 1e-12
    ts, ys = t[sel], y[sel]
    if len(ts) < 2:
        return np.empty(0), np.empty(0)
    per = max(int(round(window / (ts[1] - ts[0]))), 2)
    count = len(ts) // per
    blocks = ys[:count * per].reshape(count, per)
    centres = ts[:count * per].reshape(count, per).mean(axis=1)
    return centres, blocks.max(axis=1) - blocks.min(axis=1)


def window_decay_rate(t: np.ndarray, y: np.ndarray, start: float, window: float,
                      floor: float) -> tuple[float | None, str | None]:
    """The decay rate (1/s; > 0 growing) of the envelope of y after ``start``: the least-squares slope of the log
    peak-to-peak per window (``window_envelope``) over the windows up to the first below ``floor``; (None,
    "settled") when fewer than 3 windows are above the floor from the start, (None, "too short") without 3 windows
    at all."""
    centres, env = window_envelope(t, y, start, window)
    if len(env) < 3:
        return None, "too short"
    low = np.flatnonzero(env < floor)
    last = int(low[0]) if low.size else len(env)
    if last < 3:
        return None, "settled"
    return float(np.polyfit(centres[:last], np.log(env[:last]), 1)[0]), None


def contact_stability(t: np.ndarray, f_contact: np.ndarray, stopped: str | None,
                      classifier: Classifier = CLASSIFIER) -> dict[str, Any]:
    """The measured class of a pressing run from its contact force f_contact (N) at the instants t (s) (module
    docstring): ``class`` (one of CLASSES), ``reason``, ``decay_rate`` (1/s or None), ``late_from`` (s), ``window``
    (s), ``dead_zone`` (1/s)."""
    t, f = np.asarray(t, dtype=float), np.asarray(f_contact, dtype=float)
    out: dict[str, Any] = {"class": "undecided", "reason": None, "decay_rate": None, "late_from": None,
                           "window": classifier.window, "dead_zone": classifier.dead_zone}
    if stopped is not None:
        return {**out, "class": "unstable", "reason": "diverged"}
    if len(t) < 2:
        return {**out, "reason": "too short"}
    start = float(t[0] + classifier.late * (t[-1] - t[0]))
    out["late_from"] = start
    late = f[t >= start - 1e-12]
    if not np.any(late > 0):
        return {**out, "reason": "no contact"}
    if np.any(late <= 0):
        return {**out, "class": "unstable", "reason": "lost contact"}
    rate, why = window_decay_rate(t, f, start, classifier.window, classifier.floor * float(np.mean(late)))
    out["decay_rate"] = rate
    if rate is None:
        return {**out, "class": "stable" if why == "settled" else "undecided", "reason": why}
    if rate < -classifier.dead_zone:
        return {**out, "class": "stable", "reason": "decaying"}
    if rate > classifier.dead_zone:
        return {**out, "class": "unstable", "reason": "growing"}
    return {**out, "reason": "dead zone"}
