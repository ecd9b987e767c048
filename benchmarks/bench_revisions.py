"""A one-axis recorded run at two revisions of the repository, side by side: the cost of a change to the recorded
loop (the slider's ``testbed.runner.run_one`` with an output directory: device loop, summary, streamed Rerun
recording and JSON, as ``bench_loop.py``'s "with recording").

    python benchmarks/bench_revisions.py BEFORE [AFTER] [--seconds 20] [--repeats 7]

BEFORE and AFTER are git revisions (AFTER defaults to the working tree's HEAD); each is exported with
``git archive`` into a temporary folder and the run is timed there in a fresh interpreter, the two alternately,
``repeats`` times (imports and the first compile outside the timing). Printed: the median of the pairs' ratios
after / before, wall-clock and process CPU time, and the best pair.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: run in the exported tree: one warm-up run, then the timed one (wall s, CPU s as JSON on the last line)
TIMED = """
import json, sys, tempfile, time
from testbed import load_experiment
from testbed.config.load import shipped_experiment
from testbed.execution.runner import run_one
exp = load_experiment(shipped_experiment("fig4_step_delays.toml"),
                      [f"run.duration={sys.argv[1]}", "delay.value=0.02"]).runs()[0]
with tempfile.TemporaryDirectory() as out:
    run_one(exp, out)
    wall, cpu = time.perf_counter(), time.process_time()
    run_one(exp, out, overwrite=True)
    print(json.dumps([time.perf_counter() - wall, time.process_time() - cpu]))
"""


def export(revision: str, into: Path) -> Path:
    """The tree of ``revision`` under ``into`` (git archive; nothing of the working tree)."""
    into.mkdir(parents=True)
    archive = into / "tree.tar"
    with archive.open("wb") as handle:
        subprocess.run(["git", "-C", str(ROOT), "archive", revision], stdout=handle, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into / "tree", filter="data")
    return into / "tree"


def timed(tree: Path, seconds: float) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", TIMED, str(seconds)], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    wall, cpu = json.loads(out.strip().splitlines()[-1])
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after", nargs="?", default="HEAD")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trees = [export(rev, Path(tmp) / name) for rev, name in ((args.before, "before"), (args.after, "after"))]
        wall, cpu = [], []
        for _ in range(args.repeats):
            b, a = timed(trees[0], args.seconds), timed(trees[1], args.seconds)
            wall.append(a[0] / b[0])
            cpu.append(a[1] / b[1])
            print(f"  before {b[0]:.3f} s ({b[1]:.3f} CPU)   after {a[0]:.3f} s ({a[1]:.3f} CPU)", flush=True)
    print(f"{args.after} / {args.before}, one-axis recorded run of {args.seconds:g} s, {args.repeats} pairs: "
          f"wall {statistics.median(wall):.3f}   cpu {statistics.median(cpu):.3f}   best {min(cpu):.3f}")


if __name__ == "__main__":
    main()
