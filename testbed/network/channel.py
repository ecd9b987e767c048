"""The netem channel simulated without any physics: ``simulate_channel(netem, period=..., duration=..., seed=...)``
gives the ``PacketLog`` of every packet a stream puts on the wire through a netem qdisc, vectorized.

What is applied, and in which order, is the kernel's (``net/sched/sch_netem.c``, ``netem_enqueue``), per packet
in sending order:

1. ``duplicate``: whether a copy is made (drawn first);
2. the loss model (``random``, the 4-state ``state`` or the Gilbert-Elliott ``gemodel``): a loss removes one of
   the copies, so a duplicated packet that is "lost" still goes out once; the copy then passes the loss model
   again (it steps the Markov chain right after its original) and is queued before its original;
3. ``reorder`` with ``gap``: after gap - 1 packets delayed as usual, each packet is sent at once with the reorder
   probability, and the count starts again after one that was;
4. the delay (``delay`` TIME JITTER CORR, uniform or from a distribution table) of every packet not sent at once;
5. ``rate``: the serialization time of the packet, after the last packet still queued (the kernel's
   "time bonus": a packet waits for the queue, not for its own delay plus the queue);
6. departure at the time to send, packets leaving in that order (jitter reorders them); with ``order="fifo"`` a
   packet leaves no earlier than the one queued before it (head-of-line).

Each kind of draw has its own random stream spawned from one ``numpy.random.SeedSequence`` (netem's ``seed``
keyword, else ``seed``), and every recursion (the correlations, the Markov chains, the reorder count, the rate
queue) is causal: the fate of the k-th packet sent depends on the seed and the first k + 1 send times only, so a
stream cut short gives the same fates to the packets it kept. Where this differs from the kernel (the correlation
is applied to the uniform variate before it is mapped, continuous time instead of nanoseconds, a negative delay
drawn from a table clamped to 0 before ``rate``): ``docs/network.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigError
from testbed.network import markov
from testbed.network.netem import Netem, parse
from testbed.network.packets import PacketLog
from testbed.network.tables import TABLE_SCALE

ORDERS = ("netem", "fifo")
#: bytes of one haptic packet at the qdisc (``rate`` serializes it): an Ethernet header (14), IPv4 (20), UDP (8)
#: and a payload of sequence number and padding (8), send stamp, force sample and energy counter (3 x 8)
PACKET_SIZE = 74

#: the random streams of a channel, each spawned from its SeedSequence in this order
_STREAMS = ("duplicate", "loss", "loss_state", "reorder", "delay", "initial")


@dataclass(frozen=True)
class Channel:
    """One direction of a link: a netem description, the period at which the sender puts a packet on the wire
    (s), the order packets leave in (``ORDERS``), the packet size (bytes, for ``rate``) and the seed (netem's own
    ``seed`` keyword wins). The same type carries the remote side's force samples back to the device and, for
    the clocks' timing stream (and a later bilateral remote side), the device's stream forward."""

    netem: Netem
    period: float
    order: str = "netem"
    packet_size: int = PACKET_SIZE
    seed: int = 0

    def __post_init__(self) -> None:
        if self.order not in ORDERS:
            raise ConfigError(f"order = {self.order!r}: must be one of {', '.join(ORDERS)}")
        if not (np.isfinite(self.period) and self.period > 0):
            raise ConfigError(f"period = {self.period!r}: must be a positive time (s)")

    def send_times(self, duration: float) -> np.ndarray:
        """The sample instants 0, period, 2 period, ... up to ``duration`` (s), each sent as one packet."""
        count = int(np.floor(duration / self.period + 1e-9)) + 1
        return np.arange(count) * self.period

    def log(self, duration: float | None = None, *, send: np.ndarray | None = None) -> PacketLog:
        """The packet log of the stream: every ``period`` up to ``duration`` (s), or the packets sent at the
        times ``send`` (s, non-decreasing; e.g. only the samples a deadband lets through)."""
        if send is None:
            if duration is None:
                raise ConfigError("a channel's log needs a duration or the send times")
            send = self.send_times(duration)
        return _simulate(self.netem, np.asarray(send, dtype=float), self.seed, self.order, self.packet_size)

    def stream(self, capacity: int) -> ChannelStream:
        """The channel for packets decided one at a time (``ChannelStream``), at most ``capacity`` of them."""
        return ChannelStream(self, capacity)


def simulate_channel(netem: str | Netem, *, period: float, duration: float, seed: int, order: str = "netem",
                     send: np.ndarray | None = None, packet_size: int = PACKET_SIZE) -> PacketLog:
    """The packet log of a stream through netem (module docstring), without physics.

    netem: the options of a netem line (``"delay 30ms 10ms 25% distribution normal loss gemodel 1% 10% 70% 0.1%"``)
    or a parsed ``Netem``; period: s between packets; duration: s (packets at 0, period, ... <= duration);
    seed: the random streams' seed (netem's ``seed`` keyword overrides it); order: "netem" (jitter reorders) or
    "fifo"; send: the send times (s) instead of every period; packet_size: bytes, for ``rate``.
    """
    spec = parse(netem) if isinstance(netem, str) else netem
    return Channel(spec, float(period), order, int(packet_size), int(seed)).log(duration, send=send)


# ------------------------------------------------------------------------------------------ the simulation


class _Streams:
    """The channel's random streams, one per kind of draw, spawned from one SeedSequence; ``uniform(name, count)``
    is the first ``count`` uniforms in [0, 1) of a stream, the same numbers however many are asked for."""

    def __init__(self, netem: Netem, seed: int) -> None:
        root = np.random.SeedSequence(netem.seed if netem.seed is not None else seed)
        self.seeds = dict(zip(_STREAMS, root.spawn(len(_STREAMS)), strict=True))

    def uniform(self, name: str, count: int) -> np.ndarray:
        return np.random.Generator(np.random.PCG64(self.seeds[name])).random(count)


def _check_send(send: np.ndarray) -> None:
    if send.ndim != 1:
        raise ConfigError(f"send: expected a 1-d array of send times, got shape {send.shape}")
    if len(send) and (not np.all(np.isfinite(send)) or np.any(np.diff(send) < 0)):
        raise ConfigError("send: the send times must be finite and non-decreasing (s)")


@dataclass(frozen=True)
class _Draws:
    """What netem decides for the first n packets of a stream before any time enters (module docstring, steps 1 to
    4): they depend on the seed and the count of packets only, never on the send times. Per log entry (each
    original, then its copy when one was made): ``duplicate``, ``sequence`` (the original's index); ``queued``:
    the entries that passed the loss model, in the order they enter the queue (a copy before its original);
    per queued entry: ``at_once`` (reorder sent it at once) and ``delay`` (s, NaN when sent at once)."""

    entry_of: np.ndarray
    duplicate: np.ndarray
    sequence: np.ndarray
    queued: np.ndarray
    at_once: np.ndarray
    delay: np.ndarray


def _draws(netem: Netem, n: int, seed: int) -> _Draws:
    rng = _Streams(netem, seed)
    initial = rng.uniform("initial", 4)  # the recursions' starting values (the kernel draws them at random)
    orig_pass, clone_made, clone_pass = _positions(netem, n, rng, initial)

    # the log: each original, then its copy if one was made (sequence: the original's index)
    counts = 1 + clone_made.astype(np.int64)
    entry_of = np.cumsum(counts) - counts  # the entry index of each original
    entries = int(counts.sum())
    duplicate = np.zeros(entries, dtype=bool)
    duplicate[entry_of[clone_made] + 1] = True
    sequence = np.repeat(np.arange(n), counts)
    passes = np.empty(entries, dtype=bool)
    passes[entry_of] = orig_pass
    passes[entry_of[clone_made] + 1] = clone_pass

    # the queue: packets that passed the loss model, a copy queued before its original
    order_key = 2 * sequence + ~duplicate
    queued = np.flatnonzero(passes)
    if clone_made.any():
        queued = queued[np.argsort(order_key[queued], kind="stable")]
    at_once = _reordered(netem, len(queued), rng, initial[1])
    delay = np.full(len(queued), np.nan)
    delay[~at_once] = _delays(netem, int((~at_once).sum()), rng, initial[2])
    return _Draws(entry_of, duplicate, sequence, queued, at_once, delay)


def _simulate(netem: Netem, send: np.ndarray, seed: int, order: str, packet_size: int) -> PacketLog:
    _check_send(send)
    n = len(send)
    if n == 0:
        return PacketLog(np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64))
    d = _draws(netem, n, seed)
    log_send = send[d.sequence]
    entries = len(d.sequence)
    queued = d.queued
    now = log_send[queued]
    delayed = ~d.at_once
    time_to_send = now.copy()
    a = now[delayed] + np.maximum(d.delay[delayed], 0.0)
    cost = netem.packet_time(packet_size)
    if cost > 0 and len(a):
        j = np.arange(len(a))
        a = (j + 1) * cost + np.maximum.accumulate(a - j * cost)  # y_j = max(y_{j-1}, a_j) + cost
    time_to_send[delayed] = a
    departure = np.maximum(time_to_send, now)
    _check_limit(netem, now, departure)
    if order == "fifo" and len(departure):
        departure = np.maximum.accumulate(departure)
    arrival = np.full(entries, np.nan)
    arrival[queued] = departure
    return PacketLog(log_send, arrival, d.duplicate, d.sequence)


class ChannelStream:
    """A channel whose packets are decided one at a time while a loop runs (e.g. by a perceptual deadband): the
    k-th packet sent takes the k-th packet's draws of the channel (its copy, its loss, reorder and delay: what
    netem decides per packet, in the order it sees packets), and the queue (``rate``) and the FIFO order are
    those of the packets actually sent. ``send(t)`` puts one packet on the wire at t (s, non-decreasing) and
    returns its entries' arrivals (s, NaN: lost; a copy, if one was made, first); ``log()`` is the log of every
    packet sent, the very numbers ``simulate_channel(..., send=the same times)`` gives. ``capacity``: the most
    packets the stream may send (their draws are made up front, vectorized)."""

    def __init__(self, channel: Channel, capacity: int) -> None:
        self.channel = channel
        self.capacity = int(capacity)
        self._d = _draws(channel.netem, self.capacity, channel.seed) if self.capacity > 0 else None
        self._cost = channel.netem.packet_time(channel.packet_size)
        self._fifo = channel.order == "fifo"
        self._send: list[float] = []
        self._arrival: list[float] = []
        self._position = 0  # the next queued entry
        self._delayed = 0  # delayed entries so far (the rate queue's index j)
        self._rate_max = -np.inf  # max over the delayed entries of a_j - j cost
        self._last_departure = -np.inf
        self._raw: list[float] = []  # each queued entry's departure before the FIFO order (the limit's check)
        if self._d is not None:
            self._queued_at = np.full(len(self._d.sequence), -1, dtype=np.int64)
            self._queued_at[self._d.queued] = np.arange(len(self._d.queued))
            self._entries = np.append(self._d.entry_of, len(self._d.sequence)).tolist()
            self._at_once = self._d.at_once.tolist()
            self._delay = self._d.delay.tolist()
            self._queue_order = self._d.queued.tolist()

    @property
    def sent(self) -> int:
        """Packets sent so far (originals)."""
        return len(self._send)

    def send(self, t: float) -> list[float]:
        k = len(self._send)
        if k >= self.capacity:
            raise ValueError(f"ChannelStream: more than its capacity of {self.capacity} packets")
        if self._send and t < self._send[-1]:
            raise ValueError("ChannelStream: send times must be non-decreasing")
        t = float(t)
        self._send.append(t)
        first, end = self._entries[k], self._entries[k + 1]
        arrivals = [math.nan] * (end - first)
        cost = self._cost
        # the entries of this packet that were queued, in queue order (a copy first): the next ones of the queue
        while self._position < len(self._queue_order) and self._queue_order[self._position] < end:
            entry = self._queue_order[self._position]
            if not self._at_once[self._position]:
                a = t + max(self._delay[self._position], 0.0)
                if cost > 0:
                    j = self._delayed
                    self._rate_max = max(self._rate_max, a - j * cost)
                    a = (j + 1) * cost + self._rate_max
                self._delayed += 1
                departure = max(a, t)
            else:
                departure = t
            self._raw.append(departure)
            if self._fifo:
                departure = self._last_departure = max(departure, self._last_departure)
            arrivals[entry - first] = departure
            self._position += 1
        self._arrival.extend(arrivals)
        return arrivals

    def log(self) -> PacketLog:
        """Every packet sent so far (``PacketLog``), checked against netem's queue limit like a whole stream."""
        n = len(self._send)
        if n == 0 or self._d is None:
            return PacketLog(np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64))
        entries = self._entries[n]
        send = np.asarray(self._send)[self._d.sequence[:entries]]
        arrival = np.asarray(self._arrival)
        queued = self._d.queued[:self._position]
        _check_limit(self.channel.netem, send[queued], np.asarray(self._raw))
        return PacketLog(send, arrival, self._d.duplicate[:entries], self._d.sequence[:entries])


def _positions(netem: Netem, n: int, rng, initial) -> tuple[np.ndarray, ...]:
    """Duplication and loss along netem's sequence of loss checks (each original, then its copy when one was
    made and the original was not lost): a Markov chain over the checks, whose state is the loss model's state
    and whether the next check is a copy's. Returns, per original: it goes out, a copy was made; per copy: it
    goes out."""
    dup = netem.duplicate > 0
    # checks for every original and the copies: about duplicate * n of them (all of them at worst)
    budget = min(2 * n, n + int(netem.duplicate * n + 8 * np.sqrt(n * netem.duplicate) + 64)) if dup else n
    found = _checks(netem, n, budget, rng, initial)
    if found is None:
        found = _checks(netem, n, 2 * n, rng, initial)
    assert found is not None  # 2 n checks hold every original and a copy of each
    return found


def _checks(netem: Netem, n: int, m: int, rng, initial) -> tuple[np.ndarray, ...] | None:
    """``_positions`` over the first m loss checks (each stream's first m draws: the same numbers whatever m),
    or None when they hold fewer than n originals."""
    dup = netem.duplicate > 0
    u = rng.uniform("loss", m) if netem.loss_model != "none" else np.zeros(m)
    d = (markov.correlated_uniform(rng.uniform("duplicate", m), netem.dup_corr, initial[3]) < netem.duplicate
         if dup else np.zeros(m, dtype=bool))
    next_state, lost_at, c, u_breaks, w_breaks = _loss_chain(netem)
    if netem.loss_model == "gemodel":
        w = rng.uniform("loss_state", m)
    elif netem.loss_model == "random":  # correlated by netem's recursion over the checks
        w = (markov.correlated_uniform(u, netem.loss[1], initial[0]) < netem.loss[0]).astype(float)
    else:
        w = np.zeros(m)
    if c == 1 and not dup:
        return ~lost_at(None, None, u, w), np.zeros(n, dtype=bool), np.zeros(0, dtype=bool)
    # the step's map depends on (the bin of u, the bin of w, the copy draw) only: a table over those keys
    u_bin, u_rep = _bins(u, u_breaks)
    w_bin, w_rep = _bins(w, w_breaks)
    width = 2 if dup else 1
    key = (u_bin * np.int16(len(w_rep)) + w_bin) * np.int16(width)
    if dup:
        key += d
    keys = np.arange(len(u_rep) * len(w_rep) * width)[:, None]
    xu, xw, xd = u_rep[keys // (len(w_rep) * width)], w_rep[(keys // width) % len(w_rep)], (keys % width) == 1
    if dup:  # combined state: chain state * 2 + (the next check is a copy's)
        states = np.arange(2 * c)[None, :]
        cs, copy = states // 2, states % 2
        nxt = next_state(cs, xu)
        new = nxt * 2 + ((copy == 0) & xd & ~lost_at(cs, nxt, xu, xw))
    else:
        new = next_state(np.arange(c)[None, :], xu)
    after = markov.run_chain(key, new, 0)
    before: np.ndarray = np.concatenate([[0], after[:-1]])
    if dup:
        kind, before, after = before % 2, before // 2, after // 2  # kind 1: this check is a copy's
    else:
        kind = np.zeros(m, dtype=np.int64)
    lost = lost_at(before, after, u, w)
    originals = np.flatnonzero(kind == 0)[:n]
    if m < 2 * n and (len(originals) < n or (dup and originals[-1] + 1 >= m)):
        return None  # the checks ran out before the last original (and its copy)
    lost_o, dup_o = lost[originals], d[originals]
    made = dup_o & ~lost_o
    copies = originals[made] + 1
    return ~lost_o | dup_o, made, ~lost[copies]


def _bins(x: np.ndarray, breaks: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The bin of each x among the sorted ``breaks`` (bin b: breaks[b-1] <= x < breaks[b]) and a value inside
    each bin (its left end), for the rules x < threshold with thresholds among the breaks."""
    edges = np.unique(np.asarray(breaks, dtype=float))
    if not len(edges):
        return np.zeros(len(x), dtype=np.int16), np.zeros(1)
    index = np.zeros(len(x), dtype=np.int16)
    for edge in edges:  # a handful of thresholds: a comparison each beats a binary search per value
        index += x >= edge
    return index, np.concatenate([[edges[0] - 1.0], edges])


def _loss_chain(netem: Netem):
    """The loss model as a Markov chain over the loss checks: next(state, u), lost(before, after, u, w) (u: the
    transition's uniform; w: the Gilbert-Elliott loss draw, or the random model's loss as 0/1), the number of
    states and the thresholds u and w are compared with. States are 0-based: 4-state 1..4 -> 0..3 (starts in 0,
    transmitted in a gap); Gilbert-Elliott good 0, bad 1 (starts good); one state for random and none."""
    if netem.loss_model == "state":
        p13, p31, p32, p23, p14 = netem.loss
        # loss_4state, one uniform per packet: the new state says whether it was lost (3 or 4)

        def next_state(s, x):
            gap = np.where(x < p14, 3, np.where(x < p13 + p14, 2, 0))
            burst_tx = np.where(x < p23, 2, 1)
            burst_loss = np.where(x < p32, 1, np.where(x < p31 + p32, 0, 2))
            return np.choose(s, [gap, burst_tx, burst_loss, np.zeros_like(gap)])

        def lost_at(before, after, x, w):
            return after >= 2

        return next_state, lost_at, 4, [p14, p13 + p14, p23, p32, p31 + p32], []
    if netem.loss_model == "gemodel":
        p, r, bad_loss, good_loss = netem.loss
        # loss_gilb_ell: the state moves with one uniform, the loss is drawn with a second one at the probability
        # of the state the packet started in

        def next_state(s, x):
            return np.where(s == 0, (x < p).astype(np.int64), np.where(x < r, 0, 1))

        def lost_at(before, after, x, w):
            return w < np.where(before == 0, good_loss, bad_loss)

        return next_state, lost_at, 2, [p, r], [good_loss, bad_loss]

    def one_state(s, x):
        return np.zeros(np.broadcast(s, x).shape, dtype=np.int64)

    def lost_flag(before, after, x, w):
        return w >= 0.5

    return one_state, lost_flag, 1, [], [0.5]


def _reordered(netem: Netem, count: int, rng: _Streams, initial: float) -> np.ndarray:
    """Which of ``count`` queued packets are sent at once (reorder with gap): the k-th draw of the reorder stream
    is taken by packet t + (gap - 1)(1 + successes before it), as netem's counter skips gap - 1 packets after
    each packet sent at once (and at the start)."""
    at_once = np.zeros(count, dtype=bool)
    if netem.reorder <= 0 or netem.gap < 1 or count == 0:
        return at_once
    v = markov.correlated_uniform(rng.uniform("reorder", count), netem.reorder_corr, initial)
    success = v < netem.reorder
    earlier: np.ndarray = np.cumsum(success) - success
    packet = np.arange(count) + (netem.gap - 1) * (1 + earlier)
    at_once[packet[success & (packet < count)]] = True
    return at_once


def _delays(netem: Netem, count: int, rng: _Streams, initial: float) -> np.ndarray:
    """The delay of each of ``count`` delayed packets (s): latency, plus a jitter uniform in [-jitter, jitter) or
    jitter * table[u] / 8192, u correlated by netem's recursion (applied to the uniform before it is mapped)."""
    if netem.jitter <= 0 or count == 0:
        return np.full(count, netem.latency)
    u = markov.correlated_uniform(rng.uniform("delay", count), netem.delay_corr, initial)
    if netem.table is None:
        return netem.latency - netem.jitter + 2.0 * netem.jitter * u
    table = np.asarray(netem.table, dtype=float)
    entry = np.minimum((u * len(table)).astype(np.int64), len(table) - 1)
    return netem.latency + netem.jitter * table[entry] / TABLE_SCALE


def _check_limit(netem: Netem, now: np.ndarray, departure: np.ndarray) -> None:
    """netem drops a packet that finds ``limit`` packets queued; the testbed does not model the overflow: a
    stream that would reach the limit is refused (raise ``limit``)."""
    if len(now) <= netem.limit:
        return
    longest = float(np.max(departure - now))
    gaps = np.diff(now)  # queued in sending order: non-decreasing
    gaps = gaps[gaps > 0]
    if len(gaps) and 2 * (longest / gaps.min() + 1) < netem.limit:
        return  # no window of the longest delay holds that many packets (a copy each at most)
    left = np.searchsorted(np.sort(departure), now, side="right")  # packets gone by each enqueue
    queued = np.arange(len(now)) - np.minimum(left, np.arange(len(now)))
    worst = int(queued.max())
    if worst >= netem.limit:
        raise ConfigError(f"the stream would queue {worst} packets in netem, at its limit of {netem.limit} (netem "
                          "then drops; the testbed does not model that overflow): raise it with limit N",
                          key="netem")
