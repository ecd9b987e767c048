"""Time of one OE identification warm-started from the neighbouring delay's model against a cold start, side by side.

    python benchmarks/bench_identify.py [--repeats 9]

The transformation identifies 137 delays, each warm-started from its neighbour; this is the case timed
(formerly an assert in tests/test_identify.py; target: best of the warm starts under 20 ms). Same data as that
test: a second-order discrete system with complex poles, 2000 samples of a random binary input, 5 % output noise.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed.ident.identify import oe  # noqa: E402

TS, N = 1e-3, 2000
B = np.array([1e-3, 5e-4])
F = np.real(np.poly([0.97 + 0.02j, 0.97 - 0.02j]))[1:]
TARGET = 0.020


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    u = np.sign(np.random.default_rng(9).standard_normal(N))
    y = lfilter(np.r_[0.0, B], np.r_[1.0, F], u) + 0.05 * np.random.default_rng(10).standard_normal(N)
    neighbour = (B * 1.1, F + np.array([0.002, -0.002]))
    warm, cold = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        oe(y, u, 2, 2, 1, TS, init=neighbour)
        warm.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        oe(y, u, 2, 2, 1, TS)
        cold.append(time.perf_counter() - t0)
    w, c = statistics.median(warm), statistics.median(cold)
    print(f"warm start: median {1e3 * w:.2f} ms, best {1e3 * min(warm):.2f} ms "
          f"(target {1e3 * TARGET:g} ms: {'met' if min(warm) < TARGET else 'MISSED'})")
    print(f"cold start: median {1e3 * c:.2f} ms; warm / cold = {w / c:.2f}")


if __name__ == "__main__":
    main()
