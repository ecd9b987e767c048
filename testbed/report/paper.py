"""Numbers printed in the paper (../shared/paper/), for side-by-side comparison in figures and the report.

They are the paper's, not references for tests: the paper's delayed system was a Simulink model, ours is
exact (see README).
"""

#: section 6.2: singular values of the delay-mode unfolding, decreasing
SINGULAR_VALUES = (2.3414e4, 349.52, 0.4567, 0.0025, 6.2041e-4, 7.7044e-7)
#: Table 1: gamma of the exact (6 sv) and the non-exact (3 sv) model
GAMMA = {"exact (6 sv)": 0.0262, "non-exact (3 sv)": 0.0947}
#: Table 2: delay (s) -> (L2 error, max error) of the position (m), 1 N step at 0.1 s
TABLE2 = {0.01375: (2.6279e-5, 9.8521e-7), 0.02941: (4.0380e-5, 5.9765e-6),
          0.04752: (4.3281e-5, 1.0500e-5), 0.06393: (1.0851e-4, 1.3048e-5)}
#: section 6.2: the three vertex systems [A | B] of the non-exact model
VERTICES = (
    ((971.3454, 1028.5, -4e-4), (-972.2555, -1027.5, 1.3e-3)),
    ((1000.5, 999.47, 4.1e-3), (-1000.6, -999.28, -3.9e-3)),
    ((949.7911, 1051.6, 0.08e-3), (-950.7800, -1050.6, 0.87e-3)),
)
#: section 6.1: poles of the non-delayed system
POLES_NO_DELAY = (-27.64, -72.36)
