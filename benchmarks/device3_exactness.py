"""The three-axis loop measured against its independent references (the figures of docs/devices.md, "In the loop"),
and its cost beside the slider's, side by side in one run.

    python benchmarks/device3_exactness.py

- The Cartesian device (m = 1 kg, b = 100 N s/m per axis) pushed by a 1 N step along (1, 2, -0.5) against the
  paper's spring per axis (k = 2000 N/m): max |x_i - x_i,exact| over the three axes, 1 s, for constant delays and
  the sine delay 0.03 + 0.025 sin(pi t); the reference is the scalar delayed equation per axis by the method of
  steps (tests/reference.py).
- The same device against a plane of normal (0, 0.6, 0.8) 1 mm away, pushed along (1, 1, 1): the normal coordinate
  against the event-located wall reference, the tangential motion against the free mass-damper's closed form.
- The PHANToM (gravity compensated, tip damper 20 N s/m, spring 800 N/m, 10 ms) under a 0.1 N tip step at three
  poses: max |x - x_linear| / max |x_linear|, x_linear the loop linearized at the pose (tests/test_device3.py).
- The PHANToM's joint servo (exact angles, the spring from the reading 10 ticks old) under the same step: max
  |x - x_zoh| / max |x_zoh|, x_zoh the exact zero-order-hold map of the linearized loop (tests/test_device3.py).
- The Cartesian device under packets (a jittered netem line, a 4 Hz square wave): max |x_i - x_i,exact| against
  the one-axis held-force reference per axis (tests/reference.py).
- The three-axis bilateral loop in free space (position-position, 20 ms back, 10 ms forward): master and slave
  against the one-axis bilateral reference per axis.
- Cost: wall time per simulated second of the Cartesian and PHANToM loops over the slider's (best of 5).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
from reference import held_force_reference, solve_bilateral, solve_delayed, solve_wall, step_force  # noqa: E402
from test_device3 import linear_step, sampled_linear  # noqa: E402

from testbed.execution.experiment import from_config  # noqa: E402
from testbed.physics import bilateral, device, device3, inputs, profiles, remote3, servo3  # noqa: E402
from testbed.physics.plant import ImpedanceParams  # noqa: E402

P = ImpedanceParams(1.0, 100.0, 2000.0)
T = np.arange(1001) * 1e-3
SPRING = device.Environment()


def cartesian(profile, direction, environment=SPRING, normal=(1.0, 0.0, 0.0)):
    setup = device3.Setup3("cartesian3", direction=direction, normal=normal)
    return device3.simulate3(P, environment, device.DeviceConfig(), profile, inputs.Step(1.0, 0.1), 1.0, setup)


def spring_errors() -> None:
    d = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    cases = [(f"constant {tau:g} s", profiles.Constant(tau), lambda t, tau=tau: tau, tau)
             for tau in (0.0025, 0.01375, 0.03, 0.0699)]
    cases.append(("sine 0.03 + 0.025 sin(pi t)", profiles.Sine(0.03, 0.025, np.pi),
                  lambda t: 0.03 + 0.025 * np.sin(np.pi * t), 0.005))
    for label, profile, tau, interval in cases:
        tip = cartesian(profile, tuple(d)).trace["x_device"]
        error = max(np.max(np.abs(tip[:, i] - solve_delayed(P.m, P.b, P.k, tau=tau, force=step_force(d[i], 0.1),
                                                                t_end=1.0, interval=interval,
                                                                breakpoints=[0.1]).x(T))) for i in range(3))
        print(f"cartesian3, spring, {label:28s} max |x_i - x_i,exact| = {error:.2e} m")


def plane_errors() -> None:
    n, d, x_wall, tau = np.array([0.0, 0.6, 0.8]), np.ones(3) / math.sqrt(3.0), 1e-3, 0.01
    tip = cartesian(profiles.Constant(tau), tuple(d), device.Environment("wall", x_wall, 0.0, normal=tuple(n)),
                    tuple(n)).trace["x_device"]
    ref, _ = solve_wall(P.m, P.b, P.k, x_wall, 0.0, tau=tau, force=step_force(float(d @ n), 0.1), t_end=1.0,
                        breakpoints=[0.1])
    s = np.clip(T - 0.1, 0, None)
    free = (s - P.m / P.b * (1 - np.exp(-P.b * s / P.m))) / P.b
    tangent = tip - np.outer(tip @ n, n) - np.outer(free, d - (d @ n) * n)
    print(f"cartesian3, plane n = (0, 0.6, 0.8): normal {np.max(np.abs(tip @ n - ref.x(T))):.2e} m, "
          f"tangential {np.max(np.abs(tangent)):.2e} m")


def phantom_errors() -> None:
    b, k, tau = 20.0, 800.0, 0.01
    direction = np.array([0.3, -1.0, 0.5])
    for pose in ((0.0, 0.0, 0.0), (0.3, 0.2, 0.4), (-0.5, 0.6, 0.1)):
        setup = device3.Setup3("phantom_premium_1_5", direction=tuple(direction), pose=pose)
        run = device3.simulate3(ImpedanceParams(1.0, b, k), device.Environment(), device.DeviceConfig(),
                                profiles.Constant(tau), inputs.Step(0.1, 0.05), 0.3, setup)
        x = run.trace["x_device"]  # the tip's displacement from its rest at the pose
        loop = device3.linearized_phantom(pose, b, k)
        ref = linear_step(loop, tau, 0.1 * direction / np.linalg.norm(direction), 0.05, run.trace["t"])
        root = loop.roots(tau, 1)[0]
        print(f"phantom at q0 = {pose}: max |x - x_lin| / max |x_lin| = "
              f"{np.max(np.abs(x - ref)) / np.max(np.abs(ref)):.1e}; rightmost root {root.real:.2f} "
              f"+- {abs(root.imag):.2f} j 1/s")


def servo_errors() -> None:
    b, k, tau = 20.0, 800.0, 0.01
    direction = np.array([0.3, -1.0, 0.5])
    for pose in ((0.0, 0.0, 0.0), (0.3, 0.2, 0.4), (-0.5, 0.6, 0.1)):
        setup = device3.Setup3("phantom_premium_1_5", direction=tuple(direction), pose=pose)
        config = device.DeviceConfig(sampled=True, model="phantom_premium_1_5", pose=pose)
        run = servo3.simulate_servo3(ImpedanceParams(1.0, b, k), device.Environment(), config,
                                     profiles.Constant(tau), inputs.Step(0.1, 0.05), 0.3, setup)
        x = run.trace["x_device"]  # the tip's displacement from its rest at the pose
        ref = sampled_linear(device3.linearized_phantom(pose, b, k), 1e-3, 10,
                             0.1 * direction / np.linalg.norm(direction), 50, len(x) - 1)
        print(f"phantom joint servo at q0 = {pose}: {run.plan.substeps} substeps, max |x - x_zoh| / max |x_zoh| = "
              f"{np.max(np.abs(x - ref)) / np.max(np.abs(ref)):.1e}")


def packet_errors() -> None:
    direction = np.array([1.0, 2.0, -0.5])
    exp = from_config({"name": "p3", "run": {"duration": 0.6},
                       "input": {"kind": "square", "amplitude": 1.0, "frequency": 4.0},
                       "delay": {"seed": 5, "kind": "network", "netem": "delay 20ms 5ms"},
                       "device": {"model": "cartesian3", "direction": direction.tolist()}})
    run = device3.simulate3(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration)
    log, _ = exp.delay.packets()
    sub, h, n = run.plan.substeps, run.plan.dt, len(run.trace["t"]) - 1
    error = max(np.max(np.abs(run.trace["x_device"][:, i] - held_force_reference(
        P.m, P.b, P.k, send=log.send, arrival=log.arrival, period=exp.delay.period, step=h, steps=n * sub,
        operator=run.trace["f_operator"][:, i], substeps=sub)[::sub][:, 0])) for i in range(3))
    print(f"cartesian3 under packets (delay 20ms 5ms): max |x_i - x_i,exact| = {error:.2e} m")


def bilateral_errors() -> None:
    remote = bilateral.Remote(kind="mujoco", scene=remote3.SCENE, architecture="position-position")
    d = np.array([-1.0, -0.5, 0.5]) / np.linalg.norm([-1.0, -0.5, 0.5])
    run = remote3.simulate(P, remote, device.DeviceConfig(), profiles.Constant(0.02), profiles.Constant(0.01),
                           inputs.Step(1.0, 0.1), 0.5, device3.Setup3("cartesian3", direction=tuple(d)))
    t = run.trace["t"]
    errors = []
    for i in range(3):
        ref = solve_bilateral(m=P.m, b=P.b, ms=remote.mass, ds=remote.damping, kc=remote.coupling_k,
                              bc=remote.coupling_b, tau_f=0.01, tau_b=0.02, architecture=remote.architecture,
                              force=step_force(d[i], 0.1), t_end=0.5, breakpoints=[0.1])
        z = np.array([ref(float(s)) for s in t])
        errors.append(max(np.max(np.abs(run.trace["x_device"][:, i] - z[:, 0])),
                          np.max(np.abs(run.trace["slave_position"][:, i] - z[:, 2]))))
    print(f"remote3 free space, position-position: max error {max(errors):.1e} m of a "
          f"{np.max(np.abs(run.trace['x_device'])):.2e} m motion")


def cost() -> None:
    profile, step = profiles.Constant(0.03), inputs.Step(1.0, 0.1)

    def best(f) -> float:
        times = []
        for _ in range(5):
            start = time.perf_counter()
            f()
            times.append(time.perf_counter() - start)
        return min(times)

    slider = best(lambda: device.simulate(P, device.Environment(), device.DeviceConfig(), profile, step, 1.0))
    cart = best(lambda: device3.simulate3(P, device.Environment(), device.DeviceConfig(), profile, step, 1.0,
                                          device3.Setup3("cartesian3")))
    pha = best(lambda: device3.simulate3(ImpedanceParams(1.0, 20.0, 800.0), device.Environment(),
                                         device.DeviceConfig(), profile, step, 1.0,
                                         device3.Setup3("phantom_premium_1_5")))
    print(f"cost per simulated second (best of 5): slider {slider * 1e3:.1f} ms, cartesian3 {cart / slider:.1f} x, "
          f"phantom {pha / slider:.1f} x the slider's")


if __name__ == "__main__":
    spring_errors()
    plane_errors()
    phantom_errors()
    servo_errors()
    packet_errors()
    bilateral_errors()
    cost()
