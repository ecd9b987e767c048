"""The receiver: what a haptic device makes of the packets that reach it.

The rule: the sample with the newest send stamp wins and is held until a newer one arrives; a packet is applied
from the first physics step that starts at or after its arrival. Every packet gets one fate:

- ``applied``: it was held from some physics step on;
- ``lost``: it never arrived;
- ``duplicate``: its stamp had already arrived (a copy, or a measured trace's repeat);
- ``late``: a newer stamp had arrived before it (it overtook nothing and would move time backwards);
- ``stale``: newer than everything before it, but a newer one arrived before the step it would have been
  applied at (two arrivals within one physics step: the newer wins);
- ``in_flight``: it arrives after the run's last step.

Before the first arrival nothing is held: the device feels no remote force, and the age of what it holds is
counted from the run's start (as if the remote side's state at t = 0, at rest, were held), so the recorded delay
starts at 0 and rises with slope 1 until the first packet lands. Pure and vectorized.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.network.packets import PacketLog

FATES = ("applied", "lost", "duplicate", "late", "stale", "in_flight")
#: an arrival this close after a step's start counts as at it (s): the round-off of send + delay, not physics
TOLERANCE = 1e-9


@dataclass(frozen=True)
class Reception:
    """What the receiver did with a packet log on a grid of physics steps (starts 0, h, ..., steps h).

    log: the packets; stamp: the send stamp each carries (s, the time of the remote sample it holds); fate:
    index into ``FATES`` per packet; applied_step: the step a packet is held from (-1 if never); held: per step
    start 0..steps, the index of the packet held (-1 before the first); step: h (s).
    """

    log: PacketLog
    stamp: np.ndarray
    fate: np.ndarray
    applied_step: np.ndarray
    held: np.ndarray
    step: float

    def counts(self) -> dict[str, int]:
        """Packets sent, and of each fate."""
        out = {"sent": len(self.log)}
        out.update({name: int(np.count_nonzero(self.fate == i)) for i, name in enumerate(FATES)})
        return out

    def held_stamp(self) -> np.ndarray:
        """The stamp held at each step start (s), 0 before the first arrival (the state at rest at t = 0)."""
        return np.where(self.held >= 0, self.stamp[np.maximum(self.held, 0)], 0.0)

    def held_arrival(self) -> np.ndarray:
        """The arrival time of the packet held at each step start (s), NaN before the first."""
        arrival = self.log.arrival[np.maximum(self.held, 0)]
        return np.where(self.held >= 0, arrival, np.nan)

    def age(self) -> np.ndarray:
        """The age t - s* of the held sample at each step start (s)."""
        return np.arange(len(self.held)) * self.step - self.held_stamp()


def receive(log: PacketLog, stamp: np.ndarray, *, step: float, steps: int) -> Reception:
    """The receiver's rule (module docstring) on the step starts 0, step, ..., steps * step (s)."""
    stamp = np.asarray(stamp, dtype=float)
    n = len(log)
    fate = np.full(n, FATES.index("lost"), dtype=np.int8)
    applied_step = np.full(n, -1, dtype=np.int64)
    arrived = np.flatnonzero(~log.lost)
    order = arrived[np.argsort(log.arrival[arrived], kind="stable")]  # arrival order, ties in sending order
    s = stamp[order]
    newest_before = np.concatenate([[-np.inf], np.maximum.accumulate(s)[:-1]]) if len(s) else s
    late, repeat, newer = s < newest_before, s == newest_before, s > newest_before
    fate[order[late]] = FATES.index("late")
    fate[order[repeat]] = FATES.index("duplicate")
    candidates = order[newer]  # each the newest so far at its arrival, in arrival order
    at = np.ceil((log.arrival[candidates] - TOLERANCE) / step).astype(np.int64)
    at = np.maximum(at, 0)
    following = np.concatenate([at[1:], [np.iinfo(np.int64).max]])
    kept = following > at  # the next newer one lands on a later step: this one is held at its step
    inside = at <= steps
    fate[candidates[kept & inside]] = FATES.index("applied")
    fate[candidates[~kept & inside]] = FATES.index("stale")
    fate[candidates[~inside]] = FATES.index("in_flight")
    applied = candidates[kept & inside]
    applied_step[applied] = at[kept & inside]
    position = np.searchsorted(at[kept & inside], np.arange(steps + 1), side="right") - 1
    held = np.where(position >= 0, applied[np.maximum(position, 0)], -1)
    return Reception(log, stamp, fate, applied_step, held, float(step))


def held_at(log: PacketLog, stamp: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The stamp held at arbitrary times (s): the newest stamp among the arrivals at or before each time (the
    receiver's rule at a step starting there), 0 before the first arrival. Does not depend on the physics step."""
    stamp = np.asarray(stamp, dtype=float)
    times = np.asarray(times, dtype=float)
    arrived = np.flatnonzero(~log.lost)
    order = arrived[np.argsort(log.arrival[arrived], kind="stable")]
    newest = np.maximum.accumulate(stamp[order]) if len(order) else np.zeros(0)
    count = np.searchsorted(log.arrival[order], times + TOLERANCE, side="right")
    return np.where(count > 0, newest[np.maximum(count - 1, 0)] if len(newest) else 0.0, 0.0)


def age_extremes(log: PacketLog, stamp: np.ndarray, horizon: float) -> tuple[float, float]:
    """The least and the largest age t - s*(t) over [0, horizon] (s), in continuous time (each arrival applied at
    once): the range of the delay a run on any physics step sees at its control instants."""
    times = np.concatenate([[0.0], log.arrival[~log.lost]])
    times = np.sort(times[times <= horizon + TOLERANCE])
    held = held_at(log, stamp, times)
    low = float(np.min(times - held))
    ends = np.concatenate([times[1:] - TOLERANCE, [horizon]])  # just before the next arrival, and at the end
    high = float(np.max(ends - held))
    return max(low, 0.0), max(high, 0.0)


class LiveReceiver:
    """The receiver's rule applied while a loop runs, for packets decided as it goes (a deadband): ``arrive(arrival,
    stamp)`` as each packet is put on the wire (its arrival known from the channel, NaN: lost), ``held(i)`` at the
    start of each physics step i = 0, 1, ... in order: the stamp held (s), None before the first arrival. The same
    held sample as ``receive`` on the finished log: a packet is applied from the first step that starts at or after
    its arrival (within ``TOLERANCE``), and the newest stamp among those applied is held."""

    def __init__(self, step: float) -> None:
        import heapq

        self.step = float(step)
        self.stamp: float | None = None
        self.arrival = math.nan  # the held packet's arrival (s)
        self._pending: list[tuple[int, float, float]] = []  # (the step it is applied from, stamp, arrival), a heap
        self._push, self._pop = heapq.heappush, heapq.heappop

    def arrive(self, arrival: float, stamp: float) -> None:
        if arrival == arrival:  # not NaN: the packet arrives
            at = max(math.ceil((arrival - TOLERANCE) / self.step), 0)
            self._push(self._pending, (at, stamp, arrival))

    def held(self, i: int) -> float | None:
        pending = self._pending
        while pending and pending[0][0] <= i:
            _, stamp, arrival = self._pop(pending)  # of equal stamps the first to arrive is the one applied
            if self.stamp is None or stamp > self.stamp:
                self.stamp, self.arrival = stamp, arrival
        return self.stamp
