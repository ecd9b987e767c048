"""The felt impedance measured on the device beside the exact: the shipped experiments/transparency_wall.toml
(position-force pressed on its 1e4 N/m wall) and transparency_free.toml (position-position in free space), each
also with the other architecture, and transparency_four_channel.toml and transparency_wave.toml pressed on the wall
and in free space (the wall out of reach, no offset), at round trips of 10, 20, 40 and 100 ms (split equally),
each run read back by ``testbed transparency RUN.rrd`` (``execution.measured_transparency``); then the
four-channel loop pressed at 40 ms over its physics step (first order in it), and the four-channel cases
extrapolated to a zero physics step from runs at 64 and 128 substeps (``testbed transparency RUN.rrd --coarse
RUN2.rrd``: 2 Z(h/2) - Z(h)). Figures, not speed.

    python benchmarks/transparency_measured.py [--extrapolated-only]

Prints per case the periods analysed, the largest relative error of the hold-corrected Z_t against the exact
continuous Z_t and against the exact value of the same estimator on the sampled loop, the largest standard error
of the period average, and the fitted mass, damping and stiffness beside the exact fit over the same frequencies.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed.config.load import shipped_experiment  # noqa: E402
from testbed.errors import TestbedError  # noqa: E402
from testbed.execution.experiment import load_experiment  # noqa: E402
from testbed.execution.measured_transparency import recording_transparency  # noqa: E402
from testbed.execution.runner import run  # noqa: E402

TRIPS = (0.01, 0.02, 0.04, 0.1)
FREE = (("remote.wall_x", 0.5), ("input.offset", 0.0))
#: (experiment, architecture, extra --set pairs, label)
CASES = (("transparency_wall", "position-force", (), ""), ("transparency_wall", "position-position", (), ""),
         ("transparency_free", "position-position", (), ""), ("transparency_free", "position-force", (), ""),
         ("transparency_four_channel", "four-channel", (), ""),
         ("transparency_four_channel", "four-channel", FREE, " (free)"),
         ("transparency_wave", "wave", (), ""), ("transparency_wave", "wave", FREE, " (free)"))
#: the four-channel loop's physics steps per control step in the step study ("auto": the plan's rule)
STEPS = ("auto", 8, 32, 64, 128)


#: every run made in this process: its resolved configuration -> its recording (the step study's 40 ms rows and
#: the extrapolation's runs at 64 and 128 substeps are runs of the tables above, made once)
_RUNS: dict[str, Path] = {}


def _recording(out: str, name: str, sets: list) -> Path:
    """The recording of ``name`` with ``sets``: run into a folder of its own under ``out``, unless a run of the
    same resolved configuration was made already."""
    exp = load_experiment(shipped_experiment(f"{name}.toml"), sets)
    key = json.dumps(exp.config, sort_keys=True, default=str)
    if key not in _RUNS:
        folder = Path(out) / f"run{len(_RUNS)}"
        run(exp, folder, overwrite=True)
        _RUNS[key] = folder / f"{exp.name}.rrd"
    return _RUNS[key]


def extrapolated(out: str) -> None:
    """The four-channel cases, free and pressed, at every round trip: Z_t from runs at 64 and 128 substeps and
    extrapolated (``measured_transparency.richardson``), each beside the exact continuous and the exact sampled."""
    print("| case | T (ms) | 64: vs exact, vs sampled | 128: vs exact, vs sampled | extrapolated: vs exact, vs "
          "sampled |")
    print("|---|---:|---|---|---|")
    for extra, label in (((), "pressed"), (FREE, "free")):
        for trip in TRIPS:
            paths, cells = {}, []
            for steps in (64, 128):
                sets = [("device.substeps", steps), ("delay.value", trip / 2), ("delay_forward.value", trip / 2),
                        *extra]
                paths[steps] = _recording(out, "transparency_four_channel", sets)
            try:
                for m in (recording_transparency(paths[64]), recording_transparency(paths[128]),
                          recording_transparency(paths[128], coarse=paths[64])):
                    s = m["summary"]
                    cells.append(f"{s['max_relative_error']:.2e}, {s['max_relative_error_sampled']:.2e}")
            except TestbedError as err:
                cells = [str(err).split(": ", 1)[1], "", ""]
            print(f"| {label} | {1e3 * trip:g} | " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    with tempfile.TemporaryDirectory() as out:
        if "--extrapolated-only" in sys.argv[1:]:
            extrapolated(out)
            return
        tables(out)
        print()
        extrapolated(out)


def tables(out: str) -> None:
    """The shipped cases at every round trip, then the four-channel loop's physics-step study."""
    print("| experiment | architecture | T (ms) | periods | max error vs exact Z_t | max error vs exact sampled | "
          "max std error (N s/m) | fit: mass (kg) | damping (N s/m) | stiffness (N/m) | exact fit |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for name, arch, extra, label in CASES:
        for trip in TRIPS:
            sets = [("remote.architecture", arch), ("delay.value", trip / 2), ("delay_forward.value", trip / 2),
                    *extra]
            _row(out, name + label, arch, f"{1e3 * trip:g}", name, sets)
    print()
    print("| experiment | architecture | substeps | periods | max error vs exact Z_t | max error vs exact sampled |"
          " max std error (N s/m) | fit: mass (kg) | damping (N s/m) | stiffness (N/m) | exact fit |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for steps in STEPS:
        sets = [("device.substeps", steps), ("delay.value", 0.02), ("delay_forward.value", 0.02)]
        _row(out, "transparency_four_channel", "four-channel", str(steps), "transparency_four_channel", sets)


def _row(out: str, label: str, arch: str, column: str, name: str, sets: list) -> None:
    """Measure the recording of ``name`` with ``sets`` (``_recording``) and print one table row."""
    try:
        m = recording_transparency(_recording(out, name, sets))
    except TestbedError as err:  # e.g. the contact released: not a linear loop
        print(f"| {label} | {arch} | {column} | {str(err).split(': ', 1)[1]} |||||||", flush=True)
        return
    s = m["summary"]
    std = max(max(r["z_t_std"]) for r in m["frequencies"])
    f, e = s["fit"], s["fit_exact"]
    print(f"| {label} | {arch} | {column} | {s['periods']} | {s['max_relative_error']:.2e} | "
          f"{s['max_relative_error_sampled']:.2e} | {std:.1e} | {f['mass']:.4g} | {f['damping']:.4g} | "
          f"{f['stiffness']:.4g} | {e['mass']:.4g}, {e['damping']:.4g}, {e['stiffness']:.4g} |", flush=True)


if __name__ == "__main__":
    main()
