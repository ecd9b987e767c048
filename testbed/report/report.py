"""The paper's validation, reproduced headless: ``testbed report`` builds the TP model (or reuses the cached one
with the same settings), runs every paper experiment, and writes ``report.md`` (tables beside the paper's),
``report.json`` (every number), PNG figures (Figs. 4-7, 9-11, singular values) and every run's recording.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable


from testbed.report import figures
from testbed.report import paper
from testbed.config.schema import shipped_experiment
from testbed.config.experiment import load_experiment
from testbed.io.provenance import versions, write_atomic, write_json
from testbed.execution.runner import RunResult, run
from testbed.tp.tpmodel import TPModel
from testbed.tp.transform import cached_models, load_config

EXPERIMENTS = ("fig4_step_delays", "table2_constant", "fig10_sine_delay", "fig11_random_delay")

Say = Callable[[str], None]


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def build(out_dir: str | Path, *, say: Say = _stderr) -> dict[str, Any]:
    """Write the report into ``out_dir``; return the numbers of ``report.json``."""
    out = Path(out_dir)
    started = time.perf_counter()
    timings: dict[str, float] = {}

    say("[1/3] TP model: paper_transform.toml (reused from the cache when its settings hash matches)")
    t0 = time.perf_counter()
    config = load_config()
    source, model, exact = cached_models(config)
    (out / "tpmodel").mkdir(parents=True, exist_ok=True)
    for name in ("tpmodel.npz", "tpmodel.json", "tpmodel_exact.npz", "tpmodel_exact.json"):
        shutil.copyfile(source / name, out / "tpmodel" / name)
    timings["tp_model_s"] = time.perf_counter() - t0

    results: dict[str, list[RunResult]] = {}
    for i, name in enumerate(EXPERIMENTS):
        t0 = time.perf_counter()
        exp = load_experiment(shipped_experiment(f"{name}.toml"))
        say(f"[2/3] run {i + 1}/{len(EXPERIMENTS)}: {name} ({len(exp.runs())} run(s))")
        results[name] = run(exp, out / "runs" / name)
        timings[f"{name}_s"] = time.perf_counter() - t0

    say("[3/3] figures, report.md, report.json")
    t0 = time.perf_counter()
    numbers = _numbers(model, results)
    pngs = _figures(model, exact, results)
    timings["figures_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    numbers["timings"] = timings
    numbers["versions"] = versions()
    for name, data in pngs.items():
        write_atomic(out / name, data)
    write_json(out / "report.json", numbers)
    write_atomic(out / "report.md", _markdown(numbers, sorted(pngs)))
    return numbers


# ------------------------------------------------------------------------------------------------ numbers


def _numbers(model: TPModel, results: dict[str, list[RunResult]]) -> dict[str, Any]:
    md = model.metadata
    table2 = []
    for r in results["table2_constant"]:
        tau = r.experiment.delay.value
        s = r.summary["surrogate"]
        l2_paper, max_paper = paper.TABLE2[tau]
        table2.append({"tau": tau, "max_abs_error": s["max_abs_error"], "paper_max_error": max_paper,
                       "max_ratio_to_paper": s["max_abs_error"] / max_paper,
                       "l2_error_samples": s["l2_error_samples"], "paper_l2_error": l2_paper,
                       "l2_error_continuous": s["l2_error_continuous"], "rms_error": s["rms_error"]})
    varying = {}
    for name in ("fig10_sine_delay", "fig11_random_delay"):
        r = results[name][0]
        varying[name] = {**r.summary["surrogate"], "estimator": r.summary["estimator"],
                         "duration": r.summary["simulated_time"]}
    fig4 = [{"tau": r.experiment.delay.value, "status": r.summary["status"],
             "overshoot_percent": r.summary["step"]["overshoot_percent"],
             "settling_time": r.summary["step"]["settling_time"], "peak_abs_x": r.summary["peak_abs_x"],
             "beyond_margin": r.summary["margin"]["beyond_margin"]} for r in results["fig4_step_delays"]]
    return {
        "delay_margin": md["delay_margin"],
        "grid": {"lo": float(model.grid[0]), "hi": float(model.grid[-1]), "points": len(model.grid),
                 "note": "the paper's '[0..0.7]' read as [0, 0.07] s: every delay it validates with lies below "
                         "0.07 s and the loop is unstable beyond tau* = 0.0702 s"},
        "model": {"content_hash": model.content_hash, "settings_hash": md["settings_hash"], "hull": model.hull,
                  "kept": model.kept, "rank": model.rank, "vertices": model.n_vertices,
                  "vertex_systems": model.vertices.tolist(), "C": model.C.tolist(), "D": model.D.tolist(),
                  "hull_properties": md["hull_properties"], "exact_hull_properties": md["exact_hull_properties"],
                  "realization": md["realization"],
                  "identification": {key: md["config"]["transform"][key] for key in ("nb", "nf", "nk", "error_norm",
                                                                                     "static_gain", "excitation")},
                  "static_gain": md.get("static_gain")},
        "singular_values": {"testbed": md["singular_values"], "paper": list(paper.SINGULAR_VALUES)},
        "gamma": {"testbed": md["gamma"], "testbed_model": md["hull_properties"].get("gamma"),
                  "testbed_exact_model": md["exact_hull_properties"].get("gamma"), "paper": paper.GAMMA,
                  "on_grid_error": md["on_grid_error"], "definition": md["gamma_definition"]},
        "poles": {"max_dominant_pole_error": md["max_dominant_pole_error"], "points": len(md["identified"]),
                  "min_fit_percent": min(i["fit_percent"] for i in md["identified"])},
        "fig4": fig4,
        "table2": table2,
        "varying_delay": varying,
        "transform_timings": md["timings"],
    }


# ------------------------------------------------------------------------------------------------ figures


def _figures(model: TPModel, exact: TPModel, results: dict[str, list[RunResult]]) -> dict[str, bytes]:
    out = figures.transform_figures(model, exact)
    fig4 = results["fig4_step_delays"]
    out["fig4_step_delays.png"] = figures.traces(
        [{"ylabel": "x (m)", "lines": [(r.trace["t"], r.trace["x_device"], f"tau = {r.experiment.delay.value:g} s")
                                       for r in fig4]}],
        "Step response of the device for growing delays (Fig. 4)")
    r9 = next(r for r in results["table2_constant"] if r.experiment.delay.value == 0.04752)
    out["fig9_constant_delay.png"] = figures.traces(
        [{"ylabel": "x (m)", "lines": [(r9.trace["t"], r9.trace["x_device"], "device (delayed)"),
                                       (r9.trace["t"], r9.trace["x_surrogate"], "TP surrogate")]},
         {"ylabel": "error (m)", "lines": [(r9.trace["t"], r9.trace["error_x"], None)]}],
        "Device and TP surrogate, tau = 0.04752 s (Fig. 9)")
    for name, title in (("fig10_sine_delay", "tau(t) = 0.03 + 0.025 sin(pi t) (Fig. 10)"),
                        ("fig11_random_delay", "tau uniform in [0.001, 0.07] s every step (Fig. 11)")):
        r = results[name][0]
        tr = r.trace
        out[f"{name}.png"] = figures.traces(
            [{"ylabel": "x (m)", "lines": [(tr["t"], tr["x_device"], "device"),
                                           (tr["t"], tr["x_surrogate"], "TP surrogate")]},
             {"ylabel": "error (m)", "lines": [(tr["t"], tr["error_x"], None)]},
             {"ylabel": "delay (s)", "lines": [(tr["t"], tr["tau"], "tau"), (tr["t"], tr["tau_hat"], "tau_hat")]}],
            f"Device and TP surrogate under varying delay: {title}")
    return out


# ------------------------------------------------------------------------------------------------ markdown


def _fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def _identification_line(model: dict[str, Any]) -> str:
    i = model["identification"]
    x = i["excitation"]
    gain = model["static_gain"]
    return (f"OE models nb = {i['nb']}, nf = {i['nf']}, nk = {i['nk']}, criterion sum |e|^{i['error_norm']:g}, "
            f"excitation {x['kind']} of {x.get('amplitude', '?')} N"
            + (f" held over {x['hold']:g} s bits" if x.get("hold") else "")
            + (f"; static gain fixed to {gain:.10g} m/N ({i['static_gain']})." if gain is not None
               else "; static gain free."))


def _markdown(n: dict[str, Any], pngs: list[str]) -> str:
    sv_t, sv_p = n["singular_values"]["testbed"], n["singular_values"]["paper"]
    g = n["gamma"]
    lines = [
        "# Extended TP model transformation on the MuJoCo testbed: report",
        "",
        f"Delay margin tau* = {n['delay_margin']:.7g} s. Delay grid: {n['grid']['points']} points in "
        f"[{n['grid']['lo']:g}, {n['grid']['hi']:g}] s ({n['grid']['note']}).",
        f"TP model: {n['model']['vertices']} {n['model']['hull'].upper()} vertices from {n['model']['kept']} of "
        f"{n['model']['rank']} singular values; realization: {n['model']['realization']}.",
        f"Model hash `{n['model']['content_hash'][:16]}`, settings hash `{n['model']['settings_hash'][:16]}`.",
        "",
        "## Singular values (section 6.2)",
        "",
        "| # | testbed | paper |",
        "|---|---|---|",
    ]
    for i in range(max(len(sv_t), len(sv_p))):
        lines.append(f"| {i + 1} | {_fmt(sv_t[i]) if i < len(sv_t) else '-'} | "
                     f"{_fmt(sv_p[i]) if i < len(sv_p) else '-'} |")
    lines += [
        "",
        f"The testbed's tensor has rank {n['model']['rank']}, not 6: its realization (observable canonical form) "
        "has A[1,1] = 0 at every delay"
        + (f", and every model's static gain is fixed to the device's measured {n['model']['static_gain']:.10g} m/N, "
           "so beta2 = gain * a2 at every delay" if n["model"]["static_gain"] is not None else "")
        + ". Singular values depend on the realization; the paper's is not given in full.",
        "",
        "## Table 1: gamma",
        "",
        f"gamma: {g['definition']}.",
        "",
        "| model | testbed gamma | paper gamma |",
        "|---|---|---|",
        f"| exact ({n['model']['rank']} sv) | {_fmt(g['testbed'].get(str(n['model']['rank'])))} | "
        f"{g['paper']['exact (6 sv)']} |",
        f"| non-exact ({n['model']['kept']} sv) | {_fmt(g['testbed'].get(str(n['model']['kept'])))} | "
        f"{g['paper']['non-exact (3 sv)']} |",
        f"| the saved {n['model']['hull'].upper()} model (its own weights and vertices) | "
        f"{_fmt(g['testbed_model'])} | - |",
        "",
        "On-grid truncation error max_i ||S_i - S_hat_i||_2 by kept count: "
        + ", ".join(f"{k}: {_fmt(v)}" for k, v in g["on_grid_error"].items()) + ".",
        "Off the grid, gamma is dominated by the scatter of independent identifications (S entries reach 2000), "
        "not by the truncation.",
        "",
        "## Table 2: constant delays off the grid (1 N step at 0.1 s, 1 s, 1 kHz samples)",
        "",
        "L2 (samples) = sqrt(sum_k e_k^2) over the 1 kHz samples, the size of the paper's 'L2 error'; "
        "L2 (continuous) = sqrt(integral e^2 dt).",
        "",
        "| tau (s) | max error (m) | paper max (m) | ratio | L2 samples (m) | paper L2 (m) | L2 continuous (m s^0.5) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in n["table2"]:
        lines.append(f"| {row['tau']:g} | {row['max_abs_error']:.4g} | {row['paper_max_error']:.4g} | "
                     f"{row['max_ratio_to_paper']:.3f} | {row['l2_error_samples']:.4g} | {row['paper_l2_error']:.4g} "
                     f"| {row['l2_error_continuous']:.4g} |")
    lines += ["", "## Varying and random delay (Figs. 10, 11; the paper gives pictures only)", "",
              "| scenario | estimator | max error (m) | L2 samples (m) | L2 continuous | RMS (m) | tau_hat clamped |",
              "|---|---|---|---|---|---|---|"]
    for name, v in n["varying_delay"].items():
        lines.append(f"| {name} | {v['estimator']['kind']} | {v['max_abs_error']:.4g} | {v['l2_error_samples']:.4g} "
                     f"| {v['l2_error_continuous']:.4g} | {v['rms_error']:.4g} | {v['clamped']} |")
    lines += ["", "## Fig. 4: step responses", "", "| tau (s) | overshoot (%) | settling (s) | past the margin |",
              "|---|---|---|---|"]
    for row in n["fig4"]:
        lines.append(f"| {row['tau']:g} | {_fmt(row['overshoot_percent'])} | {_fmt(row['settling_time'])} | "
                     f"{'yes' if row['beyond_margin'] else 'no'} |")
    lines += ["", "## Vertex systems [A_r | B_r] (testbed, canonical form) and the paper's", ""]
    for r, S in enumerate(n["model"]["vertex_systems"]):
        lines.append(f"S{r + 1} = " + "; ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in S))
    lines.append("")
    for r, S in enumerate(paper.VERTICES):
        lines.append(f"paper S{r + 1} = " + "; ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in S))
    hp = n["model"]["hull_properties"]
    lines += [
        "",
        f"Hull: min weight {hp['min_weight']:.2g}, max |row sum - 1| {hp['max_row_sum_error']:.2g}, column maxima "
        + ", ".join(f"{c:.3f}" for c in hp["column_max"]) + f" (on {hp['fine_grid_points']} delays).",
        "",
        "## Faithfulness of the identification",
        "",
        _identification_line(n["model"]),
        "",
        f"Dominant identified poles within {100 * n['poles']['max_dominant_pole_error']:.2f} % of the exact "
        f"rightmost roots over all {n['poles']['points']} grid delays; lowest fit "
        f"{n['poles']['min_fit_percent']:.2f} %.",
        "",
        "## Figures",
        "",
    ]
    lines += [f"![{p}]({p})" for p in pngs]
    t = n["timings"]
    lines += ["", "## Timings", "", ", ".join(f"{k} {v:.2f} s" for k, v in t.items()), "",
              "Versions: " + ", ".join(f"{k} {v}" for k, v in n["versions"].items()), ""]
    return "\n".join(lines)
