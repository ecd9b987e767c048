"""Per-step cost of the testbed loop against a bare ``mj_step`` loop on the same model, side by side.

    python benchmarks/bench_loop.py [--seconds 20] [--repeats 7] [--targets]

Each comparison runs a bare loop (``mj_step`` on the same compiled scene, same physics step, same number of
physics steps; the testbed's only addition to the model, MuJoCo's own sensor history, costs under 1 %) and the
testbed, alternately, ``repeats`` times; the ratio of each pair is taken and the median printed, for wall-clock
time and for process CPU time (all threads, Rerun's encoder included; less sensitive to the other jobs of this
shared machine). Printed (the figures of docs/benchmarks.md, each with its target):

- device loop / bare mj_step (target <= 1.03): the hot loop alone (wall force written every physics step,
  sensors sampled at 1 kHz), ``device.simulate``;
- with recording / bare (target <= 1.15): ``testbed.runner.run_one`` with an output directory, i.e. the device
  loop, summary, streamed Rerun recording and JSON, each repeat into a new folder (as runs write new files);
  beside it the same run without an output directory (the difference is the recording's and the JSON's), and
  the same run written over the last repeat's files (what the file system adds to free the old ones);
- with surrogate / bare (target <= 1.25), for a constant and a random delay: the full run with the TP surrogate
  and the delay estimator (device, delay, estimator, surrogate, recording), its TP model planned and loaded once
  (as a sweep plans its points before they run); beside it the same run planned and loaded each time (what a
  single ``testbed run`` adds: the model read from the cache twice, once to plan and once to prepare);
- TDPA two-port / no controller (target <= 1.5): the device loop with TDPA's Python law and remote side against
  the same loop without a controller (tau = 0.06 s), and the linear and one-port laws beside it;
- the real-time factor of the full run, and the cost of the physics-step rule (1, 2, 3 and 6 substeps);
- the bilateral loop (``testbed.physics.bilateral``, its own module: the single-channel loop above is not
  touched by it) against a bare ``mj_step`` loop on its own compiled model (master and slave, both buffers).

Each ratio is the median over the repeats of side-by-side pairs (wall-clock and process CPU time; CPU time is the
steadier on a shared machine), and the best pair beside it. ``--targets``: the lines with a target only (the device
loop, recording, surrogate and TDPA ratios), for a before/after comparison of two trees run in turn.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed import load_experiment  # noqa: E402
from testbed.config.load import shipped_experiment  # noqa: E402
from testbed.control.laws import TDPA  # noqa: E402
from testbed.execution.plan import Plan, plan, prepare  # noqa: E402
from testbed.execution.runner import run_one  # noqa: E402
from testbed.physics import device  # noqa: E402


def clocks():
    return time.perf_counter(), time.process_time()


def since(start):
    wall, cpu = clocks()
    return wall - start[0], cpu - start[1]


def bare_loop(exp, steps: int):
    plan = device.plan_physics(exp.delay, exp.environment, exp.device)
    model = device.build_model(exp.plant, exp.environment, plan, interp=exp.device.interp, tau0=exp.delay.hi)
    data = mujoco.MjData(model)
    step = mujoco.mj_step
    start = clocks()
    for _ in range(steps):
        step(model, data)
    return since(start)


def physics_steps(exp) -> int:
    plan = device.plan_physics(exp.delay, exp.environment, exp.device)
    return int(round(exp.duration / exp.device.control_dt)) * plan.substeps


def compare(label: str, exp, work, repeats: int, target: float | None = None, base=None) -> None:
    """Pairs of ``base()`` (default: the bare loop on ``exp``'s scene) and ``work()``, alternately."""
    steps = physics_steps(exp)
    wall, cpu = [], []
    for _ in range(repeats):
        b = base() if base is not None else bare_loop(exp, steps)
        w = work()
        wall.append(w[0] / b[0])
        cpu.append(w[1] / b[1])
    goal = f"   (target <= {target:g})" if target else ""
    print(f"  {label:<50} wall {statistics.median(wall):6.3f}   cpu {statistics.median(cpu):6.3f}   "
          f"best {min(cpu):6.3f}{goal}")


def scenario(name: str, seconds: float, overrides=()):
    exp = load_experiment(shipped_experiment(f"{name}.toml"), [f"run.duration={seconds}", *overrides])
    return exp.runs()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--targets", action="store_true", help="only the ratios that have a target")
    args = parser.parse_args()
    r = args.repeats

    fig4 = scenario("fig4_step_delays", args.seconds, ["delay.value=0.02"])
    table2 = scenario("table2_constant", args.seconds, ["delay.value=0.04752"])
    fig11 = scenario("fig11_random_delay", args.seconds)
    run_one(table2, None)  # build or load the TP model once, outside the timings

    print(f"{args.seconds:g} s simulated per run at 1 kHz; medians of {r} side-by-side ratios to a bare mj_step loop")
    bare = bare_loop(fig4, physics_steps(fig4))
    print(f"  bare mj_step: {bare[0] / physics_steps(fig4) * 1e6:.2f} us per step (wall)")

    def device_only(exp):
        def work():
            start = clocks()
            device.simulate(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration)
            return since(start)
        return work

    fresh = iter(range(10**9))

    def full(exp, out, model=None, into_fresh=True):
        def work():
            # each repeat into a folder of its own, as a run writes new files: a file written over the last repeat's
            # costs ext4 0.5-2 ms to flush and free the old blocks, the file system's cost, not the recording's
            # (printed apart as "over the last repeat's files")
            folder = None if out is None else Path(out) / str(next(fresh)) if into_fresh else out
            start = clocks()
            run_one(exp, folder, model=model, overwrite=True)
            return since(start)
        return work

    with tempfile.TemporaryDirectory() as tmp:
        compare("device loop / bare mj_step", fig4, device_only(fig4), r, 1.03)
        compare("with recording / bare (constant delay)", fig4, full(fig4, tmp), r, 1.15)
        if not args.targets:  # the run without its files: what the recording (Rerun's stream, the JSON) adds
            compare("  the same run without output", fig4, full(fig4, None), r)
            compare("  the same run over the last repeat's files", fig4, full(fig4, tmp, into_fresh=False), r)
        for label, e in (("constant", table2), ("random", fig11)):
            (planned,) = plan(e, tmp, overwrite=True).runs
            model = next(iter(prepare(Plan((planned,))).values()))
            compare(f"with surrogate / bare ({label} delay)", e, full(planned, tmp, model), r, 1.25)
            if not args.targets:
                compare(f"  the same run without output ({label})", e, full(planned, None, model), r)
                compare(f"  the same, planned and loaded each run ({label})", e, full(e, tmp), r)
        start = clocks()
        result = run_one(fig4, tmp, overwrite=True)
        wall, _ = since(start)
        size = Path(result.recording).stat().st_size
    print(f"  real-time factor of the full run: {args.seconds / wall:.1f}x; recording {size / 1e6:.2f} MB")

    ctl = scenario("fig4_step_delays", args.seconds, ["delay.value=0.06"])
    n = int(round(ctl.duration / ctl.device.control_dt))
    plan_ctl = device.plan_physics(ctl.delay, ctl.environment, ctl.device)

    def loop(make=None):
        def work():
            start = clocks()
            device.simulate(ctl.plant, ctl.environment, ctl.device, ctl.delay, ctl.input, ctl.duration,
                            controller=make() if make is not None else None)
            return since(start)
        return work

    laws = {"TDPA two-port / no controller": (lambda: TDPA(n + 1, ctl.device.control_dt, plan_ctl.dt, 1000.0,
                                                               "two-port"), 1.5),
            "  tdpa one-port / no controller": (lambda: TDPA(n + 1, ctl.device.control_dt, plan_ctl.dt, 1000.0,
                                                               "one-port"), None),
            "  linear (damping; tp) / no controller": (lambda: device.LinearControl(
                np.zeros(n + 1), np.full(n + 1, 100.0), np.zeros(n + 1)), None)}
    print("local controllers: the device loop with the controller / the same loop without (tau = 0.06 s)")
    for label, (make, goal) in laws.items():
        if goal is not None or not args.targets:
            compare(label, ctl, loop(make), r, goal, base=loop())
    if args.targets:
        return

    print("bilateral loop: loop / bare mj_step on the same compiled model, same physics steps, medians")
    from testbed.physics import bilateral

    for name in ("bilateral_step", "bilateral_contact"):
        e = scenario(name, min(args.seconds, 5.0))
        channels = bilateral.plan_channels(e.delay, e.delay_forward, e.remote, e.device)
        ratios = []
        for _ in range(r):
            model = bilateral.build_model(e.plant, e.remote, e.operator, channels, interp=e.device.interp,
                                          scene=e.remote_scene, tau_b0=e.delay.hi, tau_f0=e.delay_forward.hi)
            data = mujoco.MjData(model)
            n_steps = int(round(e.duration / e.device.control_dt)) * channels.physics.substeps
            start = time.perf_counter()
            for _ in range(n_steps):
                mujoco.mj_step(model, data)
            bare_s = time.perf_counter() - start
            d = bilateral.simulate(e.plant, e.remote, e.operator, e.device, e.delay, e.delay_forward, e.input,
                                   e.duration, scene=e.remote_scene)
            ratios.append(d.wall_time / bare_s)
        print(f"  {name:<46} {statistics.median(ratios):6.3f}x   ({channels.physics.substeps} substeps)")

    print("physics-step rule: cost per control step relative to one physics step per control step")
    base = None
    for tau in (0.02, 0.0015, 0.001, 0.07 / 136):
        e = scenario("fig4_step_delays", min(args.seconds, 5.0), [f"delay.value={tau}"])
        times = []
        for _ in range(r):
            d = device.simulate(e.plant, e.environment, e.device, e.delay, e.input, e.duration)
            times.append(d.wall_time / (len(d.trace["t"]) - 1))
        cost = statistics.median(times)
        base = base or cost
        print(f"  tau = {tau * 1e3:7.4f} ms: substeps {d.plan.substeps}, {cost * 1e6:7.1f} us per control step, "
              f"{cost / base:5.2f}x")


if __name__ == "__main__":
    main()
