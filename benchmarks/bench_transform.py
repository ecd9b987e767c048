"""Time of the extended TP model transformation against a plain one-delay-at-a-time loop, side by side.

    python benchmarks/bench_transform.py [--repeats 3]

The transformation proper (the paper's settings: 137 identifications, HOSVD, CNO hull) is timed as
``timings["transform_s"]`` of ``testbed.transform.transform`` (target <= 5 s on the 2-core machine); the
diagnostics around it (validation at the midpoints, exact roots) are printed apart. The plain loop does the same
137 identifications the obvious way: one ``device.simulate`` per delay, then a cold-started ``identify.oe`` (same
criterion and static gain).
Runs are interleaved and the medians printed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed.physics import device  # noqa: E402
from testbed.ident import identify  # noqa: E402
from testbed.physics import profiles  # noqa: E402
from testbed.tp import transform  # noqa: E402


def plain_loop(config) -> float:
    s = config.settings
    start = time.perf_counter()
    gain = transform.resolve_static_gain(config)
    for tau in s.grid():
        run = device.simulate(config.plant, device.Environment(), config.device, profiles.Constant(float(tau)),
                              config.excitation, s.duration)
        identify.oe(run.trace["x_device"], run.trace["f_operator"], s.nb, s.nf, s.nk, config.device.control_dt,
                    static_gain=gain, norm=s.error_norm)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    config = transform.load_config()
    fast, plain, parts = [], [], []
    for _ in range(args.repeats):
        result = transform.transform(config)
        t = result.model.metadata["timings"]
        fast.append(t["transform_s"])
        parts.append(t)
        plain.append(plain_loop(config))
    med = {key: statistics.median(p[key] for p in parts) for key in parts[0]}
    print(f"paper transform: {config.settings.points} delays, {config.settings.duration:g} s of excitation each")
    print(f"transformation (identification + HOSVD + hull): {statistics.median(fast):6.2f} s   (target <= 5 s)")
    print(f"  identification {med['identification_s']:.2f} s, HOSVD {med['hosvd_s'] * 1e3:.1f} ms, "
          f"hull {med['hull_s'] * 1e3:.0f} ms")
    print(f"plain loop (simulate + cold OE, one delay at a time): {statistics.median(plain):6.2f} s   "
          f"ratio {statistics.median(plain) / statistics.median(fast):.2f}x")
    print(f"diagnostics: validation at the midpoints {med['validation_s']:.2f} s, exact roots "
          f"{med['exact_roots_s']:.2f} s, total {med['total_s']:.2f} s")


if __name__ == "__main__":
    main()
