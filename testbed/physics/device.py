"""The device loop: the MuJoCo slider of ``assets/mjcf/haptic_slider.xml`` against a remote wall behind MuJoCo's
native actuator delay buffer, stepped at the control rate and sampled into arrays.

Equation of motion simulated: m x'' = F_h(t) - b x' - F_e(t - tau(t)), with F_e = k x (linear spring, the paper's
remote environment) or F_e = max(0, k (x - x_wall) + c x') while x > x_wall (a unilateral stiff wall).

The physics step rule (why the physics can run faster than the 1 kHz control rate): MuJoCo writes the wall
command into the buffer after each step and reads it at ``time - delay`` inside every RK4 stage, interpolated
by a cubic through the neighbouring samples. A stage at t + h reads t + h - tau, which must lie at least two
samples behind the newest one (written at t - h) for the cubic to interpolate rather than extrapolate. So the
physics step h = control_dt / substeps is the largest that makes the shortest positive delay span three steps:
substeps = ceil(3 control_dt / tau_min). With this rule the trace matches the exact solution of the delayed
equation to ~1e-10 m for every constant delay (see tests/test_exactness.py). With no delay at all the linear
spring is an affine bias actuator, force = k x inside every stage: an ordinary ODE, integrated by RK4 at 1 kHz.

At a constant delay with a piecewise-constant operator force the spring's loop steps MuJoCo in chunks of up to
floor(tau / h) - 3 physics steps per ``mj_step`` call and writes the chunk's commands k x into the buffer after it,
from the x sensor's own history (``_spring_chunks``): no step of a chunk reads a sample written inside it, so the
buffer, and the run, are bit for bit those of a loop writing k x before every step (``tests/test_device.py``).

Under packets (``delay.kind = "network"``, ``"trace"``) the buffer is not read: the remote side samples its force
once a period and the sample the receiver holds is written as the wall command at every physics step, so every RK4
stage reads it and the period needs one physics step (``plan_network``, ``held_samples``, ``_held_stepper``).
"""

from __future__ import annotations

import bisect
import copy
import dataclasses
import math
import threading
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics import mujoco_warnings as _mujoco_warnings
from testbed.physics.haptic import DeviceSpec, DeviceState
from testbed.physics.inputs import OperatorInput
from testbed.physics.plant import ImpedanceParams
from testbed.physics.profiles import DelayProfile
from testbed.physics.servo import Gains, ServoConfig, ServoLoop, VirtualWall, lags
from testbed.store.provenance import package_file

#: shortest delay, in physics steps, that the cubic read of the buffer resolves exactly (see module docstring)
SAMPLES_PER_DELAY = 3
#: substeps are capped here (h >= control_dt / MAX_SUBSTEPS); shorter delays are then flagged as not resolved
MAX_SUBSTEPS = 64
INTERPOLATIONS = schema.INTERPOLATIONS
#: the scene's sensors, in the column order of the loop's sample rows
SENSORS = ("x", "v", "f_operator", "f_wall")


def scene_path(name: str = "haptic_slider.xml") -> Path:
    """Path of an MJCF scene: installed package data, or ``assets/mjcf/`` of a source checkout."""
    path = package_file("testbed.mjcf", "assets/mjcf", name)
    if path is None:
        raise ConfigError(f"scene {name!r}: not found in the package data nor in assets/mjcf")
    return path


def one_line(err: BaseException) -> str:
    """An exception's message on one line (MuJoCo's compiler messages span several)."""
    return " ".join(str(err).split()) or type(err).__name__


def read_mjcf(path: str, refuse: Callable[[str, str], ConfigError], what: str = "MJCF file") -> mujoco.MjSpec:
    """An MJCF file as an mjSpec, or ``refuse(path, reason)`` raised with MuJoCo's own message on one line (the
    caller's ConfigError names its key: ``[remote] scene``, ``[device] model``)."""
    try:
        return mujoco.MjSpec.from_file(path)
    except Exception as err:  # noqa: BLE001 - MuJoCo's own message, on one line
        raise refuse(path, f"not a valid {what}: {one_line(err)}") from None


@dataclass(frozen=True)
class Environment:
    """The remote environment: ``spring`` (F_e = k x, bilateral) or ``wall`` (unilateral at x_wall, m, with
    optional contact damping, N s/m; the wall pushes, never pulls)."""

    kind: str = "spring"
    x_wall: float = 0.0
    damping: float = 0.0
    k: float | None = None
    normal: tuple[float, ...] | None = None  # a three-axis device's plane (``testbed.physics.device3``)

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.ENVIRONMENT)

    def virtual_wall(self, params: ImpedanceParams) -> VirtualWall | None:
        """The wall a sampled device renders (kind = virtual_wall: k, or the plant's k, N/m; the damper B on the
        estimated velocity, N s/m; x_wall, m), else None."""
        if self.kind != "virtual_wall":
            return None
        return VirtualWall(float(params.k if self.k is None else self.k), float(self.damping), float(self.x_wall))


@dataclass(frozen=True)
class DeviceConfig:
    """How the device is simulated.

    control_dt: control and recording period, s (1 kHz by default).
    substeps: physics steps per control step, or "auto" for the rule of the module docstring.
    interp: how the buffer is read between samples: "cubic" (exact), "linear" or "zoh".
    buffer_capacity: the longest delay the buffer serves, s; default: the delay profile's maximum.
    position_bound: |x| beyond which a run stops cleanly (m): an unstable loop is not integrated to overflow.
    """

    control_dt: float = 1e-3
    substeps: int | str = "auto"
    interp: str = "cubic"
    buffer_capacity: float | None = None
    position_bound: float = 1.0
    sampled: bool = False
    encoder: float = 0.0
    velocity: str = "exact"
    velocity_cutoff: float = 0.0
    force_limit: float = 0.0
    coulomb: float = 0.0
    compute_delay: int = 0
    backend: str = "mujoco"  # what ``testbed live`` drives (``testbed.live.devices``); a simulated run ignores it
    model: str = "slider"  # the device (``testbed.physics.device3`` for the three-axis ones)
    direction: tuple[float, ...] = (1.0, 0.0, 0.0)
    pose: tuple[float, ...] = (0.0, 0.0, 0.0)
    joint_encoders: bool = False

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.DEVICE)

    def servo(self, environment: Environment | None = None) -> ServoConfig | None:
        """The servo loop this device runs (``testbed.physics.servo``), or None for the ideal device: the device
        is sampled when ``sampled`` is set, a servo key departs from its default, or ``environment`` is a
        virtual wall (which only a servo renders)."""
        config = ServoConfig(self.control_dt, self.encoder, self.velocity, self.velocity_cutoff, self.force_limit,
                             self.coulomb, int(self.compute_delay))
        wall = environment is not None and environment.kind == "virtual_wall"
        if self.sampled or wall or config != ServoConfig(self.control_dt):
            return config
        return None


@dataclass(frozen=True)
class PhysicsPlan:
    """The physics step chosen for a run and the delay buffer that serves it.

    substeps: physics steps per control step; dt: physics step, s; delayed: the wall force goes through the
    buffer (False only for the undelayed spring); nsample: buffer slots; capacity: longest delay served, s;
    resolved: every delay of the profile spans >= 3 physics steps (or there is none), so the buffer read is
    exact; rule: the rule in words, for summaries.
    """

    substeps: int
    dt: float
    delayed: bool
    nsample: int
    capacity: float
    resolved: bool
    rule: str
    network: bool = False


def plan_physics(profile: DelayProfile, environment: Environment, device: DeviceConfig,
                 params: ImpedanceParams | None = None) -> PhysicsPlan:
    """Choose the physics step and buffer for a delay profile (module docstring: why). params: the handle's
    (m, b), which set the physics step of a sampled device (``servo_substeps``; default: the plant's defaults)."""
    network = bool(getattr(profile, "network", False))
    if device.servo(environment) is None:
        if network:
            return plan_network(profile, environment, device)
        return plan_delays(float(profile.lo), float(profile.hi), environment, device)
    check_sampled(profile, environment, device)
    least = 0
    if device.substeps == "auto":
        least = servo_substeps(params if params is not None else ImpedanceParams(), device)
    fixed = dataclasses.replace(device, substeps=least) if least else device
    if environment.kind == "virtual_wall":
        return plan_virtual_wall(profile, fixed)
    if network:
        return plan_network(profile, environment, fixed)
    # the spring's buffer may need more (the shortest delay spans three physics steps): the larger rule
    return plan_delays(float(profile.lo), float(profile.hi), environment, device, least=least)


#: the time constant of a sampled device's Coulomb friction constraint, in physics steps (``device_spec``)
FRICTION_STEPS = 4
#: the sampled device's physics step: h (b / m) at most this (``servo_substeps``)
SERVO_STEP = 0.025


def servo_substeps(params: ImpedanceParams, device: DeviceConfig) -> int:
    """Physics steps per servo period of a sampled device: between two ticks the handle is linear under a held
    force, and RK4 integrates it to a global error of order (h b / m)^4 of the motion, so h b / m <= 0.025 keeps
    it below 4e-7 relative (measured 2e-7 against the exact sampled solution): ceil(40 (b / m) T), at least 1,
    capped at ``MAX_SUBSTEPS``; with b = 0 the held force's motion is a parabola, which RK4 integrates exactly."""
    need = math.ceil(params.b / params.m * device.control_dt / SERVO_STEP * (1 - 1e-9))
    return min(max(1, need), MAX_SUBSTEPS)


def check_sampled(profile: DelayProfile, environment: Environment, device: DeviceConfig) -> None:
    """What the sampled device does not run, refused in one line naming the key: a contact wall (the sampled device
    renders its wall itself: ``virtual_wall``), a deadband (its packets are decided as the loop runs), and packets
    other than one a servo period (the servo reads one remote sample, or sends one reading, per period)."""
    if environment.kind == "wall":
        raise ConfigError("the sampled device renders a wall itself: use kind = 'virtual_wall' (its k, damping, "
                          "x_wall)", key="environment.kind", value="wall")
    if not getattr(profile, "network", False):
        return
    if getattr(profile, "decided_by_run", False):
        raise ConfigError("a deadband decides its packets as the loop runs: not on the sampled device yet",
                          key="delay.deadband")
    period = getattr(profile, "period", None)
    if period is not None and abs(period - device.control_dt) > 1e-12 * device.control_dt:
        raise ConfigError(f"the sampled device sends and reads one sample a servo period (control_dt = "
                          f"{device.control_dt:g} s)", key="delay.period", value=period)


def plan_virtual_wall(profile: DelayProfile, device: DeviceConfig) -> PhysicsPlan:
    """The physics step of a wall the sampled device renders itself: no buffer (the servo keeps its readings and
    uses the one the delay makes current), the force held over the servo period (``device.substeps``, which
    ``plan_physics`` resolves from "auto" by ``servo_substeps``). Under packets the readings travel one per servo
    period."""
    network = bool(getattr(profile, "network", False))
    substeps = int(device.substeps)  # resolved from "auto" by plan_physics (servo_substeps)
    rule = (f"sampled device, virtual wall: substeps = {substeps} per servo period (the force held over the "
            "period; h b / m <= 0.025 unless set), no buffer")
    return PhysicsPlan(substeps, device.control_dt / substeps, False, 0, 0.0, True, rule, network=network)


#: an arrival is applied from a physics step on; MuJoCo reads a delay buffer in each RK4 stage over [t, t + h], so
#: a held sample read through a buffer must fill at least two of its slots: a packet period read that way (the
#: bilateral loop's channels) spans at least this many physics steps
STEPS_PER_PERIOD = 2
#: the device loop writes the held sample as the wall command itself (``held_samples``): every RK4 stage of a step
#: reads it, and a packet period spans at least this many physics steps
HELD_STEPS_PER_PERIOD = 1


def network_substeps(period: float, device: DeviceConfig, least: int = STEPS_PER_PERIOD) -> int:
    """Physics steps per control step for packets sent every ``period`` s: ``device.substeps``, or for "auto" the
    fewest that make the period a whole number of physics steps, at least ``least`` of them (``STEPS_PER_PERIOD``
    for a sample read through MuJoCo's buffer, ``HELD_STEPS_PER_PERIOD`` for one written as the command;
    ConfigError naming ``delay.period`` when no physics step up to ``MAX_SUBSTEPS`` per control step does)."""
    dt = device.control_dt
    steps = f"{least} physics step" + ("s" if least > 1 else "")
    why = ("MuJoCo's buffer must hold each sample over every RK4 stage of a step" if least > 1 else
           "the remote side samples at its physics steps")

    def fits(substeps: int) -> bool:
        ratio = period * substeps / dt
        return ratio >= least * (1 - 1e-9) and abs(ratio - round(ratio)) <= 1e-6 * max(ratio, 1.0)

    if device.substeps != "auto":
        substeps = int(device.substeps)
        h = dt / substeps
        if period < least * h * (1 - 1e-9):
            raise ConfigError(f"below {steps} (device.substeps = {substeps}: h = {h:g} s): {why}; use more "
                              "substeps or 'auto'", key="delay.period", value=period)
        if not fits(substeps):
            raise ConfigError(f"not a whole number of physics steps h = {h:g} s (device.substeps = {substeps}): the "
                              "remote side samples at its physics steps", key="delay.period", value=period)
        return substeps
    low = max(1, math.ceil(least * dt / period * (1 - 1e-9)))
    for substeps in range(low, MAX_SUBSTEPS + 1):
        if fits(substeps):
            return substeps
    raise ConfigError(f"no physics step control_dt / s (s <= {MAX_SUBSTEPS}) makes it a whole number of at least "
                      f"{steps} (control_dt = {dt:g} s): below the physics step the device "
                      "can resolve, or not a multiple of one", key="delay.period", value=period)


def sampling_steps(profile, plan: PhysicsPlan, control_dt: float) -> int:
    """Physics steps between two samples of the remote side under a packet delay (its ``period`` over the
    physics step)."""
    period = profile.period if profile.period is not None else control_dt
    return round(period / plan.dt)


def network_delays(reception, step: float) -> np.ndarray:
    """The delay of a buffer at each physics step of a packet delay (s), so that every RK4 stage of the step
    reads exactly the held sample (the bilateral loop's channels; the device loop writes the held sample itself,
    ``held_samples``): a sample of time s* is in the buffer's slots [s*, s* + period), and the stages
    of the step at t read [t - d, t + h - d]; d = (t - s*) - h/2 reads [s* + h/2, s* + 3h/2], inside the slots. A
    sample of age 0 is read from the command itself (d = 0, the remote side wrote it at this step). Before the
    first arrival the reads fall on the buffer's initial samples at -2h .. -h (0 N): d = t + 3h/2."""
    age = reception.age()
    t = np.arange(len(age)) * step
    delays = np.where(age < step / 2, 0.0, age - step / 2)
    return np.where(reception.held >= 0, delays, t + 1.5 * step)


def held_reach(profile, step: float, steps: int) -> float:
    """How far back (s) a packet delay's buffer is read over physics steps 0..steps of ``step`` s: the oldest read
    of ``network_delays`` plus two steps (the slots a held sample fills)."""
    return float(network_delays(profile.reception(step, steps), step).max()) + 2 * step


def held_samples(reception, every: int) -> np.ndarray:
    """Which of the remote side's samples the device holds at each physics step of a packet delay (int64): j for
    the sample taken at physics step j * every (its send stamp over the sampling period every * h), -1 before the
    first arrival (no remote force)."""
    index = np.rint(reception.held_stamp() / (every * reception.step)).astype(np.int64)
    return np.where(reception.held >= 0, index, -1)


def plan_network(profile, environment: Environment, device: DeviceConfig) -> PhysicsPlan:
    """The physics step for a packet delay (``delay.kind = "network"`` or ``"trace"``), from ``network_substeps``
    at ``HELD_STEPS_PER_PERIOD``: the loop writes the held sample as the wall command (no buffer is read, so
    ``device.buffer_capacity`` and ``device.interp`` do not apply; the wall's buffer is a one-slot history)."""
    period = float(profile.period if profile.period is not None else device.control_dt)
    horizon = profile._horizon()
    if period > horizon * (1 + 1e-9):
        raise ConfigError(f"above the run ({horizon:g} s): not one packet would be sent after the first",
                          key="delay.period", value=period)
    substeps = network_substeps(period, device, HELD_STEPS_PER_PERIOD)
    h = device.control_dt / substeps
    rule = (f"packets every {period:g} s: substeps = {substeps} (the period a whole number of physics steps), the "
            "held sample written as the wall command")
    if getattr(profile, "decided_by_run", False):
        rule += "; a deadband decides the packets as the loop runs"
    return PhysicsPlan(substeps, h, True, 0, 0.0, True, rule, network=True)


def plan_delays(lo: float, hi: float, environment: Environment, device: DeviceConfig,
                least: int = 0) -> PhysicsPlan:
    """Choose the physics step and buffer for delays in [lo, hi] (s). least: a sampled device's own physics-step
    rule (``servo_substeps``; 0: none), taken where "auto" would choose as many substeps or fewer."""
    if device.buffer_capacity is not None and hi > device.buffer_capacity * (1 + 1e-12):
        raise ConfigError(
            f"delay: the profile reaches {hi:g} s, above device.buffer_capacity = {device.buffer_capacity:g} s"
        )
    undelayed_spring = hi == 0.0 and environment.kind == "spring"
    if device.substeps != "auto":
        substeps, rule = int(device.substeps), f"substeps = {device.substeps} (set by the experiment)"
    elif undelayed_spring:
        substeps, rule = 1, "no delay: continuous spring (affine actuator), one RK4 step per control step"
    elif lo > 0:
        need = math.ceil(SAMPLES_PER_DELAY * device.control_dt / lo * (1 - 1e-9))
        substeps = min(max(1, need), MAX_SUBSTEPS)
        rule = f"substeps = ceil(3 control_dt / tau_min) = {need}" + (
            f", capped at {MAX_SUBSTEPS}" if need > MAX_SUBSTEPS else ""
        )
    else:
        substeps = 1
        rule = "the delay reaches 0: read from the current command (zero-order hold), one step per control step"
    if device.substeps == "auto" and least and least >= substeps:
        substeps, rule = least, f"substeps = {least} (the sampled device's rule: h b / m <= 0.025)"
    dt = device.control_dt / substeps
    capacity = device.buffer_capacity if device.buffer_capacity is not None else hi
    nsample = 0 if undelayed_spring else math.ceil(capacity / dt * (1 - 1e-12)) + SAMPLES_PER_DELAY
    resolved = undelayed_spring or lo >= SAMPLES_PER_DELAY * dt * (1 - 1e-9)
    return PhysicsPlan(substeps, dt, not undelayed_spring, nsample, capacity, bool(resolved), rule)


#: the actuators a local controller adds to the scene (through mjSpec, only when a run has a controller):
#: ``motor``, the controller's force u on the handle (N), and for controllers that need it ``energy``, a
#: force-free actuator whose command is the remote side's energy sample, delayed like the wall force
CONTROL_ACTUATORS = ("motor", "energy")


class _DataPool(threading.local):
    """Each thread's model and MjData of its finished runs, one pair per compiled scene (at most ``SCENES``): a run
    of a scene that this thread has run before takes the last pair back, its delays set again and its data reset by
    ``mj_resetData``, which is what MjData's constructor does after its allocation (state, history buffers,
    warning counters: the same bits as a new one, checked in the tests). The model is the run's copy of the
    compiled scene, of which a run changes only the delays (``_fresh_model`` sets them): 3 us instead of 0.33 ms
    for the copy and 0.5 ms for allocating the delay and sensor histories, 0.6 % of a 20 s run and 6 % of a 1.5 s
    run that repeats a scene (a sweep over the input or the seed). Per thread, so that concurrent runs never share
    one; a run that raises gives nothing back."""

    SCENES = 8

    def __init__(self) -> None:
        self.free: dict[int, tuple[mujoco.MjModel, mujoco.MjModel, mujoco.MjData]] = {}

    def take(self, compiled: mujoco.MjModel, plan: PhysicsPlan, tau0: float,
             control: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """A model of ``compiled`` with the run's first delay (``_fresh_model``) and its MjData in MuJoCo's initial
        state."""
        kept = self.free.pop(id(compiled), None)
        if kept is None or kept[0] is not compiled:
            model = _fresh_model(compiled, plan, tau0, control)
            return model, mujoco.MjData(model)
        _, model, data = kept
        _set_delays(model, plan, tau0, control)
        mujoco.mj_resetData(model, data)
        return model, data

    def give(self, compiled: mujoco.MjModel, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """A finished run's model and MjData, kept for the next run of ``compiled`` in this thread."""
        self.free.pop(id(compiled), None)
        self.free[id(compiled)] = (compiled, model, data)  # the newest last: the oldest scene goes first
        while len(self.free) > self.SCENES:
            del self.free[next(iter(self.free))]


_DATA = _DataPool()


@lru_cache(maxsize=64)
def _compiled(params: ImpedanceParams, environment: Environment, plan: PhysicsPlan, interp: str,
              record_steps: int, control: int = 0, servo: ServoConfig | None = None) -> mujoco.MjModel:
    return device_spec(params, environment, plan, interp, record_steps, control, servo).compile()


def device_spec(params: ImpedanceParams, environment: Environment, plan: PhysicsPlan, interp: str,
                record_steps: int = 0, control: int = 0, servo: ServoConfig | None = None) -> mujoco.MjSpec:
    """The device scene as an mjSpec with the experiment's parameters (``build_model`` compiles it; the bilateral
    loop attaches its remote scene to it first). servo: a sampled device (``testbed.physics.servo``): the joint's
    Coulomb friction (``frictionloss``), the motor's force range, and the wall actuator only a channel (force-free:
    the servo reads its delayed command and applies the held sample through the motor)."""
    spec = mujoco.MjSpec.from_file(str(scene_path()))
    for name in CONTROL_ACTUATORS[:control]:  # after the scene's own: ctrl[0], ctrl[1] stay operator, wall
        act = spec.add_actuator(name=name, target="slide", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gear[0] = 1.0
        if name == "energy":  # no force; its command travels through the same delay buffer as the wall's
            act.gainprm[0] = 0.0
            if plan.delayed:
                act.nsample, act.delay = max(plan.nsample, 1), plan.capacity
                act.interp = INTERPOLATIONS.index("zoh")  # a counter: never interpolated past its samples
    for name in SENSORS:  # MuJoCo records the sensors of the last record_steps physics steps in mjData.history
        spec.sensor(name).nsample = max(int(record_steps), 0)
    spec.option.timestep = plan.dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    handle = spec.body("handle")
    handle.mass = params.m
    spec.joint("slide").damping = [params.b, 0.0, 0.0]  # linear viscous damping only
    spec.body("wall").pos = [environment.x_wall, 0.0, 0.0]
    wall = spec.actuator("wall")
    if environment.kind == "wall":
        # A wall pushes, never pulls: the delayed read of the buffer interpolates the force samples (a cubic
        # through four of them) and rings below zero by a hair where contact begins or ends, so MuJoCo clamps the
        # actuator's force after the delayed read (forcerange applies to the force the read produced).
        wall.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        wall.forcerange = [0.0, np.inf]
    if servo is not None:
        joint = spec.joint("slide")
        joint.frictionloss = servo.coulomb
        if servo.coulomb > 0.0:
            # MuJoCo's friction is a soft constraint: with its default impedance (0.9-0.95) and time constant
            # (0.02 s) a handle pushed by less than f_c creeps at ~1e-3 m/s per N; an impedance near 1 and a time
            # constant of 4 physics steps (MuJoCo asks for >= 2) make it stick: ~1e-7 m/s per N (measured)
            joint.solref_friction = [FRICTION_STEPS * plan.dt, 1.0]
            joint.solimp_friction = [0.9999, 0.9999, 0.001, 0.5, 2.0]
        if servo.force_limit > 0.0 and control > 0:
            motor = spec.actuator("motor")
            motor.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            motor.forcerange = [-servo.force_limit, servo.force_limit]
    if plan.delayed:
        wall.nsample = max(plan.nsample, 1)
        wall.delay = plan.capacity  # set per run (and per step when it varies) on model.actuator_delay
        wall.interp = INTERPOLATIONS.index(interp)
        if servo is not None:
            wall.gainprm[0] = 0.0  # a channel: the servo reads it and holds the sample
    elif servo is not None:  # the servo computes the force (a virtual wall, or k x at the tick): no actuator
        wall.nsample, wall.delay = 0, 0.0
        wall.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        wall.gainprm[0] = 0.0
    else:
        # F_e = gain * ctrl + bias0 + bias1 * length; length = gear * x = -x, so bias1 = -k gives F_e = k x
        wall.nsample = 0
        wall.delay = 0.0
        wall.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        wall.gainprm[0] = 0.0
        wall.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        wall.biasprm[:3] = [0.0, -params.k, 0.0]
    return spec


def loop_scene(params: ImpedanceParams, environment: Environment, device: DeviceConfig, plan: PhysicsPlan,
               duration: float, plain: bool = True) -> mujoco.MjModel:
    """The compiled scene ``simulate`` compiles for these settings, from the compile cache (read it, do not edit it:
    ``build_model`` copies), so that a reader of the scene (the recording's 3D view) gets the loop's own model
    rather than a second compile: the sampled device's (its motor and servo settings), else the ideal device's
    without a controller (``plain``: its sensor history for ``duration`` s) or bare (a loop with a controller adds
    its actuators; its geometry is the same)."""
    servo = device.servo(environment)
    if servo is not None:
        return _compiled(params, environment, plan, device.interp, 0, 1, servo)
    n = round(duration / device.control_dt)
    return _compiled(params, environment, plan, "zoh" if plan.network else device.interp,
                     min(BLOCK, n) * plan.substeps if plain else 0, 0, None)  # every argument, as build_model's


def build_model(params: ImpedanceParams, environment: Environment, plan: PhysicsPlan, *,
                interp: str = "cubic", tau0: float = 0.0, record_steps: int = 0, control: int = 0,
                servo: ServoConfig | None = None) -> mujoco.MjModel:
    """Compile the device scene with the experiment's parameters (a fresh copy: callers may edit its fields).

    record_steps: how many physics steps of sensor samples MuJoCo keeps in its history buffers (0: none).
    control: how many of ``CONTROL_ACTUATORS`` to add (0: none, the scene as it is; 1: the motor; 2: both).
    servo: a sampled device's settings (``device_spec``).
    """
    return _fresh_model(_compiled(params, environment, plan, interp, int(record_steps), int(control), servo), plan,
                        tau0, control)


def _fresh_model(compiled: mujoco.MjModel, plan: PhysicsPlan, tau0: float, control: int) -> mujoco.MjModel:
    """A copy of a compiled scene with the run's first delay (s) in its delayed actuators."""
    model = copy.copy(compiled)
    _set_delays(model, plan, tau0, control)
    return model


def _set_delays(model: mujoco.MjModel, plan: PhysicsPlan, tau0: float, control: int) -> None:
    """The run's first delay (s) in the model's delayed actuators (the wall's, and the energy channel's)."""
    if plan.delayed:
        model.actuator_delay[model.actuator("wall").id] = tau0
        if control > 1:
            model.actuator_delay[model.actuator("energy").id] = tau0


@dataclass(frozen=True)
class LinearControl:
    """A linear local controller, u_k = -kx[k] x_k - kv[k] v_k + kf[k] F_h,k (N), gains per control instant
    (N/m, N s/m, 1), e.g. scheduled by tau_hat; held over each control step like every command."""

    kx: np.ndarray
    kv: np.ndarray
    kf: np.ndarray


@dataclass(frozen=True)
class ScheduledControl:
    """A linear local controller whose gains are scheduled while the loop runs, for a delay that is not known
    before it (a deadband's packets): ``gains(k, age) -> (kx, kv, kf)`` at control instant k, given the age of the
    held sample there (s, the device's receiver's), and u_k = -kx x_k - kv v_k + kf F_h,k (N), held over the
    step like ``LinearControl``."""

    gains: Callable[[int, float], tuple[float, float, float]]


class StepControl(Protocol):
    """A local controller evaluated in Python every control step.

    ``energy``: the controller has a remote side. ``remote(x, v, force) -> (f_e, sample)`` is called every
    physics step at the remote side with the handle's position (m) and velocity (m/s), which reach it undelayed,
    and ``force(x_r, v_r)``, the environment's force law (N) at a remote contact point; it returns the force the
    environment produces (N, written into the wall's delay buffer; ``force(x, v)`` unless the remote side moves
    its contact point) and a value sent back with it (e.g. the remote energy, J), which reaches the device
    through the same delay (read zero-order-held: a counter is never interpolated past a sample it has).
    ``__call__(k, x, v, f_h, f_delayed, e_delayed) -> u`` at control instant k: measured position (m) and
    velocity (m/s), operator force (N), the delayed remote force that is acting now (N) and the delayed remote
    value (0 without a remote side); returns the motor force u (N), held over the step.
    """

    energy: bool

    def remote(self, x: float, v: float,
               force: Callable[[float, float], float]) -> tuple[float, float]: ...

    def __call__(self, k: int, x: float, v: float, f_h: float, f_delayed: float, e_delayed: float) -> float: ...


@dataclass(frozen=True)
class DeviceRun:
    """What one device run produced.

    trace: ``t`` (s), ``x_device`` (m), ``v_device`` (m/s), ``f_operator`` (N), ``f_wall`` (N, F_e as it reaches
    the handle, i.e. delayed), ``tau`` (s, the delay applied at each control instant); all sampled at the
    control instants 0, dt, ..., up to the end or the stop.
    stopped: None if the run completed, else why it stopped; plan: the physics plan; wall_time: s of stepping.
    """

    trace: dict[str, np.ndarray]
    stopped: str | None
    plan: PhysicsPlan
    wall_time: float
    steps: int = 0
    link: Any = None  # a deadband's link (``profiles.LiveLink``): its ``decided()`` profile holds the run's packets


def control_times(duration: float, control_dt: float) -> np.ndarray:
    """Control instants 0, dt, ..., n dt with n = round(duration / dt) (s)."""
    n = int(round(duration / control_dt))
    if n < 1:
        raise ConfigError(f"run.duration = {duration!r}: shorter than one control step ({control_dt:g} s)")
    return np.arange(n + 1) * control_dt


def simulate(params: ImpedanceParams, environment: Environment, device: DeviceConfig, profile: DelayProfile,
             operator: OperatorInput, duration: float, *,
             on_block: Callable[[dict[str, np.ndarray]], None] | None = None,
             controller: LinearControl | ScheduledControl | StepControl | None = None, live=None) -> DeviceRun:
    """Run the device loop for ``duration`` seconds and return its trace (see ``DeviceRun``).

    on_block(trace_slice) is called with each block of ``BLOCK`` control steps as it completes (the same keys as
    the trace), so that a recording can be written while the loop runs.
    controller: a local controller on the device side (``LinearControl`` or a ``StepControl``): the scene gets
    the ``motor`` actuator, the controller's force is computed at every control instant from what the device
    measures and held over the step, and the trace gains ``u_control`` (N). None: the loop of old, untouched.
    live: for a packet delay with a deadband, the ``profiles.LiveLink`` the loop decides (default: a new one,
    ``profile.live``); given, the caller reads what was sent as the loop runs (the recording's blocks).
    """
    servo = device.servo(environment)
    if servo is not None:
        return _simulate_servo(params, environment, device, servo, profile, operator, duration, on_block,
                               controller)
    plan = plan_physics(profile, environment, device)
    if not plan.delayed and getattr(controller, "energy", False):
        # a remote side writes the environment's force itself (at its own contact point): no affine shortcut,
        # the zero delay is served by the buffer (read of the current command)
        plan = dataclasses.replace(plan, delayed=True, nsample=SAMPLES_PER_DELAY,
                                   rule=plan.rule + "; served by the buffer at delay 0 (the controller has a "
                                   "remote side)")
    t = control_times(duration, device.control_dt)
    n = len(t) - 1
    sub = plan.substeps
    fh = operator.sample(t, device.control_dt)
    every = None  # packets: the remote side samples its force every this many physics steps
    link = None  # a deadband's link, decided as the loop runs (``profiles.LiveLink``)
    source = None  # packets known before the run: the sample held at each physics step (``held_samples``)
    taus_phys = np.zeros(1)  # packets: the wall's buffer is not read (delay 0: the command itself)
    if plan.network:
        packets: Any = profile  # a packet kind (``Network`` or ``Trace``)
        every = sampling_steps(packets, plan, device.control_dt)
        if packets.decided_by_run:
            link = live if live is not None else packets.live(plan.dt, n * sub, every)
        else:
            source = held_samples(packets.reception(plan.dt, n * sub), every).tolist()
    else:
        # MuJoCo holds actuator_delay over a physics step (all its RK4 stages): set it to the profile's value at
        # the step's midpoint, which makes the hold second-order accurate for a smoothly varying delay. A delay
        # drawn per control step has the same value at the midpoint as at the start.
        taus_phys = profile.sample((np.arange(n * sub + 1) + 0.5) * plan.dt, device.control_dt)
    # the delay at the control instants, as recorded (a deadband's: the link's ages, filled block by block)
    tau_t = profile.sample(t, device.control_dt) if link is None else np.zeros(n + 1)
    control = 0 if controller is None else 2 if getattr(controller, "energy", False) else 1
    compiled = _compiled(params, environment, plan, "zoh" if plan.network else device.interp, min(BLOCK, n) * sub,
                         control, None)
    model, data = _DATA.take(compiled, plan, float(taus_phys[0]), control)
    rows = np.empty((n + 1, len(SENSORS)))
    history = _SensorHistory(model, data, sub)
    u = None
    varying = None if profile.constant or plan.network else taus_phys.tolist()
    if controller is None:
        if every is not None:
            steps, finish = _held_stepper(model, data, params, environment, plan, fh.tolist(), every, source, link)
        else:
            steps, finish = _stepper(model, data, params, environment, plan, fh, varying)
    else:
        u = np.zeros(n + 1)
        if isinstance(controller, ScheduledControl) and link is None:
            raise ValueError("a ScheduledControl schedules its gains by a deadband's ages: the delay has none")
        steps, finish = _controlled_stepper(model, data, params, environment, plan, fh.tolist(), varying,
                                            controller, u, every, link, source)
    bound = device.position_bound

    def check(k0: int, k1: int) -> tuple[str | None, int]:
        if k1 <= n:
            history.read_into(rows, k0, k1)
        if link is not None:  # the ages the link held at the block's control instants
            for k in range(k0, min(k1, n + 1)):
                tau_t[k] = link.age(k * sub)
        return _check_bound(rows, k0, k1, bound, device.control_dt)

    def last_instant(n: int) -> None:
        finish(n)
        rows[n] = data.sensordata

    checked = _mujoco_warnings.checked(data, rows, check)  # MuJoCo's reset of a diverging run stops the loop
    stopped, last, simulated, wall_time = drive(n, steps, last_instant, checked,
                                                lambda k0, k1: _slice(t, rows, tau_t, k0, k1, u), on_block)
    trace = _slice(t, rows, tau_t, 0, last + 1, u)
    _DATA.give(compiled, model, data)
    return DeviceRun({k: v.copy() for k, v in trace.items()}, stopped, plan, wall_time, steps=simulated * sub,
                     link=link)


class MujocoSlider:
    """The simulated slider as a ``HapticDevice`` (``testbed.physics.haptic``): each ``tick(force)`` writes the
    operator's force of the tick and the servo's force on the ``motor`` actuator and advances one servo period
    (``plan.substeps`` RK4 steps; MuJoCo clamps the motor at its force range and applies the joint's Coulomb
    friction). With the paper's spring behind a delay (``spring``: k, N/m), the remote side writes k x of the
    true position into the wall's buffer at every physics step (and the step's delay, when it varies: ``taus``
    per physics step), and ``remote_force()`` reads it at the tick as the wall actuator would: k x(t - tau)."""

    def __init__(self, model, data, plan: PhysicsPlan, fh: Sequence[float], spec: DeviceSpec, *,
                 spring: float | None = None, taus: Sequence[float] | None = None) -> None:
        self.model, self.data, self.plan, self.spec = model, data, plan, spec
        self._fh, self._spring, self._taus = list(fh), spring, None if taus is None else list(taus)
        self._k = 0
        self._qpos, self._qvel, self._ctrl, self._delay = _views(model, data)
        self._motor, self._wall = model.actuator("motor").id, model.actuator("wall").id
        self._interp = int(model.actuator_history[self._wall][1]) if plan.delayed else 0
        self._scratch = np.zeros(1)

    def _state(self) -> DeviceState:
        return DeviceState(self.data.time, (self._qpos[0],), (self._qvel[0],))

    def open(self) -> DeviceState:
        self._k = 0
        self._ctrl[self._motor] = 0.0
        return self._state()

    def remote_force(self) -> float:
        """The remote spring's force reaching the handle now (N, towards -x): k x(t - tau), from the buffer."""
        assert self._spring is not None
        if not self.plan.delayed:
            return self._spring * self._qpos[0]
        if self._taus is not None:
            self._delay[self._wall] = self._taus[self._k * self.plan.substeps]
        return mujoco.mj_readCtrl(self.model, self.data, self._wall, self.data.time, self._scratch,
                                  self._interp).item()

    def tick(self, force: Sequence[float]) -> DeviceState:
        ctrl, qpos, k, sub = self._ctrl, self._qpos, self._k, self.plan.substeps
        ctrl[0] = self._fh[k]
        ctrl[self._motor] = force[0]
        step, model, data = mujoco.mj_step, self.model, self.data
        if self._spring is not None and self.plan.delayed:
            spring, wall, taus, delay = self._spring, self._wall, self._taus, self._delay
            for i in range(k * sub, (k + 1) * sub):
                if taus is not None:
                    delay[wall] = taus[i]
                ctrl[wall] = spring * qpos[0]
                step(model, data)
        else:
            for _ in range(sub):
                step(model, data)
        self._k = k + 1
        return self._state()

    def close(self) -> None:
        self._ctrl[self._motor] = 0.0


def _servo_lags(profile, plan: PhysicsPlan, t: np.ndarray, device: DeviceConfig, n: int) -> np.ndarray:
    """Per tick, how many ticks old the reading (or the remote sample) the servo uses is: ceil(tau / T) of the
    profile's delay at the tick, or under packets the receiver's held sample (one a servo period; -1: none yet,
    written as a lag beyond the tick)."""
    if not plan.network:
        return lags(profile.sample(t, device.control_dt), device.control_dt)
    sub = plan.substeps
    held = held_samples(profile.reception(plan.dt, n * sub), sub)[::sub][: n + 1]
    ticks = np.arange(len(held))
    return np.where(held >= 0, ticks - held, ticks + 1)


def _simulate_servo(params: ImpedanceParams, environment: Environment, device: DeviceConfig, servo: ServoConfig,
                    profile: DelayProfile, operator: OperatorInput, duration: float, on_block, controller) -> DeviceRun:
    """``simulate`` on the sampled device: a ``ServoLoop`` over a ``MujocoSlider`` (``testbed.physics.servo``'s
    docstring: the order of a tick). A virtual wall is computed by the servo from its delayed readings; the paper's
    spring is the remote side's k x(t - tau) of the true position (MuJoCo's buffer), sampled at the tick and
    held; under packets the servo uses the sample the receiver holds (the remote side samples k x at the ticks).
    The trace gains ``encoder_count``, ``v_estimate``, ``f_command`` and ``f_applied`` (and ``u_control`` with a
    controller)."""
    if controller is not None and not isinstance(controller, LinearControl):
        raise ConfigError("the sampled device runs linear controllers (damping injection, the TP design's gains) on "
                          "its readings; a Python law or a deadband's schedule is not on the sampled device yet",
                          key="controller.kind")
    plan = plan_physics(profile, environment, device, params)
    t = control_times(duration, device.control_dt)
    n = len(t) - 1
    sub = plan.substeps
    fh = operator.sample(t, device.control_dt)
    wall = environment.virtual_wall(params)
    taus_phys = None
    if plan.delayed and not profile.constant:
        taus_phys = profile.sample((np.arange(n * sub + 1) + 0.5) * plan.dt, device.control_dt).tolist()
    tau_t = profile.sample(t, device.control_dt) if not plan.network else _packet_ages(profile, plan, n)
    tau0 = float(taus_phys[0]) if taus_phys is not None else float(profile.sample(t[:1], device.control_dt)[0])
    model = build_model(params, environment, plan, interp=device.interp, tau0=tau0 if plan.delayed else 0.0,
                        control=1, servo=servo)
    data = mujoco.MjData(model)
    spec = DeviceSpec("slider (MuJoCo)", 1, device.control_dt,
                      max_force=servo.force_limit if servo.force_limit > 0 else math.inf, damping=params.b)
    spring = None if wall is not None else float(params.k)
    slider = MujocoSlider(model, data, plan, fh.tolist(), spec, spring=spring if not plan.network else None,
                          taus=taus_phys)
    gains = None
    if isinstance(controller, LinearControl):
        gains = Gains(*(np.asarray(a, dtype=float).tolist() for a in (controller.kx, controller.kv, controller.kf)))
    lag = _servo_lags(profile, plan, t, device, n) if (wall is not None or plan.network) else None
    remote: Callable[[int], float] | None = None
    if wall is None:
        if plan.network:
            assert lag is not None
            lag_list, k_spring = lag.tolist(), float(params.k)

            def remote(k: int) -> float:  # the remote side's sample k x at the tick the receiver holds
                j = k - lag_list[k]
                return k_spring * float(loop.x[j]) if 0 <= j <= k else 0.0
        else:
            def remote(k: int) -> float:
                return slider.remote_force()
    wall_lag = lag.tolist() if wall is not None and lag is not None else None
    loop = ServoLoop(slider, servo, n, fh.tolist(), wall=wall, lag=wall_lag, remote=remote, gains=gains)
    rows = np.zeros((n + 1, len(SENSORS)))

    def check(k0: int, k1: int) -> tuple[str | None, int]:
        k1 = min(k1, n + 1)
        rows[k0:k1, 0], rows[k0:k1, 1] = loop.x[k0:k1], loop.v[k0:k1]
        rows[k0:k1, 2], rows[k0:k1, 3] = fh[k0:k1], loop.f_env[k0:k1]
        return _check_bound(rows, k0, k1, device.position_bound, device.control_dt)

    def block(k0: int, k1: int) -> dict[str, np.ndarray]:
        out = _slice(t, rows, tau_t, k0, k1, loop.u if gains is not None else None)
        out.update(encoder_count=loop.counts[k0:k1], v_estimate=loop.v_estimate[k0:k1],
                   f_command=loop.f_command[k0:k1], f_applied=loop.f_applied[k0:k1])
        return out

    checked = _mujoco_warnings.checked(data, rows, check)
    stopped, last, simulated, wall_time = drive(n, loop.run, loop.last, checked, block, on_block)
    slider.close()
    trace = block(0, last + 1)
    return DeviceRun({k: v.copy() for k, v in trace.items()}, stopped, plan, wall_time, steps=simulated * sub)


def _packet_ages(profile, plan: PhysicsPlan, n: int) -> np.ndarray:
    """The age of the sample the receiver holds at each tick (s; NaN before the first arrival)."""
    age = profile.reception(plan.dt, n * plan.substeps).age()
    return np.asarray(age, dtype=float)[:: plan.substeps][: n + 1]


#: control steps per block: the bound is checked after each, and each is handed on as one slice of the trace
BLOCK = 1000
#: blocks handed on together: the loop runs this many blocks, then hands them on one by one (the same blocks, in
#: the same order), so that what takes them (the surrogate, the recording, the controller's series) runs warm,
#: and the physics after it, rather than each evicting the other's working set every block (measured in
#: docs/benchmarks.md)
HAND_ON = 8


def drive(n: int, steps: Callable[[int, int], None], finish: Callable[[int], None],
          check: Callable[[int, int], tuple[str | None, int]], block: Callable[[int, int], dict[str, np.ndarray]],
          on_block: Callable[[dict[str, np.ndarray]], None] | None) -> tuple[str | None, int, int, float]:
    """Run a loop of n control steps in blocks of ``BLOCK``: steps(k0, k1) advances them, check(k0, k1) returns
    (why it stopped or None, last good instant) after each block, finish(n) prepares the last instant, and each
    block's ``block(k0, k1)`` trace slice goes to ``on_block`` once ``HAND_ON`` blocks are complete (the rest
    once the loop ends or stops; every block in order, each once). Returns (stopped, last, control steps
    simulated, wall time of the loop in s, without the hand-on after its end)."""
    stopped, last, sent, done, simulated = None, n, 0, 0, 0

    def hand_on(upto: int) -> int:
        assert on_block is not None  # called only with one
        for k in range(sent, upto, BLOCK):
            on_block(block(k, min(k + BLOCK, upto)))
        return upto

    start = _time.perf_counter()
    for k0 in range(0, n, BLOCK):
        k1 = min(k0 + BLOCK, n)
        steps(k0, k1)
        simulated = k1
        stopped, last = check(k0, k1)
        if stopped is not None:
            break
        done = k1
        if on_block is not None and done - sent >= HAND_ON * BLOCK:
            sent = hand_on(done)
    else:
        finish(n)
        stopped, last = check(n, n + 1)
    wall_time = _time.perf_counter() - start
    if on_block is not None:
        sent = hand_on(done)
        if last + 1 > sent:
            on_block(block(sent, last + 1))
    return stopped, last, simulated, wall_time


def _slice(t, rows, tau_t, k0: int, k1: int, u=None) -> dict[str, np.ndarray]:
    out = {"t": t[k0:k1], "x_device": rows[k0:k1, 0], "v_device": rows[k0:k1, 1],
           "f_operator": rows[k0:k1, 2], "f_wall": rows[k0:k1, 3], "tau": tau_t[k0:k1]}
    if u is not None:
        out["u_control"] = u[k0:k1]
    return out


def _check_bound(rows, k0: int, k1: int, bound: float, control_dt: float) -> tuple[str | None, int]:
    """(None, k1 - 1) if |x| < bound on rows k0..k1-1, else (why, the first row past the bound)."""
    x = rows[k0:k1, 0]
    if np.abs(x).max(initial=0.0) < bound:  # two NumPy calls after each block (a NaN makes the peak NaN: not <)
        return None, k1 - 1
    k = k0 + int(np.argmax(~(np.abs(x) < bound)))
    value = rows[k, 0]
    what = "not finite" if not math.isfinite(value) else f"|x| = {abs(value):.3g} m"
    return (f"stopped at t = {k * control_dt:.3f} s: {what} passed device.position_bound = {bound:g} m "
            "(the loop is unstable)"), k


class _SensorHistory:
    """Reads the device sensors at the control instants out of MuJoCo's own sensor history buffers.

    Each sensor keeps the last ``record_steps`` physics-step samples in ``mjData.history`` (written by MuJoCo
    in C, so the Python loop copies nothing per step); after a block, the block's samples are taken out in one
    vectorised read, one per control step (the first physics step of each), and their timestamps checked.
    """

    def __init__(self, model, data, substeps: int) -> None:
        self.data, self.sub = data, substeps
        self.slots = []
        for name in SENSORS:
            sensor = model.sensor(name).id
            nsample = int(model.sensor_history[sensor][0])
            adr = int(model.sensor_historyadr[sensor])
            self.slots.append((adr, nsample))
        self.dt = model.opt.timestep
        # MuJoCo keeps every sensor's ring (cursor, times, values) one after the other, as many samples each, and
        # writes them all each step: then one cursor serves all four, read through views made once (right after
        # a block of mj_step, every NumPy call runs cold, some 5-20 us each: a block's read is a few of them)
        nsample = self.slots[0][1]
        stride = 2 + 2 * nsample
        adr0 = self.slots[0][0]
        self.rings = None
        if all(adr == adr0 + i * stride and n == nsample for i, (adr, n) in enumerate(self.slots)):
            block: Any = np.asarray(data.history)[adr0:adr0 + len(self.slots) * stride].reshape(len(self.slots), stride)
            if np.shares_memory(block, data.history):  # views, not a copy
                self.rings = (memoryview(block[:, 1]), memoryview(block[0, 2:2 + nsample]), block[:, 2 + nsample:])

    def read_into(self, rows: np.ndarray, k0: int, k1: int) -> None:
        sub = self.sub
        count = (k1 - k0) * sub
        if self.rings is not None and count == self.slots[0][1]:  # a full block: the whole ring, oldest first
            cursors, times, values = self.rings
            cursor = cursors[0]
            if all(c == cursor for c in cursors):
                # the block's samples are ring slots (cursor + 1 + j sub) % nsample, j = 0 .. k1 - k0 - 1: the slots
                # of one residue mod sub, rotated to start at the oldest
                nsample, start = count, int(cursor) + 1
                every = values[:, start % sub::sub]  # k1 - k0 slots; the oldest at position (start % nsample) // sub
                oldest = (start % nsample) // sub
                split = k0 + (k1 - k0) - oldest
                rows[k0:split] = every[:, oldest:].T
                rows[split:k1] = every[:, :oldest].T
                first, last = times[start % nsample], times[(start - sub) % nsample]
                tol = 1e-3 * self.dt
                if abs(first - k0 * sub * self.dt) > tol or abs(last - (k1 - 1) * sub * self.dt) > tol:
                    raise RuntimeError("sensor history out of step with the loop: a bug in testbed.device")
                return
        history = self.data.history
        for col, (adr, nsample) in enumerate(self.slots):
            cursor = int(history[adr + 1])
            times = history[adr + 2: adr + 2 + nsample]
            values = history[adr + 2 + nsample: adr + 2 + 2 * nsample]
            order = (cursor + 1 + np.arange(nsample - count, nsample)) % nsample  # the block, oldest first
            rows[k0:k1, col] = values[order[::sub]]
            if col == 0:  # the block's first and last samples are those of instants k0 and k1 - 1
                first, last = times[order[0]], times[order[-sub]]
                tol = 1e-3 * self.dt
                if abs(first - k0 * sub * self.dt) > tol or abs(last - (k1 - 1) * sub * self.dt) > tol:
                    raise RuntimeError("sensor history out of step with the loop: a bug in testbed.device")


def _views(model, data) -> tuple[Any, Any, Any, Any]:
    """Memoryviews of what the loop reads and writes every physics step (qpos, qvel, ctrl, actuator_delay): the
    same doubles as MuJoCo's arrays, read as Python floats and written without NumPy's scalar boxing (a write of
    k x through them costs under half of one through the arrays; typed Any: typeshed's memoryview holds ints)."""
    return memoryview(data.qpos), memoryview(data.qvel), memoryview(data.ctrl), memoryview(model.actuator_delay)


def _input_changes(force: np.ndarray) -> list[int] | None:
    """The control steps k >= 1 where the operator force changes (force[k] != force[k - 1]), or None when it
    changes at more than a quarter of them (then it is simply written every step)."""
    changes = np.flatnonzero(force[1:] != force[:-1]) + 1
    return changes.tolist() if 4 * len(changes) <= len(force) else None


def _held_per_control_step(delays: list, sub: int) -> bool:
    """The per-physics-step delays (``sub`` a control step, and the last instant's) hold one value over each
    control step (a delay drawn per control step): compared as lists, in C."""
    end = len(delays) - 1
    first = delays[0:end:sub]
    return all(delays[j:end:sub] == first for j in range(1, sub))


def _stepper(model, data, params, environment, plan, force: np.ndarray,
             taus: list | None) -> tuple[Callable, Callable]:
    """The hot loop, specialised: returns ``(steps, finish)``; steps(k0, k1) advances control steps k0..k1-1,
    finish(n) prepares and forwards the last instant. Per physics step it writes the wall command from the remote
    side's position (and the delay, if it varies) and calls mj_step; MuJoCo buffers, delays and records. At a
    constant delay with a piecewise-constant force the steps go in chunks (``_spring_chunks``: the same bits).
    force: the operator force at the control instants (N), read as a list by the loops that write it every step
    (a piecewise-constant one is read at its changes only: no list of the whole run)."""
    qpos, qvel, ctrl, delay = _views(model, data)
    wall_id = model.actuator("wall").id
    step = mujoco.mj_step
    k_spring, sub = float(params.k), plan.substeps
    x_wall, c_wall = environment.x_wall, environment.damping
    delays = taus if taus is not None else []

    if environment.kind == "wall":
        def command() -> None:
            x = qpos[0]
            f = k_spring * (x - x_wall) + c_wall * qvel[0] if x > x_wall else 0.0
            ctrl[1] = f if f > 0.0 else 0.0
    elif plan.delayed:
        def command() -> None:
            ctrl[1] = k_spring * qpos[0]
    else:  # undelayed spring: the affine actuator computes k x itself
        def command() -> None:
            pass

    changes = _input_changes(force)
    sparse = sub == 1 and taus is None and environment.kind == "spring" and plan.delayed and changes is not None
    fh: Any = force if sparse else force.tolist()  # the same doubles: the array where only its changes are read
    if sparse:
        assert changes is not None  # (for the type checker: sparse says so)
        advance = _spring_chunks(model, data, wall_id, k_spring)

        def steps(k0: int, k1: int) -> None:  # the common case with a piecewise-constant operator force (a step,
            k = k0                            # a square wave, a PRBS): written where it changes, not every step
            for end in (*changes[bisect.bisect_right(changes, k0):bisect.bisect_left(changes, k1)], k1):
                ctrl[0] = fh[k]
                advance(end - k)
                k = end
    elif sub == 1 and taus is None and environment.kind == "spring" and plan.delayed:
        def steps(k0: int, k1: int) -> None:  # the common case, kept tight
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                ctrl[1] = k_spring * qpos[0]
                step(model, data)
    elif sub == 1 and taus is None and not plan.delayed:
        def steps(k0: int, k1: int) -> None:
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                step(model, data)
    elif sub == 1 and taus is not None and environment.kind == "spring" and plan.delayed:
        def steps(k0: int, k1: int) -> None:  # a varying delay, one physics step per control step
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                delay[wall_id] = delays[k]
                ctrl[1] = k_spring * qpos[0]
                step(model, data)
    elif taus is None and environment.kind == "spring" and plan.delayed:
        def steps(k0: int, k1: int) -> None:  # a constant delay, substeps per control step
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                for _ in range(sub):
                    ctrl[1] = k_spring * qpos[0]
                    step(model, data)
    elif environment.kind == "spring" and plan.delayed and _held_per_control_step(delays, sub):
        per_step, repeat = delays[0:len(delays) - 1:sub], range(sub)

        def steps(k0: int, k1: int) -> None:  # a delay drawn per control step (Fig. 11's): written once per step,
            for k in range(k0, k1):           # the value its substeps would each write
                ctrl[0] = fh[k]
                delay[wall_id] = per_step[k]
                for _ in repeat:
                    ctrl[1] = k_spring * qpos[0]
                    step(model, data)
    elif environment.kind == "spring" and plan.delayed:
        def steps(k0: int, k1: int) -> None:  # a varying delay, substeps per control step
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                for i in range(k * sub, (k + 1) * sub):
                    delay[wall_id] = delays[i]
                    ctrl[1] = k_spring * qpos[0]
                    step(model, data)
    else:
        def steps(k0: int, k1: int) -> None:
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                for i in range(k * sub, (k + 1) * sub):
                    if taus is not None:
                        delay[wall_id] = taus[i]
                    command()
                    step(model, data)

    def finish(n: int) -> None:
        ctrl[0] = fh[n]
        if taus is not None:
            delay[wall_id] = taus[n * sub]
        command()
        mujoco.mj_forward(model, data)

    return steps, finish


#: physics steps kept between the longest chunk ``_spring_chunks`` steps in one call and the constant delay: a step
#: at t reads the wall's buffer up to t + h - tau (its last RK4 stage), and the cubic read there takes the sample
#: after the next one, so a chunk of floor(tau / h) - 1 steps reads only samples written before it (measured: at
#: tau = 20.5 h, 19 steps give the same bits and 20 do not); two more steps of room for the rounding of times
CHUNK_ROOM = 3


def chunk_steps(delay: float, dt: float, ring: int) -> int:
    """The most physics steps one ``mj_step`` call may take with the spring's command written once before it
    (``_spring_chunks``): the delay's whole steps less ``CHUNK_ROOM``, and at most ``ring``, the smaller of the x
    sensor's history (where the chunk's positions are read back) and the wall's; at least 1 (a step at a time).
    delay and dt in s."""
    return max(1, min(math.floor(delay / dt * (1 + 1e-12)) - CHUNK_ROOM, ring))


def _spring_chunks(model, data, wall_id: int, k_spring: float) -> Callable[[int], None]:
    """advance(count): ``count`` physics steps of the delayed linear spring at a constant delay, in chunks of
    ``chunk_steps`` steps, each one ``mj_step(model, data, nstep)`` call (MuJoCo's loop in C, not one Python call
    per step: about 2.5 % of the loop's time).

    The wall's command k x must be in the buffer at every step, and inside a chunk nobody writes it: the chunk
    starts with the right command, and each of its later steps records the one it held. None of those is read
    inside the chunk (a chunk is shorter than the delay by ``CHUNK_ROOM``), so once the chunk is done they are
    written over with k x of the position at each of their steps, read from the x sensor's own history (MuJoCo
    recorded it at the same steps): the buffer then holds, bit for bit, what a loop writing k x before every step
    leaves in it (checked in the tests against that loop, at the edge of the chunk's length too)."""
    qpos, _, ctrl, _ = _views(model, data)
    step = mujoco.mj_step
    x_sensor = model.sensor(SENSORS[0]).id
    ring_a, adr_a = int(model.actuator_history[wall_id][0]), int(model.actuator_historyadr[wall_id])
    ring_s, adr_s = int(model.sensor_history[x_sensor][0]), int(model.sensor_historyadr[x_sensor])
    # a chunk rewrites its m - 1 newest slots of both rings: at most the smaller ring (the wall's holds the delay's
    # steps and 3 more, so the delay bounds the chunk first)
    ring = min(ring_s, ring_a)
    chunk = chunk_steps(float(model.actuator_delay[wall_id]), float(model.opt.timestep), ring)  # 1 without history
    history: Any = memoryview(data.history)  # each ring: [user, cursor (newest slot), times[ring], values[ring]]
    cursor_a, values_a, cursor_s, values_s = adr_a + 1, adr_a + 2 + ring_a, adr_s + 1, adr_s + 2 + ring_s

    def advance(count: int) -> None:
        while count > 0:
            m = chunk if count > chunk else count
            ctrl[1] = k_spring * qpos[0]
            step(model, data, m)
            if m > 1:  # the chunk's m - 1 newest slots of the wall's ring, from the x ring's m - 1 newest
                a, s = int(history[cursor_a]), int(history[cursor_s])
                for j in range(m - 1):
                    history[values_a + (a - j) % ring_a] = k_spring * history[values_s + (s - j) % ring_s]
            count -= m
    return advance


def _held_source(plan: PhysicsPlan, every: int, source: list | None, link) -> Callable[[int], int]:
    """The index of the remote side's sample held at physics step i (``held_samples``; -1: none yet), from the
    schedule worked out before the run or, for a deadband, from its link's receiver as the loop runs (the link
    records the held packet of each step, ``LiveLink.delay``)."""
    if link is None:
        assert source is not None
        return source.__getitem__
    period = every * plan.dt

    def held(i: int) -> int:
        link.delay(i)  # the receiver's step: the link records the stamp it holds
        stamp = link.stamps[i]
        return -1 if stamp != stamp else round(stamp / period)
    return held


def _held_stepper(model, data, params, environment, plan, fh: list, every: int, source: list | None = None,
                  link=None) -> tuple[Callable, Callable]:
    """The loop of a packet delay: every ``every`` physics steps the remote side samples its force (k x, or the
    wall's law, at the step's start), and every physics step the sample the receiver holds is written as the
    wall command (0 N before the first arrival), so that every RK4 stage of the step reads it: MuJoCo's buffer
    is not read. ``source``: the held sample's index per physics step (``held_samples``); with a deadband's
    ``link`` (``profiles.LiveLink``) each sample is offered to it first and the held one comes from its receiver."""
    qpos, qvel, ctrl, _ = _views(model, data)
    step = mujoco.mj_step
    k_spring, sub = float(params.k), plan.substeps
    x_wall, c_wall = environment.x_wall, environment.damping
    samples = [0.0] * ((len(fh) - 1) * sub // every + 2)  # samples[-1] stays 0.0: index -1 holds no force
    held = _held_source(plan, every, source, link)
    offer = link.offer if link is not None else None

    if environment.kind == "wall":
        def sample() -> float:
            x = qpos[0]
            f = k_spring * (x - x_wall) + c_wall * qvel[0] if x > x_wall else 0.0
            return f if f > 0.0 else 0.0
    else:
        def sample() -> float:
            return k_spring * qpos[0]

    def command(i: int) -> None:
        if i % every == 0:
            samples[i // every] = f = sample()
            if offer is not None:
                offer(i, f)
        ctrl[1] = samples[held(i)]

    if source is not None and sub == 1 and every == 1 and environment.kind == "spring":
        def steps(k0: int, k1: int) -> None:  # the default: a packet every control step, one physics step each
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                samples[k] = k_spring * qpos[0]
                ctrl[1] = samples[source[k]]
                step(model, data)
    else:
        def steps(k0: int, k1: int) -> None:
            for k in range(k0, k1):
                ctrl[0] = fh[k]
                for i in range(k * sub, (k + 1) * sub):
                    command(i)
                    step(model, data)

    def finish(n: int) -> None:
        ctrl[0] = fh[n]
        command(n * sub)
        mujoco.mj_forward(model, data)

    return steps, finish


def _controlled_stepper(model, data, params, environment, plan, fh: list, taus: list | None, controller,
                        u: np.ndarray, every: int | None = None, link=None,
                        source: list | None = None) -> tuple[Callable, Callable]:
    """The loop with a local controller: at each control instant k the controller's force is computed from the
    measured state (and, for a ``StepControl``, the delayed force and remote value read from MuJoCo's buffers
    with ``mj_readCtrl``, exactly what the wall actuator reads), stored in u[k], written to the motor and held
    over the control step's physics steps, which are those of ``_stepper``. With packets (``every``: the remote
    side samples every this many physics steps, ``_held_stepper``) the remote side still runs every physics
    step (a TDPA remote side integrates its energy there) but its sample (force and remote value) is taken only
    at its sampling steps, the held one is written as the wall command and is what the controller reads, and
    the sample of a control instant is taken before the controller reads what has arrived. ``source``: the held
    sample's index per physics step (``held_samples``); with a deadband's ``link`` (``profiles.LiveLink``) each
    sample taken is offered to it and the held one comes from its receiver; a ``ScheduledControl`` reads the held
    sample's age from it."""
    qpos, qvel, ctrl, delay = _views(model, data)
    wall_id, motor_id = model.actuator("wall").id, model.actuator("motor").id
    energy_id = model.actuator("energy").id if model.nu > 3 else -1
    step, read = mujoco.mj_step, mujoco.mj_readCtrl
    k_spring, sub = float(params.k), plan.substeps
    x_wall, c_wall = environment.x_wall, environment.damping
    interp = int(model.actuator_history[wall_id][1]) if plan.delayed else 0
    scratch = np.zeros(1)
    packets = every is not None
    sampling = every if every is not None else 1  # packets: physics steps between the remote side's samples
    if packets:
        count = (len(fh) - 1) * sub // sampling + 2  # the samples taken, and [-1] = 0: nothing held yet
        forces, values = [0.0] * count, [0.0] * count
        held = _held_source(plan, sampling, source, link)
    now = [-1]  # packets: the index of the sample held over the current physics step

    if environment.kind == "wall":
        def force(x: float, v: float) -> float:  # the environment's force law at a contact point (x, v)
            f = k_spring * (x - x_wall) + c_wall * v if x > x_wall else 0.0
            return f if f > 0.0 else 0.0
    else:
        def force(x: float, v: float) -> float:
            return k_spring * x

    def remote_force() -> float:
        return force(qpos[0], qvel[0])

    def delayed(actuator: int, how: int) -> float:  # the command of ``actuator`` as it is read now (after its delay)
        if packets:  # the held sample: its force, or its remote value
            return forces[now[0]] if actuator == wall_id else values[now[0]]
        if not plan.delayed:
            return ctrl[actuator] if actuator != wall_id else remote_force()
        return read(model, data, actuator, data.time, scratch, how).item()  # a float (half the time of [0])

    if isinstance(controller, LinearControl):
        kx, kv, kf = (np.asarray(a, dtype=float).tolist() for a in (controller.kx, controller.kv, controller.kf))

        def law(k: int) -> float:
            return -kx[k] * qpos[0] - kv[k] * qvel[0] + kf[k] * fh[k]
        remote = None
    elif isinstance(controller, ScheduledControl):
        schedule = controller.gains

        def law(k: int) -> float:
            gx, gv, gf = schedule(k, link.age(k * sub))
            return -gx * qpos[0] - gv * qvel[0] + gf * fh[k]
        remote = None
    else:
        def law(k: int) -> float:
            e = delayed(energy_id, 0) if energy_id >= 0 else 0.0
            return float(controller(k, qpos[0], qvel[0], fh[k], delayed(wall_id, interp), e))
        remote = controller.remote if energy_id >= 0 else None

    offer = link.offer if link is not None else None

    def command(i: int = 0) -> None:
        if not packets:
            if remote is not None:  # the remote side produces the force (at its contact point) and its sample
                ctrl[wall_id], ctrl[energy_id] = remote(qpos[0], qvel[0], force)
            elif plan.delayed:
                ctrl[wall_id] = remote_force()
            return
        # packets: the remote side's sample is taken at its sampling steps, the held one acts on the handle
        if remote is not None:
            f, e = remote(qpos[0], qvel[0], force)
        elif i % sampling == 0:
            f, e = remote_force(), 0.0
        if i % sampling == 0:
            j = i // sampling
            forces[j], values[j] = f, e
            if offer is not None:  # a deadband: the force decides, the energy counter rides in its packet
                offer(i, float(f))
        now[0] = j = held(i)
        ctrl[wall_id] = forces[j]

    def set_delay(i: int) -> None:  # the delay of physics step i, on the wall's buffer and the energy's
        if taus is not None:
            delay[wall_id] = d = taus[i]
            if energy_id >= 0:
                delay[energy_id] = d

    def finish(n: int) -> None:
        ctrl[0] = fh[n]
        if not packets:
            set_delay(n * sub)
            u[n] = ctrl[motor_id] = law(n)
        command(n * sub)
        set_delay(n * sub)
        if packets:
            u[n] = ctrl[motor_id] = law(n)
        mujoco.mj_forward(model, data)

    uv: Any = u.data  # a memoryview of u
    if not packets and taus is None and plan.delayed and not isinstance(controller, LinearControl | ScheduledControl):
        def fast_steps(k0: int, k1: int) -> None:  # a Python law over a constant delay (TDPA): ``law``, ``command``
            for k in range(k0, k1):          # inlined, the step's time read once
                ctrl[0] = fh[k]
                t = data.time
                e = read(model, data, energy_id, t, scratch, 0).item() if energy_id >= 0 else 0.0
                f = read(model, data, wall_id, t, scratch, interp).item()
                uv[k] = ctrl[motor_id] = float(controller(k, qpos[0], qvel[0], fh[k], f, e))
                for _ in range(sub):
                    if remote is not None:
                        ctrl[wall_id], ctrl[energy_id] = remote(qpos[0], qvel[0], force)
                    else:
                        ctrl[wall_id] = force(qpos[0], qvel[0])
                    step(model, data)
        return fast_steps, finish

    def steps(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            ctrl[0] = fh[k]
            if not packets:
                set_delay(k * sub)  # the law reads the buffers with the delay of the step it acts over
                u[k] = ctrl[motor_id] = law(k)
            for i in range(k * sub, (k + 1) * sub):
                command(i)  # the sample first (a deadband's packet may land within this very step)
                set_delay(i)
                if packets and i == k * sub:
                    u[k] = ctrl[motor_id] = law(k)
                step(model, data)

    return steps, finish


def simulate_grid(params: ImpedanceParams, device: DeviceConfig, delays: np.ndarray, operator: OperatorInput,
                  duration: float, *, nthread: int = 0,
                  progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The device against the linear spring at each constant delay of ``delays`` (s), all driven by the same
    operator force, stepped together on MuJoCo's batch thread pool (``mujoco.batch``, bit-identical to one
    ``simulate`` per delay).

    Returns (t, u, X): the control instants (s), the operator force (N) and the positions X[i] (m) at delay i.
    Delays that need the same physics step share a batch; each simulation reads its own delay from its buffer.
    progress(done, total) is called as groups of delays finish.
    """
    from mujoco.batch import Batch

    environment = Environment()
    delays = np.asarray(delays, dtype=float)
    t = control_times(duration, device.control_dt)
    n = len(t) - 1
    u = operator.sample(t, device.control_dt)
    X = np.empty((len(delays), n + 1))
    plans = [plan_delays(tau, tau, environment, device) for tau in delays]
    groups: dict[tuple[int, bool], list[int]] = {}
    for i, plan in enumerate(plans):
        groups.setdefault((plan.substeps, plan.delayed), []).append(i)
    done = 0
    for (sub, delayed), members in sorted(groups.items()):
        taus = delays[members]
        plan = plan_delays(float(taus.min()), float(taus.max()), environment, device)
        model = build_model(params, environment, plan, interp=device.interp, tau0=float(taus.max()))
        batch = Batch(model, nsim=len(members), nthread=nthread)
        if delayed:
            batch.expand("actuator_delay")[:, model.actuator("wall").id] = taus
        batch.reset()
        qpos, ctrl = batch.bind("qpos"), batch.bind("ctrl")
        x, c_op, c_wall, k_spring = qpos[:, 0], ctrl[:, 0], ctrl[:, 1], params.k
        rows = X[members]
        for k in range(n):
            rows[:, k] = x
            c_op[:] = u[k]
            for _ in range(sub):
                if delayed:
                    np.multiply(x, k_spring, out=c_wall)
                batch.step()
        rows[:, n] = x
        X[members] = rows
        done += len(members)
        if progress is not None:
            progress(done, len(delays))
    return t, u, X
