"""The planning step: what each run of an experiment will do, decided and checked before anything runs.

``plan(experiment, out_dir)`` resolves every run (every sweep point) to a frozen, printable ``RunPlan``: the
physics plan (substeps, physics step, delay buffer), the TP model of its surrogate (which file, built or cached,
its cache entry and content hash, whether it belongs to the experiment), what the run will cost (memory, time)
and the files it will write. Every check that can fail is made here, for every point, before the first run:
bad destinations, files of earlier runs, two runs of the same name, a model for another plant, a delay profile
outside the model's domain, a remote MuJoCo scene that does not compile or place its bodies (compiled here once
per distinct scene, ``check_scene``: loading compiles no scene), a user's device file that does not compile or
fit the loop (``check_device_file``, also once per file). ``prepare(plan)`` then builds or loads the TP
models, before any run starts; the runner only runs.

Planning reads the transform TOML, the model files and the cache entries; it writes nothing (a probe file shows
that the output folder takes files, and is removed at once).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.execution.experiment import Experiment
from testbed.physics.device import PhysicsPlan
from testbed.store.files import check_folder_path

#: the longest file name most file systems take (bytes); a run's temporary name adds ``.<pid>.tmp``
NAME_MAX = 255
#: rough costs of a run (s), for its time estimate (``run_cost_s``), measured on a quiet 2-core machine
#: (``benchmarks/plan_estimate.py`` prints every shipped experiment's time beside its estimate): per physics step
#: with the surrogate and the recording beside it, by loop (the slider's 15 us is a 7 us ``mj_step`` with the
#: Python and the recording around it; the bilateral loop steps master and slave, in Python at each step)
STEP_COST_S = {"slider": 15e-6, "bilateral": 20e-6, "cartesian3": 10e-6, "linkage": 22e-6}
#: per control step of the three-axis loops' own Python (kinematics, J^T F, the servo's per-joint reads)
CONTROL_COST_S = {"slider": 0.0, "bilateral": 0.0, "cartesian3": 10e-6, "linkage": 35e-6}
#: per control step of the pose-scheduled TP surrogate (its schedule, weights and one matrix exponential a step)
POSE_SURROGATE_COST_S = 0.4e-3
#: per control step of a packet delay (the channel's reception, the receiver's hold, the packet log)
NETWORK_COST_S = 8e-6
#: once per run with a designed controller: its design read and its closed loop's exact delay margin in the summary
DESIGNED_CONTROLLER_COST_S = 0.25
#: rough cost of building the paper's TP model (s), for the time estimate
BUILD_COST_S = 30.0


@dataclass(frozen=True)
class ModelPlan:
    """The TP model of a run's surrogate.

    source: "auto" (the transform for the experiment's own plant and device) or "file"; path: the model file
    (``tpmodel.npz``; for "auto" in its cache entry); cached: the file is there and was built with these
    settings ("auto"), or is the given file; content_hash: of the file (None while it is still to be built);
    domain: (lo, hi) s (forward_domain: the forward delay's, for a model of the bilateral loop scheduled by
    both delays; None otherwise); linearized_for: what a model beside a nonlinear environment stands for, else None;
    mismatches: the differences from the experiment that ``surrogate.allow_mismatch`` let through; table: the
    resolved ``[surrogate]`` table the run records (the transform table inline: the recording rebuilds it);
    unstable: (lo s, hi s, max Re lambda 1/s) of the grid delays where the model's frozen constant-delay system is
    unstable (``tpmodel.unstable_delays``; None: stable on its grid, or still to be built).
    """

    source: str
    path: Path
    cached: bool
    content_hash: str | None
    domain: tuple[float, float]
    cache_entry: Path | None = None
    settings_hash: str | None = None
    linearized_for: str | None = None
    mismatches: tuple[str, ...] = ()
    unstable: tuple[float, float, float] | None = None
    table: dict[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    transform: Any = field(default=None, compare=False, hash=False, repr=False)
    forward_domain: tuple[float, float] | None = None

    def describe(self) -> str:
        if self.source == "file":
            assert self.content_hash is not None  # _model_plan hashes every model it reads
            what = f"model file {self.path} (content hash {self.content_hash[:12]})"
        elif self.cached:
            assert self.content_hash is not None  # _model_plan hashes every model it reads
            what = f"cached TP model {self.path} (content hash {self.content_hash[:12]})"
        else:
            assert self.settings_hash is not None  # _model_plan gives a model to build its settings hash
            what = (f"TP model to build into the cache entry {self.cache_entry} "
                    f"(settings hash {self.settings_hash[:12]})")
        extra = [f"domain [{self.domain[0]:g}, {self.domain[1]:g}] s"]
        if self.linearized_for:
            extra.append(f"linearized for {self.linearized_for}")
        extra += [f"MISMATCH allowed: {m}" for m in self.mismatches]
        if self.unstable is not None:
            extra.append(unstable_words(self.unstable))
        return what + "; " + "; ".join(extra)


def unstable_words(unstable: tuple[float, float, float]) -> str:
    """The instability of a model's frozen system on its grid, in words."""
    lo, hi, worst = unstable
    return (f"UNSTABLE frozen model at tau in [{lo:g}, {hi:g}] s (max Re lambda = {worst:.3g} 1/s): a surrogate "
            "scheduled there diverges")


@dataclass(frozen=True)
class RunPlan:
    """One run, planned: the experiment (a single run), its physics plan, its surrogate's model plan (or None),
    samples (control instants), memory (bytes) and time (s) estimates, and the files it writes (none without
    an output folder)."""

    experiment: Experiment
    physics: PhysicsPlan
    model: ModelPlan | None
    samples: int
    memory_bytes: int
    estimated_s: float
    outputs: tuple[Path, ...] = ()

    @property
    def name(self) -> str:
        return self.experiment.name

    @property
    def config(self) -> dict[str, Any]:
        """The resolved configuration the run records: the experiment's, with its surrogate's model resolved."""
        config = copy.deepcopy(dict(self.experiment.config))
        if self.model is not None:
            config["surrogate"] = copy.deepcopy(self.model.table)
        return config

    def describe(self) -> str:
        p = self.physics
        lines = [f"{self.name}: {self.samples} samples, physics RK4 dt = {p.dt:.6g} s ({p.substeps} substep(s): "
                 f"{p.rule}), delay buffer {p.nsample} samples for up to {p.capacity:g} s"
                 + ("" if p.resolved else " (delay not resolved: zero-order hold below 3 physics steps)"),
                 f"  cost: about {self.memory_bytes / 2**20:.1f} MiB, {self.estimated_s:.1f} s"]
        if self.model is not None:
            lines.append(f"  surrogate: {self.model.describe()}")
        if self.outputs:
            lines.append("  writes: " + ", ".join(str(o) for o in self.outputs))
        return "\n".join(lines)


@dataclass(frozen=True)
class Plan:
    """Every run of an experiment, planned (``plan``); ``summary_csv`` is the sweep's table (None for one run
    or without an output folder); ``overwrite``: earlier runs' files of the same names are replaced."""

    runs: tuple[RunPlan, ...]
    out_dir: Path | None = None
    summary_csv: Path | None = None
    overwrite: bool = False
    sweep_keys: tuple[str, ...] = ()
    experiment: Experiment | None = field(default=None, compare=False, repr=False)  # what was planned
    #: the TP models the planning read (path -> model: a cached or given file), handed to ``prepare`` so that a
    #: model is read once between the plan and the run; models still to be built are not in it
    loaded: dict[Path, Any] = field(default_factory=dict, compare=False, repr=False)

    def models_to_build(self) -> tuple[ModelPlan, ...]:
        seen: dict[Path, ModelPlan] = {}
        for r in self.runs:
            if r.model is not None and not r.model.cached:
                seen.setdefault(r.model.path, r.model)
        return tuple(seen.values())

    def warnings(self) -> tuple[str, ...]:
        """One line per model whose frozen system is unstable at a delay some run is scheduled with (the run
        goes ahead: a model of a loop past its margin is unstable there by right; its surrogate is stopped when
        it diverges, and the summary says so)."""
        out: dict[Path, str] = {}
        for r in self.runs:
            m = r.model
            if m is None or m.unstable is None or m.path in out:
                continue
            lo, hi, _ = m.unstable
            if r.experiment.delay.lo <= hi and r.experiment.delay.hi >= lo:
                out[m.path] = f"{r.name}: surrogate {m.path}: {unstable_words(m.unstable)}"
        return tuple(out.values())

    def __str__(self) -> str:
        total = sum(r.estimated_s for r in self.runs) + BUILD_COST_S * len(self.models_to_build())
        head = (f"{len(self.runs)} run(s)" + (f" -> {self.out_dir}" if self.out_dir is not None else " (no files)")
                + f"; about {total:.0f} s in all")
        lines = [head, *(r.describe() for r in self.runs)]
        if self.summary_csv is not None:
            lines.append(f"sweep table: {self.summary_csv}")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------- surrogate


def _transform_for(exp: Experiment):
    """The transform configuration of an "auto" surrogate, for the experiment's own plant and device: the
    referenced transform's settings (any kind; the file read once) with its plant and its device's control rate
    and interpolation replaced by the experiment's (its substeps and buffer stay the transform's own: they
    follow its delay grid)."""
    from testbed.config.load import apply_override, read_toml
    from testbed.tp import transform

    spec = exp.surrogate
    assert spec is not None  # only runs with a surrogate have a transform
    own = [("plant.m", exp.plant.m), ("plant.b", exp.plant.b), ("plant.k", exp.plant.k),
           ("device.control_dt", exp.device.control_dt), ("device.interp", exp.device.interp)]
    if spec.transform_path is not None:
        raw, source = read_toml(spec.transform_path), str(spec.transform_path)
    else:  # inline (as recordings store it; a fresh copy of the table)
        raw, source = spec.transform_table or {}, f"{exp.source} [surrogate.transform]"
    for key, value in own:
        apply_override(raw, key, value)
    _check_loop(exp, raw, source)
    first = transform.config_from_mapping(raw, source)
    keys = first.transformation.experiment_keys
    if keys is None:
        return first
    for key, value in keys(exp):  # the kind's own keys of the experiment (the bilateral loop's remote side)
        apply_override(raw, key, value)
    return transform.config_from_mapping(raw, source)


def _check_loop(exp: Experiment, raw: dict, source: str) -> None:
    """A transform of the experiment's loop: a kind of the bilateral loop (``loop = "bilateral"``) for
    ``[remote] kind = "mujoco"``, a kind of the spring loop otherwise; else one line naming the transform."""
    from testbed.tp.kinds import KINDS

    table = raw["transform"] if isinstance(raw.get("transform"), dict) else {}
    kind = table.get("kind", "grid")
    if kind not in KINDS:
        return  # the transform's own loader names the unknown kind
    mine, theirs = ("bilateral" if exp.bilateral else _spring_loop(exp)), KINDS[kind].loop
    if "phantom" in (mine, theirs) and mine != theirs:
        what = ("the PHANToM's surrogate needs a transform of kind 'phantom_pose' (e.g. the shipped "
                "phantom_pose_transform.toml)" if mine == "phantom" else
                "a transform of kind 'phantom_pose' models the PHANToM: set device.model = 'phantom_premium_1_5'")
        raise ConfigError(f"{exp.source}: surrogate.transform {source}: kind {kind!r}: {what}")
    if mine != theirs:
        what = ("the bilateral loop ([remote] kind = 'mujoco') needs a transform of kind 'bilateral' (e.g. the "
                "shipped bilateral_transform.toml)" if exp.bilateral else
                "a transform of kind 'bilateral' models the bilateral loop: set [remote] kind = 'mujoco'")
        raise ConfigError(f"{exp.source}: surrogate.transform {source}: kind {kind!r}: {what}")


def _spring_loop(exp: Experiment) -> str:
    """The kind of loop of an experiment against the spring: "phantom" (the PHANToM's three axes, a model scheduled
    by the delay and the pose) or "spring" (the slider's, one axis)."""
    return "phantom" if getattr(exp.device, "model", "slider") == "phantom_premium_1_5" else "spring"


def _bilateral_file_mismatches(exp: Experiment, model) -> tuple[str, ...]:
    """A model file against the experiment's loop: a bilateral model (scheduled by both delays) for the bilateral
    loop only, and its remote side (architecture, the slave, the coupling, the wall, contact) as the experiment's."""
    from testbed.tp.tpmodel import BilateralTPModel, ModesTPModel

    if isinstance(model, ModesTPModel) != (_spring_loop(exp) == "phantom" and not exp.bilateral):
        assert exp.surrogate is not None  # a model file is planned only for an experiment's [surrogate]
        raise ConfigError(f"{exp.source}: surrogate.model = {str(exp.surrogate.model_path)!r}: a model scheduled by "
                          "the delay and the pose is the PHANToM's surrogate, and the PHANToM's surrogate is one")
    bilateral = isinstance(model, BilateralTPModel)
    if bilateral != exp.bilateral:
        assert exp.surrogate is not None  # a model file is planned only for an experiment's [surrogate]
        what = ("the bilateral loop ([remote] kind = 'mujoco') needs a model scheduled by both delays (a transform "
                "of kind 'bilateral')" if exp.bilateral else
                "a model scheduled by both delays of the bilateral loop needs [remote] kind = 'mujoco'")
        raise ConfigError(f"{exp.source}: surrogate.model = {str(exp.surrogate.model_path)!r}: {what}")
    if not bilateral:
        return ()
    from testbed.tp.bilateral_kind import experiment_keys

    table = (model.metadata.get("config") or {}).get("transform") or {}
    out = []
    for key, mine in experiment_keys(exp):
        theirs = table.get(key.split(".", 1)[1])
        if theirs != mine:
            out.append(f"{key}: model {theirs!r}, experiment {mine!r}")
    return tuple(out)


def _linearized_for(exp: Experiment, k: float) -> tuple[str | None, tuple[str, ...]]:
    """What a (linear-spring) TP model stands for beside the experiment's environment, and the environment
    mismatch if its linearization is not that spring."""
    env = exp.environment
    if env.kind == "spring":
        return None, ()
    what = (f"the wall in permanent contact: a spring F_e = k (x - x_wall) with k = {k:g} N/m; the unilateral "
            f"contact (no pull off the wall at x_wall = {env.x_wall:g} m) is not in the model")
    if env.damping != 0.0:
        mismatch = f"environment: model spring without damping, experiment wall with damping {env.damping:g} N s/m"
        return what, (mismatch,)
    return what, ()


def _recorded(metadata: Any, table: str, key: str) -> float | None:
    """A number the model file's metadata records for ``config.<table>.<key>`` (None when it records none, or
    something that is not a finite number: a hand-edited or foreign header is read, never trusted)."""
    node = metadata
    for part in ("config", table, key):
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(node, bool) or not isinstance(node, (int, float)) or not np.isfinite(node):
        return None
    return float(node)


def _file_mismatches(exp: Experiment, metadata: dict) -> tuple[str, ...]:
    """Differences between a model file's plant and control rate (from its metadata) and the experiment's."""
    out = []
    for key in ("m", "b", "k"):
        mine, theirs = getattr(exp.plant, key), _recorded(metadata, "plant", key)
        if theirs is None or theirs != mine:
            out.append(f"plant.{key}: model {theirs if theirs is not None else 'not recorded'}, experiment {mine:g}")
    dt = _recorded(metadata, "device", "control_dt")
    if dt is None or dt != exp.device.control_dt:
        out.append(f"device.control_dt: model {dt if dt is not None else 'not recorded'} s, experiment "
                   f"{exp.device.control_dt:g} s")
    return tuple(out)


def _model_plan(exp: Experiment, loaded: dict[Path, Any] | None = None) -> ModelPlan:
    """The run's ``ModelPlan``; the model it read (a cached entry's, or the given file's) goes into ``loaded``."""
    from testbed.tp import tpmodel

    spec = exp.surrogate
    assert spec is not None  # plan_run plans a model only for an experiment with a [surrogate]
    where = f"{exp.source}: " if exp.source else ""
    if spec.auto:
        from testbed.tp import transform

        tcfg = _transform_for(exp)
        # the cache's own check (a file in the way, a folder where a model file goes: ConfigError); a stale or
        # corrupt entry is rebuilt. The entry holds the files of the transform's kind.
        found = transform.lookup(tcfg)
        entry = found.directory
        path = entry / "tpmodel.npz"
        cached = found.status == "reused"
        digest = found.model.content_hash if cached and found.model is not None else None  # reused: lookup loaded it
        if not cached:  # it will be built there: the cache must take it (checked now, not after the build)
            transform.check_folder(entry, f"{where}TP model cache entry (TESTBED_CACHE)", tcfg.transformation.files)
        linearized, env_mismatch = _linearized_for(exp, exp.plant.k)
        if env_mismatch and not spec.allow_mismatch:
            raise ConfigError(f"{where}surrogate: {env_mismatch[0]}; set surrogate.allow_mismatch = true to run "
                              "it anyway")
        table = {"model": "auto", "transform": copy.deepcopy(dict(tcfg.config)), "clamp": spec.clamp,
                 "allow_mismatch": spec.allow_mismatch}
        unstable = tpmodel.unstable_delays(found.model) if found.model is not None else None
        forward = ((float(tcfg.settings.forward_lo), float(tcfg.settings.forward_hi))
                   if hasattr(tcfg.settings, "forward_lo") else None)
        if cached and loaded is not None and found.model is not None:
            loaded[path] = found.model
        return ModelPlan("auto", path, cached, digest, tcfg.domain, entry,
                         tcfg.settings_hash, linearized, env_mismatch, unstable, table, tcfg, forward)
    assert spec.model_path is not None  # not auto
    model = tpmodel.load(spec.model_path)  # missing, corrupt or foreign: ModelFileError naming the file
    if spec.model_hash is not None and spec.model_hash != model.content_hash:
        raise ConfigError(f"{where}surrogate.model = {str(spec.model_path)!r}: content hash "
                          f"{model.content_hash[:12]}... is not the recorded {spec.model_hash[:12]}...: a different "
                          "model file")
    k = _recorded(model.metadata, "plant", "k")
    k = exp.plant.k if k is None else k
    linearized, env_mismatch = _linearized_for(exp, k)
    mismatches = _file_mismatches(exp, dict(model.metadata)) + env_mismatch + _bilateral_file_mismatches(exp, model)
    if mismatches and not spec.allow_mismatch:
        raise ConfigError(f"{where}surrogate.model = {str(spec.model_path)!r} was built for another experiment: "
                          f"{'; '.join(mismatches)}; set surrogate.allow_mismatch = true to run it anyway")
    table = {"model": str(spec.model_path), "model_hash": model.content_hash, "clamp": spec.clamp,
             "allow_mismatch": spec.allow_mismatch}
    if loaded is not None:
        loaded[spec.model_path] = model
    return ModelPlan("file", spec.model_path, True, model.content_hash, model.domain, None, None, linearized,
                     mismatches, tpmodel.unstable_delays(model), table,
                     forward_domain=getattr(model, "forward_domain", None))


def _check_network(exp: Experiment, model: ModelPlan) -> bool:
    """A network model (``tp.network_model``) follows held packet samples: refused beside any other delay. True
    for a network model."""
    from testbed.physics.profiles import KINDS
    from testbed.tp import network_model

    network = (model.transform.kind == network_model.TRANSFORM_KIND if model.source == "auto"
               else _file_kind(model.path) == network_model.TRANSFORM_KIND)
    if network:
        kind = next((k for k, cls in KINDS.items() if type(exp.delay) is cls), type(exp.delay).__name__)
        network_model.check_followable(kind, f"{exp.source}: " if exp.source else "")
    return network


def _file_kind(path: Path) -> str | None:
    from testbed.tp import tpmodel

    return tpmodel.load(path).metadata.get("kind")


def _check_domain(exp: Experiment, model: ModelPlan, midpoint: float | None = None) -> None:
    """The delays the run schedules its model with inside the model's domain, or clamping asked for. A network
    model (``midpoint``: half the physics step, s) schedules its flow by the held sample's window at the
    midpoint of each physics step, the age + h/2 (``online.network_surrogate``), not by the age itself."""
    assert exp.surrogate is not None  # plan_run checks the domain of a run with a [surrogate] only
    lo, hi = model.domain
    delay = exp.delay
    shift = midpoint or 0.0
    if (delay.lo + shift < lo or delay.hi + shift > hi) and not exp.surrogate.clamp:
        where = f"{exp.source}: " if exp.source else ""
        what = ("the delay profile spans" if midpoint is None else
                f"the held sample's window at the physics steps' midpoints (its age + {shift:g} s) spans")
        raise ConfigError(f"{where}surrogate: {what} [{delay.lo + shift:g}, {delay.hi + shift:g}] s, outside the "
                          f"TP model's delay domain [{lo:g}, {hi:g}] s; set surrogate.clamp = true to clamp tau_hat "
                          "into it (counted)")
    if model.forward_domain is not None and not exp.surrogate.clamp:
        lo, hi = model.forward_domain
        forward = exp.delay_forward
        flo, fhi = (0.0, 0.0) if forward is None else (float(forward.lo), float(forward.hi))
        if flo < lo or fhi > hi:
            where = f"{exp.source}: " if exp.source else ""
            raise ConfigError(f"{where}surrogate: the forward delay ([delay_forward]) spans [{flo:g}, {fhi:g}] s, "
                              f"outside the TP model's forward domain [{lo:g}, {hi:g}] s; set surrogate.clamp = true "
                              "to clamp it (counted)")


# -------------------------------------------------------------------------------------------- destination


def check_destination(out_dir: Path, where: str) -> None:
    """An output folder that is a folder (or can be made one) and can be written into, else one line naming it
    (a file, a FIFO or a loop of links at it or above it, a name too long: ``store.files.check_folder_path``)."""
    found = check_folder_path(out_dir)
    if found.problem is not None:
        if found.at == out_dir:
            raise ConfigError(f"{where} {out_dir}: {found.problem}")
        raise ConfigError(f"{where} {out_dir}: {found.at} {found.problem} (the folder cannot be made)")
    base = found.base
    if not _writable(base):
        what = "folder" if base == out_dir else f"folder {base} (where it would be made)"
        raise ConfigError(f"{where} {out_dir}: the {what} is not writable")


def _writable(folder: Path) -> bool:
    """The folder takes a new file: its mode allows it and a probe file can be made (and is removed at once):
    the mode alone misleads root, a read-only file system or an immutable folder."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    probe = folder / f".testbed-probe.{os.getpid()}.tmp"
    try:
        probe.touch(exist_ok=True)
        probe.unlink()
    except OSError:
        return False
    return True


def _outputs(exp: Experiment, out_dir: Path) -> tuple[Path, ...]:
    files = [out_dir / f"{exp.name}.json"]
    if exp.output.record:
        files.insert(0, out_dir / f"{exp.name}.rrd")
    return tuple(files)


def check_outputs(planned: Plan) -> None:
    """The plan's files checked again (``plan`` checked them when it was made): what a sweep calls once it holds
    the folder's lock, since another run may have written the folder in between."""
    if planned.out_dir is not None:
        files = [f for r in planned.runs for f in r.outputs]
        _check_outputs(files + ([planned.summary_csv] if planned.summary_csv is not None else []), planned.overwrite)


def _check_outputs(files: list[Path], overwrite: bool) -> None:
    for path in files:
        longest = len(f".{path.name}.{2**22}.tmp".encode())
        if longest > NAME_MAX:
            raise ConfigError(f"run name {path.stem!r}: {len(path.stem)} characters make file names of "
                              f"{longest} bytes, above the {NAME_MAX} a file system takes")
        if path.is_dir():
            raise ConfigError(f"{path}: a folder is where this run's file goes: remove or rename it")
        if path.exists() and not overwrite:
            raise ConfigError(f"{path}: exists (an earlier run of the same name); choose another output folder or "
                              "name, pass --overwrite (overwrite=True) to replace it, or --resume (resume=True) to "
                              "keep the finished runs and run the rest")


# ---------------------------------------------------------------------------------------------- planning


def check_scene(exp: Experiment) -> None:
    """The remote MJCF scene of a bilateral run read, attached into the device scene and compiled (once per
    distinct scene and process, ``bilateral.check_assembly``: not per sweep point); ConfigError naming the
    experiment file and ``remote.scene`` if it does not compile or its bodies are not where the loop needs them."""
    from testbed.physics import bilateral

    assert exp.remote_scene is not None  # resolved by the loader for [remote] kind = "mujoco"
    with _naming_the_file(exp):
        bilateral.check_assembly(exp.remote, exp.remote_scene)


def check_device_file(exp: Experiment) -> None:
    """A user's device file (``[device] model = "....xml"``) compiled and checked, with its start pose (once per
    file, version and process, ``device3.check_device_file``: not per sweep point, not at load); ConfigError
    naming the experiment file and the key."""
    from testbed.physics import device3

    setup = device3.setup_of(exp.device, exp.environment)
    assert setup is not None  # a device file is a three-axis model
    with _naming_the_file(exp):
        device3.check_device_file(setup)


@contextlib.contextmanager
def _naming_the_file(exp: Experiment):
    """A ConfigError raised inside, naming the experiment's file (if it has one)."""
    try:
        yield
    except ConfigError as err:
        raise err.in_file(exp.source) if exp.source else err from None


def check_design(exp: Experiment) -> None:
    """The design config of a ``tp`` controller designed on first use (``controller.design = "auto"``) checked
    before anything runs: its keys, its model's transform file and that transform's checks across tables
    (``control.design.load_config``: nothing is designed here). ConfigError naming the file and the key."""
    assert exp.controller is not None and exp.controller.config_path is not None
    path = exp.controller.config_path
    stat = path.stat()
    _check_design_file(path, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=16)
def _check_design_file(path: Path, mtime_ns: int, size: int) -> None:
    """``check_design`` once per design file, version (its modification time and size) and process: a sweep's
    points share it, an edited file is checked again, a refused file raises every time (exceptions are not
    cached)."""
    from testbed.control.design import load_config

    load_config(path)


def run_cost_s(exp: Experiment, physics, steps: int) -> float:
    """A rough estimate of a run's time (s): ``steps`` control steps of its loop, each of its physics steps at the
    loop's cost (``STEP_COST_S``) beside the loop's own cost per control step (``CONTROL_COST_S``, the pose
    surrogate's, a packet delay's), and once a designed controller's summary. A three-axis sampled servo advances
    its own physics steps per servo period, which its plan (``physics``, the delay buffer's) does not count: they
    are taken from ``servo3.substeps``. An estimate for the plan's display and the sweep engine's choice of
    workers, within 0.5-2.5x of the measured times on a quiet machine (``benchmarks/plan_estimate.py``)."""
    model = exp.device.model
    kind = "bilateral" if exp.bilateral else "slider" if model == "slider" else \
        "cartesian3" if model == "cartesian3" else "linkage"  # the PHANToM or a device file of the user's
    substeps = physics.substeps
    if kind in ("cartesian3", "linkage") and exp.device.servo(exp.environment) is not None:
        from testbed.physics import device3, servo3

        setup = device3.setup_of(exp.device, exp.environment)
        assert setup is not None  # a three-axis model
        substeps = servo3.substeps(exp.plant, exp.device, setup.pose, setup.model)
    per_step = substeps * STEP_COST_S[kind] + CONTROL_COST_S[kind]
    if exp.surrogate is not None and kind in ("cartesian3", "linkage"):
        per_step += POSE_SURROGATE_COST_S
    per_step += NETWORK_COST_S * sum(bool(getattr(d, "network", False)) for d in (exp.delay, exp.delay_forward))
    designed = exp.controller is not None and exp.controller.kind == "tp"  # a design file, or its folder
    return steps * per_step + (DESIGNED_CONTROLLER_COST_S if designed else 0.0)


def _model_key(exp: Experiment) -> tuple:
    """What a run's model plan depends on: sweep points that share it share one plan (checking a sweep stays
    linear in its size, with one model look-up per distinct model)."""
    return (exp.surrogate, exp.plant, exp.environment, exp.device.control_dt, exp.device.interp, exp.source)


def plan_run(exp: Experiment, out_dir: Path | None = None, *, models: dict | None = None,
             loaded: dict[Path, Any] | None = None) -> RunPlan:
    """Plan one run (no sweep): physics, model, cost, outputs (see ``plan``); ``models`` memoizes model plans
    across the runs of a sweep; ``loaded`` collects the TP models read on the way (``Plan.loaded``)."""
    if exp.sweep:
        raise ConfigError(f"{exp.name}: a sweep plans one run per point: use plan()")
    physics = exp.physics_plan()  # plan_physics, or the bilateral loop's plan for [remote] kind = "mujoco"
    if exp.bilateral and exp.device.model == "slider":  # (the three-axis remote scene is remote3's: built by it)
        check_scene(exp)
    if schema.is_device_file(exp.device.model):
        check_device_file(exp)
    if exp.controller is not None and exp.controller.config_path is not None:
        check_design(exp)
    model = None
    if exp.surrogate is not None:
        models = {} if models is None else models
        key = _model_key(exp)
        if key not in models:
            models[key] = _model_plan(exp, loaded)
        model = models[key]
        network = _check_network(exp, model)
        _check_domain(exp, model, physics.dt / 2 if network else None)
    samples = round(exp.duration / exp.device.control_dt) + 1
    # the estimate the experiment's limit is checked with at load (schema.MAX_RUN_MEMORY), not checked again
    memory = schema.run_memory(samples - 1, physics.substeps, not exp.delay.constant)
    estimated = run_cost_s(exp, physics, samples - 1)
    outputs = _outputs(exp, out_dir) if out_dir is not None else ()
    return RunPlan(exp, physics, model, samples, memory, estimated, outputs)


def plan(experiment: Experiment, out_dir: str | Path | None = None, *, overwrite: bool = False,
         where: str = "out_dir") -> Plan:
    """Plan every run of ``experiment`` (each sweep point) and check it all before anything runs.

    out_dir: the output folder (None: no files); overwrite: replace files of earlier runs of the same names
    (else refused); where: how the folder was given, for messages ("--out", "output.dir"). Raises ConfigError
    (or ModelFileError) with one line naming the key, file or value.
    """
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        check_destination(out, where)
    runs = experiment.runs()
    names: dict[str, int] = {}
    for i, single in enumerate(runs):
        if single.name in names:
            raise ConfigError(f"{experiment.source or experiment.name}: sweep points {names[single.name] + 1} and "
                              f"{i + 1} are both named {single.name!r}: their files would overwrite each other "
                              "(give distinct values)")
        names[single.name] = i
    models: dict = {}
    loaded: dict[Path, Any] = {}
    planned = tuple(plan_run(single, out, models=models, loaded=loaded) for single in runs)
    csv = out / f"{experiment.name}.csv" if out is not None and experiment.sweep else None
    if out is not None:
        files = [f for r in planned for f in r.outputs] + ([csv] if csv is not None else [])
        _check_outputs(files, overwrite)
    return Plan(planned, out, csv, overwrite, tuple(key for key, _ in experiment.sweep), experiment, loaded)


# ----------------------------------------------------------------------------------------------- prepare


def stale_temporaries(folder: Path) -> list[Path]:
    """Temporary files ``.<name>.<pid>.tmp`` in ``folder`` whose writing process is gone (pid not alive)."""
    if not folder.is_dir():
        return []
    stale = []
    for path in folder.glob(".*.tmp"):
        pid_text = path.name[:-len(".tmp")].rpartition(".")[2]
        if not pid_text.isdigit():
            continue
        pid = int(pid_text)
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            stale.append(path)
        except PermissionError:
            pass  # alive, someone else's
    return stale


def prepare(planned: Plan, progress=None) -> dict[Path, Any]:
    """Build (or load) every TP model the plan names, before any run starts: path -> TPModel (one the planning
    read already, ``Plan.loaded``, is not read again). Temporary files in the output folder that no live process
    owns (left by a killed run) are removed."""
    if planned.out_dir is not None:
        for path in stale_temporaries(planned.out_dir):
            path.unlink(missing_ok=True)
    models: dict[Path, Any] = {}
    for r in planned.runs:
        m = r.model
        if m is None or m.path in models:
            continue
        # imported here, for a run with a model: the transform's imports (SciPy's optimizers, 0.35 s) are not a
        # plain sweep's, whose first point they would hold back
        from testbed.tp import tpmodel, transform

        if m.path in planned.loaded:
            models[m.path] = planned.loaded[m.path]
        elif m.source == "auto":  # any kind: the cache builds through the kind the config carries
            models[m.path] = transform.build_or_load(m.transform, progress=progress)
        else:
            models[m.path] = tpmodel.load(m.path)
    return models

