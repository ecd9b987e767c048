"""PNG figures of the transformation and the validation (the paper's Figs. 4-7, 9-11), drawn headless.

Every function returns PNG bytes; callers write them atomically (``provenance.write_atomic``). Matplotlib runs
on its non-interactive Agg backend, so no display is needed.
"""

from __future__ import annotations

import io
from typing import Iterable, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def poles(delays: np.ndarray, identified: Sequence[np.ndarray], exact: Sequence[np.ndarray]) -> bytes:
    """Fig. 5: the identified poles (markers) over the exact rightmost roots (line) as the delay grows."""
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ex = np.array([np.asarray(e)[:2] for e in exact])
    idn = np.array([np.asarray(p)[:2] for p in identified])
    for j in range(ex.shape[1]):
        ax.plot(ex[:, j].real, ex[:, j].imag, "-", color="0.3", lw=1.2, label="exact roots" if j == 0 else None)
        ax.plot(idn[:, j].real, idn[:, j].imag, ".", ms=4, color="C0", label="identified poles" if j == 0 else None)
    step = max(len(delays) // 8, 1)
    for i in range(step // 2, len(delays) - 1, step):  # arrowheads on the curves, pointing to growing delay
        for j in range(ex.shape[1]):
            ax.annotate("", xy=(ex[i + 1, j].real, ex[i + 1, j].imag), xytext=(ex[i, j].real, ex[i, j].imag),
                        arrowprops={"arrowstyle": "-|>", "color": "C3", "lw": 1.0, "mutation_scale": 14})
    ax.axvline(0.0, color="k", lw=0.6)
    ax.set_xlabel("Re (1/s)")
    ax.set_ylabel("Im (1/s)")
    ax.set_title(f"Poles over tau = {delays[0]:g} .. {delays[-1]:g} s (Fig. 5)")
    ax.legend()
    ax.grid(alpha=0.3)
    return _png(fig)


def singular_values(values: Sequence[float], kept: int, paper: Sequence[float] | None = None) -> bytes:
    """The singular values of the delay-mode unfolding, the kept ones marked; the paper's beside them."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    values = np.asarray(values, dtype=float)
    index = np.arange(1, len(values) + 1)
    shown = np.where(values > 0, values, np.nan)
    ax.semilogy(index, shown, "o-", label="testbed")
    ax.semilogy(index[:kept], shown[:kept], "o", ms=10, mfc="none", color="C3", label=f"kept ({kept})")
    if paper is not None:
        ax.semilogy(np.arange(1, len(paper) + 1), paper, "s--", color="0.5", label="paper")
    ax.set_xlabel("index")
    ax.set_ylabel("singular value")
    ax.set_title("Singular values of the delay-mode unfolding")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    return _png(fig)


def weights(grid: np.ndarray, table: np.ndarray, title: str) -> bytes:
    """Figs. 6 and 7: the weighting functions w_r(tau)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for r in range(table.shape[1]):
        ax.plot(grid, table[:, r], label=f"w{r + 1}")
    ax.set_xlabel("tau (s)")
    ax.set_ylabel("weight")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(ncol=min(table.shape[1], 6), fontsize="small")
    return _png(fig)


def traces(panels: Iterable[Mapping], title: str, *, xlabel: str = "t (s)") -> bytes:
    """Stacked time plots. Each panel: {"ylabel": str, "lines": [(t, y, label), ...]}."""
    panels = list(panels)
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.0, 2.2 * len(panels) + 0.6), sharex=True, squeeze=False)
    for ax, panel in zip(axes[:, 0], panels):
        for t, y, label in panel["lines"]:
            ax.plot(t, y, label=label, lw=1.0)
        ax.set_ylabel(panel["ylabel"])
        ax.grid(alpha=0.3)
        if any(label for *_, label in panel["lines"]):
            ax.legend(fontsize="small", loc="best")
    axes[-1, 0].set_xlabel(xlabel)
    axes[0, 0].set_title(title)
    return _png(fig)


def transform_figures(model, exact) -> dict[str, bytes]:
    """The transformation's figures, by file name: the pole excursion (Fig. 5, from ``model.metadata
    ["identified"]``), the singular values beside the paper's, and the weighting functions of the exact model
    (Fig. 6) and of ``model`` (Fig. 7). ``model``, ``exact``: ``tpmodel.TPModel``."""
    from testbed.report import paper

    ident = model.metadata["identified"]
    delays = np.array([i["tau"] for i in ident])
    identified = [np.array([complex(*p) for p in i["poles"]]) for i in ident]
    roots = [np.array([complex(*p) for p in i["exact_poles"]]) for i in ident]
    return {
        "fig5_poles.png": poles(delays, identified, roots),
        "singular_values.png": singular_values(model.singular_values, model.kept, paper=paper.SINGULAR_VALUES),
        "fig6_weights_exact.png": weights(exact.grid, exact.weights_table,
                                          f"{exact.hull.upper()} weighting functions, exact model "
                                          f"({exact.kept} singular values) (Fig. 6)"),
        "fig7_weights_truncated.png": weights(model.grid, model.weights_table,
                                              f"{model.hull.upper()} weighting functions, {model.kept} singular "
                                              "values kept (Fig. 7)"),
    }
