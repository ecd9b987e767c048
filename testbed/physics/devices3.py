"""The three-axis devices as MuJoCo models: the scenes ``assets/mjcf/cartesian3.xml`` (a Cartesian 3-DOF handle)
and ``assets/mjcf/phantom_premium_1_5.xml`` (the PHANToM Premium 1.5 linkage) compiled through mjSpec with
parameters from frozen dataclasses, and the map between the PHANToM model's joints and the paper's coordinates.

World frame of both scenes (CHAI3D's): x toward the operator, y to the operator's right, z up, origin at the
workspace centre (for the PHANToM: its tip at q = 0). Units: SI (m, kg, s, N, N m, A, rad).

The PHANToM as MuJoCo bodies (``phantom_bodies``): the paper's M(q) cannot be reproduced by a tree of three
hinges, because the parallelogram's links a (turning with q3, carried by link l1) and c (turning with q2, carried by
joint 3's crank) each move with both angles. So the scene is the real closed chain: five hinges
(q1, q2, q3 and the relative angles of a and c), closed by two equality constraints, and ``PhantomJoints.G``
maps the paper's velocities to MuJoCo's, qvel = G q' (constant: the closure is linear in the angles). MuJoCo's
inertia in the paper's coordinates is then G^T M_mujoco G, its bias G^T qfrc_bias, its Jacobian J_mujoco G.

Two of the paper's bodies are not rigid bodies as printed: body be's inertia about its joint axis (11.09e-4 kg m^2)
exceeds the sum of the other two (10.651e-4), and so does df's (7.11e-4 > 6.875e-4), which no mass distribution
allows (the triangle inequality MuJoCo's compiler checks). Such a surplus enters M(q) only as a constant on the
diagonal of the joint the body turns with, so it goes into that joint's armature (``PhantomBodies.armature``):
M(q) is reproduced exactly, every realized body is a physical one.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics.device import scene_path
from testbed.physics.phantom import PAPER, PhantomParams
from testbed.physics.plant import ImpedanceParams

CARTESIAN_SCENE = "cartesian3.xml"
PHANTOM_SCENE = "phantom_premium_1_5.xml"
AXES = ("x", "y", "z")
#: the PHANToM scene's joints: the paper's three, then the parallelogram's relative angles
#: (a_rel = q3 - q2: link a against link l1; c_rel = q2 - q3: link c against joint 3's crank)
PHANTOM_JOINTS = ("q1", "q2", "q3", "a_rel", "c_rel")
#: the paper's velocities in MuJoCo's joints, row by row in the order of ``PHANTOM_JOINTS``
_PAPER_TO_JOINTS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 1.0],
                             [0.0, 1.0, -1.0]])


def _triple(name: str, value, *, lo: float | None = 0.0, lo_open: bool = False, unit: str = "") -> tuple:
    """A number or three numbers (one per axis) as a 3-tuple of checked floats (ConfigError naming the key)."""
    values = (value,) * 3 if not isinstance(value, (tuple, list)) else tuple(value)
    if len(values) != 3:
        raise ConfigError("must be one number or 3 (x, y, z)", key=name, value=value)
    return tuple(schema.number(f"{name}[{i}]", v, lo=lo, lo_open=lo_open, unit=unit) for i, v in enumerate(values))


@dataclass(frozen=True)
class CartesianParams:
    """The Cartesian device: m x'' = F_operator + F_motor - b x' (per axis, friction aside).

    mass: the handle's mass (kg), > 0, the same on every axis (the carriages are massless). damping: viscous
    damping per axis (N s/m), >= 0. frictionloss: dry friction per axis (N), >= 0 (MuJoCo's joint frictionloss).
    force_limit: the motors' force range per axis (N), > 0. timestep: physics step (s), > 0 (RK4).
    A number for a per-axis field means the same value on the three axes.
    """

    mass: float = 1.0
    damping: tuple[float, float, float] = (100.0, 100.0, 100.0)
    frictionloss: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_limit: tuple[float, float, float] = (8.5, 8.5, 8.5)
    timestep: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", schema.number("cartesian.mass", self.mass, lo=0.0, lo_open=True,
                                                       unit="kg"))
        object.__setattr__(self, "damping", _triple("cartesian.damping", self.damping, unit="N s/m"))
        object.__setattr__(self, "frictionloss", _triple("cartesian.frictionloss", self.frictionloss, unit="N"))
        object.__setattr__(self, "force_limit", _triple("cartesian.force_limit", self.force_limit, lo_open=True,
                                                        unit="N"))
        object.__setattr__(self, "timestep", schema.number("cartesian.timestep", self.timestep, lo=0.0,
                                                           lo_open=True, unit="s"))


def cartesian_from_plant(params: ImpedanceParams, **kwargs) -> CartesianParams:
    """The Cartesian device with a one-axis plant's mass m (kg) and damping b (N s/m) on every axis; ``kwargs``
    are the other ``CartesianParams`` fields."""
    return CartesianParams(mass=params.m, damping=(params.b,) * 3, **kwargs)


def cartesian_spec(params: CartesianParams = CartesianParams()) -> mujoco.MjSpec:
    """The Cartesian scene as an mjSpec with ``params`` written over its placeholders."""
    spec = mujoco.MjSpec.from_file(str(scene_path(CARTESIAN_SCENE)))
    spec.option.timestep = params.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.body("handle").mass = params.mass
    for i, axis in enumerate(AXES):
        joint = spec.joint(axis)
        joint.damping = [params.damping[i], 0.0, 0.0]
        joint.frictionloss = params.frictionloss[i]
        motor = spec.actuator(f"motor_{axis}")
        motor.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.forcerange = [-params.force_limit[i], params.force_limit[i]]
    return spec


@lru_cache(maxsize=16)
def _cartesian(params: CartesianParams) -> mujoco.MjModel:
    return cartesian_spec(params).compile()


def build_cartesian(params: CartesianParams = CartesianParams()) -> mujoco.MjModel:
    """The compiled Cartesian device (a fresh copy: callers may edit its fields)."""
    return copy.copy(_cartesian(params))


@dataclass(frozen=True)
class RigidBody:
    """One MuJoCo body of the PHANToM: mass (kg), centre of mass (m) and principal inertia about it (kg m^2), both
    in the body's frame (axes along the world's at q = 0: x toward the operator, y right, z up)."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]


@dataclass(frozen=True)
class PhantomBodies:
    """The paper's bodies as MuJoCo bodies: ``bodies`` by scene name (base, be, a, df, c) and the armature
    (kg m^2) of joints q2 and q3, the part of be + c (q2) and of a + df (q3) inertia about the joint axis that no
    rigid body carries (module docstring)."""

    bodies: dict[str, RigidBody]
    armature: tuple[float, float]


def _about_com(inertia_at_joint: np.ndarray, mass: float, com: np.ndarray) -> np.ndarray:
    """The diagonal of a body's inertia about its centre of mass (kg m^2) from that about a point (parallel axes;
    the centre of mass lies on a body axis, so the tensor stays diagonal)."""
    return inertia_at_joint - mass * (com @ com - com * com)


def _cap(inertia: np.ndarray, axis: int) -> tuple[np.ndarray, float]:
    """Cap the inertia about the joint axis (index ``axis``) just below the sum of the other two (a margin of 1e-12
    of it, for the compiler's check in floating point) and return the capped inertia and the surplus (kg m^2)."""
    surplus = max(0.0, float(inertia[axis] - (inertia.sum() - inertia[axis]) * (1.0 - 1e-12)))
    capped = inertia.copy()
    capped[axis] -= surplus
    return capped, surplus


def _check_rigid(name: str, inertia: np.ndarray) -> np.ndarray:
    """``inertia`` (principal, kg m^2), or ConfigError naming the body when it is not a rigid body's."""
    a, b, c = inertia
    if min(a, b, c) <= 0 or a > b + c or b > a + c or c > a + b:
        raise ConfigError(f"body {name}: principal inertias {tuple(float(v) for v in inertia)} kg m^2 about its "
                          "centre of mass are not those of a rigid body", key=f"phantom.I_{name}")
    return inertia


def phantom_bodies(p: PhantomParams = PAPER) -> PhantomBodies:
    """Realize the paper's parameters as MuJoCo bodies (frames at q = 0: x toward the operator along link l1, y
    right, z up; the hinges turn about -y so that positive angles lift link l1 and swing link l2 forward)."""
    axis = 1  # every body's y axis is the paper's x axis: the joint axes 2, 3 and the parallelogram's
    # the paper's (xx, yy, zz) in each body's frame (x, y, z)
    ia, ic, ibe, idf = (np.asarray(v) for v in (p.I_a, p.I_c, p.I_be, p.I_df))
    com_be, com_df = np.array([p.l5, 0.0, 0.0]), np.array([0.0, 0.0, p.l6])
    com_a, com_c = np.array([0.0, 0.0, -p.l2 / 2]), np.array([p.l1 / 2, 0.0, 0.0])
    be, s_be = _cap(np.array([ibe[2], ibe[0], ibe[1]]), axis)  # about the shoulder: along l1, axis, normal
    df, s_df = _cap(np.array([idf[2], idf[0], idf[1]]), axis)  # about the shoulder: normal, axis, along the crank
    a, s_a = _cap(np.array([ia[2], ia[0], ia[1]]), axis)  # about its centre: normal, axis, along l2
    c, s_c = _cap(np.array([ic[2], ic[0], ic[1]]), axis)  # about its centre: along l1, axis, normal
    be = _check_rigid("be", _about_com(be, p.m_be, com_be))
    df = _check_rigid("df", _about_com(df, p.m_df, com_df))
    a, c = _check_rigid("a", a), _check_rigid("c", c)
    com_base, inertia_base = np.zeros(3), np.full(3, p.I_base_yy)
    parts = {"base": (p.m_base, com_base, inertia_base), "be": (p.m_be, com_be, be), "a": (p.m_a, com_a, a),
             "df": (p.m_df, com_df, df), "c": (p.m_c, com_c, c)}
    return PhantomBodies({name: RigidBody(mass, _floats(com), _floats(inertia))
                          for name, (mass, com, inertia) in parts.items()}, (float(s_be + s_c), float(s_a + s_df)))


def _floats(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def phantom_spec(p: PhantomParams = PAPER) -> mujoco.MjSpec:
    """The PHANToM scene as an mjSpec with the parameters ``p`` written over its own (the paper's)."""
    spec = mujoco.MjSpec.from_file(str(scene_path(PHANTOM_SCENE)))
    realized = phantom_bodies(p)
    spec.option.gravity = [0.0, 0.0, -p.g]
    spec.body("base").pos = [-p.l1, 0.0, p.l2]
    spec.body("a").pos = [p.l1, 0.0, 0.0]
    spec.body("c").pos = [0.0, 0.0, -p.l3]
    spec.site("tip").pos = [0.0, 0.0, -p.l2]
    for name, body in realized.bodies.items():
        b = spec.body(name)
        b.mass, b.ipos, b.inertia, b.iquat = body.mass, list(body.com), list(body.inertia), [1.0, 0.0, 0.0, 0.0]
    spec.joint("q2").armature = realized.armature[0]
    spec.joint("q3").armature = realized.armature[1]
    for i, name in enumerate(PHANTOM_JOINTS[:3]):
        spec.joint(name).range = [p.q_min[i], p.q_max[i]]
        motor = spec.actuator(f"motor{i + 1}")
        motor.gear[0] = p.ratios[i]
        motor.gainprm[0] = p.kt
        motor.ctrlrange = [-p.current_peak, p.current_peak]
        motor.forcerange = [-p.kt * p.current_peak, p.kt * p.current_peak]
    spec.joint("a_rel").range = [p.rel_min, p.rel_max]
    return spec


@lru_cache(maxsize=16)
def _phantom(p: PhantomParams) -> mujoco.MjModel:
    return phantom_spec(p).compile()


def build_phantom(p: PhantomParams = PAPER) -> mujoco.MjModel:
    """The compiled PHANToM (a fresh copy: callers may edit its fields)."""
    return copy.copy(_phantom(p))


@dataclass(frozen=True)
class PhantomJoints:
    """Where the paper's coordinates sit in a compiled PHANToM model: qpos addresses and dof addresses of
    ``PHANTOM_JOINTS``, and G (nv x 3), MuJoCo's joint velocities from the paper's, qvel = G q'."""

    qpos: tuple[int, ...]
    dofs: tuple[int, ...]
    G: np.ndarray

    @classmethod
    def of(cls, model: mujoco.MjModel) -> PhantomJoints:
        """The joints of ``model`` (a compiled PHANToM scene)."""
        ids = [model.joint(name).id for name in PHANTOM_JOINTS]
        dofs = tuple(int(model.jnt_dofadr[i]) for i in ids)
        g = np.zeros((model.nv, 3))
        g[list(dofs)] = _PAPER_TO_JOINTS
        return cls(tuple(int(model.jnt_qposadr[i]) for i in ids), dofs, g)

    def set_pose(self, data: mujoco.MjData, q, qd=(0.0, 0.0, 0.0)) -> None:
        """Write the paper's angles q (rad) and velocities q' (rad/s) into ``data`` (the closed chain's
        relative angles with them)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        data.qpos[list(self.qpos)] = _PAPER_TO_JOINTS @ q
        data.qvel[:] = self.G @ qd

    def pose(self, data: mujoco.MjData) -> np.ndarray:
        """The paper's angles (rad) in ``data``."""
        return np.asarray(data.qpos[list(self.qpos[:3])], dtype=float)


# ------------------------------------------------------------------------------------------------ the 3D view

#: the MuJoCo geom types the 3D view draws, by their ``mjtGeom`` value (a mesh or height field is left out)
SHAPE_KINDS = {int(mujoco.mjtGeom.mjGEOM_PLANE): "plane", int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
               int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule", int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
               int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder", int(mujoco.mjtGeom.mjGEOM_BOX): "box"}
#: an infinite MuJoCo plane (size 0) is drawn this large, half side (m)
PLANE_DRAWN = 0.05


@dataclass(frozen=True)
class Shape:
    """One geom as the 3D view draws it: the body it moves with (``"world"``: fixed), its name, its kind (a value
    of ``SHAPE_KINDS``), MuJoCo's ``size`` (m: sphere (r), capsule and cylinder (r, half length), box and ellipsoid
    (half sizes), plane (half sizes, grid)), its colour (r, g, b, a in [0, 1]) and its pose in its body's frame
    (centre, m; quaternion w, x, y, z: a capsule's or cylinder's axis is the frame's z)."""

    body: str
    name: str
    kind: str
    size: tuple[float, ...]
    rgba: tuple[float, ...]
    pos: tuple[float, ...]
    quat: tuple[float, ...]

    def half_sizes(self) -> tuple[float, float, float]:
        """The half sizes (m) of the box or ellipsoid that draws it (a plane: a box 0.5 mm thick)."""
        s = self.size
        if self.kind == "sphere":
            return s[0], s[0], s[0]
        if self.kind == "plane":
            return s[0] or PLANE_DRAWN, s[1] or PLANE_DRAWN, 0.0005
        return s[0], s[1], s[2]

    def axis_start(self) -> np.ndarray:
        """A capsule's or cylinder's end at -z (m, body frame): its centre less its half length along its axis."""
        return np.asarray(self.pos) - rotate(self.quat, np.array([0.0, 0.0, self.size[1]]))


def rotate(quat, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion ``quat`` (w, x, y, z)."""
    w, u = float(quat[0]), np.asarray(quat[1:], dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def scene_shapes(model: mujoco.MjModel) -> tuple[Shape, ...]:
    """Every drawable geom of a compiled scene (``SHAPE_KINDS``) with its type, size, colour and pose in its body
    (the geom's name, else ``geom<i>``), read from the model itself: what MuJoCo simulates is what is drawn."""
    out = []
    for g in range(model.ngeom):
        kind = SHAPE_KINDS.get(int(model.geom_type[g]))
        if kind is None:
            continue
        body = int(model.geom_bodyid[g])
        out.append(Shape("world" if body == 0 else model.body(body).name, model.geom(g).name or f"geom{g}", kind,
                         tuple(float(v) for v in model.geom_size[g]), tuple(float(v) for v in model.geom_rgba[g]),
                         tuple(float(v) for v in model.geom_pos[g]), tuple(float(v) for v in model.geom_quat[g])))
    return tuple(out)


def environment_shapes(kind: str, start: np.ndarray, normal=(1.0, 0.0, 0.0), x_wall: float = 0.0
                       ) -> tuple[Shape, ...]:
    """The three-axis loop's environment, which is no geom (a force law): the spring's anchor, a sphere of 3 mm at
    the start point ``start`` (m, workspace frame), or the plane n . (x - start) = x_wall (m) of unit normal n, a
    square of half side ``PLANE_DRAWN`` through start + x_wall n."""
    if kind == "spring":
        return (Shape("world", "spring_anchor", "sphere", (0.003, 0.0, 0.0), (0.85, 0.65, 0.15, 1.0),
                      tuple(float(v) for v in start), (1.0, 0.0, 0.0, 0.0)),)
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, n)  # the plane's z (its normal) along n
    centre = np.asarray(start, dtype=float) + x_wall * n
    return (Shape("world", "wall", "plane", (PLANE_DRAWN, PLANE_DRAWN, 0.0), (0.75, 0.3, 0.25, 0.6),
                  tuple(float(v) for v in centre), tuple(float(v) for v in quat)),)


@dataclass(frozen=True)
class JointSource:
    """Which trace series sets which joints: qpos[qpos] = matrix @ row of ``series`` (a (K, 3) series)."""

    series: str
    qpos: tuple[int, ...]
    matrix: np.ndarray


@dataclass(frozen=True)
class BodyView:
    """A compiled three-axis scene as the 3D view moves it: ``shapes`` (its geoms and the environment's),
    ``bodies`` (every body but the world, by name: each drawn at its pose per frame), and the joints' ``sources``
    in the trace. ``poses`` is MuJoCo's forward kinematics of the recorded joints, frame by frame."""

    model: mujoco.MjModel
    shapes: tuple[Shape, ...]
    bodies: tuple[str, ...]
    sources: tuple[JointSource, ...]

    def poses(self, rows) -> tuple[np.ndarray, np.ndarray]:
        """The bodies' positions (F x B x 3, m) and orientations (F x B x 4, quaternions w, x, y, z) in the world
        at the F frames ``rows`` (a mapping of the sources' series, F rows each): MuJoCo's xpos and xquat."""
        model = self.model
        data = mujoco.MjData(model)
        ids = [model.body(name).id for name in self.bodies]
        qpos = np.tile(model.qpos0, (len(rows[self.sources[0].series]), 1)) if self.sources else np.zeros((0, 0))
        for source in self.sources:
            qpos[:, list(source.qpos)] = np.asarray(rows[source.series], dtype=float) @ source.matrix.T
        xpos, xquat = np.zeros((len(qpos), len(ids), 3)), np.zeros((len(qpos), len(ids), 4))
        for f, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            xpos[f], xquat[f] = data.xpos[ids], data.xquat[ids]
        return xpos, xquat


def body_view(model: mujoco.MjModel, sources: tuple[JointSource, ...], environment: tuple[Shape, ...] = ()
              ) -> BodyView:
    """The ``BodyView`` of ``model`` with its joints set from ``sources`` and the ``environment``'s shapes."""
    return BodyView(model, scene_shapes(model) + environment,
                    tuple(model.body(b).name for b in range(1, model.nbody)), sources)


def device_sources(model: mujoco.MjModel, tip_series: str, angle_series: str = "joint_angles"
                   ) -> tuple[JointSource, ...]:
    """The joints of a three-axis device in ``model`` from a run's trace: the PHANToM's five from its three angles
    (``angle_series``, rad; the parallelogram's closed), the Cartesian handle's slides from the tip's displacement
    (``tip_series``, m: the handle starts at the origin)."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "q1") >= 0:
        return (JointSource(angle_series, PhantomJoints.of(model).qpos, _PAPER_TO_JOINTS),)
    qpos = tuple(int(model.jnt_qposadr[model.joint(axis).id]) for axis in AXES)
    return (JointSource(tip_series, qpos, np.eye(3)),)
