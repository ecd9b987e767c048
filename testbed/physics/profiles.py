"""Delay profiles tau(t): the network delay of the wall force on its way back to the device, in seconds.

Each profile is a frozen dataclass with ``sample(t, control_dt)`` returning tau at the given times (s), and the
bounds ``lo`` / ``hi`` of its values (s), from which the device chooses its physics step and its buffer capacity.
Profiles are pure: a random profile draws from its own seeded generator, so the same profile gives the same
numbers on every call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.config import schema

_SPEC = {t.kind: t for t in schema.DELAY_KINDS}


@dataclass(frozen=True)
class Constant:
    """tau(t) = value (s)."""

    value: float = 0.0

    def __post_init__(self) -> None:
        schema.check_fields(self, _SPEC["constant"])

    @property
    def lo(self) -> float:
        return self.value

    @property
    def hi(self) -> float:
        return self.value

    @property
    def constant(self) -> bool:
        return True

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        return np.full(np.shape(t), self.value)


@dataclass(frozen=True)
class Sine:
    """tau(t) = offset + amplitude sin(omega t + phase); offset, amplitude in s, omega in rad/s, phase in rad."""

    offset: float
    amplitude: float
    omega: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        schema.check_fields(self, _SPEC["sine"])

    @property
    def lo(self) -> float:
        return self.offset - self.amplitude

    @property
    def hi(self) -> float:
        return self.offset + self.amplitude

    @property
    def constant(self) -> bool:
        return self.amplitude == 0.0

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        return self.offset + self.amplitude * np.sin(self.omega * np.asarray(t, dtype=float) + self.phase)


@dataclass(frozen=True)
class Uniform:
    """tau uniform in [lo, hi] (s), drawn afresh every control step from a generator seeded by ``seed``.

    Draw k holds on [k dt, (k + 1) dt): it depends only on the seed and the control step index, so a finer
    physics step sees the same delays.
    """

    lo: float
    hi: float
    seed: int

    def __post_init__(self) -> None:
        schema.check_fields(self, _SPEC["uniform"])

    @property
    def constant(self) -> bool:
        return self.lo == self.hi

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        # index of the control step each time falls in (tolerant to float round-off at the boundaries)
        index = np.floor(t / control_dt + 1e-9).astype(np.int64)
        count = int(index.max(initial=-1)) + 1
        draws = np.random.default_rng(self.seed).uniform(self.lo, self.hi, size=max(count, 0))
        return draws[np.clip(index, 0, max(count - 1, 0))] if count else np.full(t.shape, self.lo)


@dataclass(frozen=True)
class Table:
    """tau(t) piecewise linear through points (t_i, tau_i) (s, s), held at the end values outside them."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        schema.check_fields(self, _SPEC["table"])

    @property
    def lo(self) -> float:
        return min(self.values)

    @property
    def hi(self) -> float:
        return max(self.values)

    @property
    def constant(self) -> bool:
        return self.lo == self.hi

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        return np.interp(np.asarray(t, dtype=float), self.times, self.values)


@dataclass(frozen=True)
class Trapezoid:
    """A smooth trapezoid (s): tau = base until ``start``, a raised-cosine rise by ``height`` over ``rise`` s,
    held ``hold`` s, a raised-cosine fall over ``fall`` s (default: rise), then base again. Its rate is bounded,
    max |tau'| = |height| pi / (2 min(rise, fall)), and continuous; a hold past the run's end makes it a ramp."""

    base: float
    height: float
    start: float = 0.0
    rise: float = 1.0
    hold: float = 1.0
    fall: float | None = None

    def __post_init__(self) -> None:
        schema.check_fields(self, _SPEC["trapezoid"])

    @property
    def fall_time(self) -> float:
        """The fall's duration (s): ``fall``, or the rise's when not given."""
        return self.rise if self.fall is None else self.fall

    @property
    def lo(self) -> float:
        return min(self.base, self.base + self.height)

    @property
    def hi(self) -> float:
        return max(self.base, self.base + self.height)

    @property
    def constant(self) -> bool:
        return self.height == 0.0

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        up = np.clip((t - self.start) / self.rise, 0.0, 1.0)
        down = np.clip((t - self.start - self.rise - self.hold) / self.fall_time, 0.0, 1.0)
        shape = (1.0 - np.cos(np.pi * up)) / 2.0 - (1.0 - np.cos(np.pi * down)) / 2.0
        return self.base + self.height * shape


DelayProfile = Constant | Sine | Uniform | Table | Trapezoid

KINDS = {"constant": Constant, "sine": Sine, "uniform": Uniform, "table": Table, "trapezoid": Trapezoid}
assert tuple(KINDS) == schema.DELAY.names()  # the kinds of ``[delay]`` are declared in the schema
