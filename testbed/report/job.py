"""``testbed report``, the main job: the report's tasks run (``sections``: the TP models and controller designs
it reads, then its sections, in parallel processes, each section reused from the section cache when its inputs
did not change, ``section_cache``), their numbers put together, and ``report.json``, ``report.md``, the figures,
every run's files and the TP models' copies written into the report's folder.
"""

from __future__ import annotations

import copy
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from testbed.config.load import shipped_experiment
from testbed.errors import ModelFileError
from testbed.report import section_cache, sections
from testbed.report.markdown import render
from testbed.report.report import CONTROL_ORDER, NEW_ORDER, ORDER
from testbed.store.provenance import versions, write_atomic, write_json
from testbed.tp.transform import load_config, lookup

Say = Callable[[str], None]
Progress = Callable[[str, int, int], None]


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def build(out_dir: str | Path, *, say: Say = _stderr, progress: Progress | None = None,
          jobs: int | None = None) -> dict[str, Any]:
    """Write the report into ``out_dir``; return the numbers of ``report.json``. ``say`` gets one line per stage;
    ``progress(stage, done, total)`` (e.g. a progress bar) follows the transformation and the runs. ``jobs``:
    processes the sections run on (default: the cores this process may use; 1: all in this process, one after
    another). A section whose inputs did not change since a report filled the section cache is reused from it
    (``section_cache``); ``report.json["section_cache"]`` says which were."""
    from testbed.execution.plan import check_destination
    from testbed.sweep.engine import available_cores

    out = Path(out_dir)
    check_destination(out, "--out")  # before any work: a file, a FIFO or a loop of links in the way, read-only
    started = time.perf_counter()
    done = _Tasks(out, say, progress, jobs or available_cores()).run()
    t0 = time.perf_counter()
    numbers = assemble(done)
    for label, folder in (("paper", "tpmodel"), ("hifi", "tpmodel_hifi"), ("rate", "tpmodel_rate")):
        source = done.models[label].directory  # the models' files beside the report
        (out / folder).mkdir(parents=True, exist_ok=True)
        for name in ("tpmodel.npz", "tpmodel.json", "tpmodel_exact.npz", "tpmodel_exact.json"):
            if (source / name).is_file() and (label == "paper" or not name.startswith("tpmodel_exact")):
                shutil.copyfile(source / name, out / folder / name)
    done.timings["report_s"] = time.perf_counter() - t0
    done.timings["total_s"] = time.perf_counter() - started
    numbers["timings"] = done.timings
    numbers["section_cache"] = done.cache
    numbers["versions"] = versions()
    write_json(out / "report.json", numbers)
    write_atomic(out / "report.md", render(numbers))
    return numbers


@dataclass
class _Done:
    """What the tasks of one report left: the TP models' cache lookups (as found before anything was built),
    the sections' entries, the timings (s) and the section cache's flags."""

    models: dict[str, Any] = field(default_factory=dict)
    found: dict[str, str] = field(default_factory=dict)
    sections: dict[str, section_cache.Stored] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    cache: dict[str, dict[str, Any]] = field(default_factory=dict)


#: the TP model each controller design is made on
DESIGN_MODEL = {"tp": "paper", "tp_wide": "stabilized"}


class _Tasks:
    """The driver of one report's tasks (``sections``): models first, then each section's key; a section found
    in the section cache is restored, the others are computed (after the designs they need) on ``jobs``
    processes, each restored into ``out`` as it ends."""

    def __init__(self, out: Path, say: Say, progress: Progress | None, jobs: int) -> None:
        self.out, self.say, self.progress, self.jobs = out, say, progress, max(1, jobs)
        self.done = _Done()
        self.configs: dict[str, Any] = {}
        self.hashes: dict[str, str] = {}
        self.designs: dict[str, str] = {}  # label -> "running" or "done"
        self.state: dict[str, str] = {}  # section -> "waiting", "running" or "done"
        self.keys: dict[str, str] = {}
        self.ready: list[tuple[str, str, str]] = []
        self.pool: Any = None
        self.queue: Any = None
        self.futures: dict[Any, tuple[str, str]] = {}

    def run(self) -> _Done:
        try:
            self._models()
            self._decide()
            while self.ready or self.futures:
                self._step()
                self._decide()
        except BaseException:  # a failed section or a stop (Ctrl-C): the other workers stop at once
            if self.pool is not None:
                for process in list(getattr(self.pool, "_processes", {}).values()):
                    process.terminate()
            raise
        finally:
            if self.pool is not None:
                self.pool.shutdown(wait=True, cancel_futures=True)
                self._drain()  # the workers' last lines, flushed as they ended
        return self.done

    # the TP models, looked up here (content hashes for the keys), built as tasks when missing
    def _models(self) -> None:
        for label, file in sections.MODELS.items():
            t0 = time.perf_counter()
            config = self.configs[label] = load_config(shipped_experiment(file))
            found = lookup(config)
            self.done.found[label] = found.status
            what = f"TP model {config.name}" if label == "paper" else f"model {label} ({file})"
            if found.status == "reused":
                assert found.model is not None
                self.hashes[label], self.done.models[label] = found.model.content_hash, found
                self.say(f"[models] {what}: reused from the cache: {found.directory}")
            else:
                self.say(f"[models] {what}: to build (the entry was {found.status}"
                         f"{': ' + found.reason if found.reason else ''}): {found.directory}")
                self.ready.append(("model", label, ""))
            self.done.timings[_model_timing(label)] = time.perf_counter() - t0

    def _decide(self) -> None:
        for sec in sections.SECTIONS:
            if sec.name not in self.state and all(m in self.hashes for m in sec.models):
                t0 = time.perf_counter()
                key = self.keys[sec.name] = section_cache.section_key(
                    sec.name, {m: self.hashes[m] for m in sec.models})
                stored = section_cache.lookup(sec.name, key)
                self.done.cache[sec.name] = {"key": key, "entry": str(stored.directory), "reused": False,
                                             "found": stored.status}
                if stored.status == "reused":
                    self.say(f"[{sec.name}] reused from the section cache: {stored.directory}")
                    self._restore(sec.name, stored, time.perf_counter() - t0)
                    self.done.cache[sec.name]["reused"] = True
                    continue
                if stored.status == "corrupt":
                    self.say(f"[{sec.name}] the section cache's entry is corrupt ({stored.reason}): recomputed")
                self.state[sec.name] = "waiting"
            if self.state.get(sec.name) == "waiting":
                for d in sec.designs:
                    if d not in self.designs:
                        self.designs[d] = "running"
                        self.ready.append(("design", d, ""))
                if all(self.designs.get(d) == "done" for d in sec.designs):
                    self.state[sec.name] = "running"
                    self.ready.append(("section", sec.name, self.keys[sec.name]))

    def _step(self) -> None:
        if self.jobs == 1:  # in this process, one task after another
            kind, name, key = self.ready.pop(0)
            t0 = time.perf_counter()
            result: Any = None
            if kind == "model":
                sections.build_model(name, self.progress)
            elif kind == "design":
                result = sections.make_design(name)
            else:
                result = sections.compute(name, key, self.say, self.progress)
            self._finished(kind, name, result, time.perf_counter() - t0)
            return
        self._start_pool()
        while self.ready:
            kind, name, key = self.ready.pop(0)
            self.futures[self.pool.submit(sections.task, kind, name, key)] = (kind, name)
        from concurrent.futures import FIRST_COMPLETED, wait

        finished, _ = wait(list(self.futures), timeout=0.1, return_when=FIRST_COMPLETED)
        self._drain()
        for future in finished:
            del self.futures[future]
            self._finished(*future.result())

    def _start_pool(self) -> None:
        if self.pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            context = multiprocessing.get_context("spawn")  # a fresh interpreter: no thread or lock copied
            self.queue = context.Queue()
            self.pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=context,
                                            initializer=sections.init_worker, initargs=(self.queue,))

    def _drain(self) -> None:
        import queue

        while True:
            try:
                message = self.queue.get_nowait()
            except queue.Empty:
                return
            if message[0] == "say":
                self.say(message[1])
            elif self.progress is not None:
                self.progress(*message[1:])

    def _finished(self, kind: str, name: str, result: Any, seconds: float) -> None:
        if kind == "model":
            found = lookup(self.configs[name])
            if found.status != "reused" or found.model is None:
                raise ModelFileError(f"{found.directory}: the model just built cannot be read back ({found.reason})")
            self.hashes[name], self.done.models[name] = found.model.content_hash, found
            self.done.timings[_model_timing(name)] += seconds
            self.say(f"[models] model {name} built and cached in {seconds:.1f} s: {found.directory}")
            for design, model in sections.DESIGN_MODELS.items():  # a model just built: nothing after it is cached
                if model == name and design not in self.designs:
                    self.designs[design] = "running"
                    self.ready.append(("design", design, ""))
        elif kind == "design":
            self.designs[name] = "done"
            self.done.timings[f"design_{name}_s"] = seconds
        else:
            entry, own = result
            t0 = time.perf_counter()
            stored = section_cache.lookup(name, self.keys[name], Path(entry))
            if stored.status != "reused":
                raise ModelFileError(f"{entry}: the section just computed cannot be read back ({stored.reason})")
            self.done.timings.update(own)
            self._restore(name, stored, seconds + time.perf_counter() - t0)
            self.done.cache[name]["entry"] = str(stored.directory)
            if stored.directory.parent != section_cache.cache_root():  # not cached (the cache refused it)
                shutil.rmtree(stored.directory, ignore_errors=True)

    def _restore(self, name: str, stored: section_cache.Stored, seconds: float) -> None:
        t0 = time.perf_counter()
        section_cache.restore(stored.files, self.out)
        self.done.sections[name] = stored
        self.state[name] = "done"
        self.done.timings[f"{name}_s"] = seconds + time.perf_counter() - t0


def _model_timing(label: str) -> str:
    return "tp_model_s" if label == "paper" else f"model_{label}_s"


#: every figure of the report in its order: file, the paper's figure or the section it belongs to
def _all_figures() -> tuple[tuple[str, str], ...]:
    from testbed.report import network, network_control, network_models

    return (*ORDER, *NEW_ORDER, *CONTROL_ORDER, *network.ORDER, *network_control.ORDER,
            (network_models.FIGURE, "Under a packet network, the surrogates beside the device"),
            ("zwidth_edges.png", "Z-width (new)"), ("servo_limit_cycles.png", "The sampled wall's limit cycles (new)"),
            ("frontier_transparency.png", "Stability-transparency frontier (new)"),
            ("workspace_kmax.png", "The PHANToM across its workspace (new)"))


def assemble(done: _Done) -> dict[str, Any]:
    """The numbers of ``report.json`` (timings aside) from the sections' numbers and the models' lookups."""
    from testbed.report import network
    from testbed.report.markdown import caption

    s = {name: copy.deepcopy(stored.numbers) for name, stored in done.sections.items()}
    numbers = s["paper"]
    fig11 = numbers.pop("_network_fig11")
    paper_model = done.models["paper"]
    numbers["model"]["cache"] = {"entry": str(paper_model.directory), "built": done.found["paper"] != "reused"}
    for facts in numbers["new_models"]["models"]:  # the cache's state as this report found it
        label = next(k for k, v in sections.MODELS.items() if f"experiments/{v}" == facts["transform_file"])
        facts["cache_entry"], facts["cache_status"] = str(done.models[label].directory), done.found[label]
    numbers.update(s["conformity"])
    numbers.update(s["control"])
    numbers["network"] = network.join_fig11(s["network"]["network"], fig11)
    certificate = s["network_certificate"]["certificate"]
    reach = numbers["control"].get("largest_stable_delay") or {}
    certificate["constant_delay_margin"] = reach.get("tp")  # the control section's scan
    certificate["constant_delay_margin_scanned_to"] = reach.get("scan_hi_s")
    numbers["network"]["certificate"] = certificate
    numbers.update(s["zwidth"])
    numbers.update(s["servo"])
    numbers.update(s["frontier"])
    numbers.update(s["workspace"])
    pngs = {p.name for stored in done.sections.values() for p in stored.files.glob("*.png")}
    numbers["figures"] = [{"file": file, "paper": ref, "caption": caption(file, numbers)}
                          for file, ref in _all_figures() if file in pngs]
    return numbers
