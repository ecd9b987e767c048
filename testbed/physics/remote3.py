"""The three-axis bilateral loop: a three-axis device (the master, ``device3``) and a MuJoCo slave tip among
MuJoCo obstacles (``assets/mjcf/remote3.xml``: a tilted plane, a sphere, a box edge), joined by a forward and a
backward channel of one delayed actuator per axis; the one-axis bilateral loop's ideas (``physics.bilateral``) in
three dimensions.

Equations (vectors in the workspace frame; x the master tip's displacement from its start, x_s the slave's):

    F_c(t)  = coupling_k (x(t - tau_f) - x_s(t)) + coupling_b (v(t - tau_f) - v_s(t))    per axis, on the slave
    mass x_s'' = -damping x_s' + F_c + f_contact,   f_contact: MuJoCo's contact force on the slave tip
    master:  its own dynamics (``device3``) under F_h(t) d + F_back(t - tau_b),
             F_back = f_contact (position-force) or -F_c (position-position)

One compiled model (the remote scene attached under the prefix ``remote/``), one ``mj_forward`` and one
``mj_RungeKutta`` per physics step, as the one-axis loop: the forward command k_c x + b_c v of the master is
written every physics step and read tau_f late by the slave's coupling actuators (their affine bias
-k_c x_s - b_c v_s acts continuously), the backward command is read from MuJoCo after ``mj_forward`` at t (the
contact force as the constraint force on the slave's three world-aligned slides, or the coupling actuators'
forces) and read tau_b late at the master's tip. The contact is frictionless (condim 1) with the one-axis loop's
calibration (``bilateral.contact_solref``, constant impedance, exact diagonal). The physics step and both buffers
are the one-axis loop's plan (``bilateral.plan_channels``). Constant and varying delays; not wired to a TOML
experiment yet (docs/devices.md, "Not done yet").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from testbed.errors import ConfigError
from testbed.physics import bilateral, device3
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics.device import (
    INTERPOLATIONS,
    DeviceConfig,
    DeviceRun,
    Environment,
    _check_bound,
    control_times,
    drive,
    scene_path,
)
from testbed.physics.inputs import OperatorInput
from testbed.physics.plant import ImpedanceParams
from testbed.physics.profiles import DelayProfile

SCENE = "remote3.xml"
PREFIX = "remote/"
SLAVE_JOINTS = ("sx", "sy", "sz")
OBSTACLES = ("plane", "ball", "block")
#: the remote scene is placed this far along y from the device's (m), for the 3D view only
OFFSET_Y = 0.3
#: the trace series of the three-axis bilateral loop beside ``device3``'s (K x 3 each, the workspace frame)
SERIES = ("slave_position", "slave_velocity", "f_contact3", "f_coupling3")


@dataclass(frozen=True)
class Remote3Model:
    """The compiled loop and where its parts sit: the model; the slave's qpos and dof addresses (x, y, z); the
    coupling actuators (x, y, z); the backward channels at the master's tip (x, y, z: ``device3``'s
    ``remote_x/y/z``, gear -e_i); the obstacles' geom ids."""

    model: mujoco.MjModel
    slave_qpos: tuple[int, ...]
    slave_dofs: tuple[int, ...]
    coupling: tuple[int, ...]
    back: tuple[int, ...]
    obstacles: dict[str, int]


def build(params: ImpedanceParams, remote: bilateral.Remote, setup: device3.Setup3,
          plan: bilateral.ChannelPlan, interp: str = "cubic", tau_b: float = 0.0, tau_f: float = 0.0
          ) -> Remote3Model:
    """The master's loop scene (``device3.loop_spec`` with its three spring channels as the backward channel) with
    the remote scene attached: the slave's mass and damping, its coupling actuators (delayed by the forward
    buffer), the tip's contact pairs with each obstacle; delays set to tau_b and tau_f (s)."""
    spec = device3.loop_spec(params, Environment(), plan.physics, setup, interp)
    child = mujoco.MjSpec.from_file(str(scene_path(SCENE)))
    frame = spec.worldbody.add_frame(pos=[0.0, OFFSET_Y, 0.0])
    spec.attach(child, prefix=PREFIX, frame=frame)
    slave = spec.body(PREFIX + "slave")
    slave.explicitinertial = True
    slave.mass = remote.mass
    slave.gravcomp = 1.0  # its weight compensated, as the master's (the PHANToM's scene has gravity)
    for name in SLAVE_JOINTS:
        joint = spec.joint(PREFIX + name)
        joint.damping = [remote.damping, 0.0, 0.0]
        act = spec.add_actuator(name=PREFIX + "coupling_" + name[1], target=PREFIX + name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gear[0] = 1.0
        act.gainprm[0] = 1.0  # command k_c x + b_c v of the master, read tau_f late
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.biasprm[:3] = [0.0, -remote.coupling_k, -remote.coupling_b]
        if plan.forward_delayed:
            act.nsample, act.delay = plan.forward_nsample, plan.forward_capacity
            act.interp = INTERPOLATIONS.index(interp)
    for geom in spec.geoms:  # only the tip's pairs below collide
        geom.contype, geom.conaffinity = 0, 0
    k, b = bilateral.contact_solref(remote)
    for name in OBSTACLES:
        spec.add_pair(geomname1=PREFIX + "tip", geomname2=PREFIX + name, condim=1, margin=0.0, gap=0.0,
                      solref=[k, b], solimp=[bilateral.IMPEDANCE, bilateral.IMPEDANCE, 0.001, 0.5, 2.0])
    spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_DIAGEXACT)
    model = spec.compile()
    back = tuple(device3.remote_ids(model))
    for i in back:
        model.actuator_delay[i] = tau_b
    coupling = tuple(model.actuator(PREFIX + "coupling_" + a).id for a in device3.AXES)
    if plan.forward_delayed:
        for i in coupling:
            model.actuator_delay[i] = tau_f
    joints = [model.joint(PREFIX + name).id for name in SLAVE_JOINTS]
    return Remote3Model(model, tuple(int(model.jnt_qposadr[j]) for j in joints),
                        tuple(int(model.jnt_dofadr[j]) for j in joints), coupling, back,
                        {name: model.geom(PREFIX + name).id for name in OBSTACLES})


def simulate(params: ImpedanceParams, remote: bilateral.Remote, device: DeviceConfig, backward: DelayProfile,
             forward: DelayProfile | None, operator: OperatorInput, duration: float,
             setup: device3.Setup3 | None = None, *,
             on_block: Callable[[dict[str, np.ndarray]], None] | None = None) -> DeviceRun:
    """Run the three-axis bilateral loop (module docstring) for ``duration`` s. The trace: ``device3``'s keys (the
    master, K x 3; ``f_wall`` the backward force with the slider's sign: the master feels -f_wall) and ``SERIES``:
    the slave's position (its
    displacement from its start) and velocity, the contact force on it and the coupling force on it (N).
    setup: the master's model, direction and pose (default: ``device3.setup_of(device)``)."""
    setup = setup if setup is not None else device3.setup_of(device, Environment())
    if setup is None:
        raise ConfigError("the three-axis bilateral loop needs a three-axis model", key="device.model",
                          value=device.model)
    for profile, key in ((backward, "delay.kind"), (forward, "delay_forward.kind")):
        if profile is not None and getattr(profile, "network", False):
            raise ConfigError("packets are not carried by the three-axis loop yet", key=key)
    plan = bilateral.plan_channels(backward, forward, remote, device)
    t = control_times(duration, device.control_dt)
    n, sub, dt = len(t) - 1, plan.physics.substeps, plan.physics.dt
    fh = operator.sample(t, device.control_dt)
    mids = (np.arange(n * sub + 1) + 0.5) * dt
    taus_b = backward.sample(mids, device.control_dt)
    taus_f = forward.sample(mids, device.control_dt) if forward is not None else np.zeros_like(mids)
    varying = not backward.constant or (forward is not None and not forward.constant)
    built = build(params, remote, setup, plan, device.interp, float(taus_b[0]), float(taus_f[0]))
    model = built.model
    data = mujoco.MjData(model)
    is_phantom = setup.model == "phantom_premium_1_5"
    joints = device3.devices3.PhantomJoints.of(model) if is_phantom else None
    if joints is not None:
        joints.set_pose(data, setup.pose)
    angles = np.full((n + 1, 3), np.nan)
    mujoco.mj_forward(model, data)
    tip_id = model.site("tip").id
    x0 = data.site_xpos[tip_id].copy()
    d = np.asarray(setup.direction)
    op = [model.actuator(f"operator_{a}").id for a in device3.AXES]
    couple, back, qs, vs = list(built.coupling), list(built.back), list(built.slave_qpos), list(built.slave_dofs)
    kc, bc, pf = remote.coupling_k, remote.coupling_b, remote.position_force
    vel_adr = int(model.sensor_adr[model.sensor("loop_tip_velocity").id])
    ctrl, delay, frc, qpos, qvel = data.ctrl, model.actuator_delay, data.actuator_force, data.qpos, data.qvel
    constraint = data.qfrc_constraint
    rows = np.full((n + 1, 24), np.nan)
    tb, tf = taus_b.tolist(), taus_f.tolist()

    def prepare(i: int) -> None:  # one physics step's commands, from MuJoCo's state at its start
        if varying:
            delay[back] = tb[i]
            if plan.forward_delayed:
                delay[couple] = tf[i]
        mujoco.mj_forward(model, data)
        x, v = data.site_xpos[tip_id] - x0, data.sensordata[vel_adr:vel_adr + 3]
        ctrl[couple] = kc * x + bc * v
        f_back = constraint[vs] if pf else -frc[couple]
        ctrl[back] = -f_back  # the backward channels push along -e_i

    def record(k: int) -> None:
        x = data.site_xpos[tip_id] - x0
        row = rows[k]
        row[0:3], row[3:6] = x, data.sensordata[vel_adr:vel_adr + 3]
        row[6:9] = -np.array([frc[i] for i in back])  # the backward force acting on the master now
        row[9:12], row[12:15] = qpos[qs], qvel[vs]
        row[15:18], row[18:21] = constraint[vs], frc[couple]
        if joints is not None:
            angles[k] = joints.pose(data)

    def steps(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            ctrl[op] = fh[k] * d
            for i in range(k * sub, (k + 1) * sub):
                prepare(i)
                if i == k * sub:
                    record(k)
                mujoco.mj_RungeKutta(model, data, 4)

    def finish(k: int) -> None:
        ctrl[op] = fh[k] * d
        prepare(k * sub)
        record(k)

    def block(k0: int, k1: int) -> dict[str, np.ndarray]:
        r = rows[k0:k1]
        return {"t": t[k0:k1], "x_device": r[:, 0:3], "v_device": r[:, 3:6], "f_operator": np.outer(fh[k0:k1], d),
                "f_wall": -r[:, 6:9], "tau": backward.sample(t[k0:k1], device.control_dt),
                "slave_position": r[:, 9:12], "slave_velocity": r[:, 12:15], "f_contact3": r[:, 15:18],
                "f_coupling3": r[:, 18:21], **({"joint_angles": angles[k0:k1]} if joints is not None else {})}

    def check(k0: int, k1: int) -> tuple[str | None, int]:
        k1 = min(k1, n + 1)
        distance = np.zeros((k1, 1))
        distance[k0:k1, 0] = np.maximum(np.linalg.norm(rows[k0:k1, 0:3], axis=1),
                                        np.linalg.norm(rows[k0:k1, 9:12], axis=1))
        return _check_bound(distance, k0, k1, device.position_bound, device.control_dt)

    checked = _mujoco_warnings.checked(data, rows, check)
    stopped, last, simulated, wall_time = drive(n, steps, finish, checked, block, on_block)
    trace = block(0, last + 1)
    return DeviceRun({key: np.array(v, copy=True) for key, v in trace.items()}, stopped, plan.physics, wall_time,
                     steps=simulated * sub)


def summary(trace, remote: bilateral.Remote) -> dict:
    """The ``axes3.bilateral`` part of a run's summary: the architecture, and of the contact force on the slave
    (N): the first instant of contact (s, None without), the time in contact (s), the peak and final magnitude, the
    final force vector (x, y, z); the slave's final displacement from its start (m, x, y, z)."""
    t, f = np.asarray(trace["t"]), np.asarray(trace["f_contact3"])
    magnitude = np.linalg.norm(f, axis=1)
    touching = magnitude > 0.0
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return {"architecture": remote.architecture,
            "contact": {"first_time": float(t[np.argmax(touching)]) if touching.any() else None,
                        "time_in_contact": float(np.sum(touching) * dt), "peak_force": float(magnitude.max()),
                        "final_force": float(magnitude[-1]), "final_force_vector": f[-1].tolist()},
            "slave_final_displacement": np.asarray(trace["slave_position"])[-1].tolist()}
