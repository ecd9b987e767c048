"""The stability-transparency frontier of the bilateral loop (docs/transparency.md, "The frontier"): for each
architecture, controller and round trip, the coupling gain swept, each gain one point: the transparency error
|Z_t / Z_e - 1| over the operator's band against a reference wall (exact, ``physics.transparency``) beside the
largest wall stiffness the loop renders stably (exact: the D-subdivision boundary of ``execution.zwidth``, the
loop's stability at its lowest stiffness counted by the argument principle, ``unstable_roots``; the four-channel
loop's by a bisection on its argument-principle count with the hand on the handle; none for the wave loop's formulas).
On request (``measured``) the loops without an exact class, measured: TDPA on the two-channel loops and the simulated
wave loop, their largest stable wall stiffness a bisection over pressing runs on the device (``measured_point``).
A stiffer coupling renders the wall more faithfully and stably up to a lower stiffness: the trade-off, per delay.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from testbed.physics import bilateral as _bilateral
from testbed.physics.plant import ImpedanceParams

#: the round trips (s), split equally between the channels
ROUND_TRIPS = (0.01, 0.02, 0.04, 0.1)
#: the coupling stiffnesses swept (N/m); the coupling damping keeps the slave's PD loop at the shipped damping
#: ratio (``coupling_damping``)
COUPLING_K = tuple(float(k) for k in np.geomspace(500.0, 64000.0, 8))
#: the operator's band (Hz): voluntary hand motion (the transparency error is its largest value over it)
OPERATOR_BAND = (0.1, 10.0)
#: points of the band (log-spaced)
BAND_POINTS = 41
#: the reference wall the transparency error is measured against: stiffness (N/m), damping (N s/m)
REFERENCE_WALL = (1000.0, 10.0)
#: the stiffness range (N/m) of the largest stable wall: from LO on, capped at HI
LO, HI = 100.0, 1e5
#: samples of the D-subdivision curve (``zwidth.boundary_curve``): up to 4 sqrt((HI + coupling_k) / mass) rad/s,
#: so with the longest round trip (0.1 s) e^{-j omega T} turns by at most 0.01 rad between samples
CURVE_POINTS = 20_000
#: damping injection at the master (N s/m): the shipped Z-width experiments' value
DAMPING = 100.0
#: the (architecture, controller) pairs with an exact stability answer, and those with formulas only
LOOPS = (("position-force", "none"), ("position-force", "damping"), ("position-position", "none"),
         ("position-position", "damping"))
FORMULAS_ONLY = ("four-channel", "wave")
#: the operator of the four-channel rows' stability: the shipped hand on the handle (the transparent gains with a
#: force operator make the loop improper, ``bilateral.neutral_gain`` = 1; with the hand 0.29)
HAND = _bilateral.Operator(kind="impedance")
#: why the wave rows have no largest stable wall stiffness
WAVE_STABILITY = ("not computed for these formulas (a wave channel with a tracking slave, not simulated here); the "
                  "simulated wave loop's class is exact (bilateral.wave_stability: every passive wall stable at "
                  "constant delay) and its edge is measured beside it by pressing runs (testbed frontier --measured)")
#: the loops whose largest stable wall stiffness is measured by pressing runs (``frontier(measured=True)``): TDPA's
#: one-port observer on the two-channel loops (nonlinear: no exact class) and the simulated wave loop (its slave on
#: the channel's port, wave impedance = the row's coupling damping: no exact count)
MEASURED_LOOPS = (("position-force", "tdpa"), ("position-position", "tdpa"), ("wave-port", "none"))
#: the coupling stiffnesses of the measured rows (N/m): every other one of COUPLING_K (the shipped 2000 N/m among them)
MEASURED_COUPLING_K = COUPLING_K[::2]
#: the measured edge: a geometric scan of MEASURED_POINTS stiffnesses of [LO, HI], bisected in log to MEASURED_RTOL
MEASURED_POINTS = 8
MEASURED_RTOL = 0.1
#: the pressing run (docs/bilateral.md, "Z-width maps"): the operator's step force (N) from t = 0 with the slave at
#: the wall's face, for PRESS_DURATION s, classified by ``execution.decay.contact_stability``
PRESS_FORCE = 1.0
PRESS_DURATION = 2.0
#: why the TP-designed controller has no row
TP = ("the tp controller is designed on the TP model of the paper's one-axis impedance loop (the spring behind one "
      "delayed channel) and the bilateral loop refuses it (controller.kind = 'tp'): no row; its transparency is that "
      "loop's (docs/control.md)")
#: how TDPA's transparency error is taken
TDPA_ERROR = ("TDPA's transparency error is its energy-free region's: while the observed energy stays >= 0 the "
              "passivity controller does nothing and the loop is the linear loop without a controller, so its Z_t is "
              "that loop's exactly; 'controller_idle' says whether it stayed idle in the pressing run at the "
              "reference wall (where it acts, the error given is the loop's without it, TDPA's own is not linear)")


def coupling_damping(remote: _bilateral.Remote, coupling_k: float) -> float:
    """The coupling damping (N s/m) that keeps the slave's PD loop mass s^2 + (damping + coupling_b) s +
    coupling_k at the damping ratio of ``remote``'s own coupling (0.67 for the shipped 2000 N/m, 50 N s/m)."""
    zeta = (remote.damping + remote.coupling_b) / (2.0 * math.sqrt(remote.coupling_k * remote.mass))
    return max(0.0, 2.0 * zeta * math.sqrt(coupling_k * remote.mass) - remote.damping)


def characteristic(params: ImpedanceParams, remote: _bilateral.Remote, round_trip: float, s: np.ndarray,
                   damping: float = 0.0) -> np.ndarray:
    """The characteristic quasi-polynomial of the loop in permanent contact with a force operator, at s (complex):
    with P_m = m s^2 + (b + damping) s, P_s = mass s^2 + damping_s s, C = coupling_k + coupling_b s,
    Z = wall_k + wall_b s, E = e^{-s T}:

        position-force:     P_m (P_s + C + Z) + E C Z
        position-position:  P_m (P_s + C + Z) + E C (P_s + Z)

    (docs/bilateral.md's equations; the loop's characteristic roots are its zeros). Retarded: its s^4 term,
    m mass, carries no delay."""
    pm = params.m * s * s + (params.b + damping) * s
    ps = remote.mass * s * s + remote.damping * s
    c = remote.coupling_k + remote.coupling_b * s
    z = remote.wall_k + remote.wall_b * s
    e = np.exp(-s * round_trip)
    return pm * (ps + c + z) + e * c * (z if remote.position_force else ps + z)


def unstable_roots(params: ImpedanceParams, remote: _bilateral.Remote, round_trip: float,
                   damping: float = 0.0) -> int:
    """The number of characteristic roots in the open right half plane, by the argument principle: along the
    imaginary axis f(j omega) = Delta(j omega) / (j omega + a)^4 (a > 0: no pole in the right half plane; f -> m
    mass > 0 on the right half circle, where E vanishes), so N = -(1/pi) times the change of arg f over omega from
    0 to infinity (Delta(0) = coupling_k wall_k > 0). The phase is tracked on a grid refined wherever it turns by
    more than pi/8 between neighbours: uniform at 0.3 / T rad/s up to where the delayed term falls below half
    the rest (past it the delay cannot wind f around 0), geometric beyond."""
    scale = math.sqrt((remote.coupling_k + remote.wall_k) / remote.mass) + (params.b + damping) / params.m
    a = scale

    def f(w: np.ndarray) -> np.ndarray:
        s = 1j * w
        return characteristic(params, remote, round_trip, s, damping) / (s + a) ** 4

    # past w1 the delayed term stays below half the delay-free one: the delay cannot wind f around 0 there
    probe = np.geomspace(1e-3 * scale, 1e6 * scale, 4000)
    s = 1j * probe
    c = remote.coupling_k + remote.coupling_b * s
    z = remote.wall_k + remote.wall_b * s
    delayed = c * (z if remote.position_force else remote.mass * s * s + remote.damping * s + z)
    rest = characteristic(params, remote, 0.0, s, damping) - delayed
    big = np.flatnonzero(np.abs(delayed) >= 0.5 * np.abs(rest))
    w1 = float(probe[big[-1]]) * 2.0 if big.size else float(probe[0])
    step = 0.3 / round_trip if round_trip > 0 else w1
    grid = np.unique(np.concatenate([np.linspace(0.0, w1, max(2, int(math.ceil(w1 / step)) + 1)),
                                     np.geomspace(w1, 1e8 * scale, 2000)]))
    values = f(grid)
    for _ in range(60):
        turn = np.abs(np.angle(values[1:] / values[:-1]))
        wide = np.flatnonzero(turn > np.pi / 8)
        if wide.size == 0:
            break
        mid = 0.5 * (grid[wide] + grid[wide + 1])
        grid = np.insert(grid, wide + 1, mid)
        values = np.insert(values, wide + 1, f(mid))
    theta = np.sum(np.angle(values[1:] / values[:-1])) + np.angle(values[0])
    return int(round(-theta / np.pi))


def largest_stable_stiffness(params: ImpedanceParams, remote: _bilateral.Remote, round_trip: float,
                             damping: float = 0.0, lo: float = LO, hi: float = HI,
                             points: int = CURVE_POINTS) -> float | None:
    """The largest wall stiffness (N/m) the loop in permanent contact renders stably from ``lo`` on at
    ``remote``'s wall_b: ``zwidth.stable_edge`` (the first crossing of the D-subdivision boundary) with the
    stability at ``lo`` counted by ``unstable_roots``. None if unstable at ``lo``; ``hi`` if stable to it."""
    from testbed.execution.zwidth import stable_edge

    def stable_at(r: _bilateral.Remote) -> bool:
        return unstable_roots(params, r, round_trip, damping) == 0

    return stable_edge(params, remote, _bilateral.Operator(), round_trip, [remote.wall_b], damping=damping,
                       lo=lo, hi=hi, stable_at=stable_at, points=points)[0]


def four_channel_largest_stable(params: ImpedanceParams, remote: _bilateral.Remote, round_trip: float,
                                damping: float = 0.0, lo: float = LO, hi: float = HI) -> float | None:
    """The four-channel loop's largest stable wall stiffness (N/m) from ``lo`` on at ``remote``'s wall_b, the
    shipped hand (``HAND``) on the handle, the round trip (s) split equally: ``zwidth.largest_stable_stiffness``,
    a bisection on the exact class (the argument-principle count of ``bilateral.four_channel_stability``). None if
    unstable at ``lo``; ``hi`` if stable over its scan."""
    from testbed.execution.zwidth import largest_stable_stiffness as bisect_stiffness

    r = dataclasses.replace(remote, architecture="four-channel")
    return bisect_stiffness(params, r, HAND, round_trip / 2, round_trip / 2, damping=damping, lo=lo, hi=hi)


def pressing_config(params: ImpedanceParams, remote: _bilateral.Remote, architecture: str, controller: str,
                    round_trip: float, wall_k: float, duration: float = PRESS_DURATION) -> dict[str, Any]:
    """The configuration of one pressing run (docs/bilateral.md, "Z-width maps"): the master ``params`` (m, b),
    ``remote``'s slave, coupling and wall damping with the wall stiffness ``wall_k`` (N/m), its face at the slave
    (wall_x = 0), the operator's PRESS_FORCE N from t = 0, the round trip (s) split equally between two constant
    delays, ``controller`` ("none" or "tdpa", the one-port observer), ``duration`` s, no recording.
    ``architecture`` "wave-port" is the simulated wave loop with wave impedance ``remote.coupling_b``."""
    arch = "wave" if architecture == "wave-port" else architecture
    table: dict[str, Any] = {"kind": "mujoco", "architecture": arch, "mass": remote.mass, "damping": remote.damping,
                             "coupling_k": remote.coupling_k, "coupling_b": remote.coupling_b, "wall_x": 0.0,
                             "wall_k": float(wall_k), "wall_b": remote.wall_b}
    if arch == "wave":
        table["wave_b"] = remote.coupling_b
    return {"name": "frontier_press", "plant": {"m": params.m, "b": params.b}, "remote": table,
            "input": {"kind": "step", "amplitude": PRESS_FORCE, "time": 0.0},
            "delay_forward": {"kind": "constant", "value": round_trip / 2},
            "delay": {"kind": "constant", "value": round_trip / 2},
            "controller": {"kind": controller}, "run": {"duration": duration}, "output": {"record": False}}


def pressing_run(config: dict[str, Any]) -> dict[str, Any]:
    """One pressing run of ``config`` (``pressing_config``) on the device: its measured class
    (``bilateral.contact_stability`` of the summary: ``class``, ``reason``) and the controller's largest force
    ``max_abs_u`` (N; None without a controller)."""
    from testbed.execution.experiment import from_config
    from testbed.execution.runner import run_one

    summary = run_one(from_config(config)).summary
    facts = summary["bilateral"]["contact_stability"]
    return {"class": facts["class"], "reason": facts["reason"],
            "max_abs_u": (summary.get("control") or {}).get("max_abs_u")}


def measured_largest_stable(params: ImpedanceParams, remote: _bilateral.Remote, architecture: str, controller: str,
                            round_trip: float, *, lo: float = LO, hi: float = HI, points: int = MEASURED_POINTS,
                            rtol: float = MEASURED_RTOL) -> dict[str, Any]:
    """The largest wall stiffness (N/m) the loop renders stably from ``lo`` on at ``remote``'s wall_b, measured:
    ``zwidth.first_unstable_edge`` over pressing runs (``pressing_run``; a run is stable when its measured class
    is "stable", an undecided one counts as not), a geometric scan of ``points`` stiffnesses bisected to
    ``rtol``. ``largest_stable_wall_k`` (None: not stable at ``lo``; ``hi``: stable over the scan) and ``runs``
    (how many pressing runs it took)."""
    from testbed.execution.zwidth import first_unstable_edge

    runs = []

    def stable(k: float) -> bool:
        runs.append(pressing_run(pressing_config(params, remote, architecture, controller, round_trip, k)))
        return runs[-1]["class"] == "stable"

    edge = first_unstable_edge(stable, lo=lo, hi=hi, points=points, rtol=rtol)
    return {"largest_stable_wall_k": edge, "runs": len(runs)}


def band_error(architecture: str, params: ImpedanceParams, remote: _bilateral.Remote, round_trip: float,
               wall: tuple[float, float] = REFERENCE_WALL, band: tuple[float, float] = OPERATOR_BAND,
               points: int = BAND_POINTS) -> dict[str, float]:
    """The transparency error |Z_t / Z_e - 1| (1) against the wall (stiffness N/m, damping N s/m) over the band
    (Hz): ``max`` and where (``at_hz``), and the felt stiffness fitted at low frequency (``transparency.perceived``
    over its band) beside the wall's (``stiffness``, ``stiffness_error``: (felt - wall) / wall)."""
    from testbed.physics import transparency as tr

    w = 2.0 * np.pi * np.geomspace(band[0], band[1], points)
    b_wave = remote.coupling_b if architecture in ("wave", "wave-port") else None
    gains = tr.FourChannel(master_k=remote.coupling_k, master_b=remote.coupling_b)

    def z_t(x):
        h = tr.hybrid(architecture, params, remote, x, round_trip / 2, round_trip / 2, gains=gains,
                      wave_impedance=b_wave)
        return tr.felt_impedance(h, tr.wall(wall[0], wall[1], x))

    err = tr.transparency_error(z_t(w), tr.wall(wall[0], wall[1], w))
    i = int(np.argmax(err))
    felt = tr.perceived(z_t)
    return {"max": float(err[i]), "at_hz": float(w[i] / (2 * np.pi)), "stiffness": felt.stiffness,
            "stiffness_error": (felt.stiffness - wall[0]) / wall[0]}


def measured_point(params: ImpedanceParams, remote: _bilateral.Remote, architecture: str, controller: str,
                   round_trip: float, wall: tuple[float, float] = REFERENCE_WALL) -> dict[str, Any]:
    """One measured row of the frontier (``MEASURED_LOOPS``) at ``remote``'s coupling, the reference wall's
    damping: the largest stable wall stiffness by pressing runs (``measured_largest_stable``) and the transparency
    error over the operator's band: the simulated wave loop's exact two-port (``transparency.wave_port``, b =
    coupling_b); TDPA's energy-free region (``TDPA_ERROR``: the loop's without a controller, with
    ``controller_idle``, whether the passivity controller stayed idle in the pressing run at the reference wall)."""
    from testbed.physics import perception as pc

    r = dataclasses.replace(remote, architecture=architecture) if architecture != "wave-port" else remote
    edge = measured_largest_stable(params, r, architecture, controller, round_trip)
    err = band_error(architecture, params, r, round_trip, wall)
    row: dict[str, Any] = {"round_trip": float(round_trip), "architecture": architecture, "controller": controller,
                           "coupling_k": remote.coupling_k, "coupling_b": remote.coupling_b,
                           "transparency_error": err,
                           "stiffness_perceivable": (bool(abs(err["stiffness_error"]) > pc.WEBER["stiffness"].value)
                                                     if math.isfinite(err["stiffness_error"]) else None),
                           "largest_stable_wall_k": edge["largest_stable_wall_k"], "pressing_runs": edge["runs"],
                           "stability": f"measured: pressing runs ({PRESS_DURATION:g} s, the decay of the contact "
                                        f"force), a {MEASURED_POINTS}-point scan bisected to {MEASURED_RTOL:g}"}
    k_max = edge["largest_stable_wall_k"]
    row["reference_stable"] = bool(k_max is not None and k_max > wall[0])
    if controller == "tdpa":
        at_wall = pressing_run(pressing_config(params, dataclasses.replace(r, wall_b=wall[1]), architecture,
                                               controller, round_trip, wall[0]))
        row["controller_idle"] = bool(at_wall["max_abs_u"] == 0.0)
        row["transparency_of"] = "energy-free region: the loop without a controller"
    else:
        row["transparency_of"] = "exact: the simulated loop's two-port (the slave on the port)"
        row["exact_largest_stable_wall_k"] = wave_largest_stable(params, remote, round_trip)
    return row


def wave_largest_stable(params: ImpedanceParams, remote: _bilateral.Remote, round_trip: float,
                        lo: float = LO, hi: float = HI) -> float | None:
    """The simulated wave loop's largest stable wall stiffness (N/m) from ``lo`` on, exact: a bisection on the count
    of its roots right of the axis (``bilateral.wave_stability``), wave impedance = ``remote.coupling_b``, the force
    operator of the pressing runs, the round trip (s) split equally. ``hi`` if stable over the scan (every passive
    wall, Niemeyer and Slotine's result)."""
    from testbed.execution.zwidth import largest_stable_stiffness as bisect_stiffness

    r = dataclasses.replace(remote, architecture="wave", wave_b=remote.coupling_b)
    return bisect_stiffness(params, r, _bilateral.Operator(), round_trip / 2, round_trip / 2, lo=lo, hi=hi)


def measured_gain(coupling_k: float) -> bool:
    """Whether a coupling stiffness (N/m) is one of MEASURED_COUPLING_K (to rounding: they are a geometric grid)."""
    return any(math.isclose(float(coupling_k), k, rel_tol=1e-9) for k in MEASURED_COUPLING_K)


def frontier(params: ImpedanceParams | None = None, remote: _bilateral.Remote | None = None, *,
             round_trips: Sequence[float] = ROUND_TRIPS, coupling_k: Sequence[float] = COUPLING_K,
             wall: tuple[float, float] = REFERENCE_WALL, damping: float = DAMPING,
             measured: bool = False) -> dict[str, Any]:
    """The frontier's points: per round trip (s), architecture, controller and coupling stiffness (N/m), the
    transparency error over the operator's band (``band_error``) and, for the loops of ``LOOPS``, the largest
    stable wall stiffness (N/m; None: unstable from LO; HI: stable to it) at the reference wall's damping, and
    whether the reference wall itself is rendered stably. Defaults: the shipped experiments' master (the paper's
    1 kg, 100 N s/m) and slave. Also the setup and the Weber fraction of stiffness the errors compare with.
    ``measured``: also the rows of ``MEASURED_LOOPS`` at the couplings of ``MEASURED_COUPLING_K`` among
    ``coupling_k`` (``measured_point``: pressing runs on the device, about a minute of one core)."""
    from testbed.physics import perception as pc

    params = params or ImpedanceParams(1.0, 100.0, 2000.0)
    base = remote or _bilateral.Remote(kind="mujoco")
    points = []
    for trip in round_trips:
        for ck in coupling_k:
            r = dataclasses.replace(base, coupling_k=float(ck), coupling_b=coupling_damping(base, float(ck)),
                                    wall_k=wall[0], wall_b=wall[1])
            for arch, controller in (*LOOPS, *((a, "none") for a in FORMULAS_ONLY)):
                inject = damping if controller == "damping" else 0.0
                p = ImpedanceParams(params.m, params.b + inject, params.k)
                r_arch = dataclasses.replace(r, architecture=arch) if arch not in FORMULAS_ONLY else r
                row: dict[str, Any] = {"round_trip": float(trip), "architecture": arch, "controller": controller,
                                       "coupling_k": float(ck), "coupling_b": r.coupling_b,
                                       "transparency_error": band_error(arch, p, r_arch, trip, wall)}
                stiffness_error = row["transparency_error"]["stiffness_error"]
                row["stiffness_perceivable"] = (bool(abs(stiffness_error) > pc.WEBER["stiffness"].value)
                                                if math.isfinite(stiffness_error) else None)
                if arch == "wave":
                    row["largest_stable_wall_k"] = None
                    row["stability"] = WAVE_STABILITY
                elif arch == "four-channel":
                    k_max = four_channel_largest_stable(params, r, trip, inject)
                    row["largest_stable_wall_k"] = k_max
                    row["stability"] = "exact: argument-principle count, the hand on the handle"
                    row["reference_stable"] = bool(k_max is not None and k_max > wall[0])
                else:
                    k_max = largest_stable_stiffness(params, r_arch, trip, inject)
                    row["largest_stable_wall_k"] = k_max
                    row["stability"] = "exact"
                    row["reference_stable"] = bool(k_max is not None and k_max > wall[0])
                points.append(row)
        if measured:
            for ck in (k for k in coupling_k if measured_gain(k)):
                r = dataclasses.replace(base, coupling_k=float(ck), coupling_b=coupling_damping(base, float(ck)),
                                        wall_k=wall[0], wall_b=wall[1])
                points += [measured_point(params, r, arch, controller, trip, wall)
                           for arch, controller in MEASURED_LOOPS]
    return {"round_trips": [float(t) for t in round_trips], "coupling_k": [float(k) for k in coupling_k],
            "reference_wall": {"stiffness": wall[0], "damping": wall[1]}, "band_hz": list(OPERATOR_BAND),
            "damping_injection": damping, "stiffness_range": [LO, HI],
            "plant": {"m": params.m, "b": params.b}, "slave": {"mass": base.mass, "damping": base.damping},
            "weber_fraction": pc.WEBER["stiffness"].value, "weber_source": pc.WEBER["stiffness"].source,
            "tdpa": ("TDPA is nonlinear: no exact stability answer; its rows, and the simulated wave loop's, are "
                     "measured by pressing runs" + ("" if measured else " with `testbed frontier --measured`, not "
                                                    "here (about 40 s of one core: past the report's time target)")),
            "tdpa_transparency": TDPA_ERROR, "tp": TP, "measured": bool(measured),
            "measured_coupling_k": [float(k) for k in coupling_k if measured_gain(k)] if measured else [],
            "points": points}
