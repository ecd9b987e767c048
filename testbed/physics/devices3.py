"""The three-axis devices as MuJoCo models: the scenes ``assets/mjcf/cartesian3.xml`` (a Cartesian 3-DOF handle)
and ``assets/mjcf/phantom_premium_1_5.xml`` (the PHANToM Premium 1.5 linkage) compiled through mjSpec with
parameters from frozen dataclasses, the map between the PHANToM model's joints and the paper's coordinates, a
three-axis device file of the user's read and checked (``user_device``: a site ``tip``, joints ``j1``..``j3``), and
any device model's joint-space inertia (``mass_matrix``).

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
from pathlib import Path

import mujoco
import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics.device import one_line as _one_line
from testbed.physics.device import read_mjcf, scene_path
from testbed.physics.phantom import PAPER, PhantomParams
from testbed.physics.plant import ImpedanceParams
from testbed.store.provenance import package_file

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
    if _has_joints(model, USER_JOINTS):  # a device file: its joints j1, j2, j3 as recorded
        return (JointSource("joint_positions", tuple(user_qpos(model)), np.eye(3)),)
    qpos = tuple(int(model.jnt_qposadr[model.joint(axis).id]) for axis in AXES)
    return (JointSource(tip_series, qpos, np.eye(3)),)

# ------------------------------------------------------------------------------------------- a user's device

#: the names a user's device file must have (docs/devices.md, "A device of your own"): the site whose position is
#: the tip, and its three joints (hinge or slide), the joint vector's order
USER_SITE = "tip"
USER_JOINTS = ("j1", "j2", "j3")


def user_qpos(model: mujoco.MjModel) -> list[int]:
    """The qpos addresses of a device file's joints ``USER_JOINTS``, in their order."""
    return [int(model.jnt_qposadr[model.joint(name).id]) for name in USER_JOINTS]


#: the names the loop adds to a device's scene (``device3.loop_spec``): a user's file must not use them
LOOP_NAMES = {"site": ("frame",),
              "actuator": tuple(f"{kind}_{a}" for kind in ("operator", "damper", "remote") for a in AXES)
              + ("remote_n",),
              "sensor": ("loop_tip", "loop_tip_velocity", *(f"loop_remote_{a}" for a in (*AXES, "n")))}


#: whether ``[device] model`` names an MJCF file of the user's (the configuration's rule)
is_device_file = schema.is_device_file


def device_file(model: str) -> Path:
    """The file of a user's device: ``model`` itself when absolute (the experiment loader resolves a relative path
    against the experiment file's folder), a bare name of a shipped scene (``assets/mjcf/``: the example
    ``arm3.xml``), else relative to the current folder; ConfigError naming ``device.model`` when there is none."""
    path = Path(model).expanduser()
    if not path.is_absolute():
        shipped = package_file("testbed.mjcf", "assets/mjcf", model) if path.name == model else None
        path = Path(shipped) if shipped is not None else path
    if not path.is_file():
        raise ConfigError("no such device file (a relative path is read from the experiment file's folder, a bare "
                          "name also from the shipped scenes)", key="device.model", value=model)
    return path.resolve()


@dataclass(frozen=True)
class UserDevice:
    """A user's three-axis device as checked: its file, the kind of each of ``USER_JOINTS`` ("hinge": rad, or
    "slide": m) and each one's range (None: unlimited), in the joints' order."""

    path: str
    kinds: tuple[str, str, str]
    ranges: tuple[tuple[float, float] | None, ...]

    def check_pose(self, pose) -> tuple[float, ...]:
        """``pose`` (the joints' start values: rad for a hinge, m for a slide) as 3 floats, or ConfigError naming
        ``device.pose``, the file and the joint outside its range."""
        q = np.asarray(pose, dtype=float)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ConfigError(f"expected the 3 start values of {', '.join(USER_JOINTS)} of {self.path}",
                              key="device.pose", value=list(pose))
        for name, kind, span, value in zip(USER_JOINTS, self.kinds, self.ranges, q, strict=True):
            if span is not None and not span[0] <= value <= span[1]:
                unit = "rad" if kind == "hinge" else "m"
                raise ConfigError(f"joint {name!r} of {self.path} starts at {value:g} {unit}, outside its range "
                                  f"[{span[0]:g}, {span[1]:g}] {unit}", key="device.pose", value=list(pose))
        return tuple(float(v) for v in q)


def user_device(model: str) -> UserDevice:
    """The user's device file of ``model`` read, compiled and checked (once per file and version): ConfigError in
    one line naming ``device.model``, the file and what is wrong (unreadable, not MJCF, does not compile, a missing
    name of ``USER_SITE`` / ``USER_JOINTS``, a joint that is not a hinge or a slide, other degrees of freedom, an
    equality constraint, a name the loop adds)."""
    path = device_file(model)
    stat = path.stat()
    return _user_device(str(path), stat.st_mtime_ns, stat.st_size)


def _user_error(path: str, reason: str) -> ConfigError:
    return ConfigError(f"{path}: {reason}", key="device.model")


@lru_cache(maxsize=64)
def _user_device(path: str, mtime_ns: int, size: int) -> UserDevice:
    del mtime_ns, size  # the cache key: a changed file is read again
    spec = _read_user_spec(path)
    try:
        model = spec.compile()
    except Exception as err:  # noqa: BLE001 - MuJoCo's own message, on one line
        raise _user_error(path, f"not a valid MJCF model: {_one_line(err)}") from None
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, USER_SITE) < 0:
        raise _user_error(path, f"no site named {USER_SITE!r} (a device file needs the site 'tip' at the tip and "
                          f"its three joints {', '.join(USER_JOINTS)}: docs/devices.md)")
    kinds, ranges = [], []
    for name in USER_JOINTS:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise _user_error(path, f"no joint named {name!r} (a device file needs the site 'tip' at the tip and "
                              f"its three joints {', '.join(USER_JOINTS)}: docs/devices.md)")
        kind = {mujoco.mjtJoint.mjJNT_HINGE: "hinge", mujoco.mjtJoint.mjJNT_SLIDE: "slide"}.get(
            mujoco.mjtJoint(int(model.jnt_type[jid])))
        if kind is None:
            raise _user_error(path, f"joint {name!r} is not a hinge or a slide joint")
        kinds.append(kind)
        ranges.append((float(model.jnt_range[jid][0]), float(model.jnt_range[jid][1]))
                      if model.jnt_limited[jid] else None)
    if model.nv != 3:
        raise _user_error(path, f"{model.nv} degrees of freedom: a device file's only joints are "
                          f"{', '.join(USER_JOINTS)}")
    if model.neq:
        raise _user_error(path, "has equality constraints: a device file is an open chain (its joints are its "
                          "coordinates)")
    for kind, names in LOOP_NAMES.items():
        for name in names:
            if mujoco.mj_name2id(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}"), name) >= 0:
                raise _user_error(path, f"the {kind} name {name!r} is one the loop adds: rename it")
    return UserDevice(path, (kinds[0], kinds[1], kinds[2]), tuple(ranges))


def _read_user_spec(path: str) -> mujoco.MjSpec:
    return read_mjcf(path, _user_error)


def user_spec(model: str) -> mujoco.MjSpec:
    """A user's device file (checked: ``user_device``) as an mjSpec, RK4, its weight compensated (``gravcomp`` on
    every body, as the PHANToM's in the loop)."""
    device = user_device(model)
    spec = _read_user_spec(device.path)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    return spec


# ------------------------------------------------------------------------------- joint-space inertia

#: the one-axis slider's joint (``assets/mjcf/haptic_slider.xml``) and the Cartesian device's
SLIDER_JOINTS = ("slide",)
CARTESIAN_JOINTS = AXES


def _named_model(name: str) -> mujoco.MjModel:
    """A device by name, with its default parameters: the slider (``ImpedanceParams()``'s mass), the Cartesian
    device (``CartesianParams()``), the PHANToM (``PAPER``), or a user's device file."""
    if name == "slider":
        spec = mujoco.MjSpec.from_file(str(scene_path()))
        spec.body("handle").mass = ImpedanceParams().m
        return spec.compile()
    if name == "cartesian3":
        return build_cartesian()
    if name == "phantom_premium_1_5":
        return build_phantom()
    if is_device_file(name):
        return user_spec(name).compile()
    raise ConfigError(f"not a device: one of {', '.join(schema.DEVICE_MODELS)} or a device file (.xml)",
                      key="model", value=name)


def _has_joints(model: mujoco.MjModel, names: tuple[str, ...]) -> bool:
    return all(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) >= 0 for n in names)


def _device_coordinates(model: mujoco.MjModel) -> tuple[list[int], list[int], np.ndarray]:
    """(qpos addresses, dof addresses, G) of a compiled device model's joints (qvel = G q' in the device's
    coordinates): the PHANToM's closed chain (``PhantomJoints``), else the Cartesian device's x, y, z, a user's
    j1, j2, j3, or the slider's slide joint (G = I)."""
    if _has_joints(model, PHANTOM_JOINTS):
        joints = PhantomJoints.of(model)
        return list(joints.qpos), list(joints.dofs), joints.G[list(joints.dofs)]
    for names in (CARTESIAN_JOINTS, USER_JOINTS, SLIDER_JOINTS):
        if _has_joints(model, names):
            ids = [model.joint(n).id for n in names]
            return ([int(model.jnt_qposadr[i]) for i in ids], [int(model.jnt_dofadr[i]) for i in ids],
                    np.eye(len(ids)))
    raise ConfigError("not a device model: it has none of the joints of the PHANToM, the Cartesian device (x, y, "
                      "z), a device file (j1, j2, j3) or the slider (slide)", key="model")


def mass_matrix(model: str | mujoco.MjModel, q) -> np.ndarray:
    """The joint-space inertia (n x n) of a device model at the joint vector q, from MuJoCo (``mj_fullM``): kg m^2
    between hinges, kg between slides (kg m between a hinge and a slide).

    model: a device's name (``slider``, ``cartesian3``, ``phantom_premium_1_5``: their default parameters), the
    path of a device file (``device_file``), or a compiled MjModel of one of them. q: the device's documented
    coordinates: the slider's x (m); the Cartesian device's x, y, z (m); the PHANToM's paper angles q1, q2, q3
    (rad: its closed chain's five hinges are set from them, and the inertia is G^T M_MuJoCo G); a device file's
    j1, j2, j3. ConfigError naming ``q`` when it has the wrong length or lies outside the joint limits."""
    compiled = _named_model(model) if isinstance(model, str) else model
    qpos, dofs, g = _device_coordinates(compiled)
    try:
        values = np.atleast_1d(np.asarray(q, dtype=float))
    except (TypeError, ValueError):
        values = np.full(0, np.nan)
    if values.shape != (g.shape[1],) or not np.all(np.isfinite(values)):
        raise ConfigError(f"expected {g.shape[1]} finite joint values", key="q",
                          value=q.tolist() if isinstance(q, np.ndarray) else q)
    positions = g @ values  # the joints' positions: G is constant, so it maps angles as it maps velocities
    for adr, value in zip(qpos, positions, strict=True):
        jid = int(np.flatnonzero(compiled.jnt_qposadr == adr)[0])
        lo, hi = compiled.jnt_range[jid]
        if compiled.jnt_limited[jid] and not lo - 1e-12 <= value <= hi + 1e-12:
            raise ConfigError(f"joint {compiled.joint(jid).name!r} at {value:g}, outside its range [{lo:g}, {hi:g}]",
                              key="q", value=values.tolist())
    data = mujoco.MjData(compiled)
    data.qpos[qpos] = positions
    mujoco.mj_forward(compiled, data)
    full = np.zeros((compiled.nv, compiled.nv))
    mujoco.mj_fullM(compiled, data, full)
    sub = full[np.ix_(dofs, dofs)]
    return g.T @ sub @ g
