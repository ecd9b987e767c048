"""Checking a sweep is linear in its size: the time to load (and check every point of) sweeps of N, 2N, 4N points.

    python benchmarks/sweep_check.py [--points 125]

Prints the load time per point and the ratio of successive load times: about 2 per doubling (it was 4 when every
point copied the whole sweep).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed import load_experiment  # noqa: E402

BASE = ('name = "sweep"\nseed = 1\n[run]\nduration = 0.05\n[input]\nkind = "step"\ntime = 0.01\n[delay]\n'
        'kind = "constant"\n')


def seconds(points: int, folder: Path) -> float:
    values = ", ".join(f"{0.001 + 0.06 * i / points:.8f}" for i in range(points))
    path = folder / f"s{points}.toml"
    path.write_text(BASE + f'[sweep]\n"delay.value" = [{values}]\n')
    start = time.perf_counter()
    assert len(load_experiment(path).runs()) == points
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=125, help="the smallest sweep (then 2x and 4x, up to 1000)")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp())
    seconds(10, folder)
    previous = None
    for n in (args.points, 2 * args.points, 4 * args.points, 8 * args.points):
        if n > 1000:
            break
        t = seconds(n, folder)
        ratio = f", x{t / previous:.2f} of the half size" if previous else ""
        print(f"{n:5d} points: {t:.3f} s, {1e6 * t / n:.0f} us per point{ratio}")
        previous = t


if __name__ == "__main__":
    main()
