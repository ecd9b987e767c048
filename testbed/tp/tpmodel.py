"""The TP model as an artifact: a delay-scheduled convex polytopic model S(tau) = sum_r w_r(tau) S_r, its file
format, and its evaluation (weights, system matrices, python-control objects).

File format (``save`` / ``load``), a pair written atomically:

- ``<stem>.npz``: the arrays, float64: ``grid`` (M,) delays of the weighting-function table, s;
  ``weights`` (M, R) the weighting functions at those delays (>= 0, rows sum to 1); ``vertices`` (R, n, n+1)
  the vertex systems [A_r | B_r] (A in 1/s and 1/s^2 in canonical coordinates, B per N); ``C`` (1, n) and
  ``D`` (1, 1), shared by every vertex (output x in m); ``singular_values`` (all of the HOSVD, descending).
- ``<stem>.json``: ``format`` = "testbed.tpmodel", ``format_version``, ``hull``, ``rank``, ``kept``,
  ``content_hash`` (sha256 of the arrays and of this file's other content, timings excepted) and whatever the
  builder adds: identification settings and fits, errors (gamma), hull properties, versions, timings.

Between grid delays the weights are interpolated linearly (TPtool's convention); a delay outside the grid is
clamped to the nearest end and flagged (``DomainWarning``, or counted by ``clamp``), never extrapolated.
"""

from __future__ import annotations

import functools
import math
import typing
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from testbed.errors import ModelFileError
from testbed.store.artifact import finite_arrays, pair_hash, pair_paths, read_arrays, read_header, write_pair

_M = TypeVar("_M")

if typing.TYPE_CHECKING:
    import control

FORMAT = "testbed.tpmodel"
FORMAT_VERSION = 1
ARRAYS = ("grid", "weights", "vertices", "C", "D", "singular_values")
#: metadata left out of the content hash: it changes from run to run without changing the model
UNHASHED = ("content_hash", "timings")


class DomainWarning(UserWarning):
    """A delay outside the TP model's grid was clamped to the grid's end."""


#: how far a weight may fall below 0, or a row of weights sum away from 1, by rounding (the hulls reach 1e-15)
WEIGHT_TOL = 1e-6


def _check_polytope(model, arrays: Mapping[str, np.ndarray]) -> None:
    """What any polytopic model must be, beyond its shapes: at least one state and one vertex, every array
    finite, every row of weights convex (>= 0, summing to 1, to ``WEIGHT_TOL``): a model that is none of these
    would run as a NaN or meaningless trace. ModelFileError (``load`` names the file)."""
    if model.vertices.shape[0] < 1 or model.vertices.shape[1] < 1:
        raise ModelFileError(f"a TP model needs at least one state and one vertex (vertices "
                             f"{model.vertices.shape}: {model.vertices.shape[1]} states)")
    finite_arrays(arrays, "TP model")
    for name in ("weights", "rate_weights"):
        if name not in arrays:
            continue
        W = arrays[name]
        low, off = float(W.min()), float(np.max(np.abs(W.sum(axis=1) - 1.0)))
        if low < -WEIGHT_TOL or off > WEIGHT_TOL:
            raise ModelFileError(f"TP model {name} are not convex: smallest weight {low:.3g}, rows sum to 1 within "
                                 f"{off:.3g} (a polytopic model's weights are >= 0 and sum to 1)")


class _Polytope:
    """What every polytopic model of this module has: a delay grid ``grid`` (s) and vertex systems ``vertices``
    (R, n, n+1) = [A_r | B_r]."""

    grid: np.ndarray
    vertices: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def domain(self) -> tuple[float, float]:
        """(lo, hi) of the delay grid, s."""
        return float(self.grid[0]), float(self.grid[-1])

    @property
    def states(self) -> int:
        """n, the state dimension of every vertex system."""
        return int(self.vertices.shape[1])

    @property
    def n_vertices(self) -> int:
        """R, the number of vertex systems."""
        return int(self.vertices.shape[0])

    def vertex_systems(self) -> list[control.StateSpace]:
        """The vertex systems S_r as continuous-time ``control.StateSpace`` objects (input F_h, output x); for a
        rate model the R1 R2 vertices in the order i R2 + j (delay vertex i, rate vertex j)."""
        n = self.states
        import control  # here, not at the top: python-control imports Matplotlib (seconds)

        return [control.ss(S[:, :n], S[:, n:], self.C, self.D) for S in self.vertices]


@dataclass(frozen=True)
class TPModel(_Polytope):
    """A TP model: weighting-function table on a delay grid, vertex systems, shared C and D (see module doc).

    grid: (M,) s, increasing; weights_table: (M, R); vertices: (R, n, n+1); C: (1, n); D: (1, 1);
    hull: the hull type ("cno", "mvs", "snnn"); singular_values: all HOSVD singular values; rank: numerical rank
    of the tensor; kept: singular values kept; metadata: JSON-able provenance and diagnostics.
    """

    grid: np.ndarray
    weights_table: np.ndarray
    vertices: np.ndarray
    C: np.ndarray
    D: np.ndarray
    hull: str
    singular_values: np.ndarray
    rank: int
    kept: int
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for name in ("grid", "weights_table", "vertices", "C", "D", "singular_values"):
            a = np.array(getattr(self, name), dtype=float, copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.weights_table.ndim != 2 or self.vertices.ndim != 3:
            raise ModelFileError(f"inconsistent TP model: weights {self.weights_table.shape}, vertices "
                                 f"{self.vertices.shape} (expected (M, R) and (R, n, n+1))")
        M, R = self.weights_table.shape
        n = self.vertices.shape[1]
        if (self.grid.shape != (M,) or self.vertices.shape != (R, n, n + 1) or self.C.shape != (1, n)
                or self.D.shape != (1, 1) or M < 2 or np.any(np.diff(self.grid) <= 0)):
            raise ModelFileError(
                f"inconsistent TP model: grid {self.grid.shape}, weights {self.weights_table.shape}, "
                f"vertices {self.vertices.shape}, C {self.C.shape}, D {self.D.shape}"
            )
        _check_polytope(self, {"grid": self.grid, "weights": self.weights_table, "vertices": self.vertices,
                               "C": self.C, "D": self.D})

    # ------------------------------------------------------------------------------------------ evaluation

    def clamp(self, tau) -> tuple[np.ndarray, int]:
        """Delays clamped into the domain (s) and how many had to be."""
        tau = np.asarray(tau, dtype=float)
        lo, hi = self.domain
        outside = (tau < lo) | (tau > hi)
        return np.clip(tau, lo, hi), int(np.count_nonzero(outside))

    def weights(self, tau) -> np.ndarray:
        """Weights w(tau): (R,) for a scalar delay (s), (K, R) for K delays; linear between grid delays.

        A delay outside the grid is clamped to its end with a ``DomainWarning``.
        """
        scalar = np.ndim(tau) == 0
        clamped, count = self.clamp(np.atleast_1d(tau))
        if count:
            lo, hi = self.domain
            warnings.warn(f"{count} delay(s) outside the TP model's domain [{lo:g}, {hi:g}] s were clamped",
                          DomainWarning, stacklevel=2)
        w = _interp_rows(clamped, self.grid, self.weights_table)
        return w[0] if scalar else w

    def system(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) at delay tau (s): (n, n), (n, 1); for K delays (K, n, n), (K, n, 1)."""
        w = self.weights(tau)
        S = np.tensordot(w, self.vertices, axes=([-1], [0]))
        n = self.states
        return S[..., :, :n], S[..., :, n:]

    def state_space(self, tau: float) -> control.StateSpace:
        """The frozen model at delay tau (s) as a continuous-time ``control.StateSpace`` (input F_h, output x)."""
        A, B = self.system(float(tau))
        import control  # here, not at the top: python-control imports Matplotlib (seconds)

        return control.ss(A, B, self.C, self.D)

    @functools.cached_property
    def content_hash(self) -> str:
        """sha256 of the arrays and metadata (timings excepted), computed once."""
        return model_hash(self)


def _interp_rows(x: np.ndarray, grid: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Linear interpolation of every column of table (M, R) at x (K,): (K, R)."""
    i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, len(grid) - 2)
    frac = ((x - grid[i]) / (grid[i + 1] - grid[i]))[:, None]
    return table[i] * (1.0 - frac) + table[i + 1] * frac


def _arrays(model: TPModel) -> dict[str, np.ndarray]:
    return {"grid": model.grid, "weights": model.weights_table, "vertices": model.vertices, "C": model.C,
            "D": model.D, "singular_values": model.singular_values}


def _header(model: TPModel) -> dict[str, Any]:
    return {**dict(model.metadata), "format": FORMAT, "format_version": FORMAT_VERSION, "hull": model.hull,
            "rank": int(model.rank), "kept": int(model.kept), "vertices": model.n_vertices,
            "states": model.states, "domain": list(model.domain)}


def _hash(arrays: Mapping[str, np.ndarray], header: Mapping[str, Any]) -> str:
    return pair_hash(arrays, ARRAYS, header, UNHASHED)


def model_hash(model: TPModel) -> str:
    """sha256 of the model's arrays and metadata (timings excepted): equal hashes, equal models."""
    return _hash(_arrays(model), _header(model))


def _paths(path: str | Path, *, reading: bool = False) -> tuple[Path, Path]:
    return pair_paths(path, "tpmodel", label="TP model", reading=reading)


def save(model: TPModel, path: str | Path) -> tuple[Path, Path]:
    """Write ``<stem>.npz`` and ``<stem>.json`` (a directory gets ``tpmodel.*``); atomically, json last."""
    if isinstance(model, RateTPModel):
        return save_rate(model, path)
    if isinstance(model, NetworkTPModel):
        return save_network(model, path)
    if isinstance(model, BilateralTPModel):
        return save_bilateral(model, path)
    if isinstance(model, ModesTPModel):
        return save_modes(model, path)
    npz, js = _paths(path)
    return write_pair(npz, js, _arrays(model), {**_header(model), "content_hash": model.content_hash})


def load(path: str | Path) -> TPModel | RateTPModel | NetworkTPModel | BilateralTPModel | ModesTPModel:
    """Read a TP model written by ``save`` (format version 1: scheduled by tau, ``TPModel``; version 2: by tau
    and its rate, ``RateTPModel``; version 3: a held transport with jumps at packet arrivals, ``NetworkTPModel``;
    version 4: by the bilateral loop's two delays, ``BilateralTPModel``; version 5: by any named modes, several
    inputs and outputs, ``ModesTPModel``); a missing, corrupt, foreign or mismatched pair is a ModelFileError."""
    npz, js = _paths(path, reading=True)
    header = read_header(npz, js, format=FORMAT, label="TP model")
    if header.get("format_version") == FORMAT_VERSION_RATE:
        return _load_rate(npz, js, header)
    if header.get("format_version") == FORMAT_VERSION_NETWORK:
        return _load_network(npz, js, header)
    if header.get("format_version") == FORMAT_VERSION_BILATERAL:
        return _load_bilateral(npz, js, header)
    if header.get("format_version") == FORMAT_VERSION_MODES:
        return _load_modes(npz, js, header)
    if header.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(f"{js}: TP model format version {header.get('format_version')!r}, this testbed "
                             f"reads versions {FORMAT_VERSION}, {FORMAT_VERSION_RATE}, {FORMAT_VERSION_NETWORK}, "
                             f"{FORMAT_VERSION_BILATERAL} and {FORMAT_VERSION_MODES}")
    arrays = read_arrays(npz, js, ARRAYS, header, label="TP model", unhashed=UNHASHED)
    expected = header["content_hash"]

    def make():
        meta = {k: v for k, v in header.items()
                if k not in ("format", "format_version", "hull", "rank", "kept", "vertices", "states", "domain")}
        model = TPModel(grid=arrays["grid"], weights_table=arrays["weights"], vertices=arrays["vertices"],
                        C=arrays["C"], D=arrays["D"], hull=str(header["hull"]),
                        singular_values=arrays["singular_values"], rank=int(header["rank"]),
                        kept=int(header["kept"]), metadata=meta)
        return model

    return _built(js, expected, make)


# ------------------------------------------------------------------------------------------------- stability


def frozen_abscissa(model: TPModel | RateTPModel | NetworkTPModel | BilateralTPModel | ModesTPModel) -> np.ndarray:
    """The spectral abscissa max Re lambda(A(tau_i)) (1/s) of the frozen constant-delay system at each delay of
    the model's grid (M,): for a rate model at rate 0, the constant delays. The vertices themselves need not be
    stable (a hull's vertices lie outside the identified systems: the paper's model has a vertex at +6.5 1/s),
    only the systems the weights schedule."""
    if isinstance(model, BilateralTPModel):  # every pair of grid delays: (M1, M2) -> the worst over tau_f per tau_b
        b, f = np.meshgrid(model.grid, model.forward_grid, indexing="ij")
        A = model.system(b.ravel(), f.ravel())[0]
        return np.linalg.eigvals(A).real.max(axis=-1).reshape(b.shape).max(axis=1)
    if isinstance(model, ModesTPModel):  # every grid point of every mode: the worst over the others per delay
        points = np.meshgrid(*model.grids, indexing="ij")
        A = model.system(*(p.ravel() for p in points))[0]
        return np.linalg.eigvals(A).real.max(axis=-1).reshape(points[0].shape).reshape(len(model.grid), -1).max(1)
    A = model.system(model.grid, 0.0)[0] if isinstance(model, RateTPModel) else model.system(model.grid)[0]
    return np.linalg.eigvals(A).real.max(axis=-1)


def unstable_delays(model: TPModel | RateTPModel | NetworkTPModel | BilateralTPModel | ModesTPModel
                    ) -> tuple[float, float, float] | None:
    """(lo s, hi s, max abscissa 1/s) of the grid delays at which the frozen constant-delay system is unstable
    (``frozen_abscissa`` above sqrt(eps) ||A||, the rounding of an eigenvalue of a defective matrix), or None.
    A TP model built by the transformation is stable at every grid delay below the loop's margin (an unstable
    identified slice is refused there); past it, only with ``allow_past_margin``."""
    a = frozen_abscissa(model)
    scale = float(np.max(np.abs(model.vertices[:, :, :model.states])))
    bad = a > np.sqrt(np.finfo(float).eps) * scale
    if not bad.any():
        return None
    return float(model.grid[bad].min()), float(model.grid[bad].max()), float(a.max())


# --------------------------------------------------------------------------- two parameters: delay and its rate

#: the file format of a model scheduled by (tau, rate); version 1 (one parameter, tau) is read unchanged
FORMAT_VERSION_RATE = 2
RATE_ARRAYS = ("grid", "rate_grid", "weights", "rate_weights", "vertices", "C", "D", "singular_values",
               "rate_singular_values")


def _check_two_modes(model, grid2: str, weights2: str, singular2: str, label: str) -> None:
    """A model of two parameter modes (``RateTPModel``, ``BilateralTPModel``), frozen and its shapes checked: its
    arrays copied read-only, rank and kept as int pairs, grid (M1,) and ``grid2`` (M2,) increasing with at least
    two points each, the weight tables (M1, R1) and ``weights2`` (M2, R2), vertices (R1 R2, n, n+1), C (1, n),
    D (1, 1); a ModelFileError naming the shapes otherwise."""
    for name in ("grid", "weights_table", grid2, weights2, "vertices", "C", "D", "singular_values", singular2):
        a = np.array(getattr(model, name), dtype=float, copy=True)
        a.setflags(write=False)
        object.__setattr__(model, name, a)
    object.__setattr__(model, "rank", tuple(int(r) for r in model.rank))
    object.__setattr__(model, "kept", tuple(int(r) for r in model.kept))
    g2, w2 = getattr(model, grid2), getattr(model, weights2)
    shapes = (f"grids {model.grid.shape} {g2.shape}, weights {model.weights_table.shape} {w2.shape}, vertices "
              f"{model.vertices.shape}, C {model.C.shape}, D {model.D.shape}")
    if model.weights_table.ndim != 2 or w2.ndim != 2 or model.vertices.ndim != 3:
        raise ModelFileError(f"inconsistent {label} TP model: {shapes}")
    (M1, R1), (M2, R2) = model.weights_table.shape, w2.shape
    n = model.vertices.shape[1]
    if (model.grid.shape != (M1,) or g2.shape != (M2,) or model.vertices.shape != (R1 * R2, n, n + 1)
            or model.C.shape != (1, n) or model.D.shape != (1, 1) or min(M1, M2) < 2
            or np.any(np.diff(model.grid) <= 0) or np.any(np.diff(g2) <= 0)):
        raise ModelFileError(f"inconsistent {label} TP model: {shapes}")


@dataclass(frozen=True)
class RateTPModel(_Polytope):
    """A TP model scheduled by the delay tau (s) and its rate tau' (s/s):
    S(tau, rate) = sum_i sum_j w_i(tau) v_j(rate) S_ij (TPtool's structure for several parameters).

    grid: (M1,) s and weights_table (M1, R1): the delay mode; rate_grid: (M2,) s/s and rate_weights_table
    (M2, R2): the rate mode; vertices: (R1 R2, n, n+1), vertex (i, j) at index i R2 + j; C (1, n), D (1, 1);
    hull, singular values, rank and kept per mode. Each mode's weights are >= 0 and sum to one, so the product
    weights ``weights(tau, rate)`` (R1 R2,) are too: a polytopic model (``vertex_systems``) for LMI design.
    Between grid points each mode is linear; outside, clamped and flagged, never extrapolated.
    """

    grid: np.ndarray
    weights_table: np.ndarray
    rate_grid: np.ndarray
    rate_weights_table: np.ndarray
    vertices: np.ndarray
    C: np.ndarray
    D: np.ndarray
    hull: str
    singular_values: np.ndarray
    rate_singular_values: np.ndarray
    rank: tuple[int, int]
    kept: tuple[int, int]
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False)

    parameters = ("tau", "rate")

    def __post_init__(self) -> None:
        _check_two_modes(self, "rate_grid", "rate_weights_table", "rate_singular_values", "rate")
        _check_polytope(self, {"grid": self.grid, "rate_grid": self.rate_grid, "weights": self.weights_table,
                               "rate_weights": self.rate_weights_table, "vertices": self.vertices, "C": self.C,
                               "D": self.D})

    @property
    def rate_domain(self) -> tuple[float, float]:
        """(lo, hi) of the rate grid, s/s."""
        return float(self.rate_grid[0]), float(self.rate_grid[-1])

    def clamp(self, tau, rate=0.0) -> tuple[np.ndarray, np.ndarray, int]:
        """Delays (s) and rates (s/s) clamped into the domain, and how many points had either clamped."""
        tau, rate = np.broadcast_arrays(np.asarray(tau, dtype=float), np.asarray(rate, dtype=float))
        (lo, hi), (rlo, rhi) = self.domain, self.rate_domain
        outside = (tau < lo) | (tau > hi) | (rate < rlo) | (rate > rhi)
        return np.clip(tau, lo, hi), np.clip(rate, rlo, rhi), int(np.count_nonzero(outside))

    def mode_weights(self, tau, rate) -> tuple[np.ndarray, np.ndarray]:
        """The per-mode weights (K, R1), (K, R2) at K points (tau, rate), clamped with a ``DomainWarning``."""
        tau, rate, count = self.clamp(np.atleast_1d(tau), np.atleast_1d(rate))
        if count:
            warnings.warn(f"{count} (delay, rate) point(s) outside the TP model's domain {self.domain} s x "
                          f"{self.rate_domain} s/s were clamped", DomainWarning, stacklevel=3)
        return (_interp_rows(tau.ravel(), self.grid, self.weights_table),
                _interp_rows(rate.ravel(), self.rate_grid, self.rate_weights_table))

    def weights(self, tau, rate=0.0) -> np.ndarray:
        """Product weights w_i(tau) v_j(rate) at index i R2 + j: (R1 R2,) for scalars, (K, R1 R2) for K points."""
        scalar = np.ndim(tau) == 0 and np.ndim(rate) == 0
        W1, W2 = self.mode_weights(tau, rate)
        w = (W1[:, :, None] * W2[:, None, :]).reshape(len(W1), -1)
        return w[0] if scalar else w

    def system(self, tau, rate=0.0) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) at delay tau (s) and rate (s/s): (n, n), (n, 1); for K points (K, n, n), (K, n, 1)."""
        S = np.tensordot(self.weights(tau, rate), self.vertices, axes=([-1], [0]))
        n = self.states
        return S[..., :, :n], S[..., :, n:]

    def state_space(self, tau: float, rate: float = 0.0) -> control.StateSpace:
        """The frozen model at (tau, rate) as a continuous-time ``control.StateSpace`` (input F_h, output x)."""
        A, B = self.system(float(tau), float(rate))
        import control  # here, not at the top: python-control imports Matplotlib (seconds)

        return control.ss(A, B, self.C, self.D)

    @functools.cached_property
    def content_hash(self) -> str:
        return _hash_rate(_rate_arrays(self), _rate_header(self))


def _rate_arrays(model: RateTPModel) -> dict[str, np.ndarray]:
    return {"grid": model.grid, "rate_grid": model.rate_grid, "weights": model.weights_table,
            "rate_weights": model.rate_weights_table, "vertices": model.vertices, "C": model.C, "D": model.D,
            "singular_values": model.singular_values, "rate_singular_values": model.rate_singular_values}


def _rate_header(model: RateTPModel) -> dict[str, Any]:
    return {**dict(model.metadata), "format": FORMAT, "format_version": FORMAT_VERSION_RATE,
            "parameters": list(model.parameters), "hull": model.hull, "rank": list(model.rank),
            "kept": list(model.kept), "vertices": model.n_vertices, "states": model.states,
            "domain": list(model.domain), "rate_domain": list(model.rate_domain)}


def _hash_rate(arrays: Mapping[str, np.ndarray], header: Mapping[str, Any]) -> str:
    return pair_hash(arrays, RATE_ARRAYS, header, UNHASHED)


def save_rate(model: RateTPModel, path: str | Path) -> tuple[Path, Path]:
    """Write a rate model as ``<stem>.npz`` / ``<stem>.json`` (format version 2), atomically, json last."""
    npz, js = _paths(path)
    return write_pair(npz, js, _rate_arrays(model), {**_rate_header(model), "content_hash": model.content_hash})


def _load_rate(npz: Path, js: Path, header: dict) -> RateTPModel:
    arrays = read_arrays(npz, js, RATE_ARRAYS, header, label="TP model", unhashed=UNHASHED)
    expected = header["content_hash"]
    fixed = ("format", "format_version", "parameters", "hull", "rank", "kept", "vertices", "states", "domain",
             "rate_domain")

    def make():
        model = RateTPModel(grid=arrays["grid"], weights_table=arrays["weights"], rate_grid=arrays["rate_grid"],
                            rate_weights_table=arrays["rate_weights"], vertices=arrays["vertices"],
                            C=arrays["C"], D=arrays["D"], hull=str(header["hull"]),
                            singular_values=arrays["singular_values"],
                            rate_singular_values=arrays["rate_singular_values"],
                            rank=tuple(header["rank"]), kept=tuple(header["kept"]),
                            metadata={k: v for k, v in header.items() if k not in fixed})
        return model

    return _built(js, expected, make)


# ------------------------------------------------------------- packets: a held transport with jumps at arrivals

#: the file format of a model that follows packets (``tp.network_model``): a flow scheduled by the window length
#: (the age of the held sample) and a jump at each arrival scheduled by the ratio of the new window to the old
FORMAT_VERSION_NETWORK = 3
NETWORK_ARRAYS = ("grid", "weights", "vertices", "C", "D", "singular_values", "nodes", "jump_vertices",
                  "jump_singular_values")


def bernstein_weights(degree: int, ratio) -> np.ndarray:
    """The Bernstein polynomials b_d(r) = C(N, d) r^d (1 - r)^(N - d), d = 0..N (N = degree), at r (dimensionless,
    in [0, 1]): (N + 1,) for a scalar, (K, N + 1) for K ratios. On [0, 1] they are >= 0 and sum to 1: the convex
    weights of the jump's polytope (``NetworkTPModel.jump``)."""
    r = np.asarray(ratio, dtype=float)
    d = np.arange(degree + 1)
    binom = np.array([math.comb(degree, int(i)) for i in d], dtype=float)
    rr = r[..., None]
    return binom * rr ** d * (1.0 - rr) ** (degree - d)


@dataclass(frozen=True)
class NetworkTPModel(_Polytope):
    """A hybrid TP model of the loop under a packet channel (``tp.network_model``): state z = [v, x, w_1..w_N].

    Flow (between arrivals): z' = A(a) z + B F_h with A(a) = sum_r w_r(a) A_r, scheduled by the window length a
    (s, the age of the held sample): ``flow``, a one-parameter ``TPModel`` (its grid, weights, vertices, C, D,
    hull, singular values, rank and kept are this model's too). Jump (at an arrival that shortens the window
    from a to a'): z+ = J(a'/a) z with J(r) = sum_d b_d(r) J_d, the Bernstein weights ``bernstein_weights``
    (>= 0, sum 1 on [0, 1]) and the jump_vertices J_d (N + 1, N + 1, N + 1) acting on [x, w_1..w_N] (v is kept);
    nodes (N + 1,) the collocation nodes, 0 to 1; jump_singular_values: the HOSVD of J sampled in r (rank N + 1:
    J is a polynomial of degree N in r). metadata: JSON-able provenance.
    """

    flow: TPModel
    nodes: np.ndarray
    jump_vertices: np.ndarray
    jump_singular_values: np.ndarray
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False)

    parameters = ("age", "ratio")

    def __post_init__(self) -> None:
        for name in ("nodes", "jump_vertices", "jump_singular_values"):
            a = np.array(getattr(self, name), dtype=float, copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        s, J = self.nodes, self.jump_vertices
        N = len(s) - 1
        if (N < 1 or s[0] != 0.0 or s[-1] != 1.0 or np.any(np.diff(s) <= 0) or self.states != N + 2
                or J.shape != (N + 1, N + 1, N + 1)):
            raise ModelFileError(f"inconsistent network TP model: nodes {s.shape} (from 0 to 1, increasing: "
                                 f"{bool(len(s) > 1 and s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) > 0))}), "
                                 f"{self.states} states, jump vertices {J.shape}")
        # every J_d interpolates: its rows reproduce a constant history (sum to 1), and x is never moved (row 0)
        if not (np.allclose(J.sum(axis=-1), 1.0, atol=1e-8) and np.allclose(J[:, 0], np.eye(N + 1)[0], atol=1e-12)):
            raise ModelFileError("inconsistent network TP model: a jump vertex does not re-map the window (rows must "
                                 "sum to 1 and keep x)")

    # the flow's arrays and properties, read through (the polytope of ``vertex_systems`` is the flow's)
    grid = property(lambda self: self.flow.grid)
    weights_table = property(lambda self: self.flow.weights_table)
    vertices = property(lambda self: self.flow.vertices)
    C = property(lambda self: self.flow.C)
    D = property(lambda self: self.flow.D)
    hull = property(lambda self: self.flow.hull)
    singular_values = property(lambda self: self.flow.singular_values)
    rank = property(lambda self: self.flow.rank)
    kept = property(lambda self: self.flow.kept)

    # ------------------------------------------------------------------------------------------ evaluation

    def clamp(self, age) -> tuple[np.ndarray, int]:
        """Window lengths clamped into the flow's domain (s) and how many had to be."""
        return self.flow.clamp(age)

    def weights(self, age) -> np.ndarray:
        """The flow's weights at window length(s) ``age`` (s): (R,) or (K, R); clamped with a ``DomainWarning``."""
        return self.flow.weights(age)

    def system(self, age) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of the flow at window length ``age`` (s)."""
        return self.flow.system(age)

    def jump_weights(self, ratio) -> np.ndarray:
        """The Bernstein weights of the jump at ratio(s) r = a'/a, clipped into [0, 1]: (N + 1,) or (K, N + 1)."""
        return bernstein_weights(len(self.nodes) - 1, np.clip(np.asarray(ratio, dtype=float), 0.0, 1.0))

    def jump(self, ratio) -> np.ndarray:
        """The full-state jump matrix J(r) (n, n) at ratio r = a'/a in [0, 1] (clipped), or (K, n, n) for K ratios:
        v kept, [x, w] re-mapped onto the shorter window."""
        w = self.jump_weights(ratio)
        block = np.tensordot(w, self.jump_vertices, axes=([-1], [0]))
        n = self.states
        out = np.broadcast_to(np.eye(n), block.shape[:-2] + (n, n)).copy()
        out[..., 1:, 1:] = block
        return out

    @functools.cached_property
    def content_hash(self) -> str:
        return pair_hash(_network_arrays(self), NETWORK_ARRAYS, _network_header(self), UNHASHED)


def _network_arrays(model: NetworkTPModel) -> dict[str, np.ndarray]:
    return {**_arrays(model.flow), "nodes": model.nodes, "jump_vertices": model.jump_vertices,
            "jump_singular_values": model.jump_singular_values}


def _network_header(model: NetworkTPModel) -> dict[str, Any]:
    return {**_header(model.flow), "format_version": FORMAT_VERSION_NETWORK, "parameters": list(model.parameters),
            "jump_vertices_count": int(model.jump_vertices.shape[0])}


def save_network(model: NetworkTPModel, path: str | Path) -> tuple[Path, Path]:
    """Write a network model as ``<stem>.npz`` / ``<stem>.json`` (format version 3), atomically, json last."""
    npz, js = _paths(path)
    return write_pair(npz, js, _network_arrays(model), {**_network_header(model), "content_hash": model.content_hash})


def _load_network(npz: Path, js: Path, header: dict) -> NetworkTPModel:
    arrays = read_arrays(npz, js, NETWORK_ARRAYS, header, label="TP model", unhashed=UNHASHED)
    fixed = ("format", "format_version", "parameters", "hull", "rank", "kept", "vertices", "states", "domain",
             "jump_vertices_count")

    def make():
        meta = {k: v for k, v in header.items() if k not in fixed}
        flow = TPModel(grid=arrays["grid"], weights_table=arrays["weights"], vertices=arrays["vertices"],
                       C=arrays["C"], D=arrays["D"], hull=str(header["hull"]),
                       singular_values=arrays["singular_values"], rank=int(header["rank"]), kept=int(header["kept"]),
                       metadata=meta)
        model = NetworkTPModel(flow=flow, nodes=arrays["nodes"], jump_vertices=arrays["jump_vertices"],
                               jump_singular_values=arrays["jump_singular_values"], metadata=meta)
        return model

    return _built(js, header["content_hash"], make)


# --------------------------------------------------------------------- two delays: the bilateral loop's channels

#: the file format of a model scheduled by the two delays of the bilateral loop (tau_b backward, tau_f forward)
FORMAT_VERSION_BILATERAL = 4
BILATERAL_ARRAYS = ("grid", "forward_grid", "weights", "forward_weights", "vertices", "C", "D", "singular_values",
                    "forward_singular_values")


@dataclass(frozen=True)
class BilateralTPModel(_Polytope):
    """A TP model of the bilateral loop scheduled by its two delays, the backward tau_b (s, the ``[delay]``
    channel's) and the forward tau_f (s, ``[delay_forward]``'s): S(tau_b, tau_f) = sum_i sum_j w_i(tau_b) v_j(tau_f)
    S_ij (TPtool's structure for several parameters, one HOSVD and one hull per delay).

    grid (M1,) and weights_table (M1, R1): the backward mode; forward_grid (M2,) and forward_weights_table
    (M2, R2): the forward mode; vertices (R1 R2, n, n+1), vertex (i, j) at index i R2 + j; C (1, n) the master's
    position, D (1, 1); hull, singular values, rank and kept per mode. Each mode's weights are >= 0 and sum to one,
    so their products are too. Between grid points each mode is linear; outside, clamped and flagged.
    """

    grid: np.ndarray
    weights_table: np.ndarray
    forward_grid: np.ndarray
    forward_weights_table: np.ndarray
    vertices: np.ndarray
    C: np.ndarray
    D: np.ndarray
    hull: str
    singular_values: np.ndarray
    forward_singular_values: np.ndarray
    rank: tuple[int, int]
    kept: tuple[int, int]
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False)

    parameters = ("tau_b", "tau_f")

    def __post_init__(self) -> None:
        _check_two_modes(self, "forward_grid", "forward_weights_table", "forward_singular_values", "bilateral")
        _check_polytope(self, {"grid": self.grid, "forward_grid": self.forward_grid, "weights": self.weights_table,
                               "forward_weights": self.forward_weights_table, "vertices": self.vertices,
                               "C": self.C, "D": self.D})

    @property
    def forward_domain(self) -> tuple[float, float]:
        """(lo, hi) of the forward delay's grid, s."""
        return float(self.forward_grid[0]), float(self.forward_grid[-1])

    def clamp(self, tau_b, tau_f) -> tuple[np.ndarray, np.ndarray, int]:
        """Both delays (s) clamped into their domains, and how many points had either clamped."""
        tau_b, tau_f = np.broadcast_arrays(np.asarray(tau_b, dtype=float), np.asarray(tau_f, dtype=float))
        (lo, hi), (flo, fhi) = self.domain, self.forward_domain
        outside = (tau_b < lo) | (tau_b > hi) | (tau_f < flo) | (tau_f > fhi)
        return np.clip(tau_b, lo, hi), np.clip(tau_f, flo, fhi), int(np.count_nonzero(outside))

    def weights(self, tau_b, tau_f) -> np.ndarray:
        """Product weights w_i(tau_b) v_j(tau_f) at index i R2 + j: (R1 R2,) for scalars, (K, R1 R2) for K points;
        points outside the domain are clamped with a ``DomainWarning``."""
        scalar = np.ndim(tau_b) == 0 and np.ndim(tau_f) == 0
        b, f, count = self.clamp(np.atleast_1d(tau_b), np.atleast_1d(tau_f))
        if count:
            warnings.warn(f"{count} delay pair(s) outside the TP model's domain tau_b in {self.domain} s, tau_f in "
                          f"{self.forward_domain} s were clamped", DomainWarning, stacklevel=2)
        W1 = _interp_rows(b.ravel(), self.grid, self.weights_table)
        W2 = _interp_rows(f.ravel(), self.forward_grid, self.forward_weights_table)
        w = (W1[:, :, None] * W2[:, None, :]).reshape(len(W1), -1)
        return w[0] if scalar else w

    def system(self, tau_b, tau_f) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) at the delays tau_b, tau_f (s): (n, n), (n, 1); for K pairs (K, n, n), (K, n, 1)."""
        S = np.tensordot(self.weights(tau_b, tau_f), self.vertices, axes=([-1], [0]))
        n = self.states
        return S[..., :, :n], S[..., :, n:]

    def state_space(self, tau_b: float, tau_f: float) -> control.StateSpace:
        """The frozen model at the delays (s) as a continuous-time ``control.StateSpace`` (input F_h, output x)."""
        A, B = self.system(float(tau_b), float(tau_f))
        import control  # here, not at the top: python-control imports Matplotlib (seconds)

        return control.ss(A, B, self.C, self.D)

    @functools.cached_property
    def content_hash(self) -> str:
        return pair_hash(_bilateral_arrays(self), BILATERAL_ARRAYS, _bilateral_header(self), UNHASHED)


def _bilateral_arrays(model: BilateralTPModel) -> dict[str, np.ndarray]:
    return {"grid": model.grid, "forward_grid": model.forward_grid, "weights": model.weights_table,
            "forward_weights": model.forward_weights_table, "vertices": model.vertices, "C": model.C, "D": model.D,
            "singular_values": model.singular_values, "forward_singular_values": model.forward_singular_values}


def _bilateral_header(model: BilateralTPModel) -> dict[str, Any]:
    return {**dict(model.metadata), "format": FORMAT, "format_version": FORMAT_VERSION_BILATERAL,
            "parameters": list(model.parameters), "hull": model.hull, "rank": list(model.rank),
            "kept": list(model.kept), "vertices": model.n_vertices, "states": model.states,
            "domain": list(model.domain), "forward_domain": list(model.forward_domain)}


def save_bilateral(model: BilateralTPModel, path: str | Path) -> tuple[Path, Path]:
    """Write a bilateral model as ``<stem>.npz`` / ``<stem>.json`` (format version 4), atomically, json last."""
    npz, js = _paths(path)
    return write_pair(npz, js, _bilateral_arrays(model), {**_bilateral_header(model),
                                                          "content_hash": model.content_hash})


def _load_bilateral(npz: Path, js: Path, header: dict) -> BilateralTPModel:
    arrays = read_arrays(npz, js, BILATERAL_ARRAYS, header, label="TP model", unhashed=UNHASHED)
    fixed = ("format", "format_version", "parameters", "hull", "rank", "kept", "vertices", "states", "domain",
             "forward_domain")

    def make():
        model = BilateralTPModel(grid=arrays["grid"], weights_table=arrays["weights"],
                                 forward_grid=arrays["forward_grid"], forward_weights_table=arrays["forward_weights"],
                                 vertices=arrays["vertices"], C=arrays["C"], D=arrays["D"], hull=str(header["hull"]),
                                 singular_values=arrays["singular_values"],
                                 forward_singular_values=arrays["forward_singular_values"],
                                 rank=tuple(header["rank"]), kept=tuple(header["kept"]),
                                 metadata={k: v for k, v in header.items() if k not in fixed})
        return model

    return _built(js, header["content_hash"], make)


# ------------------------------------------------------------------------------- any named modes (version 5)

FORMAT_VERSION_MODES = 5
"""The file format of a model scheduled by any number of named parameter modes, with several inputs and outputs
(``ModesTPModel``); versions 1 to 4 are read unchanged."""


#: how a mode's weights are interpolated between its grid points: linear in the parameter (TPtool's), or linear in
#: its reciprocal (exact for a mode the model depends on through 1/p, as a collocated transport on 1/tau)
INTERPOLATIONS = ("linear", "reciprocal")


@dataclass(frozen=True)
class ModesTPModel(_Polytope):
    """A TP model scheduled by named parameter modes p_1 .. p_d (TPtool's structure for several parameters, one
    HOSVD and one convex hull per mode): S(p) = sum over (r_1 .. r_d) of w1_r1(p_1) ... wd_rd(p_d) S_r1..rd.

    parameters: the modes' names (the first is the delay ``tau``, s); units: theirs; grids: one increasing grid
    (M_i,) per mode; weights_tables: (M_i, R_i) per mode, >= 0 and rows summing to 1; vertices
    (R_1 ... R_d, n, n + m) = [A_r | B_r], vertex (r_1 .. r_d) at the row-major index of its tuple; C (p, n), D (p, m)
    shared; hull, and per mode the HOSVD's singular values, the numerical rank and the kept count; metadata;
    interpolations: per mode, "linear" (default) or "reciprocal" (``INTERPOLATIONS``) between its grid points.
    Outside its grid a parameter is clamped and counted or flagged.
    """

    parameters: tuple[str, ...]
    units: tuple[str, ...]
    grids: tuple[np.ndarray, ...]
    weights_tables: tuple[np.ndarray, ...]
    vertices: np.ndarray
    C: np.ndarray
    D: np.ndarray
    hull: str
    singular_values: tuple[np.ndarray, ...]
    rank: tuple[int, ...]
    kept: tuple[int, ...]
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False)
    interpolations: tuple[str, ...] = ()
    grid: np.ndarray = field(init=False, repr=False, compare=False)  # the first mode's (the delay's, s)

    def __post_init__(self) -> None:
        d = len(self.parameters)
        object.__setattr__(self, "grid", self.grids[0] if self.grids else np.zeros(0))
        if not self.interpolations:
            object.__setattr__(self, "interpolations", ("linear",) * d)
        if len(self.interpolations) != d or not set(self.interpolations) <= set(INTERPOLATIONS):
            raise ModelFileError(f"interpolations {self.interpolations!r}: one of {', '.join(INTERPOLATIONS)} per "
                                 "mode")
        for name, grid, how in zip(self.parameters, self.grids, self.interpolations, strict=True):
            if how == "reciprocal" and not grid[0] > 0:
                raise ModelFileError(f"mode {name!r} is interpolated in 1/{name}: its grid must be positive")
        if d < 1 or not (len(self.units) == len(self.grids) == len(self.weights_tables) == len(self.singular_values)
                         == len(self.rank) == len(self.kept) == d):
            raise ModelFileError(f"a TP model of {d} modes needs a unit, grid, weights, singular values, rank and "
                                 "kept count per mode")
        counts = [int(W.shape[1]) if W.ndim == 2 else -1 for W in self.weights_tables]
        for name, grid, W in zip(self.parameters, self.grids, self.weights_tables, strict=True):
            if grid.ndim != 1 or len(grid) < 2 or np.any(np.diff(grid) <= 0):
                raise ModelFileError(f"the grid of mode {name!r} must increase over at least 2 points")
            if W.ndim != 2 or W.shape[0] != len(grid):
                raise ModelFileError(f"the weights of mode {name!r} must have one row per grid point")
        v = self.vertices
        if v.ndim != 3 or v.shape[0] != math.prod(counts) or v.shape[2] <= v.shape[1]:
            raise ModelFileError(f"vertices {v.shape}: expected ({' x '.join(map(str, counts))}, n, n + m)")
        n, m = v.shape[1], v.shape[2] - v.shape[1]
        if self.C.ndim != 2 or self.C.shape[1] != n or self.D.shape != (self.C.shape[0], m):
            raise ModelFileError(f"C {self.C.shape} and D {self.D.shape}: expected (p, {n}) and (p, {m})")
        arrays = {"vertices": v, "C": self.C, "D": self.D}
        for i, W in enumerate(self.weights_tables):
            arrays[f"grid_{i}"] = self.grids[i]
            arrays["weights" if i == 0 else f"weights_{i}"] = W  # each mode's weights checked convex
            _check_polytope(self, {"weights": W, **arrays})

    @property
    def inputs(self) -> int:
        """m, the inputs of every vertex system."""
        return int(self.vertices.shape[2] - self.vertices.shape[1])

    @property
    def vertex_counts(self) -> tuple[int, ...]:
        """R_i, the vertices per mode."""
        return tuple(int(W.shape[1]) for W in self.weights_tables)

    def mode_domain(self, name: str) -> tuple[float, float]:
        """(lo, hi) of the grid of the mode ``name`` (its unit)."""
        grid = self.grids[self.parameters.index(name)]
        return float(grid[0]), float(grid[-1])

    def clamp(self, *values) -> tuple[list[np.ndarray], int]:
        """Each mode's values (one array or number per mode, broadcast) clamped into its grid, and how many points
        had any value clamped."""
        arrays = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in values))
        outside = np.zeros(arrays[0].shape, dtype=bool)
        out = []
        for x, grid in zip(arrays, self.grids, strict=True):
            outside |= (x < grid[0]) | (x > grid[-1])
            out.append(np.clip(x, grid[0], grid[-1]))
        return out, int(np.count_nonzero(outside))

    def weights(self, *values) -> np.ndarray:
        """Product weights at the row-major index of (r_1 .. r_d): (R,) for scalars, (K, R) for K points; values
        outside a mode's grid are clamped with a ``DomainWarning``."""
        if len(values) != len(self.parameters):
            raise ValueError(f"a TP model scheduled by {', '.join(self.parameters)}: give {len(self.parameters)} "
                             f"values, got {len(values)}")
        scalar = all(np.ndim(x) == 0 for x in values)
        clamped, count = self.clamp(*(np.atleast_1d(x) for x in values))
        if count:
            warnings.warn(f"{count} point(s) outside the TP model's domain were clamped", DomainWarning, stacklevel=2)
        w = np.ones((clamped[0].size, 1))
        for x, grid, W, how in zip(clamped, self.grids, self.weights_tables, self.interpolations, strict=True):
            if how == "reciprocal":  # linear in 1/x: exact for weights of the form a + b / x
                rows = _interp_rows(1.0 / x.ravel()[::-1], 1.0 / grid[::-1], W[::-1])[::-1]
            else:
                rows = _interp_rows(x.ravel(), grid, W)
            w = (w[:, :, None] * rows[:, None, :]).reshape(len(w), -1)
        return w[0] if scalar else w

    def system(self, *values) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) at the parameter values: (n, n), (n, m); for K points (K, n, n), (K, n, m)."""
        S = np.tensordot(self.weights(*values), self.vertices, axes=([-1], [0]))
        n = self.states
        return S[..., :, :n], S[..., :, n:]

    def state_space(self, *values) -> control.StateSpace:
        """The frozen model at the parameter values as a continuous-time ``control.StateSpace``."""
        A, B = self.system(*(float(x) for x in values))
        import control  # here, not at the top: python-control imports Matplotlib (seconds)

        return control.ss(A, B, self.C, self.D)

    @functools.cached_property
    def content_hash(self) -> str:
        return pair_hash(_modes_arrays(self), _modes_names(len(self.parameters)), _modes_header(self), UNHASHED)


def _modes_names(d: int) -> tuple[str, ...]:
    return ("vertices", "C", "D", *(f"{part}_{i}" for i in range(d) for part in ("grid", "weights",
                                                                                "singular_values")))


def _modes_arrays(model: ModesTPModel) -> dict[str, np.ndarray]:
    arrays = {"vertices": model.vertices, "C": model.C, "D": model.D}
    for i in range(len(model.parameters)):
        arrays.update({f"grid_{i}": model.grids[i], f"weights_{i}": model.weights_tables[i],
                       f"singular_values_{i}": model.singular_values[i]})
    return arrays


def _modes_header(model: ModesTPModel) -> dict[str, Any]:
    modes = [{"name": name, "unit": unit, "points": len(grid), "domain": [float(grid[0]), float(grid[-1])],
              "vertices": int(W.shape[1]), "rank": int(r), "kept": int(k), "interpolation": how}
             for name, unit, grid, W, r, k, how in zip(model.parameters, model.units, model.grids,
                                                       model.weights_tables, model.rank, model.kept,
                                                       model.interpolations, strict=True)]
    return {**dict(model.metadata), "format": FORMAT, "format_version": FORMAT_VERSION_MODES,
            "parameters": list(model.parameters), "modes": modes, "hull": model.hull, "rank": list(model.rank),
            "kept": list(model.kept), "vertices": model.n_vertices, "states": model.states, "inputs": model.inputs,
            "outputs": int(model.C.shape[0]), "domain": list(model.domain)}


def save_modes(model: ModesTPModel, path: str | Path) -> tuple[Path, Path]:
    """Write a model of named modes as ``<stem>.npz`` / ``<stem>.json`` (format version 5), atomically, json last."""
    npz, js = _paths(path)
    return write_pair(npz, js, _modes_arrays(model), {**_modes_header(model), "content_hash": model.content_hash})


def _load_modes(npz: Path, js: Path, header: dict) -> ModesTPModel:
    fixed = ("format", "format_version", "parameters", "modes", "hull", "rank", "kept", "vertices", "states",
             "inputs", "outputs", "domain")

    def make():
        modes = list(header["modes"])
        arrays = read_arrays(npz, js, _modes_names(len(modes)), header, label="TP model", unhashed=UNHASHED)
        d = range(len(modes))
        model = ModesTPModel(parameters=tuple(str(m["name"]) for m in modes),
                             units=tuple(str(m["unit"]) for m in modes),
                             grids=tuple(arrays[f"grid_{i}"] for i in d),
                             weights_tables=tuple(arrays[f"weights_{i}"] for i in d),
                             vertices=arrays["vertices"], C=arrays["C"], D=arrays["D"], hull=str(header["hull"]),
                             singular_values=tuple(arrays[f"singular_values_{i}"] for i in d),
                             rank=tuple(int(r) for r in header["rank"]), kept=tuple(int(k) for k in header["kept"]),
                             metadata={k: v for k, v in header.items() if k not in fixed},
                             interpolations=tuple(str(m.get("interpolation", "linear")) for m in modes))
        return model

    return _built(js, header["content_hash"], make)


def _built(js: Path, content_hash: str, make: Callable[[], _M]) -> _M:
    """The model ``make()`` builds from a file's arrays and header, its checked ``content_hash`` set (the cached
    property need not hash it again); ModelFileError naming the file for a header that lacks a field or holds a
    wrong one."""
    try:
        model = make()
    except (KeyError, TypeError, ValueError) as err:
        raise ModelFileError(f"{js}: incomplete TP model header ({err})") from None
    except ModelFileError as err:
        raise ModelFileError(f"{js}: {err}") from None
    model.__dict__["content_hash"] = content_hash
    return model
