"""The control section of the report, computed here so that the report only has to call it: every local
controller (none, damping, tdpa, tp) on a 1 N operator step at 0.1 s under constant delays 0.03, 0.06, 0.075 s
and the paper's sine and random delay profiles, with the measures of ``measures``; the exact verification of the
designed controller (spectral abscissa against tau, open and closed loop, beside the certified -alpha); the
largest constant delay each linear controller keeps stable; and the figures (step responses side by side,
abscissa against tau).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

KINDS = ("none", "damping", "tdpa", "tp")
#: the conditions of the table: (label, [delay] table, estimator kind)
CONDITIONS = (
    ("constant 0.03 s", {"kind": "constant", "value": 0.03}, "exact"),
    ("constant 0.06 s", {"kind": "constant", "value": 0.06}, "exact"),
    ("constant 0.075 s", {"kind": "constant", "value": 0.075}, "exact"),
    ("sine 0.03 + 0.025 sin(pi t)", {"kind": "sine", "offset": 0.03, "amplitude": 0.025,
                                     "omega": float(np.pi)}, "timestamp"),
    ("random U[0.001, 0.07] s", {"kind": "uniform", "lo": 0.001, "hi": 0.07, "seed": 11}, "timestamp"),
)
#: constant delays past the margin tau* = 0.0702 s, run for ``PAST_DURATION`` s: does the loop stay bounded?
PAST = (0.075, 0.14)
PAST_DURATION = 20.0
MEASURES = ("bounded", "decay_rate", "settling_time", "max_abs_u", "rms_u", "energy_generated",
            "transparency_force_rel_rms", "position_error_rms")


def experiment_config(kind: str, delay: dict, estimator: str, *, damping: float = 100.0,
                      design: str = "auto", duration: float = 3.0) -> dict[str, Any]:
    """The resolved-config mapping of one comparison run (1 N step at 0.1 s)."""
    return {"name": f"control_{kind}", "seed": 12, "run": {"duration": duration},
            "input": {"kind": "step", "amplitude": 1.0, "time": 0.1}, "delay": dict(delay),
            "estimator": {"kind": estimator},
            "controller": {"kind": kind, "damping": damping, "design": design, "design_config": "tp_design.toml"},
            "output": {"record": False}}


def control_section(*, damping: float = 100.0, design: str = "auto", duration: float = 3.0,
                    out_dir: str | Path | None = None) -> dict[str, Any]:
    """Rows (controller x condition, with the measures), the exact verification of the design, the largest
    stable constant delays, and (with ``out_dir``) the two figures. JSON-able except ``traces`` (the step
    responses at 0.06 s, for the figure), which is removed before returning when figures are written."""
    from testbed.config.experiment import from_config
    from testbed.control.closedloop import PhysicalGains, closed_loop_matrices, load
    from testbed.control.verify import largest_stable_delay, open_loop, spectral_abscissa
    from testbed.execution.runner import run_one

    rows, traces = [], {}
    for kind in KINDS:
        for label, delay, estimator in CONDITIONS:
            exp = from_config(experiment_config(kind, delay, estimator, damping=damping, design=design,
                                                duration=duration))
            result = run_one(exp)
            measures = dict(result.summary.get("control") or {})
            if kind == "none":  # the same measures for the loop without a controller
                from testbed.execution.control_measures import run_measures

                measures = {"kind": "none", **run_measures(exp, result.trace)}
            rows.append({"controller": kind, "condition": label, "status": result.summary["status"],
                         **{m: measures.get(m) for m in MEASURES}})
            if label == "constant 0.06 s":
                traces[kind] = (result.trace["t"], result.trace["x_device"])
            if kind == "tp" and design == "auto":
                design = str(exp.controller.resolve_design())
    past = []
    for kind in KINDS:
        for tau in PAST:
            exp = from_config(experiment_config(kind, {"kind": "constant", "value": tau}, "exact", damping=damping,
                                                design=design, duration=PAST_DURATION))
            result = run_one(exp)
            from testbed.execution.control_measures import run_measures

            measures = run_measures(exp, result.trace)
            x = result.trace["x_device"]
            past.append({"controller": kind, "tau": tau, "duration": PAST_DURATION,
                         "status": result.summary["status"], "bounded": measures["bounded"],
                         "decay_rate": measures["decay_rate"], "max_abs_x": float(np.max(np.abs(x))),
                         "last_2s_peak_to_peak": float(np.ptp(x[-2000:])) if len(x) >= 2000 else None,
                         "rms_u": measures["rms_u"], "max_abs_u": measures["max_abs_u"]})
    controller = load(design)
    plant = controller.plant
    ver = controller.metadata.get("verification_table", {})
    reach = {
        "open_loop": largest_stable_delay(open_loop(plant), 0.0, 0.3),
        "damping": largest_stable_delay(lambda tau: closed_loop_matrices(plant, PhysicalGains(0.0, damping, 0.0)),
                                        0.0, 0.3),
        "tp": largest_stable_delay(controller.closed_loop, 0.0, 0.3),
        "scan_step_s": 0.005, "scan_hi_s": 0.3,
        "tp_abscissa_at_0.14": spectral_abscissa(*controller.closed_loop(0.14)[:2], 0.14)[0],
        "open_abscissa_at_0.14": spectral_abscissa(*open_loop(plant)(0.14), 0.14)[0],
        "note": "tp beyond its model's domain runs the gains of the domain's end (tau_hat clamped)",
    }
    section = {"rows": rows, "past_margin": past, "verification": controller.metadata.get("verification"),
               "certificate": controller.metadata.get("certificate"),
               "physical_gains": controller.metadata.get("physical_gains"),
               "largest_stable_delay": reach, "damping": damping, "design": str(design), "traces": traces}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        section["figures"] = [str(step_figure(traces, out / "control_steps.png")),
                              str(abscissa_figure(ver, controller.metadata["certificate"]["alpha"],
                                                  out / "control_abscissa.png"))]
        section.pop("traces")
    return section


def step_figure(traces: dict, path: Path) -> Path:
    """Step responses of every controller at tau = 0.06 s, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(traces), figsize=(3.2 * len(traces), 2.8), sharey=True)
    for ax, (kind, (t, x)) in zip(np.atleast_1d(axes), traces.items(), strict=True):
        ax.plot(t, 1e3 * x, lw=1)
        ax.axhline(0.5, color="0.6", lw=0.8, ls="--")
        ax.set_title(kind)
        ax.set_xlabel("t (s)")
    np.atleast_1d(axes)[0].set_ylabel("x (mm)")
    fig.suptitle("1 N step at 0.1 s, tau = 0.06 s (dashed: 1/k)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def abscissa_figure(table: dict, alpha: float, path: Path) -> Path:
    """Spectral abscissa of the exact delayed loop against tau, open and closed loop, and the certified -alpha."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.plot(table["tau"], table["open"], label="open loop", lw=1.2)
    ax.plot(table["tau"], table["closed"], label="closed loop (tp)", lw=1.2)
    ax.axhline(-alpha, color="k", ls="--", lw=0.8, label=f"certified on the TP model: -{alpha:g}")
    ax.axhline(0, color="0.5", lw=0.6)
    ax.set_xlabel("tau (s)")
    ax.set_ylabel("max Re s (1/s)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def markdown_table(rows: list[dict]) -> str:
    """The control table as Markdown: one row per controller and condition, the measures as columns."""
    head = ["controller", "condition", "status", *MEASURES]

    def fmt(value):
        if isinstance(value, float):
            return f"{value:.3g}"
        return "-" if value is None else str(value)

    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(fmt(r.get(h)) for h in head) + " |" for r in rows]
    return "\n".join(lines)
