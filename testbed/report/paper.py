"""Numbers printed in the paper, for the side-by-side tables and figures of the report; each names the table,
figure or section it comes from.

The paper: "Extended TP Model Transformation for Polytopic Representation of Impedance Model with Feedback
Delay". Its numbers are the paper's, not references for tests of the physics: its delayed system was a Simulink
model (transport delay block, variable-step solver); ours is exact (see docs/results.md).
"""

from __future__ import annotations

TITLE = "Extended TP Model Transformation for Polytopic Representation of Impedance Model with Feedback Delay"

#: section 6.2: the parameter set of the numerical example (kg, N s/m, N/m)
PLANT = {"m": 1.0, "b": 100.0, "k": 2000.0}
#: section 6.2: the discretization grid as printed ("tau = [0..0.7]", 137 equidistant points)
GRID_TEXT = "[0..0.7]"
GRID_POINTS = 137
#: section 6.2: singular values of the delay-mode unfolding, decreasing (units of S = [A | B])
SINGULAR_VALUES = (2.3414e4, 349.52, 0.4567, 0.0025, 6.2041e-4, 7.7044e-7)
#: Table 1: gamma of the exact (6 sv) and the non-exact (3 sv) model
GAMMA = {"exact (6 sv)": 0.0262, "non-exact (3 sv)": 0.0947}
#: Table 2: delay (s) -> (L2 error, max error) of the position (m), 1 N step at 0.1 s
TABLE2 = {0.01375: (2.6279e-5, 9.8521e-7), 0.02941: (4.0380e-5, 5.9765e-6),
          0.04752: (4.3281e-5, 1.0500e-5), 0.06393: (1.0851e-4, 1.3048e-5)}
#: section 6.3: the delay of Fig. 9 (s)
FIG9_DELAY = 0.04752
#: Table 2 prints its delays with 5 decimals (s): a delay within half of that matches a row
TABLE2_DELAY_RESOLUTION = 1e-5
#: section 6.2: the three vertex systems [A | B] of the non-exact model (C = [1, 0], D = 0)
VERTICES = (
    ((971.3454, 1028.5, -4e-4), (-972.2555, -1027.5, 1.3e-3)),
    ((1000.5, 999.47, 4.1e-3), (-1000.6, -999.28, -3.9e-3)),
    ((949.7911, 1051.6, 0.08e-3), (-950.7800, -1050.6, 0.87e-3)),
)
#: section 6.2: the output matrix of the identified systems and vertices
C = (1.0, 0.0)
#: section 6.1: poles of the non-delayed system (1/s)
POLES_NO_DELAY = (-27.64, -72.36)
#: section 6.3: the varying delay of Fig. 10, tau(t) = offset + amplitude sin(omega t) (s, s, rad/s)
FIG10_DELAY = {"offset": 0.03, "amplitude": 0.025, "omega_over_pi": 1.0}
#: section 6.3: the random delay of Fig. 11, uniform in [lo, hi] (s) at every simulation step
FIG11_DELAY = {"lo": 0.001, "hi": 0.07}


def table2_row(tau: float) -> tuple[float, float] | None:
    """The paper's Table 2 row (L2 error, max error) (m) of the delay ``tau`` (s), matched to the row's printed
    delay within half its last printed digit; None when the paper has no row for it."""
    key = min(TABLE2, key=lambda k: abs(k - tau))
    return TABLE2[key] if abs(key - tau) <= 0.5 * TABLE2_DELAY_RESOLUTION else None
