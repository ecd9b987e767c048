"""The three-axis device loop: the Cartesian 3-DOF handle or the PHANToM Premium 1.5 (``devices3``) against a
remote environment behind MuJoCo's native delay buffers, one delayed actuator per axis, stepped at the control
rate and sampled into arrays.

Frame: the device's workspace frame (CHAI3D's): origin at the workspace centre (the PHANToM's tip at q = 0), x
toward the operator, y to the operator's right, z up; SI units. Positions in the loop are displacements from the
start point x0 (the tip at the run's first instant: the origin for the Cartesian device, the tip at the pose q0
for the PHANToM), so the paper's spring rests where the run starts.

Equation of motion simulated, per axis i (Cartesian: M = m I; PHANToM: M(q), the tip force reaching the joints as
J(q)^T F through MuJoCo's site transmission, evaluated at the true pose in every RK4 stage):

    m x_i'' = d_i F_h(t) - b x_i' - F_e,i(t - tau(t))

d: the operator's direction (``device.direction``, a unit vector); F_h(t): the ``[input]`` force; the remote side:

- ``spring``: F_e = k (x - x0), the paper's spring per axis, three delayed channels (one actuator per axis);
- ``wall``: a plane of normal n (``environment.normal``) at n . (x - x0) = x_wall, pushing along -n,
  F_e = max(0, k p + c n . v) n while p = n . (x - x0) - x_wall > 0: one delayed channel along n (its force
  clamped to [0, inf) after the delayed read, as the slider's wall: a plane pushes, never pulls).

The remote force is written into its actuators' buffers every physics step from the true (undelayed) tip and read
by MuJoCo at time - delay inside every RK4 stage (cubic); the physics step is the slider's rule
(``device.plan_physics``: the shortest delay spans three physics steps). Under packets (``delay.kind = "network"``,
``"trace"``) the remote side samples its force once a period and the sample the receiver holds is written as the
channels' command at every physics step (``device.held_samples``; read now, no buffer), as the slider's.

The PHANToM's gravity is compensated exactly (MuJoCo's ``gravcomp`` on every body: its weight cancelled as a
passive force, what a device's controller does with N(q)), and its damping b is a tip damper F = -b v (three
affine actuators, continuous in every stage): the linkage itself has none.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics import devices3, phantom
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics.dde import characteristic_roots
from testbed.physics.device import (
    INTERPOLATIONS,
    DeviceConfig,
    DeviceRun,
    Environment,
    PhysicsPlan,
    _check_bound,
    _packet_ages,
    control_times,
    drive,
    held_samples,
    plan_physics,
    sampling_steps,
)
from testbed.physics.inputs import OperatorInput
from testbed.physics.plant import ImpedanceParams
from testbed.physics.profiles import DelayProfile

#: the ``[device] model`` choices: the one-axis slider (``testbed.physics.device``) and the three-axis devices
MODELS = schema.DEVICE_MODELS
AXES = devices3.AXES
#: the PHANToM's extra series: its joint angles (rad) and the joint torques J(q)^T F of the remote force (N m)
PHANTOM_SERIES = ("joint_angles", "joint_torque_remote")


def unit_direction(direction: Sequence[float], key: str = "device.direction") -> np.ndarray:
    """``direction`` as a unit 3-vector (ConfigError naming ``key`` when it is not 3 finite numbers, or zero)."""
    d = np.asarray(direction, dtype=float)
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise ConfigError(f"expected 3 numbers (x, y, z), got {len(d) if d.ndim == 1 else d.shape}", key=key,
                          value=list(direction))
    norm = float(np.linalg.norm(d))
    if norm == 0.0:
        raise ConfigError("a direction must not be zero", key=key, value=list(direction))
    return d / norm


@dataclass(frozen=True)
class Setup3:
    """What a three-axis run needs beside the one-axis experiment: the model (``MODELS[1:]``, or a device file of
    the user's: ``devices3.is_device_file``, its file resolved by the loader and compiled and checked by the
    planning step, ``check_device_file``: loading compiles nothing), the operator's direction (unit 3-vector), the
    start pose q0 (the PHANToM's angles, rad; a device file's j1, j2, j3), and the plane's unit normal (``wall``
    only)."""

    model: str
    direction: tuple[float, ...] = (1.0, 0.0, 0.0)
    pose: tuple[float, ...] = (0.0, 0.0, 0.0)
    normal: tuple[float, ...] = (1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        user = devices3.is_device_file(self.model)
        if self.model not in MODELS[1:] and not user:
            raise ConfigError(f"not a three-axis model {MODELS[1:]} nor a device file (.xml)", key="device.model",
                              value=self.model)
        object.__setattr__(self, "direction", tuple(float(v) for v in unit_direction(self.direction)))
        object.__setattr__(self, "normal", tuple(float(v) for v in unit_direction(self.normal,
                                                                                   "environment.normal")))
        pose = np.asarray(self.pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ConfigError("expected the 3 joint angles (q1, q2, q3) in rad", key="device.pose",
                              value=list(self.pose))
        if self.model == "phantom_premium_1_5" and not phantom.within_limits(pose):
            raise ConfigError("outside the PHANToM's joint limits (docs/devices.md)", key="device.pose",
                              value=list(self.pose))
        object.__setattr__(self, "pose", tuple(float(v) for v in pose))

    @property
    def user(self) -> bool:
        """The device is a user's file (``devices3.user_device``), run as a linkage like the PHANToM."""
        return devices3.is_device_file(self.model)


def setup_of(device: DeviceConfig, environment: Environment) -> Setup3 | None:
    """The three-axis setup of an experiment's ``[device]`` and ``[environment]`` (None for the slider)."""
    model = getattr(device, "model", "slider")
    if model == "slider":
        return None
    normal = getattr(environment, "normal", None)
    return Setup3(model, tuple(device.direction), tuple(device.pose),
                  tuple(normal) if normal is not None else (1.0, 0.0, 0.0))


def check_device_file(setup: Setup3) -> None:
    """A user's device file read, compiled and checked, and the start pose within its joints' ranges (once per
    file and version, ``devices3.user_device``); ConfigError naming ``device.model`` or ``device.pose`` and the
    file. Nothing for a shipped device."""
    if setup.user:
        devices3.user_device(setup.model).check_pose(setup.pose)


def check3(setup: Setup3, environment: Environment, device: DeviceConfig, profile: DelayProfile) -> None:
    """What the three-axis loop does not run, refused in one line naming the key."""
    if environment.kind not in ("spring", "wall"):
        raise ConfigError("the three-axis loop runs the paper's spring or a plane wall", key="environment.kind",
                          value=environment.kind)
    if device.servo(environment) is not None:  # the sampled device: the servo on three axes (``servo3``)
        check_servo(setup, environment, device, profile)
    if getattr(profile, "decided_by_run", False):
        raise ConfigError("a deadband decides its packets as the loop runs: not on a three-axis device yet",
                          key="delay.deadband")
    if getattr(profile, "network", False) and device.servo(environment) is not None:
        raise ConfigError("packets are not carried by the sampled three-axis devices yet", key="delay.kind")


def check_servo(setup: Setup3, environment: Environment, device: DeviceConfig, profile: DelayProfile) -> None:
    """What the sampled three-axis device runs (``servo3``), else ConfigError naming the key: the paper's spring, no
    packets, the servo keys each device takes. The PHANToM: ``compute_delay`` (``encoder``, ``velocity``,
    ``force_limit``, ``coulomb`` are the slider's: it reads ``joint_encoders`` and its motors limit their
    current); the Cartesian device, whose joints are the workspace axes: the slider's ``encoder``, ``velocity``,
    ``force_limit`` and ``compute_delay`` per axis (``coulomb``: not yet)."""
    if setup.user:
        raise ConfigError("a device file runs the continuous loop: the sampled devices are the PHANToM and the "
                          "Cartesian device (yet)", key="device.sampled")
    if environment.kind != "spring":
        raise ConfigError("the sampled three-axis devices render the paper's spring per axis only (yet)",
                          key="environment.kind", value=environment.kind)
    if getattr(profile, "network", False):
        raise ConfigError("packets are not carried by the three-axis loop yet", key="delay.kind")
    default = DeviceConfig()
    keys = ("encoder", "velocity", "force_limit", "coulomb") if setup.model == "phantom_premium_1_5" else ("coulomb",)
    for key in keys:
        if getattr(device, key) != getattr(default, key):
            if key == "coulomb":
                raise ConfigError("Coulomb friction is not on a sampled three-axis device yet", key="device.coulomb")
            raise ConfigError("a slider's servo key: the PHANToM reads its joints (device.joint_encoders) and its "
                              "motors limit their current (5.5 A)", key=f"device.{key}")


def check_experiment(device: DeviceConfig, environment: Environment, profile: DelayProfile, remote: Any,
                     controller: Any, surrogate: Any, stability: Any, forward: DelayProfile | None = None,
                     hand: Any = None) -> None:
    """An experiment on a three-axis device, checked at load: ``check3`` and the parts of an experiment the
    three-axis loops do not run yet (a [controller], a [surrogate], [stability], the hand's impedance;
    ``[remote] kind = 'mujoco'`` only with the three-axis scene ``remote3.xml``), each refused in one line naming
    the key."""
    setup = setup_of(device, environment)
    assert setup is not None
    check3(setup, environment, device, profile)
    if remote.kind == "mujoco" and setup.user:
        raise ConfigError("a device file runs the three-axis loop against the spring or a plane, not the bilateral "
                          "loop yet", key="remote.kind", value=remote.kind)
    if remote.kind == "mujoco" and Path(remote.scene).name != "remote3.xml":
        raise ConfigError("a three-axis device's remote side is the scene remote3.xml (a slave tip on three slides "
                          "among a plane, a sphere and a box)", key="remote.scene", value=remote.scene)
    if remote.kind == "mujoco" and remote.architecture not in ("position-force", "position-position"):
        raise ConfigError("the three-axis bilateral loop runs position-force and position-position only (the "
                          "four-channel and wave laws are one-axis)", key="remote.architecture",
                          value=remote.architecture)
    # the PHANToM's continuous loop against the spring takes the pose-scheduled TP surrogate (docs/tp-pose.md)
    pose_surrogate = (device.model == "phantom_premium_1_5" and environment.kind == "spring"
                      and device.servo(environment) is None and remote.kind != "mujoco")
    for present, key in ((controller is not None, "controller"),
                         (surrogate is not None and not pose_surrogate, "surrogate"),
                         (stability is not None, "stability"),
                         (hand is not None and getattr(hand, "impedance", False), "operator.kind")):
        if present:
            raise ConfigError(f"not on a three-axis device yet (device.model = {device.model!r}): the three-axis "
                              "loops run the device against its remote side only", key=key)


def _add_site_actuator(spec: mujoco.MjSpec, name: str, gear: Sequence[float] | np.ndarray) -> Any:
    """A force at the tip along ``gear`` (world frame: the ``frame`` site at the origin is its reference), N."""
    act = spec.add_actuator(name=name, target="tip", trntype=mujoco.mjtTrn.mjTRN_SITE, refsite="frame")
    act.gear = [*gear, 0.0, 0.0, 0.0]
    return act


def _add_sensor(spec: mujoco.MjSpec, name: str, kind, objtype, objname: str) -> None:
    spec.add_sensor(name=name, type=kind, objtype=objtype, objname=objname)


def loop_spec(params: ImpedanceParams, environment: Environment, plan: PhysicsPlan, setup: Setup3,
              interp: str = "cubic") -> mujoco.MjSpec:
    """The device's scene (``devices3``) with the loop's actuators and sensors: the operator's force per axis
    (``operator_x/y/z``), the remote channels (``remote_x/y/z`` for the spring, ``remote_n`` for the plane; each a
    delayed tip force, gear -e_i or -n), the PHANToM's tip damper (``damper_x/y/z``) and gravity compensation, and
    the sensors read at the control instants (``SENSORS3``)."""
    if setup.model == "cartesian3":
        spec = devices3.cartesian_spec(devices3.cartesian_from_plant(params, timestep=plan.dt))
        spec.worldbody.add_site(name="frame", pos=[0.0, 0.0, 0.0])
    else:  # a linkage: the PHANToM, or a device file (its own bodies, weight compensated: ``devices3.user_spec``)
        spec = devices3.user_spec(setup.model) if setup.user else devices3.phantom_spec()
        spec.option.timestep = plan.dt
        spec.worldbody.add_site(name="frame", pos=[0.0, 0.0, 0.0])
        for name in (() if setup.user else ("base", "be", "a", "df", "c")):
            spec.body(name).gravcomp = 1.0
        eye = np.eye(3)
        for i, axis in enumerate(AXES):
            _add_site_actuator(spec, f"operator_{axis}", eye[i])
            damper = _add_site_actuator(spec, f"damper_{axis}", eye[i])
            damper.gainprm[0] = 0.0
            damper.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            damper.biasprm[:3] = [0.0, 0.0, -params.b]
    gears = [-np.eye(3)[i] for i in range(3)] if environment.kind == "spring" else [-np.asarray(setup.normal)]
    names = [f"remote_{a}" for a in AXES] if environment.kind == "spring" else ["remote_n"]
    for name, gear in zip(names, gears, strict=True):
        act = _add_site_actuator(spec, name, gear)
        act.nsample, act.delay = max(plan.nsample, 1), plan.capacity
        act.interp = INTERPOLATIONS.index(interp)
        if environment.kind == "wall":
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [0.0, np.inf]
    site, act_obj = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_ACTUATOR
    _add_sensor(spec, "loop_tip", mujoco.mjtSensor.mjSENS_FRAMEPOS, site, "tip")
    _add_sensor(spec, "loop_tip_velocity", mujoco.mjtSensor.mjSENS_FRAMELINVEL, site, "tip")
    for name in names:
        _add_sensor(spec, f"loop_{name}", mujoco.mjtSensor.mjSENS_ACTUATORFRC, act_obj, name)
    return spec


def build_loop_model(params: ImpedanceParams, environment: Environment, plan: PhysicsPlan, setup: Setup3,
                     interp: str = "cubic", tau0: float = 0.0) -> mujoco.MjModel:
    """Compile ``loop_spec`` with every remote channel's delay at ``tau0`` (s)."""
    model = loop_spec(params, environment, plan, setup, interp).compile()
    for i in remote_ids(model):
        model.actuator_delay[i] = tau0
    return model


def remote_ids(model: mujoco.MjModel) -> list[int]:
    """The remote channels' actuator ids (three for the spring, one for the plane)."""
    return [model.actuator(name).id for name in (*(f"remote_{a}" for a in AXES), "remote_n")
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name) >= 0]


def plan3(profile: DelayProfile, environment: Environment, device: DeviceConfig) -> PhysicsPlan:
    """The physics step and buffers of a three-axis run: the slider's rule (``device.plan_physics``), always
    through the buffer (a delay of 0 is read from the current command: the tip's force held over a step)."""
    plan = plan_physics(profile, Environment(kind="wall"), device)
    return plan


@dataclass(frozen=True)
class LinearizedLoop:
    """The PHANToM's delayed loop linearized at a rest pose q0 (gravity compensated, so q0 is an equilibrium;
    the velocity terms C(q, q') q' are second order and drop out): z = [dq', dq] (rad/s, rad),
    z' = A0 z + A1 z(t - tau) + B F_h, the tip displacement J0 dq (m, workspace frame).

    M0 = M(q0) (kg m^2), J0 = PAPER_TO_WORLD J(q0) (m/rad), b the tip damper (N s/m), k the spring (N/m):
    M0 dq'' = J0^T (F_h - b J0 dq' - k J0 dq(t - tau))."""

    M0: np.ndarray
    J0: np.ndarray
    A0: np.ndarray
    A1: np.ndarray
    B: np.ndarray

    def roots(self, tau: float, count: int = 6) -> np.ndarray:
        """The rightmost roots (1/s) of det(s I - A0 - A1 e^{-s tau}) (``dde.characteristic_roots``)."""
        return characteristic_roots(self.A0, self.A1, tau, count)


def linearized_phantom(q0: Sequence[float], b: float, k: float, p: phantom.PhantomParams = phantom.PAPER
                       ) -> LinearizedLoop:
    """The ``LinearizedLoop`` of the PHANToM at pose q0 (rad) with tip damping b (N s/m) and spring k (N/m)."""
    m0 = phantom.mass_matrix(q0, p)
    j0 = phantom.PAPER_TO_WORLD @ phantom.jacobian(q0, p)
    inv = np.linalg.inv(m0)
    zero, eye = np.zeros((3, 3)), np.eye(3)
    a0 = np.block([[-b * inv @ j0.T @ j0, zero], [eye, zero]])
    a1 = np.block([[zero, -k * inv @ j0.T @ j0], [zero, zero]])
    return LinearizedLoop(m0, j0, a0, a1, np.vstack([inv @ j0.T, zero]))


def tip_force_limits(q: np.ndarray, force: np.ndarray, p: phantom.PhantomParams = phantom.PAPER) -> dict[str, Any]:
    """The PHANToM's joint torques J(q)^T F (N m) of the tip forces F (K x 3, workspace frame) at the poses q
    (K x 3, rad), against the motors' peak torques (``phantom.joint_torque_limits``): the torques (K x 3), the
    instants any joint would exceed its peak, and the largest share of a peak torque used."""
    limits = phantom.joint_torque_limits(p)
    torques = np.array([(phantom.PAPER_TO_WORLD @ phantom.jacobian(qk, p)).T @ fk for qk, fk in zip(q, force,
                                                                                                   strict=True)])
    share = np.abs(torques) / limits
    return {"torques": torques, "over_peak": int(np.sum(np.any(share > 1.0, axis=1))),
            "peak_share": float(np.max(share)) if len(share) else 0.0}


def simulate3(params: ImpedanceParams, environment: Environment, device: DeviceConfig, profile: DelayProfile,
              operator: OperatorInput, duration: float, setup: Setup3 | None = None, *,
              on_block: Callable[[dict[str, np.ndarray]], None] | None = None) -> DeviceRun:
    """Run the three-axis loop for ``duration`` s (module docstring); the trace has the slider's keys, each K x 3 in
    the workspace frame: ``x_device`` the tip's displacement from its start x0 (m), ``v_device`` its velocity (m/s),
    ``f_operator`` F_h(t) d (N), ``f_wall`` the remote force F_e as it arrives (N, the slider's sign: the tip feels
    -F_e), and for the PHANToM ``PHANTOM_SERIES``. setup: the model, direction, pose and plane (default:
    ``setup_of(device, environment)``)."""
    setup = setup if setup is not None else setup_of(device, environment)
    if setup is None:
        raise ConfigError("the three-axis loop needs a three-axis model", key="device.model", value=device.model)
    check3(setup, environment, device, profile)
    check_device_file(setup)
    if device.servo(environment) is not None:
        raise ConfigError("a sampled three-axis device is the servo's (testbed.physics.servo3.simulate_servo3)",
                          key="device.sampled")
    plan = plan3(profile, environment, device)
    t = control_times(duration, device.control_dt)
    n, sub = len(t) - 1, plan.substeps
    fh = operator.sample(t, device.control_dt)
    source: list[int] | None = None  # packets: the remote side's sample held at each physics step (-1: none)
    if plan.network:  # one packet a sample of the force vector, the held one written as the channels' commands
        packets: Any = profile  # a packet kind (``Network`` or ``Trace``)
        every = sampling_steps(packets, plan, device.control_dt)
        source = held_samples(packets.reception(plan.dt, n * sub), every).tolist()
        taus_phys, varying, tau_t = np.zeros(1), False, _packet_ages(profile, plan, n)
    else:
        every = 1
        taus_phys = profile.sample((np.arange(n * sub + 1) + 0.5) * plan.dt, device.control_dt)
        varying, tau_t = not profile.constant, profile.sample(t, device.control_dt)
    model = build_loop_model(params, environment, plan, setup, "zoh" if plan.network else device.interp,
                             float(taus_phys[0]))
    data = mujoco.MjData(model)
    is_phantom = setup.model == "phantom_premium_1_5"
    joints = devices3.PhantomJoints.of(model) if is_phantom else None
    if joints is not None:
        joints.set_pose(data, setup.pose)
    if setup.user:  # a device file: its joints j1, j2, j3 start at the pose
        data.qpos[devices3.user_qpos(model)] = setup.pose
    mujoco.mj_forward(model, data)
    tip_id = model.site("tip").id
    x0 = data.site_xpos[tip_id].copy()
    d, normal = np.asarray(setup.direction), np.asarray(setup.normal)
    op_ids = [model.actuator(f"operator_{a}").id for a in AXES]
    remote = remote_ids(model)
    spring = environment.kind == "spring"
    k_spring, x_wall, c_wall = float(params.k), float(environment.x_wall), float(environment.damping)
    sensor = {name: (int(model.sensor_adr[model.sensor(name).id]), int(model.sensor_dim[model.sensor(name).id]))
              for name in ("loop_tip", "loop_tip_velocity", *(f"loop_{model.actuator(i).name}" for i in remote))}
    pos_adr, vel_adr = sensor["loop_tip"][0], sensor["loop_tip_velocity"][0]
    f_adr = [sensor[f"loop_{model.actuator(i).name}"][0] for i in remote]
    gears = np.array([model.actuator_gear[i][:3] for i in remote])  # force on the tip per unit actuator force
    site_xpos, jacp = data.site_xpos[tip_id], np.zeros((3, model.nv))
    qpos, qvel, ctrl, delay, sdata = data.qpos, data.qvel, data.ctrl, model.actuator_delay, data.sensordata
    rows = np.full((n + 1, 12), np.nan)  # tip position (3), velocity (3), operator force (3), remote force (3)
    angles = np.full((n + 1, 3), np.nan) if is_phantom or setup.user else None
    user_qpos = devices3.user_qpos(model) if setup.user else None
    taus = taus_phys.tolist()
    samples = np.zeros(((n * sub) // every + 2, len(remote)))  # packets: the samples taken; [-1] stays 0 N

    def tip() -> tuple[np.ndarray, Callable[[], np.ndarray]]:
        """The true tip now (displacement from x0, m) and its velocity (m/s) on demand: after a step MuJoCo's
        kinematics are those of its last RK4 stage, so they are computed from the current qpos here (the
        Cartesian handle: its joints themselves)."""
        if not is_phantom and not setup.user:
            return qpos[:3], lambda: qvel[:3]
        mujoco.mj_kinematics(model, data)

        def velocity() -> np.ndarray:
            mujoco.mj_comPos(model, data)
            mujoco.mj_jacSite(model, data, jacp, None, tip_id)
            return jacp @ qvel
        return site_xpos - x0, velocity

    def force() -> np.ndarray:  # the remote side's force from the true tip (the channels' commands)
        x, tip_velocity = tip()
        if spring:
            return k_spring * x
        pen = float(normal @ x) - x_wall
        f = k_spring * pen + c_wall * float(normal @ tip_velocity()) if pen > 0.0 else 0.0
        return np.array([f if f > 0.0 else 0.0])

    def command(i: int) -> None:  # physics step i: the force into the buffers, or under packets the held sample
        if source is None:
            ctrl[remote] = force()
            return
        if i % every == 0:
            samples[i // every] = force()
        ctrl[remote] = samples[source[i]]

    def sample(k: int) -> None:  # the sensors of the first RK4 stage: the state at control instant k
        rows[k, 0:3] = sdata[pos_adr:pos_adr + 3] - x0
        rows[k, 3:6] = sdata[vel_adr:vel_adr + 3]
        rows[k, 6:9] = fh[k] * d
        rows[k, 9:12] = np.array([sdata[a] for a in f_adr]) @ gears

    def steps(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            ctrl[op_ids] = fh[k] * d
            if angles is not None:
                angles[k] = joints.pose(data) if joints is not None else qpos[user_qpos]
            for i in range(k * sub, (k + 1) * sub):
                if varying:
                    delay[remote] = taus[i]
                command(i)
                mujoco.mj_step(model, data)
                if i == k * sub:
                    sample(k)

    def finish(k: int) -> None:
        ctrl[op_ids] = fh[k] * d
        if varying:
            delay[remote] = taus[k * sub]
        if angles is not None:
            angles[k] = joints.pose(data) if joints is not None else qpos[user_qpos]
        mujoco.mj_forward(model, data)  # the kinematics of the last state, then the command written from it
        command(k * sub)
        mujoco.mj_forward(model, data)
        sample(k)

    def block(k0: int, k1: int) -> dict[str, np.ndarray]:
        r = rows[k0:k1]
        out = {"t": t[k0:k1], "x_device": r[:, 0:3], "v_device": r[:, 3:6], "f_operator": r[:, 6:9],
               "f_wall": -r[:, 9:12], "tau": tau_t[k0:k1]}
        if angles is not None and joints is None:  # a device file: its joints j1, j2, j3
            out["joint_positions"] = angles[k0:k1]
        elif angles is not None:
            out["joint_angles"] = angles[k0:k1]
            out["joint_torque_remote"] = tip_force_limits(angles[k0:k1], r[:, 9:12])["torques"]
        return out

    def check(k0: int, k1: int) -> tuple[str | None, int]:
        k1 = min(k1, n + 1)
        distance = np.zeros((k1, 1))
        distance[k0:k1, 0] = np.linalg.norm(rows[k0:k1, 0:3], axis=1)  # |x - x0|: the bound of the slider's |x|
        return _check_bound(distance, k0, k1, device.position_bound, device.control_dt)

    checked = _mujoco_warnings.checked(data, rows, check)
    stopped, last, simulated, wall_time = drive(n, steps, finish, checked, block, on_block)
    trace = block(0, last + 1)
    return DeviceRun({key: np.array(v, copy=True) for key, v in trace.items()}, stopped, plan, wall_time,
                     steps=simulated * sub)


def phantom_rest_tip(pose: Sequence[float]) -> np.ndarray:
    """The PHANToM's tip (m, workspace frame) at the pose q0 (rad): where a run starts."""
    return phantom.PAPER_TO_WORLD @ phantom.forward_kinematics(pose)


def tip_inertia(pose: Sequence[float]) -> np.ndarray:
    """The PHANToM's tip-space inertia (J M^-1 J^T)^-1 (kg, 3 x 3, workspace frame) at the pose q0 (rad)."""
    j = phantom.PAPER_TO_WORLD @ phantom.jacobian(pose)
    return np.linalg.inv(j @ np.linalg.inv(phantom.mass_matrix(pose)) @ j.T)


def effective_masses(pose: Sequence[float]) -> np.ndarray:
    """The eigenvalues (kg) of the PHANToM's tip-space inertia (``tip_inertia``) at q0, smallest first."""
    return np.sort(np.linalg.eigvalsh(tip_inertia(pose)))



def summary3(setup: Setup3, params: ImpedanceParams, profile: DelayProfile, trace,
             environment_kind: str = "spring", sampled: bool = False) -> dict[str, Any]:
    """The ``axes3`` part of a three-axis run's summary: the model, direction, pose and plane, the tip's final and
    peak displacement from the start (m), and for the PHANToM its tip-space effective masses (kg), the largest
    share of a motor's peak torque the remote force asks for (J(q)^T F against ``phantom.joint_torque_limits``),
    the instants it would exceed one, the isotropic tip force at the pose (N), and the linearized loop's
    rightmost root at the run's delay (constant delays only; ``LinearizedLoop``)."""
    displacement = np.asarray(trace["x_device"])  # from the start point x0 already
    out: dict[str, Any] = {"model": setup.model, "direction": list(setup.direction),
                           "final_displacement": displacement[-1].tolist(),
                           "peak_displacement": float(np.max(np.linalg.norm(displacement, axis=1)))}
    out["peak_abs_f_remote"] = np.max(np.abs(np.asarray(trace["f_wall"])), axis=0).tolist()
    if setup.user:  # the device file's content beside its path: an edited file is a different device
        from testbed.store.provenance import content_hash

        out["pose"] = list(setup.pose)
        out["device_file"] = {"path": setup.model,
                              "content_hash": content_hash(devices3.device_file(setup.model).read_bytes())}
    if setup.model != "phantom_premium_1_5":
        return out
    out["pose"] = list(setup.pose)
    out["effective_masses"] = effective_masses(setup.pose).tolist()
    out["isotropic_tip_force"] = phantom.isotropic_tip_force(setup.pose)
    limits = tip_force_limits(np.asarray(trace["joint_angles"]), -np.asarray(trace["f_wall"]))
    # (the remote force on the tip: the spring's, the plane's, or the bilateral loop's backward force)
    out["joint_torque_peak_share"], out["over_peak_instants"] = limits["peak_share"], limits["over_peak"]
    if sampled:
        out["linearized"] = {"exact": None, "reason": "the joint servo is a sampled loop: its linearization is the "
                             "zero-order-hold map, not these continuous roots (docs/devices.md)"}
    elif environment_kind != "spring":
        out["linearized"] = {"exact": None, "reason": "the linearized loop is the spring's (a plane is unilateral, "
                             "the bilateral loop's remote side is MuJoCo's contact)"}
    elif profile.constant and float(profile.hi) > 0.0:
        root = linearized_phantom(setup.pose, params.b, params.k).roots(float(profile.hi), 1)[0]
        out["linearized"] = {"tau": float(profile.hi), "rightmost_real": float(root.real),
                             "rightmost_imag": float(abs(root.imag)), "stable": bool(root.real < 0)}
    else:
        out["linearized"] = {"exact": None, "reason": "the linearized loop's roots need one constant positive delay"}
    return out


#: the trace series of the tip's displacement from its start (m, (K, 3)), which moves the Cartesian handle's slides
TIP_SERIES = "x_device"


def scene_view(params: ImpedanceParams, environment: Environment, setup: Setup3) -> devices3.BodyView:
    """The 3D view of a three-axis run (``devices3.BodyView``): the device's own compiled scene (its geoms, moved by
    the recorded joints) and the environment's spring anchor or plane at the start tip."""
    if setup.model == "cartesian3":
        model, start = devices3.build_cartesian(devices3.cartesian_from_plant(params)), np.zeros(3)
    elif setup.user:  # a device file: its own bodies at the pose, moved by its recorded joints
        model = devices3.user_spec(setup.model).compile()
        data = mujoco.MjData(model)
        data.qpos[devices3.user_qpos(model)] = setup.pose
        mujoco.mj_kinematics(model, data)
        start = data.site("tip").xpos.copy()
    else:
        model, start = devices3.build_phantom(), phantom_rest_tip(setup.pose)
    env = devices3.environment_shapes(environment.kind, start, setup.normal, float(environment.x_wall))
    return devices3.body_view(model, devices3.device_sources(model, TIP_SERIES), env)
