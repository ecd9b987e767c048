"""Operator inputs F_h(t): the force the operator applies to the handle, in newtons.

Each input is a frozen dataclass with ``sample(t, control_dt)`` giving F_h at the control instants t (s). The
device holds each sample over its control step (zero-order hold), as a real device applies the force it
measured at the last tick. Random inputs (PRBS, random-phase multisines) are seeded and pure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np
import scipy.signal

from testbed.config.schema import finite, seed_value
from testbed.errors import ConfigError


def _finite(key: str, value: float) -> float:
    return finite(f"input.{key}", value)


def _positive(key: str, value: float) -> float:
    value = _finite(key, value)
    if value <= 0:
        raise ConfigError(f"input.{key} = {value!r}: must be > 0")
    return value


def _seed(value: int) -> int:
    return seed_value("input.seed", value)


@dataclass(frozen=True)
class Step:
    """F_h = amplitude (N) for t >= time (s), 0 before."""

    amplitude: float = 1.0
    time: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _finite("amplitude", self.amplitude))
        object.__setattr__(self, "time", _finite("time", self.time))

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        # a tolerance of a nanosecond so that a step "at 0.1 s" switches on the control instant 100 * 0.001
        return np.where(t >= self.time - 1e-9, self.amplitude, 0.0)


@dataclass(frozen=True)
class Square:
    """Square wave of +-amplitude (N) around offset (N) at frequency (Hz), starting high at ``start`` (s).

    ``duty`` is the fraction of each period spent high. Before ``start`` the force is 0.
    """

    amplitude: float = 1.0
    frequency: float = 1.0
    offset: float = 0.0
    duty: float = 0.5
    start: float = 0.0

    def __post_init__(self) -> None:
        for key in ("amplitude", "offset", "start"):
            object.__setattr__(self, key, _finite(key, getattr(self, key)))
        object.__setattr__(self, "frequency", _positive("frequency", self.frequency))
        duty = _finite("duty", self.duty)
        if not 0 < duty < 1:
            raise ConfigError(f"input.duty = {duty!r}: must be in (0, 1)")
        object.__setattr__(self, "duty", duty)

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        phase = np.mod((t - self.start) * self.frequency + 1e-9, 1.0)
        wave = np.where(phase < self.duty, self.amplitude, -self.amplitude) + self.offset
        return np.where(t >= self.start - 1e-9, wave, 0.0)


@dataclass(frozen=True)
class PRBS:
    """Pseudo-random binary sequence: a maximum-length LFSR sequence of +-amplitude (N) around offset (N).

    Each bit holds for ``hold`` seconds (default: one control step). ``order`` is the register length (the
    sequence repeats after 2**order - 1 bits; default: the shortest that covers the run). The seed picks the
    register's initial state, that is the phase of the sequence: seeds that differ modulo 2**order - 1 give
    different phases. Zero before ``start`` (s).
    """

    amplitude: float = 1.0
    seed: int = 0
    hold: float | None = None
    order: int | None = None
    offset: float = 0.0
    start: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _finite("amplitude", self.amplitude))
        object.__setattr__(self, "offset", _finite("offset", self.offset))
        object.__setattr__(self, "start", _finite("start", self.start))
        object.__setattr__(self, "seed", _seed(self.seed))
        if self.hold is not None:
            object.__setattr__(self, "hold", _positive("hold", self.hold))
        if self.order is not None:
            if isinstance(self.order, bool) or not isinstance(self.order, int) or not 2 <= self.order <= 32:
                raise ConfigError(f"input.order = {self.order!r}: must be an integer in [2, 32]")

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        hold = self.hold if self.hold is not None else control_dt
        index = np.floor((t - self.start) / hold + 1e-9).astype(np.int64)
        nbits = int(max(index.max(initial=0), 0)) + 1
        order = self.order or max(2, int(np.ceil(np.log2(nbits + 1))))
        order = min(order, 32)
        # the register's initial state is the binary form of 1 + seed mod (2**order - 1): never all zero, and
        # distinct seeds below the period give distinct phases (a random draw of `order` bits would repeat)
        period = 2**order - 1
        code = 1 + self.seed % period
        state = np.array([(code >> i) & 1 for i in range(order)], dtype=np.int8)
        bits, _ = scipy.signal.max_len_seq(order, state=state, length=min(nbits, period))
        levels = np.where(bits[np.mod(np.clip(index, 0, None), len(bits))] > 0, self.amplitude, -self.amplitude)
        return np.where(index >= 0, levels + self.offset, 0.0)


@dataclass(frozen=True)
class Multisine:
    """Sum of sines at ``frequencies`` (Hz), each of ``amplitude`` (N), plus offset (N).

    Phases: "schroeder" (deterministic, low crest factor) or "random" (uniform, from ``seed``).
    """

    frequencies: tuple[float, ...]
    amplitude: float = 1.0
    phases: str = "schroeder"
    seed: int = 0
    offset: float = 0.0

    def __post_init__(self) -> None:
        freqs = tuple(_positive("frequencies", f) for f in self.frequencies)
        if not freqs:
            raise ConfigError("input.frequencies: needs at least one frequency (Hz)")
        object.__setattr__(self, "frequencies", freqs)
        object.__setattr__(self, "amplitude", _finite("amplitude", self.amplitude))
        object.__setattr__(self, "offset", _finite("offset", self.offset))
        object.__setattr__(self, "seed", _seed(self.seed))
        if self.phases not in ("schroeder", "random"):
            raise ConfigError(f"input.phases = {self.phases!r}: must be 'schroeder' or 'random'")

    def _phase(self) -> np.ndarray:
        n = len(self.frequencies)
        if self.phases == "random":
            return np.random.default_rng(self.seed).uniform(0, 2 * np.pi, size=n)
        k = np.arange(1, n + 1)
        return -np.pi * k * (k - 1) / n

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        f = np.asarray(self.frequencies)[:, None]
        return self.offset + self.amplitude * np.sin(2 * np.pi * f * t[None, :] + self._phase()[:, None]).sum(0)


@dataclass(frozen=True)
class Chirp:
    """Swept sine of ``amplitude`` (N) from f0 at t0 to f1 at t1 (Hz, s), ``method`` linear or logarithmic.

    Zero before t0 and after t1; t1 defaults to the end of the run.
    """

    amplitude: float = 1.0
    f0: float = 0.1
    f1: float = 50.0
    t0: float = 0.0
    t1: float | None = None
    method: str = "linear"

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _finite("amplitude", self.amplitude))
        object.__setattr__(self, "f0", _positive("f0", self.f0))
        object.__setattr__(self, "f1", _positive("f1", self.f1))
        object.__setattr__(self, "t0", _finite("t0", self.t0))
        if self.t1 is not None:
            t1 = _finite("t1", self.t1)
            if t1 <= self.t0:
                raise ConfigError(f"input.t1 = {t1!r}: must be > input.t0 = {self.t0!r}")
            object.__setattr__(self, "t1", t1)
        if self.method not in ("linear", "logarithmic"):
            raise ConfigError(f"input.method = {self.method!r}: must be 'linear' or 'logarithmic'")

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        t1 = self.t1 if self.t1 is not None else max(float(t.max(initial=0.0)), self.t0 + control_dt)
        wave = self.amplitude * scipy.signal.chirp(t - self.t0, self.f0, t1 - self.t0, self.f1, method=self.method,
                                                   phi=-90)  # a sine: the force starts from 0
        return np.where((t >= self.t0 - 1e-9) & (t <= t1 + 1e-9), wave, 0.0)


@dataclass(frozen=True)
class Table:
    """F_h through points (t_i, F_i) (s, N), ``interpolation`` "linear" or "hold" (zero-order), end values kept."""

    times: tuple[float, ...]
    values: tuple[float, ...]
    interpolation: str = "linear"

    def __post_init__(self) -> None:
        times = tuple(_finite("points", x) for x in self.times)
        values = tuple(_finite("points", x) for x in self.values)
        if not times or len(times) != len(values):
            raise ConfigError("input.points: needs at least one [time, force] pair")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ConfigError("input.points: times must be strictly increasing")
        if self.interpolation not in ("linear", "hold"):
            raise ConfigError(f"input.interpolation = {self.interpolation!r}: must be 'linear' or 'hold'")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    def sample(self, t: np.ndarray, control_dt: float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.interpolation == "linear":
            return np.interp(t, self.times, self.values)
        index = np.searchsorted(self.times, t + 1e-9, side="right") - 1
        return np.asarray(self.values)[np.clip(index, 0, len(self.values) - 1)]


OperatorInput = Union[Step, Square, PRBS, Multisine, Chirp, Table]

KINDS = {"step": Step, "square": Square, "prbs": PRBS, "multisine": Multisine, "chirp": Chirp, "table": Table}
