"""``testbed report``, the main job (issue 4, point 6)."""

import json

import pytest

from testbed.cli import main
from testbed.report.paper import TABLE2

FIGURES = ("fig4_step_delays.png", "fig5_poles.png", "fig6_weights_exact.png", "fig7_weights_truncated.png",
           "fig9_constant_delay.png", "fig10_sine_delay.png", "fig11_random_delay.png", "singular_values.png")


@pytest.fixture(scope="module")
def report(paper_transform, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["report", "--out", str(out)]) == 0
    return out


def test_report_files(report):
    for name in FIGURES:
        assert (report / name).read_bytes()[:4] == b"\x89PNG", name
    for exp in ("fig4_step_delays", "table2_constant", "fig10_sine_delay", "fig11_random_delay"):
        assert list((report / "runs" / exp).glob("*.rrd")), exp
    assert (report / "tpmodel" / "tpmodel.npz").is_file() and (report / "tpmodel" / "tpmodel_exact.json").is_file()
    assert not list(report.rglob(".*.tmp"))


def test_report_numbers_beside_the_paper(report, paper_transform):
    numbers = json.loads((report / "report.json").read_text())
    model = paper_transform[0].model
    assert numbers["model"]["content_hash"] == model.content_hash  # the cached model was reused
    assert [row["tau"] for row in numbers["table2"]] == list(TABLE2)
    for row in numbers["table2"]:
        assert row["paper_max_error"] == TABLE2[row["tau"]][1]
        assert row["max_ratio_to_paper"] == pytest.approx(row["max_abs_error"] / row["paper_max_error"])
    assert numbers["singular_values"]["testbed"] == model.metadata["singular_values"]
    assert set(numbers["varying_delay"]) == {"fig10_sine_delay", "fig11_random_delay"}
    assert numbers["timings"]["total_s"] < 60


def test_report_markdown_has_the_tables(report):
    text = (report / "report.md").read_text()
    for heading in ("## Singular values", "## Table 1: gamma", "## Table 2", "## Varying and random delay",
                    "## Vertex systems", "paper S1 ="):
        assert heading in text, heading
    for name in FIGURES:
        assert f"]({name})" in text
