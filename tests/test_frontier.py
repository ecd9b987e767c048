"""The stability-transparency frontier (testbed/execution/frontier.py, testbed/report/frontier.py): the
argument-principle count of unstable roots against the collocated roots of ``bilateral.loop_roots``, the largest
stable stiffness against the bisection on those roots, the felt stiffness against the series springs by hand,
the ideal four-channel two-port, and the report's figure and table."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from testbed.execution import frontier as fr
from testbed.physics import bilateral as bl
from testbed.physics.plant import ImpedanceParams

P = ImpedanceParams(1.0, 100.0, 2000.0)
R = bl.Remote(kind="mujoco", wall_k=1e3, wall_b=10.0)


def _remote(arch, coupling_k, wall_k):
    return dataclasses.replace(R, architecture=arch, coupling_k=coupling_k,
                               coupling_b=fr.coupling_damping(R, coupling_k), wall_k=wall_k)


@pytest.mark.parametrize("arch, coupling_k, wall_k, trip, damping", [
    ("position-force", 8000.0, 2e4, 0.1, 0.0),       # unstable: a pair (and more) right of the axis
    ("position-force", 64000.0, 2e5, 0.1, 0.0),
    ("position-force", 2000.0, 1e4, 0.04, 100.0),    # stable
    ("position-position", 64000.0, 1e3, 0.01, 0.0),  # unstable at a soft wall, stable at a stiffer one
    ("position-position", 64000.0, 2e4, 0.01, 0.0),
    ("position-position", 8000.0, 2e5, 0.1, 100.0),
])
def test_argument_principle_counts_the_unstable_roots_of_the_collocated_spectrum(arch, coupling_k, wall_k, trip,
                                                                                  damping):
    r = _remote(arch, coupling_k, wall_k)
    roots = bl.loop_roots(ImpedanceParams(1.0, 100.0 + damping, 2000.0), r, bl.Operator(), trip / 2, trip / 2,
                          contact=True, count=20)
    assert fr.unstable_roots(P, r, trip, damping) == int(np.sum(roots.real > 1e-9))


def test_characteristic_quasi_polynomial_vanishes_at_the_loops_roots():
    r = _remote("position-position", 8000.0, 2e4)
    roots = bl.loop_roots(P, r, bl.Operator(), 0.05, 0.05, contact=True, count=4)
    scale = np.abs(fr.characteristic(P, r, 0.1, 1j * np.abs(roots)))
    assert np.all(np.abs(fr.characteristic(P, r, 0.1, roots)) < 1e-8 * scale)


def test_without_delay_the_two_channel_loops_render_every_wall_of_the_range():
    for arch in ("position-force", "position-position"):
        assert fr.largest_stable_stiffness(P, _remote(arch, 8000.0, 1e3), 0.0) == fr.HI


@pytest.mark.slow  # about 35 root computations
def test_largest_stable_stiffness_agrees_with_the_bisection_on_the_roots():
    from testbed.execution import zwidth

    r = _remote("position-force", 8000.0, 1e3)
    got = fr.largest_stable_stiffness(P, r, 0.04)
    ref = zwidth.largest_stable_stiffness(P, r, bl.Operator(), 0.02, 0.02, lo=fr.LO, hi=fr.HI, rtol=1e-4)
    assert got == pytest.approx(ref, rel=2e-4)


def test_coupling_damping_keeps_the_shipped_damping_ratio():
    assert fr.coupling_damping(R, 2000.0) == pytest.approx(50.0)  # the shipped coupling itself
    # (10 + b) / (2 sqrt(8000)) = 60 / (2 sqrt(2000))
    assert fr.coupling_damping(R, 8000.0) == pytest.approx(60.0 * 2.0 - 10.0)


def test_felt_stiffness_is_the_wall_in_series_with_the_coupling_and_four_channel_without_delay_is_ideal():
    for arch in ("position-force", "position-position"):
        e = fr.band_error(arch, P, _remote(arch, 4000.0, 1e3), 0.04)
        assert e["stiffness"] == pytest.approx(1.0 / (1.0 / 1e3 + 1.0 / 4000.0), rel=1e-3)
        assert e["stiffness_error"] == pytest.approx(-0.2, rel=5e-3)
    assert fr.band_error("four-channel", P, _remote("position-force", 4000.0, 1e3), 0.0)["max"] < 1e-9


def _small_frontier():
    return fr.frontier(round_trips=(0.1,), coupling_k=(2000.0, 64000.0))


def test_frontier_points():
    out = _small_frontier()
    pts = {(p["architecture"], p["controller"], p["coupling_k"]): p for p in out["points"]}
    assert len(pts) == 12
    assert pts[("four-channel", "none", 2000.0)]["largest_stable_wall_k"] is not None
    soft, stiff = pts[("position-force", "none", 2000.0)], pts[("position-force", "none", 64000.0)]
    # the stiffer coupling is felt stiffer and renders a lower stiffness stably
    assert abs(stiff["transparency_error"]["stiffness_error"]) < abs(soft["transparency_error"]["stiffness_error"])
    assert stiff["largest_stable_wall_k"] < soft["largest_stable_wall_k"]
    assert soft["stiffness_perceivable"] is True and stiff["stiffness_perceivable"] is False
    assert pts[("wave", "none", 2000.0)]["largest_stable_wall_k"] is None


@pytest.mark.slow  # matplotlib
def test_frontier_figure_and_table():
    from testbed.report import frontier as report

    out = _small_frontier()
    png = report.figure({"frontier": out})
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    lines = report.markdown({"frontier": out})
    assert lines[0] == "## The stability-transparency frontier"
    assert sum(line.startswith("| 100 |") for line in lines) == 6


def _four_channel_q(coupling_k, wall_k, s, hand=fr.HAND, wall_b=10.0):
    """The four-channel loop's characteristic function with the transparent gains and the hand, written here from
    docs/bilateral.md's equations: (M s^2 + (b + b_c + b_h) s + k_c + k_h) (mass s^2 + (d + b_c + wall_b) s + k_c +
    wall_k) - (m s^2 + (b + b_c) s + k_c - wall_b s - wall_k) (mass s^2 + (d + b_c) s + k_c - m_h s^2 - b_h s - k_h)
    e^{-s T} (returned as the two terms, T applied by the caller)."""
    bc = fr.coupling_damping(R, coupling_k)
    m, b, ms, d = P.m, P.b, R.mass, R.damping
    a11 = (m + hand.mass) * s**2 + (b + bc + hand.damping) * s + coupling_k + hand.stiffness
    a22 = ms * s**2 + (d + bc + wall_b) * s + coupling_k + wall_k
    a12 = m * s**2 + (b + bc) * s + coupling_k - wall_b * s - wall_k
    a21 = ms * s**2 + (d + bc) * s + coupling_k - hand.mass * s**2 - hand.damping * s - hand.stiffness
    return a11 * a22, a12 * a21


def _four_channel_stable(coupling_k, wall_k, trip):
    from testbed.physics.dde import right_half_plane_zeros

    s = np.poly1d([1.0, 0.0])
    p0, p1 = _four_channel_q(coupling_k, wall_k, s)
    return right_half_plane_zeros(p0.coeffs, p1.coeffs, trip) == 0


@pytest.mark.parametrize("coupling_k, trip", [(2000.0, 0.04), (500.0, 0.1)])
def test_four_channel_largest_stable_stiffness_is_where_a_root_reaches_the_axis(coupling_k, trip):
    got = fr.four_channel_largest_stable(P, _remote("position-force", coupling_k, 1e3), trip)
    assert got is not None and fr.LO < got < fr.HI
    # the test's own quasi-polynomial: stable just below, unstable just above
    assert _four_channel_stable(coupling_k, got * 0.995, trip)
    assert not _four_channel_stable(coupling_k, got * 1.005, trip)
    # D-subdivision: at the edge q(j omega) vanishes on the axis (relative to its terms), half-way down it does not
    w = np.linspace(1.0, 4.0 * np.sqrt((fr.HI + coupling_k) / R.mass), 400_000)

    def nearest_zero(wall_k):
        p0, p1 = _four_channel_q(coupling_k, wall_k, 1j * w)
        return float(np.min(np.abs(p0 - p1 * np.exp(-1j * w * trip)) / (np.abs(p0) + np.abs(p1))))

    assert nearest_zero(got) < 2e-3
    assert nearest_zero(0.5 * got) > 1e-2


def test_four_channel_without_delay_renders_every_wall_and_wave_says_why_not():
    assert fr.four_channel_largest_stable(P, _remote("position-force", 8000.0, 1e3), 0.0) == fr.HI
    out = fr.frontier(round_trips=(0.04,), coupling_k=(2000.0,))
    pts = {p["architecture"]: p for p in out["points"]}
    assert pts["four-channel"]["stability"].startswith("exact")
    assert pts["four-channel"]["reference_stable"] is True
    assert "wave_stability" in pts["wave"]["stability"] and pts["wave"]["largest_stable_wall_k"] is None


def test_an_absolutely_stable_two_port_renders_every_passive_wall_tried():
    """Llewellyn: position-position at 40 ms (the shipped coupling) is absolutely stable on a fine grid; then the
    loop against every passive wall tried has its collocated roots (``bilateral.loop_roots``, not the argument
    principle) left of the axis, and the frontier's edge is the range's top at every damping."""
    from testbed.physics import transparency as tr

    r = bl.Remote(kind="mujoco", architecture="position-position")
    w = np.geomspace(0.1, 1e4, 4000)
    poles = tr.pole_conditions("position-position", P, r, 0.02, 0.02)
    assert tr.absolute_stability(w, tr.hybrid("position-position", P, r, w, 0.02, 0.02), poles)["absolutely_stable"]
    for wall_k in (1e2, 1e4, 1e6):
        for wall_b in (0.0, 300.0):
            wall = dataclasses.replace(r, wall_k=wall_k, wall_b=wall_b)
            roots = bl.loop_roots(P, wall, bl.Operator(), 0.02, 0.02, contact=True, count=6)
            assert np.all(roots.real < 0.0), (wall_k, wall_b, roots[:2])
    assert fr.largest_stable_stiffness(P, dataclasses.replace(r, wall_b=0.0), 0.04) == fr.HI


# ------------------------------------------------------------------------------------------------ measured rows


@pytest.mark.parametrize("edge, expected", [(3000.0, 3000.0), (50.0, None), (2e5, fr.HI)])
def test_the_scan_and_bisection_finds_a_known_threshold(edge, expected):
    """A stability verdict that flips at a known stiffness: the edge within the bisection's tolerance below it;
    None when unstable at the range's bottom, the top when stable over it."""
    from testbed.execution.zwidth import first_unstable_edge

    got = first_unstable_edge(lambda k: k < edge, lo=fr.LO, hi=fr.HI, points=8, rtol=0.1)
    if expected is None or expected == fr.HI:
        assert got == expected
    else:
        assert expected / 1.1 <= got < expected


@pytest.mark.slow  # about 15 pressing runs on the device and 10 root computations
def test_the_measured_edge_of_the_loop_without_a_controller_lies_where_its_decay_leaves_the_dead_zone():
    """The pressing runs' bisection (``measured_largest_stable``) on position-force at 100 ms with the shipped
    coupling, against the exact roots of the same loop: a run is "stable" when its contact force decays faster than
    the classifier's dead zone (0.5 1/s), so the measured edge lies between the stiffness where the exact rightmost
    root reaches -0.5 1/s (bisected here on ``zwidth.exact_stability``'s roots) and the exact edge (the
    D-subdivision, ``largest_stable_stiffness``), to the bisection's 10 %."""
    from scipy.optimize import brentq

    from testbed.execution import zwidth
    from testbed.execution.decay import CLASSIFIER

    r = _remote("position-force", 2000.0, 1e3)
    exact = fr.largest_stable_stiffness(P, r, 0.1)
    assert exact is not None and fr.LO < exact < fr.HI

    def rightmost(k):
        return zwidth.exact_stability(P, dataclasses.replace(r, wall_k=k), bl.Operator(), 0.05, 0.05)["rightmost"]

    dead = brentq(lambda k: rightmost(k) + CLASSIFIER.dead_zone, 0.5 * exact, exact, rtol=1e-3)
    got = fr.measured_largest_stable(P, r, "position-force", "none", 0.1)
    assert dead / (1 + fr.MEASURED_RTOL) <= got["largest_stable_wall_k"] <= exact
    assert got["runs"] > fr.MEASURED_POINTS // 2


@pytest.mark.slow  # 17 pressing runs on the device
def test_tdpa_rows_measured_and_the_wave_loop_passive():
    """TDPA at 10 ms with the shipped coupling: its passivity controller stays idle pressing the reference wall
    (the loop without it is stable there: the energy-free region), so its transparency error is the loop's without
    a controller, exactly; it renders every wall of the range. The simulated wave loop is passive for every
    passive wall: stable to the range's top, its error from the port's two-port (b = the coupling damping)."""
    r = _remote("position-force", 2000.0, 1e3)
    tdpa = fr.measured_point(P, r, "position-force", "tdpa", 0.01)
    assert tdpa["controller_idle"] is True and tdpa["stability"].startswith("measured")
    assert tdpa["transparency_error"] == fr.band_error("position-force", P, r, 0.01)
    assert tdpa["largest_stable_wall_k"] == fr.HI
    wave = fr.measured_point(P, r, "wave-port", "none", 0.01)
    assert wave["largest_stable_wall_k"] == fr.HI and wave["pressing_runs"] == fr.MEASURED_POINTS
    assert wave["exact_largest_stable_wall_k"] == fr.HI  # the exact count beside it agrees
    # the port's felt stiffness at low frequency by hand: the wall in series with the channel's T_1 / b
    assert wave["transparency_error"]["stiffness"] == pytest.approx(1.0 / (1e-3 + 0.005 / 50.0), rel=1e-3)
    out = fr.frontier(round_trips=(0.01,), coupling_k=(), measured=True)  # no gain: the setup's lines only
    assert out["measured"] and "bilateral loop refuses it" in out["tp"] and "energy-free" in out["tdpa_transparency"]


@pytest.mark.slow  # matplotlib
def test_the_report_table_marks_the_measured_rows_and_the_couplings_not_run():
    from testbed.report import frontier as report

    def point(arch, controller, k, **extra):
        return {"round_trip": 0.01, "architecture": arch, "controller": controller, "coupling_k": k,
                "largest_stable_wall_k": 1e5, "stability": "measured: pressing runs" if controller == "tdpa" else
                "exact", "transparency_error": {"max": 5.0, "stiffness": 800.0, "stiffness_error": -0.2},
                "stiffness_perceivable": False, **extra}

    f = {"round_trips": [0.01], "coupling_k": [500.0, 1000.0], "stiffness_range": [fr.LO, fr.HI],
         "reference_wall": {"stiffness": 1e3, "damping": 10.0}, "band_hz": [0.1, 10.0], "tdpa": "TDPA line",
         "tp": "TP line", "measured": True, "tdpa_transparency": "energy-free", "weber_fraction": 0.23,
         "weber_source": "Jones and Hunter",
         "points": [point("position-force", "none", 500.0), point("position-force", "none", 1000.0),
                    point("position-force", "tdpa", 500.0, controller_idle=False)]}
    lines = report.markdown({"frontier": f})
    rows = [line for line in lines if line.startswith("| 10 |")]
    assert rows == ["| 10 | position-force | >= 100k / 5 | >= 100k / 5 |",
                    "| 10 | position-force, TDPA (measured) | >= 100k / 5* | - |"]
    assert any("TP line" in line for line in lines)


@pytest.mark.parametrize("round_trip", [0.01, 0.1])
def test_the_simulated_wave_loop_renders_every_passive_wall_exactly(round_trip):
    """Niemeyer and Slotine: a wave channel between passive ends is passive at any constant delay, so the exact count
    (no root right of the axis) finds every wall of the range stable, at a short and a long round trip."""
    r = _remote("position-force", 2000.0, 1e3)
    assert fr.wave_largest_stable(P, r, round_trip) == fr.HI
