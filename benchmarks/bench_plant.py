"""Time of the rightmost characteristic roots of the delayed loop (``plant.impedance_roots``) per delay, against
one OE identification of the same grid delay, side by side.

    python benchmarks/bench_plant.py [--repeats 5]

The transformation computes the exact roots at each of its 137 grid delays (formerly an assert in
tests/test_plant.py; target: under 50 ms per delay, best of the repeats). The ratio to a warm-started OE fit says
how much the exact roots add to the transformation's cost per delay.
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
from testbed.physics import plant  # noqa: E402

PAPER = plant.ImpedanceParams(m=1.0, b=100.0, k=2000.0)
DELAYS = (0.001, 0.03, 0.0701636, 0.1)  # s: short, mid-grid, at the margin, past it
TARGET = 0.050


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    u = np.sign(np.random.default_rng(9).standard_normal(2000))
    b, f = np.array([1e-3, 5e-4]), np.real(np.poly([0.97 + 0.02j, 0.97 - 0.02j]))[1:]
    y = lfilter(np.r_[0.0, b], np.r_[1.0, f], u)
    roots, fits = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for tau in DELAYS:
            plant.impedance_roots(PAPER, tau, 6)
        roots.append((time.perf_counter() - t0) / len(DELAYS))
        t0 = time.perf_counter()
        oe(y, u, 2, 2, 1, 1e-3, init=(b * 1.1, f))
        fits.append(time.perf_counter() - t0)
    r, o = statistics.median(roots), statistics.median(fits)
    print(f"impedance_roots (6 roots): median {1e3 * r:.2f} ms per delay, best {1e3 * min(roots):.2f} ms "
          f"(target {1e3 * TARGET:g} ms: {'met' if min(roots) < TARGET else 'MISSED'})")
    print(f"warm-started OE fit: median {1e3 * o:.2f} ms; roots / fit = {r / o:.2f}")


if __name__ == "__main__":
    main()
