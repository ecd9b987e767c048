"""``report.md`` rendered from the numbers of ``report.json`` alone: every number in the prose, the tables and the
captions is formatted from that dict, none is typed here (``tests/test_report.py`` checks it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

N = Mapping[str, Any]

#: units of the keys of an input or delay table (for stating an experiment)
UNITS = {"amplitude": "N", "time": "s", "frequency": "Hz", "offset": "", "duty": "", "start": "s", "hold": "s",
         "value": "s", "lo": "s", "hi": "s", "omega": "rad/s", "phase": "rad", "f0": "Hz", "f1": "Hz", "t0": "s",
         "t1": "s"}


def _g(x: Any, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _pct(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{100 * x:.{digits}g} %"


def _ratio(x: float | None) -> str:
    if x is None:
        return "-"
    return f"**{x:.3f}** (above)" if x > 1 else f"{x:.3f}"


def _cx(values: Sequence[Sequence[float]], digits: int = 4) -> str:
    out = []
    for re, im in values:
        out.append(f"{re:.{digits}g}" if im == 0 else f"{re:.{digits}g} {'+' if im > 0 else '-'} {abs(im):.{digits}g}j")
    return ", ".join(out)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows)]


def _params(table: Mapping[str, Any], skip: Sequence[str] = ("kind",)) -> str:
    bits = []
    for key, value in table.items():
        if key in skip or isinstance(value, (dict, list)):
            continue
        unit = UNITS.get(key, "")
        bits.append(f"{key} {_g(value)}{' ' + unit if unit and not isinstance(value, str) else ''}")
    return ", ".join(bits)


def input_text(i: Mapping[str, Any]) -> str:
    """An operator input in words, from its resolved table."""
    if i["kind"] == "step":
        return f"{_g(i['amplitude'])} N step at t = {_g(i['time'])} s"
    if i["kind"] == "square":
        rest = _params(i, ("kind", "amplitude", "frequency"))
        return f"square wave of {_g(i['amplitude'])} N at {_g(i['frequency'])} Hz ({rest})"
    return f"{i['kind']} ({_params(i)})"


def delay_text(d: Mapping[str, Any], swept: Sequence[Any] | None = None) -> str:
    """A delay profile in words, from its resolved table (and the swept values, if the delay is swept)."""
    if d["kind"] == "constant":
        if swept:
            return "constant, one run each: " + ", ".join(_g(v) for v in swept) + " s"
        return f"constant {_g(d['value'])} s"
    if d["kind"] == "sine":
        w = d["omega"] / math.pi
        omega = (("" if w == 1 else f"{_g(w)} ") + "pi") if abs(w - round(w, 3)) < 1e-12 else _g(d["omega"])
        return (f"tau(t) = {_g(d['offset'])} + {_g(d['amplitude'])} sin({omega} t"
                + (f" + {_g(d['phase'])}" if d.get("phase") else "") + ") s")
    if d["kind"] == "uniform":
        return f"uniform in [{_g(d['lo'])}, {_g(d['hi'])}] s, drawn every control step (seed {_g(d.get('seed'))})"
    return f"{d['kind']} ({_params(d)})"


def estimator_text(e: Mapping[str, Any] | None) -> str:
    if e is None:
        return "-"
    extra = [f"{key} {_g(e[key])} s" for key in ("bias", "noise", "quantization", "filter") if e.get(key)]
    name = {"exact": "the true delay (exact estimator, tau_hat = tau)",
            "timestamp": "the timestamp estimate (the age of the force sample being applied)"}
    return name.get(e["kind"], e["kind"]) + (f", {', '.join(extra)}" if extra else "")


# ------------------------------------------------------------------------------------------------ captions


def caption(file: str, n: N) -> str:
    """The caption of a figure of the report: what is plotted, the experiment behind it, sign conventions."""
    if file.startswith("control_"):
        return control_caption(file, n)
    if file.startswith("network_"):
        return network_caption(file, n)
    if file.startswith("zwidth_"):
        from testbed.report import zwidth

        return zwidth.caption(file, n)
    if file.startswith("servo_"):
        from testbed.report import servo

        return servo.caption(n)
    if file.startswith("frontier_"):
        from testbed.report import frontier

        return frontier.caption(file, n)
    if file.startswith("workspace_"):
        from testbed.report import workspace

        return workspace.caption(n)
    exps = {e["name"]: e for e in n["experiments"]}
    m = n["model"]
    if file == "fig4_step_delays.png":
        e = exps["fig4_step_delays"]
        past = [r for r in n["fig4"] if r["past_margin"]]
        return (f"Device position x(t) (mm) for a {input_text(e['input'])}, one run per constant delay "
                f"({', '.join(_g(r['tau']) for r in n['fig4'])} s; `{e['file']}`). Growing delay lowers the damping; "
                f"the delay margin is tau* = {_g(n['delay_margin']['tau_star'], 7)} s. "
                + (" ".join(f"The dashed run at tau = {_g(r['tau'])} s is past the margin: its oscillation grows as "
                            f"e^({_g(r['growth_rate'], 3)} t) (the real part of the rightmost root), so the y axis "
                            f"is fitted to the runs inside the margin and it leaves the plot." for r in past)))
    if file == "fig5_poles.png":
        return (f"Poles of the {n['poles']['points']} identified OE models (dots) over the exact rightmost roots "
                f"of m s^2 + b s + k e^(-s tau) = 0 (lines), tau = {_g(n['grid']['lo'])} .. {_g(n['grid']['hi'])} s; "
                "the arrows point to growing delay. The poles start on the real axis, meet, and move right towards "
                f"the imaginary axis, which the roots cross at tau* = {_g(n['delay_margin']['tau_star'], 7)} s. "
                f"Largest dominant-pole error {_pct(n['poles']['max_dominant_pole_error'])}.")
    if file == "singular_values.png":
        tol = n["singular_values"]["rank_tolerance"]
        return (f"Singular values of the delay-mode unfolding of the {n['grid']['points']} slices S_i = [A_i | B_i] "
                f"(testbed, circles: the {m['kept']} kept) beside the paper's (squares). Values at or below the rank "
                f"tolerance {_g(tol, 3)} are numerically zero: they are not drawn on the log axis, a triangle on the "
                "bottom edge marks them. The values depend on the realization (see the text).")
    if file == "fig6_weights_exact.png":
        return (f"{m['hull'].upper()} weighting functions w_r(tau) of the exact TP model (all {m['rank']} nonzero "
                "singular values kept); at every tau they are >= 0 and sum to 1.")
    if file == "fig7_weights_truncated.png":
        hp = m["hull_properties"]
        return (f"{m['hull'].upper()} weighting functions of the non-exact model ({m['kept']} singular values, "
                f"{m['vertices']} vertices), the surrogate of every validation run. Column maxima "
                + ", ".join(_g(c, 3) for c in hp["column_max"]) + " (1 would be a vertex reached exactly).")
    if file == "vertex_frequency_responses.png":
        return ("Left: |G(j omega)| = |C (j omega I - A_r)^-1 B_r| of the testbed's vertex systems (solid) and the "
                "paper's (dashed, from its printed entries). Right: the TP model S(tau) at the Table 2 delays (dashed) "
                "over the exact delayed loop 1 / (m s^2 + b s + k e^(-s tau)) (thick, pale), "
                f"omega = {_g(n['tp_at_table2_delays'][0]['omega_range'][0])} .. "
                f"{_g(n['tp_at_table2_delays'][0]['omega_range'][1])} rad/s.")
    if file == "fig9_constant_delay.png":
        e = exps["table2_constant"]
        return (f"Top: device position (thick) and TP surrogate (dashed) (mm) for a {input_text(e['input'])}, one "
                "column per Table 2 delay (" + ", ".join(_g(r["tau"]) for r in n["table2"]) + " s; the paper shows "
                f"only {_g(n['paper']['fig9_delay'])} s). Bottom: error = device - surrogate (um). "
                f"Surrogate scheduled by {estimator_text(e['estimator'])}; `{e['file']}`.")
    for name in ("fig10_sine_delay", "fig11_random_delay"):
        if file == f"{name}.png":
            e, v = exps[name], n["varying_delay"][name]
            z = n["zoom_window"]
            return (f"Delay {delay_text(e['delay'])}, {input_text(e['input'])}, {_g(e['duration'])} s "
                    f"(`{e['file']}`). Top: device (thick) and TP surrogate (dashed) (mm). Middle: error = device - "
                    "surrogate (um, left axis; % of the peak |x_device| on the right). Bottom: the true delay tau "
                    f"over the whole run; the zoom window t = {_g(z['start'])} .. {_g(z['end'])} s "
                    "(shaded) where tau (solid steps) and the estimate tau_hat (dashed) can be told apart; and the "
                    f"histogram of tau_hat - tau (ms): the estimate lags by less than one "
                    f"physics step ({_g(1e3 * v['physics_step'], 3)} ms).")
    return new_caption(file, n)


def new_caption(file: str, n: N) -> str:
    """Captions of the figures of the new models and of the conformity study."""
    nm = n.get("new_models", {})
    exps = {e["name"]: e for e in nm.get("experiments", [])}
    models = {m["transform_file"]: m for m in nm.get("models", [])}
    if file == "fig9_constant_delay_hifi.png":
        e, m = exps["table2_constant_hifi"], models["experiments/hifi_transform.toml"]
        return (f"As Fig. 9, with the higher-order model ({m['states']} states, {m['vertices']} vertices, scheduled "
                f"by tau): top, device (thick) and surrogate (dashed) (mm) for a {input_text(e['input'])}; bottom, "
                f"error = device - surrogate (um); {estimator_text(e['estimator'])}; `{e['file']}`.")
    if file == "fig10_sine_delay_rate.png":
        e, m = exps["fig10_sine_delay_rate"], models["experiments/rate_transform.toml"]
        return (f"As Fig. 10 (delay {delay_text(e['delay'])}, {input_text(e['input'])}, {_g(e['duration'])} s), "
                f"with the rate-aware model ({m['states']} states, {m['vertices']} vertices, scheduled by "
                f"{m['scheduled_by']}) on {estimator_text(e['estimator'])}; `{e['file']}`. Top: device (thick) "
                "and surrogate (dashed) (mm). Middle: error = device - surrogate (um; % of the peak |x_device| on "
                "the right). Bottom: tau over the run, the zoom window, the histogram of tau_hat - tau (ms).")
    if file in ("rate_model_weights_tau.png", "rate_model_weights_rate.png"):
        m = models["experiments/rate_transform.toml"]
        tau_mode = file.endswith("tau.png")
        lo, hi = m["domain"] if tau_mode else m["rate_domain"]
        what = "the delay tau (s)" if tau_mode else "the delay's rate tau' (s/s)"
        return (f"{m['hull'].upper()} weighting functions of the rate-aware model over {what}, on its grid "
                f"{_g(lo)} .. {_g(hi)}; at every point they are >= 0 and sum to 1 (each reaches 1: the vertices "
                "of a mode are reached exactly). The model's weights are the products of the two modes' weights, "
                f"{m['vertices']} vertex systems in all (`{m['transform_file']}`).")
    if file == "rate_model_singular_values_modes.png":
        m = models["experiments/rate_transform.toml"]
        return (f"Singular values of the delay-mode and the rate-mode unfoldings of the rate-aware model's tensor "
                f"(ranks {', '.join(_g(r) for r in m['rank'])}; the first values "
                + ", ".join(_g(v, 3) for v in m["singular_values"]) + " and "
                + ", ".join(_g(v, 3) for v in m["rate_singular_values"])
                + "): beyond the rank they are at rounding level.")
    if file == "conformity.png":
        c = n["conformity_study"]
        files = ", ".join(f"`{e['file']}`" for e in c["experiments"])
        return (f"Conformity study: the max error = max |device - surrogate| (m) of every model on each of the "
                f"{c['summary']['curves']} delay curves ({files}; exact estimator), against the curve's largest "
                "rate max |tau'| (s/s, left) and its bandwidth, the RMS frequency sqrt(mean(tau'^2) / var(tau)) "
                "(rad/s, right). Colours: models; circles: sines, squares: trapezoids and ramps. Log axes.")
    return file


# ------------------------------------------------------------------------------------------------ sections


def _figure(n: N, file: str) -> list[str]:
    for f in n.get("figures", []):
        if f["file"] == file:
            return [f"![{f['paper']}: {file}]({file})", "", f"*{f['paper']}.* {f['caption']}", ""]
    return []


def _intro(n: N) -> list[str]:
    p, m = n["paper"], n["model"]
    return [
        "# Extended TP model transformation on the MuJoCo testbed: the paper's validation, reproduced",
        "",
        f"The paper \"{p['title']}\" turns an impedance loop with a feedback delay, m x'' = F_h - b x' - k x(t - tau), "
        "into a convex polytopic TP model scheduled by the delay: identify a delay-free LTI model at many fixed "
        "delays, stack them, HOSVD, convex hull. This report does the same on a MuJoCo device whose force comes "
        f"back through MuJoCo's own delay buffer (plant m = {_g(n['plant']['m'])} kg, b = {_g(n['plant']['b'])} N s/m, "
        f"k = {_g(n['plant']['k'])} N/m, the paper's), then runs the TP surrogate beside the device under the "
        "paper's constant, sinusoidal and random delays. Sections follow the paper (its Figs. 4-7, Table 1, the "
        "vertex systems, Fig. 9, Table 2, Figs. 10 and 11); every number below is read from `report.json`.",
        "",
        "How to read it:",
        "",
        "- Units are SI unless a column says otherwise: positions m (figures: mm, errors um), delays s, forces N.",
        "- **error = device - surrogate**, position, sampled at every control step ("
        f"{_g(1e3 * n['experiments'][0]['control_dt'])} ms). *Relative* errors divide by "
        "the peak |x_device| of the same run (max error) or by the response's own norm (L2, RMS).",
        "- **ratio** = testbed / paper; a ratio above 1 is printed bold with \"(above)\".",
        "- **-** in a table: the quantity is undefined there (a run past the delay margin has no final value; a run "
        "that does not settle has no settling time) or the paper gives no number.",
        f"- The surrogate is the paper's non-exact model: {m['vertices']} {m['hull'].upper()} vertex systems from "
        f"{m['kept']} singular values, built from `{m['transform_file']}`.",
        "",
    ]


def _summary(n: N) -> list[str]:
    t2 = n["table2"]
    mr = [r["max_ratio"] for r in t2 if r["max_ratio"] is not None]
    lr = [r["l2_ratio"] for r in t2 if r["l2_ratio"] is not None]
    above = [r for r in t2 if (r["l2_ratio"] or 0) > 1 or (r["max_ratio"] or 0) > 1]
    v10, v11 = n["varying_delay"]["fig10_sine_delay"], n["varying_delay"]["fig11_random_delay"]
    lines = ["## Summary", ""]
    if mr:
        lines.append(f"- **Table 2, max error:** {_g(min(mr), 3)} to {_g(max(mr), 3)} times the paper's at its four "
                     f"delays; **L2 error:** {_g(min(lr), 3)} to {_g(max(lr), 3)} times the paper's"
                     + (f" ({len(above)} entr{'y' if len(above) == 1 else 'ies'} above the paper, explained under "
                        "Table 2)." if above else "."))
        lines.append("- The largest max error is " + _pct(max(r["max_relative"] for r in t2))
                     + " of the peak response.")
    lines += [
        f"- **Varying delay** (the paper gives pictures only): max error {_pct(v10['max_relative'])} of the peak "
        f"response under the sine delay, {_pct(v11['max_relative'])} under the random delay "
        f"(RMS {_pct(v10['rms_relative'])} and {_pct(v11['rms_relative'])} of the RMS response).",
        f"- **Identification:** the poles of the {n['poles']['points']} identified models are within "
        f"{_pct(n['poles']['max_dominant_pole_error'])} of the exact rightmost roots; the TP model's static gain at "
        "the Table 2 delays is within " + _pct(n["tp_static_gain_max_relative_error"], 2) + " of 1/k.",
        f"- **Model:** rank {n['model']['rank']} (the paper: {len(n['singular_values']['paper'])}), "
        f"{n['model']['vertices']} vertices from {n['model']['kept']} kept singular values, as in the paper.",
        "",
    ]
    return lines


def _experiments(n: N) -> list[str]:
    rows = _experiment_rows(n["experiments"])
    return ["## The experiments", "",
            *_table(["experiment", "m (kg), b (N s/m)", "environment", "operator input F_h", "delay tau",
                     "duration (s)", "control step (ms)", "surrogate scheduled by", "runs"], rows), ""]


def _experiment_rows(experiments: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    rows = []
    for e in experiments:
        p = e["plant"]
        env = e["environment"]["kind"] + (f" k = {_g(p['k'])} N/m" if e["environment"]["kind"] == "spring" else "")
        swept = e["swept"].get("delay.value") if e["delay"]["kind"] == "constant" else None
        file = f"`{e['file']}`" + (" with " + ", ".join(f"`{o}`" for o in e["overrides"]) if e.get("overrides") else "")
        rows.append([file, f"{_g(p['m'])}, {_g(p['b'])}", env, input_text(e["input"]),
                     delay_text(e["delay"], swept), _g(e["duration"]), _g(1e3 * e["control_dt"]),
                     (estimator_text(e["estimator"]) if e["surrogate"] else "no surrogate"), _g(e["runs"])])
    return rows


def _fig4(n: N) -> list[str]:
    rows = [[_g(r["tau"]), r["status"] + (" (past the margin)" if r["past_margin"] else ""),
             _g(1e3 * r["peak_abs_x"]), _g(r["overshoot_percent"], 3), _g(r["settling_time"], 3),
             _g(r["growth_rate"], 4)] for r in n["fig4"]]
    band = n["fig4"][0]["settling_band"]
    roots = n["no_delay_poles"]
    return [
        "## 1. The device and its delay margin (Fig. 4)", "",
        f"The loop is stable for tau < tau* = {_g(n['delay_margin']['tau_star'], 7)} s (crossing frequency "
        f"{_g(n['delay_margin']['omega_c'], 7)} rad/s), computed analytically. Without delay its poles are "
        f"{_cx(roots)} 1/s (the paper: {', '.join(_g(p) for p in n['paper']['poles_no_delay'])}).", "",
        *_figure(n, "fig4_step_delays.png"),
        *_table(["tau (s)", "status", "peak x (mm)", "overshoot (%)", "settling time (s)",
                 "Re of the rightmost root (1/s)"], rows), "",
        f"*Settling time*: the time after the step from which |x - x_final| stays within {_g(100 * band)} % of "
        f"|x_final| to the end of the run, x_final = F/k = {_g(1e3 * n['fig4'][0]['x_final'])} mm (a pure delay "
        "does not change the static gain). *Overshoot* = 100 (peak - x_final) / x_final. \"-\" for settling: the "
        f"response is still outside the band at the end of the {_g(n['fig4'][0]['duration'])} s run; for both: the "
        "run is past the margin, where the response grows and has no final value to measure against. A positive "
        "real part of the rightmost root is the growth rate of the oscillation.", ""]


def _transformation(n: N) -> list[str]:
    m, g, sv = n["model"], n["gamma"], n["singular_values"]
    i = m["identification"]
    x = i["excitation"]
    tol = sv["rank_tolerance"]
    sv_rows = [[str(k + 1), _g(sv["testbed"][k]) if k < len(sv["testbed"]) else "-",
                ("numerically zero" if tol is not None and k < len(sv["testbed"]) and sv["testbed"][k] <= tol
                 else ("kept" if k < m["kept"] else "dropped")),
                _g(sv["paper"][k]) if k < len(sv["paper"]) else "-"] for k in range(max(len(sv["testbed"]),
                                                                                           len(sv["paper"])))]
    lines = [
        "## 2. The transformation (Figs. 5-7, Table 1)", "",
        f"**Grid.** {n['grid']['points']} equidistant delays in [{_g(n['grid']['lo'])}, {_g(n['grid']['hi'])}] s. The "
        f"paper prints \"tau = {n['paper']['grid_text']}\" with {n['paper']['grid_points']} points; every delay it "
        f"validates with lies below {_g(n['grid']['hi'])} s and the loop is unstable beyond tau* = "
        f"{_g(n['delay_margin']['tau_star'], 4)} s, so the grid is read as above.", "",
        f"**Identification.** At each grid delay the device is driven by a {x['kind']} force of "
        f"{_g(x.get('amplitude'))} N" + (f" ({_g(x['hold'])} s bits)" if x.get("hold") else "")
        + f" for {_g(i['duration'])} s and an output-error model (nb = {i['nb']}, nf = {i['nf']}, nk = {i['nk']}) is "
        f"fitted to the samples of every control step with the criterion sum |e|^{_g(i['error_norm'])}"
        + (f", its static gain fixed to the device's measured {_g(m['static_gain'], 10)} m/N" if m["static_gain"]
           is not None else ", static gain free")
        + f". Lowest fit over the grid {_g(n['poles']['min_fit_percent'], 4)} % (NRMSE fit; the floor is "
        f"{_g(i['min_fit'])} %). Each model is converted to continuous time in one realization, {m['realization']}.",
        "",
        *_figure(n, "fig5_poles.png"),
        "**Singular values** of the delay-mode unfolding:", "",
        *_table(["#", "testbed (units of S)", "testbed: role", "paper (units of S)"], sv_rows), "",
        f"The testbed's tensor has rank {m['rank']}, the paper's {len(sv['paper'])}: in the observable canonical "
        "form A[1,1] = 0 at every delay"
        + (", and with the static gain fixed beta2 = gain a2 at every delay" if m["static_gain"] is not None else "")
        + ", so those directions carry nothing. Singular values are not invariant under a change of state "
        "basis (scaling a state scales the entries of A and B it touches), and the paper's basis is not given, so the "
        "two columns are comparable in shape (a fast fall after the first two or three), not in value.", "",
        *_figure(n, "singular_values.png"),
        *_figure(n, "fig6_weights_exact.png"),
        *_figure(n, "fig7_weights_truncated.png"),
        "**Table 1: gamma.** " + g["definition"] + ".", "",
        *_table(["model", "testbed gamma (units of S)", "paper gamma"],
                [[f"exact ({m['rank']} sv)", _g(g["testbed"].get(str(m["rank"]))), _g(g["paper"]["exact (6 sv)"])],
                 [f"non-exact ({m['kept']} sv)", _g(g["testbed"].get(str(m["kept"]))),
                  _g(g["paper"]["non-exact (3 sv)"])],
                 [f"the saved {m['hull'].upper()} model (its own weights and vertices)", _g(g["testbed_model"]), "-"]]),
        "",
        "On-grid truncation error max_i ||S_i - S_hat_i||_2 by kept count: "
        + ", ".join(f"{k}: {_g(v, 3)}" for k, v in g["on_grid_error"].items())
        + f". Off the grid, gamma is dominated by the scatter of independent identifications (the entries of S reach "
        f"{_g(m['max_abs_entry'], 3)}), not by the truncation; like the singular values it depends on the basis.", "",
    ]
    return lines


def _vertices(n: N) -> list[str]:
    v = n["vertex_systems"]
    omega = v["omega"]
    def mat(S):
        return "[" + "; ".join(", ".join(f"{x:.6g}" for x in row) for row in S) + "]"
    rows = []
    for source in ("testbed", "paper"):
        for r, f in enumerate(v[source]):
            rows.append([f"{source} S{r + 1}", _cx(f["poles"]), _g(f["stable"]), _g(f["static_gain"], 4),
                         *(_g(x, 3) for x in f["magnitude"])])
    tp_rows = [[_g(r["tau"]), _cx(r["poles"]), _cx(r["exact_roots"]), _pct(r["pole_error"]),
                _g(r["static_gain"], 6), _g(r["exact_static_gain"], 6), _pct(r["max_relative_magnitude_error"]),
                _g(r["magnitude_ratio_at_top"], 3)]
               for r in n["tp_at_table2_delays"]]
    first = n["tp_at_table2_delays"][0]
    lo, hi, top = first["omega_band"][0], first["omega_band"][1], first["omega_top"]
    lines = [
        "### The vertex systems, compared by what is comparable", "",
        f"The vertex matrices [A_r | B_r] (testbed C = {mat(n['model']['C'])}, paper C = {mat(v['paper_C'])}, D = 0):",
        "",
        *(f"- testbed S{r + 1} = {mat(S)}" for r, S in enumerate(v["testbed_matrices"])),
        *(f"- paper S{r + 1} = {mat(S)}" for r, S in enumerate(v["paper_matrices"])), "",
        "The entries cannot be compared: a state-space model is fixed only up to a change of state basis "
        "(A -> T A T^-1, B -> T B, C -> C T^-1 gives the same input-output behaviour for every invertible T); "
        "the testbed uses the observable canonical form, the paper an identified basis it does not name. And a "
        "vertex is a corner of a polytope that contains the model, chosen by the hull (CNO is the result of an "
        "optimization, not unique): no delay need ever produce it. What a basis does not change are the poles, the "
        "static gain -C A^-1 B and the frequency response; they are compared below, first for the vertices (which "
        "still depend on the hull), then for the model S(tau) = sum_r w_r(tau) S_r at the Table 2 delays "
        "against the exact delayed loop (which does not).", "",
        *_table(["vertex", "poles (1/s)", "stable", "static gain (m/N)",
                 *(f"abs G at {_g(w)} rad/s (m/N)" for w in omega)], rows), "",
        "The paper's B entries are printed with one to two significant digits (e.g. S3's first, "
        f"{_g(v['paper_matrices'][2][0][2])}), so its static gains "
        "and magnitudes are known only to that precision.", "",
        *_table(["tau (s)", "TP model poles (1/s)", "exact rightmost roots (1/s)", "pole error",
                 "TP static gain (m/N)", "1/k (m/N)", f"max abs(G_TP / G_exact) - 1, omega {_g(lo)} .. {_g(hi)} rad/s",
                 f"abs(G_TP / G_exact) at {_g(top)} rad/s"], tp_rows), "",
        f"Up to {_g(hi)} rad/s (the dominant poles and the resonance) the TP model has the delayed loop's shape; its "
        "largest relative deviation there sits at the resonance, where a small shift of a lightly damped pole (the "
        "pole error column) changes |G| a lot. Above it the two-state model, which has a zero, rolls off as 1/omega "
        "while the loop rolls off as 1/(m omega^2), so their ratio departs from 1 with frequency (last column). The "
        "band up to the resonance is what the step and square-wave responses excite most.", "",
        *_figure(n, "vertex_frequency_responses.png"),
    ]
    return lines


def _table2(n: N) -> list[str]:
    rows = []
    for r in n["table2"]:
        rows.append([_g(r["tau"]), _g(r["max_abs_error"]), _g(r["paper_max_error"]), _ratio(r["max_ratio"]),
                     _pct(r["max_relative"]), _pct(r["paper_max_relative"]), _g(r["l2_error_samples"]),
                     _g(r["paper_l2_error"]), _ratio(r["l2_ratio"]), _pct(r["l2_relative"]),
                     _g(r["l2_error_continuous"])])
    above = [r for r in n["table2"] if (r["l2_ratio"] or 0) > 1 or (r["max_ratio"] or 0) > 1]
    e = {x["name"]: x for x in n["experiments"]}["table2_constant"]
    i = n["model"]["identification"]
    lines = [
        "## 3. Validation beside the delayed device (Fig. 9, Table 2, Figs. 10, 11)", "",
        *_figure(n, "fig9_constant_delay.png"),
        f"**Table 2.** {input_text(e['input'])}, {_g(e['duration'])} s per run, surrogate scheduled by "
        f"{estimator_text(e['estimator'])}. None of the four delays is on the identification grid. The paper's row is "
        "looked up by each run's own delay, within half the last digit the paper prints "
        f"({_g(0.5 * n['paper']['table2_delay_resolution'])} s).", "",
        *_table(["tau (s)", "max error (m)", "paper max (m)", "max ratio", "max / peak", "paper max / peak",
                 "L2 samples (m)", "paper L2 (m)", "L2 ratio", "L2 / response L2", "L2 continuous (m s^0.5)"], rows),
        "",
        "*max error* = max_k |e_k|; *L2 samples* = sqrt(sum_k e_k^2) over the control-step samples, the size of the "
        "paper's "
        "\"L2 error\"; *L2 continuous* = sqrt(integral e^2 dt); *peak* = max |x_device| of the run, *response L2* = "
        "sqrt(sum_k x_k^2) (\"paper max / peak\" uses the testbed's peak: the device is the same physics).", "",
    ]
    if above:
        lines += [
            "**Above the paper:** " + ", ".join(
                f"the {'L2' if (r['l2_ratio'] or 0) > 1 else 'max'} error at tau = {_g(r['tau'])} s "
                f"(ratio {_g(r['l2_ratio'] if (r['l2_ratio'] or 0) > 1 else r['max_ratio'], 3)})" for r in above)
            + f". The identification's criterion is sum |e|^{_g(i['error_norm'])}, which leans toward the worst-case "
            "error (the max column) at the price of the squared error that L2 measures; least squares (error_norm = 2) "
            "lowers the L2 error and raises the max error. The L2 column is also the less comparable one: the "
            "paper's Simulink run used a variable-step solver and does not say at which instants its L2 norm was "
            "taken, while a sum over samples scales with the square root of the sampling rate; the max error does "
            "not depend on the sampling.", ""]
    return lines


def _varying(n: N) -> list[str]:
    rows = []
    for name, v in n["varying_delay"].items():
        d = v["tau_hat_minus_tau"]
        rows.append([name, _g(1e3 * v["peak_response"], 4), _g(v["max_abs_error"]), _pct(v["max_relative"]),
                     _g(v["rms_error"]), _pct(v["rms_relative"]), _g(v["l2_error_samples"]),
                     f"{1e3 * d['min']:.3f} .. {1e3 * d['max']:.3f}", f"{v['clamped']} of {v['samples']}"])
    lines = [
        *_figure(n, "fig10_sine_delay.png"),
        *_figure(n, "fig11_random_delay.png"),
        "**Varying delay** (the paper gives pictures only):", "",
        *_table(["experiment", "peak x (mm)", "max error (m)", "max / peak", "RMS error (m)", "RMS / RMS response",
                 "L2 samples (m)", "tau_hat - tau (ms)", "tau_hat clamped to the model's domain"], rows), "",
        "Under a varying delay the surrogate sees the delay only through tau_hat and switches its weights within a "
        "control step, while the device's delayed force follows the buffer; the relative errors show how much of the "
        "signal that is. A clamped tau_hat lay outside the model's delay domain (the timestamp age can exceed the "
        "profile's maximum by up to one physics step) and was held at the domain's end.", "",
        *(["A per-step random delay (Fig. 11) is not a network: the applied sample jumps back and forth in time "
           "every step, which no receiver does; the section *Under a packet network* runs a FIFO channel with the "
           "same delay range beside it.", ""] if n.get("network") else [])]
    return lines


def _new_summary(n: N) -> list[str]:
    """Summary bullets of the new models and the conformity study."""
    nm, c = n.get("new_models"), n.get("conformity_study")
    if not nm or not c:
        return []
    t2 = nm["table2_hifi"]
    f10 = nm["fig10_rate"]
    comp = c["summary"]["comparison"]
    lines = ["## Summary: the new models (sections 4 and 5)", "",
             f"- **Higher-order model, Table 2:** max error {_g(min(r['ratio_to_target'] for r in t2), 2)} to "
             f"{_g(max(r['ratio_to_target'] for r in t2), 2)} times one tenth of the paper's at its four delays.",
             f"- **Rate-aware model, Fig. 10:** max error {_g(f10['fig10_sine_delay_rate']['max_abs_error'], 3)} m "
             f"with the timestamp estimator, {_g(f10['fig10_sine_delay_rate_exact']['max_abs_error'], 3)} m with the "
             f"exact one (the paper-faithful model: {_g(f10['fig10_sine_delay']['max_abs_error'], 3)} m)."]
    if comp is not None:
        lines.append(f"- **Conformity:** the {comp['best']} model is below the {comp['base']} model on "
                     f"{comp['below']} of {comp['curves']} delay curves; the error grows with max |tau'| (section 5).")
    return [*lines, ""]


def _model_rows(n: N) -> list[list[str]]:
    return [[m["label"], f"`{m['transform_file']}`", _g(m["states"]), _g(m["vertices"]), m["scheduled_by"],
             ", ".join(f"{k.removesuffix('_s')} {_g(v, 3)}" for k, v in m["timings"].items()), _g(m["build_s"], 3),
             "reused" if m["cache_status"] == "reused" else f"built (the entry was {m['cache_status']})",
             f"`{m['copy']}`" if m.get("copy") else "-"] for m in n["new_models"]["models"]]


def _new_models(n: N) -> list[str]:
    """Section 4: the higher-order and the rate-aware models beside the paper's."""
    nm = n.get("new_models")
    if not nm:
        return []
    tg = nm["targets"]
    t2 = nm["table2_hifi"]
    hifi = next(m for m in nm["models"] if m["transform_file"].endswith("hifi_transform.toml"))
    rate = next(m for m in nm["models"] if m["transform_file"].endswith("rate_transform.toml"))
    rows2 = [[_g(r["tau"]), _g(r["max_abs_error"], 3), _g(r["paper_model_max_error"], 3),
              _g(r["ratio_to_paper_model"], 3), _g(r["paper_max_error"]), _g(r["max_ratio"], 3),
              _g(r["target_max_error"], 3), _ratio(r["ratio_to_target"]), _pct(r["max_relative"]),
              _g(r["rms_error"], 3)] for r in t2]
    f10 = nm["fig10_rate"]
    labels = {"fig10_sine_delay": ("paper", "timestamp"), "fig10_sine_delay_rate": ("rate-aware", "timestamp"),
              "fig10_sine_delay_rate_exact": ("rate-aware", "exact")}
    target = {"timestamp": tg["fig10_timestamp"], "exact": tg["fig10_exact"]}
    rows10 = [[name, labels[name][0], labels[name][1], _g(v["max_abs_error"], 3), _pct(v["max_relative"]),
               _g(v["rms_error"], 3), _pct(v["rms_relative"]),
               _g(target[labels[name][1]]) if labels[name][0] != "paper" else "-",
               f"{1e3 * v['tau_hat_minus_tau']['min']:.3f} .. {1e3 * v['tau_hat_minus_tau']['max']:.3f}"]
              for name, v in f10.items()]
    rows1 = [[r["model"], _g(r["states"]), _g(r["vertices"]), r["scheduled_by"], _g(r["table2_ratio"], 3),
              _g(r["fig10_max_error"], 3)] for r in nm["table1_extended"]]
    exp_rows = _experiment_rows(nm["experiments"])
    lines = [
        "## 4. The new models beside the paper's", "",
        "The paper's model above stays the surrogate of the paper's experiments. Two more TP models sit beside it, "
        "both from `testbed.tp.structured` (docs/structured-model.md says how they are obtained): the plant "
        "(handle mass, damping, environment stiffness) is identified from runs of the MuJoCo device, the delay is "
        "written as a known transport collocated at a few nodes, and the resulting qLPV model is TP-transformed "
        f"(HOSVD and a convex hull per parameter mode). The **higher-order model** ({hifi['states']} states, "
        f"{hifi['vertices']} vertices) is scheduled by tau alone; the **rate-aware model** ({rate['states']} "
        f"states, {rate['vertices']} vertices) by tau and its rate tau'. Build times as recorded in each model's "
        "JSON (`timings`, s, wall-clock on the host of this run or of the one that filled the cache):", "",
        *_table(["model", "transform file", "states", "vertices", "scheduled by", "recorded timings (s)",
                 "build (s)", "cache", "copy in this folder"], _model_rows(n)), "",
        "The experiments of the new models:", "",
        *_table(["experiment", "m (kg), b (N s/m)", "environment", "operator input F_h", "delay tau",
                 "duration (s)", "control step (ms)", "surrogate scheduled by", "runs"], exp_rows), "",
        f"**Table 2 with the higher-order model** (`{nm['experiments'][0]['file']}`, exact estimator), the paper's "
        "row looked up by each run's own delay; the target is one tenth of the paper's max error with at most "
        f"{_g(tg['max_states'])} states:", "",
        *_table(["tau (s)", "max error (m)", "paper-faithful model (m)", "ratio to it", "paper max (m)",
                 "ratio to the paper", "target = paper / 10 (m)", "ratio to the target", "max / peak",
                 "RMS error (m)"], rows2), "",
        *_figure(n, "fig9_constant_delay_hifi.png"),
        f"**Fig. 10 with the rate-aware model** (`{nm['experiments'][1]['file']}`; the exact-estimator run is the "
        "same file with `estimator.kind = 'exact'`, `estimator.bias = 0`), beside the paper-faithful model:", "",
        *_table(["run", "model", "estimator", "max error (m)", "max / peak", "RMS error (m)", "RMS / RMS response",
                 "target max error (m)", "tau_hat - tau (ms)"], rows10), "",
        *_figure(n, "fig10_sine_delay_rate.png"),
        *_figure(n, "rate_model_weights_tau.png"),
        *_figure(n, "rate_model_weights_rate.png"),
        *_figure(n, "rate_model_singular_values_modes.png"),
        "**Table 1 extended** (states x vertices against max error): the structured model at N collocation nodes "
        "(N + 2 states; Chebyshev nodes, and the shipped optimised ones), built from the plant the higher-order "
        "transformation identified, scheduled by tau alone and by (tau, tau'), beside the paper-faithful model. "
        "*Table 2 / paper*: the worst max error over this report's four Table 2 runs divided by the paper's "
        "printed one; *Fig. 10*: the max error on this report's Fig. 10 run, both with the exact estimator "
        f"(computed here in {_g(nm['table1_extended_s'], 2)} s; `benchmarks/hifi_table.py` adds other delays and "
        f"inputs). The (tau, tau') models are built here on {nm['table1_extended_rate_points']} rates instead of "
        "the shipped grid's: A(tau, tau') is affine in tau', so the rate mode has rank 2 and two exact vertices "
        "whatever the grid, and the models are the same to rounding.", "",
        *_table(["model", "states", "vertices", "scheduled by", "Table 2 / paper", "Fig. 10 max error (m)"],
                rows1), "",
    ]
    return lines


def _conformity(n: N) -> list[str]:
    """Section 5: the conformity study, the paper's open question answered from the numbers."""
    if "conformity_study" not in n:
        return []
    from testbed.report.conformity import answer_text

    c = n["conformity_study"]
    fam = [[f["model"], f["profile"], _g(f["curves"]), f"{_g(f['max_rate'][0], 3)} .. {_g(f['max_rate'][1], 3)}",
            f"{_g(f['bandwidth'][0], 3)} .. {_g(f['bandwidth'][1], 3)}",
            f"{_g(f['max_abs_error'][0], 3)} .. {_g(f['max_abs_error'][1], 3)}",
            f"{_g(f['rms_error'][0], 3)} .. {_g(f['rms_error'][1], 3)}",
            f"{_pct(f['relative_error'][0])} .. {_pct(f['relative_error'][1])}", _g(f["exponent"], 3)]
           for f in c["families"]]
    models = list(dict.fromkeys(r["model"] for r in n["conformity"]))
    curves: dict[str, list[dict[str, Any]]] = {}
    for r in n["conformity"]:
        curves.setdefault(r["run"], []).append(r)
    per_curve = []
    for run in sorted(curves, key=lambda k: (curves[k][0]["profile"], curves[k][0]["max_rate"])):
        rs = {r["model"]: r for r in curves[run]}
        first = curves[run][0]
        per_curve.append([first["profile"], _g(first["offset"]), _g(first["amplitude"]), _g(first["omega"], 3),
                          _g(first["max_rate"], 3), _g(first["bandwidth"], 3),
                          *(f"{_g(rs[m]['max_abs_error'], 3)} ({_pct(rs[m]['relative_error'], 2)})" for m in models)])
    return [
        "## 5. Conformity under a varying delay: the paper's open question", "",
        "The paper ends: \"the model conformity under varying delay highly depends on the characteristics of the "
        "delay curve: smooth tau(t) with bounded gradients results better conformity\", and leaves the relationship "
        "to further research. Here every model runs beside the device on each delay curve of "
        + " and ".join(f"`{e['file']}` ({e['runs']} curves: {e['description']})" for e in c["experiments"])
        + ", exact estimator, in the report itself. Max error = max |device - surrogate|, RMS over the run, "
        "relative = max error / peak |x_device|; max |tau'| from the sampled delay; bandwidth = the RMS frequency "
        "sqrt(mean(tau'^2) / var(tau)) (omega for a sine; for a trapezoid, omega in the tables is pi / rise, offset "
        "the base, amplitude the height).", "",
        "**The answer.** " + answer_text(c["summary"]), "",
        *_figure(n, "conformity.png"),
        "Per model and profile family (ranges over the curves; *p*: exponent of max error ~ max|tau'|^p fitted "
        "over the family):", "",
        *_table(["model", "profile", "curves", "max abs(tau') (s/s)", "bandwidth (rad/s)", "max error (m)",
                 "RMS error (m)", "max / peak", "p"], fam), "",
        "Every curve (max error in m, and in % of the peak response):", "",
        *_table(["profile", "offset (s)", "amplitude (s)", "omega (rad/s)", "max abs(tau') (s/s)",
                 "bandwidth (rad/s)", *(f"{m}: max error (m)" for m in models)], per_curve), "",
    ]


def _differences(n: N) -> list[str]:
    m = n["model"]
    return [
        "## What differs from the paper, and why", "",
        "- **The delayed system.** The paper's was a Simulink transport-delay block with a variable-step solver; "
        "the testbed's is MuJoCo's native delay buffer at a fixed step, exact to the tolerance stated in "
        "docs/device.md. The two \"max errors\" therefore measure slightly different references.",
        f"- **The realization and the rank.** Observable canonical form (C, D constant), rank {m['rank']} instead of "
        f"{len(n['singular_values']['paper'])}; singular values, gamma and vertex entries are basis-dependent, "
        "compared above by what is not.",
        "- **The identification criterion.** The paper says \"prediction error/maximum likelihood\"; the testbed "
        f"uses sum |e|^{_g(m['identification']['error_norm'])}"
        + (" with the static gain fixed to the device's measured one" if m["static_gain"] is not None else "")
        + " (docs/transformation.md says why and what it costs).",
        f"- **The grid.** [{_g(n['grid']['lo'])}, {_g(n['grid']['hi'])}] s, the paper's printed "
        f"\"{n['paper']['grid_text']}\" read as a typo (above).",
        "- **Varying delays.** The paper shows Figs. 10 and 11 without numbers; the testbed adds the error norms "
        "and schedules the surrogate by an estimated, not the true, delay.", ""]


# ---------------------------------------------------------------------------------------------------- control

#: the columns of the control table: key of a row, header (with its unit), scale, digits
CONTROL_COLUMNS = (("bounded", "bounded", None, 0), ("decay_rate", "decay rate (1/s)", 1.0, 3),
                   ("settling_time", "settling 2 % (s)", 1.0, 3), ("max_abs_u", "max abs(u) (N)", 1.0, 3),
                   ("rms_u", "RMS u (N)", 1.0, 3), ("energy_generated", "channel energy generated (mJ)", 1e3, 3),
                   ("transparency_force_rel_rms", "felt force vs k x, RMS rel. error (%)", 100.0, 3),
                   ("position_error_rms", "position error vs delay-free, RMS (um)", 1e6, 3),
                   ("static_gain_ratio", "x_end k / F_h", 1.0, 3), ("max_drift", "max drift (mm)", 1e3, 3))


def _control_value(row: Mapping[str, Any], key: str, scale: float | None, digits: int) -> str:
    value = row.get(key)
    if scale is None or value is None:
        return _g(value)
    return _g(scale * value, digits)


def _control_setup(c: N) -> str:
    """The runs of the control section in words, from report.json."""
    conds = "; ".join((x["label"] if x["delay"]["kind"] == "constant" else
                       delay_text(x["delay"])) + f" ({x['estimator']} estimator)"
                      for x in c["conditions"])
    return (f"{input_text(c['input'])}, {_g(c['duration'])} s per run (seed {_g(c['seed'])}), the paper's plant; "
            f"`damping` injects b_c = {_g(c['damping'])} N s/m; `tp` is designed from `{c['design_config']}`. "
            f"Conditions: {conds}")


def control_caption(file: str, n: N) -> str:
    """Captions of the control section's figures."""
    c = n["control"]
    if file == "control_steps.png":
        return (f"Step responses of every local controller on the device at the constant delay "
                f"{_g(c['targets']['settling_tau'])} s ({input_text(c['input'])}, exact estimator; the "
                f"runs of that delay in the control table). Top: device position x (mm; x > 0 in the "
                "direction of the operator's push), with the delay-free response of the same plant without "
                "controller (thick, pale: the transparency reference) and F/k (dashed). Bottom: the motor force u "
                "(N) the controller puts on the handle, m x'' = F_h + u - b x' - F_e(t - tau); u > 0 pushes along "
                "F_h, so a controller that brakes the motion has u of the opposite sign to x'. TDPA's u switches on "
                "and off from one control step to the next while its observer sees the channel generate energy (the "
                "solid band).")
    if file == "control_abscissa.png":
        v, dv = c["verification"], c["damping_verification"]
        lo, hi = c["targets"]["abscissa_range"]
        return (f"Spectral abscissa max Re s (1/s) of the exact delayed loop against the constant delay, from "
                f"its characteristic roots at the {_g(v['delays_checked'])} delays of the TP model's grid and "
                f"the midpoints, {_g(lo)} .. {_g(hi)} s (the design's range): open loop, fixed damping injection "
                f"b_c = {_g(c['damping'])} N s/m "
                f"and the designed tp controller (`{c['design_config']}`), and on [0, 0.14] s the tp wide "
                f"controller of the stabilized grid (`{c['wide']['design_config']}`), beside -alpha = "
                f"{_g(v['certified_abscissa'])} 1/s, the decay rate certified by the LMIs on the TP model. "
                "Negative: the loop is stable and its slowest mode decays as e^(max Re s t); the distance of the "
                "tp curve below -alpha is the LMI's conservatism (and the model's error). Worst tp value "
                f"{_g(v['max_abscissa'], 4)} 1/s at {_g(v['max_abscissa_at'])} s, damping {_g(dv['max_abscissa'], 4)} "
                f"1/s at {_g(dv['max_abscissa_at'])} s.")
    return file


def _scaled(value: float | None, scale: float, digits: int) -> str:
    return "-" if value is None else _g(scale * value, digits)


def _tdpa_text(c: N, label: str, at: Mapping[str, Any], settle_label: str) -> str:
    """One TDPA variant past the margin, in words, from report.json."""
    what = {"tdpa": "The two-port scheme (`tdpa`: Ryu, Artigas and Preusche; an observer and a passivity "
                    "controller at each end of the channel, the remote one slowing the remote contact point)",
            "tdpa one-port": "The one-port observer at the handle (`tdpa one-port`: Hannaford and Ryu; the channel "
                             "and the spring as one port, damping at the handle only)"}[label]
    runs = sorted((r for r in c["past_margin"] if r["controller"] == label), key=lambda r: r["tau"])
    parts = []
    for r in runs:
        text = (f"at {_g(r['tau'])} s over {_g(r['duration'])} s {r['status']}, bounded: {_g(r['bounded'])}, "
                f"envelope decay rate {_g(r['decay_rate'], 3)} 1/s, max |x| {_g(1e3 * r['max_abs_x'], 3)} mm, "
                f"last 2 s peak to peak {_scaled(r['last_2s_peak_to_peak'], 1e6, 3)} um")
        if r.get("final_x") is not None:
            text += f", final x {_g(1e3 * r['final_x'], 4)} mm (F_h / k = {_g(1e3 / c['plant_k'], 4)} mm)"
        if r.get("max_drift") is not None:
            text += f" with a drift of {_g(1e3 * r['max_drift'], 3)} mm"
        parts.append(text)
    felt = at[f"{label}|{settle_label}"]["transparency_force_rel_rms"]
    return (f"{what}: " + "; ".join(parts) + f"; its felt-force error at {settle_label} is {_pct(felt)}.")


def _met(ok: bool) -> str:
    return "met" if ok else "**not met**"


def _control(n: N) -> list[str]:
    """The control section: the designed controller against the targets, beside damping and TDPA."""
    c = n.get("control")
    if not c:
        return []
    rows = []
    for kind in dict.fromkeys(r["controller"] for r in c["rows"]):
        for i, r in enumerate(x for x in c["rows"] if x["controller"] == kind):
            rows.append([f"**{kind}**" if i == 0 else "", r["condition"],
                         *(_control_value(r, key, scale, digits) for key, _, scale, digits in CONTROL_COLUMNS)])
    v, dv, t = c["verification"], c["damping_verification"], c["targets"]
    wide = c["wide"]
    wv = wide["verification"]
    wlo, whi = wide["delay_range"]
    reach, roots = c["largest_stable_delay"], c["rightmost_roots"]
    tau_star = n["delay_margin"]["tau_star"]
    at = {f"{r['controller']}|{r['condition']}": r for r in c["rows"]}
    settle_label = next(x["label"] for x in c["conditions"] if x["delay"].get("value") == t["settling_tau"])
    s_open, s_tp = at[f"none|{settle_label}"]["settling_time"], at[f"tp|{settle_label}"]["settling_time"]
    s_damp = at[f"damping|{settle_label}"]["settling_time"]
    r_tp, r_damp = c["settling_ratio"]["tp"], c["settling_ratio"]["damping"]
    tp_at, damp_at = at[f"tp|{settle_label}"], at[f"damping|{settle_label}"]
    k60, k14 = (f"{x:g}" for x in sorted(float(k) for k in roots))
    lo, hi = t["abscissa_range"]
    gains = c["physical_gains"]
    reach_rows = []
    for key, label, worst in (("open_loop", "none (open loop)", (v["open_loop_max_abscissa"], None)),
                              ("damping", f"damping, b_c = {_g(c['damping'])} N s/m",
                               (dv["max_abscissa"], dv["max_abscissa_at"])),
                              ("tp", "tp (designed)", (v["max_abscissa"], v["max_abscissa_at"])),
                              ("tp_wide", f"tp wide (stabilized grid, b_c = {_g(wide['pre_damping'])} N s/m beside)",
                               (wv["max_abscissa"], wv["max_abscissa_at"]))):
        name = "open_loop" if key == "open_loop" else key
        reach_rows.append([label, _g(worst[0], 4) + ("" if worst[1] is None else f" at {_g(worst[1])} s")
                           + (f" (on [{_g(wlo)}, {_g(whi)}] s)" if key == "tp_wide" else ""),
                           _cx([roots[k60][name]], 4), _cx([roots[k14][name]], 4),
                           (f"> {_g(reach[key])} (stable over the scan)" if reach[key] >= reach["scan_hi_s"]
                            else _g(reach[key], 6)),
                           _g(reach["relative_to_tau_star"][key], 3) if reach[key] < reach["scan_hi_s"] else "-"])
    past_rows = [[r["controller"], _g(r["tau"]), r["status"], _g(r["bounded"]), _g(r["decay_rate"], 3),
                  _g(1e3 * r["max_abs_x"], 3),
                  _g(1e6 * r["last_2s_peak_to_peak"], 3) if r["last_2s_peak_to_peak"] is not None else "-",
                  _g(r["rms_u"], 3), _scaled(r.get("final_x"), 1e3, 4), _scaled(r.get("max_drift"), 1e3, 3)]
                 for r in c["past_margin"]]
    tdpa_text = " ".join(_tdpa_text(c, label, at, settle_label) for label in ("tdpa", "tdpa one-port")
                         if any(r["controller"] == label for r in c["past_margin"]))
    abscissa_ok = v["max_abscissa"] <= t["abscissa"]
    damping_ok = dv["max_abscissa"] <= t["abscissa"]
    lines = [
        "## 6. Control in the loop: the designed TP controller beside damping injection and TDPA", "",
        "A local controller on the device side commands a motor force u on the handle every control step from what "
        "a real device has (measured position and velocity, the operator force, tau_hat): `none`; `damping` "
        "(u = -b_c x'); `tdpa` (time-domain passivity, the two-port scheme: the delayed channel's energy flows "
        "observed at both ends, each side's input energy sent to the other, adaptive damping at the handle and a "
        "slowed remote contact point when a flow turns active); `tdpa one-port` (the channel and the spring observed "
        "as one port at the handle, adaptive damping only); `tp` (u = -sum_r w_r(tau_hat) K_r z, parallel "
        "distributed compensation on the TP "
        f"model's vertices, gains from LMIs certifying the decay rate alpha = {_g(c['certificate']['alpha'])} 1/s "
        f"on every convex combination of the vertices; LMI status {c['certificate']['status']}, solver "
        f"{c['certificate']['solver']}, LMI residual {_g(c['certificate']['lmi_residual'], 2)} re-checked by "
        f"eigenvalues; in physical terms u = -K_x(tau) x - K_v(tau) x' + (K_x / k) F_h with K_x "
        f"in {_g(gains['kx'][0], 4)} .. {_g(gains['kx'][1], 4)} N/m, K_v in {_g(gains['kv'][0], 3)} .. "
        f"{_g(gains['kv'][1], 3)} N s/m). docs/control.md describes each.", "",
        f"**What the design achieves.** Target 1, the exact closed loop's spectral abscissa at most "
        f"{_g(t['abscissa'])} 1/s at every delay in [{_g(lo)}, {_g(hi)}] s: {_met(abscissa_ok)}, its largest value "
        f"over the {_g(v['delays_checked'])} checked delays is {_g(v['max_abscissa'], 4)} 1/s (at "
        f"{_g(v['max_abscissa_at'])} s), against {_g(v['open_loop_max_abscissa'], 3)} 1/s for the open loop; at "
        f"{k60} s the rightmost root moves from {_cx([roots[k60]['open_loop']], 3)} to {_cx([roots[k60]['tp']], 3)} "
        f"1/s (conjugate pairs written with +). Target 2, the step at {_g(t['settling_tau'])} s settling on the "
        f"device in under {_g(t['settling_ratio'])} of the open loop's time: "
        + (f"{_met(r_tp < t['settling_ratio'])}, {_g(s_tp, 3)} s against {_g(s_open, 3)} s (ratio {_g(r_tp, 3)})"
           if r_tp is not None else "not measurable (a run did not settle)")
        + f". It costs a motor force of at most {_g(tp_at['max_abs_u'], 3)} N (RMS {_g(tp_at['rms_u'], 3)} N) for "
        f"the 1 N push. Past the model's range the controller runs the gains of its end: the loop stays stable "
        + (f"over the whole scan to {_g(reach['scan_hi_s'])} s" if reach["tp"] >= reach["scan_hi_s"]
           else f"up to {_g(reach['tp'], 4)} s")
        + f" (abscissa {_cx([roots[k14]['tp']], 3)} 1/s at {k14} s, where the open loop's is "
        f"{_cx([roots[k14]['open_loop']], 3)}), against the open loop's tau* = {_g(reach['open_loop'], 6)} s "
        f"(analytic {_g(tau_star, 6)} s).", "",
        f"**The honest comparison with plain damping injection.** b_c = {_g(c['damping'])} N s/m, one fixed gain and "
        f"no model: target 1 {_met(damping_ok)} (largest abscissa {_g(dv['max_abscissa'], 3)} 1/s at "
        f"{_g(dv['max_abscissa_at'])} s), target 2 "
        + (f"{_met(r_damp < t['settling_ratio'])} ({_g(s_damp, 3)} s, ratio {_g(r_damp, 3)}"
           if r_damp is not None else "not measurable (did not settle")
        + f"), with a smaller force (max {_g(damp_at['max_abs_u'], 3)} N, RMS {_g(damp_at['rms_u'], 3)} N at "
        f"{_g(t['settling_tau'])} s) and a felt-force error of {_pct(damp_at['transparency_force_rel_rms'])} "
        f"against the tp controller's {_pct(tp_at['transparency_force_rel_rms'])}; its stable range ends at "
        f"{_g(reach['damping'], 4)} s ({_g(reach['relative_to_tau_star']['damping'], 3)} tau*), the tp controller's "
        + (f"beyond the scan's {_g(reach['scan_hi_s'])} s" if reach["tp"] >= reach["scan_hi_s"]
           else f"at {_g(reach['tp'], 4)} s")
        + ". So the TP design's gain over damping injection is "
        + ("a faster decay wherever it is scheduled" if v["max_abscissa"] < dv["max_abscissa"]
           else "not a faster decay")
        + f" (worst abscissa {_g(v['max_abscissa'], 3)} against {_g(dv['max_abscissa'], 3)} 1/s) and "
        + ("a wider stable range" if reach["tp"] > reach["damping"] else "not a wider stable range")
        + (", not stability itself, which damping gives on the whole range as well."
           if damping_ok and reach["damping"] > hi else ".")
        + " TDPA keeps the device's side of the channel passive rather than the loop fast. " + tdpa_text, "",
        f"**A TP model past the margin.** The paper's TP model ends at 0.07 s: past tau* the device cannot be "
        f"identified at a fixed delay. `{wide['design_config']}` designs on a stabilized grid instead: the TP model of "
        f"the device pre-stabilized by damping injection b_c = {_g(wide['pre_damping'])} N s/m (stable to "
        f"{_g(reach['damping'], 4)} s), identified at 137 delays of [{_g(wlo)}, {_g(whi)}] s, the controller "
        f"applying that damping beside its scheduled gains. The vertex LMIs have no common Lyapunov function on "
        f"this range, so its certificate alpha = {_g(wide['certificate']['alpha'])} 1/s is gridded (the frozen "
        f"conditions at the model's weights on the grid and midpoints; status {wide['certificate']['status']}). "
        f"The exact closed loop of the real device: stable at all {_g(wv['delays_checked'])} checked delays, worst "
        f"abscissa {_g(wv['max_abscissa'], 4)} 1/s at {_g(wv['max_abscissa_at'])} s (target "
        f"{_g(wv['target'])}: {_met(bool(wv['meets_target']))}), {_cx([roots[k14]['tp_wide']], 3)} 1/s at "
        f"{k14} s; stable up to {_g(reach['tp_wide'], 4)} s ({_g(reach['relative_to_tau_star']['tp_wide'], 3)} "
        f"tau*). Its rows `tp wide` below and in the past-margin table are the same controller on the device.", "",
        "**The comparison** (" + _control_setup(c) + "). Every run on the MuJoCo device, measures from its 1 kHz "
        "trace (docs/control.md):", "",
        *_table(["controller", "delay", *(col[1] for col in CONTROL_COLUMNS)], rows), "",
        "*bounded*: the run completed and the envelope of |x - x_end| over its last 0.1 s window is not above the "
        "first; *decay rate*: slope of the log of that envelope after the step (negative = decaying); *settling*: "
        f"the time after the step from which x stays within {_g(100 * c['settling_band'])} % of the run's own "
        "final value ('-': still outside at the end); *u*: the motor force; *channel energy generated*: the "
        "largest deficit of the energy stored in the delayed channel, integral (F_e(t - tau) x' - k x_r x_r') dt "
        "(x_r the remote contact point: x, less the two-port TDPA's drift); *x_end k / F_h*: the final position "
        "against the wall's static deflection; *max drift*: the two-port's largest x - x_r; *felt "
        "force*: F_e(t - tau) - u, the total force of the device on the hand, against the delay-free environment's "
        "k x(t), RMS error / RMS k x; *position error*: x - x_0, x_0 the delay-free loop's response to the same F_h.",
        "",
        *_figure(n, "control_steps.png"),
        "**Exact verification** (characteristic roots of the linear delayed loop, not the TP model; the largest "
        f"stable constant delay by a scan at {_g(1e3 * reach['scan_step_s'])} ms steps up to "
        f"{_g(reach['scan_hi_s'])} s and bisection):", "",
        *_table(["loop", f"max spectral abscissa on [{_g(lo)}, {_g(hi)}] s (1/s)",
                 f"rightmost root at {k60} s (1/s)", f"rightmost root at {k14} s (1/s)", "largest stable delay (s)",
                 "/ tau*"], reach_rows), "",
        *_figure(n, "control_abscissa.png"),
        "**Past the margin**, constant delays, 20 s each (exact estimator; max |x| and the last 2 s over the whole "
        "run; a run leaving the 1 m bound stops):", "",
        *_table(["controller", "tau (s)", "status", "bounded", "decay rate (1/s)", "max abs(x) (mm)",
                 "last 2 s peak to peak (um)", "RMS u (N)", "final x (mm)", "max drift (mm)"], past_rows), "",
    ]
    return lines


def _stability_maps(n: N) -> list[str]:
    """Where the stability maps are: a shipped sweep of its own, not run by the report."""
    del n
    return [
        "## 7. Stability maps: the device against the exact boundary (a sweep of its own)", "",
        "Not run here: the maps are 800 runs of 2 s (delay x environment stiffness, without and with damping "
        "injection; `benchmarks/bench_points.py` measures their cost), the shipped sweep "
        "`experiments/stability_map.toml`:", "",
        "    testbed run experiments/stability_map.toml --out maps    # all cores; --backend ray on a cluster", "",
        "which writes, beside every point's JSON (its measured decay rate and the exact rightmost root), "
        "`stability_map_map_controller.kind_none.png` and `stability_map_map_controller.kind_damping.png` (the "
        "measured decay rate as a colour map under the exact delay margin tau*(k)) and `stability_map_maps.json`, "
        "and prints the agreement between measured and exact stability on the points not next to the boundary "
        "(the target is 98 %). The figures of that sweep are in the "
        "repository's `docs/` (`stability_map_none.png`, `stability_map_damping.png`; "
        "`docs/running.md` says how they were made).", ""]


def _reproduce(n: N) -> list[str]:
    m, t = n["model"], n["timings"]
    cache = m.get("cache", {})
    cached = [name for name, flag in n.get("section_cache", {}).items() if flag.get("reused")]
    return [
        "## Reproducing this report", "",
        f"`testbed report --out DIR` wrote this. TP model {'built and cached' if cache.get('built') else 'reused'} "
        f"in the cache entry `{cache.get('entry', '-')}`; model hash `{m['content_hash'][:16]}`, settings hash "
        f"`{m['settings_hash'][:16]}` (copies in `tpmodel/`). Every run's recording is under `runs/`: "
        "`testbed plot RUN.rrd --out DIR` draws it, `testbed verify RUN.rrd` re-runs and compares it.", "",
        "Timings of this run (wall-clock): " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()) + ".", "",
        *([f"Restored from the section cache (inputs unchanged): {', '.join(cached)}.", ""] if cached else []),
        "Versions: " + ", ".join(f"{k} {v}" for k, v in n["versions"].items()) + ".", ""]


def network_caption(file: str, n: N) -> str:
    """Captions of the figures of the section "Under a packet network"."""
    own = network_control_caption(file, n)
    if own is not None:
        return own
    w = n["network"]
    if file == "network_surrogates.png":
        return network_models_caption(n)
    exps = {e["name"]: e for e in w["experiments"]}
    if file == "network_ages.png":
        a = w["ages_figure"]
        return (f"The age tau = t - s* of the sample the device holds (solid steps; the timestamp estimate tau_hat "
                f"dashed), run `{a['run']}`: packets every {_g(1e3 * exps['network_loss']['period'])} ms through "
                f"`{a['channel']}` in {a['order']} order. Marks: each arrival at its time and the age it lands "
                "with (circles: applied, from the first physics step at or after it; diamonds: never applied, a "
                "duplicate, a packet overtaken by a newer one or superseded within the step), each loss at its send "
                f"time on a line below the sawtooth. Of {a['sent']} packets {a['applied']} were applied and "
                f"{a['lost']} lost. "
                f"Top: the whole run; bottom: t = {_g(a['zoom'][0])} .. {_g(a['zoom'][1])} s. Between arrivals the "
                "age rises with slope 1; a lost burst is a longer ramp.")
    if file == "network_age_distribution.png":
        d = w["distribution_figure"]
        return ("The configured one-way delay (black: uniform in [20 - J, 20 + J] ms, netem's default jitter), the "
                "delays the channel drew (grey), and the age of the held sample at the control instants after 0.1 s "
                "(blue: netem's order, red: FIFO), one panel per jitter J = "
                + ", ".join(f"{_g(1e3 * j)} ms" for j in d["jitters"]) + " (`experiments/network_jitter.toml`). "
                "The age is not the delay: in netem's order the newest sample wins, so the held one is among the "
                "fastest and ages one period more between arrivals; FIFO holds packets behind slower ones, so "
                "its ages sit near the top of the range.")
    if file == "network_fig11_fifo.png":
        f, e = w["fig11"], exps["network_fig11_fifo"]
        return (f"Like Fig. 11, with the same range of delays as packets: each one-way delay uniform in "
                f"[{_g(1e3 * f['range'][0])}, {_g(1e3 * f['range'][1])}) ms (`{f['channel']}`), FIFO order, "
                f"{input_text(e['input'])}, {_g(e['duration'])} s (`{e['file']}`). Top: device (thick) and TP "
                "surrogate (dashed) (mm); middle: error = device - surrogate (um; % of the peak |x| on the right); "
                "bottom: the age tau of the held sample over the run, zoomed, and tau_hat - tau. "
                f"tau_hat was clamped into the model's domain at {f['fifo_clamped']} control steps.")
    return file


#: the headers of the columns of the section's table
NETWORK_COLUMNS = ("channel (netem words, or the formula)", "order", "sent", "lost", "not applied",
                   "age min .. max (ms)", "age mean (ms)", "max error (m)", "max / peak", "x constant delay")
"""(ages and errors after the start-up, ``report.json["network"]["warmup"]``)"""


def _network_row(r: Mapping[str, Any]) -> list[str]:
    age = r["age"]
    return [f"`{r['channel']}`" if r["kind"] == "network" else r["channel"], _g(r["order"]), _g(r["sent"]),
            _g(r["lost"]), _g(r["not_applied"]), f"{1e3 * age['min']:.3g} .. {1e3 * age['max']:.3g}",
            f"{1e3 * age['mean']:.3g}", _g(r["max_abs_error"], 3), _pct(r["max_relative"]),
            _g(r["ratio_to_constant"], 3)]


def _network(n: N) -> list[str]:
    """The section "Under a packet network": the paper's model under packets."""
    w = n.get("network")
    if not w:
        return []
    rows = w["rows"]
    by: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["experiment"], []).append(r)
    table = []
    labels = {"reference": "reference", "network_jitter": "jitter", "network_loss": "loss",
              "network_fig11_fifo": "Fig. 11 as packets", "fig11_random_delay": "Fig. 11"}
    for key, label in labels.items():
        for i, r in enumerate(by.get(key, [])):
            table.append([f"**{label}**" if i == 0 else "", *_network_row(r)])
    packets = [r for r in rows if r["kind"] == "network"]
    worst = max(packets, key=lambda r: r["ratio_to_constant"] or 0.0)
    f = w["fig11"]
    ref = w["reference"]
    return [
        "## Under a packet network", "",
        "A network is not a formula: the remote side's force samples travel as packets, one every period, each with "
        "its own delay; some are lost (in bursts), some overtake others. The device holds the sample with the "
        "newest send stamp until a newer one lands, from the first physics step at or after its arrival, so the "
        "delay it lives with, tau = t - s*, is the age of the held sample: a sawtooth, slope 1 between arrivals "
        "(`docs/network.md`). The channels below are written in Linux netem's words; the paper's TP surrogate runs "
        "beside the device, scheduled by the timestamp estimate of the age, and its error is compared with its "
        f"error at the constant delay {_g(ref['delay'])} s (the channels' one-way delay) on the same input.", "",
        *_figure(n, "network_ages.png"),
        *_figure(n, "network_age_distribution.png"),
        *_figure(n, "network_fig11_fifo.png"),
        "**The paper's model under each channel** (2 Hz square wave of 1 N, 4 s; error = device - surrogate, its "
        f"max after t = {_g(w['warmup'])} s; *not applied*: duplicates, packets overtaken by a newer one and packets "
        "superseded within a physics step; *x constant delay*: that max error over the reference's):", "",
        *_table(["", *NETWORK_COLUMNS], table), "",
        f"- The errors are taken after {_g(w['warmup'])} s: before the first packet lands the device holds the "
        "remote side at rest (0 N; the age is counted from t = 0, a delay rising with slope 1 from 0), which no "
        "model identified at fixed delays represents. Over the whole run (the `max_abs_error_whole_run` of each "
        "row in `report.json`) that start-up dominates the milder channels.",
        "- Even the channel without jitter or loss costs the model more than the constant delay: the remote force "
        "reaches the device sampled and held for a packet period (half a period more delay on average than the "
        "continuous force the model was identified on).",
        f"- The worst channel here, `{worst['channel']}` ({_g(worst['order'])} order), costs the paper's model "
        f"{_g(worst['ratio_to_constant'], 3)} times its error at the constant delay ({_g(worst['max_abs_error'], 3)} "
        f"against {_g(ref['max_abs_error'], 3)} m): the sawtooth and the bursts are delays the model was never "
        "identified under, and its timestamp estimate follows every tooth.",
        f"- Fig. 11's per-step random delay is not a network: under it the applied sample jumps back and forth in "
        "time every step, which no receiver does. With the same range of delays as packets in FIFO order the age is "
        f"a sawtooth again; the paper's model misses the device by {_g(f['fifo_max_error'], 3)} m there, against "
        f"{_g(f['random_max_error'], 3)} m under the per-step draw.",
        "", "**Clocks and the delay estimate** (the timestamp estimate alone, no physics, 4 s; tau_hat - tau after "
        f"{_g(w['warmup'])} s): the device reads the held sample's age through its own clock, so an offset between "
        "the clocks biases it by that offset; NTP's offset estimate from the round trips (the exchange with the least "
        "round trip among the last 8) removes it, up to half the path asymmetry.", "",
        *_table(["case", "way back", "way forward", "remote clock offset (ms)", "sync", "tau_hat - tau mean (ms)",
                 "max abs (ms)", "half the asymmetry (ms)"],
                [[c["case"], f"`{c['back']}`", f"`{c['forward']}`", _g(1e3 * c["remote_clock_offset"]), c["sync"],
                  f"{1e3 * c['mean']:.3g}", f"{1e3 * c['max_abs']:.3g}", _g(1e3 * c["half_asymmetry"])]
                 for c in w["clocks"]]), "",
        "- The surrogates that follow the packets (the held sample's stamp and the arrivals, per "
        "control step, are in every recording: `packet_stamp`, `packet_arrival`) and the controllers under these "
        "channels are in the sections that follow.", ""]


def network_models_caption(n: N) -> str:
    """The caption of the surrogates' figure under packet channels."""
    study = n["network"]["surrogates_study"]
    e, target = study["experiment"], study["targets"]["max_abs_error"]
    return (f"Each surrogate's largest |device - surrogate| over the {e['runs']} runs of `{e['file']}` ("
            f"{input_text(e['input'])}, {_g(e['duration'])} s, the {e['estimator']} estimator), per channel "
            "(FIFO netem, one packet per 1 ms control step, Gilbert-Elliott bursts), against the channel's jitter "
            "(left) and mean loss (right); black bars: the white-box floor of the network structure (the true plant, "
            "the same nodes and re-mapping), labelled with the channel's mean one-way delay; dashed: the target "
            f"{_g(target)} m of the network model.")


def _constant_margin(c: Mapping[str, Any]) -> str:
    """The certified loop's constant-delay margin beside the certificate, as the control section scanned it."""
    margin, top = c.get("constant_delay_margin"), c.get("constant_delay_margin_scanned_to")
    if margin is None:
        return ""
    if top is not None and margin >= top:
        return f"; at constant delays the same loop is stable at every delay scanned, up to {_g(top)} s"
    return f"; the same loop's largest stable constant delay: {_g(margin)} s"


def _network_models(n: N) -> list[str]:
    """The surrogates beside the device under packet channels and the network certificate."""
    w = n.get("network") or {}
    rows, study, c = w.get("surrogates"), w.get("surrogates_study"), w.get("certificate")
    if not rows or not study:
        return []
    s, e, t = study["summary"], study["experiment"], study["targets"]
    table = [[r["model"], f"`{r['channel']}`", _g(r["max_abs_error"], 3), _g(r["rms_error"], 3), _g(r["floor"], 3),
              _g(r["ratio_to_floor"], 4), _g(r["clamped"])] for r in rows]
    out = [
        "### The surrogates beside the device under packet channels", "",
        "The network surrogate (`experiments/network_transform.toml`, `docs/network-surrogate.md`) knows what a "
        "packet does to the delay line: between arrivals the held sample does not move, at an arrival the window "
        "shortens and the state is re-mapped onto it. It runs beside the MuJoCo device driven by the receiver's own "
        "knowledge (the send stamp of each applied packet and its arrival, the age through the timestamp estimator; "
        "no true delay). The paper's, the higher-order (`hifi`) and the rate-aware (`rate`) models and the "
        f"white-box floor are replayed beside the same runs (`{e['file']}`, {e['runs']} runs; "
        "`python benchmarks/network_surrogates.py --device` reruns the table).", "",
        *_figure(n, "network_surrogates.png"),
        *_table(["model", "channel", "max error (m)", "RMS (m)", "floor (m)", "/ floor", "clamped steps"], table), "",
        f"- The network surrogate's largest error over every channel and seed: {_g(s['max_abs_error'], 3)} m "
        f"(target {_g(t['max_abs_error'])} m: {'met' if s['max_abs_error'] <= t['max_abs_error'] else 'not met'}); "
        f"at most {_g(s['ratio_to_floor'], 5)} times the white-box floor (target {_g(t['ratio_to_floor'])}: "
        f"{'met' if s['ratio_to_floor'] <= t['ratio_to_floor'] else 'not met'}); the best of today's models is at "
        f"least {_g(s['gain_over_best_today'], 3)} times worse on every channel (target "
        f"{_g(t['gain_over_best_today'])}: "
        f"{'met' if s['gain_over_best_today'] >= t['gain_over_best_today'] else 'not met'}).",
        "- Today's models read the sawtooth of the age as a fast-moving delay: "
        + ", ".join(f"{name} {_g(lo, 2)} to {_g(hi, 2)} m" for name, (lo, hi) in s["today"].items()) + ".", ""]
    inside = w.get("surrogates_in_experiments") or []
    if inside:
        pairs = [(r, next((p for p in inside if p["model"] == "paper" and p["channel"] == r["channel"]
                           and p["experiment"] == r["experiment"]), None)) for r in inside if r["model"] == "network"]
        out += ["**The network surrogate in the section's packet experiments** (the runs of the table above, 2 Hz "
                "square wave, 4 s, netem's order and FIFO; replayed beside them; errors over the whole run):", "",
                *_table(["experiment", "channel", "paper's model: max error (m)", "network: max error (m)",
                         "network: RMS (m)"],
                        [[r["experiment"], f"`{r['channel']}`", _g(p["max_abs_error"], 3) if p else "-",
                          _g(r["max_abs_error"], 3), _g(r["rms_error"], 3)] for r, p in pairs]), ""]
    if c:
        dev = c["device"]
        out += [
            "### The certificate under the network", "",
            f"The shipped design's exact delayed closed loop is **{c['status']}** for every delay signal tau(t) in "
            f"[{_g(c['tau_lo'])}, {_g(c['tau_hi'])}] s with rate at most {_g(c['rate_bound'])} (the sawtooth of a "
            f"packet channel), with |tau_hat - tau| <= {_g(1e3 * c['epsilon'])} ms (Lyapunov-Krasovskii LMIs, "
            f"`testbed certify`; design range [{_g(c['design_range'][0])}, {_g(c['design_range'][1])}] s"
            + (f"; the largest tau_hi certified inside it: {_g(c['largest_tau_hi'])} s" if c["largest_tau_hi"]
               else "")
            + _constant_margin(c)
            + "). Where it is conservative: `docs/control.md`. On the device under the worst packet "
            f"channels inside that range ({_g(c['device_duration'])} s each, the age judged from the first "
            "arrival on):", "",
            *_table(["channel", "netem", "order", "age (ms)", "in the class", "bounded", "decay rate (1/s)"],
                    [[r["signal"], f"`{r['netem']}`" + (f" every {_g(1e3 * r['period'])} ms" if r.get("period")
                                                        else ""), r["order"],
                      f"{1e3 * r['tau_min']:.3g} .. {1e3 * r['tau_max']:.3g}", _g(r["in_class"]), _g(r["bounded"]),
                      _g(r["decay_rate"], 3)] for r in dev]), "",
            f"- {'Every' if c['device_passed'] else 'Not every'} run stays bounded and decays inside the certified "
            "class.", ""]
    return out


def network_control_caption(file: str, n: N) -> str | None:
    """The caption of the deadband's figure (``testbed.report.network_control``), None for another
    file."""
    if file != "network_deadband.png":
        return None

    s = n["network"]["deadband_setup"]
    return (f"The perceptual deadband's trade-off (`{s['file']}`): one point per Weber fraction k, the packets "
            f"sent as a share of the {s['samples']} samples of the full stream against the felt-force error "
            "RMS(F - F_ref) / RMS(F_ref), F_ref the same run without the deadband (the same channel and seed); "
            f"`{s['channel']}` in {s['order']} order, {input_text(s['input'])}, {s['duration']:g} s. The dashed "
            "line is the published reduction of 1-DoF studies (Hinterseer et al. 2008), a reference and not a "
            "target. At k = 0 the error is that of the channel alone: the packets sent take the channel's draws "
            "in sending order (as netem does), so a different set of packets meets different delays and losses.")


def _network_control(n: N) -> list[str]:
    """The deadband's trade-off and the controllers under the channel
    (``testbed.report.network_control``), after the network section; empty when the numbers lack them."""
    w = n.get("network") or {}
    if "deadband" not in w or "controllers" not in w:
        return []
    band = [[_g(r["k"]), _g(r["packets_sent"]), _g(r["packets_applied"]), _pct(r["rate_reduction"]),
             _pct(r["force_rel_rms"]), _g(r["force_max_abs_diff"], 3)] for r in w["deadband"]]
    control = [[r["controller"], f"`{r['channel']}`", _g(r["bounded"]), _g(r["decay_rate"], 3),
                _g(r["settling_time"], 3), _pct(r["force_rel_rms"]), _g(None if r["energy_generated"] is None
                                                                          else 1e3 * r["energy_generated"], 3),
                _g(r["packets_sent"]), _g(None if r["max_drift"] is None else 1e3 * r["max_drift"], 3)]
               for r in w["controllers"]]
    s = w["controllers_setup"]
    return [
        "### The perceptual deadband", "",
        "The sender sends a force sample only when it differs from the last one sent by more than the Weber "
        "fraction k of it (Hinterseer, Steinbach et al.; the data reduction of IEEE 1918.1.1's haptic codecs), with "
        "an absolute floor and a longest interval between packets; the receiver holds (`docs/network.md`).", "",
        *_figure(n, "network_deadband.png"),
        *_table(["k", "packets sent", "applied", "rate reduction", "felt-force error (RMS)", "max |F - F_ref| (N)"],
                band), "",
        f"Published (a reference, not a target): up to about {100 * w['deadband_setup']['published_reduction']:g} % "
        "fewer packets in 1-DoF studies at k of 5 to 20 %.", "",
        "### Controllers under the channel", "",
        f"Every shipped controller on a 1 N step at 0.1 s under packets ({', '.join(f'`{f}`' for f in s['files'])}, "
        f"here {_g(s['duration'])} s each to keep the report short; the files run {_g(s['shipped_duration'])} s). "
        "TDPA's energy counters travel inside the force packets; the TP controller is scheduled by the age of the "
        "held sample. *felt-force error*: RMS(F_felt - k x) / RMS(k x); *energy generated*: the most the channel "
        "gave out beyond what was put in; *drift*: the two-port scheme's lag of the remote contact point.", "",
        *_table(["controller", "channel", "bounded", "decay rate (1/s)", "settling 2 % (s)", "felt-force error",
                 "channel energy generated (mJ)", "packets sent", "max drift (mm)"], control), ""]


def _zwidth(n: N) -> list[str]:
    from testbed.report import zwidth

    return zwidth.markdown(n)


def _servo(n: N) -> list[str]:
    from testbed.report import servo

    return servo.markdown(n)


def _frontier(n: N) -> list[str]:
    from testbed.report import frontier

    return frontier.markdown(n)


def _workspace(n: N) -> list[str]:
    from testbed.report import workspace

    lines = workspace.markdown(n)
    return [*lines, *_figure(n, workspace.FIGURE)] if lines else []


def render(n: N) -> str:
    """The whole ``report.md`` from the numbers of ``report.json``."""
    lines = [*_intro(n), *_summary(n), *_new_summary(n), *_experiments(n), *_fig4(n), *_transformation(n),
             *_vertices(n), *_table2(n), *_varying(n), *_new_models(n), *_conformity(n), *_control(n),
             *_stability_maps(n), *_network(n), *_network_models(n), *_network_control(n), *_zwidth(n),
             *_servo(n), *_frontier(n), *_workspace(n), *_differences(n),
             *_reproduce(n)]
    return "\n".join(lines)
