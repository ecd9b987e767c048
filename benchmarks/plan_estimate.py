"""The plan's time estimate beside the measured time of every shipped experiment's run, in one run.

    python benchmarks/plan_estimate.py [--seconds 3] [--only NAME ...]

For each ``experiments/*.toml`` that runs (not a transform, design or workspace file; a sweep: its first point),
at ``run.duration = --seconds``: the run is planned (``testbed.plan``, with an output folder) and run once to build
or load its models and compile its scenes, then run again, timed (``runner.run_one``, its recording and JSON
written). Printed per experiment: the loop (``plan.run_cost_s``' kind), physics steps per control step, the
measured wall time, the plan's estimate (``RunPlan.estimated_s``) and their ratio; last, the range of the ratios.
The estimate is meant to be within 0.5-2.5x (``testbed run --plan`` says "about"; the sweep engine picks its
workers by it): a ratio far from 1 names a loop whose cost constants in ``testbed/execution/plan.py`` are off.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from testbed import load_experiment  # noqa: E402
from testbed.execution.plan import plan  # noqa: E402
from testbed.execution.runner import run_one  # noqa: E402

SKIP = ("transform", "workspace", "tp_design")  # not runs: the transform, design and workspace-map files


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="run.duration of every run (default 3 s)")
    parser.add_argument("--only", nargs="*", help="experiment names (file stems)")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}; every run {args.seconds:g} s simulated, the second of two timed")
    ratios = []
    for path in sorted((ROOT / "experiments").glob("*.toml")):
        if any(s in path.name for s in SKIP) or (args.only and path.stem not in args.only):
            continue
        exp = load_experiment(path, [f"run.duration={args.seconds}"])
        with tempfile.TemporaryDirectory() as tmp:
            (run, *_) = plan(exp, tmp, overwrite=True).runs
            run_one(run, tmp, overwrite=True)  # models built or loaded, scenes compiled
            start = time.perf_counter()
            run_one(run, tmp, overwrite=True)
            wall = time.perf_counter() - start
        e = run.experiment
        kind = "bilateral" if e.bilateral else e.device.model if e.device.model in ("slider", "cartesian3") \
            else "linkage"
        ratios.append(wall / run.estimated_s)
        print(f"  {path.stem:<28} {kind:<10} substeps {run.physics.substeps:>3}   measured {wall:7.3f} s   "
              f"estimated {run.estimated_s:7.3f} s   ratio {wall / run.estimated_s:5.2f}", flush=True)
    if ratios:
        print(f"measured / estimated: {min(ratios):.2f} to {max(ratios):.2f} over {len(ratios)} experiments")


if __name__ == "__main__":
    main()
