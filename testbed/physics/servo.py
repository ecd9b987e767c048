"""The device as a servo loop runs it: every period T it reads an encoder (whole counts), estimates the velocity,
computes a force, limits it and holds it until the next period, d periods late if the computation takes them;
written against the device contract (``testbed.physics.haptic``), so it is the same for every backend.

At tick k (time k T), in this order (the decisions, and why):

1. The reading. ``encoder = Delta`` (m per count): count_k = floor(x_k / Delta + 1/2), round to the nearest count,
   halves upwards (an incremental encoder zeroed at power-on: count 0 at the joint's zero, where the handle rests
   when the run starts; the reading is count_k Delta). Delta = 0: the exact position.
2. The velocity estimate: ``exact`` (the device's velocity, a tachometer's), ``backward``
   (x_k - x_{k-1}) / T of the readings, or ``filtered``: the backward difference through a first-order low-pass of
   cut-off f_c discretized exactly for an input held over the period (zero-order-hold equivalent, the matched
   pole): vf_k = a vf_{k-1} + (1 - a) vbd_k with a = exp(-2 pi f_c T). The device rests before the run starts:
   x_{-1} = x_0 and vf_{-1} = 0, so the first estimate is 0.
3. The environment's force F_k (N, positive pushing the handle towards -x, the sign of ``f_wall``). A virtual wall
   (``VirtualWall``) is computed by the servo from a reading ``lag_k`` ticks old (the newest reading at least the
   delay old: lag_k = ceil(tau_k / T); the wall is remote by that many samples, Hulin's setting), F = max(0,
   K (x - x_wall) + B v) while x > x_wall, pushing, never pulling; none yet (0 N) before the first reading is that
   old. Otherwise the backend's remote side gives it (``remote()``: the paper's spring k x(t - tau) of the true
   position, delayed by MuJoCo's buffer, sampled at the tick: a fractional delay when tau is not a whole number
   of periods).
4. The command f_command_k = -F_k + u_k (N, along +x), u_k the local controller's force from the reading and the
   estimate (``u = -kx x - kv v + kf F_h``); f_applied_k = clip(f_command_{k-d}, -limit, limit) with
   d = ``compute_delay`` (0 N before the first command is that old), held by the device over [kT, (k+1)T).

Coulomb friction is the mechanism's, so the backend applies it (MuJoCo: the joint's ``frictionloss``); the servo
only records it in its configuration.

A device of n axes (``DeviceSpec.axes``; the three-axis devices: x, y, z of the workspace frame) runs the same
tick on every axis at once: each axis has its own encoder count, velocity estimate (and filter state), force limit
and compute delay, with the settings of ``ServoConfig`` shared by the axes; a virtual environment is computed from
the reading vector ``lag_k`` ticks old (``VirtualSpring``: the paper's spring per axis), and the force vector goes to
the backend, which maps it to its own actuators (the PHANToM: J(q)^T F to its motors, clipped at their current;
``testbed.physics.servo3``). The one-axis tick is scalar Python (its per-tick cost is the sampled slider's, which
is benchmarked), the n-axis one the same rules on numpy vectors; ``ServoLoop`` chooses by ``spec.axes``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.config import schema
from testbed.physics.haptic import HapticDevice

VELOCITY_ESTIMATES = schema.VELOCITY_ESTIMATES


@dataclass(frozen=True)
class ServoConfig:
    """A servo loop's settings (``[device]`` keys): period T (s, ``control_dt``); encoder resolution (m per count,
    0: exact); velocity estimate (``VELOCITY_ESTIMATES``) and its low-pass cut-off (Hz, ``filtered`` only);
    force_limit (N, 0: none); coulomb (N, the mechanism's Coulomb friction, applied by the backend);
    compute_delay (whole periods between a reading and the force computed from it being applied)."""

    period: float
    encoder: float = 0.0
    velocity: str = "exact"
    cutoff: float = 0.0
    force_limit: float = 0.0
    coulomb: float = 0.0
    compute_delay: int = 0

    def __post_init__(self) -> None:
        if self.velocity not in VELOCITY_ESTIMATES:
            raise ValueError(f"velocity = {self.velocity!r}: not one of {VELOCITY_ESTIMATES}")
        if self.velocity == "filtered" and not 0.0 < self.cutoff < 0.5 / self.period:
            raise ValueError(f"velocity_cutoff = {self.cutoff!r} Hz: must lie in (0, {0.5 / self.period:g}) Hz, "
                             "below the Nyquist rate 1 / (2 T)")

    @property
    def filter_pole(self) -> float:
        """a = exp(-2 pi f_c T), the pole of the exactly discretized low-pass (0 for no filter)."""
        return math.exp(-2.0 * math.pi * self.cutoff * self.period) if self.velocity == "filtered" else 0.0


def count(x: float, resolution: float) -> int:
    """The encoder's count of position x (m) at ``resolution`` m per count: the nearest, halves upwards."""
    return math.floor(x / resolution + 0.5)


def encoder_reading(x, resolution: float):
    """(counts, reading) of position x (m; a float or one per axis) through an encoder of ``resolution`` m per
    count (``count`` on each axis), or (None, x) for none (resolution 0)."""
    if resolution <= 0.0:
        return None, x
    c = count(x, resolution) if isinstance(x, float) else np.floor(x / resolution + 0.5)
    return c, c * resolution


def velocity_estimate(servo: ServoConfig, reading, previous, exact, filtered, pole: float):
    """(estimate, filter state) of the velocity (m/s; floats or one per axis) at a tick from the reading and the
    one of the tick before (m): ``exact`` (the device's own), the backward difference, or it through the
    exactly discretized low-pass of pole ``pole`` (``ServoConfig.filter_pole``) whose state is ``filtered``."""
    if servo.velocity == "exact":
        return exact, filtered
    difference = (reading - previous) / servo.period
    if servo.velocity == "backward":
        return difference, filtered
    estimate = pole * filtered + (1.0 - pole) * difference
    return estimate, estimate


def saturate(force: float, limit: float) -> float:
    """The force an amplifier limited to ``limit`` N passes (limit 0: none)."""
    if limit <= 0.0:
        return force
    return limit if force > limit else -limit if force < -limit else force


@dataclass(frozen=True)
class VirtualWall:
    """A wall the servo renders itself: stiffness k (N/m) and virtual damper b (N s/m, on the estimated velocity)
    at x_wall (m); F = max(0, k (x - x_wall) + b v) while x > x_wall, pushing the handle towards -x."""

    k: float
    b: float = 0.0
    x_wall: float = 0.0

    def force(self, x: float, v: float) -> float:
        """F (N, >= 0) at the reading x (m) and the estimate v (m/s)."""
        if x <= self.x_wall:
            return 0.0
        f = self.k * (x - self.x_wall) + self.b * v
        return f if f > 0.0 else 0.0


@dataclass(frozen=True)
class VirtualSpring:
    """The paper's spring rendered by the servo on every axis: F_e = k x of a reading vector x (m), N/m; the
    slider's sign (F_e pushes the tip towards -F_e), bilateral (a spring pulls as it pushes)."""

    k: float

    def force(self, x: Any, v: Any) -> Any:
        """F_e (N, one per axis: an array, or a float on one axis) at the reading x (m) and the estimate v (m/s;
        unused by a spring)."""
        return self.k * x


@dataclass(frozen=True)
class Gains:
    """A linear local controller on the servo's reading and estimate: u_k = -kx[k] x_k - kv[k] v_k + kf[k] F_h,k
    (N/m, N s/m, 1, per tick)."""

    kx: Sequence[float]
    kv: Sequence[float]
    kf: Sequence[float]


class ServoLoop:
    """The servo loop over a ``HapticDevice``, tick by tick, into preallocated arrays of n + 1 ticks (one entry per
    tick for a one-axis device, a row of ``spec.axes`` for more).

    lag: per tick, how many ticks old the reading a virtual wall uses is (``wall`` only); remote(k): the environment's
    force at tick k from the backend (N, towards -x; used when ``wall`` is None; a vector for n axes); fh: the
    operator force per tick (N; recorded, and read by the controller's kf); gains: a linear local controller or None
    (one axis only). wall: a ``VirtualWall`` (one axis) or ``VirtualSpring`` (any number).
    ``run(k0, k1)`` advances ticks k0..k1-1 (each: read, estimate, compute, command, tick); ``last(n)`` reads
    and computes tick n without commanding it. The arrays: ``x``, ``v`` (the device's state), ``counts``,
    ``v_estimate``, ``f_env``, ``f_command``, ``f_applied``, ``u`` (the controller's share of the command).
    """

    def __init__(self, device: HapticDevice, servo: ServoConfig, n: int, fh: Sequence[float], *,
                 wall: VirtualWall | VirtualSpring | None = None, lag: Sequence[int] | None = None,
                 remote: Callable[[int], float] | None = None, gains: Gains | None = None) -> None:
        if wall is None and remote is None:
            raise ValueError("a servo loop needs a virtual wall or a remote side")
        axes = int(device.spec.axes)
        if axes > 1 and gains is not None:
            raise ValueError(f"a local controller's gains are one axis's; this device has {axes}")
        self.device, self.servo, self.n, self.axes = device, servo, n, axes
        self.fh, self.wall, self.remote, self.gains = list(fh), wall, remote, gains
        self.lag = [0] * (n + 1) if lag is None else [int(d) for d in lag]
        shape: int | tuple[int, int] = n + 1 if axes == 1 else (n + 1, axes)
        self.x, self.v = np.zeros(shape), np.zeros(shape)
        self.counts, self.v_estimate = np.zeros(shape), np.zeros(shape)
        self.f_env, self.f_command, self.f_applied, self.u = (np.zeros(shape) for _ in range(4))
        self._read_x = [0.0] * (n + 1)  # the readings (m), for a delayed wall
        self._state = device.open()
        self._previous: float | None = None  # the reading of the tick before (None: the first tick)
        self._filtered = 0.0
        self._pole = servo.filter_pole  # a = exp(-2 pi f_c T), once: not an exponential per tick
        # n axes: the reading vectors, the one before and the filter's state
        self._readings, self._before, self._filter = np.zeros(shape), np.zeros(axes), np.zeros(axes)
        self._tick: tuple[Callable[[int], Any], Callable[[int], Any]] = (
            (self._compute, self._applied) if axes == 1 else (self._compute_axes, self._applied_axes))

    def _compute(self, k: int) -> float:
        """Read, estimate and compute tick k; returns f_command_k (N) and stores every series of tick k."""
        servo, state = self.servo, self._state
        x, v = state.position[0], state.velocity[0]
        self.x[k], self.v[k] = x, v
        c, reading = encoder_reading(x, servo.encoder)
        if c is not None:
            self.counts[k] = c
        previous = reading if self._previous is None else self._previous
        estimate, self._filtered = velocity_estimate(servo, reading, previous, v, self._filtered, self._pole)
        self._previous = reading
        self._read_x[k] = reading
        self.v_estimate[k] = estimate
        if self.wall is not None:
            j = k - self.lag[k]
            f_env = self.wall.force(self._read_x[j], float(self.v_estimate[j])) if 0 <= j <= k else 0.0
        else:
            assert self.remote is not None
            f_env = self.remote(k)
        self.f_env[k] = f_env
        u = 0.0
        if self.gains is not None:
            g = self.gains
            u = -g.kx[k] * reading - g.kv[k] * estimate + g.kf[k] * self.fh[k]
        self.u[k] = u
        self.f_command[k] = command = u - f_env
        return command

    def _applied(self, k: int) -> Sequence[float]:
        """f_applied_k (N): the command of ``compute_delay`` ticks before, saturated; as the tick's force tuple."""
        j = k - self.servo.compute_delay
        f = saturate(float(self.f_command[j]), self.servo.force_limit) if j >= 0 else 0.0
        self.f_applied[k] = f
        return (f,)

    def _compute_axes(self, k: int) -> np.ndarray:
        """``_compute`` on every axis at once (n axes: the same rules on vectors)."""
        servo, state = self.servo, self._state
        x, v = np.asarray(state.position, dtype=float), np.asarray(state.velocity, dtype=float)
        self.x[k], self.v[k] = x, v
        c, reading = encoder_reading(x, servo.encoder)
        if c is not None:
            self.counts[k] = c
        previous = reading if k == 0 else self._before  # the device rests before the run: the first estimate 0
        estimate, self._filter = velocity_estimate(servo, reading, previous, v, self._filter, self._pole)
        self._before = reading
        self._readings[k] = reading
        self.v_estimate[k] = estimate
        if self.wall is not None:
            j = k - self.lag[k]
            f_env = self.wall.force(self._readings[j], self.v_estimate[j]) if 0 <= j <= k else np.zeros(self.axes)
        else:
            assert self.remote is not None
            f_env = np.asarray(self.remote(k), dtype=float)
        self.f_env[k] = f_env
        self.f_command[k] = 0.0 - np.asarray(f_env)  # u = 0: no local controller on n axes
        return self.f_command[k]

    def _applied_axes(self, k: int) -> np.ndarray:
        """``_applied`` per axis: each axis's command ``compute_delay`` ticks old, saturated at the limit."""
        j, limit = k - self.servo.compute_delay, self.servo.force_limit
        if j < 0:
            f = np.zeros(self.axes)
        else:
            f = np.clip(self.f_command[j], -limit, limit) if limit > 0.0 else self.f_command[j].copy()
        self.f_applied[k] = f
        return f

    def run(self, k0: int, k1: int) -> None:
        tick, (compute, applied) = self.device.tick, self._tick
        for k in range(k0, k1):
            compute(k)
            self._state = tick(applied(k))

    def last(self, n: int) -> None:
        compute, applied = self._tick
        compute(n)
        applied(n)


def lags(taus: Sequence[float] | np.ndarray, period: float) -> np.ndarray:
    """Per tick, how many periods old the reading a delayed virtual wall uses is: ceil(tau_k / T) for the delays
    tau_k (s) at the ticks (a delay within 1e-9 of a whole number of periods counts as that number)."""
    return np.ceil(np.asarray(taus, dtype=float) / period - 1e-9).astype(np.int64).clip(min=0)
