"""The TP model of the PHANToM's delayed loop scheduled by the delay and the pose (``[transform] kind =
"phantom_pose"``): the tip-space inverse inertia identified from the device's own runs at every grid point
(tau, q2, q3), the delay written as a collocated transport, and the extended TP model transformation over those
modes (one HOSVD and one convex hull per mode), saved as a ``tpmodel.ModesTPModel`` (format version 5;
docs/tp-pose.md).

The model, linearized about a rest pose q (gravity compensated; the velocity terms C(q, q') q' are second order),
in the tip's displacement x from the start (m, three axes) with the tip-space inverse inertia
P(q) = J(q) M(q)^-1 J(q)^T (1/kg):

    x'' = P(q) (F_h - b x' - k x(t - tau))

(b the tip damper, N s/m; k the paper's spring per axis, N/m). P depends on q2 and q3 only: q1 turns the whole arm
about the vertical, so M does not depend on it and J(q1, q2, q3) = R(q1) J(0, q2, q3) with R(q1) the rotation
about the vertical axis, hence P(q) = R(q1) P(0, q2, q3) R(q1)^T. The model is therefore written in the arm's
frame (the workspace frame at q1 = 0) and scheduled by (tau, q2, q3); q1 enters as that known rotation of the
inputs, states and outputs (exact, since b and k are the same on every axis), not as a mode: a mode in q1 would
be R P R^T sampled on a grid, rank 3 ({1, cos 2 q1, sin 2 q1}), tripling the vertices for what is known in closed
form.

State z = [v (3), x (3), w_1 (3), ..., w_N (3)], the axes innermost (index 3 j + axis), with the transport
w(s, t) = x(t - s tau) collocated at nodes 0 = s_0 < ... < s_N = 1 (w_0 = x), w_t = -(1 / tau) w_s:

    A(tau, P) = E_vv (x) (-b P) + E_vw (x) (-k P) + E_xv (x) I + (1 / tau) T (x) I,  B = e_v (x) P,  C = e_x (x) I

so A is affine in 1/tau (rank 2 in the delay's mode, whose weights are therefore interpolated linearly in 1/tau
between grid delays: exact for them) and linear in P (rank at most 6 in the pose's modes, the entries of the
symmetric P).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics import device3 as _device3
from testbed.physics import phantom as _phantom
from testbed.physics.device import Environment, control_times, plan_delays
from testbed.physics.profiles import Constant
from testbed.tp import structured
from testbed.tp.hosvd import numerical_tol, rank
from testbed.tp.hull import hull as _hull
from testbed.tp.lti import expm_batch
from testbed.tp.settings import MAX_PHYSICS_STEPS, TransformConfig, TransformKind
from testbed.tp.structured import ModeHull, collocation_nodes, delay_grid, differentiation_matrix
from testbed.tp.tpmodel import ModesTPModel

TRANSFORM_KIND = "phantom_pose"
PHANTOM = "phantom_premium_1_5"
#: the unit of each scheduling parameter
UNITS = {"tau": "s", "q2": "rad", "q3": "rad"}
#: the output-error fit's evaluations per (parameter + 1): enough Levenberg-Marquardt iterations from the regression
MAX_EVALUATIONS_PER_PARAMETER = 10
#: the symmetric P's six entries, in the order of the fit's parameter vector
_UPPER = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class PoseSettings:
    """The ``[transform]`` table of kind ``phantom_pose`` (its keys and units: ``schema.POSE_SETTINGS``).

    parameters: the modes ("tau,q2,q3", or one joint angle left out and held at ``pose``); lo, hi, points,
    spacing: the delay grid (s); q2_lo .. q3_points: the joint angles' grids (rad); collocation: the model's
    delay states per axis; hull, hull_seed, rel_tol: per mode; ident_duration (s), ident_nodes: the identification
    runs (three per grid point, the excitation along each axis of the arm's frame) and their simulator."""

    parameters: str = "tau,q2,q3"
    lo: float = 0.005
    hi: float = 0.04
    points: int = 6
    spacing: str = "geometric"
    q2_lo: float = -0.1
    q2_hi: float = 0.5
    q2_points: int = 4
    q3_lo: float = 0.0
    q3_hi: float = 0.6
    q3_points: int = 4
    pose: tuple[float, ...] = (0.2, 0.3)
    collocation: int = 8
    hull: str = "mvs"
    hull_seed: int = 1
    rel_tol: float = 0.0
    ident_duration: float = 0.5
    ident_nodes: int = 16

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.POSE_SETTINGS)

    @property
    def names(self) -> tuple[str, ...]:
        """The modes' names, the delay first."""
        return tuple(self.parameters.split(","))

    def axis(self, name: str) -> np.ndarray:
        """The grid of a parameter (s or rad); a joint angle left out of the modes: its held value alone."""
        if name == "tau":
            return delay_grid(self.lo, self.hi, self.points, self.spacing)
        index = ("q2", "q3").index(name)
        if name not in self.names:
            return np.array([float(self.pose[index])])
        lo, hi, count = (getattr(self, f"{name}_{part}") for part in ("lo", "hi", "points"))
        return np.linspace(lo, hi, count)

    def grids(self) -> tuple[np.ndarray, ...]:
        """The modes' grids, in the order of ``names``."""
        return tuple(self.axis(name) for name in self.names)


# ------------------------------------------------------------------------------------------------ the model


@dataclass(frozen=True)
class PoseTransport:
    """The collocated model of the module docstring with unit P: the (2 + N) x (2 + N) patterns of the damper
    (E_vv), the spring (E_vw), the kinematics (E_xv), the transport (T, per 1/tau), the input row e_v and the
    output row e_x; nodes: the collocation nodes."""

    Evv: np.ndarray
    Evw: np.ndarray
    Exv: np.ndarray
    T: np.ndarray
    ev: np.ndarray
    ex: np.ndarray
    nodes: np.ndarray

    @property
    def states(self) -> int:
        return 3 * len(self.ev)

    def slice(self, tau: float, P: np.ndarray, b: float, k: float) -> np.ndarray:
        """[A | B] (n, n + 3) at delay tau (s) and inverse inertia P (3 x 3, 1/kg) in the arm's frame."""
        eye = np.eye(3)
        A = (np.kron(self.Evv, -b * P) + np.kron(self.Evw, -k * P) + np.kron(self.Exv, eye)
             + np.kron(self.T, eye) / tau)
        return np.concatenate([A, np.kron(self.ev[:, None], P)], axis=1)

    @property
    def C(self) -> np.ndarray:
        """(3, n): the tip's displacement x."""
        return np.kron(self.ex[None, :], np.eye(3))


def transport(nodes: np.ndarray) -> PoseTransport:
    """The patterns of ``PoseTransport`` for collocation nodes 0 = s_0 < ... < s_N = 1."""
    s = np.asarray(nodes, dtype=float)
    N = len(s) - 1
    D = differentiation_matrix(s)
    size = 2 + N  # v, x (= w_0), w_1 .. w_N
    Evv, Evw, Exv, T = (np.zeros((size, size)) for _ in range(4))
    Evv[0, 0], Evw[0, size - 1], Exv[1, 0] = 1.0, 1.0, 1.0
    T[2:, 1:] = -D[1:, :]
    ev, ex = np.zeros(size), np.zeros(size)
    ev[0], ex[1] = 1.0, 1.0
    return PoseTransport(Evv, Evw, Exv, T, ev, ex, s)


rotation = _phantom.base_rotation


def inverse_inertia(q) -> np.ndarray:
    """P(q) = J M^-1 J^T (1/kg), the closed form (``phantom``) in the workspace frame: the exact reference of the
    identified one."""
    J = _phantom.PAPER_TO_WORLD @ _phantom.jacobian(q)
    return J @ np.linalg.solve(_phantom.mass_matrix(q), J.T)


def simulate_transport(model: PoseTransport, P: np.ndarray, b: float, k: float, tau: float, forces: np.ndarray,
                       dt: float) -> np.ndarray:
    """Tip displacements (R, K, 3) m at the control instants of R runs of ZOH forces (R, K, 3) N, from rest, at a
    constant delay tau (s): the exact zero-order-hold recursion of the collocated model."""
    n = model.states
    M = np.zeros((n + 3, n + 3))
    M[:n, :] = model.slice(tau, P, b, k)
    E = expm_batch(M[None] * dt)[0]
    forces = np.asarray(forces, dtype=float)
    Phi, g = E[:n, :n], np.einsum("ij,rkj->kir", E[:n, n:], forces)  # (K, n, R)
    states = np.zeros((forces.shape[1], n, forces.shape[0]))
    for i in range(len(states) - 1):  # one transition for every run: the recursion itself, the runs side by side
        states[i + 1] = Phi @ states[i] + g[i]
    return np.einsum("pn,knr->rkp", model.C, states)


# ------------------------------------------------------------------------------------------- identification


@dataclass(frozen=True)
class PoseFit:
    """What ``identify_point`` found at one grid point: the inverse inertia P (3 x 3, 1/kg, arm's frame), its
    regression start, the output-error residual (max and RMS, m, over the three runs' three axes) and the
    function evaluations."""

    P: np.ndarray
    start: np.ndarray
    max_residual: float
    rms_residual: float
    evaluations: int


def _symmetric(theta: np.ndarray) -> np.ndarray:
    P = np.zeros((3, 3))
    for value, (i, j) in zip(theta, _UPPER, strict=True):
        P[i, j] = P[j, i] = value
    return P


def run_series(trace) -> dict[str, np.ndarray]:
    """The (K, 3) series of a three-axis run an identification reads: the tip's displacement from its start x (m),
    velocity v (m/s), the operator's force f (N) and the remote force on the tip r = -f_wall (N)."""
    return {"x": np.asarray(trace["x_device"]), "v": np.asarray(trace["v_device"]),
            "f": np.asarray(trace["f_operator"]), "r": -np.asarray(trace["f_wall"])}


def regression_start(runs: list[dict[str, np.ndarray]], dt: float, b: float) -> np.ndarray:
    """P from the sensors alone (least squares over every run, accelerations by central differences):
    x'' = P (F_h - b v + F_remote), the held operator force averaged over the neighbouring steps, the remote
    force the delayed spring's as measured; symmetrized."""
    rows, rhs = [], []
    for run in runs:
        v, f, r = run["v"], run["f"], run["r"]
        rhs.append((v[2:] - v[:-2]) / (2 * dt))
        rows.append(0.5 * (f[1:-1] + f[:-2]) - b * v[1:-1] + r[1:-1])
    solution, *_ = np.linalg.lstsq(np.vstack(rows), np.vstack(rhs), rcond=None)
    return 0.5 * (solution + solution.T)


def identify_point(runs: list[dict[str, np.ndarray]], tau: float, dt: float, b: float, k: float, *,
                   nodes: int = 16) -> PoseFit:
    """Gray-box output-error fit of P (six entries) to the runs at one grid point: the simulator is the collocated
    transport with ``nodes`` Chebyshev nodes per axis fed the runs' operator force, the residual the tip's
    displacement (scaled by its largest), Levenberg-Marquardt from ``regression_start``."""
    start = regression_start(runs, dt, b)
    model = transport(collocation_nodes(nodes))
    scale = max(float(np.max(np.abs(run["x"]))) for run in runs)

    forces, positions = np.stack([run["f"] for run in runs]), np.stack([run["x"] for run in runs])

    def residual(theta: np.ndarray) -> np.ndarray:
        return ((simulate_transport(model, _symmetric(theta), b, k, tau, forces, dt) - positions) / scale).ravel()

    theta0 = np.array([start[i, j] for i, j in _UPPER])
    sol = scipy.optimize.least_squares(residual, theta0, method="lm", xtol=1e-12, ftol=1e-14, gtol=1e-14,
                                       x_scale=np.abs(theta0).max(), diff_step=1e-7,
                                       max_nfev=MAX_EVALUATIONS_PER_PARAMETER * (len(theta0) + 1))
    res = sol.fun * scale
    return PoseFit(_symmetric(sol.x), start, float(np.max(np.abs(res))), float(math.sqrt(np.mean(res ** 2))),
                   int(sol.nfev))


def _environment() -> Environment:
    return Environment(kind="spring")


def _excitation(config: TransformConfig) -> np.ndarray:
    s = config.settings
    return config.excitation.sample(control_times(s.ident_duration, config.device.control_dt), config.device.control_dt)


def point_runs(config: TransformConfig, tau: float, q2: float, q3: float) -> list[dict[str, np.ndarray]]:
    """The identification runs at one grid point: the PHANToM at rest at (0, q2, q3), the excitation along each
    axis of the arm's frame in turn, a constant delay tau (s); ConfigError if one leaves ``device.position_bound``."""
    runs = []
    for axis in np.eye(3):
        setup = _device3.Setup3(PHANTOM, tuple(axis), (0.0, float(q2), float(q3)))
        run = _device3.simulate3(config.plant, _environment(), config.device, Constant(float(tau)), config.excitation,
                                 config.settings.ident_duration, setup)
        if run.stopped is not None:
            raise ConfigError(f"the identification run at tau = {tau:g} s, q = (0, {q2:g}, {q3:g}) rad stopped "
                              f"({run.stopped})", key="transform.excitation")
        runs.append(run_series(run.trace))
    return runs


# --------------------------------------------------------------------------------------------- configuration


def check(config: TransformConfig) -> None:
    """Before any work, each refused in one line naming the key: a PHANToM ``[device]``, joint angles of the grid
    (and the held pose) inside the joint limits, the delay buffer for the longest delay, identification runs within
    ``settings.MAX_PHYSICS_STEPS`` control steps in all, an exciting force, and a linearized loop stable at every
    grid point (its exact rightmost root, ``device3.linearized_phantom``)."""
    s, device = config.settings, config.device
    if getattr(device, "model", "slider") != PHANTOM:
        raise ConfigError(f"a pose-scheduled TP model is the PHANToM's: set device.model = {PHANTOM!r}",
                          key="device.model", value=getattr(device, "model", "slider"))
    if device.servo(_environment()) is not None:
        raise ConfigError("the pose-scheduled model is of the continuous loop, not of the joint servo",
                          key="device.sampled")
    limits = _phantom.PAPER
    for index, name in enumerate(("q2", "q3")):
        if name not in s.names:
            if not _phantom.within_limits((0.0, *s.pose)):
                raise ConfigError("outside the PHANToM's joint limits (docs/devices.md)", key="transform.pose",
                                  value=list(s.pose))
            continue
        for end in ("lo", "hi"):
            value = getattr(s, f"{name}_{end}")
            if not limits.q_min[index + 1] <= value <= limits.q_max[index + 1]:
                raise ConfigError(f"outside the PHANToM's joint limit [{limits.q_min[index + 1]:.4g}, "
                                  f"{limits.q_max[index + 1]:.4g}] rad", key=f"transform.{name}_{end}", value=value)
    q2s, q3s = s.axis("q2"), s.axis("q3")
    for q2 in q2s:
        for q3 in q3s:
            if not _phantom.within_limits((0.0, q2, q3)):
                raise ConfigError(f"the grid's pose (0, {q2:.4g}, {q3:.4g}) rad breaks the parallelogram's limit "
                                  f"q3 - q2 in [{limits.rel_min:.4g}, {limits.rel_max:.4g}] rad",
                                  key="transform.q3_hi" if q3 - q2 > limits.rel_max else "transform.q3_lo")
    plan_delays(s.lo, s.hi, Environment(), device)
    if s.ident_duration < device.control_dt:
        raise ConfigError(f"shorter than one control step ({device.control_dt:g} s)",
                          key="transform.ident_duration", value=s.ident_duration)
    points = len(s.axis("tau")) * len(q2s) * len(q3s)
    steps = 3 * points * round(s.ident_duration / device.control_dt)
    if steps > MAX_PHYSICS_STEPS:
        raise ConfigError(f"{points} grid points x 3 runs of {s.ident_duration:g} s need {steps:.3g} control steps, "
                          f"above the limit of {MAX_PHYSICS_STEPS:.3g}; lower the grid's points or "
                          "transform.ident_duration", key="transform.points", value=s.points)
    if not np.std(_excitation(config)) > 0:
        raise ConfigError("the operator force has no energy (it is constant): nothing to identify from",
                          key="transform.excitation")
    p = config.plant
    for q2 in q2s:
        for q3 in q3s:
            margin = linearized_margin((0.0, q2, q3), p.b, p.k)
            if not s.hi < margin:
                raise ConfigError(f"the linearized loop at q = (0, {q2:.4g}, {q3:.4g}) rad is unstable at tau = "
                                  f"{s.hi:g} s (its delay margin is {margin:.4g} s): lower the grid's delays",
                                  key="transform.hi", value=s.hi)


def linearized_margin(q, b: float, k: float) -> float:
    """The delay margin (s) of the PHANToM's loop linearized at q (rad), tip damper b (N s/m), spring k (N/m): the
    loop q'' = -M^-1 J^T J (b q' + k q(t - tau)) splits along the eigenvectors of M^-1 J^T J (similar to
    J M^-1 J^T, eigenvalues 1 / m_i with m_i the tip-space effective masses) into m_i s^2 + b s + k e^{-s tau},
    each stable exactly below ``plant.delay_margin``'s tau*; the loop's margin is the smallest (closed form,
    microseconds, where the rightmost root took 45 ms a pose)."""
    from testbed.physics.plant import ImpedanceParams, delay_margin

    return min(delay_margin(ImpedanceParams(float(m), b, k)).tau_star for m in _device3.effective_masses(q))


def outline(config: TransformConfig) -> str:
    """What the build will do, in one line."""
    s = config.settings
    grids = s.grids()
    return (f"PHANToM scheduled by ({', '.join(s.names)}): {' x '.join(str(len(g)) for g in grids)} grid points, "
            f"3 identification runs of {s.ident_duration:g} s each, {s.collocation} delay states per axis")


def describe(model: ModesTPModel) -> str:
    """What the build did, in one line."""
    md = model.metadata
    t = md["timings"]
    modes = " x ".join(f"{name} {r}" for name, r in zip(model.parameters, model.vertex_counts, strict=True))
    return (f"{model.states} states, {model.n_vertices} {model.hull} vertices ({modes}); largest identification "
            f"residual {md['identification']['max_residual_m']:.3g} m; reconstruction error "
            f"{md['reconstruction_error']:.3g}; build {t['identification_s'] + t['transform_s']:.2f} s")


write_outputs = structured.write_outputs


# -------------------------------------------------------------------------------------------------- build


def mode_hull(S: np.ndarray, mode: int, hull_kind: str, seed: int, rel_tol: float = 0.0) -> ModeHull:
    """HOSVD of S along ``mode`` keeping the singular values above rounding and above rel_tol times the largest,
    then the convex hull of the kept weighting functions (``structured.mode_hull`` with a truncation)."""
    X = np.moveaxis(S, mode, 0).reshape(S.shape[mode], -1)
    U, s, _ = np.linalg.svd(X, full_matrices=False)
    r = rank(s, numerical_tol(s, X.shape))
    kept = max(1, int(np.count_nonzero(s[:r] > rel_tol * s[0]))) if rel_tol > 0 else r
    return ModeHull(s, r, kept, _hull(U[:, :kept], hull_kind, seed=seed))


def identify_grid(config: TransformConfig, progress=None) -> tuple[np.ndarray, list[list[PoseFit]]]:
    """P (M_tau, M_q2, M_q3, 3, 3) identified at every grid point (the held joint angle's axis of length 1), and
    the fits in grid order."""
    s = config.settings
    taus, q2s, q3s = s.axis("tau"), s.axis("q2"), s.axis("q3")
    P = np.zeros((len(taus), len(q2s), len(q3s), 3, 3))
    fits: list[list[PoseFit]] = []
    total, done = P.shape[0] * P.shape[1] * P.shape[2], 0
    for i, tau in enumerate(taus):
        row = []
        for j, q2 in enumerate(q2s):
            for m, q3 in enumerate(q3s):
                fit = identify_point(point_runs(config, tau, q2, q3), float(tau), config.device.control_dt,
                                     config.plant.b, config.plant.k, nodes=s.ident_nodes)
                P[i, j, m] = fit.P
                row.append(fit)
                done += 1
                if progress is not None:
                    progress("identify", done, total)
        fits.append(row)
    return P, fits


def model_tensor(config: TransformConfig, P: np.ndarray) -> tuple[np.ndarray, PoseTransport]:
    """The tensor S (M_1, ..., M_d, n, n + 3) of [A | B] on the modes' grid from the identified P, and the
    transport it is written with."""
    s = config.settings
    model = transport(collocation_nodes(s.collocation))
    taus = s.axis("tau")
    full = np.stack([np.stack([np.stack([model.slice(float(tau), P[i, j, m], config.plant.b, config.plant.k)
                                         for m in range(P.shape[2])]) for j in range(P.shape[1])])
                     for i, tau in enumerate(taus)])
    keep = [0] + [1 + k for k, name in enumerate(("q2", "q3")) if name in s.names]
    drop = tuple(a for a in (1, 2) if a not in keep)
    return (full.squeeze(axis=drop) if drop else full), model


def build(config: TransformConfig, *, progress=None, identified: np.ndarray | None = None) -> ModesTPModel:
    """The pose-scheduled TP model of ``config``: identify P at every grid point from the device (or take
    ``identified``, (M_tau, M_q2, M_q3, 3, 3)), sample S on the grid, HOSVD and hull per mode, vertices."""
    s = config.settings
    t0 = time.perf_counter()
    fits: list[list[PoseFit]] = []
    P = identified
    if P is None:
        P, fits = identify_grid(config, progress)
    t1 = time.perf_counter()
    S, model = model_tensor(config, P)
    d = len(s.names)
    hulls = [mode_hull(S, i, s.hull, s.hull_seed, s.rel_tol) for i in range(d)]
    vertices = structured.tp_vertices(S, *(h.weights for h in hulls))
    counts = [h.weights.shape[1] for h in hulls]
    S_hat = vertices.reshape(*counts, *S.shape[d:])
    for i, h in enumerate(hulls):  # S_hat = vertices x_1 W_1 ... x_d W_d
        S_hat = np.moveaxis(np.tensordot(h.weights, S_hat, axes=([1], [i])), 0, i)
    timings = {"identification_s": t1 - t0, "transform_s": time.perf_counter() - t1}
    flat = [f for row in fits for f in row]
    exact = np.array([[[inverse_inertia((0.0, q2, q3)) for q3 in s.axis("q3")] for q2 in s.axis("q2")]])
    meta = {"kind": TRANSFORM_KIND, "settings_hash": config.settings_hash, "config": config.config,
            "frame": "arm (the workspace frame at q1 = 0; rotate by R(q1) about z)",
            "collocation_nodes": model.nodes.tolist(),
            "plant": {"b": config.plant.b, "k": config.plant.k},
            "identification": {
                "points": len(flat),
                "max_residual_m": max((f.max_residual for f in flat), default=0.0),
                "rms_residual_m": math.sqrt(np.mean([f.rms_residual ** 2 for f in flat])) if flat else 0.0,
                "evaluations": sum(f.evaluations for f in flat),
                "max_relative_error_inverse_inertia": float(np.max(np.abs(P - exact)) / np.max(np.abs(exact))),
            },
            "reconstruction_error": float(np.max(np.abs(S_hat - S)) / np.max(np.abs(S))), "timings": timings}
    return ModesTPModel(parameters=s.names, units=tuple(UNITS[n] for n in s.names), grids=s.grids(),
                        weights_tables=tuple(h.weights for h in hulls), vertices=vertices, C=model.C,
                        D=np.zeros((3, 3)), hull=s.hull, singular_values=tuple(h.singular_values for h in hulls),
                        rank=tuple(h.rank for h in hulls), kept=tuple(h.kept for h in hulls), metadata=meta,
                        interpolations=tuple("reciprocal" if n == "tau" else "linear" for n in s.names))


KIND = TransformKind(TRANSFORM_KIND, PoseSettings, schema.POSE_EXCITATION_DEFAULT, ("tpmodel.npz", "tpmodel.json"),
                     build=build, write=write_outputs, check=check, outline=outline, describe=describe,
                     loop="phantom")
"""The pose kind's entry of the registry (``testbed.tp.kinds``)."""
