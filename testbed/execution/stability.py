"""Stability of one run, measured on the device beside the exact answer: the decay rate fitted to the trace and
the rightmost characteristic root of the delayed loop (the summary's ``stability`` section, ``[stability]``).

The measured decay rate (1/s; negative: the loop decays) is the slope of log e(t), e = |x - x_final|, over the
peaks of e after the step (``skip`` s after it), fitted by the Theil-Sen estimator (the median of the pairwise
slopes, so a few peaks off the line, e.g. the last transients of faster modes, do not move it). x_final =
F / k is exact: the delayed loop's static gain is 1/k at any delay (e^{-s tau} = 1 at s = 0), with or without
damping injection. The peaks are the local maxima of e (one per half-period of an oscillating response); a
response that does not oscillate (real rightmost root) has fewer than four, and then 20 evenly spaced samples
of e stand in for them. The fit stops at the first peak below ``floor * |x_final|`` (rounding, not decay), and at
the run's end or where the device was stopped (|x| past ``device.position_bound``: a growing response).

Failure modes, said in the summary (``decay_rate`` None with ``undefined_reason``): fewer than three peaks above
the floor (a decay so fast that e reaches the floor within two half-periods: ``measured_stable`` is then still
true when e stays below the floor over the second half of the run; or a run too short); and, not
detectable from the trace alone, a rightmost pair whose real part is close to a second, slower-decaying mode of
another frequency (the fit then follows the sum: off by up to the gap between the two rates, which never flips the
sign unless both are near zero), or a run much shorter than the rightmost mode's time constant (the fit then
follows faster modes still present).

The exact rightmost root: the characteristic roots of the loop the run runs (``exact_loop``) at its constant
delay: m s^2 + (b + b_c) s + k e^{-s tau} with b_c the injected damping of ``[controller] kind = "damping"``,
or the designed ``tp`` controller's closed loop at the run's delay (m s^2 + (b + kv) s + kx + k e^{-s tau}); the
controller's u read at the control rate is a zero-order hold, which the exact loop idealizes as continuous (the
difference is O(b_c control_dt) and visible only within a few 1e-2 1/s of the boundary). TDPA (nonlinear) and
varying delays have no exact root (``exact`` None, with the reason): the measured verdict stands.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.config import schema

#: peaks below which the fit falls back on evenly spaced samples (a response without oscillation)
MIN_PEAKS = 4
#: evenly spaced samples of e that stand in for the peaks of a response that does not oscillate
FALLBACK_SAMPLES = 20
#: fewest points a decay rate is fitted on
MIN_FIT = 3


@dataclass(frozen=True)
class StabilityConfig:
    """The ``[stability]`` table: skip (s) after the step before fitting; floor (relative to |x_final|)."""

    skip: float = 0.02
    floor: float = 1e-9

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.STABILITY)


def peak_decay_rate(t: np.ndarray, x: np.ndarray, x_final: float, start: float,
                    floor: float = 1e-9) -> tuple[float | None, int, str | None]:
    """(decay rate 1/s or None, points fitted, why it is undefined or None) of e = |x - x_final| after ``start``
    (module docstring); samples that are not finite (past a stop) are left out."""
    keep = (t >= start) & np.isfinite(x)
    ts, e = t[keep], np.abs(x[keep] - x_final)
    if len(e) < MIN_FIT:
        return None, 0, "fewer than three samples after the step"
    inner = np.flatnonzero((e[1:-1] > e[:-2]) & (e[1:-1] >= e[2:])) + 1
    idx = inner if len(inner) >= MIN_PEAKS else np.unique(np.linspace(0, len(e) - 1, FALLBACK_SAMPLES).astype(int))
    peaks, times = e[idx], ts[idx]
    above = peaks > floor * abs(x_final)
    decayed = not above.all()
    if decayed:
        first_below = int(np.argmin(above))
        peaks, times = peaks[:first_below], times[:first_below]
    if len(peaks) < MIN_FIT:
        why = ("decayed below the floor too fast for a fit" if decayed else "the run is too short for a fit")
        return None, len(peaks), f"{len(peaks)} peak(s) of |x - x_final| above the floor ({floor:g} |x_final|): {why}"
    return theil_sen_slope(times, np.log(peaks)), len(peaks), None


def theil_sen_slope(x: np.ndarray, y: np.ndarray) -> float:
    """The Theil-Sen slope of y over x (Sen 1968): the median of (y_j - y_i) / (x_j - x_i) over the pairs with
    x_j > x_i (units of y per unit of x); the slope ``scipy.stats.theilslopes`` gives, without its confidence
    interval (which costs the most of its ~1 ms, and its import seconds)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    dx, dy = x[:, None] - x, y[:, None] - y
    rising = dx > 0
    return float(np.median(dy[rising] / dx[rising]))


def decayed_below(t: np.ndarray, x: np.ndarray, x_final: float, start: float, floor: float) -> bool:
    """|x - x_final| fell below ``floor * |x_final|`` after ``start`` and stayed there to the end of the run."""
    keep = (t >= start) & np.isfinite(x)
    e = np.abs(x[keep] - x_final)
    return bool(len(e) > 0 and np.all(np.isfinite(x[t >= start])) and e[-1] <= floor * abs(x_final)
                and np.max(e[len(e) // 2:]) <= floor * abs(x_final))


#: the scan step (s) of the tp design's constant-delay margin in a run's summary (then bisected to 1e-6 s)
TP_SCAN_STEP = 0.01
#: the phrase for TDPA wherever an exact answer is asked for
#: why a three-axis loop has no one-axis exact answer (the Cartesian device against the spring has: per axis)
THREE_AXIS_REASON = ("a three-axis loop other than the Cartesian device against the spring is not the one-axis "
                     "loop: the PHANToM's is nonlinear (axes3.linearized: the loop linearized at the pose), a plane "
                     "or a MuJoCo obstacle acts in 3D")
TDPA_REASON = "TDPA is nonlinear: no exact linear answer; the measured verdict stands"


@dataclass(frozen=True)
class ExactLoop:
    """The linear loop a run runs, as the exact analyses take it (or why there is none).

    reason: None, or the one phrase saying why no exact linear answer exists (TDPA, a varying or packet delay);
    controller: the ``[controller]`` kind; damping: the damping injection b_c (N s/m, on b at the handle / the
    master); kx (N/m), kv (N s/m), kf (1): the designed ``tp`` controller's gains at the run's delay
    (u = -kx x - kv v + kf F_h, ``testbed.control.closedloop``); tau: the run's constant delay (s, the backward
    one of a bilateral loop), tau_f: the forward one (s, 0 without)."""

    reason: str | None
    controller: str = "none"
    damping: float = 0.0
    kx: float = 0.0
    kv: float = 0.0
    kf: float = 0.0
    tau: float = 0.0
    tau_f: float = 0.0

    @property
    def label(self) -> str:
        """The controller in a few words, for a summary or a printed line."""
        if self.controller == "damping":
            return f"damping injection b_c = {self.damping:g} N s/m"
        if self.controller == "tp":
            return f"tp gains at tau = {self.tau:g} s: kx = {self.kx:.6g} N/m, kv = {self.kv:.6g} N s/m"
        return "no controller"


#: the continuous-time analyses do not apply to the sampled device: its exact answers are the discrete loop's
SAMPLED_REASON = ("the sampled device is a discrete-time loop: the continuous delayed loop's roots do not apply; "
                  "its exact answers are the sampled loop's (k_max, k_passive, spectral_radius)")


def _delay_reason(profile, name: str) -> str | None:
    if profile is None or profile.constant:
        return None
    kind = getattr(profile, "kind", type(profile).__name__)
    what = "a packet channel's delay varies" if getattr(profile, "network", False) else "the delay varies"
    return f"{what} ({name}.kind = {kind!r}): no exact linear answer at one delay; the measured verdict stands"


def exact_loop(exp) -> ExactLoop:
    """The exact loop of an experiment's run (``ExactLoop``): its controller where it is linear (damping injection,
    the ``tp`` design's gains at the run's delay), at its constant delays; TDPA and varying delays give the reason
    instead."""
    kind = exp.controller.kind if exp.controller is not None else "none"
    model = getattr(exp.device, "model", "slider")
    if model != "slider" and not (model == "cartesian3" and not exp.bilateral and exp.environment.kind == "spring"):
        return ExactLoop(THREE_AXIS_REASON, kind)
    if exp.device.servo(exp.environment) is not None:
        return ExactLoop(SAMPLED_REASON, kind)
    for profile, name in ((exp.delay, "delay"), (getattr(exp, "delay_forward", None), "delay_forward")):
        why = _delay_reason(profile, name)
        if why is not None:
            return ExactLoop(why, kind)
    if kind == "tdpa":
        return ExactLoop(TDPA_REASON, kind)
    tau = float(exp.delay.hi)
    forward = getattr(exp, "delay_forward", None)
    tau_f = float(forward.hi) if forward is not None else 0.0
    if kind == "damping":
        return ExactLoop(None, kind, damping=float(exp.controller.damping), tau=tau, tau_f=tau_f)
    if kind == "tp":
        from testbed.control.closedloop import load

        g = load(exp.controller.resolve_design()).physical_gains(tau)
        return ExactLoop(None, kind, kx=g.kx, kv=g.kv, kf=g.kf, tau=tau, tau_f=tau_f)
    return ExactLoop(None, kind, tau=tau, tau_f=tau_f)


def impedance_matrices(loop: ExactLoop, plant) -> tuple[np.ndarray, np.ndarray]:
    """(A0, A1) of the spring loop with the controller: m v' = F_h - (b + b_c + kv) v - kx x - k x(t - tau)."""
    from testbed.control.closedloop import PhysicalGains, closed_loop_matrices

    A0, A1, _, _ = closed_loop_matrices(plant, PhysicalGains(loop.kx, loop.kv + loop.damping, loop.kf))
    return A0, A1


def exact_rightmost(exp) -> tuple[complex | None, str | None]:
    """(rightmost characteristic root of the run's delayed loop with its controller, 1/s; or None and why)."""
    from testbed.errors import ConvergenceError

    loop = exact_loop(exp)
    if loop.reason is not None:
        return None, loop.reason
    A0, A1 = (np.ascontiguousarray(a, dtype=float) for a in impedance_matrices(loop, exp.plant))
    try:
        return _rightmost(A0.tobytes(), A1.tobytes(), A0.shape[0], float(loop.tau)), None
    except ConvergenceError as err:
        return None, str(err)


@functools.lru_cache(maxsize=256)
def _rightmost(a0: bytes, a1: bytes, n: int, tau: float) -> complex:
    """The rightmost characteristic root of x' = A0 x + A1 x(t - tau) (1/s), the matrices given by their bytes (n x
    n doubles): computed once per distinct loop in a process (a sweep's points, a run repeated), the same bits as
    the computation itself (the same doubles go in); a ConvergenceError is not kept (it is raised each time)."""
    from testbed.physics.dde import characteristic_roots

    A0, A1 = (np.frombuffer(a, dtype=float).reshape(n, n).copy() for a in (a0, a1))
    return complex(characteristic_roots(A0, A1, tau, count=1)[0])


#: the tp designs' first unstable constant delays computed in this process (``_first_unstable``)
_FIRST_UNSTABLE: dict[tuple, float] = {}


def _first_unstable(design, top: float, compute) -> float:
    """A tp design's first unstable constant delay scanned to ``top`` (s): ``compute()`` once per distinct design
    and scan in a process (31 exact roots, about 0.3 s: a sweep's points at any delay up to 0.15 s, a run repeated,
    the report's control rows), keyed by the bytes of everything its closed loop is built from, so that the same
    doubles go in and the same number comes out."""
    parts = [np.ascontiguousarray(a, dtype=float).tobytes() for a in (design.grid, design.weights_table,
                                                                       design.vertices, design.K, design.X)]
    key = (tuple(parts), design.plant, design.mapping, design.feedforward, float(design.pre_damping), float(top),
           TP_SCAN_STEP)
    if key not in _FIRST_UNSTABLE:
        if len(_FIRST_UNSTABLE) >= 64:
            _FIRST_UNSTABLE.clear()
        _FIRST_UNSTABLE[key] = compute()
    return _FIRST_UNSTABLE[key]


def margin_summary(exp) -> dict[str, Any]:
    """The run summary's ``margin`` of the spring loop with its controller (``ExactLoop``).

    Without a controller or with damping injection: the analytic margin of m s^2 + (b + b_c) s + k e^{-s tau}
    (``plant.delay_margin``; k = 0: stable at every delay, ``tau_star`` None). With the ``tp`` design: its gains
    change with the delay, so ``tau_star`` is the smallest constant delay where the closed loop loses stability
    (``control.verify.largest_stable_delay``, scanned to ``scanned_to``). Beside it the rightmost root at the
    run's delay (``rightmost``, 1/s) and ``stable``. TDPA and varying delays: ``exact`` None and the reason."""
    from testbed.errors import ConvergenceError
    from testbed.physics.plant import ImpedanceParams, delay_margin

    if exp.device.servo(exp.environment) is not None and getattr(exp.device, "model", "slider") == "slider":
        from testbed.execution.sampled import sampled_margin

        return sampled_margin(exp)
    loop = exact_loop(exp)
    if loop.reason is not None:
        return {"exact": None, "reason": loop.reason, "controller": loop.controller}
    p = exp.plant
    out: dict[str, Any] = {"exact": True, "controller": loop.controller, "loop": loop.label}
    try:
        if loop.controller == "tp":
            from testbed.control.closedloop import load
            from testbed.control.verify import largest_stable_delay

            design = load(exp.controller.resolve_design())
            top = max(0.3, 2.0 * loop.tau)
            first = _first_unstable(design, top, lambda: largest_stable_delay(design.closed_loop, 0.0, top,
                                                                              step=TP_SCAN_STEP))
            tau_star: float | None = first if first < top else None
            out.update(tau_star=tau_star, omega_c=None, scanned_to=top, scan_step=TP_SCAN_STEP)
        else:
            margin = delay_margin(ImpedanceParams(m=p.m, b=p.b + loop.damping, k=p.k))
            tau_star = margin.tau_star if p.k > 0 else None
            out.update(tau_star=tau_star, omega_c=margin.omega_c if p.k > 0 else None)
            if p.k == 0:
                out["note"] = "k = 0: the loop does not depend on the delay, stable at every delay"
        out["beyond_margin"] = bool(tau_star is not None and loop.tau >= tau_star)
        if p.k > 0:
            root, why = exact_rightmost(exp)
            out.update(rightmost=None if root is None else [root.real, root.imag],
                       stable=None if root is None else bool(root.real < 0.0))
            if why is not None:
                out["rightmost_reason"] = why
    except ConvergenceError as err:  # an extra that cannot be computed never discards the run
        return {"exact": None, "reason": f"not computed: {err}", "controller": loop.controller}
    return out


def stability_measures(exp, t: np.ndarray, x: np.ndarray) -> dict[str, Any]:
    """The summary's ``stability`` section of one run (``exp.stability`` set; step input, spring environment)."""
    cfg = exp.stability
    x_final = exp.input.amplitude / exp.plant.k
    rate, fitted, why = peak_decay_rate(t, x, x_final, exp.input.time + cfg.skip, cfg.floor)
    root, why_not = exact_rightmost(exp)
    out: dict[str, Any] = {
        "decay_rate": rate, "fitted_points": fitted, "undefined_reason": why,
        "measured_stable": (bool(rate < 0.0) if rate is not None
                            else True if decayed_below(t, x, x_final, exp.input.time + cfg.skip, cfg.floor) else None),
        "method": "Theil-Sen slope of log |x - x_final| at its peaks (testbed.execution.stability)",
        "exact_root": None if root is None else [root.real, root.imag],
        "exact_stable": None if root is None else bool(root.real < 0.0),
        "exact_reason": why_not,
    }
    return out

