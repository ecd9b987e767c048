"""Metrics of a run's trace: step-response figures and error norms, each named for what it is (SI units)."""

from __future__ import annotations

import math

import numpy as np


def _undefined(x_final: float, reason: str) -> dict:
    return {"x_final": x_final, "overshoot_percent": None, "peak_time": None, "settling_time": None,
            "rise_time": None, "undefined_reason": reason}


def step_response(t: np.ndarray, x: np.ndarray, *, step_time: float, x_final: float, band: float = 0.02,
                  stopped: str | None = None) -> dict:
    """Figures of a step response against its final value ``x_final`` (m).

    overshoot_percent: 100 (peak - x_final) / |x_final| in the step's direction (0 if it never exceeds x_final);
    peak_time: s after the step; settling_time: s after the step from which |x - x_final| stays within
    band |x_final| to the end of the trace; rise_time: 10 % to 90 % (s).

    The figures describe a response that settles: for a run that stopped (``stopped``, its reason) or that has
    not settled within the band by the end of the trace they are all None, and ``undefined_reason`` says why
    (an "overshoot" of a growing oscillation is not a step metric).
    """
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    after = t >= step_time - 1e-9
    if not after.any():
        return _undefined(x_final, "the trace ends before the step")
    if x_final == 0 or not np.isfinite(x_final):
        return _undefined(x_final, f"the final value {x_final!r} m gives no relative band")
    if stopped:
        return _undefined(x_final, f"the run stopped before the end ({stopped})")
    ta, xa = t[after] - step_time, x[after]
    sign = math.copysign(1.0, x_final)
    rel = sign * xa / abs(x_final)  # 1 at the final value, in the step's direction
    i_peak = int(np.argmax(rel))
    overshoot = max(0.0, float(rel[i_peak] - 1.0) * 100.0)
    outside = np.flatnonzero(~(np.abs(rel - 1.0) <= band))
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(rel) - 1:
        return _undefined(x_final, f"not settled within {100 * band:g} % of the final value by the end of the run")
    else:
        settling = float(ta[outside[-1] + 1])
    rise = None
    above10, above90 = np.flatnonzero(rel >= 0.1), np.flatnonzero(rel >= 0.9)
    if len(above10) and len(above90):
        rise = float(ta[above90[0]] - ta[above10[0]])
    return {"x_final": x_final, "overshoot_percent": overshoot, "peak_time": float(ta[i_peak]),
            "settling_time": settling, "rise_time": rise, "undefined_reason": None}


def error_norms(e: np.ndarray, dt: float) -> dict:
    """Norms of an error signal e sampled every dt seconds (m, s).

    max_abs_error: max |e_k| (m). l2_error_samples: sqrt(sum_k e_k^2), the discrete norm over the samples (m),
    the size of the paper's Table 2 "L2 error". l2_error_continuous: sqrt(integral e^2 dt) by the trapezoidal
    rule (m s^0.5). rms_error: sqrt(mean e_k^2) (m).
    """
    e = np.asarray(e, dtype=float)
    if e.size == 0:
        return {"max_abs_error": None, "l2_error_samples": None, "l2_error_continuous": None, "rms_error": None}
    sq = e * e
    continuous = math.sqrt(float(np.sum((sq[1:] + sq[:-1]) * 0.5) * dt)) if e.size > 1 else 0.0
    return {
        "max_abs_error": float(np.max(np.abs(e))),
        "l2_error_samples": math.sqrt(float(np.sum(sq))),
        "l2_error_continuous": continuous,
        "rms_error": math.sqrt(float(np.mean(sq))),
    }
