"""``testbed report``, the main job: files, the paper's order, numbers against the paper's printed values and
the physics, and report.md rendered from report.json alone. Timing is a benchmark (``benchmarks/``), not a test."""

import copy
import itertools
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from testbed.config.load import shipped_experiment
from testbed.report import paper
from testbed.report.job import build
from testbed.report.markdown import render
from testbed.report.report import exact_response, system_facts

#: one worker builds the report (the module-scoped fixture) and runs all of this module (pyproject: --dist
#: loadgroup); without the group each xdist worker would build its own copy
pytestmark = pytest.mark.xdist_group("report")

FIGURES = ("fig4_step_delays.png", "fig5_poles.png", "singular_values.png", "fig6_weights_exact.png",
           "fig7_weights_truncated.png", "vertex_frequency_responses.png", "fig9_constant_delay.png",
           "fig10_sine_delay.png", "fig11_random_delay.png")
#: the new models' and the conformity study's figures, after the paper's
#: the control section's figures, after the new models' and the conformity study's
CONTROL_FIGURES = ("control_steps.png", "control_abscissa.png")
#: the section "Under a packet network", after the control section
NETWORK_FIGURES = ("network_ages.png", "network_age_distribution.png", "network_fig11_fifo.png")
NEW_FIGURES = ("fig9_constant_delay_hifi.png", "fig10_sine_delay_rate.png", "rate_model_weights_tau.png",
               "rate_model_weights_rate.png", "rate_model_singular_values_modes.png", "conformity.png")
#: the paper's Table 2, typed from the paper: delay (s) -> (L2 error, max error) (m)
PRINTED = {0.01375: (2.6279e-5, 9.8521e-7), 0.02941: (4.0380e-5, 5.9765e-6),
           0.04752: (4.3281e-5, 1.0500e-5), 0.06393: (1.0851e-4, 1.3048e-5)}
#: the delay margin of m = 1, b = 100, k = 2000: omega_c^2 = (sqrt(b^4 + 4 m^2 k^2) - b^2) / (2 m^2) and
#: tau* = acos((m omega_c^2) / k) / omega_c, evaluated by hand
_WC = math.sqrt((math.sqrt(100.0**4 + 4 * 2000.0**2) - 100.0**2) / 2)
TAU_STAR = math.acos(_WC**2 / 2000.0) / _WC


@pytest.fixture(scope="module")
def report(paper_transform, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    said, stages = [], []
    numbers = build(out, say=said.append, progress=lambda stage, done, total: stages.append((stage, done, total)))
    return out, numbers, said, stages


def test_files_and_progress(report, paper_transform):
    out, numbers, said, stages = report
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for exp in ("fig4_step_delays", "table2_constant", "fig10_sine_delay", "fig11_random_delay"):
        assert list((out / "runs" / exp).glob("*.rrd")), exp
    assert (out / "tpmodel" / "tpmodel.npz").is_file() and (out / "tpmodel" / "tpmodel_exact.json").is_file()
    assert not list(out.rglob(".*.tmp"))
    # the session's model was in the cache: reused, and the report says so with the entry
    entry = str(paper_transform[1].parent)
    assert numbers["model"]["cache"] == {"entry": entry, "built": False}
    assert any("reused from the cache" in line and entry in line for line in said)
    # the runs drove the progress callback: 6 + 4 + 1 + 1 runs, each experiment counted to its end
    assert ("fig4_step_delays", 6, 6) in stages and ("table2_constant", 4, 4) in stages


def test_figures_in_the_papers_order_with_captions(report):
    out, numbers, _, _ = report
    text = (out / "report.md").read_text()
    positions = [text.index(f"]({name})") for name in (*FIGURES, *NEW_FIGURES, *CONTROL_FIGURES, *NETWORK_FIGURES)]
    assert positions == sorted(positions)
    for fig in numbers["figures"]:
        assert len(fig["caption"]) > 80, fig["file"]
    for name in ("fig9_constant_delay.png", "fig10_sine_delay.png", "fig11_random_delay.png"):
        caption = next(f["caption"] for f in numbers["figures"] if f["file"] == name)
        assert "device - surrogate" in caption, name


def test_table2_beside_the_papers_printed_numbers(report):
    _, numbers, _, _ = report
    # the paper's Table 2, typed from the paper
    printed = {0.01375: (2.6279e-5, 9.8521e-7), 0.02941: (4.0380e-5, 5.9765e-6),
               0.04752: (4.3281e-5, 1.0500e-5), 0.06393: (1.0851e-4, 1.3048e-5)}
    assert [row["tau"] for row in numbers["table2"]] == list(printed)
    for row in numbers["table2"]:
        assert (row["paper_l2_error"], row["paper_max_error"]) == printed[row["tau"]]
        assert row["max_abs_error"] < row["paper_max_error"]  # the claim of the docs: below the paper's max error
        assert 0 < row["max_relative"] < 0.05  # a surrogate within a few percent of the response
    # a 1 N step into k = 2000 N/m: every run's peak response is at least the static 0.5 mm
    assert all(row["peak_response"] >= 0.5e-3 * (1 - 1e-9) for row in numbers["table2"])


def test_table2_lookup_by_the_experiments_own_delay():
    assert paper.table2_row(0.04752) == (4.3281e-5, 1.0500e-5)
    assert paper.table2_row(0.04752 + 4e-6) == (4.3281e-5, 1.0500e-5)  # within half the printed digit
    assert paper.table2_row(0.01 + 0.00375) == (2.6279e-5, 9.8521e-7)  # 0.013749999999999998 in binary
    assert paper.table2_row(0.0476) is None
    assert paper.table2_row(0.05) is None


def test_fig4_past_the_margin(report):
    _, numbers, _, _ = report
    assert numbers["delay_margin"]["tau_star"] == pytest.approx(TAU_STAR, rel=1e-9)
    for row in numbers["fig4"]:
        past = row["tau"] > TAU_STAR
        assert row["past_margin"] == past
        assert (row["growth_rate"] > 0) == past  # the rightmost root crosses at tau*
        if past:  # no final value: step metrics undefined
            assert row["overshoot_percent"] is None and row["settling_time"] is None
    first = numbers["fig4"][0]
    assert first["tau"] == 0 and first["overshoot_percent"] == 0  # overdamped without delay (poles -27.6, -72.4)


def test_system_facts_of_the_mass_spring_damper():
    # paper section 6.1: x = [x', x], A = [[-b, -k], [1, 0]] (m = 1), B = [1, 0], C = [0, 1]
    facts = system_facts([[-100.0, -2000.0], [1.0, 0.0]], [[1.0], [0.0]], [[0.0, 1.0]], [[0.0]],
                         omega=(0.0, 10.0, 1000.0))
    roots = sorted([-50 + math.sqrt(500.0), -50 - math.sqrt(500.0)], reverse=True)  # s^2 + 100 s + 2000 = 0
    np.testing.assert_allclose([p[0] for p in facts["poles"]], roots, rtol=1e-12)
    assert [p[1] for p in facts["poles"]] == [0.0, 0.0]
    assert facts["static_gain"] == pytest.approx(1 / 2000, rel=1e-12) and facts["stable"]
    expected = [1 / abs(2000 - w * w + 100j * w) for w in (0.0, 10.0, 1000.0)]
    np.testing.assert_allclose(facts["magnitude"], expected, rtol=1e-12)


def test_exact_response_of_the_delayed_loop():
    plant = {"m": 1.0, "b": 100.0, "k": 2000.0}
    # at the crossing frequency of the margin the denominator vanishes: |G| is unbounded at tau*
    assert abs(exact_response(plant, TAU_STAR, np.array([_WC]))[0]) > 1e6
    # without delay: 1 / (k - m w^2 + j b w)
    assert exact_response(plant, 0.0, np.array([30.0]))[0] == pytest.approx(1 / (2000 - 900 + 3000j), rel=1e-14)


def test_vertices_of_the_paper_by_hand(report):
    _, numbers, _, _ = report
    S1 = paper.VERTICES[0]
    (a, b, b1), (c, d, b2) = S1
    tr, det = a + d, a * d - b * c
    disc = complex(tr * tr - 4 * det) ** 0.5
    hand = sorted([(tr + disc) / 2, (tr - disc) / 2], key=lambda s: -s.imag)
    got = [complex(*p) for p in numbers["vertex_systems"]["paper"][0]["poles"]]
    np.testing.assert_allclose(got, hand, rtol=1e-12)
    # -C A^-1 B with C = [1, 0]: -(d b1 - b b2) / det
    assert numbers["vertex_systems"]["paper"][0]["static_gain"] == pytest.approx(-(d * b1 - b * b2) / det, rel=1e-12)


def _decimals(text: str) -> set[str]:
    """Decimal numbers (with a point or an exponent) in ``text``, outside words, versions and paths."""
    pattern = r"(?<![\w.\-/])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w.]*\w)"
    return {t for t in re.findall(pattern, text) if "." in t or "e" in t}


def _json_texts(value, out: set[str]) -> None:
    """Every number of report.json in every format the markdown uses, and the decimals of its strings."""
    if isinstance(value, dict):
        for key, v in value.items():
            if key != "caption":  # captions are rendered text: their numbers must come from elsewhere
                _json_texts(v, out)
    elif isinstance(value, list):
        for v in value:
            _json_texts(v, out)
    elif isinstance(value, bool) or value is None:
        return
    elif isinstance(value, (int, float)):
        for scale in (1, 100, 1e3, 1e6, 0.5, 1 / math.pi):
            x = value * scale
            out.update(f"{x:.{d}g}" for d in range(1, 11))
            out.update(f"{x:.{d}f}" for d in (2, 3))
            out.update(f"{-x:.{d}g}" for d in range(1, 11))
    elif isinstance(value, str):
        out.update(_decimals(value))


def test_every_number_of_the_markdown_comes_from_the_json(report):
    out, _, _, _ = report
    text = (out / "report.md").read_text()
    numbers = json.loads((out / "report.json").read_text())
    known: set[str] = set()
    _json_texts(numbers, known)
    for ref in numbers["figures"]:  # the figures' numbers in captions are formatted from the same numbers
        known.update(_decimals(ref["paper"]))
    stray = sorted(_decimals(text) - known)
    assert not stray, stray


def test_a_ratio_above_the_paper_is_flagged_and_explained(report):
    out, _, _, _ = report
    numbers = json.loads((out / "report.json").read_text())
    changed = copy.deepcopy(numbers)
    for row in changed["table2"]:
        row["l2_ratio"], row["max_ratio"] = 0.5, 0.5
    changed["table2"][1]["max_ratio"] = 1.25
    text = render(changed)
    assert "**1.250** (above)" in text
    assert f"the max error at tau = {changed['table2'][1]['tau']:g} s (ratio 1.25)" in text
    for row in changed["table2"]:
        row["max_ratio"] = 0.5
    assert "Above the paper" not in render(changed)


# ------------------------------------------------------------------------------- the new models


def _toml(name):
    with open(shipped_experiment(name), "rb") as f:
        return tomllib.load(f)


def test_new_figures_and_captions(report):
    out, numbers, _, _ = report
    captions = {f["file"]: f["caption"] for f in numbers["figures"]}
    for name in NEW_FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(captions[name]) > 80, name
    assert "device - surrogate" in captions["fig10_sine_delay_rate.png"]
    for exp in ("table2_constant_hifi", "fig10_sine_delay_rate", "fig10_sine_delay_rate_exact"):
        assert list((out / "runs" / exp).glob("*.rrd")), exp
    from testbed.tp import tpmodel

    rate = tpmodel.load(out / "tpmodel_rate")  # the structured models' files beside the paper's
    assert hasattr(rate, "rate_grid") and rate.n_vertices == 4 and tpmodel.load(out / "tpmodel_hifi").states == 8


def test_new_models_facts(report):
    _, numbers, _, _ = report
    models = {m["transform_file"]: m for m in numbers["new_models"]["models"]}
    paper_model = models["experiments/paper_transform.toml"]
    assert (paper_model["states"], paper_model["vertices"]) == (2, 3)  # the paper's model stays as it was
    hifi, rate = models["experiments/hifi_transform.toml"], models["experiments/rate_transform.toml"]
    # 6 collocation nodes after s = 0 in the transform files + velocity and position
    nodes = _toml("hifi_transform.toml")["transform"]["nodes"]
    assert hifi["states"] == rate["states"] == len(nodes) - 1 + 2 == 8
    assert (hifi["vertices"], rate["vertices"]) == (2, 4) and rate["rank"] == [2, 2]
    assert hifi["scheduled_by"] == "tau" and rate["scheduled_by"] == "tau, tau'"
    for m in models.values():  # the build time is the one the model JSON recorded
        assert m["build_s"] > 0 and m["timings"]
    assert rate["build_s"] == pytest.approx(rate["timings"]["identification_s"] + rate["timings"]["transform_s"])


def test_hifi_table2_by_the_experiments_own_delays(report):
    _, numbers, _, _ = report
    rows = numbers["new_models"]["table2_hifi"]
    assert [r["tau"] for r in rows] == _toml("table2_constant_hifi.toml")["sweep"]["delay.value"]
    for r in rows:
        printed = PRINTED[r["tau"]][1]
        assert r["paper_max_error"] == printed and r["target_max_error"] == pytest.approx(printed / 10)
        assert r["max_abs_error"] <= printed / 10  # the target: one tenth of the paper's, 8 states
        assert r["ratio_to_target"] == pytest.approx(r["max_abs_error"] / (printed / 10))
        ours = next(p for p in numbers["table2"] if p["tau"] == r["tau"])
        assert r["paper_model_max_error"] == ours["max_abs_error"] > r["max_abs_error"]


def test_fig10_with_the_rate_model_meets_the_targets(report):
    _, numbers, _, _ = report
    f10 = numbers["new_models"]["fig10_rate"]
    assert f10["fig10_sine_delay_rate_exact"]["max_abs_error"] <= 2.4e-5  # the target, exact estimator
    assert f10["fig10_sine_delay_rate"]["max_abs_error"] <= 3e-5  # the target, timestamp estimator
    assert f10["fig10_sine_delay"] == numbers["varying_delay"]["fig10_sine_delay"]  # the paper model beside
    d = f10["fig10_sine_delay_rate_exact"]["tau_hat_minus_tau"]
    assert d["min"] == d["max"] == 0.0  # the exact run is scheduled by the true delay
    # the delay of the runs: 0.03 +- 0.025 s
    assert f10["fig10_sine_delay_rate"]["delay"]["min"] == pytest.approx(0.005, abs=1e-6)
    assert f10["fig10_sine_delay_rate"]["delay"]["max"] == pytest.approx(0.055, abs=1e-6)


def test_table1_extended_agrees_with_the_runs(report):
    _, numbers, _, _ = report
    nm = numbers["new_models"]
    rows = {(r["model"], r["scheduled_by"]): r for r in nm["table1_extended"]}
    shipped = [r for r in nm["table1_extended"] if "shipped" in r["model"]]
    assert {r["vertices"] for r in shipped} == {2, 4} and {r["states"] for r in shipped} == {8}
    tau_only = next(r for r in shipped if r["scheduled_by"] == "tau")
    rate = next(r for r in shipped if r["scheduled_by"] == "tau, tau'")
    # computed by the surrogate alone on the paper runs' device traces; the runs below by the runner
    assert tau_only["table2_ratio"] == pytest.approx(max(r["max_ratio"] for r in nm["table2_hifi"]), rel=1e-6)
    exact = nm["fig10_rate"]["fig10_sine_delay_rate_exact"]["max_abs_error"]
    assert rate["fig10_max_error"] == pytest.approx(exact, rel=1e-3)
    paper_row = rows[("paper (OE, CNO)", "tau")]
    assert paper_row["table2_ratio"] == pytest.approx(max(r["max_ratio"] for r in numbers["table2"]), rel=1e-9)
    # with tau alone no order gets below the frozen-delay floor on Fig. 10; with the rate every order >= 5 does
    floor = min(r["fig10_max_error"] for r in nm["table1_extended"] if r["scheduled_by"] == "tau")
    assert all(r["fig10_max_error"] < floor for r in nm["table1_extended"]
               if r["scheduled_by"] == "tau, tau'" and r["states"] >= 5)


def test_a_rate_model_does_not_depend_on_the_rate_grids_density():
    """Table 1 extended builds its (tau, tau') models on 3 rates: A is affine in tau', so the vertices are
    those of the shipped 11-rate grid (to rounding)."""
    from testbed.report.new_models import TABLE1_RATE_POINTS
    from testbed.tp import structured, transform

    plant = structured.PlantEstimate(1.0, 100.0, 2000.0)
    fit = structured.PlantFit(plant, plant, 0.0, 0.0, 0, ())
    built = [structured.build(transform.config_from_mapping(
        {"transform": {"kind": "structured", "points": 101, "rate_points": points}}, "t.toml"), plant_fit=fit)
        for points in (TABLE1_RATE_POINTS, _toml("rate_transform.toml")["transform"]["rate_points"])]
    scale = np.max(np.abs(built[1].vertices))
    np.testing.assert_allclose(built[0].vertices, built[1].vertices, rtol=0, atol=1e-12 * scale)
    for tau, rate in ((0.003, -0.4), (0.031, 0.07), (0.069, 0.45)):
        np.testing.assert_allclose(built[0].system(tau, rate)[0], built[1].system(tau, rate)[0], rtol=0,
                                   atol=1e-12 * scale)


# ------------------------------------------------------------------------------------ the conformity study

KEYS = {"model", "profile", "offset", "amplitude", "omega", "max_rate", "max_abs_error", "rms_error"}


def test_conformity_rows_against_the_delay_curves(report):
    _, numbers, _, _ = report
    rows = numbers["conformity"]
    models = list(dict.fromkeys(r["model"] for r in rows))
    assert len(models) == 3 and all(KEYS <= set(r) for r in rows)
    sine, trap = _toml("conformity_sine.toml")["sweep"], _toml("conformity_trapezoid.toml")["sweep"]
    # sine: max |tau'| = amplitude omega; raised-cosine trapezoid: height pi / (2 rise), reached mid-rise
    expected_sine = sorted(a * w for a, w, _ in itertools.product(sine["delay.amplitude"], sine["delay.omega"],
                                                                  sine["delay.offset"]))
    expected_trap = sorted(h * math.pi / (2 * r) for h, r in itertools.product(trap["delay.height"],
                                                                              trap["delay.rise"]))
    for model in models:
        got_sine = sorted(r["max_rate"] for r in rows if r["model"] == model and r["profile"] == "sine")
        got_trap = sorted(r["max_rate"] for r in rows if r["model"] == model and r["profile"] == "trapezoid")
        np.testing.assert_allclose(got_sine, expected_sine, rtol=2e-4)  # sampled at 1 kHz
        np.testing.assert_allclose(got_trap, expected_trap, rtol=2e-4)
        for r in rows:
            if r["model"] == model and r["profile"] == "sine":
                assert r["max_rate"] == pytest.approx(r["amplitude"] * r["omega"], rel=2e-4)
    for r in rows:
        assert 0 < r["rms_error"] < r["max_abs_error"]


def test_conformity_rate_model_below_the_paper_model_on_every_curve(report):
    out, numbers, _, _ = report
    rows = numbers["conformity"]
    by_run: dict = {}
    for r in rows:
        by_run.setdefault(r["run"], {})[r["model"]] = r["max_abs_error"]
    paper_label, rate_label = "paper (2 states, tau)", "rate (8 states, tau and tau')"
    assert all(errors[rate_label] < errors[paper_label] for errors in by_run.values())  # the rate model's target
    summary = numbers["conformity_study"]["summary"]
    assert summary["comparison"]["below"] == summary["comparison"]["curves"] == len(by_run) == 36
    text = (out / "report.md").read_text()
    assert "## 5. Conformity under a varying delay" in text and "**The answer.** Over 36 delay curves" in text
    families = {(f["model"], f["profile"]): f for f in numbers["conformity_study"]["families"]}
    assert families[(rate_label, "sine")]["curves"] == 27 and families[(paper_label, "trapezoid")]["curves"] == 9

# ------------------------------------------------------------------------------------------------ control section


def _margin(m: float, b: float, k: float) -> float:
    """The delay margin of m s^2 + b s + k e^(-s tau) by hand: k^2 = m^2 w^4 + b^2 w^2, cos(w tau) = m w^2 / k."""
    w = math.sqrt((math.sqrt(b**4 + 4 * m * m * k * k) - b * b) / (2 * m * m))
    return math.acos(m * w * w / k) / w


def test_control_rows_for_every_controller_and_condition(report):
    out, numbers, _, stages = report
    c = numbers["control"]
    labels = [x["label"] for x in c["conditions"]]
    assert [x["delay"].get("value") for x in c["conditions"][:3]] == [0.03, 0.06, 0.075]
    assert [x["delay"]["kind"] for x in c["conditions"][3:]] == ["sine", "uniform"]
    assert [(r["controller"], r["condition"]) for r in c["rows"]] == [
        (kind, label) for kind in ("none", "damping", "tdpa", "tdpa one-port", "tp", "tp wide") for label in labels]
    text = (out / "report.md").read_text()
    section = text[text.index("## 6. Control in the loop"):]
    table = [line for line in section.splitlines() if line.startswith("| ") and any(lb in line for lb in labels)]
    assert len(table) == 30
    for head in ("decay rate (1/s)", "settling 2 % (s)", "max abs(u) (N)", "RMS u (N)", "(mJ)", "(%)", "(um)"):
        assert head in section, head
    for name in ("control_steps.png", "control_abscissa.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"]({name})" in section
    assert ("control comparison", 42, 42) in stages
    # no controller means no motor force; damping injection u = -b_c v brakes: its force is not zero
    for r in c["rows"]:
        assert (r["max_abs_u"] == 0) == (r["controller"] == "none"), r


def test_control_roots_against_published_and_hand_references(report):
    _, numbers, _, _ = report
    c = numbers["control"]
    roots = c["rightmost_roots"]
    # the open loop at 0.06 s: -1.40 +- 21.5j (published; settling about 3 s)
    re, im = roots["0.06"]["open_loop"]
    assert re == pytest.approx(-1.40, abs=0.01) and im == pytest.approx(21.5, abs=0.05)
    # each reported root solves its quasi-polynomial: s^2 + (b + b_c) s + k e^(-s tau) = 0 (m = 1)
    for key, bc in (("open_loop", 0.0), ("damping", c["damping"])):
        for tau_key, at in roots.items():
            s = complex(*at[key])
            residual = s * s + (100.0 + bc) * s + 2000.0 * np.exp(-s * at["tau"])
            assert abs(residual) < 1e-7 * (abs(s) ** 2 + 2000), (key, tau_key)
    # the largest stable constant delay: the analytic margins of b = 100 and of b + b_c
    reach = c["largest_stable_delay"]
    assert reach["open_loop"] == pytest.approx(0.0701636, abs=2e-6)
    assert reach["open_loop"] == pytest.approx(TAU_STAR, abs=2e-6)
    assert reach["damping"] == pytest.approx(_margin(1.0, 100.0 + c["damping"], 2000.0), abs=2e-6)


def test_control_targets_and_past_the_margin(report):
    _, numbers, _, _ = report
    c = numbers["control"]
    v, t = c["verification"], c["targets"]
    assert v["max_abscissa"] <= t["abscissa"] and v["delays_checked"] == 273
    assert v["tau_range"] == [0.0, 0.07]
    at = {(r["controller"], r["condition"]): r for r in c["rows"]}
    label = next(x["label"] for x in c["conditions"] if x["delay"].get("value") == 0.06)
    assert at[("tp", label)]["settling_time"] < 0.5 * at[("none", label)]["settling_time"]
    # past tau* = 0.0702 s the loop without a controller grows (and leaves the 1 m bound); TDPA and tp hold it
    past = {(r["controller"], r["tau"]): r for r in c["past_margin"]}
    for tau in (0.075, 0.14):
        assert not past[("none", tau)]["bounded"] and past[("none", tau)]["status"] == "stopped"
        assert past[("tp", tau)]["bounded"] and past[("tp", tau)]["decay_rate"] < 0
    for tau in (0.075, 0.14):  # both TDPA variants hold it for 20 s, the envelope decaying
        for label in ("tdpa", "tdpa one-port"):
            r = past[(label, tau)]
            assert r["status"] == "completed" and r["bounded"] and r["decay_rate"] < 0, (label, tau)
            assert r["max_abs_x"] < 0.01, (label, tau)
        # the cost: the two-port's remote contact point lags (the handle ends deeper than F_h / k = 0.5 mm by
        # the drift); the one-port's comes to rest at F_h / k
        two, one = past[("tdpa", tau)], past[("tdpa one-port", tau)]
        assert two["max_drift"] > 5e-4 and two["final_x"] > 2 * 5e-4
        assert one["max_drift"] is None and one["final_x"] == pytest.approx(5e-4, rel=1e-4)
    # the TP model past the margin (stabilized grid on [0, 0.14] s): the exact loop of the real device is stable
    # there, its reported root at 0.14 s solves the hand-derived quasi-polynomial
    # s^2 + (b + K_v) s + K_x + k e^(-s tau) = 0 with the controller's gains (K_v including the pre-damping), and
    # the device's decay at 0.14 s is that root's real part
    from testbed.control.closedloop import load

    w = c["wide"]
    assert w["verification"]["stable"] and w["verification"]["delays_checked"] == 273
    assert w["delay_range"] == [0.0, 0.14] and w["pre_damping"] == 100.0
    wide = load(w["design"])
    g = wide.physical_gains(0.14)
    k2 = float(wide.gains(0.14)[0][1])
    assert g.kv == pytest.approx(k2 + 100.0, rel=1e-12)  # the pre-damping beside the scheduled gain
    root = complex(*c["rightmost_roots"]["0.14"]["tp_wide"])
    residual = root * root + (100.0 + g.kv) * root + g.kx + 2000.0 * np.exp(-root * 0.14)
    assert abs(residual) < 1e-7 * (abs(root) ** 2 + 2000 + g.kx)
    assert root.real < 0 and c["largest_stable_delay"]["tp_wide"] > 0.14
    assert past[("tp wide", 0.14)]["decay_rate"] == pytest.approx(root.real, rel=0.05)
    # every abscissa the report prints beside -alpha is the certified one
    assert v["certified_abscissa"] == -c["certificate"]["alpha"]


# --------------------------------------------------------------------------- under a packet network


def test_network_section_counts_and_ages(report):
    out, numbers, _, _ = report
    w = numbers["network"]
    rows = {(r["experiment"], r["channel"], r["order"]): r for r in w["rows"]}
    for r in w["rows"]:
        if r["kind"] == "network":
            assert r["sent"] == 4001  # a packet every 1 ms over 4 s, both ends included: by hand
            assert r["applied"] + r["lost"] + r["not_applied"] + r["in_flight"] == r["sent"]
        assert r["ratio_to_constant"] == pytest.approx(r["max_abs_error"] / w["reference"]["max_abs_error"])
    # a 20 ms channel without jitter: every packet lands on a control instant, the age there is 20 ms exactly
    plain = rows[("network_jitter", "delay 20ms", "netem")]
    assert plain["age"]["min"] == pytest.approx(0.02, abs=1e-12) == pytest.approx(plain["age"]["max"], abs=1e-12)
    # newest-wins holds the fastest packets, FIFO holds packets behind slower ones: the ages are ordered
    for jitter in ("5ms", "10ms"):
        netem, fifo = (rows[("network_jitter", f"delay 20ms {jitter}", o)] for o in ("netem", "fifo"))
        assert netem["age"]["mean"] < 0.02 < fifo["age"]["mean"]
    # the same mean loss, 5 %: random by hand, Gilbert-Elliott p / (p + r) with 1-h = 1, 1-k = 0
    random = rows[("network_loss", "delay 20ms 2ms loss random 5%", "fifo")]
    assert abs(random["lost"] - 0.05 * 4001) < 5 * np.sqrt(4001 * 0.05 * 0.95)
    burst = rows[("network_loss", "delay 20ms 2ms loss gemodel 1.315789% 25%", "fifo")]
    assert burst["configured_loss"] == pytest.approx(0.01315789 / (0.01315789 + 0.25), rel=1e-6)
    assert (out / "runs" / "network_jitter").is_dir() and list((out / "runs" / "network_loss").glob("*.rrd"))


def test_network_section_text(report):
    out, numbers, _, _ = report
    text = (out / "report.md").read_text()
    assert "## Under a packet network" in text and "A per-step random delay (Fig. 11) is not a network" in text
    f = numbers["network"]["fig11"]
    assert f["range"] == [0.001, 0.07]  # the paper's Fig. 11 range, as the FIFO channel's
    for name in NETWORK_FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        caption = next(x["caption"] for x in numbers["figures"] if x["file"] == name)
        assert len(caption) > 200, name


def test_network_section_clocks(report):
    _, numbers, _, _ = report
    cases = numbers["network"]["clocks"]
    ideal, biased, symmetric, asymmetric = cases
    assert ideal["mean"] == 0.0 and ideal["max_abs"] == 0.0  # ideal clocks: the age itself
    assert biased["mean"] == pytest.approx(-0.005, abs=1e-12) == pytest.approx(-biased["max_abs"], abs=1e-12)
    # NTP: each exchange is off by (d_forward - d_back) / 2, with the jitters of 5 ms at most 5 ms; the mean
    # over the run is the paths' mean asymmetry, 0 on the symmetric path, (10 - 30) / 2 ms on the other
    assert abs(symmetric["mean"]) < 5e-4 and symmetric["max_abs"] < 0.005
    assert asymmetric["half_asymmetry"] == pytest.approx(-0.01, abs=1e-15)
    assert abs(asymmetric["mean"] - asymmetric["half_asymmetry"]) < 0.002 / 2 + 1e-12


# ------------------------------------------------- the surrogates and the certificate under the network (17.5)


def test_network_surrogates_and_certificate(report):
    out, numbers, _, _ = report
    w = json.loads((out / "report.json").read_text())["network"]
    rows = w["surrogates"]
    assert {r["model"] for r in rows} == {"network", "paper", "hifi", "rate"}
    for r in rows:
        assert {"model", "channel", "max_abs_error", "rms_error", "floor"} <= set(r)
        assert 0 < r["rms_error"] < r["max_abs_error"] and r["floor"] > 0
        assert 0.02 <= r["mean_delay"] <= 0.05 and r["jitter"] <= 0.015 and r["loss"] <= 0.1 + 1e-6
    for r in (r for r in rows if r["model"] == "network"):
        assert r["max_abs_error"] <= 1e-6 and r["max_abs_error"] <= 2 * r["floor"], r
        paper_row = next(p for p in rows if p["model"] == "paper" and p["channel"] == r["channel"])
        assert paper_row["max_abs_error"] >= 10 * r["max_abs_error"]
    inside = w["surrogates_in_experiments"]  # beside the section's runs: netem's order and FIFO, 4 s square waves
    assert {r["experiment"] for r in inside} == {"network_jitter", "network_loss", "network_fig11_fifo"}
    for r in (r for r in inside if r["model"] == "network"):
        paper_row = next(p for p in inside if p["model"] == "paper" and p["channel"] == r["channel"]
                         and p["experiment"] == r["experiment"])
        assert r["max_abs_error"] <= 1e-6 and paper_row["max_abs_error"] >= 10 * r["max_abs_error"], r
    c = w["certificate"]
    assert (c["tau_lo"], c["tau_hi"], c["rate_bound"], c["status"]) == (0.0, 0.07, 1.0, "certified")
    for r in c["device"]:  # every worst channel's age inside [0, 0.07] s from its first arrival, the loop decaying
        assert r["in_class"] and r["bounded"] and r["decay_rate"] < 0 and 0 <= r["tau_max"] <= 0.07
    assert (out / "network_surrogates.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "report.md").read_text()
    assert "### The surrogates beside the device under packet channels" in text
    assert "### The certificate under the network" in text


# ------------------------------------------------- the deadband and the controllers under packets


def test_network_deadband_rows(report):
    out, numbers, _, _ = report
    rows = numbers["network"]["deadband"]
    samples = 4001  # a sample every 1 ms over 4 s, both ends included: by hand
    assert [r["k"] for r in rows] == [0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3]
    for r in rows:
        assert r["reference_sent"] == samples
        assert r["rate_reduction"] == pytest.approx(1 - r["packets_sent"] / samples, abs=1e-12)
        assert r["packets_applied"] <= r["packets_sent"]
    # a wider deadband sends fewer packets and distorts the felt force more
    sent = [r["packets_sent"] for r in rows]
    assert sent == sorted(sent, reverse=True) and sent[-1] < sent[0] / 4
    assert rows[-1]["force_rel_rms"] > 2 * rows[0]["force_rel_rms"]
    assert (out / "network_deadband.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "report.md").read_text()
    assert "### The perceptual deadband" in text and "](network_deadband.png)" in text


def test_network_controllers_table(report):
    out, numbers, _, _ = report
    rows = numbers["network"]["controllers"]
    keys = {"controller", "channel", "bounded", "decay_rate", "force_rel_rms", "energy_generated", "packets_sent"}
    assert all(keys <= set(r) for r in rows)
    assert {r["controller"] for r in rows} == {"none", "damping", "tp", "tdpa two-port", "tdpa one-port"}
    at = {(r["controller"], r["channel"]): r for r in rows}
    far = "delay 100ms 20ms loss gemodel 2.777778% 25% (fifo)"
    # past the margin (70 ms) the loop without a controller grows; both TDPA observers hold it, with or without
    # the deadband; a 1 ms stream over the report's run is one packet per ms, both ends included
    assert not at[("none", far)]["bounded"]
    for observer in ("tdpa two-port", "tdpa one-port"):
        for channel in (far, far + " + deadband k = 0.1"):
            assert at[(observer, channel)]["bounded"] and at[(observer, channel)]["decay_rate"] < 0, (observer, channel)
    assert at[("tp", far)]["packets_sent"] == round(numbers["network"]["controllers_setup"]["duration"] * 1e3) + 1
    assert "### Controllers under the channel" in (out / "report.md").read_text()


# ------------------------------------------------------------------------------- the section cache


PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def probe(tmp_path, monkeypatch):
    """The report's tasks reduced to one section, "probe", whose one input is a data file: it copies that file's
    text into its numbers, a run file and a PNG, and counts its calls."""
    from testbed.report import section_cache, sections

    data = tmp_path / "data"
    data.mkdir()
    source = data / "probe.toml"
    source.write_text("value = 1\n")
    calls = []

    def compute(files, say, progress, timings):
        calls.append(1)
        text = source.read_text()
        (files / "runs" / "probe").mkdir(parents=True)
        (files / "runs" / "probe" / "probe.json").write_text(text)
        (files / "probe.png").write_bytes(PNG + text.encode())
        return {"probe": {"text": text}}

    monkeypatch.setenv("TESTBED_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(section_cache, "data_dirs", lambda: (data,))
    monkeypatch.setattr(sections, "MODELS", {})
    monkeypatch.setattr(sections, "SECTIONS", (sections.Section("probe", ()),))
    monkeypatch.setitem(sections.COMPUTE, "probe", compute)
    section_cache.data_hash.cache_clear()  # the data hash is taken once per process: a new one per input here
    yield source, calls
    section_cache.data_hash.cache_clear()


def _tasks(out):
    from testbed.report.job import _Tasks

    return _Tasks(out, lambda line: None, None, 1).run()


def test_a_section_is_reused_while_its_inputs_are_unchanged_and_recomputed_when_one_changes(probe, tmp_path):
    from testbed.report import section_cache

    source, calls = probe
    first = _tasks(tmp_path / "a")
    assert calls == [1] and first.cache["probe"]["found"] == "missing" and not first.cache["probe"]["reused"]
    again = _tasks(tmp_path / "b")
    assert calls == [1] and again.cache["probe"]["reused"]  # the same inputs: nothing recomputed
    assert again.sections["probe"].numbers == {"probe": {"text": "value = 1\n"}}
    for rel in ("probe.png", "runs/probe/probe.json"):  # the run files and the figure written as the first time
        assert (tmp_path / "b" / rel).read_bytes() == (tmp_path / "a" / rel).read_bytes()
    source.write_text("value = 2\n")  # one input changed
    section_cache.data_hash.cache_clear()
    changed = _tasks(tmp_path / "c")
    assert calls == [1, 1] and not changed.cache["probe"]["reused"]
    assert changed.cache["probe"]["key"] != first.cache["probe"]["key"]
    assert changed.sections["probe"].numbers == {"probe": {"text": "value = 2\n"}}
    assert (tmp_path / "c" / "runs" / "probe" / "probe.json").read_text() == "value = 2\n"


def test_a_corrupt_section_entry_is_rebuilt(probe, tmp_path):
    source, calls = probe
    entry = Path(_tasks(tmp_path / "a").cache["probe"]["entry"])
    for damage in (lambda: (entry / "files" / "probe.png").write_bytes(b"not the figure"),
                   lambda: (entry / "files" / "runs" / "probe" / "probe.json").unlink(),
                   lambda: (entry / "section.json").write_text("{not json"),
                   lambda: (entry / "section.json").unlink()):
        damage()
        done = _tasks(tmp_path / "b")
        assert done.cache["probe"]["found"] == "corrupt" and not done.cache["probe"]["reused"]
        assert (tmp_path / "b" / "probe.png").read_bytes() == PNG + b"value = 1\n"
        assert (tmp_path / "b" / "runs" / "probe" / "probe.json").read_text() == "value = 1\n"
        assert _tasks(tmp_path / "c").cache["probe"]["reused"]  # rebuilt whole: the next report reuses it
    assert len(calls) == 5


def test_a_section_key_follows_the_models_and_the_section():
    from testbed.report.section_cache import section_key

    key = section_key("paper", {"paper": "a" * 64}, data="d")
    assert key == section_key("paper", {"paper": "a" * 64}, data="d")
    assert key != section_key("paper", {"paper": "b" * 64}, data="d")  # another model's content
    assert key != section_key("paper", {"paper": "a" * 64}, data="e")  # another experiment file
    assert key != section_key("control", {"paper": "a" * 64}, data="d")


def _without_cache_flags(numbers):
    """The numbers without what says how this report ran: timings, versions, the caches' flags."""
    n = copy.deepcopy(numbers)
    for key in ("timings", "section_cache", "versions"):
        n.pop(key)
    n["model"]["cache"].pop("built")
    for m in n["new_models"]["models"]:
        m.pop("cache_status")
    return json.dumps(n, sort_keys=True, allow_nan=True)


def test_a_warm_report_gives_the_cold_reports_numbers_and_rebuilds_a_corrupt_section(report, tmp_path):
    out, cold, _, _ = report
    assert not any(flag["reused"] for flag in cold["section_cache"].values())  # the session's cache was empty
    zwidth = Path(cold["section_cache"]["zwidth"]["entry"])
    (zwidth / "files" / "zwidth_edges.png").write_bytes(b"not a png")  # a corrupt entry
    warm_out = tmp_path / "warm"
    warm = build(warm_out, say=lambda line: None)
    flags = warm["section_cache"]
    assert flags["zwidth"]["found"] == "corrupt" and not flags["zwidth"]["reused"]
    assert all(f["reused"] for name, f in flags.items() if name != "zwidth")
    assert set(flags) <= {k.removesuffix("_s") for k in warm["timings"]}  # every section timed
    assert _without_cache_flags(warm) == _without_cache_flags(cold)
    files = [p.relative_to(out) for p in out.rglob("*") if p.is_file() and p.name not in ("report.json", "report.md")]
    assert any(p.suffix == ".rrd" for p in files)
    for rel in files:  # every run file and figure, the rebuilt section's too
        assert (warm_out / rel).read_bytes() == (out / rel).read_bytes(), rel


def test_the_workspace_section_is_the_exact_map_of_the_shipped_grid(report):
    # the PHANToM's K_max at the section's extreme poses against the scalar loops of its tip-space masses, from the
    # paper's closed-form M(q) and J(q) (eigenvalues of (J M^-1 J^T)^-1), each m s^2 + b s + k e^{-s tau}
    from testbed.physics import phantom, plant
    from testbed.physics.plant import ImpedanceParams

    out, numbers, _, _ = report
    assert (out / "workspace_kmax.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    w = numbers["workspace"]
    shipped = _toml("workspace_phantom.toml")
    assert [r["tau"] for r in w["rows"]] == shipped["workspace"]["delays"] and w["b"] == shipped["plant"]["b"]
    for r in w["rows"]:
        for key, pose in (("k_min", r["pose_min"]), ("k_max", r["pose_max"])):
            q = (0.0, *pose)
            j = phantom.jacobian(q)
            masses = np.linalg.eigvalsh(np.linalg.inv(j @ np.linalg.inv(phantom.mass_matrix(q)) @ j.T))
            ref = min(plant.stiffness_margin(ImpedanceParams(float(m), w["b"], 1.0), r["tau"]).k_max for m in masses)
            assert r[key] == pytest.approx(ref, rel=1e-12), (r["tau"], key)
        assert r["k_min"] < r["k_max"]
    assert [r["k_max"] for r in w["rows"]] == sorted((r["k_max"] for r in w["rows"]), reverse=True)  # falls with tau
    assert "## The PHANToM across its workspace (new)" in (out / "report.md").read_text()
