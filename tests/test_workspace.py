"""The PHANToM's largest stable spring across its workspace (testbed.execution.workspace) against the scalar
loop's exact stiffness margin (plant.stiffness_margin) and the loop's modal decomposition."""

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.execution import workspace
from testbed.physics import device3, phantom, plant
from testbed.physics.plant import ImpedanceParams

B, TAU = 20.0, 0.01


def scalar_k_max(masses, b, tau):
    """The smallest of the scalar loops' k_max over the masses m_i (kg): m_i s^2 + b s + k e^{-s tau}."""
    return min(plant.stiffness_margin(ImpedanceParams(float(m), b, 1.0), tau).k_max for m in masses)


def test_k_max_at_home_is_the_scalar_loops():
    """At q = 0, J = diag(l1, l1, l2) (paper's frame) and M is diagonal: three scalar loops of mass M_ii / J_ii^2
    (hand-decoupled); the loop's K_max is the smallest of their stiffness margins (the heaviest axis)."""
    m = phantom.mass_matrix((0.0, 0.0, 0.0))
    p = phantom.PAPER
    masses = [m[i, i] / length ** 2 for i, length in enumerate((p.l1, p.l1, p.l2))]
    ref = scalar_k_max(masses, B, TAU)
    assert workspace.stiffness_max((0.0, 0.0, 0.0), B, TAU) == pytest.approx(ref, rel=1e-8)


def test_k_max_elsewhere_is_the_heaviest_tip_mode():
    """Away from q = 0: det(M s^2 + J^T J (b s + k e^{-s tau})) = 0 splits over the eigenvalues of
    (J M^-1 J^T)^-1 (G^-1 M with G = J^T J is similar to it), so K_max is the scalar margin of the heaviest."""
    q = (0.4, 0.5, 0.9)
    j = phantom.jacobian(q)
    masses = np.linalg.eigvalsh(np.linalg.inv(j @ np.linalg.inv(phantom.mass_matrix(q)) @ j.T))
    k_max = workspace.stiffness_max(q, B, 0.02)
    assert k_max == pytest.approx(scalar_k_max(masses, B, 0.02), rel=1e-8)
    # the whole 6-state loop's rightmost root crosses the axis there (no modal split assumed)
    for factor, sign in ((0.999, -1.0), (1.001, 1.0)):
        root = device3.linearized_phantom(q, B, factor * k_max).roots(0.02, 1)[0]
        assert sign * root.real > 0.0


def test_pressing_runs_either_side_of_k_max_are_classed_as_the_exact_loop():
    """At q = 0 the device pushed against 0.9 K_max decays, against 1.1 K_max grows (K_max from the scalar loop)."""
    m = phantom.mass_matrix((0.0, 0.0, 0.0))
    p = phantom.PAPER
    k_max = scalar_k_max([m[i, i] / length ** 2 for i, length in enumerate((p.l1, p.l1, p.l2))], B, TAU)
    assert workspace.pressing_class((0.0, 0.0, 0.0), B, 0.9 * k_max, TAU)["class"] == "stable"
    assert workspace.pressing_class((0.0, 0.0, 0.0), B, 1.1 * k_max, TAU)["class"] == "unstable"


def test_bad_pose_and_delay_are_refused():
    with pytest.raises(ConfigError, match="pose"):
        workspace.stiffness_max((0.0, 0.0, 3.5), B, TAU)
    with pytest.raises(ConfigError, match="tau"):
        workspace.stiffness_max((0.0, 0.0, 0.0), B, 0.0)
