"""The bilateral loop: the device's handle (the master) and a MuJoCo slave body with a real MuJoCo contact, joined by
a forward and a backward channel, each through MuJoCo's own actuator delay buffer; its physics plan, its model,
its 1 kHz loop, its linear delay-differential equation and that equation's rightmost roots (docs/bilateral.md).

Equations (delta = x_s - wall_x, tau_f forward, tau_b backward):

    F_c(t)  = coupling_k (x(t - tau_f) - x_s(t)) + coupling_b (v(t - tau_f) - v_s(t))      the coupling actuator
    mass x_s'' = -damping x_s' + F_c - f_contact,  f_contact = MuJoCo's contact force of (tip, wall), >= 0
    m x''   = F_h - b x' - F_fb(t - tau_b),   F_fb = f_contact (position-force) or F_c (position-position)

and two architectures of their own (docs/bilateral.md, "Four channels", "Wave variables"): Lawrence's four channels
(the accelerations, velocities, positions and forces of both sides through the same two buffers) and wave
variables (the waves, in units of force, through them; the slave's body is the channel's port).

One compiled model: the remote scene is attached into the device scene (mjSpec ``attach``, prefix ``remote/``), so
one ``mj_step`` advances master and slave through the same RK4 stages, and both delay buffers live in one mjData.
The forward channel is the slave's coupling actuator: its command k_c x + b_c v (written every physics step from
the master's state) is read back tau_f late by MuJoCo, and its affine bias -k_c x_s - b_c v_s acts continuously.
The backward channel is the device's ``wall`` actuator: its command F_fb(t) is read from MuJoCo after
``mj_forward`` at t (the contact force by ``mj_contactForce``, the coupling force from ``actuator_force``), and
the step is finished by ``mj_RungeKutta``, which is what ``mj_step`` runs after its own ``mj_forward``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics import device as _device
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics.dde import characteristic_roots_multi
from testbed.physics.inputs import OperatorInput
from testbed.physics.plant import ImpedanceParams
from testbed.physics.profiles import Constant, DelayProfile
from testbed.store.provenance import package_file

#: the names a remote scene must have (before the prefix ``PREFIX``), and what each must be
SCENE_NAMES = {"body": ("slave",), "joint": ("slave_slide",), "geom": ("tip", "wall")}
PREFIX = "remote/"
#: the remote scene is drawn beside the device, this far along y (m)
OFFSET_Y = 0.05
#: the contact's constant impedance d (MuJoCo's smallest, mjMINIMP): the force's residual is d times the
#: unconstrained push (docs/bilateral.md, "The contact calibration")
IMPEDANCE = float(mujoco.mjMINIMP)
#: physics steps per time constant of the remote side (the extended physics-step rule, docs/bilateral.md)
STEPS_PER_TIME_CONSTANT = 10
#: the recorded series of the bilateral loop beside the device's
REMOTE_SERIES = ("x_remote", "v_remote", "f_contact", "f_coupling", "tau_forward")


@dataclass(frozen=True)
class FourChannel:
    """Gains of Lawrence's four-channel scheme with Hashtrudi-Zaad and Salcudean's local force feedback
    (docs/transparency.md, docs/bilateral.md "Four channels"; ``transparency.FourChannel`` is this class).

    Master: Z_m v_h = F_h + tau_m, tau_m = -C_m v_h - C_4 e^{-s tau_b} v_e + C_6 F_h - C_2 e^{-s tau_b} F_e;
    slave: Z_s v_e = tau_s - F_e, tau_s = -C_s v_e + C_1 e^{-s tau_f} v_h + C_3 e^{-s tau_f} F_h - C_5 F_e.
    C_m = master_b + master_k / s and C_s = the slave's coupling (``remote``'s coupling_b, coupling_k) are the local
    PD controllers; c5, c6 the local force feedback (dimensionless); c2, c3 None: the transparent 1 + c6, 1 + c5;
    C_1 = c1 (Z_s + C_s) and C_4 = -c4 (Z_m + C_m): c1 = c4 = 1 are the transparent channels (they need the
    acceleration). These defaults make the loop transparent without delay: H = [[0, 1], [-1, 0]]."""

    master_k: float = 2000.0
    master_b: float = 50.0
    c5: float = 0.0
    c6: float = 0.0
    c2: float | None = None
    c3: float | None = None
    c1: float = 1.0
    c4: float = 1.0

    @property
    def force_back(self) -> float:
        """C_2 (1): the contact force's gain to the master (default the transparent 1 + c6)."""
        return 1.0 + self.c6 if self.c2 is None else self.c2

    @property
    def force_forward(self) -> float:
        """C_3 (1): the operator force's gain to the slave (default the transparent 1 + c5)."""
        return 1.0 + self.c5 if self.c3 is None else self.c3


_TRANSPARENT = FourChannel()


@dataclass(frozen=True)
class Remote:
    """The ``[remote]`` table (units there): ``kind`` "spring" (the paper's remote spring, no remote scene) or
    "mujoco"; ``scene``: the remote MJCF file (a shipped name or a path, resolved by ``resolve_scene``)."""

    kind: str = "spring"
    scene: str = "remote_wall.xml"
    architecture: str = "position-force"
    mass: float = 1.0
    damping: float = 10.0
    coupling_k: float = 2000.0
    coupling_b: float = 50.0
    wall_x: float = 0.005
    wall_k: float = 1e4
    wall_b: float = 10.0
    c1: float = _TRANSPARENT.c1
    c2: float | None = _TRANSPARENT.c2
    c3: float | None = _TRANSPARENT.c3
    c4: float = _TRANSPARENT.c4
    c5: float = _TRANSPARENT.c5
    c6: float = _TRANSPARENT.c6
    wave_b: float = 50.0
    wave_drift_k: float = 0.0

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.REMOTE)

    @property
    def position_force(self) -> bool:
        return self.architecture == "position-force"

    @property
    def four_channel(self) -> bool:
        return self.architecture == "four-channel"

    @property
    def wave(self) -> bool:
        return self.architecture == "wave"

    @property
    def gains(self) -> FourChannel:
        """The four-channel gains of this remote side: C_m = C_s = the coupling (coupling_k, coupling_b)."""
        return FourChannel(master_k=self.coupling_k, master_b=self.coupling_b, c5=self.c5, c6=self.c6, c2=self.c2,
                           c3=self.c3, c1=self.c1, c4=self.c4)


@dataclass(frozen=True)
class Operator:
    """The ``[operator]`` table: ``force`` (F_h = the input, N) or ``impedance``: a hand of mass (kg, riding on the
    handle), damping (N s/m) and stiffness (N/m) pulling the handle toward x_d(t) = the input (m)."""

    kind: str = "force"
    mass: float = schema.HAND_MASS
    damping: float = schema.HAND_DAMPING
    stiffness: float = schema.HAND_STIFFNESS

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.OPERATOR)

    @property
    def impedance(self) -> bool:
        return self.kind == "impedance"


# ------------------------------------------------------------------------------------------------ the scene


def resolve_scene(scene: str, base: Path | None, key: str = "remote.scene") -> Path:
    """The remote scene's file: ``scene`` itself if absolute, else relative to ``base`` (the experiment's folder)
    if there, else a shipped scene (``assets/mjcf/``); ConfigError naming ``key`` if none is found (a device
    file of ``[device] model`` is found the same way)."""
    path = Path(scene)
    if path.is_absolute():
        candidates = [path]
    else:
        candidates = [base / path] if base is not None else []
        shipped = package_file("testbed.mjcf", "assets/mjcf", scene) if path.name == scene else None
        if shipped is not None:
            candidates.append(Path(shipped))
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    where = f" (looked in {base} and the shipped scenes)" if base is not None else ""
    raise ConfigError(f"no such file{where}", key=key, value=scene)


def check_scene(path: Path) -> None:
    """ConfigError (one line, naming the file) unless ``path`` is an MJCF file MuJoCo reads and compiles with the
    bodies, joints and geoms of ``SCENE_NAMES`` of the right types (compiled once per file and version)."""
    _checked_scene(str(path), *_stat(str(path)))


@lru_cache(maxsize=64)
def _checked_scene(path: str, mtime_ns: int, size: int) -> None:
    del mtime_ns, size  # the cache key: a changed file is read again
    spec = _read_scene(path)
    try:
        spec.compile()
    except Exception as err:  # noqa: BLE001 - MuJoCo's own message, on one line
        raise _scene_error(path, f"not a valid MJCF scene: {_one_line(err)}") from None
    for kind, names in SCENE_NAMES.items():
        for name in names:
            if getattr(spec, kind)(name) is None:
                raise _scene_error(path, f"no {kind} named {name!r} (a remote scene needs the body 'slave', its "
                                  "slide joint 'slave_slide', a sphere geom 'tip' on it and a plane geom 'wall')")
    if spec.joint("slave_slide").type != mujoco.mjtJoint.mjJNT_SLIDE:
        raise _scene_error(path, "joint 'slave_slide' is not a slide joint")
    if _parent_name(spec.joint("slave_slide")) != "slave":
        raise _scene_error(path, "joint 'slave_slide' is not a joint of the body 'slave'")
    if spec.geom("tip").type != mujoco.mjtGeom.mjGEOM_SPHERE or _parent_name(spec.geom("tip")) != "slave":
        raise _scene_error(path, "geom 'tip' must be a sphere on the body 'slave' (one contact point)")
    if spec.geom("wall").type != mujoco.mjtGeom.mjGEOM_PLANE:
        raise _scene_error(path, "geom 'wall' must be a plane")
    if spec.body("slave").first_body() is not None:
        raise _scene_error(path, "the body 'slave' carries other bodies (its mass is the experiment's "
                          "remote.mass alone)")
    if len(spec.body("slave").joints) != 1:
        raise _scene_error(path, "the body 'slave' must have one joint, 'slave_slide'")


def check_assembly(remote: Remote, scene: Path) -> None:
    """ConfigError (naming ``remote.scene``) unless the remote scene, attached into the device scene and placed
    for ``remote``, compiles and puts the wall's face at wall_x and the tip on the joint: checked by the planning
    step (``execution.plan``), before anything runs or is written, so that a run never fails on it half-way.

    Compiled once per distinct scene (``scene_key``: the file and the parameters that shape or place its bodies),
    not once per sweep point: the gains a point sweeps (damping, coupling, contact stiffness and damping) are
    numbers MuJoCo's compiler takes as they are."""
    _checked_assembly(scene_key(remote), str(scene), *_stat(str(scene)))


def scene_key(remote: Remote) -> Remote:
    """The parameters of ``[remote]`` that decide whether the assembled scene compiles and where its bodies sit
    (the scene file, the architecture, the slave's mass, the wall's place), the gains at their defaults."""
    gains = Remote()
    return dataclasses.replace(remote, damping=gains.damping, coupling_k=gains.coupling_k,
                               coupling_b=gains.coupling_b, wall_k=gains.wall_k, wall_b=gains.wall_b)


@lru_cache(maxsize=64)
def _checked_assembly(remote: Remote, scene: str, mtime_ns: int, size: int) -> None:
    del mtime_ns, size  # the cache key: a changed file is checked again
    _checked_scene(scene, *_stat(scene))
    plan = plan_channels(Constant(0.0), None, remote, _device.DeviceConfig())
    _compiled.__wrapped__(ImpedanceParams(), remote, Operator(), plan, "cubic", scene)


def _stat(path: str) -> tuple[int, int]:
    stat = Path(path).stat()
    return stat.st_mtime_ns, stat.st_size


def _scene_error(path, reason: str) -> ConfigError:
    return ConfigError(reason, key="remote.scene", value=str(path))


def _loop_ids(model: mujoco.MjModel) -> tuple[int, int, int, int, int]:
    """The bilateral scene's ids a stepper reads every step: the operator's and the wall's actuators (the
    handle's), the slave's coupling actuator, and the slave joint's qpos and dof addresses."""
    joint = model.joint(PREFIX + "slave_slide").id
    return (model.actuator("operator").id, model.actuator("wall").id, model.actuator(PREFIX + "coupling").id,
            int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint]))


def _read_scene(path: str) -> mujoco.MjSpec:
    return _device.read_mjcf(path, _scene_error, "MJCF scene")


_one_line = _device.one_line


def _parent_name(element) -> str:
    parent = element.parent
    return parent.name if parent is not None else ""


# ------------------------------------------------------------------------------------------------ the plan


@dataclass(frozen=True)
class ChannelPlan:
    """The physics step of a bilateral run and its two buffers.

    physics: the step and the backward buffer (``PhysicsPlan``, as a single-channel run's; ``resolved``: both
    channels' delays span >= 3 physics steps and the step resolves the remote side's time constant);
    forward_nsample, forward_capacity (s): the forward buffer (0 slots: no forward delay, the command read now);
    time_constant: the remote side's fastest time constant (s), min(sqrt(mass / (wall_k + coupling_k)),
    mass / (wall_b + coupling_b + damping)).
    """

    physics: _device.PhysicsPlan
    forward_nsample: int
    forward_capacity: float
    time_constant: float

    @property
    def forward_delayed(self) -> bool:
        return self.forward_nsample > 0


def time_constant(remote: Remote) -> float:
    """The remote side's fastest time constant in contact (s): sqrt(mass / (wall_k + coupling_k)) (its natural
    period over 2 pi) or mass / (wall_b + coupling_b + damping) (its damping), whichever is shorter. Four-channel:
    the wall scaled by its local force feedback (1 + c5); wave: the port's damping wave_b for the coupling's,
    the drift spring wave_drift_k for coupling_k."""
    wall_k, wall_b = remote.wall_k, remote.wall_b
    k_c, b_c = remote.coupling_k, remote.coupling_b
    if remote.four_channel:
        wall_k, wall_b = wall_k * (1.0 + remote.c5), wall_b * (1.0 + remote.c5)
    elif remote.wave:
        k_c, b_c = remote.wave_drift_k, remote.wave_b
    stiff = math.sqrt(remote.mass / (wall_k + k_c))
    drag = wall_b + b_c + remote.damping
    return min(stiff, remote.mass / drag) if drag > 0 else stiff


#: the architectures without an exact class, and why (said instead of roots by the summary, the margin and the
#: Z-width maps): none now. The four-channel loop's class is counted (``four_channel_stability``); the wave loop's
#: too (``wave_stability``): its difference part has gain 1, but the side of its chain of roots is decided at
#: first order (``dde.unit_gain_chain``), and left of the axis the count has a certified radius
NO_EXACT: dict[str, str] = {}
#: the architectures whose exact answer is not ``loop_matrices``' DDE
NOT_RETARDED = ("four-channel", "wave")


def four_channel_quasi_polynomial(params: ImpedanceParams, remote: Remote, operator: Operator, *, contact: bool,
                                  damping: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(P0, P1): the four-channel loop's characteristic function q(s) = P0(s) - P1(s) e^{-s T} (T = tau_f +
    tau_b; polynomial coefficients, highest power first), the determinant of its equations in the positions
    (docs/bilateral.md, "Four channels"): with M = m + (1 + c6) m_h, the hand's (m_h, b_h, k_h; zero for a force
    operator) and the wall's (wall_k, wall_b; zero in free space),

        a11 = M s^2 + (b + damping + b_c + (1 + c6) b_h) s + k_c + (1 + c6) k_h,
        a22 = mass s^2 + (damping_s + b_c + (1 + c5) wall_b) s + k_c + (1 + c5) wall_k,
        a12 = c4 (m s^2 + (b + b_c) s + k_c) - c2 (wall_b s + wall_k)       (times e^{-s tau_b}),
        a21 = c1 (mass s^2 + (damping_s + b_c) s + k_c) - c3 (m_h s^2 + b_h s + k_h)   (times e^{-s tau_f}),

    P0 = a11 a22, P1 = a12 a21. ``damping``: a damping injection at the master (N s/m)."""
    g = remote.gains
    hand = operator.impedance
    m_h, b_h, k_h = (operator.mass, operator.damping, operator.stiffness) if hand else (0.0, 0.0, 0.0)
    kw, bw = (remote.wall_k, remote.wall_b) if contact else (0.0, 0.0)
    m, b, kc, bc, ms, ds = params.m, params.b, remote.coupling_k, remote.coupling_b, remote.mass, remote.damping
    lift, wall = 1.0 + g.c6, 1.0 + g.c5
    a11 = np.array([params.m + lift * m_h, b + damping + bc + lift * b_h, kc + lift * k_h])
    a22 = np.array([ms, ds + bc + wall * bw, kc + wall * kw])
    a12 = g.c4 * np.array([m, b + bc, kc]) - g.force_back * np.array([0.0, bw, kw])
    a21 = g.c1 * np.array([ms, ds + bc, kc]) - g.force_forward * np.array([m_h, b_h, k_h])
    return np.polymul(a11, a22), np.polymul(a12, a21)


def four_channel_stability(params: ImpedanceParams, remote: Remote, operator: Operator, tau_f: float, tau_b: float,
                           *, contact: bool, damping: float = 0.0) -> dict:
    """The four-channel loop's exact class: ``unstable_roots``, its characteristic roots in the closed right half
    plane (``dde.right_half_plane_zeros`` on ``four_channel_quasi_polynomial``: the argument principle inside a
    radius no root beyond can reach), ``stable`` (none), ``rightmost`` None (not located: counted), and
    ``drift_mode`` False (the local couplings tie both sides to their origins: s = 0 is no root)."""
    from testbed.physics.dde import right_half_plane_zeros

    p0, p1 = four_channel_quasi_polynomial(params, remote, operator, contact=contact, damping=damping)
    count = right_half_plane_zeros(p0, p1, tau_f + tau_b)
    return {"roots": [], "rightmost": None, "stable": count == 0, "unstable_roots": count, "drift_mode": False}


def wave_quasi_polynomial(params: ImpedanceParams, remote: Remote, operator: Operator, *, contact: bool,
                          damping: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(P0, P1): the wave loop's characteristic function q(s) = P0(s) - P1(s) e^{-s T} (T = tau_f + tau_b;
    coefficients, highest power first; docs/bilateral.md, "Wave variables"). With the master's impedance
    Z_M = (m + m_h) s + b + damping + b_h + k_h / s (the hand's m_h, b_h, k_h; zero for a force operator), the
    slave's Z_S = mass s + damping_s + wall_b + wall_k / s (the wall's terms zero in free space), the wave
    impedance b and the drift spring K = wave_drift_k / s, the scattering at the two ends closes the loop:

        (Z_M + b)(Z_S + b + K) - e^{-s T} ((Z_M + b)(Z_S + b + K) - 2 (b + K)(Z_S + Z_M)) = 0

    (without drift: 1 = r_m r_s e^{-s T}, r = (Z - b) / (Z + b) each end's reflection), times s^2 and with the
    factors s common to P0 and P1 taken out (drift modes: what the channel leaves untied). Its difference part has
    gain 1: P0 and P1 share the lead (m + m_h) mass."""
    hand = operator.impedance
    m_h, b_h, k_h = (operator.mass, operator.damping, operator.stiffness) if hand else (0.0, 0.0, 0.0)
    kw, bw = (remote.wall_k, remote.wall_b) if contact else (0.0, 0.0)
    bv, kd = remote.wave_b, remote.wave_drift_k
    zm = np.array([params.m + m_h, params.b + damping + b_h, k_h])  # s Z_M
    zs = np.array([remote.mass, remote.damping + bw, kw])  # s Z_S
    port = np.array([0.0, bv, 0.0])  # s b
    drift = np.array([0.0, bv, kd])  # s (b + K)
    p0 = np.polymul(np.polyadd(zm, port), np.polyadd(zs, drift))
    p1 = np.polysub(p0, 2.0 * np.polymul(drift, np.polyadd(zs, zm)))
    while p0.size > 1 and p0[-1] == 0.0 and p1[-1] == 0.0:
        p0, p1 = p0[:-1], p1[:-1]
    return p0, p1


def wave_stability(params: ImpedanceParams, remote: Remote, operator: Operator, tau_f: float, tau_b: float, *,
                   contact: bool, damping: float = 0.0) -> dict:
    """The wave loop's exact class (docs/bilateral.md, "Wave variables"): its difference part has gain 1, so a chain
    of roots approaches the imaginary axis; ``dde.unit_gain_chain`` says from which side. Left (every end passive:
    positive damping at both), the roots in the closed right half plane are counted (``dde.right_half_plane_zeros``
    inside the radius of ``dde._unit_gain_radius``); right (e.g. a drift spring too stiff for the ends' damping),
    infinitely many are unstable (``unstable_roots`` None). ``stable`` (none right of the axis), ``rightmost`` None
    (not located), ``drift_mode`` (a position the channel leaves untied: the master's without drift correction,
    the common one in free space with a force operator; its s = 0 is taken out of q; or, a hand pressing the wall
    without drift correction, the force level both springs hold: s = 0 is a zero of q itself, left out of the
    count, ``right_half_plane_zeros``' ``origin``)."""
    from testbed.physics.dde import right_half_plane_zeros, unit_gain_chain

    p0, p1 = wave_quasi_polynomial(params, remote, operator, contact=contact, damping=damping)
    level = bool(p0[-1] == p1[-1])  # q(0) = 0: both ends hold a spring, the force level drifts
    drift = remote.wave_drift_k == 0.0 or (not contact and not operator.impedance) or level
    if unit_gain_chain(p0, p1) < 0.0:
        return {"roots": [], "rightmost": None, "stable": False, "unstable_roots": None, "drift_mode": drift}
    count = right_half_plane_zeros(p0, p1, tau_f + tau_b, origin=level)
    return {"roots": [], "rightmost": None, "stable": count == 0, "unstable_roots": count, "drift_mode": drift}


def neutral_gain(params: ImpedanceParams, remote: Remote, operator: Operator) -> float:
    """The four-channel loop's acceleration feedback around the round trip (1): a_h(t) = rho a_h(t - T) + ...,
    rho = |c4 m (c1 mass - c3 m_h)| / (M mass) with M = m + (1 + c6) m_h the handle's mass (m_h the hand's, 0 for
    a force operator). Below 1 the loop is proper (at zero delay its accelerations are determined; with delay its
    difference part is stable); at or above 1 it is not (docs/bilateral.md, "Four channels")."""
    g = remote.gains
    m_h = operator.mass if operator.impedance else 0.0
    big = params.m + (1.0 + g.c6) * m_h
    return abs(g.c4 * params.m * (g.c1 * remote.mass - g.force_forward * m_h)) / (big * remote.mass)


def check_architecture(params: ImpedanceParams, remote: Remote, operator: Operator, backward: DelayProfile,
                       forward: DelayProfile | None) -> None:
    """ConfigError (one line naming the key) for an architecture's loop that is improper: a four-channel loop whose
    acceleration feedback ``neutral_gain`` is >= 1 (the transparent gains with a force operator: the operator would
    feel no mass), a wave channel whose round trip is 0 at some instant (the channel is then a rigid link: an
    algebraic loop), a handle's mass (1 + c6) not positive."""
    if remote.kind != "mujoco":
        return
    if remote.four_channel:
        rho = neutral_gain(params, remote, operator)
        if rho >= 1.0 - 1e-12:
            raise ConfigError(
                f"the four-channel loop's acceleration feedback |c4 m (c1 mass - c3 m_h)| / ((m + (1 + c6) m_h) mass)"
                f" = {rho:.6g} >= 1 makes the loop improper (without delay the operator would feel no mass, with "
                "delay a chain of roots on or right of the imaginary axis): set c1 or c4 below 1, or take "
                "[operator] kind = 'impedance' (the hand's mass on the handle)", key="remote.c1", value=remote.c1)
    def reaches_zero(profile: DelayProfile | None) -> bool:  # a packet channel's held samples are always late
        return profile is None or (not _packets(profile) and float(profile.lo) == 0.0)

    if remote.wave and reaches_zero(backward) and reaches_zero(forward):
        raise ConfigError("the wave channel's round trip reaches 0 (no [delay_forward] or a zero one beside a delay "
                          "reaching 0): the channel is then a rigid link between master and slave, an algebraic "
                          "loop the simulation cannot step; give either channel a positive delay", key="delay",
                          value=float(backward.lo))


def plan_channels(backward: DelayProfile, forward: DelayProfile | None, remote: Remote,
                  device: _device.DeviceConfig) -> ChannelPlan:
    """The physics step for both channels and the contact (docs/bilateral.md, "The physics step"): substeps =
    max(ceil(3 control_dt / tau_min) over both channels' positive delays, ceil(10 control_dt / T_remote)),
    capped at 64; the buffers sized like the single-channel plan's. A packet channel (``delay.kind`` "network" or
    "trace") takes no part in tau_min: its held samples are read exactly (zero-order hold, ``network_delays``), so
    the step must instead make its packet period a whole number of physics steps, at least two
    (``device.network_substeps``); its buffer reaches its oldest held sample."""
    dt_c = device.control_dt
    channels = [("backward", "delay", backward)]
    if forward is not None:
        channels.append(("forward", "delay_forward", forward))
    if device.buffer_capacity is not None and not _packets(backward) and backward.hi > device.buffer_capacity * (
            1 + 1e-12):
        raise ConfigError(f"delay: the profile reaches {backward.hi:g} s, above device.buffer_capacity = "
                          f"{device.buffer_capacity:g} s")
    t_remote = time_constant(remote)
    positive = [float(p.lo) for _, _, p in channels if not _packets(p) and p.lo > 0]
    need_delay = math.ceil(_device.SAMPLES_PER_DELAY * dt_c / min(positive) * (1 - 1e-9)) if positive else 1
    need_contact = math.ceil(STEPS_PER_TIME_CONSTANT * dt_c / t_remote * (1 - 1e-9))
    packet_channels = [(table, p) for _, table, p in channels if _packets(p)]
    if device.substeps != "auto":
        substeps, rule = int(device.substeps), f"substeps = {device.substeps} (set by the experiment)"
        for table, p in packet_channels:
            _packet_substeps(table, p, device)
    else:
        need = max(1, need_delay, need_contact)
        substeps = min(need, _device.MAX_SUBSTEPS)
        rule = (f"substeps = max(ceil(3 control_dt / tau_min) = {need_delay}, ceil(10 control_dt / T_remote) = "
                f"{need_contact}) with T_remote = {t_remote:.4g} s" + (f", capped at {_device.MAX_SUBSTEPS}"
                                                                     if need > _device.MAX_SUBSTEPS else ""))
        if packet_channels:
            fitting = _fitting_substeps(substeps, packet_channels, device)
            rule += (f", raised to {fitting}" if fitting > substeps else "") + (
                f" (each packet period a whole number of at least {_device.STEPS_PER_PERIOD} physics steps)")
            substeps = fitting
    dt = dt_c / substeps
    zero = [name for name, _, p in channels if not _packets(p) and p.lo == 0]
    if forward is None:
        zero.append("forward")
    if zero:
        rule += "; " + " and ".join(sorted(set(zero))) + " channel delay reaches 0: its command is read now (held "
        rule += "over the physics step)"
    held = [name for name, _, p in channels if _packets(p)]
    if held:
        rule += "; " + " and ".join(held) + " packets: held samples read zero-order-held"
    resolved = (not zero and all(_packets(p) or p.lo >= _device.SAMPLES_PER_DELAY * dt * (1 - 1e-9)
                                 for _, _, p in channels)
                and t_remote >= STEPS_PER_TIME_CONSTANT * dt * (1 - 1e-9))

    def slots(capacity: float) -> int:
        return math.ceil(capacity / dt * (1 - 1e-12)) + _device.SAMPLES_PER_DELAY

    def reach(profile: DelayProfile) -> float:  # how far back the buffer is read (s)
        return _packet_reach(profile, dt, substeps, dt_c) if _packets(profile) else float(profile.hi)

    b_reach = reach(backward)
    if device.buffer_capacity is not None and b_reach > device.buffer_capacity * (1 + 1e-12):
        raise ConfigError(f"the held samples reach {b_reach:g} s back (the oldest read of the buffer), above "
                          f"device.buffer_capacity = {device.buffer_capacity:g} s")
    capacity = device.buffer_capacity if device.buffer_capacity is not None else b_reach
    physics = _device.PhysicsPlan(substeps, dt, True, slots(capacity), capacity, bool(resolved), rule,
                                  network=_packets(backward))
    f_hi = reach(forward) if forward is not None else 0.0
    return ChannelPlan(physics, slots(f_hi) if forward is not None and f_hi > 0 else 0, f_hi, t_remote)


def _packets(profile: DelayProfile | None) -> bool:
    """Whether a channel carries packets (``delay.kind`` "network" or "trace"): its samples are held."""
    return bool(getattr(profile, "network", False))


def packet_period(profile: DelayProfile, device: _device.DeviceConfig) -> float:
    """A packet channel's sampling period (s): its ``period``, else the control step."""
    period = getattr(profile, "period", None)
    return float(period if period is not None else device.control_dt)


def _packet_substeps(table: str, profile: DelayProfile, device: _device.DeviceConfig) -> int:
    """``device.network_substeps`` for one packet channel, its error naming that channel's table."""
    try:
        return _device.network_substeps(packet_period(profile, device), device)
    except ConfigError as err:
        raise ConfigError(err.reason, key=f"{table}.period", value=err.value) from None


def _fitting_substeps(low: int, packet_channels, device: _device.DeviceConfig) -> int:
    """The fewest substeps from ``low`` up to ``MAX_SUBSTEPS`` per control step that suit every packet channel."""
    for substeps in range(low, _device.MAX_SUBSTEPS + 1):
        fixed = dataclasses.replace(device, substeps=substeps)
        try:
            for table, profile in packet_channels:
                _packet_substeps(table, profile, fixed)
        except ConfigError:
            continue
        return substeps
    table, profile = packet_channels[0]
    raise ConfigError(f"no physics step of at least {low} per control step (up to {_device.MAX_SUBSTEPS}) makes "
                      "every packet period a whole number of at least "
                      f"{_device.STEPS_PER_PERIOD} physics steps", key=f"{table}.period",
                      value=packet_period(profile, device))


def _packet_reach(profile: DelayProfile, dt: float, substeps: int, control_dt: float) -> float:
    """How far back (s) a packet channel's buffer is read over the run: its oldest read plus two steps."""
    packets: Any = profile
    return _device.held_reach(packets, dt, round(packets._horizon() / control_dt) * substeps)


# ------------------------------------------------------------------------------------------------ the model


def contact_solref(remote: Remote) -> tuple[float, float]:
    """solref in MuJoCo's direct form (-stiffness, -damping), in constraint space: with the exact diagonal
    A = 1 / mass (``diagexact``) and the constant impedance d, MuJoCo's normal force is
    f = wall_k delta + wall_b delta' + d F_push (docs/bilateral.md), so stiffness = wall_k / mass and
    damping = wall_b / mass (MuJoCo divides both by d itself). The four-channel loop's local force feedback
    -C_5 F_e acts on the slave with the contact force itself: both scaled by (1 + c5), MuJoCo's force is
    (1 + c5) F_e."""
    scale = 1.0 + remote.c5 if remote.four_channel else 1.0  # the slave's local force feedback: (1 + c5) F_e
    return -scale * remote.wall_k / remote.mass, -scale * remote.wall_b / remote.mass


@lru_cache(maxsize=32)
def _compiled(params: ImpedanceParams, remote: Remote, operator: Operator, plan: ChannelPlan, interp: str,
              scene: str, control: int = 0) -> mujoco.MjModel:
    spec = _device.device_spec(params, _device.Environment(), plan.physics, interp, control=control)
    handle = spec.body("handle")
    lift = operator_scale(remote)  # the four-channel master's local force feedback: (1 + c6) F_h
    handle.mass = params.m + (lift * operator.mass if operator.impedance else 0.0)
    op = spec.actuator("operator")
    op.gainprm[0] = lift
    if operator.impedance:  # F_h = k_h (x_d - x) - b_h x': ctrl = x_d, the bias acts inside every RK4 stage
        op.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        op.gainprm[0] = lift * operator.stiffness
        op.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        op.biasprm[:3] = [0.0, -lift * operator.stiffness, -lift * operator.damping]
    if remote.four_channel or remote.wave:  # the master's local part of the channel acts on its own state
        back = spec.actuator("wall")
        back.biastype = mujoco.mjtBias.mjBIAS_AFFINE  # length = -x, velocity = -v (gear -1)
        back.biasprm[:3] = ([0.0, -remote.coupling_k, -remote.coupling_b] if remote.four_channel
                            else [0.0, 0.0, -remote.wave_b])
    if remote.position_force:  # the contact force pushes, never pulls: a cubic read rings below 0 by a hair
        wall = spec.actuator("wall")
        wall.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        wall.forcerange = [0.0, np.inf]
    child = _read_scene(scene)
    frame = spec.worldbody.add_frame(pos=[0.0, OFFSET_Y, 0.0])
    spec.attach(child, prefix=PREFIX, frame=frame)
    slave = spec.body(PREFIX + "slave")
    slave.pos = [0.0, 0.0, 0.0]
    slave.quat = [1.0, 0.0, 0.0, 0.0]
    slave.explicitinertial = True
    slave.mass = remote.mass
    slave.ipos = [0.0, 0.0, 0.0]
    slave.inertia = [1e-4, 1e-4, 1e-4]
    joint = spec.joint(PREFIX + "slave_slide")
    joint.axis = [1.0, 0.0, 0.0]
    joint.pos = [0.0, 0.0, 0.0]
    joint.damping = [remote.damping, 0.0, 0.0]
    joint.stiffness = [0.0, 0.0, 0.0]
    joint.armature = 0.0
    joint.frictionloss = 0.0
    joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    tip, wall_geom = spec.geom(PREFIX + "tip"), spec.geom(PREFIX + "wall")
    tip.pos = [-tip.size[0], 0.0, 0.0]  # its front point is at the joint position x_s
    wall_geom.pos = [remote.wall_x, 0.0, 0.0]
    wall_geom.quat = [math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0]  # the plane's normal (its z) along -x
    for geom in spec.geoms:  # only the pair below collides
        geom.contype, geom.conaffinity = 0, 0
    k, b = contact_solref(remote)
    spec.add_pair(geomname1=PREFIX + "tip", geomname2=PREFIX + "wall", condim=1, margin=0.0, gap=0.0,
                  solref=[k, b], solimp=[IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0])
    spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_DIAGEXACT)  # R from the exact A = 1 / mass
    coupling = spec.add_actuator(name=PREFIX + "coupling", target=PREFIX + "slave_slide",
                                 trntype=mujoco.mjtTrn.mjTRN_JOINT)
    coupling.gear[0] = 1.0
    coupling.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    coupling.gainprm[0] = 1.0  # command k_c x + b_c v of the master, read tau_f late
    coupling.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    coupling.biasprm[:3] = [0.0, -remote.coupling_k, -remote.coupling_b]  # minus k_c x_s + b_c v_s, continuous
    if remote.wave:  # the slave's port: F_s = sqrt(2 b) u_s - b v_s
        coupling.biasprm[:3] = [0.0, 0.0, -remote.wave_b]
    channels = [coupling]
    if remote.wave and remote.wave_drift_k > 0.0:  # the drift spring k_d (x(t - tau_f) - x_s), beside the wave
        drift = spec.add_actuator(name=PREFIX + "drift", target=PREFIX + "slave_slide",
                                  trntype=mujoco.mjtTrn.mjTRN_JOINT)
        drift.gear[0] = 1.0
        drift.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        drift.gainprm[0] = 1.0
        drift.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        drift.biasprm[:3] = [0.0, -remote.wave_drift_k, 0.0]
        channels.append(drift)
    if plan.forward_delayed:
        for actuator in channels:
            actuator.nsample, actuator.delay = plan.forward_nsample, plan.forward_capacity
            actuator.interp = schema.INTERPOLATIONS.index(interp)
    try:
        model = spec.compile()
    except Exception as err:  # noqa: BLE001 - a user's scene that does not compile once attached
        raise _scene_error(scene, f"the remote scene does not compile with the device: {_one_line(err)}") from None
    _check_placement(model, remote, scene)
    return model


def operator_scale(remote: Remote) -> float:
    """1 + c6 for the four-channel loop (its master's local force feedback adds c6 F_h to the operator's force),
    else 1."""
    return 1.0 + remote.c6 if remote.four_channel else 1.0


def _check_placement(model: mujoco.MjModel, remote: Remote, scene: str) -> None:
    """The wall's face at wall_x facing -x and the tip's front at the joint, in the compiled model (a wall geom
    on an offset or moving body, or an offset tip, would make another contact than the experiment's)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    wall, tip = model.geom(PREFIX + "wall").id, model.geom(PREFIX + "tip").id
    normal = data.geom_xmat[wall].reshape(3, 3)[:, 2]
    front = data.geom_xpos[tip][0] + model.geom_size[tip][0]
    if (model.geom_bodyid[wall] != 0 and model.body_dofnum[model.geom_bodyid[wall]] > 0) or \
            abs(data.geom_xpos[wall][0] - remote.wall_x) > 1e-12 or abs(normal[0] + 1.0) > 1e-12:
        raise _scene_error(scene, "geom 'wall' must be fixed with its face at remote.wall_x (it sits in an "
                          "offset or moving body)")
    if abs(front) > 1e-12:
        raise _scene_error(scene, "geom 'tip' does not sit on the slave's joint (the body 'slave' is offset)")


def build_model(params: ImpedanceParams, remote: Remote, operator: Operator, plan: ChannelPlan, *,
                interp: str = "cubic", scene: Path | str | None = None, tau_b0: float = 0.0,
                tau_f0: float = 0.0, control: int = 0) -> mujoco.MjModel:
    """The device scene with the remote scene attached, compiled with the experiment's parameters (a fresh copy),
    its two delays set to tau_b0 and tau_f0 (s). scene: the remote MJCF file (default: ``remote.scene`` as a
    shipped scene or a path, ``resolve_scene``); control: 1 adds the device's ``motor`` actuator (a local
    controller's force on the handle, ``device.CONTROL_ACTUATORS``), 0 none."""
    if scene is None:
        scene = resolve_scene(remote.scene, None)
    check_scene(Path(scene))  # its names and types, before the assembly reads them (cached per file)
    model = copy.copy(_compiled(params, remote, operator, plan, interp, str(scene), int(control)))
    model.actuator_delay[model.actuator("wall").id] = tau_b0
    if plan.forward_delayed:
        for name in forward_actuators(model):
            model.actuator_delay[model.actuator(name).id] = tau_f0
    return model


def forward_actuators(model: mujoco.MjModel) -> tuple[str, ...]:
    """The actuators of the forward channel: the slave's coupling, and the wave's drift spring when it has one."""
    drift = PREFIX + "drift"
    return (PREFIX + "coupling",) + ((drift,) if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, drift) >= 0
                                     else ())


# ------------------------------------------------------------------------------------------------ the loop


def simulate(params: ImpedanceParams, remote: Remote, operator: Operator, device: _device.DeviceConfig,
             backward: DelayProfile, forward: DelayProfile | None, operator_input: OperatorInput, duration: float, *,
             scene: Path | str | None = None,
             on_block: Callable[[dict[str, np.ndarray]], None] | None = None,
             controller: _device.LinearControl | _device.StepControl | None = None) -> _device.DeviceRun:
    """Run the bilateral loop for ``duration`` seconds (see the module docstring).

    The trace has the device's series (``f_operator`` is F_h, the hand's force for an impedance operator;
    ``f_wall`` is F_fb as it reaches the handle, delayed; ``tau`` the backward delay) and ``x_remote`` (m),
    ``v_remote`` (m/s), ``f_contact`` (N, MuJoCo's contact force), ``f_coupling`` (N, F_c) and ``tau_forward``
    (s), at the control instants. scene: as in ``build_model``; on_block: as in ``device.simulate``. The run stops
    cleanly when |x| or |x_s| passes ``device.position_bound``.

    controller: a local controller at the master, as in ``device.simulate``: a ``LinearControl`` (damping
    injection, u = -kv v ...) or a ``StepControl`` without a remote side (TDPA's one-port observer: ``energy``
    false), evaluated at every control instant from the handle's measured state, the operator's force and the
    delayed backward force acting then (``actuator_force`` of the ``wall`` actuator after ``mj_forward``), its
    force u held over the control step on the ``motor`` actuator; the trace gains ``u_control`` (N).
    """
    if getattr(controller, "energy", False):
        raise ConfigError("a controller with a remote side (TDPA's two-port observer) is not taken by the bilateral "
                          "loop: use observer = 'one-port' (docs/bilateral.md, \"Controllers\")",
                          key="controller.observer", value="two-port")
    check_architecture(params, remote, operator, backward, forward)
    plan = plan_channels(backward, forward, remote, device)
    phys = plan.physics
    t = _device.control_times(duration, device.control_dt)
    n = len(t) - 1
    sub = phys.substeps
    u = operator_input.sample(t, device.control_dt)
    no_forward = Constant(0.0)
    forward_profile = forward if forward is not None else no_forward
    taus_b, every_b = _channel_delays(backward, phys.dt, n * sub, device)
    taus_f, every_f = _channel_delays(forward_profile, phys.dt, n * sub, device)
    tau_t = backward.sample(t, device.control_dt)
    tau_ft = forward_profile.sample(t, device.control_dt)
    model = build_model(params, remote, operator, plan, interp=device.interp, scene=scene,
                        tau_b0=float(taus_b[0]), tau_f0=float(taus_f[0]) if plan.forward_delayed else 0.0,
                        control=0 if controller is None else 1)
    hold_packets(model, [*([model.actuator("wall").id] if every_b is not None else []),
                         *([model.actuator(name).id for name in forward_actuators(model)]
                           if every_f is not None and plan.forward_delayed else [])])
    data = mujoco.MjData(model)
    rows = np.zeros((n + 1, 8))
    u_control = None if controller is None else np.zeros(n + 1)
    steps, finish = _stepper(model, data, remote, plan, u.tolist(),
                             None if backward.constant else taus_b.tolist(),
                             None if forward_profile.constant or not plan.forward_delayed else taus_f.tolist(),
                             float(backward.hi) == 0.0 and every_b is None, rows, every_b, every_f, controller,
                             u_control, params, operator)
    bound = device.position_bound
    stopped, last, simulated, wall_time = _device.drive(
        n, steps, finish, _mujoco_warnings.checked(
            data, rows, lambda k0, k1: _check_bounds(rows, k0, k1, bound, device.control_dt)),
        lambda k0, k1: _slice(t, rows, tau_t, tau_ft, k0, k1, u_control), on_block)
    trace = _slice(t, rows, tau_t, tau_ft, 0, last + 1, u_control)
    return _device.DeviceRun({k: v.copy() for k, v in trace.items()}, stopped, phys, wall_time,
                             steps=simulated * sub)


def _channel_delays(profile: DelayProfile, dt: float, steps: int,
                    device: _device.DeviceConfig) -> tuple[np.ndarray, int | None]:
    """A channel's buffer delay at each physics step 0..steps (s) and, for packets, the physics steps between two
    samples its sender takes (None otherwise). Packets: ``device.network_delays`` (every RK4 stage reads the held
    sample); other kinds: the delay at the step's midpoint (MuJoCo holds it over the step's stages)."""
    if _packets(profile):
        packets: Any = profile
        every = round(packet_period(profile, device) / dt)
        return _device.network_delays(packets.reception(dt, steps), dt), every
    mid = (np.arange(steps + 1) + 0.5) * dt
    return profile.sample(mid, device.control_dt), None


def hold_packets(model: mujoco.MjModel, actuators) -> None:
    """Read a packet channel's buffers zero-order-held (its samples are held between packets): the delayed
    ``actuators`` (ids) of the channels that carry packets (``actuator_history``'s interp; the one-axis and the
    three-axis bilateral loops)."""
    zoh = schema.INTERPOLATIONS.index("zoh")
    for i in actuators:
        model.actuator_history[i, 1] = zoh


#: the columns of the loop's sample rows
_COLUMNS = ("x_device", "v_device", "f_operator", "f_wall", "x_remote", "v_remote", "f_contact", "f_coupling")


def _slice(t, rows, tau_t, tau_ft, k0: int, k1: int, u_control=None) -> dict[str, np.ndarray]:
    out = {"t": t[k0:k1], **{name: rows[k0:k1, i] for i, name in enumerate(_COLUMNS)}, "tau": tau_t[k0:k1],
           "tau_forward": tau_ft[k0:k1]}
    if u_control is not None:
        out["u_control"] = u_control[k0:k1]
    return out


def _check_bounds(rows, k0: int, k1: int, bound: float, control_dt: float) -> tuple[str | None, int]:
    """As ``device._check_bound``, for the handle (column 0) and the slave (column 4)."""
    stopped, last = _device._check_bound(rows, k0, k1, bound, control_dt)
    remote = rows[k0:k1, 4:5]
    slave_stop, slave_last = _device._check_bound(remote, 0, k1 - k0, bound, control_dt)
    if slave_stop is not None and (stopped is None or k0 + slave_last < last):
        k = k0 + slave_last
        value = rows[k, 4]
        what = "not finite" if not math.isfinite(value) else f"|x_remote| = {abs(value):.3g} m"
        return (f"stopped at t = {k * control_dt:.3f} s: {what} passed device.position_bound = {bound:g} m "
                "(the loop is unstable)"), k
    return stopped, last


def _stepper(model, data, remote: Remote, plan: ChannelPlan, u: list, taus_b: list | None, taus_f: list | None,
             back_now: bool, rows: np.ndarray, every_b: int | None = None, every_f: int | None = None,
             controller=None, u_control: np.ndarray | None = None, params: ImpedanceParams | None = None,
             operator: Operator | None = None) -> tuple[Callable, Callable]:
    """The hot loop: ``(steps, finish)`` as in ``device._stepper``. Per physics step: the delays (if they vary),
    the forward command k_c x + b_c v, ``mj_forward``, the backward command read from MuJoCo (the contact force,
    or the coupling actuator's force), then ``mj_RungeKutta`` (``mj_step`` when the backward delay is 0: its
    command is then read now, so the forward pass is redone with it). every_b, every_f: a packet channel's
    sender samples only every this many physics steps, and its command holds that sample until the next.

    With a controller, at each control instant k: a ``LinearControl``'s force from the measured state is written
    to the motor before the forward pass; a ``StepControl`` (TDPA) reads the delayed force that acts now from
    that forward pass (``actuator_force`` of ``wall``), and the pass is repeated with its force on the motor (a
    forward pass writes no history: only advancing the state does)."""
    qpos, qvel, ctrl, frc, sensordata = data.qpos, data.qvel, data.ctrl, data.actuator_force, data.sensordata
    delay = model.actuator_delay
    op, back, couple, qs, vs = _loop_ids(model)
    forward_pass, runge_kutta, step, contact_force = mujoco.mj_forward, mujoco.mj_RungeKutta, mujoco.mj_step, \
        mujoco.mj_contactForce
    kc, bc, sub, pf = remote.coupling_k, remote.coupling_b, plan.physics.substeps, remote.position_force
    out = np.zeros(6)

    def contact() -> float:  # MuJoCo's normal force of the (tip, wall) pair: the only contact there is
        f = 0.0
        for i in range(data.ncon):
            contact_force(model, data, i, out)
            f += out[0]
        return f

    def two_channel(i: int) -> float:
        if taus_b is not None:
            delay[back] = taus_b[i]
        if taus_f is not None:
            delay[couple] = taus_f[i]
        if every_f is None or i % every_f == 0:
            ctrl[couple] = kc * qpos[0] + bc * qvel[0]
        forward_pass(model, data)
        f = contact()
        if every_b is None or i % every_b == 0:
            ctrl[back] = f if pf else frc[couple]
        return f

    prepare: Callable[[int], float] = two_channel
    if remote.four_channel or remote.wave:
        assert params is not None and operator is not None  # simulate passes them
        build = _four_channel_prepare if remote.four_channel else _wave_prepare
        prepare = build(model, data, remote, params, operator, contact, taus_b, taus_f, every_b, every_f,
                        back_now, plan.forward_delayed)
    lift = operator_scale(remote)

    def record(k: int, f: float) -> None:
        row = rows[k]
        row[0], row[1], row[2], row[3] = sensordata[0], sensordata[1], sensordata[2] / lift, sensordata[3]
        row[4], row[5], row[6], row[7] = qpos[qs], qvel[vs], f, frc[couple]

    now = back_now or ((remote.four_channel or remote.wave) and not plan.forward_delayed)
    advance = (lambda: step(model, data)) if now else (lambda: runge_kutta(model, data, 4))
    first = _control_instant(model, data, controller, u, u_control, prepare, forward_pass)

    def steps(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            ctrl[op] = u[k]
            i = k * sub
            record(k, first(k, i))
            advance()
            for i in range(k * sub + 1, (k + 1) * sub):
                prepare(i)
                advance()

    def finish(n: int) -> None:
        ctrl[op] = u[n]
        record(n, first(n, n * sub))

    return steps, finish


def _four_channel_prepare(model, data, remote: Remote, params: ImpedanceParams, operator: Operator,
                          contact: Callable[[], float], taus_b: list | None, taus_f: list | None, every_b: int | None,
                          every_f: int | None, back_now: bool, forward_delayed: bool) -> Callable[[int], float]:
    """``prepare(i)`` of the four-channel loop (docs/bilateral.md, "Four channels"): after ``mj_forward`` at t,
    the forward command c_f = c1 (mass a_h + (damping + b_c) v_h + k_c x_h) + c3 F_h (C_1 v_h + C_3 F_h in time)
    and the backward one c_b = c4 (m a_e + (b + b_c) v_e + k_c x_e) - c2 F_e (-C_4 v_e - C_2 F_e), with MuJoCo's
    accelerations at t; the local parts (-C_s v_e, -C_m v_h) are the actuators' biases, -C_5 F_e the contact's
    (1 + c5) scale, C_6 F_h the operator actuator's (1 + c6). F_h is the force the handle receives from the
    operator: the input, or for the hand its spring-damper force less its mass times the handle's acceleration.
    A channel read now (delay 0) makes the accelerations a linear fixed point: solved from three forward passes
    (the map from the commands' accelerations to MuJoCo's is affine)."""
    qpos, qvel, qacc, ctrl, frc = data.qpos, data.qvel, data.qacc, data.ctrl, data.actuator_force
    delay = model.actuator_delay
    op, back, couple, qs, vs = _loop_ids(model)
    forward_pass = mujoco.mj_forward
    g = remote.gains
    kc, bc, ms, ds = remote.coupling_k, remote.coupling_b, remote.mass, remote.damping
    m, b = params.m, params.b
    m_h = operator.mass if operator.impedance else 0.0
    c1, c2, c3, c4 = g.c1, g.force_back, g.force_forward, g.c4
    lift, wall_scale = 1.0 + g.c6, 1.0 + g.c5
    now = back_now or not forward_delayed

    def commands(a_h: float, a_e: float, fe: float) -> tuple[float, float]:
        f_h = frc[op] / lift - m_h * a_h
        cf = c1 * (ms * a_h + (ds + bc) * qvel[0] + kc * qpos[0]) + c3 * f_h
        cb = c4 * (m * a_e + (b + bc) * qvel[vs] + kc * qpos[qs]) - c2 * fe
        return cf, cb

    def write(i: int, cf: float, cb: float) -> None:
        if every_f is None or i % every_f == 0:
            ctrl[couple] = cf
        if every_b is None or i % every_b == 0:
            ctrl[back] = -cb

    def prepare(i: int) -> float:
        if taus_b is not None:
            delay[back] = taus_b[i]
        if taus_f is not None:
            delay[couple] = taus_f[i]
        forward_pass(model, data)
        fe = contact() / wall_scale
        if not now:
            write(i, *commands(qacc[0], qacc[vs], fe))
            return fe
        probe = []
        for a in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):
            write(i, *commands(a[0], a[1], fe))
            forward_pass(model, data)
            probe.append((float(qacc[0]), float(qacc[vs])))
        q0 = np.array(probe[0])
        gain = np.column_stack([np.array(probe[1]) - q0, np.array(probe[2]) - q0])
        a_h, a_e = np.linalg.solve(np.eye(2) - gain, q0)
        write(i, *commands(float(a_h), float(a_e), fe))
        return fe

    return prepare


def _wave_prepare(model, data, remote: Remote, params: ImpedanceParams, operator: Operator,
                  contact: Callable[[], float], taus_b: list | None, taus_f: list | None, every_b: int | None,
                  every_f: int | None, back_now: bool, forward_delayed: bool) -> Callable[[int], float]:
    """``prepare(i)`` of the wave loop (docs/bilateral.md, "Wave variables"), in units of force (each wave times
    sqrt(2 b)): after ``mj_forward`` at t the master's received wave is W_m = F_m - b v_h (F_m the ``wall``
    actuator's force, its bias b v_h) and the slave's U_s = F_s + b v_s (F_s the coupling's, its bias -b v_s);
    the master sends U_m = 2 b v_h + W_m, the slave W_s = U_s - 2 b v_s. A channel read now (delay 0) passes the
    other end's wave of this instant instead (never both: ``check_architecture``). With the drift correction
    (``wave_drift_k`` = b lambda) the slave's port velocity is v_s - lambda e, e = x(t - tau_f) - x_s (Chopra,
    Spong, Ortega and Barabanov): the drift actuator's force k_d e on the slave, and W_s gains 2 k_d e."""
    qpos, qvel, ctrl, frc = data.qpos, data.qvel, data.ctrl, data.actuator_force
    delay = model.actuator_delay
    back = model.actuator("wall").id
    names = forward_actuators(model)
    couple = model.actuator(names[0]).id
    drift = model.actuator(names[1]).id if len(names) > 1 else None
    joint = model.joint(PREFIX + "slave_slide").id
    vs = int(model.jnt_dofadr[joint])
    forward_pass = mujoco.mj_forward
    bw, kd = remote.wave_b, remote.wave_drift_k
    del params, operator

    def prepare(i: int) -> float:
        if taus_b is not None:
            delay[back] = taus_b[i]
        if taus_f is not None:
            delay[couple] = taus_f[i]
            if drift is not None:
                delay[drift] = taus_f[i]
        forward_pass(model, data)
        v_h, v_e = qvel[0], qvel[vs]
        corrected = 2.0 * frc[drift] if drift is not None else 0.0  # 2 b lambda e: the port's velocity v_e - lambda e
        if back_now:  # W_m = W_s of now: the slave's first
            u_s = frc[couple] + bw * v_e
            w_s = u_s - 2.0 * bw * v_e + corrected
            u_m = 2.0 * bw * v_h + w_s
        else:
            u_m = 2.0 * bw * v_h + (frc[back] - bw * v_h)
            u_s = frc[couple] + bw * v_e if forward_delayed else u_m
            w_s = u_s - 2.0 * bw * v_e + corrected
        if every_f is None or i % every_f == 0:
            ctrl[couple] = u_m
            if drift is not None:
                ctrl[drift] = kd * qpos[0]
        if every_b is None or i % every_b == 0:
            ctrl[back] = w_s
        return contact()

    return prepare


def _control_instant(model, data, controller, fh: list, u_control: np.ndarray | None, prepare: Callable[[int], float],
                     forward_pass: Callable) -> Callable[[int, int], float]:
    """The first physics step of control instant k (physics step i): ``prepare(i)``, with the controller's force
    written to the ``motor`` actuator (see ``_stepper``); returns the contact force, as ``prepare``."""
    if controller is None:
        return lambda k, i: prepare(i)
    qpos, qvel, ctrl, frc = data.qpos, data.qvel, data.ctrl, data.actuator_force
    motor, back = model.actuator("motor").id, model.actuator("wall").id
    assert u_control is not None  # a controller records its force
    if isinstance(controller, _device.LinearControl):
        kx, kv, kf = (np.asarray(a, dtype=float).tolist() for a in (controller.kx, controller.kv, controller.kf))

        def linear(k: int, i: int) -> float:
            u_control[k] = ctrl[motor] = -kx[k] * qpos[0] - kv[k] * qvel[0] + kf[k] * fh[k]
            return prepare(i)
        return linear

    def stepped(k: int, i: int) -> float:
        f = prepare(i)
        u_control[k] = ctrl[motor] = float(controller(k, float(qpos[0]), float(qvel[0]), fh[k], float(frc[back]),
                                                      0.0))
        forward_pass(model, data)  # the accelerations with the motor's force (the contact's is unchanged)
        return f
    return stepped


# ------------------------------------------------------------------------------------------------ the linear DDE


@dataclass(frozen=True)
class LoopMatrices:
    """z' = A0 z + sum_k A_k z(t - tau_k) + B w (+ c, a constant) for z = [x' (m/s), x (m), x_s' (m/s), x_s (m)]:
    ``terms`` the (A_k, tau_k) (1/s, s; tau_f, tau_b and tau_f + tau_b where they enter), w the operator's input
    (F_h in N, or x_d in m for the hand), c the wall's constant (contact: wall_k wall_x / mass on x_s'')."""

    A0: np.ndarray
    terms: tuple[tuple[np.ndarray, float], ...]
    B: np.ndarray
    c: np.ndarray


def loop_matrices(params: ImpedanceParams, remote: Remote, operator: Operator, tau_f: float, tau_b: float, *,
                  contact: bool) -> LoopMatrices:
    """The bilateral loop as a linear DDE: in free space (f_contact = 0) or in permanent contact
    (f_contact = wall_k delta + wall_b delta'), for constant delays tau_f, tau_b (s); see the module docstring.
    The four-channel and wave loops are neutral, not of this form: ConfigError naming ``remote.architecture``."""
    if remote.architecture in NOT_RETARDED:
        carried = "accelerations" if remote.four_channel else "waves reflected at both ends"
        raise ConfigError(NO_EXACT.get(remote.architecture, f"the {remote.architecture} loop is a neutral delay "
                                       f"equation (its channels carry {carried}): its exact class is the count of "
                                       "its roots right of the imaginary axis (the run summary's roots_contact, "
                                       "testbed zwidth), not a located root"), key="remote.architecture",
                          value=remote.architecture)
    hand = operator.impedance
    m = params.m + (operator.mass if hand else 0.0)
    b = params.b + (operator.damping if hand else 0.0)
    k_h = operator.stiffness if hand else 0.0
    ms, kc, bc = remote.mass, remote.coupling_k, remote.coupling_b
    kw, bw = (remote.wall_k, remote.wall_b) if contact else (0.0, 0.0)
    a0 = np.zeros((4, 4))
    a0[0, 0], a0[0, 1] = -b / m, -k_h / m
    a0[1, 0] = 1.0
    a0[2, 2], a0[2, 3] = -(remote.damping + bc + bw) / ms, -(kc + kw) / ms
    a0[3, 2] = 1.0
    forward = np.zeros((4, 4))
    forward[2, 0], forward[2, 1] = bc / ms, kc / ms
    backward = np.zeros((4, 4))
    both = np.zeros((4, 4))
    if remote.position_force:  # F_fb(t - tau_b) = wall_b v_s(t - tau_b) + wall_k (x_s(t - tau_b) - wall_x)
        backward[0, 2], backward[0, 3] = -bw / m, -kw / m
    else:  # F_fb(t - tau_b) = F_c(t - tau_b)
        backward[0, 2], backward[0, 3] = bc / m, kc / m
        both[0, 0], both[0, 1] = -bc / m, -kc / m
    terms = [(a, tau) for a, tau in ((forward, tau_f), (backward, tau_b), (both, tau_f + tau_b)) if np.any(a)]
    bvec = np.array([k_h / m if hand else 1.0 / m, 0.0, 0.0, 0.0])
    c = np.zeros(4)
    if contact:
        c[2] = kw * remote.wall_x / ms
        if remote.position_force:
            c[0] = kw * remote.wall_x / m
    return LoopMatrices(a0, tuple(terms), bvec, c)


def round_trip_system(mats: LoopMatrices, round_trip: float) -> tuple[np.ndarray, tuple[tuple[np.ndarray, float], ...]]:
    """(A0', terms') of one delay, the round trip T = tau_f + tau_b (s), with the characteristic function of ``mats``.

    In det(s I - A0 - sum_k A_k e^{-s tau_k}) the forward channel's entries sit in row 2 (columns 0, 1), the
    backward's and the round trip's in row 0; rows 1 and 3 are [-1, s, 0, 0] and [0, 0, -1, s]. A term of the
    expansion with a forward entry and none of row 0's delayed ones puts rows 0 and 2 on columns 0, 1 and leaves
    row 1 no column; one with a backward entry and no forward one leaves row 3 none: every term carries
    e^{-s tau_f} e^{-s tau_b} = e^{-s T} or no delay at all. So the forward channel joins A0 (delay 0) and the
    rest is delayed by T, the slave's clock shifted by tau_f (the position-force loop then reads the past of the
    slave's two components only: half the collocation)."""
    a0 = mats.A0.copy()
    delayed = np.zeros_like(a0)
    for a, _ in mats.terms:
        if np.any(a[[0, 1, 3]]):  # the backward channel and the round trip (row 0)
            delayed = delayed + a
        else:  # the forward channel (row 2 only)
            a0 = a0 + a
    return a0, (((delayed, round_trip),) if np.any(delayed) and round_trip > 0.0 else ())


def loop_roots(params: ImpedanceParams, remote: Remote, operator: Operator, tau_f: float, tau_b: float, *,
               contact: bool, count: int = 6, gains: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Rightmost ``count`` characteristic roots (rad/s) of ``loop_matrices`` (``characteristic_roots_multi`` on the
    one-delay form of ``round_trip_system``), with a linear controller at the master u = -kx x - kv v
    (``gains`` = (kx N/m, kv N s/m): damping injection is (0, b_c))."""
    mats = controlled(loop_matrices(params, remote, operator, tau_f, tau_b, contact=contact), params, operator,
                      gains)
    a0, terms = round_trip_system(mats, tau_f + tau_b)
    return characteristic_roots_multi(a0, terms, count)


def controlled(mats: LoopMatrices, params: ImpedanceParams, operator: Operator,
               gains: tuple[float, float]) -> LoopMatrices:
    """``mats`` with the master's controller u = -kx x - kv v (kx N/m, kv N s/m) on the handle: A0's row of x''."""
    kx, kv = gains
    if kx == 0.0 and kv == 0.0:
        return mats
    m = params.m + (operator.mass if operator.impedance else 0.0)
    a0 = mats.A0.copy()
    a0[0, 0] -= kv / m
    a0[0, 1] -= kx / m
    return dataclasses.replace(mats, A0=a0)


def loop_stability(params: ImpedanceParams, remote: Remote, operator: Operator, tau_f: float, tau_b: float, *,
                   contact: bool, count: int = 6, gains: tuple[float, float] = (0.0, 0.0)) -> dict:
    """The loop's rightmost roots and whether it is stable: ``roots`` ([re, im] pairs, rad/s), ``stable`` (every
    root but the drift mode left of the imaginary axis), ``drift_mode``: in free space with a force operator
    nothing ties the positions to the ground, so s = 0 is a root at every delay (master and slave move on
    together under a constant force); it is reported and left out of ``stable`` and ``rightmost``. ``gains``: the
    master's linear controller (``loop_roots``)."""
    roots = loop_roots(params, remote, operator, tau_f, tau_b, contact=contact, count=count + 1, gains=gains)
    drift = np.abs(roots) * max(tau_f, tau_b, 1e-3) < 1e-9
    rest = roots[~drift][:count]
    return {"roots": [[float(r.real), float(r.imag)] for r in rest],
            "rightmost": [float(rest[0].real), float(rest[0].imag)] if rest.size else None,
            "stable": bool(rest.size == 0 or rest[0].real < 0), "drift_mode": bool(drift.any())}


# ------------------------------------------------------------------------------------------------ the summary


def summary(trace, remote: Remote, operator: Operator, params: ImpedanceParams, plan: ChannelPlan,
            backward: DelayProfile, forward: DelayProfile | None, stopped: str | None, *,
            gains: tuple[float, float] = (0.0, 0.0), exact_reason: str | None = None) -> dict:
    """The bilateral facts of a run: contact (first time, time in contact, peak force, penetration), the forward
    delay, the physics plan's remote side, the loop's rightmost roots in free space and in permanent contact (for
    constant delays, with the master's linear controller ``gains`` = (kx N/m, kv N s/m); ``exact_reason``: why
    the run has no exact linear loop, e.g. TDPA, said instead of roots) and whether the contact force's
    oscillation decays. Roots that cannot be computed are said so (``exact`` None, the reason): the run stands."""
    t, f, xs = (np.asarray(trace[k]) for k in ("t", "f_contact", "x_remote"))
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    touching = f > 0.0
    delta = xs - remote.wall_x
    out: dict = {
        "architecture": remote.architecture, "operator": operator.kind,
        "contact": {"first_time": float(t[np.argmax(touching)]) if touching.any() else None,
                    "time_in_contact": float(touching.sum() * dt),
                    "peak_force": float(f.max()) if len(f) else 0.0,
                    "max_penetration": float(max(delta.max(), 0.0)) if len(delta) else 0.0,
                    "final_penetration": float(max(delta[-1], 0.0)) if len(delta) else 0.0,
                    "final_force": float(f[-1]) if len(f) else 0.0},
        "delay_forward": None if forward is None else {
            "min": float(np.min(trace["tau_forward"])), "max": float(np.max(trace["tau_forward"])),
            "mean": float(np.mean(trace["tau_forward"]))},
        "remote_time_constant": plan.time_constant,
        "contact_model": {"solref": list(contact_solref(remote)), "impedance": IMPEDANCE, "diagexact": True},
        "decay": _decay(t, f, touching, stopped),
    }
    exact_reason = exact_reason if exact_reason is not None else NO_EXACT.get(remote.architecture)
    if exact_reason is not None:
        for case in ("free", "contact"):
            out[f"roots_{case}"] = {"exact": None, "reason": exact_reason}
    elif backward.constant and (forward is None or forward.constant):
        from testbed.errors import ConvergenceError

        tau_b = float(backward.hi)
        tau_f = float(forward.hi) if forward is not None else 0.0
        for case, contact in (("free", False), ("contact", True)):
            try:
                if remote.four_channel or remote.wave:
                    counted = four_channel_stability if remote.four_channel else wave_stability
                    facts = counted(params, remote, operator, tau_f, tau_b, contact=contact, damping=gains[1])
                else:
                    facts = loop_stability(params, remote, operator, tau_f, tau_b, contact=contact, count=2,
                                           gains=gains)
            except (ConvergenceError, ConfigError) as err:  # an extra that cannot be computed never discards the run
                out[f"roots_{case}"] = {"exact": None, "reason": f"not computed: {err}"}
                continue
            out[f"roots_{case}"] = {key: facts[key] for key in ("rightmost", "stable", "drift_mode", "unstable_roots")
                                    if key in facts}
    return out


def _decay(t: np.ndarray, f: np.ndarray, touching: np.ndarray, stopped: str | None) -> dict:
    """Whether the contact force settles: its spread about its last value over the last quarter of the time in
    contact against the second quarter (ratio < 1: decaying). Undefined without enough contact."""
    idx = np.flatnonzero(touching)
    if stopped is not None:
        return {"decaying": False, "ratio": None, "reason": "the run was stopped (unstable)"}
    if idx.size < 40:
        return {"decaying": None, "ratio": None, "reason": "too little contact to tell"}
    span = f[idx[0]:]
    q = len(span) // 4
    early = float(np.max(np.abs(span[q:2 * q] - span[-1])))
    late = float(np.max(np.abs(span[3 * q:] - span[-1])))
    ratio = late / early if early > 0 else 0.0
    return {"decaying": bool(ratio < 1.0), "ratio": ratio, "reason": None}


def scene_geometry(model: mujoco.MjModel) -> dict:
    """The slave's tip and the remote wall for the 3D view (m): sphere radius, the wall's centre and half sizes
    (a thin box on the plane, drawn as large as the plane's size)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    tip, wall = model.geom(PREFIX + "tip"), model.geom(PREFIX + "wall")
    size = wall.size
    center = data.geom_xpos[wall.id].copy()
    center[0] += 0.001
    return {"slave_center": data.geom_xpos[tip.id].tolist(), "slave_radius": float(tip.size[0]),
            "remote_wall_center": center.tolist(), "remote_wall_half_size": [0.001, float(size[1]), float(size[0])]}
