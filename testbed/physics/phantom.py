"""The PHANToM Premium 1.5 in closed form (pure numpy, no MuJoCo): the published kinematics and dynamics of
Cavusoglu, Feygin and Tendick, "A critical study of the mechanical and electrical properties of the PHANToM haptic
interface and improvements for high-performance control", Presence 11(6), 2002, and its motors' limits.

Coordinates (the paper's): q1 turns the arm about the vertical axis; q2 is the angle of the upper link (l1) above
the horizontal; q3 is the angle of the lower link (l2) from the downward vertical, measured in the arm's plane from
the same reference as q2 (absolute, not relative to link l1: the parallelogram drives it from the base). At
q = 0 the upper link points toward the operator and the lower link straight down.

Frame of the closed form (the paper's): x to the operator's right, y up, z toward the operator, origin at the tip
at q = 0, so the shoulder (where the three joint axes meet) is at (0, l2, -l1). ``PAPER_TO_WORLD`` turns it into
the MuJoCo models' world frame (CHAI3D's: x toward the operator, y to the right, z up, same origin).

Units: SI throughout (m, kg, kg m^2, s, N, N m, A, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError

#: world = PAPER_TO_WORLD @ paper: the paper's (x right, y up, z toward the operator) as CHAI3D's (x toward the
#: operator, y right, z up); a rotation (a cyclic permutation of the axes, determinant +1)
PAPER_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class PhantomParams:
    """The PHANToM Premium 1.5's parameters; every default is the published value named beside it.

    Lengths (m), from the paper: l1 upper link, l2 lower link (shoulder to elbow, elbow to tip), l3 the crank of
    the parallelogram (joint 3's drive link), l5 the centre of mass of body be along link l1 (negative: behind the
    shoulder), l6 that of body df along its crank, opposite to link l2.
    Masses (kg), from the paper: m_a lower link, m_c the parallelogram's rear link, m_be the upper link with its
    drum, m_df joint 3's drive with its counterweight.
    Inertias (kg m^2), from the paper, as (xx, yy, zz) in each body's axes (x along the joint axes, normal to the
    arm's plane; for be and c, z along link l1; for a, y along link l2; for df, y along its crank): I_a and I_c
    about their centres of mass, I_be and I_df about the joint axes (they turn about the shoulder), I_base_yy the
    base about the vertical axis. m_base (kg) is not in the paper and enters no equation (its centre of mass is
    on joint 1's axis); the default is the base's mass in mahilab/Phantom's model (cpp/src/PhantomModel.hpp).
    g: gravity (m/s^2), 9.81 as in the transcription mahilab/Phantom matlab/cavusoglu.m.
    Drive: ratios, the cable (capstan) ratios of joints 1, 2, 3; kt, the Maxon RE 25's torque constant (N m/A);
    current_continuous and current_peak (A), the motor's nominal (maximum continuous) and stall currents of the
    Maxon RE 25 118743 datasheet as transcribed in mahilab/Phantom's README; encoder_counts, counts per motor
    revolution.
    Joint limits (rad): q_min, q_max for q1, q2, q3 and the parallelogram's q3 - q2 in [rel_min, rel_max], the
    ranges of mahilab/Phantom's model (cpp/src/PhantomModel.hpp); the paper gives none.
    """

    l1: float = 0.215
    l2: float = 0.170
    l3: float = 0.0325
    l5: float = -0.0368
    l6: float = 0.0527
    m_a: float = 0.0202
    m_c: float = 0.0249
    m_be: float = 0.2359
    m_df: float = 0.1906
    I_a: tuple[float, float, float] = (0.4864e-4, 0.001843e-4, 0.4864e-4)
    I_c: tuple[float, float, float] = (0.959e-4, 0.959e-4, 0.0051e-4)
    I_be: tuple[float, float, float] = (11.09e-4, 10.06e-4, 0.591e-4)
    I_df: tuple[float, float, float] = (7.11e-4, 0.629e-4, 6.246e-4)
    I_base_yy: float = 11.87e-4
    m_base: float = 0.36159
    g: float = 9.81
    ratios: tuple[float, float, float] = (13.3, 11.2, 11.2)
    kt: float = 0.0234
    current_continuous: float = 1.24
    current_peak: float = 5.5
    encoder_counts: int = 1024
    q_min: tuple[float, float, float] = (-90 * _DEG, -124 * _DEG, -29 * _DEG)
    q_max: tuple[float, float, float] = (90 * _DEG, 119 * _DEG, 214 * _DEG)
    rel_min: float = -65 * _DEG
    rel_max: float = 55 * _DEG

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            key = f"phantom.{f.name}"
            if f.name == "encoder_counts":
                object.__setattr__(self, f.name, schema.integer(key, value, lo=1))
            elif isinstance(value, tuple):
                if len(value) != 3:
                    raise ConfigError("must hold 3 numbers", key=key, value=value)
                positive = f.name.startswith(("I_", "ratios"))
                object.__setattr__(self, f.name, tuple(
                    schema.number(f"{key}[{i}]", v, lo=0.0 if positive else None, lo_open=positive)
                    for i, v in enumerate(value)))
            else:
                signed = f.name in ("l5", "l6", "rel_min", "rel_max", "g")
                object.__setattr__(self, f.name, schema.number(key, value, lo=None if signed else 0.0,
                                                               lo_open=not signed))
        for i in range(3):
            if not self.q_min[i] < self.q_max[i]:
                raise ConfigError(f"q_min[{i}] = {self.q_min[i]:g} rad is not below q_max[{i}] = "
                                  f"{self.q_max[i]:g} rad", key="phantom.q_min")
        if not self.rel_min < self.rel_max:
            raise ConfigError(f"not below rel_max = {self.rel_max:g} rad", key="phantom.rel_min", value=self.rel_min)


#: the paper's device (every default of ``PhantomParams``)
PAPER = PhantomParams()


def _angles(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (3,):
        raise ConfigError(f"shape {q.shape}, expected the 3 joint angles (q1, q2, q3)", key="q")
    return q


def forward_kinematics(q, p: PhantomParams = PAPER) -> np.ndarray:
    """The tip's position (m) in the paper's frame at joint angles q (rad):
    x = sin q1 (l1 cos q2 + l2 sin q3), y = l2 - l2 cos q3 + l1 sin q2, z = -l1 + cos q1 (l1 cos q2 + l2 sin q3)."""
    q1, q2, q3 = _angles(q)
    reach = p.l1 * math.cos(q2) + p.l2 * math.sin(q3)
    return np.array([math.sin(q1) * reach, p.l2 - p.l2 * math.cos(q3) + p.l1 * math.sin(q2),
                     -p.l1 + math.cos(q1) * reach])


def jacobian(q, p: PhantomParams = PAPER) -> np.ndarray:
    """J(q) = d forward_kinematics / dq (m/rad, 3 x 3, columns q1, q2, q3), the paper's frame: tip velocity J q'
    and joint torques J^T F for a tip force F."""
    q1, q2, q3 = _angles(q)
    s1, c1, s2, c2, s3, c3 = math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2), math.sin(q3), math.cos(q3)
    reach = p.l1 * c2 + p.l2 * s3
    return np.array([[c1 * reach, -p.l1 * s1 * s2, p.l2 * s1 * c3],
                     [0.0, p.l1 * c2, p.l2 * s3],
                     [-s1 * reach, -p.l1 * c1 * s2, p.l2 * c1 * c3]])


def inverse_kinematics(x, p: PhantomParams = PAPER) -> np.ndarray:
    """Joint angles (rad) that put the tip at x (m, the paper's frame), on the branch of the home pose (the elbow
    above the line from the shoulder to the tip); ConfigError when x is out of the links' reach."""
    x = np.asarray(x, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ConfigError("expected a finite point (x, y, z) in m", key="x", value=x.tolist())
    dx, dy, dz = x[0], x[1] - p.l2, x[2] + p.l1  # from the shoulder
    q1 = math.atan2(dx, dz)
    reach = math.hypot(dx, dz)
    dist = math.hypot(reach, dy)
    cos_a = (p.l1 ** 2 + dist ** 2 - p.l2 ** 2) / (2 * p.l1 * dist) if dist > 0 else 2.0
    if not -1.0 <= cos_a <= 1.0:
        raise ConfigError(f"{dist:g} m from the shoulder: out of the links' reach [{abs(p.l1 - p.l2):g}, "
                          f"{p.l1 + p.l2:g}] m", key="x", value=tuple(float(v) for v in x))
    q2 = math.atan2(dy, reach) + math.acos(cos_a)
    q3 = math.atan2(reach - p.l1 * math.cos(q2), -(dy - p.l1 * math.sin(q2)))
    return np.array([q1, q2, q3])


def reachable(x, p: PhantomParams = PAPER) -> bool:
    """Whether the tip can reach x (m, the paper's frame) within the joint limits (on the home pose's branch)."""
    try:
        return within_limits(inverse_kinematics(x, p), p)
    except ConfigError:
        return False


def workspace_coverage(radius: float, p: PhantomParams = PAPER, points_per_axis: int = 21) -> float:
    """The share of a ball of ``radius`` (m) about the origin that the tip reaches (``reachable``), counted on a
    regular grid of ``points_per_axis``^3 points over its bounding cube (the points inside the ball)."""
    radius = schema.number("radius", radius, lo=0.0, lo_open=True, unit="m")
    axis = np.linspace(-radius, radius, schema.integer("points_per_axis", points_per_axis, lo=2))
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = grid[np.linalg.norm(grid, axis=1) <= radius * (1 + 1e-12)]
    return sum(reachable(x, p) for x in inside) / len(inside)


def within_limits(q, p: PhantomParams = PAPER) -> bool:
    """Whether joint angles q (rad) lie within the joint limits and the parallelogram's q3 - q2 range."""
    q = _angles(q)
    rel = q[2] - q[1]
    return bool(np.all(q >= p.q_min) and np.all(q <= p.q_max) and p.rel_min <= rel <= p.rel_max)


def _terms(p: PhantomParams) -> tuple[float, float, float, float, float, float]:
    """The constant coefficients of M(q) (kg m^2): M11 = k0 + a/2 cos 2q2 + b/2 cos 2q3 + c cos q2 sin q3,
    M22 = k22, M33 = k33, M23 = -c/2 sin(q2 - q3)."""
    ia, ic, ibe, idf = p.I_a, p.I_c, p.I_be, p.I_df
    la, lc = p.l1 * p.m_a, p.l1 * p.m_c
    k0 = (0.5 * (ia[1] + ia[2] + ibe[1] + ibe[2] + ic[1] + ic[2] + idf[1] + idf[2]) + p.I_base_yy
          + 0.5 * p.l1 * la + p.l2 ** 2 * p.m_a / 8 + p.l1 * lc / 8 + 0.5 * p.l3 ** 2 * p.m_c)
    a = ibe[1] - ibe[2] + ic[1] - ic[2] + p.l1 * la + p.l1 * lc / 4
    b = ia[1] - ia[2] + idf[1] - idf[2] - p.l2 ** 2 * p.m_a / 4 - p.l3 ** 2 * p.m_c
    c = p.l1 * (p.l2 * p.m_a + p.l3 * p.m_c)
    k22 = ibe[0] + ic[0] + p.l1 * la + p.l1 * lc / 4
    k33 = ia[0] + idf[0] + p.l2 ** 2 * p.m_a / 4 + p.l3 ** 2 * p.m_c
    return k0, a, b, c, k22, k33


def mass_matrix(q, p: PhantomParams = PAPER) -> np.ndarray:
    """The paper's joint-space inertia M(q) (kg m^2, 3 x 3, symmetric positive definite)."""
    _, q2, q3 = _angles(q)
    k0, a, b, c, k22, k33 = _terms(p)
    m11 = k0 + 0.5 * a * math.cos(2 * q2) + 0.5 * b * math.cos(2 * q3) + c * math.cos(q2) * math.sin(q3)
    m23 = -0.5 * c * math.sin(q2 - q3)
    return np.array([[m11, 0.0, 0.0], [0.0, k22, m23], [0.0, m23, k33]])


def coriolis_matrix(q, qd, p: PhantomParams = PAPER) -> np.ndarray:
    """C(q, q') (kg m^2/s, 3 x 3) from the Christoffel symbols of M(q): the velocity terms are C(q, q') q' (N m),
    and M' - 2C is skew. This is the paper's C except for the sign of C32 = -(c/2) cos(q2 - q3) q2', which the
    transcription mahilab/Phantom matlab/cavusoglu.m prints with a plus (MuJoCo's bias force decides it:
    tests/test_phantom.py)."""
    _, q2, q3 = _angles(q)
    qd1, qd2, qd3 = np.asarray(qd, dtype=float)
    _, a, b, c, _, _ = _terms(p)
    d2 = -a * math.sin(2 * q2) - c * math.sin(q2) * math.sin(q3)  # dM11/dq2
    d3 = -b * math.sin(2 * q3) + c * math.cos(q2) * math.cos(q3)  # dM11/dq3
    e = 0.5 * c * math.cos(q2 - q3)  # -dM23/dq2 = dM23/dq3
    return np.array([[0.5 * (d2 * qd2 + d3 * qd3), 0.5 * d2 * qd1, 0.5 * d3 * qd1],
                     [-0.5 * d2 * qd1, 0.0, e * qd3],
                     [-0.5 * d3 * qd1, -e * qd2, 0.0]])


def gravity_torques(q, p: PhantomParams = PAPER) -> np.ndarray:
    """N(q) (N m): the joint torques that hold the arm against gravity, N = dV/dq,
    N2 = g (l1 m_a + l5 m_be + l1 m_c / 2) cos q2, N3 = g (l2 m_a / 2 + l3 m_c - l6 m_df) sin q3."""
    _, q2, q3 = _angles(q)
    n2 = p.g * (p.l1 * p.m_a + p.l5 * p.m_be + 0.5 * p.l1 * p.m_c) * math.cos(q2)
    n3 = p.g * (0.5 * p.l2 * p.m_a + p.l3 * p.m_c - p.l6 * p.m_df) * math.sin(q3)
    return np.array([0.0, n2, n3])


def joint_torque_limits(p: PhantomParams = PAPER, current: str = "peak") -> np.ndarray:
    """The largest joint torques (N m): kt x current x cable ratio, with the motors' peak (stall) or continuous
    (nominal) current."""
    if current not in ("peak", "continuous"):
        raise ConfigError("must be 'peak' or 'continuous'", key="current", value=current)
    amps = p.current_peak if current == "peak" else p.current_continuous
    return p.kt * amps * np.asarray(p.ratios)


def max_tip_force(q, direction, p: PhantomParams = PAPER, current: str = "peak") -> float:
    """The largest tip force (N) along ``direction`` (the paper's frame, any length) at q: min over the joints of
    tau_max,i / |J_i . d|, since the joint torques are J^T F (gravity and friction left aside)."""
    d = np.asarray(direction, dtype=float)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.any(d):
        raise ConfigError("expected a finite, non-zero 3-vector", key="direction", value=d.tolist())
    d = d / np.linalg.norm(d)
    load = np.abs(jacobian(q, p).T @ d)
    limits = joint_torque_limits(p, current)
    with np.errstate(divide="ignore"):
        return float(np.min(np.where(load > 0, limits / load, np.inf)))


def isotropic_tip_force(q, p: PhantomParams = PAPER, current: str = "peak") -> float:
    """The largest force (N) the tip can exert in every direction at q: min over the joints of
    tau_max,i / |J_i| (J_i the i-th column of J), the radius of the largest ball in {F : |J^T F| <= tau_max}."""
    return float(np.min(joint_torque_limits(p, current) / np.linalg.norm(jacobian(q, p), axis=0)))


def encoder_resolution(p: PhantomParams = PAPER) -> np.ndarray:
    """One encoder count at each joint (rad): 2 pi / (counts x cable ratio)."""
    return 2 * math.pi / (p.encoder_counts * np.asarray(p.ratios))


@dataclass(frozen=True)
class Workspace:
    """The published workspace figures of the PHANToM Premium 1.5: radius (m), the sphere CHAI3D's device file
    declares; box (m), the vendor's nominal width x height x depth (381 x 267 x 191 mm)."""

    radius: float = 0.12
    box: tuple[float, float, float] = (0.381, 0.267, 0.191)


WORKSPACE = Workspace()


def base_rotation(q1: float) -> np.ndarray:
    """R(q1): the workspace frame of the arm's frame turned by q1 (rad) about the vertical axis z (M(q) does not
    depend on q1, and J(q) = R(q1) J(0, q2, q3) in the workspace frame)."""
    c, s = math.cos(q1), math.sin(q1)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
