"""Per-step cost of the testbed loop against a bare ``mj_step`` loop on the same model, side by side.

    python benchmarks/bench_loop.py [--seconds 20] [--repeats 5]

Both loops run the same compiled model (RK4, the delay buffer, the same physics step) for the same number of
physics steps, interleaved repeat by repeat so that the shared machine's noise hits both alike; the figures
are medians over the repeats. Printed:

- device loop / bare: the hot loop alone (wall force written every physics step, delay set every step,
  sensors sampled at 1 kHz);
- full run / bare, recording on: ``testbed.runner.run_one`` with an output directory, i.e. the device loop,
  the summary, the Rerun recording and the JSON (target <= 1.25);
- the real-time factor of the full run;
- the cost of the physics-step rule: per control step, for delays that need 1, 2, 3 and 6 physics steps.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import mujoco

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed import device, load_experiment  # noqa: E402
from testbed.experiment import shipped_experiment  # noqa: E402
from testbed.runner import run_one  # noqa: E402


def bare_loop(exp, steps: int) -> float:
    plan = device.plan_physics(exp.delay, exp.environment, exp.device)
    model = device.build_model(exp.plant, exp.environment, plan, interp=exp.device.interp, tau0=exp.delay.hi)
    data = mujoco.MjData(model)
    step = mujoco.mj_step
    start = time.perf_counter()
    for _ in range(steps):
        step(model, data)
    return time.perf_counter() - start


def scenario(seconds: float, overrides=()) :
    return load_experiment(shipped_experiment("fig4_step_delays.toml"),
                           [f"run.duration={seconds}", "sweep.delay.value=[0.02]", *overrides]).runs()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    exp = scenario(args.seconds)
    loop_ratio, full_ratio, rtf = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            dev = device.simulate(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration)
            bare = bare_loop(exp, dev.steps)
            t0 = time.perf_counter()
            result = run_one(exp, tmp)
            full = time.perf_counter() - t0
            bare2 = bare_loop(exp, dev.steps)
            loop_ratio.append(dev.wall_time / bare)
            full_ratio.append(full / bare2)
            rtf.append(result.summary["simulated_time"] / full)
        size = Path(result.recording).stat().st_size

    print(f"scenario: {exp.name}, {args.seconds:g} s simulated, {dev.steps} physics steps, {args.repeats} repeats")
    print(f"bare mj_step:                         {bare2 / dev.steps * 1e6:7.2f} us/step")
    print(f"device loop / bare mj_step:           {statistics.median(loop_ratio):7.3f}")
    print(f"full run (recording on) / bare:       {statistics.median(full_ratio):7.3f}   (target <= 1.25)")
    print(f"real-time factor, full run:           {statistics.median(rtf):7.1f}x")
    print(f"recording size:                       {size / 1e6:7.2f} MB for {dev.steps} steps")

    print("physics-step rule: cost per control step relative to one physics step per control step")
    base = None
    for tau in (0.02, 0.0015, 0.001, 0.07 / 136):
        e = scenario(min(args.seconds, 5.0), [f"delay.value={tau}"])
        times = []
        for _ in range(args.repeats):
            d = device.simulate(e.plant, e.environment, e.device, e.delay, e.input, e.duration)
            times.append(d.wall_time / (len(d.trace["t"]) - 1))
        cost = statistics.median(times)
        base = base or cost
        print(f"  tau = {tau * 1e3:7.4f} ms: substeps {d.plan.substeps}, {cost * 1e6:7.1f} us per control step, "
              f"{cost / base:5.2f}x")


if __name__ == "__main__":
    main()
