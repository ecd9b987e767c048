"""The rate-aware structured TP model: the device's undelayed dynamics identified from its own runs, the delay
written as a collocated transport scheduled by the delay and its rate, and the two-parameter TP model
transformation of that qLPV model (one HOSVD and one convex hull per parameter mode).

The model (state z = [v, x, w_1 .. w_N], m/s and m):

- plant, identified from device runs (gray-box output error, ``identify_plant``):
  v' = (F_h - b v - k w(1)) / m, x' = v;
- delay, a known transport (not identified): w(s, t) = x(t - s tau(t)) on s in [0, 1], so w(0) = x and
  w(1) = x(t - tau(t)), obeys w_t = -((1 - s tau'(t)) / tau(t)) w_s. Collocated at nodes 0 = s_0 < s_1 < ... <
  s_N = 1 (w_0 = x is the plant's state), with the differentiation matrix D of those nodes:
  w_j' = -(1 / tau) (D w)_j + (tau' / tau) s_j (D w)_j, j = 1..N.

So A(tau, rate) = A0 + A1 / tau + A2 rate / tau: affine in 1/tau and rate/tau. Sampled on a grid of
(tau, rate), the tensor has rank exactly 2 in each parameter mode (functions {1, 1/tau} and {1, rate}); the
hull per mode is the closed two-vertex form, exact, and the TP model has 2 x 2 = 4 vertices, whatever N.
With tau' = 0 the model is exact for every constant delay as N grows (the error falls to ~1e-10 m at N = 24);
with the rate it also follows a varying delay, which no model scheduled by tau alone can
(docs/structured-model.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize
from numpy.polynomial import legendre

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics.device import Environment, control_times, plan_delays, simulate
from testbed.physics.profiles import Constant
from testbed.store.provenance import write_atomic
from testbed.tp.hosvd import numerical_tol, rank
from testbed.tp.hull import hull
from testbed.tp.lti import affine_scan, expm_batch
from testbed.tp.settings import TransformConfig, TransformKind
from testbed.tp.tpmodel import RateTPModel, TPModel, save

NODE_KINDS = ("chebyshev", "radau")


def collocation_nodes(count: int, kind: str = "chebyshev") -> np.ndarray:
    """Nodes 0 = s_0 < ... < s_N = 1 of the transport's collocation (N = count >= 1), dimensionless.

    chebyshev: Chebyshev-Gauss-Lobatto, s_j = (1 - cos(j pi / N)) / 2; radau: 0 and the right Radau points.
    """
    if count < 1:
        raise ValueError(f"collocation count {count}: must be >= 1")
    if kind == "chebyshev":
        return (1.0 - np.cos(np.pi * np.arange(count + 1) / count)) / 2.0
    if kind == "radau":

        c = np.zeros(count + 1)
        c[count], c[count - 1] = 1.0, -1.0
        r = np.sort(legendre.legroots(c).real)
        return np.concatenate([[0.0], (r + 1.0) / 2.0])
    raise ValueError(f"node kind {kind!r}: must be one of {', '.join(NODE_KINDS)}")


def differentiation_matrix(nodes: np.ndarray) -> np.ndarray:
    """D (N+1, N+1) with (D f)(s_i) = p'(s_i) for the interpolating polynomial p of f at the nodes
    (barycentric form; rows sum to zero: the derivative of a constant is zero)."""
    s = np.asarray(nodes, dtype=float)
    diff = s[:, None] - s[None, :]
    np.fill_diagonal(diff, 1.0)
    w = 1.0 / np.prod(diff, axis=1)
    D = (w[None, :] / w[:, None]) / diff
    np.fill_diagonal(D, 0.0)
    np.fill_diagonal(D, -D.sum(axis=1))
    return D


@dataclass(frozen=True)
class PlantEstimate:
    """The undelayed handle dynamics and the environment's gain: m (kg), b (N s/m), k (N/m)."""

    m: float
    b: float
    k: float


@dataclass(frozen=True)
class TransportModel:
    """A(tau, rate) = A0 + A1 / tau + A2 rate / tau, B, C (state [v, x, w_1..w_N]); units: 1/s, dimensionless."""

    A0: np.ndarray
    A1: np.ndarray
    A2: np.ndarray
    B: np.ndarray
    C: np.ndarray
    nodes: np.ndarray

    @property
    def states(self) -> int:
        return int(self.B.shape[0])

    def A(self, tau, rate=0.0) -> np.ndarray:
        """System matrix at delay tau (s) and rate (s/s); broadcast over arrays: (..., n, n)."""
        tau, rate = np.asarray(tau, dtype=float), np.asarray(rate, dtype=float)
        inv = (1.0 / tau)[..., None, None]
        return self.A0 + inv * self.A1 + (rate / tau)[..., None, None] * self.A2

    def slices(self, tau, rate=0.0) -> np.ndarray:
        """[A | B] at (tau, rate): (..., n, n+1)."""
        A = self.A(tau, rate)
        B = np.broadcast_to(self.B[:, None], A.shape[:-2] + (self.states, 1))
        return np.concatenate([A, B], axis=-1)


def transport_model(plant: PlantEstimate, nodes: np.ndarray) -> TransportModel:
    """The collocated model of the module docstring for the plant and collocation nodes (s_0 = 0, s_N = 1)."""
    s = np.asarray(nodes, dtype=float)
    if s[0] != 0.0 or s[-1] != 1.0 or np.any(np.diff(s) <= 0):
        raise ValueError("collocation nodes must increase from 0 to 1")
    N = len(s) - 1
    n = N + 2
    D = differentiation_matrix(s)
    A0, A1, A2 = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    A0[0, 0] = -plant.b / plant.m
    A0[0, -1] = -plant.k / plant.m  # the wall force of the delayed position w(1) = w_N
    A0[1, 0] = 1.0
    A1[2:, 1:] = -D[1:, :]
    A2[2:, 1:] = s[1:, None] * D[1:, :]
    B = np.zeros(n)
    B[0] = 1.0 / plant.m
    C = np.zeros(n)
    C[1] = 1.0
    return TransportModel(A0, A1, A2, B, C, s)


# ----------------------------------------------------------------------------------------------- simulation


def simulate_constant(model: TransportModel, u: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """Output x (m) at the control instants of a ZOH force u (N) at constant delay tau (s): y_k = C z_k."""
    n = model.states
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = model.A(tau), model.B
    E = expm_batch(M[None] * dt)[0]
    K = len(u)
    states, _ = affine_scan(np.broadcast_to(E[:n, :n], (K, n, n)), E[None, :n, n] * np.asarray(u)[:, None],
                             np.zeros(n))
    return states @ model.C


# ------------------------------------------------------------------------------------------- identification


@dataclass(frozen=True)
class PlantFit:
    """What ``identify_plant`` found: the estimate, its start (regression on the sensors), the output-error
    residual (max and RMS, m) over all runs, the Gauss-Newton iterations and the delays of the runs (s)."""

    plant: PlantEstimate
    start: PlantEstimate
    max_residual: float
    rms_residual: float
    iterations: int
    delays: tuple[float, ...]


def regression_start(runs: list[dict], dt: float) -> PlantEstimate:
    """A first estimate from the sensors alone: m v' + b v = F_h - F_wall (least squares, v' by central
    differences) and F_wall(t) = k x(t - tau) (least squares, x interpolated at t - tau)."""
    rows, rhs, xd, fw = [], [], [], []
    for run in runs:
        v, fh, f_wall = run["v_device"], run["f_operator"], run["f_wall"]
        acc = (v[2:] - v[:-2]) / (2 * dt)
        rows.append(np.column_stack([acc, v[1:-1]]))
        # the force applied over the step is the held command: average the neighbouring samples' hold
        rhs.append(0.5 * (fh[1:-1] + fh[:-2]) - f_wall[1:-1])
        t = run["t"]
        xd.append(np.interp(t - run["tau"], t, run["x_device"], left=0.0))
        fw.append(f_wall)
    (m, b), *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    x, f = np.concatenate(xd), np.concatenate(fw)
    k = float(x @ f / (x @ x))
    return PlantEstimate(float(m), float(b), k)


def identify_plant(runs: list[dict], dt: float, *, nodes: int = 24) -> PlantFit:
    """Gray-box output-error fit of (m, b, k) to device runs at constant delays.

    runs: device traces (``t``, ``x_device``, ``v_device``, ``f_operator``, ``f_wall``, ``tau``), each at one
    constant delay. The simulator is the transport model with ``nodes`` Chebyshev nodes (exact for a constant
    delay to ~1e-10 m at 24), so the residual is the device's own deviation from the structure; the parameters
    are fitted in log coordinates by Levenberg-Marquardt from ``regression_start``.
    """
    start = regression_start(runs, dt)
    s = collocation_nodes(nodes)
    scale = max(float(np.max(np.abs(r["x_device"]))) for r in runs)

    def residual(theta: np.ndarray) -> np.ndarray:
        plant = PlantEstimate(*np.exp(theta))
        model = transport_model(plant, s)
        return np.concatenate([(simulate_constant(model, r["f_operator"], float(r["tau"][0]), dt) - r["x_device"])
                               / scale for r in runs])

    theta0 = np.log([start.m, start.b, start.k])
    sol = scipy.optimize.least_squares(residual, theta0, method="lm", x_scale=1.0, xtol=1e-12, ftol=1e-14,
                                       gtol=1e-14, diff_step=1e-7)
    res = sol.fun * scale
    return PlantFit(PlantEstimate(*map(float, np.exp(sol.x))), start, float(np.max(np.abs(res))),
                    float(math.sqrt(np.mean(res**2))), int(sol.nfev), tuple(float(r["tau"][0]) for r in runs))


# ---------------------------------------------------------------------------------------- node optimization


def optimize_nodes(plant: PlantEstimate, count: int, delays, inputs: list[np.ndarray], dt: float, *,
                   reference_nodes: int = 30, max_iter: int = 1500) -> np.ndarray:
    """Collocation nodes (count + 1, from 0 to 1) that minimise the 4-norm over the training runs of the
    relative max output error against the ``reference_nodes``-node model, from Chebyshev by Nelder-Mead.

    Training: every input of ``inputs`` (forces at dt) at every delay of ``delays`` (s), constant delays; the
    nodes stay a collocation of the transport, so the rate term and the affine structure are unchanged. This
    is how the shipped ``nodes`` of ``hifi_transform.toml`` were obtained (printed, rounded, stored there).
    """
    reference = transport_model(plant, collocation_nodes(reference_nodes))
    refs = [(tau, u, simulate_constant(reference, u, tau, dt)) for tau in delays for u in inputs]

    def nodes_of(p: np.ndarray) -> np.ndarray:
        c = np.cumsum(np.exp(p))
        return np.concatenate([[0.0], c / c[-1]])

    def cost(p: np.ndarray) -> float:
        model = transport_model(plant, nodes_of(p))
        errors = [np.max(np.abs(simulate_constant(model, u, tau, dt) - y)) / np.max(np.abs(y)) for tau, u, y in refs]
        return float(np.log(np.sum(np.asarray(errors) ** 4) ** 0.25))

    p0 = np.log(np.diff(collocation_nodes(count)))
    sol = scipy.optimize.minimize(cost, p0, method="Nelder-Mead",
                                  options={"maxiter": max_iter, "xatol": 1e-6, "fatol": 1e-9})
    return nodes_of(sol.x)


# ---------------------------------------------------------------------------------------------- transform


def delay_grid(lo: float, hi: float, points: int, spacing: str = "geometric") -> np.ndarray:
    """The tau grid (s): geometric (constant ratio, so linear interpolation of the 1/tau-shaped weights has the
    same relative error everywhere) or uniform."""
    if spacing == "geometric":
        return np.geomspace(lo, hi, points)
    return np.linspace(lo, hi, points)


@dataclass(frozen=True)
class ModeHull:
    """One parameter mode of the transformation: the HOSVD's singular values, its numerical rank, the kept
    count and the convex weights (M, R) on the mode's grid."""

    singular_values: np.ndarray
    rank: int
    kept: int
    weights: np.ndarray


def _unfold(S: np.ndarray, mode: int) -> np.ndarray:
    return np.moveaxis(S, mode, 0).reshape(S.shape[mode], -1)


def mode_hull(S: np.ndarray, mode: int, hull_kind: str, seed: int) -> ModeHull:
    """HOSVD of the tensor S (M1, M2, n, n+1) along parameter mode ``mode`` (all above the rounding level
    kept), then the convex hull ``hull_kind`` of the kept weighting functions (closed form for two)."""

    X = _unfold(S, mode)
    s = np.linalg.svd(X, compute_uv=False)  # all singular values, backward stable
    r = rank(s, numerical_tol(s, X.shape))
    # the r dominant left singular vectors from the Gram matrix: they are separated from the rest by the
    # rounding level, so the Gram's squared conditioning costs them nothing (and the singular vectors of the
    # long unfolding are never formed)
    if X.shape[0] <= X.shape[1]:
        _, V = np.linalg.eigh(X @ X.T)
        U = V[:, ::-1][:, :r]
    else:
        _, V = np.linalg.eigh(X.T @ X)
        U = X @ V[:, ::-1][:, :r] / s[:r]
    W = hull(U, hull_kind, seed=seed)
    return ModeHull(s, r, r, W)


def tp_vertices(S: np.ndarray, *W: np.ndarray) -> np.ndarray:
    """Vertex systems S x_1 pinv(W1) x_2 pinv(W2) ... over the tensor's first len(W) (parameter) modes:
    (R1 R2 ..., n, n+m), vertex (i, j, ...) at the row-major index of its tuple (i R2 + j for two modes)."""
    d = len(W)
    core = S
    for mode, weights in enumerate(W):
        core = np.moveaxis(np.tensordot(np.linalg.pinv(weights), core, axes=([1], [mode])), 0, mode)
    return core.reshape((-1,) + S.shape[d:])


# --------------------------------------------------------------------------------------------- configuration

TRANSFORM_KIND = "structured"
SPACINGS = schema.SPACINGS


def settle_collocation(settings, table) -> None:
    """Check a frozen settings dataclass against its schema ``table`` and, when it gives its collocation ``nodes``,
    set ``collocation`` to their count less one (the structured, network and bilateral kinds' settings)."""
    schema.check_fields(settings, table)
    if settings.nodes is not None:
        object.__setattr__(settings, "collocation", len(settings.nodes) - 1)


@dataclass(frozen=True)
class StructuredSettings:
    """The ``[transform]`` table of a structured transformation (``kind = "structured"``; its keys:
    ``schema.STRUCTURED_SETTINGS``).

    lo, hi, points, spacing: the delay grid (s; lo > 0: the transport's 1/tau); rate_lo, rate_hi, rate_points:
    the rate grid (s/s; rate_points = 0 gives a model scheduled by tau alone, format version 1);
    collocation: N, the delay states (Chebyshev nodes) unless ``nodes`` lists all N + 1 of them from 0 to 1;
    hull: per mode ("cno" and "mvs" give the closed two-vertex form for rank 2); ident_delays (s),
    ident_duration (s), ident_nodes: the device runs the plant is identified from and the simulator's nodes.
    """

    lo: float = 0.002
    hi: float = 0.07
    points: int = 1001
    spacing: str = "geometric"
    rate_lo: float = -0.5
    rate_hi: float = 0.5
    rate_points: int = 11
    collocation: int = 6
    nodes: tuple[float, ...] | None = None
    hull: str = "cno"
    hull_seed: int = 1
    ident_delays: tuple[float, ...] = (0.02, 0.05)
    ident_duration: float = 2.0
    ident_nodes: int = 24

    def __post_init__(self) -> None:
        settle_collocation(self, schema.STRUCTURED_SETTINGS)  # the keys' types, ranges and rules, one schema

    def collocation_nodes(self) -> np.ndarray:
        return np.asarray(self.nodes) if self.nodes is not None else collocation_nodes(self.collocation)

    def grid(self) -> np.ndarray:
        return delay_grid(self.lo, self.hi, self.points, self.spacing)

    def rate_grid(self) -> np.ndarray:
        return np.linspace(self.rate_lo, self.rate_hi, self.rate_points)


def check(config: TransformConfig) -> None:
    """The structured kind's checks across tables, before any work: the device's buffer holds every
    identification delay, and the excitation has energy over an identification run."""
    s, device = config.settings, config.device
    for tau in s.ident_delays:
        plan_delays(tau, tau, Environment(), device)
    if s.ident_duration < device.control_dt:
        raise ConfigError(f"shorter than one control step ({device.control_dt:g} s)", key="transform.ident_duration",
                          value=s.ident_duration)
    u = config.excitation.sample(control_times(s.ident_duration, device.control_dt), device.control_dt)
    if not np.std(u) > 0:
        raise ConfigError("the operator force has no energy (it is constant): nothing to identify the plant from",
                          key="transform.excitation")


def write_outputs(model, out_dir, *, pngs=None) -> list[Path]:
    """Write ``tpmodel.npz`` / ``tpmodel.json`` and the PNGs ``pngs`` (file name -> bytes, drawn by the caller:
    ``testbed.report.rate_figures``) into ``out_dir``, each file atomically; returns the paths written."""
    out = Path(out_dir)
    written = list(save(model, out / "tpmodel"))
    written += [write_atomic(out / name, data) for name, data in (pngs or {}).items()]
    return written


def outline(config: TransformConfig) -> str:
    """What the build will do, in one line."""
    s = config.settings
    rates = f" x {s.rate_points} rates in [{s.rate_lo:g}, {s.rate_hi:g}] s/s" if s.rate_points else ""
    return (f"plant identified from {len(s.ident_delays)} device run(s) of {s.ident_duration:g} s; {s.points} "
            f"delays in [{s.lo:g}, {s.hi:g}] s{rates}, {s.collocation} delay states")


def describe(model) -> str:
    """What the build did, in one line: size, identified plant, reconstruction error."""
    md = model.metadata
    p, t = md["plant"], md["timings"]
    return (f"{model.states} states, {model.n_vertices} {model.hull} vertices; plant identified m = {p['m']:.6g} kg, "
            f"b = {p['b']:.6g} N s/m, k = {p['k']:.6g} N/m (output-error residual {p['max_residual_m']:.3g} m); "
            f"reconstruction error {md['reconstruction_error']:.3g}; build "
            f"{t['identification_s'] + t['transform_s']:.2f} s")


# -------------------------------------------------------------------------------------------------- build


def identification_runs(config: TransformConfig) -> list[dict]:
    """The device runs the plant is identified from: the excitation at each identification delay."""

    s = config.settings
    return [simulate(config.plant, Environment(), config.device, Constant(tau), config.excitation,
                     s.ident_duration).trace for tau in s.ident_delays]


def build(config: TransformConfig, *, plant_fit: PlantFit | None = None, progress=None):
    """The structured TP model of ``config``: identify the plant from the device (or take ``plant_fit``),
    collocate the transport, sample S(tau, rate) on the grid, HOSVD and hull per mode, vertices. Returns a
    ``RateTPModel`` (format 2), or with ``rate_points = 0`` a one-parameter ``TPModel`` (format 1, tau only).
    ``progress(stage, done, total)`` follows the identification."""
    s = config.settings
    timings = {}
    t0 = time.perf_counter()
    if plant_fit is None:
        if progress is not None:
            progress("identify plant", 0, 1)
        plant_fit = identify_plant(identification_runs(config), config.device.control_dt, nodes=s.ident_nodes)
        if progress is not None:
            progress("identify plant", 1, 1)
    fit = plant_fit
    timings["identification_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    model = transport_model(fit.plant, s.collocation_nodes())
    C, D = model.C[None, :], np.zeros((1, 1))
    grid = s.grid()
    meta = {"kind": TRANSFORM_KIND, "settings_hash": config.settings_hash, "config": config.config,
            "collocation_nodes": model.nodes.tolist(),
            "plant": {"m": fit.plant.m, "b": fit.plant.b, "k": fit.plant.k,
                      "start": {"m": fit.start.m, "b": fit.start.b, "k": fit.start.k},
                      "max_residual_m": fit.max_residual, "rms_residual_m": fit.rms_residual,
                      "evaluations": fit.iterations, "delays_s": list(fit.delays)}}
    if s.rate_points == 0:
        S = model.slices(grid)[:, None]  # (M1, 1, n, n+1)
        h1 = mode_hull(S, 0, s.hull, s.hull_seed)
        vertices = tp_vertices(S, h1.weights, np.ones((1, 1)))
        S_hat = np.einsum("ir,rab->iab", h1.weights, vertices)
        meta["reconstruction_error"] = float(np.max(np.abs(S_hat - S[:, 0])) / np.max(np.abs(S)))
        timings["transform_s"] = time.perf_counter() - t1
        meta["timings"] = timings
        return TPModel(grid=grid, weights_table=h1.weights, vertices=vertices, C=C, D=D, hull=s.hull,
                       singular_values=h1.singular_values, rank=h1.rank, kept=h1.kept, metadata=meta)
    rates = s.rate_grid()
    S = model.slices(grid[:, None], rates[None, :])  # (M1, M2, n, n+1)
    h1, h2 = mode_hull(S, 0, s.hull, s.hull_seed), mode_hull(S, 1, s.hull, s.hull_seed)
    vertices = tp_vertices(S, h1.weights, h2.weights)
    R2 = h2.weights.shape[1]
    S_hat = np.einsum("ir,js,rsab->ijab", h1.weights, h2.weights,
                      vertices.reshape((-1, R2) + vertices.shape[1:]))
    meta["reconstruction_error"] = float(np.max(np.abs(S_hat - S)) / np.max(np.abs(S)))
    timings["transform_s"] = time.perf_counter() - t1
    meta["timings"] = timings
    return RateTPModel(grid=grid, weights_table=h1.weights, rate_grid=rates, rate_weights_table=h2.weights,
                       vertices=vertices, C=C, D=D, hull=s.hull, singular_values=h1.singular_values,
                       rate_singular_values=h2.singular_values, rank=(h1.rank, h2.rank), kept=(h1.kept, h2.kept),
                       metadata=meta)


KIND = TransformKind(TRANSFORM_KIND, StructuredSettings, schema.STRUCTURED_EXCITATION_DEFAULT,
                     ("tpmodel.npz", "tpmodel.json"), build=build, write=write_outputs, check=check,
                     outline=outline, describe=describe, figures="testbed.report.rate_figures:structured_figures")
"""The structured kind's entry of the registry (``testbed.tp.kinds``)."""
