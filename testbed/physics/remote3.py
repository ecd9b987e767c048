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
are the one-axis loop's plan (``bilateral.plan_channels``). Constant and varying delays, and packets on either
channel (``delay.kind`` or ``delay_forward.kind`` "network" or "trace"; one packet a sample carries the 3-vector:
the sender writes the three commands once a period and holds them, each buffer is read zero-order-held at the
delay landing on the held sample, the one-axis loop's rule, ``bilateral._channel_delays``); position-force and
position-position (the four-channel and wave laws are refused at load: ``device3.check_experiment``); shipped as
``experiments/cartesian3_contact.toml``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from testbed.errors import ConfigError
from testbed.physics import bilateral, device3, devices3
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics.dde import characteristic_roots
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
    for profile, key in ((backward, "delay.deadband"), (forward, "delay_forward.deadband")):
        if getattr(profile, "decided_by_run", False):
            raise ConfigError("a deadband decides its packets as the loop runs: not on the three-axis bilateral "
                              "loop yet", key=key)
    plan = bilateral.plan_channels(backward, forward, remote, device)
    t = control_times(duration, device.control_dt)
    n, sub = len(t) - 1, plan.physics.substeps
    fh = operator.sample(t, device.control_dt)
    # each channel's buffer delay per physics step; packets: the delay that reads the held sample, and the sender's
    # physics steps between two samples (the one-axis loop's rule, ``bilateral._channel_delays``)
    taus_b, every_b = bilateral._channel_delays(backward, plan.physics.dt, n * sub, device)
    taus_f, every_f = (bilateral._channel_delays(forward, plan.physics.dt, n * sub, device) if forward is not None
                       else (np.zeros(n * sub + 1), None))
    varying = (not backward.constant or (forward is not None and not forward.constant) or every_b is not None
               or every_f is not None)
    built = build(params, remote, setup, plan, device.interp, float(taus_b[0]), float(taus_f[0]))
    model = built.model
    bilateral.hold_packets(model, [*(built.back if every_b is not None else ()),
                                   *(built.coupling if every_f is not None and plan.forward_delayed else ())])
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
        if every_f is None or i % every_f == 0:  # packets: the sender samples once a period, the command holds it
            x, v = data.site_xpos[tip_id] - x0, data.sensordata[vel_adr:vel_adr + 3]
            ctrl[couple] = kc * x + bc * v
            if every_f is not None and tf[i] == 0.0:  # a sample of age 0 is read now: the forward pass redone
                mujoco.mj_forward(model, data)
        if every_b is None or i % every_b == 0:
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


def scene_view(params: ImpedanceParams, remote: bilateral.Remote, setup: device3.Setup3,
               plan: bilateral.ChannelPlan) -> devices3.BodyView:
    """The 3D view of a three-axis bilateral run (``devices3.BodyView``): the loop's own compiled model (``build``:
    the master's geoms, the slave's tip and the plane, sphere and box of the remote scene, ``OFFSET_Y`` along y),
    its joints set from the master's recorded joints and the slave's displacement."""
    model = build(params, remote, setup, plan).model
    slave = tuple(int(model.jnt_qposadr[model.joint(PREFIX + name).id]) for name in SLAVE_JOINTS)
    sources = (*devices3.device_sources(model, device3.TIP_SERIES),
               devices3.JointSource("slave_position", slave, np.eye(3)))
    return devices3.body_view(model, sources)


# ------------------------------------------------------------------------------------------------ the linear loop

#: why the sphere and the box edge have no exact roots (said in the summary; the measured verdict stands)
NONLINEAR = {"ball": "a sphere's contact normal turns with the tip (nonlinear contact geometry): no linear loop, "
                     "the measured verdict (contact_stability) stands",
             "block": "a box edge's contact normal turns with the tip (nonlinear contact geometry): no linear "
                      "loop, the measured verdict (contact_stability) stands"}


def tip_mass(params: ImpedanceParams, setup: device3.Setup3) -> np.ndarray:
    """The master's tip-space inertia (kg, 3 x 3, workspace frame): m I for the Cartesian handle, the PHANToM's
    (J M^-1 J^T)^-1 at its pose q0 (its linearization: gravity compensated, the velocity terms second order)."""
    if setup.model == "cartesian3":
        return params.m * np.eye(3)
    return device3.tip_inertia(setup.pose)


def plane_normal() -> np.ndarray:
    """The unit normal of the remote scene's plane (its geom's z axis, world frame), read from the scene."""
    model = mujoco.MjModel.from_xml_path(str(scene_path(SCENE)))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return np.asarray(data.geom("plane").xmat, dtype=float).reshape(3, 3)[:, 2].copy()


def loop_matrices3(params: ImpedanceParams, remote: bilateral.Remote, mass: np.ndarray, *,
                   normal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The three-axis loop as a linear DDE of one delay, the round trip T = tau_f + tau_b: (A0, A1) of
    z' = A0 z + A1 z(t - T) for z = [v (m/s), x (m), v_s^ (m/s), x_s^ (m)] (12 states, the workspace frame), the
    slave's clock shifted by tau_f (x_s^(t) = x_s(t + tau_f): the forward channel then reads the master now, the
    backward one reads everything T late; the roots are the loop's). In free space (``normal`` None) or pressed
    on a plane of unit normal n (contact K = wall_k n n^T, B = wall_b n n^T, MuJoCo's calibrated contact along n
    only, frictionless):

        mass v' = -b v + F_back(t - tau_b),   F_back = -(K x_s + B v_s) (position-force) or -F_c (position-position)
        m_s v_s' = -d_s v_s + F_c - K x_s - B v_s,   F_c = k_c (x(t - tau_f) - x_s) + b_c (v(t - tau_f) - v_s)

    mass: the master's tip-space inertia (``tip_mass``, kg), b its damping (N s/m), the slave isotropic."""
    eye, zero = np.eye(3), np.zeros((3, 3))
    inv = np.linalg.inv(mass)
    n = np.zeros(3) if normal is None else np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    kw, bw = remote.wall_k * np.outer(n, n), remote.wall_b * np.outer(n, n)
    ms, ds, kc, bc = remote.mass, remote.damping, remote.coupling_k, remote.coupling_b
    a0 = np.block([[-params.b * inv, zero, zero, zero], [eye, zero, zero, zero],
                   [bc / ms * eye, kc / ms * eye, -((ds + bc) * eye + bw) / ms, -(kc * eye + kw) / ms],
                   [zero, zero, eye, zero]])
    if remote.position_force:
        back = [zero, zero, -inv @ bw, -inv @ kw]
    else:  # -F_c(t - tau_b) = -(k_c (x(t - T) - x_s^(t - T)) + b_c (v(t - T) - v_s^(t - T)))
        back = [-bc * inv, -kc * inv, bc * inv, kc * inv]
    a1 = np.block([back, [zero] * 4, [zero] * 4, [zero] * 4])
    return a0, a1


def modal_masses(mass: np.ndarray, normal: np.ndarray | None = None) -> tuple[tuple[float, bool], ...] | None:
    """The one-axis loops the linear three-axis loop splits into, as (master mass kg, in contact): in free space one
    per eigenvalue of the tip inertia (the slave and the damping are isotropic, so the eigenvectors decouple the
    loop); pressed on a plane of normal n that is an eigenvector of the tip inertia (always for the Cartesian
    handle), the loop along n in contact and the two tangent ones free. None when n is no eigenvector (the
    PHANToM at most poses): the normal and the tangents are coupled through the master's inertia."""
    if normal is None:
        return tuple((float(m), False) for m in np.linalg.eigvalsh(mass))
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    along = float(n @ mass @ n)
    if np.linalg.norm(mass @ n - along * n) > 1e-9 * np.linalg.norm(mass):
        return None
    tangents = np.linalg.svd(np.eye(3) - np.outer(n, n))[0][:, :2]  # an orthonormal basis of the plane
    return ((along, True), *((float(m), False) for m in np.linalg.eigvalsh(tangents.T @ mass @ tangents)))


def loop_roots3(params: ImpedanceParams, remote: bilateral.Remote, setup: device3.Setup3, tau_f: float, tau_b: float,
                *, normal: np.ndarray | None = None, count: int = 2) -> dict:
    """The linear three-axis loop's rightmost roots (rad/s) and whether it is stable, as ``bilateral.loop_stability``
    says them: ``rightmost`` [re, im], ``stable``, ``drift_mode`` (free space, or the plane's tangents: nothing
    ties the positions to the ground, s = 0 is a root at every delay, left out of ``stable`` and ``rightmost``),
    ``split``: the loop's one-axis loops (``modal_masses``: each ``bilateral.loop_stability`` with that master
    mass; ``masses`` kg and ``contact``), or None when it does not split (then the 12 coupled states of
    ``loop_matrices3``, position-force only: its delay term is of rank one; a coupled position-position loop
    reads all 12 states late, too slow for a run's summary: ``exact`` None and why)."""
    mass = tip_mass(params, setup)
    modes = modal_masses(mass, normal)
    if modes is not None:
        found = {}
        for m, contact in dict.fromkeys((float(f"{m:.12g}"), c) for m, c in modes):  # a mass met twice: once
            found[m, contact] = bilateral.loop_stability(ImpedanceParams(m, params.b, params.k), remote,
                                                         bilateral.Operator(), tau_f, tau_b, contact=contact,
                                                         count=count)
        located = [f["rightmost"] for f in found.values() if f["rightmost"] is not None]
        return {"rightmost": max(located, key=lambda r: r[0]) if located else None,
                "stable": all(f["stable"] for f in found.values()),
                "drift_mode": any(f["drift_mode"] for f in found.values()),
                "split": {"masses": [m for m, _ in modes], "contact": [c for _, c in modes]}}
    if not remote.position_force:
        return {"exact": None, "reason": "the master's tip inertia couples the plane's normal with its tangents and "
                "the position-position loop reads all 12 states late: not computed in a run's summary"}
    a0, a1 = loop_matrices3(params, remote, mass, normal=normal)
    round_trip = tau_f + tau_b
    if round_trip > 0.0:
        roots = characteristic_roots(a0, a1, round_trip, count + 1)
    else:
        roots = np.linalg.eigvals(a0 + a1)
        roots = roots[np.lexsort((-roots.imag, -roots.real))]
    drift = np.abs(roots) * max(tau_f, tau_b, 1e-3) < 1e-9
    rest = roots[~drift][:count]
    return {"rightmost": [float(rest[0].real), float(rest[0].imag)] if rest.size else None,
            "stable": bool(rest.size == 0 or rest[0].real < 0), "drift_mode": bool(drift.any()), "split": None}


def exact_roots(params: ImpedanceParams, remote: bilateral.Remote, setup: device3.Setup3, backward: DelayProfile,
                forward: DelayProfile | None) -> dict:
    """The summary's exact roots of the three-axis bilateral loop where it is linear (constant delays):
    ``roots_free`` (free space) and ``roots_contact`` by obstacle: the plane (pressed along its normal,
    ``plane_normal``), and for the sphere and the box edge why there is none (``NONLINEAR``). The PHANToM's are
    its linearization at its pose (``tip_mass``). An architecture other than position-force or position-position,
    or a varying delay: ``exact`` None and the reason."""
    from testbed.errors import ConvergenceError

    reason = None
    if remote.architecture not in ("position-force", "position-position"):
        reason = "the three-axis loop's exact roots are those of position-force and position-position"
    elif not backward.constant or (forward is not None and not forward.constant):
        reason = "the linear loop's roots need constant delays"
    if reason is not None:
        return {f"roots_{case}": {"exact": None, "reason": reason} for case in ("free", "contact")}
    tau_b, tau_f = float(backward.hi), float(forward.hi) if forward is not None else 0.0
    def roots(normal: np.ndarray | None) -> dict:
        try:
            return loop_roots3(params, remote, setup, tau_f, tau_b, normal=normal)
        except ConvergenceError as err:  # an extra that cannot be computed never discards the run
            return {"exact": None, "reason": f"not computed: {err}"}

    normal = plane_normal()
    return {"roots_free": roots(None),
            "roots_contact": {"plane": {**roots(normal), "normal": normal.tolist()},
                              **{name: {"exact": None, "reason": why} for name, why in NONLINEAR.items()}}}
