"""The haptic device contract: what a servo loop needs of a device, one call per servo tick (CHAI3D's generic
haptic device reduced to its loop: open, read the state, command a force, close), and its specification.

Every backend implements it: the simulated MuJoCo slider (``testbed.physics.device.MujocoSlider``), the simulated
three-axis devices (``testbed.physics.servo3``: ``MujocoCartesian3``, ``MujocoPhantom``), and for the live loop
an external device process over UDP and the vendors' devices (``testbed.live.devices``). The servo loop
(``testbed.physics.servo``: encoder, velocity estimate, force limit, compute delay, per axis) is written against
this contract only, so it is the same for every backend and every number of axes.

Units are SI (m, m/s, N, s). The frame: the device's workspace frame, with as many axes as ``DeviceSpec.axes``.
For the one-axis slider: the slide's axis x, positive away from the operator towards the wall, origin at the
joint's zero (where the handle rests when a run starts). A force is the force the device's motor exerts on the
handle along those axes.

Three axes (``axes = 3``): the workspace frame of CHAI3D's devices, x toward the operator, y to the operator's
right, z up; the position is the tip's displacement from where the run starts (m), the velocity the tip's (m/s),
one entry per axis, and the force the tip force (N, x, y, z) the device is to exert. A device whose joints are not
the workspace axes maps that force to its joints itself, as its driver does (the PHANToM: J(q)^T F at the angles it
read last, motor currents clipped at their peak), and reports the tip from its own joint encoders (forward
kinematics of the counts): its readings are the device's, so the servo's own encoder (one per workspace axis)
stays off; a device whose joints are the axes (the Cartesian handle) reports its true state, as the slider does.
The loop never sees joints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol


@dataclass(frozen=True)
class DeviceSpec:
    """What a device is (CHAI3D's ``cHapticDeviceInfo``, the part a loop uses).

    name: the model's name; axes: translational axes (1 or 3); max_force: the motor's force limit (N; inf: none);
    max_stiffness: the stiffness the maker says it renders (N/m; inf: not stated); damping: the mechanism's
    viscous damping (N s/m); workspace_radius: m (inf: not bounded); period: the servo period the device is
    driven at (s); frame: the workspace frame in words.
    """

    name: str
    axes: int
    period: float
    max_force: float = math.inf
    max_stiffness: float = math.inf
    damping: float = 0.0
    workspace_radius: float = math.inf
    frame: str = "x along the slide, towards the wall; origin at the joint's zero"


class DeviceState(NamedTuple):
    """The device at a servo tick: t (s, the tick's time), position (m) and velocity (m/s), one per axis, as the
    device reports them (a simulated device: the true state, or its own encoders' reading where it has them, the
    PHANToM's joints; a real one: its own encoder and estimate)."""

    t: float
    position: tuple[float, ...]
    velocity: tuple[float, ...]


class HapticDevice(Protocol):
    """One servo tick per call. ``open()`` returns the state at the first tick; ``tick(force)`` holds ``force``
    (N, one per axis) until the next tick, then returns the state there; ``close()`` sets the force to zero and
    releases the device (idempotent). A backend never exceeds its own ``spec.max_force``."""

    spec: DeviceSpec

    def open(self) -> DeviceState: ...

    def tick(self, force: Sequence[float]) -> DeviceState: ...

    def close(self) -> None: ...
