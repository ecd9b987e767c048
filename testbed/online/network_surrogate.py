"""The network surrogate: a ``NetworkTPModel`` (``tp.network_model``) stepped beside the device under a packet
channel, driven by the receiver's knowledge alone: at which physics steps a newer packet is applied, and the age
of its sample then (its send stamp read through the receiver's clock: the timestamp estimator's age).

Per physics step j (start t_j = j h): at an arrival the window jumps from its tracked length a to the new sample's
age a' (z <- J(a'/a) z); then the flow holds the sample over the step, the window growing from a' to a' + h, and
the step is the exact zero-order-hold transition of the flow frozen at the step's midpoint a' + h/2 (second-order
in the window's growth, as the device holds its delay per step). A lost packet is no event: the window keeps
growing, the hold is extended. The window is the surrogate's own state: between arrivals it needs nothing.

``schedule_from_stamps`` turns the applied send stamps (the receiver's log) into a ``ReceiverSchedule``;
``run_schedule`` is the schedule of a run beside the device, read off the receiver itself (``testbed.network.
receiver``: the very reception the device applies). ``simulate`` runs a whole trace (vectorized: one exponential
per distinct window, one affine scan); it continues from ``x0`` and ``window0``, so blocks chain exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.tp.lti import affine_scan, expm_batch
from testbed.tp.tpmodel import NetworkTPModel


@dataclass(frozen=True)
class ReceiverSchedule:
    """What the receiver knows at each physics step: ``arrival`` (bool, J) a newer sample is applied from this
    step on; ``age`` (s, J) the age of the applied sample at the step's start (read where ``arrival``; must be
    finite and >= 0 there)."""

    arrival: np.ndarray
    age: np.ndarray

    def __post_init__(self) -> None:
        arrival, age = np.asarray(self.arrival, dtype=bool), np.asarray(self.age, dtype=float)
        if arrival.shape != age.shape or arrival.ndim != 1:
            raise ValueError(f"ReceiverSchedule: arrival {arrival.shape} and age {age.shape} must be equal 1-d arrays")
        bad = arrival & ~(np.isfinite(age) & (age >= 0))
        if bad.any():
            raise ValueError(f"ReceiverSchedule: the age at the arrival of step {int(np.argmax(bad))} is "
                             f"{age[np.argmax(bad)]!r}: it must be finite and >= 0 (s)")
        object.__setattr__(self, "arrival", arrival)
        object.__setattr__(self, "age", age)

    def __len__(self) -> int:
        return len(self.arrival)

    def __getitem__(self, index: slice) -> ReceiverSchedule:
        return ReceiverSchedule(self.arrival[index], self.age[index])


def schedule_from_stamps(stamps: np.ndarray, times: np.ndarray) -> ReceiverSchedule:
    """The schedule of the applied send stamps ``stamps`` (s, one per physics step; NaN before the first packet is
    applied) at the steps' start ``times`` (s, the receiver's clock): an arrival wherever the stamp changes (the
    first applied stamp included), the age times - stamps."""
    stamps, times = np.asarray(stamps, dtype=float), np.asarray(times, dtype=float)
    known = np.isfinite(stamps)
    previous = np.concatenate([[np.nan], stamps[:-1]])
    arrival = known & ~(previous == stamps)
    return ReceiverSchedule(arrival, np.where(known, times - stamps, np.nan))


@dataclass(frozen=True)
class NetworkTrace:
    """A simulated stretch: outputs y (K,) m at the control instants, the flow's weights (K, R) there, how many
    steps had their window clamped into the model's domain, the arrivals (count) and the state and window (s)
    after the last step (to continue from)."""

    y: np.ndarray
    weights: np.ndarray
    clamped: int
    arrivals: int
    x_end: np.ndarray
    window_end: float


def windows(schedule: ReceiverSchedule, step: float, window0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(before, after) (J,) s: the window at each step's start before and after its jump. ``window0``: the window
    at the first step's start (0 from rest: the zero history is any age). After an arrival the window is the new
    sample's age; otherwise it is the last one grown by h per step (the hold, through any loss)."""
    J = len(schedule)
    idx = np.arange(J)
    last = np.maximum.accumulate(np.where(schedule.arrival, idx, -1))
    after = np.where(last >= 0, schedule.age[np.maximum(last, 0)] + step * (idx - last), window0 + step * idx)
    before = np.concatenate([[window0], after[:-1] + step])
    return before, after


def simulate(model: NetworkTPModel, u: np.ndarray, schedule: ReceiverSchedule, dt: float, *, substeps: int = 1,
             x0: np.ndarray | None = None, window0: float = 0.0) -> NetworkTrace:
    """Whole-trace simulation from state x0 (default 0) and window ``window0`` (s): y_k = C z_k at the K control
    instants of the operator force u (N, held over each control step dt, s). ``schedule`` has one entry per
    physics step, K ``substeps`` of them (h = dt / substeps). A new sample older than the tracked window (a
    ratio above 1: a clock that jumped back) re-maps by 1 (kept as it is)."""
    u = np.asarray(u, dtype=float)
    K, h = len(u), dt / substeps
    if len(schedule) != K * substeps:
        raise ValueError(f"schedule of {len(schedule)} physics steps for {K} control steps x {substeps} substeps")
    n = model.states
    before, after = windows(schedule, h, window0)
    midpoint, clamped = model.clamp(after + 0.5 * h)
    # the windows are ages on the physics grid up to the round-off of t - s*: rounded to 1e-12 s (a relative change
    # of at most 2e-9 in 1/a, far below the grid's interpolation error 4.8e-6), one exponential per distinct window
    # instead of one per round-off variant (15x fewer under a jittered channel)
    values, inverse = np.unique(np.round(midpoint, 12), return_inverse=True)
    W = model.weights(values)
    M = np.zeros((len(values), n + 1, n + 1))
    M[:, :n, :] = np.tensordot(W, model.vertices, axes=([-1], [0]))
    E = expm_batch(M * h)
    Phi, Gamma = E[inverse, :n, :n], E[inverse, :n, n]
    jumps = np.nonzero(schedule.arrival & (before > 0))[0]
    if len(jumps):
        Phi[jumps] = Phi[jumps] @ model.jump(after[jumps] / before[jumps])
    z = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).copy()
    states, z = affine_scan(Phi, Gamma * np.repeat(u, substeps)[:, None], z)
    at = states[::substeps]
    return NetworkTrace(at @ model.C[0], W[inverse][::substeps], int(clamped), int(schedule.arrival.sum()), z,
                        float(after[-1] + h) if len(after) else float(window0))


@dataclass(frozen=True)
class RunSchedule:
    """The receiver schedule of a whole run, one entry per physics step (``substeps`` per control step)."""

    schedule: ReceiverSchedule
    substeps: int


def run_schedule(delay, estimator, control_steps: int, dt: float, substeps: int) -> RunSchedule:
    """The schedule of a run beside the device under a packet delay (``delay.kind = "network"`` or ``"trace"``),
    from the receiver's own reception on the run's physics steps (``delay.reception``: what the device applies):
    an arrival wherever the held sample's stamp changes, and the age the surrogate is told there is the
    estimator's (``timestamp``: the send stamp read through the receiver's clock, ``delay.read_age``; its bias,
    noise, quantization and filter act on it as on any tau_hat). Before the first arrival the held sample is the
    remote side at rest (stamp 0, no force: the age counted from t = 0), as the device has it, so the first
    packet to land with stamp 0 changes nothing."""
    h = dt / substeps
    steps = control_steps * substeps
    t = np.arange(steps) * h
    stamps = delay.reception(h, steps).held_stamp()[:steps]
    schedule = schedule_from_stamps(stamps, t)
    told = estimator.estimate(t, t - stamps, h, h, link=delay)
    return RunSchedule(ReceiverSchedule(schedule.arrival, np.maximum(told, 0.0)), substeps)
