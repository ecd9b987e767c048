"""Robustness of the Table 2 max errors to the identification's excitation seed (README, "Identification").

    python benchmarks/table2_seeds.py [--seeds 1 2 3 4 5 6 7 8]

For each seed of the PRBS excitation, builds the paper's TP model (experiments/paper_transform.toml, diagnostics
off) and prints the max errors of the surrogate in the runs of experiments/table2_constant.toml as ratios to the
paper's, with the vertex count and the dominant-pole error; then the worst ratio per delay over the seeds. About
3 s per seed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed import load_experiment  # noqa: E402
from testbed.config.load import shipped_experiment  # noqa: E402
from testbed.online import surrogate  # noqa: E402
from testbed.physics.device import simulate_grid  # noqa: E402
from testbed.report.paper import TABLE2  # noqa: E402
from testbed.tp import transform  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 9)))
    args = parser.parse_args()
    table2 = load_experiment(shipped_experiment("table2_constant.toml"))  # the validation runs' input and delays
    delays = np.array([r.delay.value for r in table2.runs()])
    paper = np.array([TABLE2[tau][1] for tau in delays])
    _, u, X = simulate_grid(table2.plant, table2.device, delays, table2.input, table2.duration)
    ratios = []
    print("seed  vertices  pole error   max error / paper at " + "  ".join(f"{tau:g} s" for tau in delays))
    for seed in args.seeds:
        config = transform.load_config(overrides=[f"transform.excitation.seed={seed}", "transform.validation=false"])
        model = transform.transform(config).model
        errors = [np.max(np.abs(surrogate.simulate(model, u, np.full(u.shape, tau), config.device.control_dt).y - x))
                  for tau, x in zip(delays, X, strict=True)]
        ratios.append(np.array(errors) / paper)
        print(f"{seed:4d}  {model.n_vertices:8d}  {100 * model.metadata['max_dominant_pole_error']:8.2f} %   "
              + "  ".join(f"{r:9.3f}" for r in ratios[-1]))
    print("worst                              " + "  ".join(f"{r:9.3f}" for r in np.max(ratios, axis=0)))


if __name__ == "__main__":
    main()
