"""Llewellyn's absolute stability against the exact Z-width boundary (docs/transparency.md, "Llewellyn against
the Z-width maps"): per architecture and round trip, the shipped loop's Llewellyn conditions (the poles of h11 and
h22 in the closed right half plane, Re h11 >= 0, Re h22 >= 0, eta >= 1; the first that fails) beside
the largest stable wall stiffness at each wall damping of the maps (``execution.frontier``: the D-subdivision edge
with the argument-principle count for the two-channel loops, the bisection on the argument-principle count with the
hand on the handle for four-channel). An absolutely stable two-port is stable against every passive wall: where
Llewellyn holds, the boundary must say "stable over the whole range" at every damping. Prints a markdown table.

    PYTHONPATH=. python3 benchmarks/llewellyn_zwidth.py
"""

from __future__ import annotations

import dataclasses

import numpy as np

from testbed.execution import frontier as fr
from testbed.physics import bilateral as bl
from testbed.physics import transparency as tr
from testbed.physics.plant import ImpedanceParams

#: the shipped experiments' master and remote side (docs/transparency.md, "The shipped loop at four round trips")
PLANT = ImpedanceParams(1.0, 100.0, 2000.0)
REMOTE = bl.Remote(kind="mujoco")
#: the round trips (s), split equally
ROUND_TRIPS = (0.01, 0.02, 0.04, 0.1)
#: the wall dampings (N s/m) of the exact boundary: the Z-width maps' range
WALL_B = (0.0, 20.0, 100.0, 300.0)
#: the grid of eta (rad/s): finer than the transparency command's default, up to 1e4 rad/s
OMEGA = np.geomspace(0.1, 1e4, 4000)
ARCHITECTURES = ("position-force", "position-position", "four-channel", "wave")


def row(arch: str, trip: float) -> dict:
    """eta_min, its frequency, absolute stability and the largest stable wall stiffness per WALL_B (N/m; None:
    unstable from fr.LO; fr.HI: stable over the range; no list for the wave loop, which has no exact class)."""
    remote = dataclasses.replace(REMOTE, architecture=arch)
    b = remote.coupling_b if arch == "wave" else None
    h = tr.hybrid(arch, PLANT, remote, OMEGA, trip / 2, trip / 2, gains=remote.gains, wave_impedance=b)
    poles = tr.pole_conditions(arch, PLANT, remote, trip / 2, trip / 2, gains=remote.gains, wave_impedance=b)
    llewellyn = tr.absolute_stability(OMEGA, h, poles)
    edges: list[float | None] | None
    if arch == "wave":
        edges = None
    elif arch == "four-channel":
        edges = [fr.four_channel_largest_stable(PLANT, dataclasses.replace(remote, wall_b=b), trip) for b in WALL_B]
    else:
        edges = [fr.largest_stable_stiffness(PLANT, dataclasses.replace(remote, wall_b=b), trip) for b in WALL_B]
    return {"llewellyn": llewellyn, "edges": edges}


def _k(v: float | None) -> str:
    return "unstable" if v is None else "all" if v >= fr.HI * (1 - 1e-9) else f"{v / 1e3:.3g}k"


def _poles(ll: dict, name: str) -> str:
    n = ll[f"{name}_rhp_poles"]
    if n is not None:
        return str(n)
    return "inf" if ll["conditions"][f"{name}_poles"] is False else "?"


def _yes(value: bool | None) -> str:
    return "yes" if value else "no" if value is False else "undecided"


def main() -> None:
    print("| architecture | T (ms) | RHP poles of h11, h22 | Re h11 >= 0 | Re h22 >= 0 | eta_min (at rad/s) | first "
          "failing | absolutely stable | largest stable wall_k at wall_b = " + ", ".join(f"{b:g}" for b in WALL_B)
          + " N s/m | agree |")
    print("|---|---:|---|---|---|---|---|---|---|---|")
    for arch in ARCHITECTURES:
        for trip in ROUND_TRIPS:
            r = row(arch, trip)
            ll, edges = r["llewellyn"], r["edges"]
            absolute = ll["absolutely_stable"]
            if edges is None:
                boundary, agree = "no exact class", "-"
            else:
                boundary = ", ".join(_k(e) for e in edges)
                every = all(e is not None and e >= fr.HI * (1 - 1e-9) for e in edges)
                agree = ("yes" if every else "NO") if absolute else "no claim"
            c = ll["conditions"]
            print(f"| {arch} | {1e3 * trip:g} | {_poles(ll, 'h11')}, {_poles(ll, 'h22')} | {_yes(c['re_h11'])} | "
                  f"{_yes(c['re_h22'])} | {ll['eta_min']:.3g} ({ll['omega_eta_min']:.3g}) | "
                  f"{ll['first_failing'] or '-'} | {_yes(absolute)} | {boundary} | {agree} |")


if __name__ == "__main__":
    main()
