"""Diagnostics of a TP model against the slices it was built from: truncation errors on the grid and off it
(gamma, the paper's Table 1), hull properties, and the identified poles against the delayed loop's exact roots.

All errors are spectral norms ||S(tau) - S_hat(tau)||_2 of slices S = [A | B] (units of the tensor entries).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from testbed.physics.plant import ImpedanceParams, impedance_roots
from testbed.tp import hosvd as _hosvd
from testbed.tp import hull as _hull
from testbed.tp.grid import GridIdentification
from testbed.tp.tpmodel import TPModel

GAMMA_DEFINITION = ("max over the grid midpoints (each identified independently) of ||S(tau) - S_hat(tau)||_2, "
                    "S = [A | B], for the HOSVD truncated to the kept count")

FINE_FACTOR = 10
"""The hull properties are checked on a grid this many times finer than the model's."""


def spectral_errors(S: np.ndarray, S_hat: np.ndarray) -> np.ndarray:
    """||S_i - S_hat_i||_2 of each slice (K,)."""
    return np.linalg.norm(S - S_hat, ord=2, axis=(1, 2))


def truncated_slices(SD: np.ndarray, grid: np.ndarray, keep: int, at: np.ndarray) -> np.ndarray:
    """S_hat(at) of the HOSVD truncated to ``keep`` singular values, weights interpolated linearly (what any
    hull of those weights reproduces: a hull is an invertible map of the weighting functions)."""
    h = _hosvd.hosvd(SD, keep=keep)
    U_at = np.column_stack([np.interp(at, grid, h.U[:, r]) for r in range(keep)])
    return _hosvd.reconstruct(h.core, U_at)


def truncation_errors(ident: GridIdentification, rank: int,
                      validation: GridIdentification | None) -> tuple[dict[str, float], dict[str, float]]:
    """(on_grid, gamma): for every kept count k = 1 .. rank, the largest error of the truncated HOSVD on the
    grid, and at the validation delays (empty without validation)."""
    on_grid, gamma = {}, {}
    for k in range(1, rank + 1):
        on_grid[str(k)] = float(spectral_errors(ident.SD, truncated_slices(ident.SD, ident.delays, k,
                                                                           ident.delays)).max())
        if validation is not None:
            gamma[str(k)] = float(spectral_errors(validation.SD, truncated_slices(ident.SD, ident.delays, k,
                                                                                  validation.delays)).max())
    return on_grid, gamma


def _model_slices(tp: TPModel, delays: np.ndarray) -> np.ndarray:
    A, B = tp.system(delays)
    return np.concatenate([A, B], axis=2)


def hull_report(tp: TPModel, ident: GridIdentification, validation: GridIdentification | None) -> dict[str, Any]:
    """Hull properties of ``tp``'s weights on a fine grid, its error on the grid and (with validation) gamma."""
    grid = ident.delays
    fine = np.linspace(grid[0], grid[-1], FINE_FACTOR * (len(grid) - 1) + 1)
    props = _hull.properties(tp.weights(fine))
    out = {"min_weight": props.min_weight, "max_row_sum_error": props.max_row_sum_error,
           "column_max": props.column_max.tolist(), "fine_grid_points": len(fine),
           "on_grid_error": float(spectral_errors(ident.SD, _model_slices(tp, grid)).max())}
    if validation is not None:
        out["gamma"] = float(spectral_errors(validation.SD, _model_slices(tp, validation.delays)).max())
    return out


def pole_errors(plant: ImpedanceParams, ident: GridIdentification, count: int) -> tuple[list[dict], float]:
    """Per grid delay: the identified poles, the ``count`` rightmost exact roots of the delayed loop
    (``plant.impedance_roots``), the relative error of the dominant pair, and the fit statistics; and the
    largest dominant-pole error over the grid (dimensionless)."""
    identified = []
    worst = 0.0
    for tau, oe_model, poles in zip(ident.delays, ident.models, ident.poles(), strict=True):
        roots = impedance_roots(plant, float(tau), count=count)
        err = max(float(np.min(np.abs(poles - r)) / abs(r)) for r in roots[:2])
        worst = max(worst, err)
        identified.append({"tau": float(tau), "poles": [[float(p.real), float(p.imag)] for p in poles],
                           "exact_poles": [[float(p.real), float(p.imag)] for p in roots],
                           "dominant_pole_error": err, "fit_percent": float(oe_model.fit_percent),
                           "loss": float(oe_model.loss), "iterations": int(oe_model.iterations)})
    return identified, worst
