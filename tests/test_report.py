"""``testbed report``, the main job: files, the paper's order, numbers against the paper's printed values and
the physics, and report.md rendered from report.json alone. Timing is a benchmark (``benchmarks/``), not a test."""

import copy
import json
import math
import re

import numpy as np
import pytest

from testbed.report import paper
from testbed.report.markdown import render
from testbed.report.report import build, exact_response, system_facts

FIGURES = ("fig4_step_delays.png", "fig5_poles.png", "singular_values.png", "fig6_weights_exact.png",
           "fig7_weights_truncated.png", "vertex_frequency_responses.png", "fig9_constant_delay.png",
           "fig10_sine_delay.png", "fig11_random_delay.png")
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
    positions = [text.index(f"]({name})") for name in FIGURES]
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
