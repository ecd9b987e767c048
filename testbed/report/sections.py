"""The report's work as tasks: the TP models and the controller designs it reads (cached by their own caches) and
its sections (cached by ``section_cache``), each a function of its inputs that writes its PNGs and run files into a
folder and returns its numbers. ``job.build`` runs them, in parallel processes where they do not depend on one
another, and puts the numbers together.

A section reads only its own inputs and never another section's results: what two sections share is computed once,
by a model or a design task before them, or joined from their numbers afterwards (Fig. 11's row of the packet
table: ``network.fig11_part`` in the paper section, ``network.join_fig11`` in the report).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from testbed import BLAS_THREADS

Say = Callable[[str], None]
Progress = Callable[[str, int, int], None]

#: the TP models the report reads: label -> transform file in experiments/, in the order they are built (the
#: longest chains first: the paper's model, which every section reads, and the stabilized one, which the wide
#: design reads)
MODELS = {"paper": "paper_transform.toml", "stabilized": "stabilized_transform.toml", "hifi": "hifi_transform.toml",
          "rate": "rate_transform.toml", "network": "network_transform.toml"}
#: the controller designs the report reads: label -> design file in experiments/ (``control.DESIGNS``)
DESIGNS = {"tp": "tp_design.toml", "tp_wide": "tp_design_wide.toml"}
#: the model each design is made on (its file's ``[model] transform``): a design starts as soon as its model is
#: built, beside the other models, rather than when every model of the section that reads it is there
DESIGN_MODELS = {"tp": "paper", "tp_wide": "stabilized"}


@dataclass(frozen=True)
class Section:
    """One section: ``models``, the labels of the TP models its key carries (the content hashes of what it
    reads); ``designs``, the controller designs made before it runs."""

    name: str
    models: tuple[str, ...]
    designs: tuple[str, ...] = ()


#: the sections, in the order the report is put together (the longest first where they start together)
SECTIONS = (
    Section("control", ("paper", "stabilized"), ("tp", "tp_wide")),
    Section("network", ("paper", "hifi", "rate", "network")),
    Section("paper", ("paper", "hifi", "rate")),
    Section("conformity", ("paper", "hifi", "rate")),
    Section("zwidth", ()),
    Section("frontier", ()),
    Section("network_certificate", ("paper",), ("tp",)),
    Section("servo", ()),
    Section("workspace", ()),
)


# ------------------------------------------------------------------------------------------------ prerequisites


def build_model(label: str, progress: Progress | None = None) -> None:
    """Build the TP model ``label`` (``MODELS``) into its cache entry, unless it is there."""
    from testbed.config.load import shipped_experiment
    from testbed.tp.transform import cached_models, load_config

    cached_models(load_config(shipped_experiment(MODELS[label])), progress=progress)


def make_design(label: str) -> str:
    """Design the controller ``label`` (``DESIGNS``) into its cache entry, unless it is there; its folder."""
    from testbed.config.load import shipped_experiment
    from testbed.control.laws import design_cache

    return str(design_cache(shipped_experiment(DESIGNS[label])))


# ------------------------------------------------------------------------------------------------ sections


def _run_into(folder: Path, progress: Progress | None):
    """``run(experiment, folder)`` of the report: every run of the experiment, ``progress`` after each."""
    from testbed.execution.runner import run

    def go(exp, out: Path) -> list:
        def run_progress(done: int, total: int, _result, name: str = exp.name) -> None:
            if progress is not None:
                progress(name, done, total)

        return run(exp, out, progress=run_progress, overwrite=True)

    return go


def _write_pngs(files: Path, pngs: dict[str, bytes]) -> None:
    from testbed.store.provenance import write_atomic

    for name, data in pngs.items():
        write_atomic(files / name, data)


def paper_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The paper's experiments and the new models' runs (into ``files/runs``), every number of the paper's
    validation and of the new models, their figures; and Fig. 11's part of the packet table."""
    from testbed.config.load import shipped_experiment
    from testbed.execution.experiment import load_experiment
    from testbed.report import network, new_models, report
    from testbed.tp.tpmodel import TPModel
    from testbed.tp.transform import cached_models, load_config

    _, model, exact = cached_models(load_config())
    models = {label: cached_models(load_config(shipped_experiment(file)))[1]
              for label, file in report.conformity.SHIPPED_MODELS.items()}
    run = _run_into(files / "runs", progress)
    results, experiments = {}, {}
    for i, name in enumerate(report.EXPERIMENTS):
        t0 = time.perf_counter()
        exp = experiments[name] = load_experiment(shipped_experiment(f"{name}.toml"))
        say(f"[paper] experiment {i + 1}/{len(report.EXPERIMENTS)}: {name} ({len(exp.runs())} run(s))")
        results[name] = run(exp, files / "runs" / name)
        timings[f"{name}_s"] = time.perf_counter() - t0
    for i, (name, file, overrides) in enumerate(new_models.RUNS):
        t0 = time.perf_counter()
        exp = experiments[name] = load_experiment(shipped_experiment(file), overrides)
        say(f"[paper] new models, experiment {i + 1}/{len(new_models.RUNS)}: {name} ({len(exp.runs())} run(s))")
        results[name] = run(exp, files / "runs" / name)
        timings[f"{name}_s"] = time.perf_counter() - t0
    say("[paper] numbers and figures of the paper's validation and of the new models")
    t0 = time.perf_counter()
    assert isinstance(model, TPModel) and exact is not None  # the paper's grid kind: scheduled by tau, an exact model
    numbers = report.numbers_of(model, results, experiments)
    numbers.update(report.new_numbers(model, models, results, experiments, numbers))
    pngs = report.paper_figures(model, exact, results, numbers)
    pngs.update(report.new_figures(models, results))
    _write_pngs(files, pngs)
    numbers["_network_fig11"] = network.fig11_part(results["fig11_random_delay"][0])
    timings["figures_s"] = time.perf_counter() - t0
    return numbers


def conformity_section(files: Path, say: Say, progress: Progress | None,
                       timings: dict[str, float]) -> dict[str, Any]:
    """The conformity study: every model beside the device on the shipped delay curves, its figure."""
    from testbed.config.load import shipped_experiment
    from testbed.execution.experiment import load_experiment
    from testbed.report import conformity, report

    studied = [load_experiment(shipped_experiment(file)) for file in conformity.SHIPPED_EXPERIMENTS]
    models = conformity.conformity_models()
    say(f"[conformity] {sum(len(e.runs()) for e in studied)} delay curves x {len(models)} models "
        f"({', '.join(conformity.SHIPPED_EXPERIMENTS)})")
    rows = conformity.conformity_rows(studied, models)
    _write_pngs(files, {"conformity.png": conformity.conformity_figure(rows)})
    return report.conformity_numbers(rows, studied)


def control_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The control section (``report.control``): its numbers and its two figures."""
    from testbed.report import control

    runs = len(control.KINDS) * (len(control.CONDITIONS) + len(control.PAST))
    say(f"[control] {len(control.KINDS)} controllers x {len(control.CONDITIONS)} delay conditions + "
        f"{len(control.PAST)} past the margin ({runs} runs), exact verification; tp design from "
        "experiments/tp_design.toml, tp wide from experiments/tp_design_wide.toml")
    section = control.control_section(progress=progress)
    _write_pngs(files, control.figures(section))
    return {"control": section}


def network_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The section "Under a packet network" (``report.network``, ``network_control``, ``network_models``): the
    packet experiments, the deadband and the controllers, the surrogates beside the device; figures."""
    from testbed.report import network, network_control, network_models

    run = _run_into(files / "runs", progress)
    t0 = time.perf_counter()
    section, results = network.network_section(files, run, say)
    pngs = network.figures(section, results)
    section.update(network_control.section(files, run, say))
    pngs.update(network_control.figures(section))
    timings["network_runs_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    study = network_models.surrogates(files, run, say)
    section["surrogates"] = study.pop("rows")
    section["surrogates_study"] = study
    say("[network] the network surrogate and its floor replayed beside the section's packet experiments")
    section["surrogates_in_experiments"] = network_models.in_experiments(results)
    pngs[network_models.FIGURE] = network_models.figure(section["surrogates"])
    timings["network_surrogates_s"] = time.perf_counter() - t0
    _write_pngs(files, pngs)
    return {"network": section}


def certificate_section(files: Path, say: Say, progress: Progress | None,
                        timings: dict[str, float]) -> dict[str, Any]:
    """The network certificate of the shipped design, with the device under the worst channels inside it."""
    from testbed.report import network_models

    return {"certificate": network_models.certificate(make_design("tp"), say)}


def zwidth_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The exact Z-width edges of the bilateral loop and their figure."""
    from testbed.report import zwidth

    say("[zwidth] exact Z-width edges of the bilateral loop (the measured maps: testbed zwidth "
        "experiments/zwidth_*.toml)")
    numbers = zwidth.zwidth_section()
    _write_pngs(files, {"zwidth_edges.png": zwidth.edge_figure(numbers)})
    return {"zwidth": numbers}


def servo_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The sampled wall's limit cycles: the shipped study run on the device, measured beside the prediction."""
    from testbed.report import servo

    say(f"[servo] the sampled wall's limit cycles (experiments/{servo.EXPERIMENT}, {servo.THRESHOLD}: a few short "
        "pressing runs)")
    curves: dict[str, Any] = {}
    numbers = servo.servo_section(curves)
    _write_pngs(files, {servo.FIGURE: servo.figure(curves)})
    return numbers


def frontier_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The stability-transparency frontier of the bilateral loop (exact) and its figure."""
    from testbed.report import frontier

    say("[frontier] the stability-transparency frontier of the bilateral loop, exact")
    numbers = {"frontier": frontier.frontier_section()}
    _write_pngs(files, {frontier.FIGURE: frontier.figure(numbers)})
    return numbers


def workspace_section(files: Path, say: Say, progress: Progress | None, timings: dict[str, float]) -> dict[str, Any]:
    """The PHANToM's exact K_max across the shipped workspace grid and its figure."""
    from testbed.report import workspace

    say(f"[workspace] the PHANToM's largest stable spring across its workspace, exact (experiments/"
        f"{workspace.EXPERIMENT}; its pressing runs: testbed workspace)")
    numbers, exact = workspace.report_section()
    _write_pngs(files, {workspace.FIGURE: workspace.map_figure(exact)})
    return numbers


COMPUTE: dict[str, Callable[[Path, Say, Progress | None, dict[str, float]], dict[str, Any]]] = {
    "paper": paper_section, "conformity": conformity_section, "control": control_section,
    "network": network_section, "network_certificate": certificate_section, "zwidth": zwidth_section,
    "servo": servo_section, "frontier": frontier_section, "workspace": workspace_section}


def compute(name: str, key: str, say: Say, progress: Progress | None) -> tuple[str, dict[str, float]]:
    """Compute section ``name`` into a staged entry and store it under ``key``; (entry folder, its timings)."""
    import shutil

    from testbed.report import section_cache

    stage = section_cache.staging(name, key)
    timings: dict[str, float] = {}
    try:
        numbers = COMPUTE[name](stage / section_cache.FILES, say, progress, timings)
        return str(section_cache.store(name, key, stage, numbers, timings)), timings
    except BaseException:  # nothing half-written stays in the cache
        shutil.rmtree(stage, ignore_errors=True)
        raise


# ------------------------------------------------------------------------------------------------ worker side

_QUEUE: Any = None


#: the BLAS libraries' thread counts in a worker: one each, since the report's processes take a core each (the
#: matrices are small: a second BLAS thread on a taken core makes LAPACK's eigenvalues of the delay loops' roots
#: up to ten times slower, docs/benchmarks.md); the package's own default, forced in the report's workers
SINGLE_THREADED = BLAS_THREADS


def init_worker(queue: Any) -> None:
    """A worker's initializer (a fresh interpreter: NumPy not imported yet): one BLAS thread; its ``say`` and
    ``progress`` go to the driver through ``queue``."""
    import os
    import signal

    global _QUEUE
    os.environ.update(SINGLE_THREADED)
    _QUEUE = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C for all


def _say(message: str) -> None:
    _QUEUE.put(("say", message))


def _progress(stage: str, done: int, total: int) -> None:
    _QUEUE.put(("progress", stage, done, total))


def task(kind: str, name: str, key: str = "") -> tuple[str, str, Any, float]:
    """Run one task in a worker: ("model", label), ("design", label) or ("section", name, key); returns
    (kind, name, result, wall seconds)."""
    t0 = time.perf_counter()
    result: Any
    if kind == "model":
        build_model(name, _progress)
        result = None
    elif kind == "design":
        result = make_design(name)
    else:
        result = compute(name, key, _say, _progress)
    return kind, name, result, time.perf_counter() - t0
