"""The PHANToM Premium 1.5's largest stable spring across its workspace (docs/devices.md, "Stability across the
workspace"): the shipped map experiments/workspace_phantom.toml through the sweep engine (what `testbed workspace`
runs), its exact K_max per delay, its agreement with the measured pressing runs, and the figure
docs/workspace_kmax.png.

    python benchmarks/workspace_map.py [--jobs N] [--out DIR]

- Exact: ``workspace.stiffness_map`` over the experiment's 7 x 7 grid (q1 = 0; 37 poses within the joint limits),
  tip damper 20 N s/m, delays 5, 10, 20 ms.
- Measured: at every pose and delay, the device pushed by a 0.1 N step along (0.5, 0.3, -1) against the spring at
  0.5, 0.8, 0.95, 1.05, 1.25, 2 x K_max for 2 s (666 runs), classed by the decay of the spring's force
  (``axes3.spring_stability``); agreement away from the boundary (|factor - 1| > 0.1) and next to it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from testbed.execution.experiment import load_experiment  # noqa: E402
from testbed.execution.workspace import map_lines  # noqa: E402
from testbed.report.workspace import write_map  # noqa: E402
from testbed.store.provenance import write_atomic  # noqa: E402
from testbed.sweep.workspace import run_map  # noqa: E402

EXPERIMENT = ROOT / "experiments" / "workspace_phantom.toml"
FIGURE = ROOT / "docs" / "workspace_kmax.png"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=None, help="pressing runs at once (default: all cores)")
    parser.add_argument("--out", default=None, help="the runs and the map (default: a temporary folder)")
    args = parser.parse_args()
    exp = load_experiment(EXPERIMENT)
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(args.out or scratch)
        started = time.perf_counter()
        m = run_map(exp, out / "runs", jobs=args.jobs, resume=args.out is not None)
        took = time.perf_counter() - started
        written = write_map(m, out, exp.name)  # the map's JSON, CSV and figure: the figure's bytes copied below
        figure = next(p for p in written if p.suffix == ".png").read_bytes()
    e = m.exact
    print(f"exact K_max (N/m), tip damper {e.b:g} N s/m, q1 = 0; rows q2, columns q3 (rad)")
    for n, tau in enumerate(e.delays):
        print(f"\ndelay {tau * 1e3:g} ms | " + " | ".join(f"{c:.2f}" for c in e.q3))
        for i, a in enumerate(e.q2):
            cells = ["-" if not np.isfinite(v) else f"{v:.0f}" for v in e.k_max[i, :, n]]
            print(f"{a:.2f} | " + " | ".join(cells))
    undecided = int(np.sum(m.measured == "undecided"))
    print(f"\n{int(np.sum(m.measured != ''))} pressing runs in {took:.0f} s (the exact map included), "
          f"{undecided} undecided")
    for line in map_lines(m):
        print(line)
    wrong = [r for r in m.rows() if r["away"] and r["measured"] != r["exact"]]
    for r in wrong:
        print(f"  disagrees: q2 = {r['q2']:g}, q3 = {r['q3']:g}, delay {r['delay'] * 1e3:g} ms, factor "
              f"{r['factor']:g}: {r['measured']} ({r['reason']})")
    write_atomic(FIGURE, figure)
    print(f"figure: {FIGURE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
