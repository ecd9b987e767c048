"""The PHANToM's workspace map on disk: the figure (the tips of the grid's poses in the arm's vertical plane,
coloured by the exact K_max, one panel per delay, a cross where a measured run away from the boundary disagrees),
the map's JSON and its CSV (one row per pressing run), written atomically."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from testbed.execution import workspace as _ws  # noqa: E402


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
