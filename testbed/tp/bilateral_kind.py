"""The TP model of the bilateral loop scheduled by both of its delays (``[transform] kind = "bilateral"``): the plant
parts identified from bilateral device runs (gray-box output error), the forward and the backward delay written as
collocated transports, and the extended TP model transformation over the two delays (one HOSVD and one convex
hull per delay), saved as a ``tpmodel.BilateralTPModel`` (format version 4; docs/bilateral.md, "The TP model of
the bilateral loop").

The model (state z = [v, x, v_s, x_s, wf_1 .. wf_N, wb_1 .. wb_N], m/s and m, then N):

- master: m v' = F_h - b v - wb_N, x' = v (the backward channel's output wb_N = F_fb(t - tau_b));
- slave: mass v_s' = F_c - damping v_s - f, x_s' = v_s, with F_c = wf_N - coupling_k x_s - coupling_b v_s (the
  forward channel's output wf_N = c(t - tau_f), c = coupling_k x + coupling_b v) and f = wall_k x_s + wall_b v_s
  in permanent contact (the wall's face at the slave's start), 0 in free space;
- the channels, known transports (not identified): w(s, t) = signal(t - s tau) on s in [0, 1] obeys
  w_t = -(1 / tau) w_s, collocated at nodes 0 = s_0 < ... < s_N = 1 with w_0 the signal itself: c for the
  forward channel, F_fb = f (position-force) or F_c (position-position) for the backward one.

So A(tau_b, tau_f) = A0 + Ab / tau_b + Af / tau_f, B and C constant: sampled on a grid of (tau_b, tau_f) the
tensor has rank 2 in each delay's mode ({1, 1/tau}), the hull per mode is the closed two-vertex form, and the TP
model has 2 x 2 = 4 vertices whatever N. Every loop through the channels crosses both, yet each channel keeps its
own delay: the transient depends on both, the roots on their sum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics import bilateral as _bilateral
from testbed.physics.device import control_times
from testbed.physics.profiles import Constant
from testbed.tp import structured
from testbed.tp.lti import affine_scan, expm_batch
from testbed.tp.settings import TransformConfig, TransformKind
from testbed.tp.structured import (
    collocation_nodes,
    delay_grid,
    differentiation_matrix,
    mode_hull,
    settle_collocation,
    tp_vertices,
)
from testbed.tp.tpmodel import BilateralTPModel

TRANSFORM_KIND = "bilateral"
#: the wall's face in the identification runs of a free-space model (m): out of the slave's reach
FREE_WALL_X = 0.5
#: the keys of ``[transform]`` an experiment's ``auto`` surrogate takes from its ``[remote]`` table
#: the output-error fit's evaluations per (parameter + 1): about five Levenberg-Marquardt iterations
MAX_EVALUATIONS_PER_PARAMETER = 5
REMOTE_KEYS = ("architecture", "mass", "damping", "coupling_k", "coupling_b", "wall_k", "wall_b")


@dataclass(frozen=True)
class BilateralSettings:
    """The ``[transform]`` table of kind ``bilateral`` (its keys: ``schema.BILATERAL_SETTINGS``; units there).

    lo, hi, points: the backward delay's grid; forward_lo, forward_hi, forward_points: the forward one's; spacing
    of both; collocation or nodes: each channel's transport; hull, hull_seed: per mode; architecture, contact and
    the remote side (mass ... wall_b) of the identification runs; ident_forward, ident_backward (paired),
    ident_duration, ident_nodes: the runs the plant parts are identified from and the identification's simulator.
    """

    lo: float = 0.002
    hi: float = 0.05
    points: int = 101
    forward_lo: float = 0.002
    forward_hi: float = 0.05
    forward_points: int = 101
    spacing: str = "geometric"
    collocation: int = 6
    nodes: tuple[float, ...] | None = None
    hull: str = "cno"
    hull_seed: int = 1
    architecture: str = "position-force"
    contact: bool = False
    mass: float = 1.0
    damping: float = 10.0
    coupling_k: float = 2000.0
    coupling_b: float = 50.0
    wall_k: float = 1e4
    wall_b: float = 10.0
    ident_forward: tuple[float, ...] = (0.01, 0.03)
    ident_backward: tuple[float, ...] = (0.03, 0.01)
    ident_duration: float = 2.0
    ident_nodes: int = 24

    def __post_init__(self) -> None:
        settle_collocation(self, schema.BILATERAL_SETTINGS)

    # the same nodes and backward grid as the structured kind's
    collocation_nodes = structured.StructuredSettings.collocation_nodes
    grid = structured.StructuredSettings.grid

    def forward_grid(self) -> np.ndarray:
        """The forward delays of the grid, s."""
        return delay_grid(self.forward_lo, self.forward_hi, self.forward_points, self.spacing)

    def remote(self) -> _bilateral.Remote:
        """The remote side of the identification runs: the wall at the slave's start in contact, else out of reach."""
        return _bilateral.Remote(kind="mujoco", architecture=self.architecture, mass=self.mass, damping=self.damping,
                                 coupling_k=self.coupling_k, coupling_b=self.coupling_b,
                                 wall_x=0.0 if self.contact else FREE_WALL_X, wall_k=self.wall_k, wall_b=self.wall_b)


# ------------------------------------------------------------------------------------------------ the model


@dataclass(frozen=True)
class BilateralPlant:
    """The plant parts: master m (kg), b (N s/m); slave mass (kg), damping (N s/m); coupling_k (N/m), coupling_b
    (N s/m); wall_k (N/m), wall_b (N s/m) (used in contact only)."""

    m: float
    b: float
    mass: float
    damping: float
    coupling_k: float
    coupling_b: float
    wall_k: float = 0.0
    wall_b: float = 0.0

    def vector(self, contact: bool) -> np.ndarray:
        values = [self.m, self.b, self.mass, self.damping, self.coupling_k, self.coupling_b]
        return np.array(values + ([self.wall_k, self.wall_b] if contact else []))

    @classmethod
    def of(cls, values) -> BilateralPlant:
        return cls(*map(float, values))


@dataclass(frozen=True)
class BilateralTransport:
    """A(tau_b, tau_f) = A0 + Ab / tau_b + Af / tau_f, B (n,), C (2, n): the master's and the slave's positions
    (units: 1/s, per N, dimensionless); nodes: each channel's collocation nodes."""

    A0: np.ndarray
    Ab: np.ndarray
    Af: np.ndarray
    B: np.ndarray
    C: np.ndarray
    nodes: np.ndarray

    @property
    def states(self) -> int:
        return int(self.B.shape[0])

    def A(self, tau_b, tau_f) -> np.ndarray:
        """The system matrix at the delays (s); broadcast over arrays: (..., n, n)."""
        inv_b = (1.0 / np.asarray(tau_b, dtype=float))[..., None, None]
        inv_f = (1.0 / np.asarray(tau_f, dtype=float))[..., None, None]
        return self.A0 + inv_b * self.Ab + inv_f * self.Af

    def slices(self, tau_b, tau_f) -> np.ndarray:
        """[A | B] at the delays: (..., n, n+1)."""
        A = self.A(tau_b, tau_f)
        B = np.broadcast_to(self.B[:, None], A.shape[:-2] + (self.states, 1))
        return np.concatenate([A, B], axis=-1)


def transport_model(plant: BilateralPlant, nodes: np.ndarray, architecture: str, contact: bool) -> BilateralTransport:
    """The collocated model of the module docstring (the same nodes for both channels)."""
    s = np.asarray(nodes, dtype=float)
    if s[0] != 0.0 or s[-1] != 1.0 or np.any(np.diff(s) <= 0):
        raise ValueError("collocation nodes must increase from 0 to 1")
    N = len(s) - 1
    n = 4 + 2 * N
    D = differentiation_matrix(s)
    V, X, VS, XS = 0, 1, 2, 3
    wf = np.arange(4, 4 + N)  # wf_1 .. wf_N
    wb = np.arange(4 + N, 4 + 2 * N)
    A0, Ab, Af = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    kw, bw = (plant.wall_k, plant.wall_b) if contact else (0.0, 0.0)
    A0[V, V], A0[V, wb[-1]] = -plant.b / plant.m, -1.0 / plant.m
    A0[X, V] = 1.0
    A0[VS, wf[-1]] = 1.0 / plant.mass
    A0[VS, XS] = -(plant.coupling_k + kw) / plant.mass
    A0[VS, VS] = -(plant.coupling_b + plant.damping + bw) / plant.mass
    A0[XS, VS] = 1.0
    forward = np.zeros(n)  # c = coupling_k x + coupling_b v, the forward channel's input
    forward[X], forward[V] = plant.coupling_k, plant.coupling_b
    backward = np.zeros(n)  # F_fb: the contact force, or the coupling force computed on the slave side
    if architecture == "position-force":
        backward[XS], backward[VS] = kw, bw
    else:
        backward[wf[-1]], backward[XS], backward[VS] = 1.0, -plant.coupling_k, -plant.coupling_b
    for A, rows, signal in ((Af, wf, forward), (Ab, wb, backward)):
        A[rows, :] -= np.outer(D[1:, 0], signal)  # w_0: the channel's input
        A[np.ix_(rows, rows)] -= D[1:, 1:]
    B = np.zeros(n)
    B[V] = 1.0 / plant.m
    C = np.zeros((2, n))
    C[0, X], C[1, XS] = 1.0, 1.0
    return BilateralTransport(A0, Ab, Af, B, C, s)


def simulate_constant(model: BilateralTransport, u: np.ndarray, tau_b: float, tau_f: float, dt: float) -> np.ndarray:
    """Outputs (K, 2): x and x_s (m) at the control instants of a ZOH force u (N) at constant delays (s)."""
    n = model.states
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = model.A(tau_b, tau_f), model.B
    E = expm_batch(M[None] * dt)[0]
    states, _ = affine_scan(np.broadcast_to(E[:n, :n], (len(u), n, n)), E[None, :n, n] * np.asarray(u)[:, None],
                            np.zeros(n))
    return states @ model.C.T


# ------------------------------------------------------------------------------------------- identification


@dataclass(frozen=True)
class BilateralFit:
    """What ``identify_plant`` found: the estimate, its start (regressions on the sensors), the output-error residual
    (max and RMS, m, over both positions of every run), function evaluations, and the runs' (tau_f, tau_b) (s)."""

    plant: BilateralPlant
    start: BilateralPlant
    max_residual: float
    rms_residual: float
    evaluations: int
    delays: tuple[tuple[float, float], ...]


def _least_squares(rows: list[np.ndarray], rhs: list[np.ndarray]) -> np.ndarray:
    solution, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    return solution


def regression_start(runs: list[dict], dt: float, contact: bool) -> BilateralPlant:
    """A first estimate from the sensors alone (least squares, accelerations by central differences): the master
    m v' + b v = F_h - F_fb (the held operator force averaged over the neighbouring steps), the slave
    mass v_s' + damping v_s = F_c - f, the coupling F_c = coupling_k (x(t - tau_f) - x_s) + coupling_b (v(t - tau_f)
    - v_s) (the master's samples interpolated at t - tau_f), and in contact the wall f = wall_k x_s + wall_b v_s."""
    master, master_rhs, slave, slave_rhs, coupling, coupling_rhs, wall, wall_rhs = ([] for _ in range(8))
    for run in runs:
        t, v, vs = run["t"], run["v_device"], run["v_remote"]
        fh, fw, fc, f = run["f_operator"], run["f_wall"], run["f_coupling"], run["f_contact"]
        master.append(np.column_stack([(v[2:] - v[:-2]) / (2 * dt), v[1:-1]]))
        master_rhs.append(0.5 * (fh[1:-1] + fh[:-2]) - fw[1:-1])
        slave.append(np.column_stack([(vs[2:] - vs[:-2]) / (2 * dt), vs[1:-1]]))
        slave_rhs.append(fc[1:-1] - f[1:-1])
        late = t - run["tau_forward"]
        xd = np.interp(late, t, run["x_device"], left=0.0)
        vd = np.interp(late, t, v, left=0.0)
        coupling.append(np.column_stack([xd - run["x_remote"], vd - vs]))
        coupling_rhs.append(fc)
        if contact:
            touch = f > 0
            wall.append(np.column_stack([run["x_remote"][touch], vs[touch]]))
            wall_rhs.append(f[touch])
    m, b = _least_squares(master, master_rhs)
    mass, damping = _least_squares(slave, slave_rhs)
    kc, bc = _least_squares(coupling, coupling_rhs)
    kw, bw = _least_squares(wall, wall_rhs) if contact else (0.0, 0.0)
    return BilateralPlant(float(m), float(b), float(mass), float(damping), float(kc), float(bc), float(kw), float(bw))


def identify_plant(runs: list[dict], dt: float, architecture: str, contact: bool, *, nodes: int = 24) -> BilateralFit:
    """Gray-box output-error fit of the plant parts to bilateral device runs at constant delays.

    runs: device traces (the bilateral loop's series), each at one constant delay pair. The simulator is the
    transport model with ``nodes`` Chebyshev nodes per channel, so the residual is the device's own deviation from
    the structure; the parameters (master, slave, coupling; the wall in contact) are fitted in log coordinates by
    Levenberg-Marquardt from ``regression_start``, on both positions (each scaled by its largest value).
    """
    start = regression_start(runs, dt, contact)
    s = collocation_nodes(nodes)
    scale = np.array([[max(float(np.max(np.abs(r[key]))) for r in runs) for key in ("x_device", "x_remote")]])
    outputs = [np.column_stack([r["x_device"], r["x_remote"]]) for r in runs]

    def residual(theta: np.ndarray) -> np.ndarray:
        model = transport_model(BilateralPlant.of(np.exp(theta)), s, architecture, contact)
        return np.concatenate([((simulate_constant(model, r["f_operator"], float(r["tau"][0]),
                                                   float(r["tau_forward"][0]), dt) - y) / scale).ravel()
                               for r, y in zip(runs, outputs, strict=True)])

    theta0 = np.log(np.maximum(start.vector(contact), 1e-9))
    # from the regression start (within ~5e-7 m of the runs) a few iterations reach the device's own deviation from
    # the structure (~1e-7 m); past that the residual is flat and LM would use its 100 (p + 1) evaluations for
    # nothing (measured: 1.279e-7 m after 30 evaluations, 1.291e-7 after 100, 1.310e-7 after 600)
    sol = scipy.optimize.least_squares(residual, theta0, method="lm", xtol=1e-12, ftol=1e-14, gtol=1e-14,
                                       diff_step=1e-7, max_nfev=MAX_EVALUATIONS_PER_PARAMETER * (len(theta0) + 1))
    res = (sol.fun.reshape(-1, 2) * scale).ravel()
    return BilateralFit(BilateralPlant.of(np.exp(sol.x)), start, float(np.max(np.abs(res))),
                        float(math.sqrt(np.mean(res ** 2))), int(sol.nfev),
                        tuple((float(r["tau_forward"][0]), float(r["tau"][0])) for r in runs))


# --------------------------------------------------------------------------------------------- configuration


def _excitation(config: TransformConfig) -> np.ndarray:
    s = config.settings
    return config.excitation.sample(control_times(s.ident_duration, config.device.control_dt), config.device.control_dt)


def check(config: TransformConfig) -> None:
    """Before any work: each identification run's physics plan (its buffers), an excitation with energy and, for a
    model in contact, one that keeps pushing (F_h > 0 throughout: a pull would lift the slave off the wall)."""
    s = config.settings
    for tau_f, tau_b in zip(s.ident_forward, s.ident_backward, strict=True):
        _bilateral.plan_channels(Constant(tau_b), Constant(tau_f), s.remote(), config.device)
    if s.ident_duration < config.device.control_dt:
        raise ConfigError(f"shorter than one control step ({config.device.control_dt:g} s)",
                          key="transform.ident_duration", value=s.ident_duration)
    u = _excitation(config)
    if not np.std(u) > 0:
        raise ConfigError("the operator force has no energy (it is constant): nothing to identify the plant from",
                          key="transform.excitation")
    if s.contact and not np.min(u) > 0:
        raise ConfigError(f"a model in contact is identified from runs that keep the slave pressed against the wall: "
                          f"the excitation reaches {np.min(u):g} N (give an offset above its amplitude)",
                          key="transform.excitation")


def identification_runs(config: TransformConfig) -> list[dict]:
    """The bilateral device runs the plant parts are identified from: the excitation at each delay pair, the slave
    pressed against the wall (contact) or with the wall out of reach; ConfigError if a contact run loses contact."""
    s = config.settings
    remote = s.remote()
    runs = []
    for tau_f, tau_b in zip(s.ident_forward, s.ident_backward, strict=True):
        run = _bilateral.simulate(config.plant, remote, _bilateral.Operator(), config.device, Constant(tau_b),
                                  Constant(tau_f), config.excitation, s.ident_duration)
        if run.stopped is not None:
            raise ConfigError(f"the identification run at tau_f = {tau_f:g} s, tau_b = {tau_b:g} s is unstable "
                              f"({run.stopped})", key="transform.ident_forward")
        f = run.trace["f_contact"]
        moving = np.flatnonzero(f > 0)
        if s.contact and (not moving.size or np.any(f[moving[0]:] <= 0)):
            raise ConfigError(f"the identification run at tau_f = {tau_f:g} s, tau_b = {tau_b:g} s loses contact with "
                              "the wall: a push that keeps the slave pressed is needed", key="transform.excitation")
        if not s.contact and np.any(f > 0):
            raise ConfigError("the free-space identification run reaches the wall", key="transform.ident_duration",
                              value=s.ident_duration)
        runs.append(run.trace)
    return runs


#: ``tpmodel.npz`` / ``tpmodel.json`` (``tpmodel.save`` writes a bilateral model as format version 4), as the
#: structured kind writes its own
write_outputs = structured.write_outputs


def outline(config: TransformConfig) -> str:
    """What the build will do, in one line."""
    s = config.settings
    return (f"{s.architecture} loop {'in contact' if s.contact else 'in free space'}: plant parts identified from "
            f"{len(s.ident_forward)} bilateral device run(s) of {s.ident_duration:g} s; {s.points} backward x "
            f"{s.forward_points} forward delays, {s.collocation} delay states per channel")


def describe(model) -> str:
    """What the build did, in one line."""
    md = model.metadata
    p, t = md["plant"], md["timings"]
    return (f"{model.states} states, {model.n_vertices} {model.hull} vertices ({' x '.join(map(str, model.kept))}); "
            f"plant parts identified (output-error residual {p['max_residual_m']:.3g} m); reconstruction error "
            f"{md['reconstruction_error']:.3g}; build {t['identification_s'] + t['transform_s']:.2f} s")


def experiment_keys(exp) -> list[tuple[str, object]]:
    """The ``[transform]`` keys an experiment's ``auto`` surrogate sets (``plan``): its remote side, and contact
    when its wall's face is at the slave's start (``remote.wall_x = 0``: pressed from the first motion)."""
    return [*((f"transform.{key}", getattr(exp.remote, key)) for key in REMOTE_KEYS),
            ("transform.contact", exp.remote.wall_x == 0.0)]


# -------------------------------------------------------------------------------------------------- build


def build(config: TransformConfig, *, plant_fit: BilateralFit | None = None, progress=None) -> BilateralTPModel:
    """The bilateral TP model of ``config``: identify the plant parts from the device (or take ``plant_fit``),
    collocate both transports, sample S(tau_b, tau_f) on the grid, HOSVD and hull per delay, vertices."""
    s = config.settings
    timings = {}
    t0 = time.perf_counter()
    if plant_fit is None:
        if progress is not None:
            progress("identify plant", 0, 1)
        plant_fit = identify_plant(identification_runs(config), config.device.control_dt, s.architecture, s.contact,
                                   nodes=s.ident_nodes)
        if progress is not None:
            progress("identify plant", 1, 1)
    fit = plant_fit
    timings["identification_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    model = transport_model(fit.plant, s.collocation_nodes(), s.architecture, s.contact)
    grid, forward = s.grid(), s.forward_grid()
    S = model.slices(grid[:, None], forward[None, :])  # (M1, M2, n, n+1)
    h1, h2 = mode_hull(S, 0, s.hull, s.hull_seed), mode_hull(S, 1, s.hull, s.hull_seed)
    vertices = tp_vertices(S, h1.weights, h2.weights)
    R2 = h2.weights.shape[1]
    S_hat = np.einsum("ir,js,rsab->ijab", h1.weights, h2.weights, vertices.reshape((-1, R2) + vertices.shape[1:]))
    timings["transform_s"] = time.perf_counter() - t1
    plant = {k: getattr(fit.plant, k) for k in ("m", "b", "mass", "damping", "coupling_k", "coupling_b")}
    if s.contact:
        plant.update(wall_k=fit.plant.wall_k, wall_b=fit.plant.wall_b)
    start = {k: getattr(fit.start, k) for k in plant}
    meta = {"kind": TRANSFORM_KIND, "settings_hash": config.settings_hash, "config": config.config,
            "architecture": s.architecture, "contact": s.contact, "collocation_nodes": model.nodes.tolist(),
            "plant": {**plant, "start": start, "max_residual_m": fit.max_residual,
                      "rms_residual_m": fit.rms_residual, "evaluations": fit.evaluations,
                      "delays_s": [list(d) for d in fit.delays]},
            "reconstruction_error": float(np.max(np.abs(S_hat - S)) / np.max(np.abs(S))), "timings": timings}
    return BilateralTPModel(grid=grid, weights_table=h1.weights, forward_grid=forward,
                            forward_weights_table=h2.weights, vertices=vertices, C=model.C[:1], D=np.zeros((1, 1)),
                            hull=s.hull, singular_values=h1.singular_values,
                            forward_singular_values=h2.singular_values, rank=(h1.rank, h2.rank),
                            kept=(h1.kept, h2.kept), metadata=meta)


KIND = TransformKind(TRANSFORM_KIND, BilateralSettings, schema.BILATERAL_EXCITATION_DEFAULT,
                     ("tpmodel.npz", "tpmodel.json"), build=build, write=write_outputs, check=check,
                     outline=outline, describe=describe, loop="bilateral", experiment_keys=experiment_keys)
"""The bilateral kind's entry of the registry (``testbed.tp.kinds``)."""
