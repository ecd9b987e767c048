"""The PHANToM Premium 1.5 as a sampled device: a servo per joint, in the order of ``testbed.physics.servo``'s
tick (read, compute, command, hold), with the tip force mapped to the motors as J(q)^T F.

At tick k (period T = ``device.control_dt``):

1. The reading: the joint angles q_k, exact, or through the PHANToM's own encoders (``device.joint_encoders``:
   count = floor(q / Delta + 1/2), Delta = 2 pi / (1024 x cable ratio) rad, ``phantom.encoder_resolution``; count 0
   at the pose the run starts from, as an incremental encoder zeroed there), and from it the tip x_k by the closed
   form's forward kinematics (the servo's own model, ``phantom.forward_kinematics``).
2. The environment's force from the reading the delay makes current, lag_k = ceil(tau_k / T) ticks old (the
   slider's virtual wall's rule, ``servo.lags``): the paper's spring per axis F_k = -k (x_{k - lag} - x0), none
   (0 N) before that reading exists.
3. The joint torques tau_k = J(q_k)^T F_k (J at the current reading), the motor currents i_k = tau_k / (ratio kt),
   applied ``compute_delay`` ticks later, clipped by the motors' peak current (MuJoCo's ``ctrlrange``, the scene's
   5.5 A) and held over the period on the scene's motors (``motor1..3``: torque ratio x kt x current).

The operator's force F_h(t) d and the tip damper (``device3``) act on the tip continuously; gravity is compensated
(``device3``). The physics step: h b / m_tip <= ``device.SERVO_STEP`` with m_tip the smallest tip-space effective
mass at the pose (``device3.effective_masses``), so RK4 integrates the held torques to ~(h b / m)^4 of the motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable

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
from testbed.physics.inputs import OperatorInput
from testbed.physics.plant import ImpedanceParams
from testbed.physics.profiles import DelayProfile
from testbed.physics.servo import lags

#: the joint servo's own series beside ``device3``'s (K x 3 each): the encoders' counts and the motors' currents
SERIES = ("joint_counts", "motor_current")


def substeps(params: ImpedanceParams, device: DeviceConfig, pose) -> int:
    """Physics steps per servo period: ``device.substeps``, or for "auto" ceil((b / m_tip) T / SERVO_STEP), at least
    1, capped at ``MAX_SUBSTEPS`` (module docstring)."""
    if device.substeps != "auto":
        return int(device.substeps)
    m_tip = float(device3.effective_masses(pose)[0])
    need = math.ceil(params.b / m_tip * device.control_dt / SERVO_STEP * (1 - 1e-9))
    return min(max(1, need), MAX_SUBSTEPS)


def simulate_servo3(params: ImpedanceParams, environment: Environment, device: DeviceConfig, profile: DelayProfile,
                    operator: OperatorInput, duration: float, setup: device3.Setup3 | None = None, *,
                    on_block: Callable[[dict[str, np.ndarray]], None] | None = None) -> DeviceRun:
    """Run the PHANToM's joint servo (module docstring). The trace: ``device3``'s keys, K x 3 (``f_wall``: -F_k, the
    spring the servo renders with the slider's sign; ``joint_torque_remote``: the motors' applied torques, N m),
    ``SERIES``, and the slider's servo series, K x 3 in the workspace frame (``v_estimate`` the exact tip velocity,
    ``f_command`` F_k, ``f_applied`` J^-T tau_applied: the tip force the held currents exert; no ``encoder_count``:
    the PHANToM's encoders are its joints', ``joint_counts``)."""
    setup = setup if setup is not None else device3.setup_of(device, environment)
    if setup is None:
        raise ConfigError("the joint servo needs a three-axis model", key="device.model", value=device.model)
    device3.check3(setup, environment, device, profile)
    period = device.control_dt
    sub = substeps(params, device, setup.pose)
    plan = PhysicsPlan(sub, period / sub, False, 0, 0.0, True,
                       f"the PHANToM's joint servo: substeps = {sub} per servo period (h b / m_tip <= {SERVO_STEP} "
                       "unless set), the motor currents held over the period, no buffer")
    t = control_times(duration, period)
    n = len(t) - 1
    fh = operator.sample(t, period)
    tau_t = profile.sample(t, period)
    lag = lags(tau_t, period).tolist()
    model = device3.build_loop_model(params, Environment(), plan, setup)
    data = mujoco.MjData(model)
    joints = device3.devices3.PhantomJoints.of(model)
    joints.set_pose(data, setup.pose)
    mujoco.mj_forward(model, data)
    tip_id = model.site("tip").id
    x0 = data.site_xpos[tip_id].copy()
    q0 = np.asarray(setup.pose)
    d = np.asarray(setup.direction)
    p = phantom.PAPER
    ratio_kt = np.asarray(p.ratios) * p.kt  # N m per A at the joint
    resolution = phantom.encoder_resolution(p) if device.joint_encoders else None
    motors = [model.actuator(f"motor{i + 1}").id for i in range(3)]
    lo, hi = model.actuator_ctrlrange[motors, 0], model.actuator_ctrlrange[motors, 1]
    op = [model.actuator(f"operator_{a}").id for a in device3.AXES]
    k_spring, d_c = float(params.k), int(device.compute_delay)
    jacp = np.zeros((3, model.nv))
    x_read = np.zeros((n + 1, 3))
    # per tick: tip, velocity, F_k, applied torque, q, counts, commanded and applied current, applied tip force
    rows = np.full((n + 1, 27), np.nan)
    currents = np.zeros((n + 1, 3))  # the commanded currents (A), for the compute delay

    def compute(k: int) -> np.ndarray:
        """Tick k's reading, force and currents; returns the applied currents (A)."""
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, None, tip_id)
        q = joints.pose(data)
        if resolution is not None:
            counts = np.floor((q - q0) / resolution + 0.5)
            reading = q0 + counts * resolution
        else:
            counts, reading = np.zeros(3), q
        x_read[k] = phantom.PAPER_TO_WORLD @ phantom.forward_kinematics(reading, p) - x0
        j = k - lag[k]
        force = -k_spring * x_read[j] if 0 <= j <= k else np.zeros(3)
        jac = phantom.PAPER_TO_WORLD @ phantom.jacobian(reading, p)
        currents[k] = (jac.T @ force) / ratio_kt
        c = k - d_c
        applied = np.clip(currents[c], lo, hi) if c >= 0 else np.zeros(3)
        row = rows[k]
        row[0:3], row[3:6] = data.site_xpos[tip_id], jacp @ data.qvel
        row[6:9], row[9:12] = force, applied * ratio_kt
        row[12:15], row[15:18], row[18:21], row[21:24] = q, counts, currents[k], applied
        row[24:27] = np.linalg.solve(jac.T, applied * ratio_kt)  # the tip force the applied torques exert
        return applied

    def steps(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            data.ctrl[motors] = compute(k)
            data.ctrl[op] = fh[k] * d
            for _ in range(sub):
                mujoco.mj_step(model, data)

    def finish(k: int) -> None:
        compute(k)

    def block(k0: int, k1: int) -> dict[str, np.ndarray]:
        r = rows[k0:k1]
        tip = r[:, 0:3]
        return {"t": t[k0:k1], "x_device": tip - x0, "v_device": r[:, 3:6], "f_operator": np.outer(fh[k0:k1], d),
                "f_wall": -r[:, 6:9], "tau": tau_t[k0:k1], "joint_angles": r[:, 12:15],
                "joint_torque_remote": r[:, 9:12], "joint_counts": r[:, 15:18], "motor_current": r[:, 21:24],
                "v_estimate": r[:, 3:6], "f_command": r[:, 6:9], "f_applied": r[:, 24:27]}

    def bound(k0: int, k1: int) -> tuple[str | None, int]:
        k1 = min(k1, n + 1)
        distance = np.zeros((k1, 1))
        distance[k0:k1, 0] = np.linalg.norm(rows[k0:k1, 0:3] - x0, axis=1)
        return _check_bound(distance, k0, k1, device.position_bound, period)

    checked = _mujoco_warnings.checked(data, rows, bound)
    stopped, last, simulated, wall_time = drive(n, steps, finish, checked, block, on_block)
    trace = block(0, last + 1)
    return DeviceRun({key: np.array(v, copy=True) for key, v in trace.items()}, stopped, plan, wall_time,
                     steps=simulated * sub)
