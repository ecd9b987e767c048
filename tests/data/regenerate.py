"""Regenerate the golden recordings of the regression tests (tests/test_regression.py).

    python tests/data/regenerate.py

Each golden is a shipped paper scenario, shortened to 1 s and without the 3D scene to keep the files small:
Table 2 at tau = 0.04752 s (Fig. 9), Fig. 10 (sine delay) and Fig. 11 (random delay). Regenerate only when a
change of the numbers is intended, and say why in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from testbed import load_experiment, run  # noqa: E402
from testbed.config.schema import shipped_experiment  # noqa: E402

GOLDEN = {
    "table2_constant": ["delay.value=0.04752"],
    "fig10_sine_delay": ["run.duration=1.0"],
    "fig11_random_delay": ["run.duration=1.0"],
}


def main() -> None:
    for name, overrides in GOLDEN.items():
        exp = load_experiment(shipped_experiment(f"{name}.toml"), [*overrides, "output.scene=false"])
        (result,) = run(exp, HERE, overwrite=True)
        (HERE / f"{result.name}.json").unlink()  # the recording alone is the golden
        print(result.recording, f"{result.recording.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
