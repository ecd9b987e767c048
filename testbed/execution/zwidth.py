"""Z-width maps of the bilateral loop (docs/bilateral.md, "Z-width maps"): which wall stiffness x wall damping the
loop renders stably, exact (the rightmost characteristic root of the loop in permanent contact) and measured (each
cell a pressing run on the device, classified by the decay of its contact force), the cells next to the exact
boundary, and the agreement of the two.

Everything here is a pure function of numbers, a trace or the (configuration, summary) pairs of runs: a map comes
out the same whichever engine ran the sweep (one process, a pool, Ray), and can be rebuilt from the runs' JSON
files (``maps_of``). Pieces the single device's stability maps share: ``window_decay_rate`` (the decay
rate of a trace's envelope), ``boundary_adjacent`` (the cells next to the boundary) and ``agreement``.

The measured class of a run: ``execution.decay.contact_stability`` (its rules in that module's docstring).
Where a measured class can differ from the exact one: ``execution.decay`` (its failure modes).

The same maps of the sampled device's virtual wall (docs/sampled.md, "The sampled Z-width"; the section "the
sampled device" below): K x B per servo period and delay, exact by the spectral radius of each cell's sampled loop
with the stability and passivity boundaries per damper (``sampled_boundary``), measured by ``sampled_class`` from
each run's ``servo.contact`` (``sampled_maps_of``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from testbed.physics import bilateral as _bilateral
from testbed.physics.plant import ImpedanceParams

# ------------------------------------------------------------------------------------------------ exact


def exact_stability(params: ImpedanceParams, remote: _bilateral.Remote, operator: _bilateral.Operator,
                    tau_f: float, tau_b: float, damping: float = 0.0) -> dict[str, Any]:
    """The exact class of a cell: the loop in permanent contact (``bilateral.loop_stability``, its drift mode
    left out) with a damping injection ``damping`` (N s/m) at the master, u = -damping v, taken as continuous
    (the device holds it over the control step: a lag of half a step, felt only next to the boundary).
    ``stable`` and ``rightmost`` (the rightmost root's real part, 1/s; None for the four-channel and wave loops,
    whose roots right of the axis are counted, ``bilateral.four_channel_stability``, ``bilateral.wave_stability``,
    not located)."""
    if remote.four_channel or remote.wave:  # counted, not located: the neutral loop's roots in the right half plane
        counted = _bilateral.four_channel_stability if remote.four_channel else _bilateral.wave_stability
        facts = counted(params, remote, operator, tau_f, tau_b, contact=True, damping=damping)
        return {"stable": facts["stable"], "rightmost": None}
    plant = ImpedanceParams(m=params.m, b=params.b + damping, k=params.k)
    facts = _bilateral.loop_stability(plant, remote, operator, tau_f, tau_b, contact=True, count=1)
    return {"stable": facts["stable"], "rightmost": facts["rightmost"][0] if facts["rightmost"] else None}


def boundary_adjacent(stable: np.ndarray) -> np.ndarray:
    """The cells next to the boundary: those with an edge neighbour (up, down, left, right in the grid) of the other
    exact class. stable: (rows, columns) bool; returns the same shape, bool."""
    s = np.asarray(stable, dtype=bool)
    out = np.zeros_like(s)
    out[1:, :] |= s[1:, :] != s[:-1, :]
    out[:-1, :] |= s[:-1, :] != s[1:, :]
    out[:, 1:] |= s[:, 1:] != s[:, :-1]
    out[:, :-1] |= s[:, :-1] != s[:, 1:]
    return out


def agreement(measured: np.ndarray, stable: np.ndarray) -> dict[str, Any]:
    """How the measured classes (array of CLASSES strings) agree with the exact ones (bool, stable): over all cells
    and over the cells not next to the boundary (``boundary_adjacent``); an undecided cell agrees with neither.
    ``cells``, ``agree``, ``away`` (cells not next to the boundary), ``agree_away``, ``fraction_away``."""
    m, s = np.asarray(measured), np.asarray(stable, dtype=bool)
    agree = m == np.where(s, "stable", "unstable")
    away = ~boundary_adjacent(s)
    count = int(away.sum())
    return {"cells": int(m.size), "agree": int(agree.sum()), "away": count, "agree_away": int((agree & away).sum()),
            "fraction_away": float((agree & away).sum() / count) if count else None}


# ------------------------------------------------------------------------------------------------ maps


@dataclass(frozen=True, eq=False)
class ZWidthMap:
    """One Z-width map: an architecture, a controller, a delay pair, and the grid wall_k (N/m) x wall_b (N s/m).

    Arrays are (len(wall_b), len(wall_k)): ``measured`` (CLASSES strings), ``decay_rate`` (1/s, NaN where
    undefined), ``reasons``; ``exact`` (bool, stable) and ``rightmost`` (1/s) of the loop with the map's
    controller, or for TDPA (nonlinear: no exact map) those of the loop without a controller, the reference of
    what it adds (``exact_of``: "controller" or "no controller"); for an architecture without an exact class
    (``bilateral.NO_EXACT``: none today) no exact map at all: ``exact_of`` "none", ``exact`` all False,
    ``rightmost`` NaN, and the reason in the JSON and the printed line. The four-channel and wave loops' exact classes
    are counted, not located: their ``rightmost`` is NaN."""

    architecture: str
    controller: str
    damping: float
    tau_f: float
    tau_b: float
    wall_k: tuple[float, ...]
    wall_b: tuple[float, ...]
    measured: np.ndarray
    decay_rate: np.ndarray
    reasons: np.ndarray
    exact: np.ndarray
    rightmost: np.ndarray
    exact_of: str = "controller"
    runs: np.ndarray = field(default_factory=lambda: np.empty(0), compare=False, repr=False)

    @property
    def round_trip(self) -> float:
        """tau_f + tau_b (s): the loop's roots depend on it alone (every loop through the channels crosses both)."""
        return self.tau_f + self.tau_b

    def agreement(self) -> dict[str, Any] | None:
        """``agreement`` of the measured and exact classes (None for TDPA: it has no exact map)."""
        return agreement(self.measured, self.exact) if self.exact_of == "controller" else None

    def largest_stable(self, which: str = "measured") -> list[float | None]:
        """Per wall_b row: the largest wall_k of the grid up to which every cell (from the smallest) is stable
        (N/m; None: not even the first), ``which`` = "measured" or "exact"."""
        ok = self.measured == "stable" if which == "measured" else self.exact
        out: list[float | None] = []
        for row in ok:
            bad = np.flatnonzero(~row)
            last = (bad[0] if bad.size else len(row)) - 1
            out.append(float(self.wall_k[last]) if last >= 0 else None)
        return out

    def to_json(self) -> dict[str, Any]:
        agree = self.agreement()
        return {"architecture": self.architecture, "controller": self.controller, "damping": self.damping,
                "tau_f": self.tau_f, "tau_b": self.tau_b, "round_trip": self.round_trip,
                "wall_k": list(self.wall_k), "wall_b": list(self.wall_b), "measured": self.measured.tolist(),
                "reasons": self.reasons.tolist(),
                "decay_rate": [[None if not math.isfinite(v) else float(v) for v in row] for row in self.decay_rate],
                "exact": self.exact.tolist(), "rightmost": self.rightmost.tolist(), "exact_of": self.exact_of,
                "exact_reason": _bilateral.NO_EXACT.get(self.architecture) if self.exact_of == "none" else None,
                "next_to_boundary": boundary_adjacent(self.exact).tolist(), "agreement": agree,
                "largest_stable_measured": self.largest_stable("measured"),
                "largest_stable_exact": self.largest_stable("exact") if self.exact_of != "none" else None}


def _controller_of(config: Mapping[str, Any]) -> tuple[str, float]:
    """(label, damping N s/m) of a run's controller: none, damping or tdpa."""
    table = config.get("controller") or {}
    kind = table.get("kind", "none")
    return kind, float(table.get("damping") or 0.0) if kind == "damping" else 0.0


def _delays(config: Mapping[str, Any]) -> tuple[float, float]:
    """(tau_f, tau_b) of a run (s); constant delays only."""
    for table in ("delay", "delay_forward"):
        if table in config and config[table].get("kind") != "constant":
            raise ValueError(f"a Z-width map needs constant delays ({table}.kind = {config[table].get('kind')!r})")
    tau_f = float(config["delay_forward"]["value"]) if "delay_forward" in config else 0.0
    return tau_f, float(config["delay"]["value"])


def maps_of(runs: Iterable[tuple[Mapping[str, Any], Mapping[str, Any]]], *, exact: bool = True) -> list[ZWidthMap]:
    """The Z-width maps of a sweep's runs, given as (resolved configuration, summary) pairs (a ``RunResult``'s
    ``config`` and ``summary``, or a run's JSON file): grouped by architecture, controller and delay pair, each
    group's cells on its grid of (wall_k, wall_b); the measured class from each summary's
    ``bilateral.contact_stability``; with ``exact``, the exact class of every cell (``exact_stability``; without,
    the exact arrays are all False and NaN)."""
    from testbed.execution.experiment import from_config

    groups: dict[tuple, dict[tuple[float, float], tuple[Mapping, Mapping]]] = {}
    for config, summary in runs:
        remote = config["remote"]
        kind, damping = _controller_of(config)
        key = (remote["architecture"], kind, damping, *_delays(config))
        cell = (float(remote["wall_k"]), float(remote["wall_b"]))
        groups.setdefault(key, {})[cell] = (config, summary)
    maps = []
    for (arch, kind, damping, tau_f, tau_b), cells in groups.items():
        ks, bs, (measured, reasons, rate, stable, rightmost, names) = _map_grid(cells)
        for (k, b), (config, summary) in cells.items():
            i, j = bs.index(b), ks.index(k)
            facts = (summary.get("bilateral") or {}).get("contact_stability") or {}
            measured[i, j] = facts.get("class", "undecided")
            reasons[i, j] = facts.get("reason") or ""
            rate[i, j] = facts["decay_rate"] if facts.get("decay_rate") is not None else np.nan
            names[i, j] = config.get("name", "")
            if exact and arch not in _bilateral.NO_EXACT:
                exp = from_config(config)
                facts = exact_stability(exp.plant, exp.remote, exp.operator, tau_f, tau_b,
                                        damping if kind == "damping" else 0.0)
                stable[i, j] = facts["stable"]
                rightmost[i, j] = facts["rightmost"] if facts["rightmost"] is not None else np.nan
        maps.append(ZWidthMap(arch, kind, damping, tau_f, tau_b, ks, bs, measured.astype(str), rate,
                              reasons.astype(str), stable, rightmost,
                              "none" if arch in _bilateral.NO_EXACT else "no controller" if kind == "tdpa"
                              else "controller", names.astype(str)))
    order = {"none": 0, "damping": 1, "tdpa": 2}
    return sorted(maps, key=lambda m: (m.architecture, order.get(m.controller, 3), m.round_trip))


def _map_grid(cells) -> tuple[tuple[float, ...], tuple[float, ...], tuple[np.ndarray, ...]]:
    """The stiffnesses and dampings of a map's cells (keys (k, b), each sorted) and its arrays, rows b, columns k:
    the measured class ("undecided" until set), its reason ("missing"), the decay rate, the exact class (False),
    the exact figure (the rightmost root's real part, or the spectral radius; NaN) and the run names ("")."""
    ks = tuple(sorted({k for k, _ in cells}))
    bs = tuple(sorted({b for _, b in cells}))
    shape = (len(bs), len(ks))
    return ks, bs, (np.full(shape, "undecided", dtype=object), np.full(shape, "missing", dtype=object),
                    np.full(shape, np.nan), np.zeros(shape, dtype=bool), np.full(shape, np.nan),
                    np.full(shape, "", dtype=object))


def largest_stable_stiffness(params: ImpedanceParams, remote: _bilateral.Remote, operator: _bilateral.Operator,
                             tau_f: float, tau_b: float, *, damping: float = 0.0, lo: float = 1e2, hi: float = 1e5,
                             points: int = 24, rtol: float = 1e-3) -> float | None:
    """The largest wall stiffness (N/m) up to which the loop in permanent contact is stable from ``lo`` on, at
    ``remote``'s wall_b and the delays (s), exact: the first stable-to-unstable change of a geometric scan of
    ``points`` stiffnesses in [lo, hi], bisected (in log) to ``rtol``. ``hi`` if stable over the whole scan, None
    if unstable at ``lo``."""
    import dataclasses

    def stable(k: float) -> bool:
        return exact_stability(params, dataclasses.replace(remote, wall_k=float(k)), operator, tau_f, tau_b,
                               damping)["stable"]

    return first_unstable_edge(stable, lo=lo, hi=hi, points=points, rtol=rtol)


def first_unstable_edge(stable: Callable[[float], bool], *, lo: float, hi: float, points: int,
                        rtol: float) -> float | None:
    """The largest stiffness (N/m) up to which ``stable`` (stiffness -> stable?) holds from ``lo`` on: the first
    stable-to-unstable change of a geometric scan of ``points`` stiffnesses in [lo, hi], bisected (in log) to
    ``rtol``. ``hi`` if stable over the whole scan, None if unstable at ``lo``. Shared by the exact bisection
    (``largest_stable_stiffness``) and the measured one on pressing runs (``execution.frontier``)."""
    scan = np.geomspace(lo, hi, points)
    if not stable(scan[0]):
        return None
    for a, b in zip(scan[:-1], scan[1:], strict=True):
        if not stable(b):
            while b / a > 1 + rtol:
                mid = math.sqrt(a * b)
                a, b = (mid, b) if stable(mid) else (a, mid)
            return float(a)
    return float(hi)


def wall_impedance_on_axis(params: ImpedanceParams, remote: _bilateral.Remote, operator: _bilateral.Operator,
                           round_trip: float, omega: np.ndarray, *, damping: float = 0.0) -> np.ndarray:
    """Z(j omega) = wall_k + j omega wall_b (N/m) that puts a root of the loop in permanent contact at s = j omega
    (D-subdivision), from the loop's transfer functions (written here from the equations of docs/bilateral.md,
    independently of ``bilateral.loop_matrices``). With the master P_m = m s^2 + (b + damping) s (+ the hand:
    its mass on m, its damping on b, its stiffness k_h), the slave P_s = mass s^2 + damping_s s, the coupling
    C = coupling_k + coupling_b s, the wall Z and E = e^{-s T} (T the round trip: every loop through the channels
    crosses both, so the roots depend on tau_f + tau_b alone):

        position-force:     P_m (P_s + C + Z) + E C Z = 0         ->  Z = -P_m (P_s + C) / (P_m + E C)
        position-position:  P_m (P_s + C + Z) + E C (P_s + Z) = 0 ->  Z = -(P_m (P_s + C) + E C P_s) / (P_m + E C)
    """
    s = 1j * np.asarray(omega, dtype=float)
    hand = operator.impedance
    m = params.m + (operator.mass if hand else 0.0)
    b = params.b + damping + (operator.damping if hand else 0.0)
    pm = m * s * s + b * s + (operator.stiffness if hand else 0.0)
    ps = remote.mass * s * s + remote.damping * s
    c = remote.coupling_k + remote.coupling_b * s
    e = np.exp(-s * round_trip)
    if remote.position_force:
        return -pm * (ps + c) / (pm + e * c)
    return -(pm * (ps + c) + e * c * ps) / (pm + e * c)


def boundary_curve(params: ImpedanceParams, remote: _bilateral.Remote, operator: _bilateral.Operator,
                   round_trip: float, *, damping: float = 0.0, k_hi: float = 1e5,
                   points: int = 200_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact boundary (D-subdivision curve) in the (wall_k, wall_b) plane: (omega rad/s, wall_k N/m, wall_b
    N s/m) where a root of the loop in permanent contact sits at s = j omega (``wall_impedance_on_axis``), for
    omega in (0, omega_max], omega_max = 4 sqrt((k_hi + coupling_k) / mass) (above it the wall needed exceeds
    k_hi: Z ~ -mass s^2 there), sampled at ``points`` frequencies (fine enough to resolve e^{-j omega T}: about
    2 pi / (T omega_max / points), thousands of samples per turn). Stiffness and damping change only where this
    curve is crossed."""
    top = 4.0 * math.sqrt((k_hi + remote.coupling_k) / remote.mass)
    omega = np.linspace(top / points, top, points)
    z = wall_impedance_on_axis(params, remote, operator, round_trip, omega, damping=damping)
    return omega, z.real, z.imag / omega


def stable_edge(params: ImpedanceParams, remote: _bilateral.Remote, operator: _bilateral.Operator,
                round_trip: float, wall_b: Sequence[float], *, damping: float = 0.0, lo: float = 1e2,
                hi: float = 1e5, stable_at: Callable[[_bilateral.Remote], bool] | None = None,
                points: int = 200_000) -> list[float | None]:
    """The Z-width's stiffness edge: for each wall damping of ``wall_b`` (N s/m), the largest wall stiffness (N/m)
    up to which the loop in permanent contact is stable from ``lo`` on, from one boundary curve: the smallest
    wall_k > lo where ``boundary_curve`` crosses that damping (refined on omega to rounding), provided the loop is
    stable at ``lo`` (its roots, ``exact_stability``, computed again only where the curve crosses wall_k = lo
    between two dampings; None if not); ``hi`` if the curve does not cross below it.
    Along a line of constant damping the roots move continuously with the stiffness, so stability is lost where
    the curve is first crossed. Agrees with ``largest_stable_stiffness`` to its bisection (tests). ``stable_at``
    (the remote side at wall_k = lo -> stable?) replaces the roots' verdict at ``lo`` (e.g. an argument-principle
    count, ``execution.frontier.unstable_roots``); ``points`` is the boundary curve's (``boundary_curve``)."""
    import dataclasses

    from scipy.optimize import brentq

    omega, k, b = boundary_curve(params, remote, operator, round_trip, damping=damping, k_hi=hi, points=points)

    def at(w: float) -> complex:
        return complex(wall_impedance_on_axis(params, remote, operator, round_trip, np.array([w]),
                                              damping=damping)[0])

    def crosses(b0: float, b1: float) -> bool:  # does the curve cross the segment wall_k = lo, b in [b0, b1]?
        side = np.sign(k - lo)
        change = np.flatnonzero(side[:-1] != side[1:])
        at_lo = b[change] + (b[change + 1] - b[change]) * (lo - k[change]) / (k[change + 1] - k[change])
        return bool(np.any((at_lo >= min(b0, b1) - 1e-9) & (at_lo <= max(b0, b1) + 1e-9)))

    out: list[float | None] = []
    known: tuple[float, bool] | None = None  # (wall_b, stable at lo): roots only where the curve separates them
    for level in wall_b:
        if known is None or crosses(known[0], float(level)):
            start = dataclasses.replace(remote, wall_k=lo, wall_b=float(level))
            known = (float(level), stable_at(start) if stable_at is not None else
                     exact_stability(params, start, operator, round_trip / 2, round_trip / 2, damping)["stable"])
        if not known[1]:
            out.append(None)
            continue
        d = b - level
        best = hi
        for i in np.flatnonzero((np.sign(d[:-1]) != np.sign(d[1:])) & (np.minimum(k[:-1], k[1:]) < hi)):
            w = brentq(lambda x, level=level: at(x).imag / x - level, omega[i], omega[i + 1], xtol=1e-14,
                       rtol=4 * np.finfo(float).eps)
            kw = at(w).real
            if lo < kw < best:
                best = kw
        out.append(float(best))
    return out


def summary_rows(maps: Sequence[ZWidthMap]) -> list[dict[str, Any]]:
    """One row per map: architecture, controller, round trip (s), cells, the agreement away from the boundary, the
    stable fractions measured and exact."""
    rows = []
    for m in maps:
        agree = m.agreement()
        rows.append({"architecture": m.architecture, "controller": m.controller, "round_trip": m.round_trip,
                     "cells": int(m.measured.size),
                     "measured_stable": int(np.sum(m.measured == "stable")),
                     "exact_stable": int(np.sum(m.exact)), "exact_of": m.exact_of,
                     "undecided": int(np.sum(m.measured == "undecided")),
                     "away": agree["away"] if agree else None, "agree_away": agree["agree_away"] if agree else None,
                     "fraction_away": agree["fraction_away"] if agree else None})
    return rows


# ------------------------------------------------------------------------------------------------ sweeps


def check_map_experiment(exp) -> None:
    """ConfigError (one line, naming the file) unless ``exp`` is a Z-width sweep: a bilateral loop
    (``[remote] kind = "mujoco"``) with constant delays, sweeping ``remote.wall_k`` and ``remote.wall_b``; or a
    virtual wall on the sampled device (``check_sampled_map_experiment``)."""
    from testbed.errors import ConfigError
    from testbed.execution.experiment import require_one_axis

    require_one_axis(exp, "zwidth")
    if is_sampled_map(exp):
        return check_sampled_map_experiment(exp)
    where = exp.source or exp.name
    keys = {key for key, _ in exp.sweep}
    if not exp.bilateral:
        raise ConfigError(f"{where}: a Z-width map is of the bilateral loop: set [remote] kind = 'mujoco'")
    missing = [key for key in ("remote.wall_k", "remote.wall_b") if key not in keys]
    if missing:
        raise ConfigError(f"{where}: a Z-width map sweeps {' and '.join(missing)} ([sweep] lists of values)")
    for run in exp.runs():
        for name, profile in (("delay", run.delay), ("delay_forward", run.delay_forward)):
            if profile is not None and not profile.constant:
                raise ConfigError(f"{where}: a Z-width map needs constant delays ({name}.kind = 'constant'): its "
                                  "exact map is that of the loop's roots")


def maps_from_folder(exp, folder) -> list[ZWidthMap] | list[SampledZWidthMap]:
    """The maps of a Z-width sweep already run into ``folder`` (``testbed run EXP --out folder``, by any engine):
    every point's ``<run>.json``, read bounded; ConfigError naming the first missing ones."""
    import json
    from pathlib import Path

    from testbed.config.schema import MAX_FILE_BYTES
    from testbed.errors import ConfigError
    from testbed.store.files import read_bounded

    def not_a_run(p: Path) -> Callable[[str], Exception]:  # read_bounded's error for the run JSON p
        return lambda why: ConfigError(f"{p}: {why}")

    check_map_experiment(exp)
    folder = Path(folder)
    pairs, missing = [], []
    for point in exp.runs():
        path = folder / f"{point.name}.json"
        if not path.is_file():
            missing.append(path.name)
            continue
        try:
            data = json.loads(read_bounded(path, MAX_FILE_BYTES, not_a_run(path)))
            pairs.append((data["config"], data["summary"]))
        except (ValueError, KeyError, TypeError) as err:
            raise ConfigError(f"{path}: not a run's JSON ({type(err).__name__}: {err})") from None
    if missing:
        raise ConfigError(f"{folder}: {len(missing)} of the {len(exp.runs())} runs of {exp.name} are missing "
                          f"(first: {', '.join(missing[:3])}): run the sweep there first")
    return sampled_maps_of(pairs) if is_sampled_map(exp) else maps_of(pairs)


def map_lines(maps: Sequence[ZWidthMap] | Sequence[SampledZWidthMap]) -> list[str]:
    """One line per map and a last one with the agreement over every map that has an exact counterpart."""
    if maps and isinstance(maps[0], SampledZWidthMap):
        return sampled_map_lines(cast(Sequence[SampledZWidthMap], maps))
    maps = cast(Sequence[ZWidthMap], maps)
    lines, away, agree = [], 0, 0
    for m in maps:
        a = m.agreement()
        head = (f"{m.architecture}, {m.controller}{f' {m.damping:g} N s/m' if m.controller == 'damping' else ''}, "
                f"round trip {1e3 * m.round_trip:g} ms: {m.measured.size} cells, measured stable "
                f"{int(np.sum(m.measured == 'stable'))}, undecided {int(np.sum(m.measured == 'undecided'))}")
        if m.exact_of == "none":
            lines.append(f"{head}; no exact map: {_bilateral.NO_EXACT[m.architecture]}")
            continue
        if a is None:
            lines.append(f"{head}; exact stable without the controller {int(np.sum(m.exact))} (no exact map: TDPA "
                         "is nonlinear)")
            continue
        away, agree = away + a["away"], agree + a["agree_away"]
        share = f" ({100 * a['fraction_away']:.1f} %)" if a["fraction_away"] is not None else ""
        lines.append(f"{head}, exact stable {int(np.sum(m.exact))}; agreement away from the boundary "
                     f"{a['agree_away']}/{a['away']}{share}")
    if away:
        lines.append(f"agreement of measured and exact classes on the cells not next to the boundary: {agree}/{away} "
                     f"({100 * agree / away:.1f} %; target 98 %)")
    return lines


# ------------------------------------------------------------------------------------------------ the sampled device

#: the sampled map's dead zone on the measured decay rate ln(r) / T (1/s): |rate| at most this is undecided
SAMPLED_DEAD_ZONE = 0.05
#: the sweep keys a sampled Z-width map needs (its axes: the wall's stiffness K and damper B)
SAMPLED_AXES = ("environment.k", "environment.damping")
#: wall dampers (N s/m) at which the figure's exact and passivity boundaries are drawn, between the grid's ends
BOUNDARY_POINTS = 61


def is_sampled_map(exp) -> bool:
    """A Z-width experiment of the sampled device (a virtual wall the servo renders), not of the bilateral loop."""
    return not exp.bilateral and exp.environment.kind == "virtual_wall"


def sampled_class(summary: Mapping[str, Any], period: float) -> dict[str, Any]:
    """The measured class of a pressing run into a virtual wall, from its summary's ``servo.contact``
    (``execution.sampled.contact_growth``): ``class`` (CLASSES), ``reason``, ``rate`` (ln r / T, 1/s, or None).
    In order: a run stopped at the position bound is unstable (diverged); no contact: undecided; a run that left the
    wall after its first contact is unstable (pressed from its face by a constant force, a stable linear wall stays
    in contact; an unstable one grows until it leaves and then chatters in a bounded cycle, which a bound test alone
    would call stable); else the growth factor r of its contact window as the rate ln(r) / T against
    ``SAMPLED_DEAD_ZONE``: below stable, above unstable, inside undecided; a response that decayed below the fit's
    floor too fast to fit is stable; no growth factor for another reason: undecided."""
    out: dict[str, Any] = {"class": "undecided", "reason": "", "rate": None}
    if summary.get("status") == "stopped" or (summary.get("verdict") or {}).get("reason") == "diverged":
        return {**out, "class": "unstable", "reason": "diverged"}
    contact = (summary.get("servo") or {}).get("contact")
    if not contact:
        return {**out, "reason": "no servo.contact in the summary (not a virtual wall on the sampled device)"}
    if contact.get("first_contact_at") is None:
        return {**out, "reason": "no contact"}
    if contact.get("left_wall_at") is not None:
        return {**out, "class": "unstable", "reason": f"left the wall at {contact['left_wall_at']:g} s"}
    rho = contact.get("growth_factor")
    if rho is None:
        why = contact.get("reason") or "no growth factor"
        if "below the floor" in why:
            return {**out, "class": "stable", "reason": "decayed below the fit's floor"}
        return {**out, "reason": why}
    rate = math.log(rho) / period if rho > 0 else -math.inf
    if rate < -SAMPLED_DEAD_ZONE:
        return {**out, "class": "stable", "reason": "decaying in contact", "rate": rate}
    if rate > SAMPLED_DEAD_ZONE:
        return {**out, "class": "unstable", "reason": "growing in contact", "rate": rate}
    return {**out, "reason": f"dead zone: |ln r / T| <= {SAMPLED_DEAD_ZONE:g} 1/s", "rate": rate}


@dataclass(frozen=True, eq=False)
class SampledBoundary:
    """The exact edges of a sampled map's loop against the wall damper: per ``damping`` (N s/m), ``intervals`` (the
    stable open intervals of K, N/m, ``physics.sampled.stable_stiffness_intervals``; inf ends as math.inf),
    ``k_max`` (N/m, the end of the one from K = 0+; inf: every K) and ``k_passive`` (N/m, Colgate and Schenkel's
    passive limit, ``physics.sampled.k_passive``; None where it does not apply)."""

    damping: tuple[float, ...]
    intervals: tuple[tuple[tuple[float, float], ...], ...]
    k_max: tuple[float, ...]
    k_passive: tuple[float | None, ...]

    def to_json(self) -> dict[str, Any]:
        def num(v: float | None) -> float | None:
            return None if v is None or math.isinf(v) else float(v)

        return {"damping": list(self.damping), "k_max": [num(v) for v in self.k_max],
                "k_passive": [num(v) for v in self.k_passive],
                "intervals": [[[num(a), num(b)] for a, b in row] for row in self.intervals]}


def sampled_boundary(loop, damping: Sequence[float]) -> SampledBoundary:
    """The exact ``SampledBoundary`` of ``loop`` (``physics.sampled.SampledLoop``, its own K and B ignored) at the
    wall dampers ``damping`` (N s/m)."""
    import dataclasses

    from testbed.physics import sampled as _s

    rows, tops, passive = [], [], []
    for b in damping:
        at = dataclasses.replace(loop, damping=float(b))
        intervals = _s.stable_stiffness_intervals(at)
        rows.append(intervals)
        tops.append(intervals[0][1] if intervals and intervals[0][0] == 0.0 else 0.0)
        with np.errstate(invalid="ignore"):  # k_passive's bounded search meets an infinite ratio where g1 <= 0
            passive.append(_s.k_passive(at).k)
    return SampledBoundary(tuple(float(b) for b in damping), tuple(rows), tuple(tops), tuple(passive))


@dataclass(frozen=True, eq=False)
class SampledZWidthMap:
    """One Z-width map of the sampled device: a servo period and delay, the grid K (N/m) x B (N s/m) of the virtual
    wall. Arrays are (len(damping), len(k)): ``measured`` (CLASSES strings, ``sampled_class``), ``rate`` (the
    measured ln r / T, 1/s, NaN where none), ``reasons``; ``exact`` (bool: spectral radius < 1) and
    ``spectral_radius`` of the cell's sampled loop (``execution.sampled.sampled_loop``). ``grid`` is the exact
    boundary at the grid's dampers, ``fine`` the same at ``BOUNDARY_POINTS`` dampers between its ends (the
    figure's curves). ``loop`` describes the loop (m, b, velocity, cut-off)."""

    period: float
    delay: float
    k: tuple[float, ...]
    damping: tuple[float, ...]
    measured: np.ndarray
    rate: np.ndarray
    reasons: np.ndarray
    exact: np.ndarray
    spectral_radius: np.ndarray
    grid: SampledBoundary
    fine: SampledBoundary
    loop: Mapping[str, Any] = field(default_factory=dict)
    runs: np.ndarray = field(default_factory=lambda: np.empty(0), compare=False, repr=False)

    @property
    def rate_hz(self) -> float:
        """The servo rate 1 / T (Hz)."""
        return 1.0 / self.period

    def agreement(self) -> dict[str, Any]:
        """``agreement`` of the measured and exact classes."""
        return agreement(self.measured, self.exact)

    def to_json(self) -> dict[str, Any]:
        return {"kind": "sampled", "period": self.period, "rate": self.rate_hz, "delay_periods": self.delay,
                "k": list(self.k), "damping": list(self.damping), "loop": dict(self.loop),
                "measured": self.measured.tolist(), "reasons": self.reasons.tolist(),
                "rate_measured": [[None if not math.isfinite(v) else float(v) for v in row] for row in self.rate],
                "exact": self.exact.tolist(), "spectral_radius": self.spectral_radius.tolist(),
                "next_to_boundary": boundary_adjacent(self.exact).tolist(), "agreement": self.agreement(),
                "boundary": self.grid.to_json(), "boundary_fine": self.fine.to_json()}


def sampled_maps_of(runs: Iterable[tuple[Mapping[str, Any], Mapping[str, Any]]]) -> list[SampledZWidthMap]:
    """The sampled Z-width maps of a sweep's runs, as (resolved configuration, summary) pairs: one map per servo
    period and delay (in periods, as the loop reads it: a constant ``[delay]`` of tau is ceil(tau / T) periods, plus
    ``device.compute_delay``), its cells the (environment.k, environment.damping) of the runs. Sorted by rate, then
    delay."""
    from testbed.execution.experiment import from_config
    from testbed.execution.sampled import sampled_loop
    from testbed.physics import sampled as _s

    groups: dict[tuple, dict[tuple[float, float], tuple]] = {}
    for config, summary in runs:
        loop, why = sampled_loop(from_config(config))
        if loop is None:
            raise ValueError(f"{config.get('name', '?')}: no exact sampled loop: {why}")
        key = (loop.T, loop.total_delay, loop.m, loop.b, loop.velocity, loop.cutoff)
        groups.setdefault(key, {})[(loop.k, loop.damping)] = (loop, config, summary)
    maps = []
    for (period, delay, m, b, velocity, cutoff), cells in groups.items():
        ks, bs, (measured, reasons, rate, stable, rho, names) = _map_grid(cells)
        base = None
        for (k, d), (loop, config, summary) in cells.items():
            i, j = bs.index(d), ks.index(k)
            facts = sampled_class(summary, period)
            measured[i, j], reasons[i, j] = facts["class"], facts["reason"]
            rate[i, j] = facts["rate"] if facts["rate"] is not None else np.nan
            names[i, j] = config.get("name", "")
            rho[i, j] = _s.spectral_radius(loop)
            stable[i, j] = rho[i, j] < 1.0 - _s.STABILITY_MARGIN
            base = loop
        assert base is not None
        fine = [float(b) for b in np.linspace(bs[0], bs[-1], BOUNDARY_POINTS)] if bs[-1] > bs[0] else list(bs)
        maps.append(SampledZWidthMap(period, delay, ks, bs, measured.astype(str), rate, reasons.astype(str), stable,
                                     rho, sampled_boundary(base, bs), sampled_boundary(base, fine),
                                     {"m": m, "b": b, "velocity": velocity, "cutoff": cutoff,
                                      "delay_samples": base.delay,
                                      "compute_delay": base.compute_delay}, names.astype(str)))
    return sorted(maps, key=lambda z: (z.rate_hz, z.delay))


def check_sampled_map_experiment(exp) -> None:
    """ConfigError (one line, naming the file and the key) unless ``exp`` is a sampled Z-width sweep: a virtual wall
    on the linear sampled device (no encoder, Coulomb friction or force limit) pressed by a step, with a constant
    delay, sweeping ``environment.k`` and ``environment.damping``."""
    from testbed.errors import ConfigError
    from testbed.physics.inputs import Step

    where = exp.source or exp.name
    keys = {key for key, _ in exp.sweep}
    missing = [key for key in SAMPLED_AXES if key not in keys]
    if missing:
        raise ConfigError(f"{where}: a sampled Z-width map sweeps {' and '.join(missing)} ([sweep] lists of "
                          f"values; swept: {', '.join(sorted(keys)) or 'nothing'})")
    for run in exp.runs():
        if not run.delay.constant or getattr(run.delay, "network", False):
            raise ConfigError(f"{where}: a sampled Z-width map needs a constant delay (delay.kind = 'constant'): its "
                              "exact map is that of the loop's spectral radius")
        for key, value in (("device.encoder", run.device.encoder), ("device.coulomb", run.device.coulomb),
                           ("device.force_limit", run.device.force_limit)):
            if value > 0:
                raise ConfigError(f"{where}: {key} = {value:g}: a sampled Z-width map is of the linear loop "
                                  "(set it to 0)")
        if not isinstance(run.input, Step) or run.input.amplitude <= 0:
            raise ConfigError(f"{where}: input: a sampled Z-width map presses each wall with a step of force > 0 "
                              "(input.kind = 'step', amplitude > 0)")
        if run.controller is not None and run.controller.kind not in ("none",):
            raise ConfigError(f"{where}: controller.kind = {run.controller.kind!r}: a sampled Z-width map is of "
                              "the virtual wall alone")


def sampled_map_lines(maps: Sequence[SampledZWidthMap]) -> list[str]:
    """One line per sampled map and a last one with the agreement over every map."""
    lines, away, agree = [], 0, 0
    for z in maps:
        a = z.agreement()
        away, agree = away + a["away"], agree + a["agree_away"]
        share = f" ({100 * a['fraction_away']:.1f} %)" if a["fraction_away"] is not None else ""
        lines.append(f"sampled virtual wall at {z.rate_hz / 1e3:g} kHz, delay {z.delay:g} period(s): "
                     f"{z.measured.size} cells, measured stable {int(np.sum(z.measured == 'stable'))}, undecided "
                     f"{int(np.sum(z.measured == 'undecided'))}, exact stable {int(np.sum(z.exact))}; agreement "
                     f"away from the boundary {a['agree_away']}/{a['away']}{share}")
    if away:
        lines.append(f"agreement of measured and exact classes on the cells not next to the boundary: {agree}/{away} "
                     f"({100 * agree / away:.1f} %; target 98 %)")
    return lines


def sampled_summary_rows(maps: Sequence[SampledZWidthMap]) -> list[dict[str, Any]]:
    """One row per sampled map: rate (Hz), delay (periods), cells, the agreement away from the boundary, the stable
    counts measured and exact, K_max and K_passive at the grid's smallest damper (N/m)."""
    rows = []
    for z in maps:
        a = z.agreement()
        rows.append({"rate": z.rate_hz, "delay_periods": z.delay, "cells": int(z.measured.size),
                     "measured_stable": int(np.sum(z.measured == "stable")), "exact_stable": int(np.sum(z.exact)),
                     "undecided": int(np.sum(z.measured == "undecided")), "away": a["away"],
                     "agree_away": a["agree_away"], "fraction_away": a["fraction_away"],
                     "k_max_at_first_damping": z.grid.to_json()["k_max"][0],
                     "k_passive_at_first_damping": z.grid.to_json()["k_passive"][0]})
    return rows
