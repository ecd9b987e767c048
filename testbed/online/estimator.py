"""Delay estimation: tau_hat(t), the delay the surrogate is scheduled with, from the delay path (s).

Kinds:

- ``exact``: the true delay at each control instant.
- ``timestamp``: the age of the force sample being applied, as timestamps carried with the samples give it. The
  remote side stamps each force sample when it is written (every physics step h); at time t the device applies
  the force of time t - tau, so the newest sample at or before then is stamped h floor((t - tau) / h) and its
  age, t minus that stamp, lies in [tau, tau + h).

On top of either: a constant ``bias`` (s), white Gaussian ``noise`` (standard deviation, s, from ``seed``),
``quantization`` (s, rounding to multiples of it, e.g. a clock tick), and a first-order low-pass ``filter``
(time constant, s, exact discretization at the control step), in that order. Pure: same inputs, same output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from testbed.config import schema

KINDS = schema.ESTIMATOR_KINDS


@dataclass(frozen=True)
class Estimator:
    """A delay estimator (module docstring); all times in s."""

    kind: str = "exact"
    bias: float = 0.0
    noise: float = 0.0
    quantization: float = 0.0
    filter: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.ESTIMATOR)

    def estimate(self, t: np.ndarray, tau: np.ndarray, physics_dt: float, control_dt: float) -> np.ndarray:
        """tau_hat at the control instants t (s), given the true delay tau there and the physics step (s)."""
        t, tau = np.asarray(t, dtype=float), np.asarray(tau, dtype=float)
        if self.kind == "exact":
            est = tau.copy()
        else:
            stamp = physics_dt * np.floor((t - tau) / physics_dt + 1e-9)
            est = t - stamp
        est = est + self.bias
        if self.noise > 0:
            est = est + np.random.default_rng(self.seed).normal(0.0, self.noise, size=est.shape)
        if self.quantization > 0:
            est = self.quantization * np.round(est / self.quantization)
        if self.filter > 0 and len(est):
            a = math.exp(-control_dt / self.filter)
            est, _ = scipy.signal.lfilter([1 - a], [1, -a], est, zi=[a * est[0]])
        return est
