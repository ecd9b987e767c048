"""The largest stable wall stiffness across the PHANToM Premium 1.5's workspace (docs/devices.md, "Stability
across the workspace"): the exact K_max of the loop linearized at each pose per delay, and pressing runs of the
device beside it, classed by the decay of their spring force.

Exact: at a pose q the paper's spring per axis, linearized (``device3.linearized_phantom``: M(q) dq'' = J^T (F_h -
b J dq' - K J dq(t - tau))), is stable exactly for 0 < K < K_max(q, tau); K_max is the root in K of the real part
of the loop's rightmost root (``LinearizedLoop.roots``), found by Brent's method on a bracket grown by doubling
(the real part is continuous in K and negative below K_max, positive above). Poses: M(q) and J(q)^T J(q) do
not depend on q1 (a turn of the whole arm about the vertical axis), so the map is over (q2, q3) at
q1 = 0, where the tip moves in the workspace's (x, z) plane.

Measured: a step push along a direction at the pose, the spring at K = factor x K_max, a constant delay; the class
of the run from the decay of f_wall (the spring's force along the push, ``decay.contact_stability``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.errors import ConfigError
from testbed.execution import decay
from testbed.physics import device, device3, inputs, phantom, profiles
from testbed.physics.plant import ImpedanceParams


def rightmost_real(q: Sequence[float], b: float, k: float, tau: float) -> float:
    """The real part (1/s) of the rightmost root of the PHANToM's loop linearized at q (rad), tip damper b
    (N s/m), spring k (N/m) per axis, delay tau (s)."""
    return float(device3.linearized_phantom(q, b, k).roots(tau, 1)[0].real)


def stiffness_max(q: Sequence[float], b: float, tau: float, rtol: float = 1e-9) -> float:
    """The largest stable spring K_max (N/m) of the PHANToM's linearized loop at q (rad) with tip damper b
    (N s/m) and delay tau (s) (module docstring); rtol: relative tolerance on K."""
    from scipy.optimize import brentq

    if not (math.isfinite(tau) and tau > 0.0):
        raise ConfigError("must be a finite delay > 0 (s)", key="tau", value=tau)
    if not (math.isfinite(b) and b > 0.0):
        raise ConfigError("must be a finite tip damping > 0 (N s/m)", key="b", value=b)
    if not phantom.within_limits(q):
        raise ConfigError("outside the PHANToM's joint limits", key="pose", value=tuple(q))
    lo, hi = 1.0, 2.0
    while rightmost_real(q, b, lo, tau) >= 0.0:
        lo /= 2.0
        if lo < 1e-6:
            raise ConfigError("no stable spring at this pose and delay", key="pose", value=tuple(q))
    hi = 2.0 * lo
    while rightmost_real(q, b, hi, tau) < 0.0:
        lo, hi = hi, 2.0 * hi
        if hi > 1e9:
            raise ConfigError("no bound on the stable spring at this pose and delay", key="pose", value=tuple(q))
    return float(brentq(lambda k: rightmost_real(q, b, k, tau), lo, hi, rtol=rtol, xtol=1e-12))


@dataclass(frozen=True, eq=False)
class StiffnessMap:
    """K_max (N/m) over a grid of poses (q2, q3) (rad, q1 = 0) and delays (s): ``k_max`` (len(q2), len(q3),
    len(delays)), NaN where the pose is outside the joint limits; ``tip`` (len(q2), len(q3), 3) the tip (m,
    workspace frame) at each pose; b the tip damper (N s/m)."""

    q2: np.ndarray
    q3: np.ndarray
    delays: np.ndarray
    b: float
    k_max: np.ndarray
    tip: np.ndarray

    def to_json(self) -> dict[str, Any]:
        return {"q2": self.q2.tolist(), "q3": self.q3.tolist(), "delays": self.delays.tolist(), "b": self.b,
                "k_max": [[[None if not math.isfinite(v) else float(v) for v in cell] for cell in row]
                          for row in self.k_max], "tip": self.tip.tolist()}


def stiffness_map(q2: Sequence[float], q3: Sequence[float], delays: Sequence[float], b: float) -> StiffnessMap:
    """The exact ``StiffnessMap`` of the PHANToM (module docstring) over q2 x q3 (rad) and delays (s), tip damper
    b (N s/m)."""
    q2a, q3a, da = (np.asarray(v, dtype=float) for v in (q2, q3, delays))
    k_max = np.full((len(q2a), len(q3a), len(da)), np.nan)
    tip = np.full((len(q2a), len(q3a), 3), np.nan)
    for i, a in enumerate(q2a):
        for j, c in enumerate(q3a):
            q = (0.0, float(a), float(c))
            tip[i, j] = device3.phantom_rest_tip(q)
            if not phantom.within_limits(q):
                continue
            for n, tau in enumerate(da):
                k_max[i, j, n] = stiffness_max(q, b, float(tau))
    return StiffnessMap(q2a, q3a, da, float(b), k_max, tip)


def pressing_class(q: Sequence[float], b: float, k: float, tau: float, direction: Sequence[float] = (0.5, 0.3, -1.0),
                   force: float = 0.1, duration: float = 2.0, bound: float = 0.05) -> dict[str, Any]:
    """The measured class (``decay.contact_stability``) of the PHANToM pushed from rest at q (rad) by a step of
    ``force`` N at 0.05 s along ``direction`` (workspace frame) against the spring k (N/m) per axis behind a
    constant delay tau (s), tip damper b (N s/m), over ``duration`` s; f_wall is the spring's force along the
    push. bound (m): a run whose tip leaves the start by more is stopped (``device.position_bound``) and classed
    unstable (``diverged``): the linearization holds for small motions only, and an unstable loop's large swing
    through the nonlinear linkage says nothing more."""
    setup = device3.Setup3("phantom_premium_1_5", direction=tuple(direction), pose=tuple(q))
    config = device.DeviceConfig(position_bound=bound)
    run = device3.simulate3(ImpedanceParams(1.0, b, k), device.Environment(), config, profiles.Constant(tau),
                            inputs.Step(force, 0.05), duration, setup)
    return decay.contact_stability(run.trace["t"], run.trace["f_wall"] @ np.asarray(setup.direction), run.stopped)
