"""The memory a run needs per control step, measured against the loader's estimate (``schema.run_memory``).

    python benchmarks/run_memory.py [--duration 100]

Runs a recorded square-wave experiment with a timestamp delay estimate, under a constant and a uniform delay, each
in a fresh process, and prints the growth of the peak resident memory per control step beside the estimate the
loader refuses above ``schema.MAX_RUN_MEMORY``; the estimate should stay above the measurement.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import resource, sys, tempfile
from pathlib import Path
sys.path.insert(0, sys.argv[3])
from testbed import load_experiment, run
from testbed.config import schema
from testbed.physics.device import plan_physics
d = Path(tempfile.mkdtemp())
p = d / "m.toml"
delay = "lo = 0.001\nhi = 0.07" if sys.argv[2] == "uniform" else "value = 0.03"
p.write_text(f'name = "m"\nseed = 1\n[run]\nduration = {sys.argv[1]}\n[input]\nkind = "square"\nfrequency = 2.0\n'
             f'[delay]\nkind = "{sys.argv[2]}"\n{delay}\n[estimator]\nkind = "timestamp"\n')
exp = load_experiment(p)
plan = plan_physics(exp.delay, exp.environment, exp.device)
steps = round(exp.duration / exp.device.control_dt)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
run(exp, d / "out")
grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before
estimate = schema.run_memory(steps, plan.substeps, not exp.delay.constant)
print(f"{sys.argv[2]:<9} substeps {plan.substeps}: measured {grown / steps:7.0f} B/step, estimated "
      f"{estimate / steps:7.0f} B/step, ratio estimate/measured {estimate / max(grown, 1):.2f}")
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=100.0, help="s of simulated time per run")
    args = parser.parse_args()
    for kind in ("constant", "uniform"):
        subprocess.run([sys.executable, "-c", CHILD, str(args.duration), kind, str(ROOT)], check=True)


if __name__ == "__main__":
    main()
