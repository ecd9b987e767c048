"""The stability-transparency frontier in the report (``execution.frontier``): its figure (per round trip, the
transparency error and the felt stiffness's error against the largest stable wall stiffness, a point per coupling
gain), its table and caption. Exact throughout: a few seconds of one core."""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

FIGURE = "frontier_transparency.png"
LABELS = {("position-force", "none"): "position-force", ("position-force", "damping"): "position-force, damping",
          ("position-position", "none"): "position-position",
          ("position-position", "damping"): "position-position, damping",
          ("four-channel", "none"): "four-channel (the hand)", ("wave", "none"): "wave (error only)",
          ("position-force", "tdpa"): "position-force, TDPA (measured)",
          ("position-position", "tdpa"): "position-position, TDPA (measured)",
          ("wave-port", "none"): "wave, simulated loop (measured)"}


def frontier_section() -> dict[str, Any]:
    """The frontier's numbers (``execution.frontier.frontier`` at its defaults)."""
    from testbed.execution.frontier import frontier

    return frontier()


def figure(section: Mapping[str, Any]) -> bytes:
    """Two rows, a column per round trip: the largest stable wall stiffness (x, N/m; an open marker where stable
    to the range's top) against the transparency error's largest value over the operator's band (top) and the
    felt stiffness's relative error at low frequency (bottom, with the stiffness Weber fraction), one line per
    architecture and controller with an exact stability answer, a point per coupling stiffness."""
    f = section["frontier"]
    trips = f["round_trips"]
    fig, axes = plt.subplots(2, len(trips), figsize=(4.0 * len(trips), 7.0), layout="constrained", squeeze=False,
                             sharex=True, sharey="row")
    hi = f["stiffness_range"][1]
    loops = list(dict.fromkeys((p["architecture"], p["controller"]) for p in f["points"]
                               if p["stability"].startswith(("exact", "measured"))))
    for j, trip in enumerate(trips):
        for i, loop in enumerate(loops):
            pts = [p for p in f["points"] if p["round_trip"] == trip and (p["architecture"], p["controller"]) == loop]
            x = np.array([np.nan if p["largest_stable_wall_k"] is None else p["largest_stable_wall_k"] for p in pts])
            band = np.array([p["transparency_error"]["max"] for p in pts])
            stiff = np.array([abs(p["transparency_error"]["stiffness_error"]) for p in pts])
            capped = x >= hi * (1 - 1e-9)
            measured = bool(pts) and pts[0]["stability"].startswith("measured")
            line, mark = ("--", "s") if measured else ("-", "o")
            for row, y in ((0, band), (1, stiff)):
                ax = axes[row, j]
                ax.plot(x, y, line, color=f"C{i}", label=LABELS[loop] if (row, j) == (0, 0) else None)
                ax.plot(x[~capped], y[~capped], mark, color=f"C{i}", ms=4)
                ax.plot(x[capped], y[capped], mark, mfc="none", color=f"C{i}", ms=6)
        axes[1, j].axhline(f["weber_fraction"], color="k", ls=":", lw=1)
        axes[0, j].set_title(f"round trip {1e3 * trip:g} ms", fontsize="medium")
        axes[1, j].set_xlabel("largest stable wall stiffness (N/m)")
        for ax in axes[:, j]:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.axvline(f["reference_wall"]["stiffness"], color="0.6", lw=0.8)
    b = f["band_hz"]
    axes[0, 0].set_ylabel(f"max |Z_t / Z_e - 1|, {b[0]:g}-{b[1]:g} Hz")
    axes[1, 0].set_ylabel("|felt stiffness / wall stiffness - 1|")
    fig.legend(loc="outside lower center", ncol=4, fontsize="small")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()


def caption(file: str, n: Mapping[str, Any]) -> str:
    """The caption of the frontier's figure."""
    f = n["frontier"]
    w = f["reference_wall"]
    return ("The stability-transparency frontier of the bilateral loop, exact: each point one coupling stiffness "
            f"({f['coupling_k'][0]:g} to {f['coupling_k'][-1]:g} N/m, the coupling damping at the shipped damping "
            "ratio), its largest stable wall stiffness (D-subdivision edge; four-channel, with the hand: a bisection "
            "on the argument-principle count; the stability at "
            f"{f['stiffness_range'][0]:g} N/m by the argument principle; open markers: stable to "
            f"{f['stiffness_range'][1]:g} N/m) against the transparency error against a {w['stiffness']:g} N/m, "
            f"{w['damping']:g} N s/m wall (grey line) over {f['band_hz'][0]:g}-{f['band_hz'][1]:g} Hz (top) and the "
            "felt stiffness's error at low frequency (bottom; dotted: the stiffness Weber fraction "
            f"{f['weber_fraction']:g}, below it a human cannot tell the rendered spring from the wall). A stiffer "
            "coupling feels stiffer and renders a lower stiffness stably; the delay moves every curve left; damping "
            f"injection ({f['damping_injection']:g} N s/m) moves it right at the price of the band error."
            + (" Dashed, squares: measured by pressing runs (TDPA, whose error is its energy-free region's, the loop "
               "without a controller; the simulated wave loop)." if f.get("measured") else ""))


def _k(value: float | None, hi: float) -> str:
    if value is None:
        return "unstable"
    return f">= {hi / 1e3:g}k" if value >= hi * (1 - 1e-9) else f"{value / 1e3:.3g}k"


def markdown(n: Mapping[str, Any]) -> list[str]:
    """The report's frontier section (empty without ``frontier`` numbers): the table (a row per round trip and
    loop, a column per coupling stiffness: the largest stable wall stiffness and the band error) and the figure."""
    f = n.get("frontier")
    if not f:
        return []
    hi = f["stiffness_range"][1]
    ks = f["coupling_k"]
    w = f["reference_wall"]
    lines = ["## The stability-transparency frontier", "",
             "What the bilateral loop's coupling gain buys and costs, exact (docs/transparency.md, \"The frontier\"): "
             f"per round trip and loop, each coupling stiffness's largest stable wall stiffness (N/m, from "
             f"{f['stiffness_range'][0]:g} N/m on; 'unstable': not even there) and, after the slash, the "
             f"transparency error max |Z_t / Z_e - 1| over {f['band_hz'][0]:g}-{f['band_hz'][1]:g} Hz against a "
             f"{w['stiffness']:g} N/m, {w['damping']:g} N s/m wall. The four-channel rows' stability is with the "
             "shipped hand on the handle (a force operator makes the transparent loop improper), by a bisection on "
             "its argument-principle count; the wave rows have the error only (its roots approach the imaginary "
             f"axis: no exact count). {f['tdpa']}. The TP-designed controller: {f['tp']}.", "",
             "| round trip (ms) | loop | " + " | ".join(f"{k:g} N/m" for k in ks) + " |",
             "|---:|---|" + "---:|" * len(ks)]
    for trip in f["round_trips"]:
        for loop, label in LABELS.items():
            pts = {p["coupling_k"]: p for p in f["points"] if p["round_trip"] == trip
                   and (p["architecture"], p["controller"]) == loop}
            if not pts:
                continue
            cells = []
            for k in ks:
                p = pts.get(k)
                if p is None:
                    cells.append("-")
                    continue
                err = f"{p['transparency_error']['max']:.3g}" + ("" if p.get("controller_idle", True) else "*")
                edge = p["stability"].startswith(("exact", "measured"))
                cells.append(f"{_k(p['largest_stable_wall_k'], hi)} / {err}" if edge else err)
            lines.append(f"| {1e3 * trip:g} | {label} | " + " | ".join(cells) + " |")
    if f.get("measured"):
        lines += ["", "The measured rows (pressing runs on the device, at every other coupling: '-' where not run): "
                  f"{f['tdpa_transparency']}; * marks a TDPA cell whose controller acted at the reference wall."]
    first = [p for p in f["points"] if p["round_trip"] == f["round_trips"][0] and p["architecture"] ==
             "position-force" and p["controller"] == "none"]
    lines += ["", "The felt stiffness at low frequency (the wall in series with the coupling, the same for both "
              "two-channel loops, every delay and controller): " + ", ".join(
                  f"{p['coupling_k']:g} N/m: {p['transparency_error']['stiffness']:.4g} N/m "
                  f"({100 * p['transparency_error']['stiffness_error']:+.3g} %"
                  f"{', perceivably softer' if p['stiffness_perceivable'] else ''})" for p in first)
              + f" (Weber fraction {f['weber_fraction']:g}: {f['weber_source']}).", ""]
    for fig in n.get("figures", []):
        if fig["file"] == FIGURE:
            lines += [f"![{fig['paper']}: {FIGURE}]({FIGURE})", "", f"*{fig['paper']}.* {fig['caption']}", ""]
    return lines
