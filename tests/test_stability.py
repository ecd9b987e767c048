"""The decay rate measured on the device against the exact rightmost root of the delayed loop, and
the agreement of a stability map, on a grid whose boundary is known by hand."""

import numpy as np
import pytest

import testbed
from testbed.execution import stability
from testbed.execution.runner import run_one
from testbed.physics.plant import ImpedanceParams, delay_margin, impedance_roots
from testbed.report.stability import StabilityMap

POINT = """name = "point"
[run]
duration = 2.0
[input]
kind = "step"
time = 0.01
[delay]
kind = "constant"
value = 0.03
[controller]
kind = "none"
damping = 100.0
[stability]
[output]
record = false
"""


@pytest.mark.parametrize("tau, k, kind", [
    (0.03, 4000.0, "none"),      # lightly damped, decaying: -1.116 +- 38.9j
    (0.06, 3000.0, "none"),      # growing, stopped at the position bound: +2.4 +- 24j
    (0.016, 1000.0, "none"),     # a real rightmost root: no oscillation to take peaks of
    (0.06, 5000.0, "damping"),   # damping injection: the loop's b is b + b_c
])
def test_the_measured_decay_rate_is_the_exact_rightmost_roots_real_part(tmp_path, tau, k, kind):
    path = tmp_path / "point.toml"
    path.write_text(POINT)
    exp = testbed.load_experiment(path, [f"delay.value={tau}", f"plant.k={k}", f"controller.kind={kind!r}"])
    st = run_one(exp).summary["stability"]
    b_c = 100.0 if kind == "damping" else 0.0
    root = impedance_roots(ImpedanceParams(k=k, b=100.0 + b_c), tau, count=1)[0]  # the independent reference
    assert st["exact_root"] == pytest.approx([root.real, root.imag], abs=1e-9)
    # the fit's error: the last traces of faster modes and the 1 kHz sampling of the peaks (a few in 1e3); with
    # damping injection also the controller's hold of b_c v over a control step, which the exact loop takes as
    # continuous: O(b_c control_dt), a few 1e-2 1/s here
    assert st["decay_rate"] == pytest.approx(root.real, rel=5e-3, abs=5e-2 if kind == "damping" else 5e-3)
    assert st["measured_stable"] is st["exact_stable"] is bool(root.real < 0)
    assert (tau < delay_margin(ImpedanceParams(k=k, b=100.0 + b_c)).tau_star) is st["exact_stable"]


def test_a_decay_too_fast_to_fit_is_undefined_but_stable():
    t = np.arange(0, 2.0, 1e-3)
    x = 1e-3 * (1 - np.exp(-600 * t) * np.cos(300 * t))  # rate -600 1/s: below 1e-9 by 0.035 s, two peaks after 0.02
    rate, fitted, why = stability.peak_decay_rate(t, x, 1e-3, 0.02)
    assert rate is None and fitted < 3 and "too fast" in why
    assert stability.decayed_below(t, x, 1e-3, 0.02, 1e-9)
    rate, _, _ = stability.peak_decay_rate(t, x, 1e-3, 0.0, floor=1e-30)  # a floor below rounding: still fitted
    assert rate is not None


def _map(exact_stable, measured_stable) -> StabilityMap:
    e, m = np.array(exact_stable), np.array(measured_stable)
    n = e.shape
    return StabilityMap("test", "delay.value", "plant.k", np.arange(n[0]) * 1.0, np.arange(n[1]) * 1.0,
                        np.zeros(n), np.zeros(n), e, m, {"m": 1.0, "b": 100.0, "k": 1.0}, 0.0)


def test_next_to_the_boundary_means_a_grid_neighbour_of_the_other_exact_class():
    exact = [[1, 1, 1, 1],
             [1, 1, 1, 0],
             [1, 1, 0, 0],
             [1, 0, 0, 0]]
    near = _map(exact, exact).near_boundary()
    by_hand = [[0, 0, 0, 1],
               [0, 0, 1, 1],
               [0, 1, 1, 0],
               [1, 1, 0, 0]]
    assert near.astype(int).tolist() == by_hand
    measured = np.array(exact)
    measured[0, 0] = 0       # a wrong class far from the boundary counts
    measured[1, 3] = 1       # next to it: not counted
    a = _map(exact, measured).agreement()
    assert (a["not_next_to_boundary"], a["agree"]) == (9, 8) and a["disagree_at"] == [[0.0, 0.0]]
    assert not a["meets_target"]


def test_theil_sen_slope_by_hand():
    # points (0, 0), (1, 1), (2, 5), (3, 3): the six pairwise slopes 1, 5/2, 1, 4, 1, -2; their median (1 + 1) / 2
    assert stability.theil_sen_slope(np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, 5.0, 3.0])) == 1.0
    # an outlier does not move it: y = 2 x + 1 with one wild point, seven points -> the line's slope
    x = np.arange(7.0)
    y = 2.0 * x + 1.0
    y[3] = 100.0
    assert stability.theil_sen_slope(x, y) == 2.0
    # equal x carry no slope: the pairs with x_j > x_i only (1, 1), (1, 3) and (2, 0): slopes -1, -3
    assert stability.theil_sen_slope(np.array([1.0, 1.0, 2.0]), np.array([1.0, 3.0, 0.0])) == -2.0


def test_a_tp_designs_first_unstable_delay_is_computed_once_per_design_and_scan():
    # the tp loop's summary scans 31 exact roots per run (about 0.3 s); the result is kept per process, keyed by
    # every number the closed loop is built from: a changed gain, plant or scan end must compute again
    from types import SimpleNamespace

    calls = []

    def design(k=1.0, b=100.0):
        return SimpleNamespace(grid=np.linspace(0.0, 0.1, 5), weights_table=np.ones((5, 2)) / 2,
                               vertices=np.zeros((2, 2, 3)), K=np.full((2, 1, 2), k), X=np.eye(2),
                               plant=ImpedanceParams(1.0, b, 2000.0), mapping="state", feedforward="none",
                               pre_damping=0.0)

    def first(d, top):
        return stability._first_unstable(d, top, lambda: calls.append((d.K[0, 0, 0], d.plant.b, top)) or 0.07)

    stability._FIRST_UNSTABLE.clear()
    assert first(design(), 0.3) == 0.07 and first(design(), 0.3) == 0.07 and len(calls) == 1
    first(design(k=1.0 + 1e-15), 0.3)  # a gain changed in its last digits
    first(design(b=101.0), 0.3)
    first(design(), 0.4)
    assert calls == [(1.0, 100.0, 0.3), (1.0 + 1e-15, 100.0, 0.3), (1.0, 101.0, 0.3), (1.0, 100.0, 0.4)]
    stability._FIRST_UNSTABLE.clear()
