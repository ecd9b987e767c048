"""The largest stable wall stiffness across the PHANToM Premium 1.5's workspace (docs/devices.md, "Stability
across the workspace"): the exact K_max of the loop linearized at each pose per delay, and pressing runs of the
device beside it, classed by the decay of their spring force.

Exact: at a pose q the paper's spring per axis, linearized (``device3.linearized_phantom``: M(q) dq'' = J^T (F_h -
b J dq' - K J dq(t - tau))), is stable exactly for 0 < K < K_max(q, tau); the loop splits along the tip-space
effective masses into scalar loops, so K_max is the smallest of their closed-form stiffness margins (the tests
check it against the whole loop's rightmost root, ``LinearizedLoop.roots``, either side of K_max). Poses: M(q)
and J(q)^T J(q) do not depend on q1 (a turn of the whole arm about the vertical axis), so the map is over (q2, q3)
at q1 = 0, where the tip moves in the workspace's (x, z) plane.

Measured: a step push along a direction at the pose, the spring at K = factor x K_max, a constant delay; the class
of the run from the decay of f_wall (the spring's force along the push, ``decay.contact_stability``; a run's
summary has it as ``axes3.spring_stability``).

The map of an experiment's ``[workspace]`` table (``workspace_spec``): its pressing runs as the points of an
experiment the sweep engine runs (``pressing_runs``; ``testbed.sweep.workspace.run_map``), set beside the exact map
(``map_of``: a ``WorkspaceMap``, its agreement away from the boundary).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.errors import ConfigError
from testbed.execution import decay
from testbed.physics import device, device3, inputs, phantom, profiles
from testbed.physics.plant import ImpedanceParams


def stiffness_max(q: Sequence[float], b: float, tau: float) -> float:
    """The largest stable spring K_max (N/m) of the PHANToM's linearized loop at q (rad) with tip damper b
    (N s/m) and delay tau (s) (module docstring): the loop splits along the tip-space effective masses m_i
    (``device3.effective_masses``) into m_i s^2 + b s + k e^{-s tau} (as ``pose_kind.linearized_margin``), each
    stable exactly below ``plant.stiffness_margin``'s closed-form k_max; K_max is the smallest (the heaviest mode).
    Microseconds a pose, where Brent's method on the loop's rightmost root took about ten roots."""
    from testbed.physics.plant import stiffness_margin

    if not (math.isfinite(tau) and tau > 0.0):
        raise ConfigError("must be a finite delay > 0 (s)", key="tau", value=tau)
    if not (math.isfinite(b) and b > 0.0):
        raise ConfigError("must be a finite tip damping > 0 (N s/m)", key="b", value=b)
    if not phantom.within_limits(q):
        raise ConfigError("outside the PHANToM's joint limits", key="pose", value=tuple(q))
    return min(stiffness_margin(ImpedanceParams(float(m), b, 1.0), tau).k_max for m in device3.effective_masses(q))


@dataclass(frozen=True, eq=False)
class StiffnessMap:
    """K_max (N/m) over a grid of poses (q2, q3) (rad, q1 = 0) and delays (s): ``k_max`` (len(q2), len(q3),
    len(delays)), NaN where the pose is outside the joint limits; ``tip`` (len(q2), len(q3), 3) the tip (m,
    workspace frame) at each pose; b the tip damper (N s/m)."""

    q2: np.ndarray
    q3: np.ndarray
    delays: np.ndarray
    b: float
    k_max: np.ndarray
    tip: np.ndarray

    def to_json(self) -> dict[str, Any]:
        return {"q2": self.q2.tolist(), "q3": self.q3.tolist(), "delays": self.delays.tolist(), "b": self.b,
                "k_max": [[[None if not math.isfinite(v) else float(v) for v in cell] for cell in row]
                          for row in self.k_max], "tip": self.tip.tolist()}


def stiffness_map(q2: Sequence[float], q3: Sequence[float], delays: Sequence[float], b: float) -> StiffnessMap:
    """The exact ``StiffnessMap`` of the PHANToM (module docstring) over q2 x q3 (rad) and delays (s), tip damper
    b (N s/m)."""
    q2a, q3a, da = (np.asarray(v, dtype=float) for v in (q2, q3, delays))
    k_max = np.full((len(q2a), len(q3a), len(da)), np.nan)
    tip = np.full((len(q2a), len(q3a), 3), np.nan)
    for i, a in enumerate(q2a):
        for j, c in enumerate(q3a):
            q = (0.0, float(a), float(c))
            tip[i, j] = device3.phantom_rest_tip(q)
            if not phantom.within_limits(q):
                continue
            for n, tau in enumerate(da):
                k_max[i, j, n] = stiffness_max(q, b, float(tau))
    return StiffnessMap(q2a, q3a, da, float(b), k_max, tip)


def pressing_class(q: Sequence[float], b: float, k: float, tau: float, direction: Sequence[float] = (0.5, 0.3, -1.0),
                   force: float = 0.1, duration: float = 2.0, bound: float = 0.05) -> dict[str, Any]:
    """The measured class (``decay.contact_stability``) of the PHANToM pushed from rest at q (rad) by a step of
    ``force`` N at 0.05 s along ``direction`` (workspace frame) against the spring k (N/m) per axis behind a
    constant delay tau (s), tip damper b (N s/m), over ``duration`` s; f_wall is the spring's force along the
    push. bound (m): a run whose tip leaves the start by more is stopped (``device.position_bound``) and classed
    unstable (``diverged``): the linearization holds for small motions only, and an unstable loop's large swing
    through the nonlinear linkage says nothing more."""
    setup = device3.Setup3(MODEL, direction=tuple(direction), pose=tuple(q))
    config = device.DeviceConfig(position_bound=bound)
    run = device3.simulate3(ImpedanceParams(1.0, b, k), device.Environment(), config, profiles.Constant(tau),
                            inputs.Step(force, 0.05), duration, setup)
    return decay.contact_stability(run.trace["t"], run.trace["f_wall"] @ np.asarray(setup.direction), run.stopped)


# ------------------------------------------------------------------------------------------------ the map's runs

#: the device the map is of (its linearization and joint limits are the PHANToM's)
MODEL = "phantom_premium_1_5"


def away_from_boundary(factors: Sequence[float], near: float) -> np.ndarray:
    """Per factor of K_max: is a run there away from the exact boundary, |factor - 1| > near? bool (len(factors),)."""
    return np.abs(np.asarray(factors, dtype=float) - 1.0) > near


@dataclass(frozen=True)
class WorkspaceSpec:
    """An experiment's ``[workspace]`` table (``schema.WORKSPACE``): the grid q2 x q3 (rad, q1 = 0), the delays (s),
    the factors of K_max of the pressing runs, and ``near``: a run with |factor - 1| <= near is next to the
    boundary (left out of the agreement away from it)."""

    q2: tuple[float, ...]
    q3: tuple[float, ...]
    delays: tuple[float, ...]
    factors: tuple[float, ...]
    near: float = 0.1

    def poses(self) -> list[tuple[int, int, tuple[float, float, float]]]:
        """(i, j, q) of every pose (0, q2[i], q3[j]) of the grid within the joint limits (rad)."""
        return [(i, j, (0.0, a, c)) for i, a in enumerate(self.q2) for j, c in enumerate(self.q3)
                if phantom.within_limits((0.0, a, c))]

    def away(self) -> np.ndarray:
        """Per factor: is it away from the boundary (``away_from_boundary``)? bool (len(factors),)."""
        return away_from_boundary(self.factors, self.near)


def workspace_spec(exp) -> WorkspaceSpec:
    """The ``WorkspaceSpec`` of a workspace-map experiment, checked: ConfigError (one line, naming the file and the
    key) unless it has a ``[workspace]`` table, is the PHANToM's continuous loop (``device.model =
    'phantom_premium_1_5'``, not ``sampled``) against the paper's spring (``environment.kind = 'spring'``) pushed
    by a step of force > 0 behind a constant delay, has no ``[sweep]`` (the map makes its own runs) and its grid's
    angles lie within the joint limits with at least one pose (q2, q3) inside the parallelogram's range."""
    from testbed.config.schema import MAX_SWEEP_POINTS
    from testbed.physics.inputs import Step

    where = exp.source or exp.name

    def refuse(reason: str, key: str, value: Any = None) -> ConfigError:
        return ConfigError(reason, key=key, **({} if value is None else {"value": value}), file=where)

    table = exp.config.get("workspace")
    if table is None:
        raise refuse("a workspace map needs a [workspace] table (q2, q3, delays, factors)", "workspace")
    if exp.device.model != MODEL:
        raise refuse(f"a workspace map is of the PHANToM's linkage: set device.model = '{MODEL}'", "device.model",
                     exp.device.model)
    if exp.device.sampled:
        raise refuse("the exact map is of the continuous loop's roots: the joint servo's is a sampled loop",
                      "device.sampled", True)
    if exp.bilateral:
        raise refuse("a workspace map presses the paper's spring, not the bilateral loop's remote side",
                     "remote.kind", exp.remote.kind)
    if exp.environment.kind != "spring":
        raise refuse("a workspace map presses the paper's spring (the loop whose linearization exists)",
                     "environment.kind", exp.environment.kind)
    if not isinstance(exp.input, Step) or exp.input.amplitude <= 0:
        raise refuse("a workspace map pushes with a step of force > 0 (input.kind = 'step', amplitude > 0)",
                     "input.kind")
    if not exp.delay.constant:
        raise refuse("a workspace map's delays are constant ([workspace] delays): set delay.kind = 'constant'",
                     "delay.kind")
    if exp.sweep:
        raise refuse("a workspace map makes its own runs (one per pose, delay and factor of [workspace]): remove "
                     "the [sweep] table", "sweep")
    p = phantom.PAPER
    for key, joint in (("q2", 1), ("q3", 2)):
        lo, hi = p.q_min[joint], p.q_max[joint]
        for v in table[key]:
            if not lo <= v <= hi:
                raise refuse(f"outside the PHANToM's joint limits [{lo:.4g}, {hi:.4g}] rad", f"workspace.{key}", v)
    grid = {k: tuple(float(v) for v in table[k]) for k in ("q2", "q3", "delays", "factors")}
    spec = WorkspaceSpec(grid["q2"], grid["q3"], grid["delays"], grid["factors"], float(table["near"]))
    if not spec.poses():
        raise refuse(f"no pose (q2, q3) of the grid has q3 - q2 within the parallelogram's range "
                     f"[{p.rel_min:.4g}, {p.rel_max:.4g}] rad", "workspace")
    count = len(spec.poses()) * len(spec.delays) * len(spec.factors)
    if count > MAX_SWEEP_POINTS:
        raise refuse(f"{count} runs ({len(spec.poses())} poses x {len(spec.delays)} delays x {len(spec.factors)} "
                     f"factors), above the limit of {MAX_SWEEP_POINTS} runs of one sweep", "workspace")
    return spec


@dataclass(frozen=True)
class PressingCell:
    """One pressing run of the map: its run name, the grid indices (i of q2, j of q3, n of the delay, f of the
    factor) and its spring k (N/m)."""

    name: str
    i: int
    j: int
    n: int
    f: int
    k: float


def pressing_runs(exp, spec: WorkspaceSpec, exact: StiffnessMap):
    """The map's pressing runs as an experiment the sweep engine runs (``testbed.sweep.engine.run``): one point per
    pose within the limits, delay and factor, in that order: ``exp``'s configuration with ``device.pose`` = (0, q2,
    q3), ``delay.value`` = the delay and ``plant.k`` = factor x K_max (the ``[workspace]`` table left out: a point
    is a plain run), named ``<name>__q2=..__q3=..__delay=..__factor=..``; its sweep keys are those three (the
    table's columns). Returns (experiment, cells: the ``PressingCell`` of each point, in order)."""
    import copy
    import dataclasses

    from testbed.execution.experiment import from_config

    base = {k: v for k, v in exp.config.items() if k not in ("workspace", "sweep")}
    points, cells = [], []
    for i, j, q in spec.poses():
        for n, tau in enumerate(spec.delays):
            for f, factor in enumerate(spec.factors):
                k = float(factor * exact.k_max[i, j, n])
                name = (f"{exp.name}__q2={q[1]:g}__q3={q[2]:g}__delay={tau:g}__factor={factor:g}")
                config = copy.deepcopy(base)
                config["name"] = name
                config["device"]["pose"] = list(q)
                config["delay"]["value"] = float(tau)
                config["plant"]["k"] = k
                points.append(from_config(config, exp.source or "<config>"))
                cells.append(PressingCell(name, i, j, n, f, k))
    sweep = (("device.pose", tuple(tuple(p.device.pose) for p in points)), ("delay.value", spec.delays),
             ("plant.k", tuple(c.k for c in cells)))
    return dataclasses.replace(exp, sweep=sweep, points=tuple(points)), cells


# ------------------------------------------------------------------------------------------------ the map


@dataclass(frozen=True, eq=False)
class WorkspaceMap:
    """The exact map and the measured pressing runs beside it. ``exact`` (``StiffnessMap``); arrays (len(q2),
    len(q3), len(delays), len(factors)): ``measured`` (``decay.CLASSES`` strings, "" outside the joint limits),
    ``reasons``, ``decay_rate`` (1/s, NaN where none), ``runs`` (run names). A cell's exact class: stable exactly
    for factor < 1; away from the boundary where |factor - 1| > near."""

    exact: StiffnessMap
    factors: tuple[float, ...]
    near: float
    measured: np.ndarray
    reasons: np.ndarray
    decay_rate: np.ndarray
    runs: np.ndarray

    def agreement(self) -> dict[str, Any]:
        """Measured against exact classes (an undecided run agrees with neither): ``cells``, ``agree``, ``away``
        (the runs away from the boundary), ``agree_away``, ``fraction_away``, ``near_cells``, ``agree_near``, and
        ``by_delay`` (the same counts away from the boundary per delay)."""
        within = self.measured != ""
        exact = np.broadcast_to(np.asarray(self.factors) < 1.0, self.measured.shape)
        agree = within & (self.measured == np.where(exact, "stable", "unstable"))
        away = within & np.broadcast_to(away_from_boundary(self.factors, self.near), self.measured.shape)

        def share(a: np.ndarray, of: np.ndarray) -> float | None:
            return float(a.sum() / of.sum()) if of.sum() else None

        by_delay = [{"delay": float(tau), "away": int(away[..., n, :].sum()),
                     "agree_away": int((agree & away)[..., n, :].sum()),
                     "fraction_away": share((agree & away)[..., n, :], away[..., n, :])}
                    for n, tau in enumerate(self.exact.delays)]
        near = within & ~away
        return {"cells": int(within.sum()), "agree": int(agree.sum()), "away": int(away.sum()),
                "agree_away": int((agree & away).sum()), "fraction_away": share(agree & away, away),
                "near_cells": int(near.sum()), "agree_near": int((agree & near).sum()), "near": self.near,
                "by_delay": by_delay}

    def disagree_away(self) -> np.ndarray:
        """(len(q2), len(q3), len(delays)) bool: a pose and delay with a run away from the boundary that disagrees."""
        exact = np.broadcast_to(np.asarray(self.factors) < 1.0, self.measured.shape)
        away = np.broadcast_to(away_from_boundary(self.factors, self.near), self.measured.shape)
        wrong = (self.measured != "") & away & (self.measured != np.where(exact, "stable", "unstable"))
        return np.asarray(wrong.any(axis=-1))

    def to_json(self) -> dict[str, Any]:
        rate = [[[[None if not math.isfinite(v) else float(v) for v in cell] for cell in per_delay]
                 for per_delay in row] for row in self.decay_rate.tolist()]
        return {"model": MODEL, **self.exact.to_json(), "factors": list(self.factors), "near": self.near,
                "measured": self.measured.tolist(), "reasons": self.reasons.tolist(), "decay_rate": rate,
                "runs": self.runs.tolist(), "agreement": self.agreement()}

    def rows(self) -> list[dict[str, Any]]:
        """One row per pressing run (the map's CSV): the pose (rad), its tip (m), the delay (s), K_max (N/m), the
        factor, k (N/m), the exact and measured classes, the reason, the decay rate (1/s), away from the boundary."""
        out, away = [], away_from_boundary(self.factors, self.near)
        for (i, j, n, f), cls in np.ndenumerate(self.measured):
            if cls == "":
                continue
            k_max = float(self.exact.k_max[i, j, n])
            factor = self.factors[f]
            rate = self.decay_rate[i, j, n, f]
            out.append({"run": str(self.runs[i, j, n, f]), "q2": float(self.exact.q2[i]),
                        "q3": float(self.exact.q3[j]), "tip_x": float(self.exact.tip[i, j, 0]),
                        "tip_z": float(self.exact.tip[i, j, 2]), "delay": float(self.exact.delays[n]),
                        "k_max": k_max, "factor": factor, "k": factor * k_max,
                        "exact": "stable" if factor < 1.0 else "unstable", "measured": str(cls),
                        "reason": str(self.reasons[i, j, n, f]), "decay_rate": None if math.isnan(rate) else rate,
                        "away": bool(away[f])})
        return out


def spring_class(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A pressing run's measured class from its summary: ``axes3.spring_stability`` (the runner's
    ``decay.contact_stability`` of the spring's force along the push); undecided (with why) without one."""
    facts = (summary.get("axes3") or {}).get("spring_stability")
    if not facts:
        return {"class": "undecided", "reason": "no axes3.spring_stability in the summary", "decay_rate": None}
    return dict(facts)


def map_of(exact: StiffnessMap, spec: WorkspaceSpec, cells: Sequence[PressingCell],
           summaries: Mapping[str, Mapping[str, Any]]) -> WorkspaceMap:
    """The ``WorkspaceMap`` of the exact map and the pressing runs' summaries by run name (a missing run is
    undecided, reason "missing")."""
    shape = (len(spec.q2), len(spec.q3), len(spec.delays), len(spec.factors))
    measured = np.full(shape, "", dtype=object)
    reasons = np.full(shape, "", dtype=object)
    names = np.full(shape, "", dtype=object)
    rate = np.full(shape, np.nan)
    for c in cells:
        summary = summaries.get(c.name)
        facts = spring_class(summary) if summary is not None else {"class": "undecided", "reason": "missing"}
        measured[c.i, c.j, c.n, c.f] = facts["class"]
        reasons[c.i, c.j, c.n, c.f] = facts.get("reason") or ""
        names[c.i, c.j, c.n, c.f] = c.name
        if facts.get("decay_rate") is not None:
            rate[c.i, c.j, c.n, c.f] = facts["decay_rate"]
    return WorkspaceMap(exact, spec.factors, spec.near, measured.astype(str), reasons.astype(str), rate,
                        names.astype(str))


def map_lines(m: WorkspaceMap) -> list[str]:
    """The printed summary: K_max's range per delay and the agreement (per delay, and over every delay)."""
    a = m.agreement()
    lines = []
    for n, tau in enumerate(m.exact.delays):
        k = m.exact.k_max[..., n]
        d = a["by_delay"][n]
        share = f" ({100 * d['fraction_away']:.1f} %)" if d["fraction_away"] is not None else ""
        lines.append(f"delay {1e3 * tau:g} ms: K_max {np.nanmin(k):.0f} .. {np.nanmax(k):.0f} N/m over "
                     f"{int(np.isfinite(k).sum())} poses; agreement away from the boundary {d['agree_away']}/"
                     f"{d['away']}{share}")
    share = f" ({100 * a['fraction_away']:.1f} %; target 95 %)" if a["fraction_away"] is not None else ""
    lines.append(f"agreement of measured and exact classes away from the boundary (|factor - 1| > {m.near:g}): "
                 f"{a['agree_away']}/{a['away']}{share}; next to it {a['agree_near']}/{a['near_cells']}")
    return lines
