"""The slider's sampled loop (``servo.ServoLoop`` over ``device.MujocoSlider``) in two source trees, side by side:
process CPU time per physics step of a 20 s run, for a change of the servo that must not cost the slider anything.

    python benchmarks/servo_cost.py BEFORE_TREE AFTER_TREE [--repeats 5]

BEFORE_TREE and AFTER_TREE are checkouts of the package (e.g. ``git worktree add`` or ``git archive`` of two
commits). Two cases: the virtual wall of ``experiments/servo_wall.toml`` (20 kN/m, 1e-5 m encoder, filtered
velocity, 10 N limit, one period late) and the paper's spring behind MuJoCo's buffer (30 ms, backward velocity),
both 4 physics steps per servo period. Each repeat runs the two trees one after the other in fresh processes
(best of 3 runs inside each); printed: the medians per tree, their ratio after / before, and each tree's final
position (the same bits: the same physics). CPU time, not wall time: the steadier on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

#: the timed run, in the tree on PYTHONPATH: prints "<best us CPU per physics step> <steps> <final x>"
ONE = """
import sys, time
from testbed.physics import device, inputs, profiles
from testbed.physics.plant import ImpedanceParams
if sys.argv[1] == "wall":
    env = device.Environment(kind="virtual_wall", k=20000.0, damping=20.0, x_wall=0.0)
    dev = device.DeviceConfig(control_dt=1e-3, encoder=1e-5, velocity="filtered", velocity_cutoff=100.0,
                              force_limit=10.0)
    tau = 0.001
else:
    env = device.Environment()
    dev = device.DeviceConfig(control_dt=1e-3, sampled=True, velocity="backward")
    tau = 0.03
best = []
for _ in range(3):
    c0 = time.process_time()
    run = device.simulate(ImpedanceParams(1.0, 100.0, 2000.0), env, dev, profiles.Constant(tau),
                          inputs.Step(2.0, 0.0), 20.0)
    best.append((time.process_time() - c0) / run.steps * 1e6)
print(f"{min(best):.4f} {run.steps} {float(run.trace['x_device'][-1])!r}")
"""


def timed(tree: str, case: str) -> tuple[float, str]:
    """(us CPU per physics step, final x) of one process running ``ONE`` in ``tree``."""
    out = subprocess.run([sys.executable, "-c", ONE, case], env={**os.environ, "PYTHONPATH": tree},
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), out[2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    for case in ("wall", "spring"):
        before, after, finals = [], [], set()
        for _ in range(args.repeats):
            for tree, into in ((args.before, before), (args.after, after)):
                us, final = timed(tree, case)
                into.append(us)
                finals.add(final)
        b, a = statistics.median(before), statistics.median(after)
        print(f"{case}: before {b:.3f} us CPU/step, after {a:.3f}, after/before {a / b:.3f} (medians of "
              f"{args.repeats}; best {min(before):.3f}, {min(after):.3f}); final x the same: {len(finals) == 1}")


if __name__ == "__main__":
    main()
