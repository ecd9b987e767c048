"""The PHANToM Premium 1.5 as a sampled device: ``MujocoPhantom``, its MuJoCo backend of the device contract
(``testbed.physics.haptic``, three axes), driven by the servo loop every device runs (``testbed.physics.servo``,
``ServoLoop`` on three axes), and ``simulate_servo3``, the plan that puts them together.

The backend is the device as its driver presents it to a servo (CHAI3D's ``cPhantomDevice``): at every tick it
reports the tip from its joints and takes a tip force.

1. The reading (``DeviceState``): the joint angles q_k, exact, or through the PHANToM's own encoders
   (``device.joint_encoders``: count = floor(q / Delta + 1/2), Delta = 2 pi / (1024 x cable ratio) rad,
   ``phantom.encoder_resolution``; count 0 at the pose the run starts from, as an incremental encoder zeroed
   there), and from it the tip x_k - x0 by the closed form's forward kinematics (the device's own model,
   ``phantom.forward_kinematics``); the velocity: the true tip velocity J(q) q' (the servo's ``exact`` estimate).
   The encoders are the joints', so the servo's own (tip-space) encoder is off.
2. The servo (``ServoLoop``, per axis): the environment's force from the reading the delay makes current,
   lag_k = ceil(tau_k / T) ticks old (the slider's virtual wall's rule, ``servo.lags``): the paper's spring per
   axis, F_e = k (x_{k - lag} - x0) (``servo.VirtualSpring``), none (0 N) before that reading exists; the
   command -F_e, applied ``compute_delay`` ticks later.
3. ``tick(F)``: the joint torques tau_k = J(q_k)^T F (J at the tick's reading: the driver maps the force it is
   given with the angles it read last), the motor currents i_k = tau_k / (ratio kt), clipped by the motors' peak
   current (the scene's ``ctrlrange``, 5.5 A) and held over the period on the scene's motors (``motor1..3``:
   torque ratio x kt x current), while the physics advances one servo period.

The operator's force F_h(t) d and the tip damper (``device3``) act on the tip continuously; gravity is compensated
(``device3``). The physics step: h b / m_tip <= ``device.SERVO_STEP`` with m_tip the smallest tip-space effective
mass at the pose (``device3.effective_masses``), so RK4 integrates the held torques to ~(h b / m)^4 of the motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import mujoco
import numpy as np

from testbed.errors import ConfigError
from testbed.physics import device3, phantom
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics.device import (
    MAX_SUBSTEPS,
    SERVO_STEP,
    DeviceConfig,
    DeviceRun,
    Environment,
    PhysicsPlan,
    _check_bound,
    control_times,
    drive,
)
from testbed.physics.haptic import DeviceSpec, DeviceState
from testbed.physics.inputs import OperatorInput
from testbed.physics.plant import ImpedanceParams
from testbed.physics.profiles import DelayProfile
from testbed.physics.servo import ServoConfig, ServoLoop, VirtualSpring, lags

#: the joint servo's own series beside ``device3``'s (K x 3 each): the encoders' counts and the motors' currents
SERIES = ("joint_counts", "motor_current")
#: the workspace frame of a three-axis backend, in words (``DeviceSpec.frame``)
FRAME3 = "the workspace frame: x toward the operator, y to the right, z up; origin at the tip where the run starts"


class _SimulatedArm3:
    """What the simulated three-axis arms share (``MujocoPhantom``, ``MujocoCartesian3``): their motors
    (``motors``, actuator ids) zeroed at ``open`` and ``close``, and per tick the operator's force ``fh[k] d`` on the
    tip's ``operator_x/y/z`` and one servo period of ``plan.substeps`` RK4 steps (``_advance``), after the tick's
    motor command; ``_reading()`` is what a tick returns."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, plan: PhysicsPlan, fh: Sequence[float],
                 direction: Sequence[float], spec: DeviceSpec, motors: list[int]) -> None:
        self.model, self.data, self.plan, self.spec = model, data, plan, spec
        self._fh, self._d = list(fh), np.asarray(direction, dtype=float)
        self._motors = motors
        self._op = [model.actuator(f"operator_{a}").id for a in device3.AXES]
        self._k = 0

    def _reading(self) -> DeviceState:
        raise NotImplementedError

    def _advance(self) -> DeviceState:
        data, k = self.data, self._k
        data.ctrl[self._op] = self._fh[k] * self._d
        for _ in range(self.plan.substeps):
            mujoco.mj_step(self.model, data)
        self._k = k + 1
        return self._reading()

    def open(self) -> DeviceState:
        self._k = 0
        self.data.ctrl[self._motors] = 0.0
        return self._reading()

    def close(self) -> None:
        self.data.ctrl[self._motors] = 0.0


class MujocoPhantom(_SimulatedArm3):
    """The simulated PHANToM as a three-axis ``HapticDevice`` (module docstring, 1 and 3): ``open()`` and every
    ``tick(force)`` return the tip as the device reads it (m, from x0; m/s), ``tick`` maps the tip force (N,
    workspace frame) to its motors and advances one servo period (``plan.substeps`` RK4 steps) with the operator's
    force ``fh[k] d`` on the tip. Per tick k it records, in preallocated rows of n + 1 ticks: the true tip
    (``tip``, m, absolute), the joint angles ``q`` (rad) and counts, and of the force it was given the joint torques
    (N m), the motor currents applied (A) and the tip force they exert (J^-T tau, N); ``command(force)`` records them
    without advancing (the last tick)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, plan: PhysicsPlan, fh: Sequence[float],
                 direction: Sequence[float], pose: Sequence[float], n: int, *, joint_encoders: bool,
                 spec: DeviceSpec) -> None:
        super().__init__(model, data, plan, fh, direction, spec, [model.actuator(f"motor{i + 1}").id for i in range(3)])
        self._joints = device3.devices3.PhantomJoints.of(model)
        self._joints.set_pose(data, pose)
        mujoco.mj_forward(model, data)
        self._tip_id = model.site("tip").id
        self.x0 = data.site_xpos[self._tip_id].copy()
        self._q0 = np.asarray(pose, dtype=float)
        self._p = phantom.PAPER
        self._ratio_kt = np.asarray(self._p.ratios) * self._p.kt  # N m per A at the joint
        self._resolution = phantom.encoder_resolution(self._p) if joint_encoders else None
        self._lo, self._hi = model.actuator_ctrlrange[self._motors, 0], model.actuator_ctrlrange[self._motors, 1]
        self._jacp = np.zeros((3, model.nv))
        self._jac = np.zeros((3, 3))  # J(q_read), workspace frame: the map of the tick's force
        # per tick: true tip (3), q (3), counts (3), joint torque (3), applied current (3), applied tip force (3)
        self.rows = np.full((n + 1, 18), np.nan)

    def _reading(self) -> DeviceState:
        """The tick's reading (module docstring, 1), its rows recorded."""
        model, data, k = self.model, self.data, self._k
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, self._jacp, None, self._tip_id)
        q = self._joints.pose(data)
        if self._resolution is not None:
            counts = np.floor((q - self._q0) / self._resolution + 0.5)
            reading = self._q0 + counts * self._resolution
        else:
            counts, reading = np.zeros(3), q
        x = phantom.PAPER_TO_WORLD @ phantom.forward_kinematics(reading, self._p) - self.x0
        self._jac = phantom.PAPER_TO_WORLD @ phantom.jacobian(reading, self._p)
        v = self._jacp @ data.qvel
        row = self.rows[k]
        row[0:3], row[3:6], row[6:9] = data.site_xpos[self._tip_id], q, counts
        return DeviceState(float(data.time), tuple(x), tuple(v))

    def command(self, force: Sequence[float]) -> np.ndarray:
        """The motor currents (A) of the tip force (N) at this tick's reading, clipped, written to the motors and
        recorded (module docstring, 3)."""
        currents = (self._jac.T @ np.asarray(force, dtype=float)) / self._ratio_kt
        applied = np.clip(currents, self._lo, self._hi)
        torque = applied * self._ratio_kt
        row = self.rows[self._k]
        row[9:12], row[12:15] = torque, applied
        row[15:18] = np.linalg.solve(self._jac.T, torque)  # the tip force the applied torques exert
        self.data.ctrl[self._motors] = applied
        return applied

    def tick(self, force: Sequence[float]) -> DeviceState:
        self.command(force)
        return self._advance()


class MujocoCartesian3(_SimulatedArm3):
    """The simulated Cartesian 3-DOF handle as a three-axis ``HapticDevice``: its joints are the workspace axes, so
    it reports its true position (m, from the origin where it starts) and velocity (m/s), as the slider does, and
    the servo's encoder, estimate and limit apply per axis; ``tick(force)`` writes the tip force (N) on its motors
    ``motor_x/y/z`` (MuJoCo clamps each at its force range, the servo's ``force_limit``: never above
    ``spec.max_force``) and the operator's force ``fh[k] d``, and advances one servo period (``plan.substeps`` RK4
    steps)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, plan: PhysicsPlan, fh: Sequence[float],
                 direction: Sequence[float], *, spec: DeviceSpec) -> None:
        motors = [model.actuator(f"motor_{a}").id for a in device3.AXES]
        super().__init__(model, data, plan, fh, direction, spec, motors)
        limited = math.isfinite(spec.max_force)
        for i in self._motors:
            model.actuator_forcelimited[i] = int(limited)
            model.actuator_forcerange[i] = [-spec.max_force, spec.max_force] if limited else [0.0, 0.0]

    def _reading(self) -> DeviceState:
        return DeviceState(float(self.data.time), tuple(self.data.qpos[:3]), tuple(self.data.qvel[:3]))

    def tick(self, force: Sequence[float]) -> DeviceState:
        self.data.ctrl[self._motors] = force
        return self._advance()


def substeps(params: ImpedanceParams, device: DeviceConfig, pose, model: str = "phantom_premium_1_5") -> int:
    """Physics steps per servo period: ``device.substeps``, or for "auto" ceil((b / m_tip) T / SERVO_STEP), at least
    1, capped at ``MAX_SUBSTEPS`` (module docstring; the Cartesian device: m_tip = m, the slider's rule)."""
    if device.substeps != "auto":
        return int(device.substeps)
    m_tip = float(device3.effective_masses(pose)[0]) if model == "phantom_premium_1_5" else float(params.m)
    need = math.ceil(params.b / m_tip * device.control_dt / SERVO_STEP * (1 - 1e-9))
    return min(max(1, need), MAX_SUBSTEPS)


def simulate_servo3(params: ImpedanceParams, environment: Environment, device: DeviceConfig, profile: DelayProfile,
                    operator: OperatorInput, duration: float, setup: device3.Setup3 | None = None, *,
                    on_block: Callable[[dict[str, np.ndarray]], None] | None = None) -> DeviceRun:
    """Run a three-axis device as a sampled device (module docstring): a ``ServoLoop`` on three axes over a
    ``MujocoPhantom`` or a ``MujocoCartesian3``, rendering the paper's spring per axis from the delayed readings.
    The trace: ``device3``'s keys, K x 3 (``x_device`` the true tip from x0; ``f_wall`` F_e, the spring the servo
    renders), and the slider's servo series, K x 3 in the workspace frame (``v_estimate``, ``f_command`` -F_e,
    ``f_applied``). The PHANToM's: ``v_estimate`` its exact tip velocity, ``f_applied`` J^-T tau_applied (the tip
    force the held currents exert), ``SERIES`` and ``joint_angles``, ``joint_torque_remote`` (the motors' applied
    torques, N m), no ``encoder_count`` (its encoders are its joints', ``joint_counts``). The Cartesian device's:
    the servo's own per axis (``encoder_count`` too)."""
    setup = setup if setup is not None else device3.setup_of(device, environment)
    if setup is None:
        raise ConfigError("the sampled three-axis loop needs a three-axis model", key="device.model",
                          value=device.model)
    device3.check3(setup, environment, device, profile)
    period = device.control_dt
    is_phantom = setup.model == "phantom_premium_1_5"
    sub = substeps(params, device, setup.pose, setup.model)
    rule = (f"the PHANToM's joint servo: substeps = {sub} per servo period (h b / m_tip <= {SERVO_STEP} unless "
            "set), the motor currents held over the period, no buffer" if is_phantom else
            f"the Cartesian device's servo: substeps = {sub} per servo period (h b / m <= {SERVO_STEP} unless set), "
            "the motor forces held over the period, no buffer")
    plan = PhysicsPlan(sub, period / sub, False, 0, 0.0, True, rule)
    t = control_times(duration, period)
    n = len(t) - 1
    fh = operator.sample(t, period)
    tau_t = profile.sample(t, period)
    model = device3.build_loop_model(params, Environment(), plan, setup)
    data = mujoco.MjData(model)
    servo = device.servo(environment) or ServoConfig(period, compute_delay=int(device.compute_delay))
    arm: MujocoPhantom | MujocoCartesian3
    forces = fh.tolist()
    if is_phantom:
        spec = DeviceSpec("PHANToM Premium 1.5 (MuJoCo)", 3, period, damping=params.b, frame=FRAME3)
        arm = MujocoPhantom(model, data, plan, forces, setup.direction, setup.pose, n,
                            joint_encoders=device.joint_encoders, spec=spec)
    else:
        limit = servo.force_limit if servo.force_limit > 0 else math.inf
        spec = DeviceSpec("Cartesian 3-DOF (MuJoCo)", 3, period, max_force=limit, damping=params.b, frame=FRAME3)
        arm = MujocoCartesian3(model, data, plan, forces, setup.direction, spec=spec)
    loop = ServoLoop(arm, servo, n, forces, wall=VirtualSpring(float(params.k)), lag=lags(tau_t, period).tolist())
    d = np.asarray(setup.direction)
    rows = arm.rows if isinstance(arm, MujocoPhantom) else loop.x
    x0 = arm.x0 if isinstance(arm, MujocoPhantom) else np.zeros(3)

    def finish(k: int) -> None:
        loop.last(k)
        if isinstance(arm, MujocoPhantom):
            arm.command(loop.f_applied[k])

    def block(k0: int, k1: int) -> dict[str, np.ndarray]:
        out = {"t": t[k0:k1], "x_device": rows[k0:k1, 0:3] - x0, "v_device": loop.v[k0:k1],
               "f_operator": np.outer(fh[k0:k1], d), "f_wall": loop.f_env[k0:k1], "tau": tau_t[k0:k1],
               "v_estimate": loop.v_estimate[k0:k1], "f_command": loop.f_command[k0:k1],
               "f_applied": loop.f_applied[k0:k1]}
        if isinstance(arm, MujocoPhantom):
            r = rows[k0:k1]
            out.update(joint_angles=r[:, 3:6], joint_torque_remote=r[:, 9:12], joint_counts=r[:, 6:9],
                       motor_current=r[:, 12:15], f_applied=r[:, 15:18])
        else:
            out["encoder_count"] = loop.counts[k0:k1]
        return out

    def bound(k0: int, k1: int) -> tuple[str | None, int]:
        k1 = min(k1, n + 1)
        distance = np.zeros((k1, 1))
        distance[k0:k1, 0] = np.linalg.norm(rows[k0:k1, 0:3] - x0, axis=1)
        return _check_bound(distance, k0, k1, device.position_bound, period)

    checked = _mujoco_warnings.checked(data, rows, bound)
    stopped, last, simulated, wall_time = drive(n, loop.run, finish, checked, block, on_block)
    arm.close()
    trace = block(0, last + 1)
    return DeviceRun({key: np.array(v, copy=True) for key, v in trace.items()}, stopped, plan, wall_time,
                     steps=simulated * sub)
