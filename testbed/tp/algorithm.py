"""The TP model transformation proper, a pure function of data: identified slices on a delay grid and the
settings -> HOSVD over the delay mode (rank, truncation), a convex hull of the weighting functions, the vertex
systems, and the TP model (paper sections 4, 5).

No device, no files, no clock: the same slices and settings give the same model. ``tp_models`` is the whole
step; ``decompose``, ``hull_weights`` and ``tp_model`` are its parts (``pipeline.transform`` times them apart).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigError
from testbed.tp import hosvd as _hosvd
from testbed.tp import hull as _hull
from testbed.tp.settings import TransformSettings
from testbed.tp.tpmodel import TPModel


@dataclass(frozen=True)
class Decomposition:
    """The HOSVD of the slices: ``full`` (every column of the numerical rank, all singular values) and ``kept``
    (truncated to ``settings.keep`` or ``settings.tol``; ``full`` itself when neither is given)."""

    full: _hosvd.HOSVD
    kept: _hosvd.HOSVD

    @property
    def rank(self) -> int:
        """Numerical rank of the model tensor."""
        return int(self.full.U.shape[1])

    @property
    def count(self) -> int:
        """Singular values kept."""
        return int(self.kept.U.shape[1])


@dataclass(frozen=True)
class TPModels:
    """The transformation's result: ``model`` (the kept singular values), ``exact`` (all of them; ``model``
    itself when nothing was truncated) and the decomposition both come from."""

    model: TPModel
    exact: TPModel
    decomposition: Decomposition


def decompose(SD: np.ndarray, settings: TransformSettings) -> Decomposition:
    """HOSVD of the slices SD (M, n, n+1), truncated as ``settings`` asks. A ``keep`` above the numerical rank or
    a ``tol`` that keeps nothing (or rounding noise) is a ConfigError naming the key."""
    full = _hosvd.hosvd(SD)
    rank = full.U.shape[1]
    if settings.keep is None and settings.tol is None:
        return Decomposition(full, full)
    if settings.keep is not None and settings.keep > rank:
        values = ", ".join(f"{v:.3g}" for v in full.singular_values)
        raise ConfigError(f"the identified model tensor has numerical rank {rank} (singular values {values}), so "
                          f"the largest keep allowed is {rank}", key="transform.keep", value=settings.keep)
    try:
        kept = _hosvd.hosvd(SD, keep=settings.keep, tol=settings.tol)
    except ConfigError as err:
        key = "keep" if settings.keep is not None else "tol"
        raise ConfigError(err.reason, key=f"transform.{key}", value=getattr(settings, key)) from None
    return Decomposition(full, kept)


def hull_weights(U: np.ndarray, settings: TransformSettings) -> np.ndarray:
    """Weights (M, R) of the hull ``settings.hull`` of the weighting functions U (M, r)."""
    return _hull.hull(U, settings.hull, seed=settings.hull_seed, sn_tol=settings.sn_tol)


def tp_model(delays: np.ndarray, SD: np.ndarray, C: np.ndarray, D: np.ndarray, weights: np.ndarray,
             decomposition: Decomposition, hull: str, kept: int) -> TPModel:
    """The TP model of hull ``weights`` (M, R) on the grid ``delays`` (s); vertices by least squares
    (``hull.vertices``: S_r = S^D x_1 pinv(W))."""
    return TPModel(grid=delays, weights_table=weights, vertices=_hull.vertices(SD, weights), C=C, D=D, hull=hull,
                   singular_values=decomposition.full.singular_values, rank=decomposition.rank, kept=kept)


def exact_model(delays: np.ndarray, SD: np.ndarray, C: np.ndarray, D: np.ndarray, decomposition: Decomposition,
                settings: TransformSettings, model: TPModel) -> TPModel:
    """The TP model with every singular value kept: ``model`` itself when it kept them all."""
    if decomposition.count == decomposition.rank:
        return model
    weights = hull_weights(decomposition.full.U, settings)
    return tp_model(delays, SD, C, D, weights, decomposition, settings.hull, decomposition.rank)


def tp_models(delays: np.ndarray, SD: np.ndarray, C: np.ndarray, D: np.ndarray,
              settings: TransformSettings) -> TPModels:
    """The whole transformation of the slices SD (M, n, n+1) identified at ``delays`` (M,) s, with output
    matrices C (1, n), D (1, 1): HOSVD, hull (``settings.hull``), vertices, and the model and exact model."""
    decomposition = decompose(SD, settings)
    weights = hull_weights(decomposition.kept.U, settings)
    model = tp_model(delays, SD, C, D, weights, decomposition, settings.hull, decomposition.count)
    return TPModels(model, exact_model(delays, SD, C, D, decomposition, settings, model), decomposition)
