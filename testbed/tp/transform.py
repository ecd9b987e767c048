"""The extended TP model transformation (paper sections 4, 5 and 6.2) on the testbed's own physics.

1. At every delay of a grid, excite the MuJoCo device (constant delay in its native buffer) with an operator
   force and identify an output-error model (``identify.oe``), warm-started from the neighbouring delay.
   Optionally every model's static gain is fixed to one measured on the device: a pure delay does not change
   a stable loop's static gain, and the constraint (beta_n = gain a_n, linear in the slice entries) survives the
   HOSVD truncation and the hull exactly, so the TP model's static gain is right at every delay.
2. Convert it to continuous time in one realization for the whole grid (observable canonical form, so C and D
   are constant): each delay gives a slice S^D_i = [A_i | B_i] (paper eq. 23).
3. HOSVD of S^D over the delay mode: all singular values, the rank, truncation by count or tolerance.
4. A convex hull of the weighting functions (CNO, minimum-volume simplex or SNNN) and its vertex systems.
5. Errors: gamma = max over validation delays off the grid (the midpoints, identified independently) of
   ||S(tau) - S_hat(tau)||_2 for every kept count (the paper's Table 1), and the on-grid truncation error.

``load_config`` reads a transform TOML file; ``transform(config)`` returns a ``TransformResult`` whose
``model`` is the ``tpmodel.TPModel`` to save.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.config.load import (
    apply_override,
    build_dataclass,
    kinded,
    parse_override,
    read_toml,
    shipped_experiment,
    to_table,
)
from testbed.config.schema import seed_value
from testbed.errors import ConfigError, IdentificationError
from testbed.ident import identify as _identify
from testbed.io.provenance import canonical_json, code_hash, content_hash, versions
from testbed.physics import inputs as _inputs
from testbed.physics.device import DeviceConfig, Environment, control_times, plan_delays, scene_path, simulate_grid
from testbed.physics.plant import ImpedanceParams, delay_margin, impedance_roots
from testbed.tp import hosvd as _hosvd
from testbed.tp import hull as _hull
from testbed.tp.tpmodel import TPModel

Progress = Callable[[str, int, int], None]

STATIC_GAINS = ("free", "measured")
"""Named ways to set the identified models' static gain (``TransformSettings.static_gain``)."""

MAX_ERROR_NORM = 64.0
"""Largest p of the OE criterion sum |e|^p: beyond it |e|^(p/2) under- or overflows for errors far from 1."""

STATIC_TEST_DURATION = 4.0
"""s: length of the static test (a constant 1 N push) that measures the device's static gain."""

STATIC_TEST_RTOL = 1e-9
"""The static test has settled when the position moved by less than this (relative) over its last second."""


@dataclass(frozen=True)
class TransformSettings:
    """Settings of the transformation (units SI).

    lo, hi, points: the delay grid, s (equidistant, points >= 2). duration: excitation per delay, s.
    nb, nf, nk: OE orders (nf states; nk samples of input delay). error_norm: p of the OE criterion sum |e|^p
    (2: least squares; see ``identify.oe``). static_gain: "free" (each model's own), "measured" (every model
    constrained to the static gain of a static test on the device, ``measure_static_gain``) or a number (m/N)
    to constrain them to. keep: singular values kept (None: all, or
    those above ``tol``). hull: "cno" | "mvs" | "snnn"; hull_seed: CNO's random starts. sn_tol: the constant
    function counts as in the span of the kept weighting functions when its RMS residual is below this (then
    R = keep vertices; else SN appends a column). validation: identify at the grid midpoints for gamma.
    min_fit: an identification below this fit (percent) is a failure. allow_past_margin: identify delays at or
    beyond the delay margin (unstable loop). nthread: threads of the batch simulation (0: all CPUs).
    """

    lo: float = 0.0
    hi: float = 0.07
    points: int = 137
    duration: float = 2.0
    nb: int = 2
    nf: int = 2
    nk: int = 1
    error_norm: float = 2.0
    static_gain: str | float = "free"
    keep: int | None = None
    tol: float | None = None
    hull: str = "cno"
    hull_seed: int = 0
    sn_tol: float = 1e-4
    validation: bool = True
    min_fit: float = 90.0
    allow_past_margin: bool = False
    nthread: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.points, bool) or not isinstance(self.points, int) or self.points < 2:
            raise ConfigError(f"points = {self.points!r}: a delay grid needs at least 2 points")
        if self.lo < 0:
            raise ConfigError(f"lo = {self.lo!r}: a delay must be >= 0 (s)")
        if not self.hi > self.lo:
            raise ConfigError(f"hi = {self.hi!r}: must be > lo = {self.lo!r} (s)")
        if self.duration <= 0:
            raise ConfigError(f"duration = {self.duration!r}: must be > 0 (s)")
        for key, low in (("nb", 1), ("nf", 1), ("nk", 0)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{key} = {value!r}: an OE order must be an integer >= {low}")
        if not 2 <= self.error_norm <= MAX_ERROR_NORM:
            raise ConfigError(f"error_norm = {self.error_norm!r}: must be in [2, {MAX_ERROR_NORM:g}] (p of the "
                              "criterion sum |e|^p; 2 is least squares)")
        gain = self.static_gain
        if isinstance(gain, str):
            if gain not in STATIC_GAINS:
                raise ConfigError(f"static_gain = {gain!r}: must be a number (m/N) or one of "
                                  f"{', '.join(STATIC_GAINS)}")
        elif isinstance(gain, bool) or not isinstance(gain, (int, float)) or not (math.isfinite(gain) and gain > 0):
            raise ConfigError(f"static_gain = {gain!r}: must be a finite number > 0 (m/N) or one of "
                              f"{', '.join(STATIC_GAINS)}")
        else:
            object.__setattr__(self, "static_gain", float(gain))
        if self.keep is not None and self.keep < 1:
            raise ConfigError(f"keep = {self.keep!r}: must be >= 1")
        if self.keep is not None and self.tol is not None:
            raise ConfigError("keep, tol: give at most one of them")
        if self.hull not in _hull.HULL_KINDS:
            raise ConfigError(f"hull = {self.hull!r}: must be one of {', '.join(_hull.HULL_KINDS)}")
        if not 0 < self.sn_tol < 1:
            raise ConfigError(f"sn_tol = {self.sn_tol!r}: must be in (0, 1)")
        if not 0 <= self.min_fit < 100:
            raise ConfigError(f"min_fit = {self.min_fit!r}: must be in [0, 100) percent")
        if self.nthread < 0:
            raise ConfigError(f"nthread = {self.nthread!r}: must be >= 0")

    def grid(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.points)


@dataclass(frozen=True)
class TransformConfig:
    """A transform file, validated: plant, device, settings, excitation, and the resolved configuration."""

    name: str
    plant: ImpedanceParams
    device: DeviceConfig
    settings: TransformSettings
    excitation: _inputs.OperatorInput
    config: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    source: str | None = field(default=None, compare=False)

    @functools.cached_property
    def settings_hash(self) -> str:
        """Hash of everything that determines the model: the resolved config, the simulator's version and the
        package's source and scene (``provenance.code_hash``)."""
        v = versions()
        return content_hash(canonical_json({"config": {k: v for k, v in self.config.items() if k != "name"},
                                            "mujoco": v["mujoco"], "testbed": v["testbed"],
                                            "code": code_hash(scene_path())}))


_TOP = ("name", "description", "seed", "plant", "device", "transform")


def config_from_mapping(raw: dict, source: str) -> TransformConfig:
    """Validate a raw transform configuration (as read from TOML)."""
    try:
        return _config(raw, source)
    except ConfigError as err:
        message = str(err)
        raise ConfigError(message if message.startswith(source) else f"{source}: {message}") from None


def _config(raw: dict, source: str) -> TransformConfig:
    for key in raw:
        if key not in _TOP:
            raise ConfigError(f"{key}: unknown key or table (allowed: {', '.join(_TOP)})")
    name = raw.get("name") or Path(source).stem
    seed = raw.get("seed")
    if seed is not None:
        seed_value("seed", seed)
    plant = build_dataclass(ImpedanceParams, raw.get("plant", {}), "plant")
    device = build_dataclass(DeviceConfig, raw.get("device", {}), "device")
    if not isinstance(raw.get("transform", {}), dict):
        raise ConfigError("transform: expected a table")
    table = dict(raw.get("transform", {}))
    excitation_table = table.pop("excitation", {"kind": "prbs", "amplitude": 1.0, "hold": 0.05, "seed": 1})
    settings = build_dataclass(TransformSettings, table, "transform")
    seeds: dict[str, int] = {}
    excitation = kinded("transform.excitation", excitation_table, _inputs.KINDS, seeds, seed)
    if settings.duration < device.control_dt:
        raise ConfigError(f"transform.duration = {settings.duration!r}: shorter than one control step "
                          f"({device.control_dt:g} s)")
    u = excitation.sample(control_times(settings.duration, device.control_dt), device.control_dt)
    if not np.std(u) > 0:
        raise ConfigError("transform.excitation: the operator force has no energy (it is constant): nothing to "
                          "identify from")
    margin = delay_margin(plant)
    if settings.hi >= margin.tau_star and not settings.allow_past_margin:
        raise ConfigError(f"transform.hi = {settings.hi:g} s: at or past the delay margin tau* = "
                          f"{margin.tau_star:.6g} s (the loop is unstable there); set transform.allow_past_margin "
                          "= true to identify it anyway")
    plan_delays(settings.lo, settings.hi, Environment(), device)  # the buffer must hold the longest delay
    resolved = {"name": name, "description": str(raw.get("description", ""))}
    if seed is not None:
        resolved["seed"] = seed
    excitation_resolved = to_table(excitation, _inputs.KINDS)
    resolved.update({"plant": to_table(plant), "device": to_table(device),
                     "transform": {**to_table(settings), "excitation": excitation_resolved}})
    return TransformConfig(name, plant, device, settings, excitation, resolved, source)


def load_config(path: str | Path | None = None, overrides=()) -> TransformConfig:
    """Load a transform TOML file (default: the shipped ``experiments/paper_transform.toml``)."""
    path = Path(path) if path is not None else shipped_experiment("paper_transform.toml")
    raw = read_toml(path)
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        apply_override(raw, key, value)
    return config_from_mapping(raw, str(path))


# ------------------------------------------------------------------------------------------- identification


@dataclass(frozen=True)
class GridIdentification:
    """Identified models over a delay grid.

    delays: (M,) s; models: the OE models; SD: (M, n, n+1) slices [A | B] in canonical form; C (1, n), D (1, 1).
    """

    delays: np.ndarray
    models: tuple[_identify.OEModel, ...]
    SD: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def poles(self) -> list[np.ndarray]:
        """Continuous poles of each identified model, 1/s, sorted by real part descending."""
        n = self.SD.shape[1]
        out = []
        for S in self.SD:
            p = np.linalg.eigvals(S[:, :n])
            out.append(p[np.lexsort((-p.imag, -p.real))])
        return out


def measure_static_gain(config: TransformConfig) -> float:
    """The device's static gain (m/N), measured as a lab would: push the handle with a constant 1 N at the grid's
    smallest delay for STATIC_TEST_DURATION s and divide the settled position by the force.

    One test serves every delay: a stable loop whose only dependence on the delay is a pure delay e^(-s tau)
    has the same static gain at every delay (e^0 = 1). Raises IdentificationError when the position has not
    settled (moved by more than STATIC_TEST_RTOL, relative, over the last second).
    """
    tau = float(config.settings.lo)
    _, u, X = simulate_grid(config.plant, config.device, np.array([tau]), _inputs.Step(amplitude=1.0, time=0.0),
                            STATIC_TEST_DURATION, nthread=1)
    x = X[0]
    last_second = x[-int(round(1.0 / config.device.control_dt)) - 1:]
    drift = float(np.max(np.abs(last_second - x[-1])))
    if not (math.isfinite(x[-1]) and x[-1] != 0 and drift <= STATIC_TEST_RTOL * abs(x[-1])):
        raise IdentificationError(
            f"transform.static_gain = \"measured\": the static test (1 N for {STATIC_TEST_DURATION:g} s at tau = "
            f"{tau:.6g} s) did not settle (last-second drift {drift:.3g} m at x = {x[-1]:.6g} m); give the gain "
            "as a number (m/N) or use \"free\"")
    return float(x[-1] / u[-1])


def resolve_static_gain(config: TransformConfig) -> float | None:
    """The static gain (m/N) every identified model is constrained to, or None for "free"."""
    gain = config.settings.static_gain
    if gain == "free":
        return None
    return measure_static_gain(config) if gain == "measured" else float(gain)


def identify_delays(config: TransformConfig, delays: np.ndarray, *, start: list | None = None,
                    static_gain: float | None = None, progress: Progress | None = None,
                    stage: str = "identify") -> GridIdentification:
    """Simulate the device at each delay (one batch) and identify an OE model there.

    Each delay is warm-started from the previous one's model (``start[i]`` overrides that). ``static_gain``
    (m/N; see ``resolve_static_gain``) constrains every model's static gain; the criterion is
    ``settings.error_norm``. A delay whose identification raises, does not converge or fits below ``min_fit``
    percent is reported, with its value, in one IdentificationError after all were tried.
    """
    s = config.settings
    margin = delay_margin(config.plant).tau_star
    _, u, X = simulate_grid(config.plant, config.device, delays, config.excitation, s.duration, nthread=s.nthread,
                            progress=(lambda i, n: progress(f"{stage}: simulate", i, n)) if progress else None)
    models, slices, failures = [], [], []
    previous = None
    C = D = None
    for i, tau in enumerate(delays):
        init = start[i] if start is not None else previous
        try:
            model = _identify.oe(X[i], u, s.nb, s.nf, s.nk, config.device.control_dt, init=init,
                                 static_gain=static_gain, norm=s.error_norm)
            if not model.converged and (model.stable or tau < margin):
                why = "unstable estimate" if not model.stable else "did not converge"
                raise IdentificationError(f"{why} (fit {model.fit_percent:.1f} %)")
            if model.fit_percent < s.min_fit:
                raise IdentificationError(f"fit {model.fit_percent:.1f} % below transform.min_fit = {s.min_fit:g}")
            system = _identify.continuous_model(model)
        except IdentificationError as err:
            failures.append(f"tau = {tau:.6g} s ({err})")
            models.append(None)
            slices.append(None)
            continue
        if C is None:
            C, D = np.asarray(system.C, dtype=float), np.asarray(system.D, dtype=float)
        models.append(model)
        slices.append(np.hstack([np.asarray(system.A), np.asarray(system.B)]))
        previous = model
        if progress is not None:
            progress(f"{stage}: identify", i + 1, len(delays))
    if failures:
        shown = "; ".join(failures[:3]) + (f"; and {len(failures) - 3} more" if len(failures) > 3 else "")
        raise IdentificationError(f"identification failed at {len(failures)} of {len(delays)} delays: {shown}")
    return GridIdentification(np.asarray(delays, dtype=float), tuple(models), np.array(slices), C, D)


# ------------------------------------------------------------------------------------------- the transform


@dataclass(frozen=True)
class TransformResult:
    """What ``transform`` produced: the TP model to save, the exact (all singular values) TP model, and the
    identifications on and off the grid; the errors table and the exact roots are in ``model.metadata``."""

    model: TPModel
    exact: TPModel
    grid: GridIdentification
    validation: GridIdentification | None


def _spectral_errors(S: np.ndarray, S_hat: np.ndarray) -> np.ndarray:
    return np.linalg.norm(S - S_hat, ord=2, axis=(1, 2))


def truncated_slices(SD: np.ndarray, grid: np.ndarray, keep: int, at: np.ndarray) -> np.ndarray:
    """S_hat(at) of the HOSVD truncated to ``keep`` singular values, weights interpolated linearly (what any
    hull of those weights reproduces: a hull is an invertible map of the weighting functions)."""
    h = _hosvd.hosvd(SD, keep=keep)
    U_at = np.column_stack([np.interp(at, grid, h.U[:, r]) for r in range(keep)])
    return _hosvd.reconstruct(h.core, U_at)


def transform(config: TransformConfig, *, progress: Progress | None = None) -> TransformResult:
    """Run the extended TP model transformation (module docstring)."""
    s = config.settings
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    grid = s.grid()
    gain = resolve_static_gain(config)
    ident = identify_delays(config, grid, static_gain=gain, progress=progress)
    timings["identification_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    full = _hosvd.hosvd(ident.SD)
    rank = full.U.shape[1]
    try:
        hos = _hosvd.hosvd(ident.SD, keep=s.keep, tol=s.tol) if (s.keep or s.tol is not None) else full
    except ConfigError as err:
        raise ConfigError(f"transform.{'keep' if s.keep else 'tol'}: {str(err).split(': ', 1)[-1]}") from None
    kept = hos.U.shape[1]
    timings["hosvd_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    W = _hull.hull(hos.U, s.hull, seed=s.hull_seed, sn_tol=s.sn_tol)
    timings["hull_s"] = time.perf_counter() - t2
    timings["transform_s"] = time.perf_counter() - t0  # identification + HOSVD + hull: the benchmarked part

    # -------------------------------------------------------------------------------- diagnostics
    t3 = time.perf_counter()
    validation = None
    if s.validation:
        mids = 0.5 * (grid[1:] + grid[:-1])
        validation = identify_delays(config, mids, start=list(ident.models[:-1]), static_gain=gain,
                                     progress=progress, stage="validate")
    timings["validation_s"] = time.perf_counter() - t3

    t4 = time.perf_counter()
    exact_poles = [impedance_roots(config.plant, float(tau), count=s.nf) for tau in grid]
    identified = []
    worst = 0.0
    for tau, model, poles, roots in zip(grid, ident.models, ident.poles(), exact_poles):
        dominant = roots[:2]
        err = max(float(np.min(np.abs(poles - r)) / abs(r)) for r in dominant)
        worst = max(worst, err)
        identified.append({"tau": float(tau), "poles": [[float(p.real), float(p.imag)] for p in poles],
                           "exact_poles": [[float(p.real), float(p.imag)] for p in roots],
                           "dominant_pole_error": err, "fit_percent": float(model.fit_percent),
                           "loss": float(model.loss), "iterations": int(model.iterations)})
    timings["exact_roots_s"] = time.perf_counter() - t4

    def model_with(weights: np.ndarray, keep_count: int) -> TPModel:
        """The TP model of hull weights on the grid; vertices by least squares (``hull.vertices``)."""
        return TPModel(grid=grid, weights_table=weights, vertices=_hull.vertices(ident.SD, weights), C=ident.C,
                       D=ident.D, hull=s.hull, singular_values=full.singular_values, rank=rank, kept=keep_count)

    model = model_with(W, kept)
    exact = model if kept == rank else model_with(_hull.hull(full.U, s.hull, seed=s.hull_seed, sn_tol=s.sn_tol),
                                                  rank)

    gamma, on_grid = {}, {}
    for k in range(1, rank + 1):
        on_grid[str(k)] = float(_spectral_errors(ident.SD, truncated_slices(ident.SD, grid, k, grid)).max())
        if validation is not None:
            gamma[str(k)] = float(_spectral_errors(validation.SD,
                                                   truncated_slices(ident.SD, grid, k, validation.delays)).max())
    fine = np.linspace(grid[0], grid[-1], 10 * (len(grid) - 1) + 1)

    def hull_report(tp: TPModel) -> dict:
        props = _hull.properties(tp.weights(fine))
        out = {"min_weight": props.min_weight, "max_row_sum_error": props.max_row_sum_error,
               "column_max": props.column_max.tolist(), "fine_grid_points": len(fine)}
        A_hat, B_hat = tp.system(grid)
        out["on_grid_error"] = float(_spectral_errors(ident.SD, np.concatenate([A_hat, B_hat], axis=2)).max())
        if validation is not None:
            A_v, B_v = tp.system(validation.delays)
            out["gamma"] = float(_spectral_errors(validation.SD, np.concatenate([A_v, B_v], axis=2)).max())
        return out

    metadata = {
        "name": config.name,
        "settings_hash": config.settings_hash,
        "config": config.config,
        "plant": {"m": config.plant.m, "b": config.plant.b, "k": config.plant.k},
        "delay_margin": delay_margin(config.plant).tau_star,
        "realization": "observable canonical form: A = [[-a1, 1], [-a2, 0]], B = [beta1, beta2], C = [1, 0], D = 0",
        "static_gain": gain,
        "static_gain_source": s.static_gain if isinstance(s.static_gain, str) else "given",
        "singular_values": full.singular_values.tolist(),
        "rank_tolerance": _hosvd.numerical_tol(full.singular_values, (len(grid), ident.SD[0].size)),
        "gamma": gamma,
        "gamma_definition": "max over the grid midpoints (each identified independently) of ||S(tau) - "
                            "S_hat(tau)||_2, S = [A | B], for the HOSVD truncated to the kept count",
        "on_grid_error": on_grid,
        "hull_properties": (props := hull_report(model)),
        "exact_hull_properties": props if exact is model else hull_report(exact),
        "sn": "in span (R = kept)" if model.n_vertices == kept else "appended (R = kept + 1)",
        "identified": identified,
        "max_dominant_pole_error": worst,
        "versions": versions(),
        "timings": timings,
    }
    model = dataclasses.replace(model, metadata=metadata)
    exact = dataclasses.replace(exact, metadata={**metadata, "hull_properties": metadata["exact_hull_properties"]})
    timings["total_s"] = time.perf_counter() - t0
    return TransformResult(model, exact, ident, validation)


def write_outputs(result: TransformResult, out_dir: str | Path, *, figures: bool = False) -> list[Path]:
    """Write ``tpmodel.npz`` / ``tpmodel.json`` (the model), ``tpmodel_exact.*`` (all singular values kept) and,
    with ``figures``, the PNGs (Figs. 5, 6, 7 and the singular values) into ``out_dir``. Figures are drawn
    before anything is written; every file is written atomically."""
    from testbed.io.provenance import write_atomic
    from testbed.report import figures as _figures
    from testbed.tp.tpmodel import save

    out = Path(out_dir)
    pngs = _figures.transform_figures(result.model, result.exact) if figures else {}
    written = list(save(result.model, out / "tpmodel"))
    written += list(save(result.exact, out / "tpmodel_exact"))  # all singular values: Fig. 6, Table 1
    for name, data in pngs.items():
        written.append(write_atomic(out / name, data))
    return written


def cache_dir() -> Path:
    """Where built TP models are cached: $TESTBED_CACHE, else ~/.cache/testbed."""
    import os

    root = os.environ.get("TESTBED_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "testbed"


def cache_entry(config: TransformConfig) -> Path:
    """The cache directory of the models built with ``config``'s settings."""
    return cache_dir() / "tpmodels" / config.settings_hash[:16]


def cached_models(config: TransformConfig, *, directory: str | Path | None = None,
                  progress: Progress | None = None) -> tuple[Path, TPModel, TPModel]:
    """The TP models of ``config`` and the directory holding them (``tpmodel.*``, ``tpmodel_exact.*``):
    ``directory`` (default: the cache entry of its settings hash) when models built with the same settings are
    there, else built and written there (atomically). A damaged entry is rebuilt. Returns (directory, model,
    exact model), each loaded once."""
    from testbed.errors import ModelFileError
    from testbed.tp.tpmodel import load

    where = Path(directory) if directory is not None else cache_entry(config)
    try:
        model = load(where)
        if model.metadata.get("settings_hash") == config.settings_hash:
            return where, model, load(where / "tpmodel_exact")
    except ModelFileError:
        pass
    write_outputs(transform(config, progress=progress), where)
    return where, load(where), load(where / "tpmodel_exact")


def build_or_load(config: TransformConfig, *, directory: str | Path | None = None,
                  progress: Progress | None = None) -> TPModel:
    """The TP model of ``config``, reused from its cache entry (or ``directory``) or built there."""
    return cached_models(config, directory=directory, progress=progress)[1]
