"""The PHANToM's workspace map on disk: the figure (the tips of the grid's poses in the arm's vertical plane,
coloured by the exact K_max, one panel per delay, a cross where a measured run away from the boundary disagrees),
the map's JSON and its CSV (one row per pressing run), written atomically; and the report's section of it: the
exact map of the shipped grid (closed form, well under a second), its figure, caption and markdown (the pressing
runs beside it are ``testbed workspace``'s: 666 runs, minutes)."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from testbed.execution import workspace as _ws  # noqa: E402

#: the report section's experiment (its grid, delays and tip damper) and figure
EXPERIMENT = "workspace_phantom.toml"
FIGURE = "workspace_kmax.png"


def map_figure(exact: _ws.StiffnessMap, wrong: np.ndarray | None = None) -> bytes:
    """PNG: per delay a panel of the tip positions (x, z, mm; q1 = 0) of the poses within the joint limits, each
    coloured by its K_max (N/m, one colour scale per delay: the pose moves it by ~15 %, the delay by ~1/tau);
    ``wrong`` (len(q2), len(q3), len(delays)) bool: a red cross on a pose whose runs away from the boundary
    disagree with the exact class somewhere."""
    ok = np.isfinite(exact.k_max[..., 0])
    x, z = exact.tip[..., 0][ok] * 1e3, exact.tip[..., 2][ok] * 1e3
    fig, axes = plt.subplots(1, len(exact.delays), figsize=(3.9 * len(exact.delays), 4.6), sharey=True,
                             layout="constrained", squeeze=False)
    for n, ax in enumerate(axes[0]):
        sc = ax.scatter(x, z, c=exact.k_max[..., n][ok], s=140, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="K_max (N/m)", shrink=0.8)
        if wrong is not None and wrong[..., n].any():
            bad = wrong[..., n] & ok
            ax.scatter(exact.tip[..., 0][bad] * 1e3, exact.tip[..., 2][bad] * 1e3, marker="x", s=80, c="r",
                       label="a run away from the boundary disagrees")
            ax.legend(loc="lower left", fontsize=8)
        ax.set_title(f"delay {exact.delays[n] * 1e3:g} ms")
        ax.set_xlabel("x (mm, toward the operator)")
        ax.set_aspect("equal")
    axes[0][0].set_ylabel("z (mm, up)")
    fig.suptitle(f"PHANToM Premium 1.5, largest stable spring per axis (tip damper {exact.b:g} N s/m, q1 = 0)")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return buffer.getvalue()


def write_map(m: _ws.WorkspaceMap, out_dir: str | Path, name: str) -> list[Path]:
    """``<name>_workspace.json`` (the map, its agreement and the printed lines: ``WorkspaceMap.to_json``,
    ``map_lines``), ``<name>_workspace.csv`` (``WorkspaceMap.rows``) and ``<name>_workspace.png``
    (``map_figure``) into ``out_dir``, atomically; returns the paths written."""
    from testbed.execution.runner import sweep_csv
    from testbed.store.provenance import write_atomic, write_json

    out = Path(out_dir)
    return [write_json(out / f"{name}_workspace.json", {**m.to_json(), "lines": _ws.map_lines(m)}),
            write_atomic(out / f"{name}_workspace.csv", sweep_csv(m.rows())),
            write_atomic(out / f"{name}_workspace.png", map_figure(m.exact, m.disagree_away()))]


def report_section() -> tuple[dict, _ws.StiffnessMap]:
    """The report's numbers of the shipped map's exact K_max (``workspace``: per delay the smallest and largest over
    the poses within the joint limits, and where), and the map for its figure."""
    from testbed.config.load import shipped_experiment
    from testbed.execution.experiment import load_experiment

    exp = load_experiment(shipped_experiment(EXPERIMENT))
    spec = _ws.workspace_spec(exp)
    exact = _ws.stiffness_map(spec.q2, spec.q3, spec.delays, exp.plant.b)
    rows = []
    for n, tau in enumerate(exact.delays):
        k = exact.k_max[..., n]
        lo, hi = np.unravel_index(np.nanargmin(k), k.shape), np.unravel_index(np.nanargmax(k), k.shape)
        rows.append({"tau": float(tau), "k_min": float(k[lo]), "k_max": float(k[hi]),
                     "pose_min": [float(exact.q2[lo[0]]), float(exact.q3[lo[1]])],
                     "pose_max": [float(exact.q2[hi[0]]), float(exact.q3[hi[1]])]})
    poses = int(np.isfinite(exact.k_max[..., 0]).sum())
    return {"workspace": {"file": f"experiments/{EXPERIMENT}", "b": exact.b, "poses": poses,
                          "grid": [len(exact.q2), len(exact.q3)],
                          "pressing_runs": poses * len(spec.delays) * len(spec.factors), "rows": rows}}, exact


def caption(n) -> str:
    """The caption of the section's figure."""
    w = n["workspace"]
    return (f"The PHANToM Premium 1.5's largest stable spring per axis K_max over its workspace, exact from the loop "
            f"linearized at each of the {w['poses']} poses of the {w['grid'][0]} x {w['grid'][1]} grid of (q2, q3) "
            f"inside the joint limits ({w['file']}), tip damper {w['b']:g} N s/m, one panel per delay; each point is "
            "the tip at that pose (q1 = 0), its colour K_max.")


def markdown(n) -> list[str]:
    """The section's markdown (empty without ``workspace`` numbers)."""
    w = n.get("workspace")
    if not w:
        return []
    lines = ["## The PHANToM across its workspace (new)", "",
             f"The largest stable spring per axis of the PHANToM Premium 1.5 behind a constant delay, exact from its "
             f"loop linearized at each of {w['poses']} poses inside the joint limits ({w['file']}, tip damper "
             f"{w['b']:g} N s/m): the loop splits along the tip-space effective masses, and the heaviest sets K_max. "
             f"The pressing runs measured beside it (`testbed workspace`, {w['pressing_runs']} runs, minutes on two "
             "cores) agree away from the boundary (docs/devices.md, \"Stability across the workspace\").", "",
             "| delay (ms) | smallest K_max (N/m) | at (q2, q3) (rad) | largest K_max (N/m) | at (q2, q3) (rad) |",
             "|---:|---:|---|---:|---|"]
    for r in w["rows"]:
        lines.append(f"| {1e3 * r['tau']:g} | {r['k_min']:.4g} | ({r['pose_min'][0]:g}, {r['pose_min'][1]:g}) | "
                     f"{r['k_max']:.4g} | ({r['pose_max'][0]:g}, {r['pose_max'][1]:g}) |")
    return [*lines, ""]
