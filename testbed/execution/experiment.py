"""Experiments as TOML files: load, validate and expand them into typed, frozen run configurations.

A file holds one scenario (plant, environment, device, duration, operator input, delay profile, output options)
and optionally a ``[sweep]`` table of dotted keys to lists of values: the scenario is then run once per point of
the Cartesian product of those lists, in file order. Every key is checked against ``testbed.config.schema``
(the reference ``docs/experiments.md`` is rendered from it): unknown keys, wrong types, non-physical values and
the limits raise ``ConfigError`` naming the file and the key, before anything runs, for every point of a sweep.

Optional ``[surrogate]`` and ``[estimator]`` tables put the TP surrogate beside the device (see ``SurrogateConfig``
and ``estimator.Estimator``); loading resolves only the surrogate's paths: its TP model is resolved (built or
reused, its delay domain and its plant checked) by the planning step, ``testbed.plan``.

Seeds are explicit: a random component (uniform delay, PRBS, random-phase multisine, estimator noise) takes its
``seed`` key, or derives one from the top-level ``seed``; with neither the file is rejected. The derived seed is
written into the resolved configuration, so a run's JSON and recording say exactly which numbers it drew; so
are the defaults a single run derives (a chirp's end, a PRBS's bit length and order, the buffer capacity).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from testbed.config import schema
from testbed.config.load import (
    apply_overrides,
    build_dataclass,
    check_depth,
    kinded,
    local_or_shipped,
    parse_override,
    read_toml,
    seeded_table,
    set_dotted,
    shipped_experiment,
    to_table,
)
from testbed.errors import NO_VALUE, ConfigError
from testbed.execution.stability import StabilityConfig
from testbed.online.estimator import Estimator
from testbed.physics import bilateral as _bilateral
from testbed.physics import inputs as _inputs
from testbed.physics import profiles as _profiles
from testbed.physics.device import DeviceConfig, Environment, PhysicsPlan, plan_physics
from testbed.physics.plant import ImpedanceParams

__all__ = ["Experiment", "OutputConfig", "RunConfig", "SurrogateConfig", "SurrogateSpec", "SweepOptions",
           "from_config", "load_experiment", "parse_override", "replicate_seed", "shipped_experiment"]


@dataclass(frozen=True)
class OutputConfig:
    """Output options: record the Rerun file (``record``), draw the 3D scene in it (``scene``), and the default
    output directory (``dir``, relative to the current directory) when none is given on the command line."""

    record: bool = True
    scene: bool = True
    dir: str = "runs"

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.OUTPUT)


@dataclass(frozen=True)
class RunConfig:
    """duration: simulated time, s; settling_band: relative band for the settling time of step responses."""

    duration: float = 1.0
    settling_band: float = 0.02

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.RUN)


@dataclass(frozen=True)
class SurrogateConfig:
    """The ``[surrogate]`` table.

    model: "auto" (the TP model of ``transform`` for this experiment's own plant and device: the transform file's
    settings with its ``[plant]`` and ``[device]`` tables replaced by the experiment's; built, or reused from the
    cache by settings hash) or the path of a TP model file (relative to the experiment file). transform: for
    "auto", the transform TOML (relative to the experiment file; default: the shipped ``paper_transform.toml``),
    or its resolved table (as stored in recordings, which makes them self-describing). clamp: allow tau_hat
    outside the model's delay domain (clamped to it and counted); without it a profile outside the domain is
    rejected. allow_mismatch: run a model file whose plant, environment or control rate differ from the
    experiment's (the summary and the recording then say so); without it such a file is refused.
    """

    model: str = "auto"
    transform: Any = "paper_transform.toml"
    clamp: bool = False
    allow_mismatch: bool = False

    def __post_init__(self) -> None:
        schema.check_fields(self, schema.SURROGATE)


@dataclass(frozen=True)
class SurrogateSpec:
    """A ``[surrogate]`` table resolved without reading any file: which model ("auto": the transform TOML's path
    or its resolved table inline; else the model file's path), clamp and allow_mismatch, and the content hash a
    recording expects of its model file. The planning step (``testbed.execution.plan``) resolves the TP model
    itself, checks its delay domain and whether it belongs to the experiment."""

    clamp: bool
    allow_mismatch: bool = False
    model_path: Path | None = None
    transform_path: Path | None = None
    transform_json: str | None = None  # the resolved transform table, canonical JSON (hashable)
    model_hash: str | None = None

    @property
    def auto(self) -> bool:
        return self.model_path is None

    @property
    def transform_table(self) -> dict[str, Any] | None:
        import json

        return json.loads(self.transform_json) if self.transform_json is not None else None

    def to_table(self) -> dict[str, Any]:
        table: dict[str, Any] = {"clamp": self.clamp, "allow_mismatch": self.allow_mismatch}
        if self.auto:
            table.update(model="auto", transform=self.transform_table if self.transform_json is not None
                         else str(self.transform_path))
        else:
            table.update(model=str(self.model_path))
            if self.model_hash is not None:
                table["model_hash"] = self.model_hash
        return table


@dataclass(frozen=True)
class SweepOptions:
    """The keys of ``[sweep]`` without a dot: how the sweep runs. backend: "local" or "ray" (None: local, unless the
    command line says); jobs: points at once (None: all cores); replicates: runs of every point, each with its own
    spawned top-level seed (``replicate_seed``)."""

    backend: str | None = None
    jobs: int | None = None
    replicates: int = 1

    def to_table(self) -> dict[str, Any]:
        table: dict[str, Any] = {k: v for k, v in (("backend", self.backend), ("jobs", self.jobs)) if v is not None}
        if self.replicates != 1:
            table["replicates"] = self.replicates
        return table


def replicate_seed(seed: int, index: int) -> int:
    """The top-level seed of replicate ``index`` (0-based) of a point: the child ``index`` of
    ``SeedSequence(seed).spawn(...)``, which depends on the seed and the index alone (not on the count of
    replicates, nor on the order the runs are done in), as an integer below 2**63."""
    import numpy as np

    child = np.random.SeedSequence(seed, spawn_key=(index,))
    return int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


#: the random tables (a kind or a table the schema marks ``seeded``) whose own fixed ``seed`` would make every
#: replicate draw the same numbers: today input, delay and estimator; a new random table (a network channel) is
#: one by being declared so in the schema
_SEEDED_TABLES = tuple(t.name for t in schema.EXPERIMENT.tables
                       if (any(k.seeded is not None for k in t.kinds) if isinstance(t, schema.Kinded)
                           else t.seeded is not None))


@dataclass(frozen=True)
class Experiment:
    """One scenario, fully validated; ``runs()`` expands its sweep into single runs.

    ``config`` is the resolved configuration as plain TOML-able data (what was run, seeds and derived defaults
    included; ``seed`` is None without a top-level seed); it is what the run's JSON and recording store, and
    ``from_config(config)`` rebuilds the same experiment from it. ``surrogate_config`` is the checked
    ``[surrogate]`` table (None without one); ``points`` the single runs of a sweep, checked at load.
    """

    name: str
    description: str
    seed: int | None
    plant: ImpedanceParams
    environment: Environment
    device: DeviceConfig
    run: RunConfig
    input: _inputs.OperatorInput
    delay: _profiles.DelayProfile
    output: OutputConfig
    surrogate: SurrogateSpec | None = None
    estimator: Estimator | None = None
    controller: Any = None  # testbed.control.laws.ControllerSpec, or None without a [controller] table
    remote: _bilateral.Remote = _bilateral.Remote()  # [remote]: kind = "spring" (the paper's) or "mujoco"
    delay_forward: _profiles.DelayProfile | None = None  # [delay_forward]: the forward channel (None: no delay)
    operator: _bilateral.Operator = _bilateral.Operator()  # [operator]: a force, or the hand's impedance
    remote_scene: Path | None = None  # the remote MJCF file of kind = "mujoco", resolved and checked
    stability: StabilityConfig | None = None  # the [stability] table: measure the decay rate (summary.stability)
    sweep: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    sweep_options: SweepOptions = field(default_factory=SweepOptions, compare=False)
    config: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    source: str | None = field(default=None, compare=False)
    surrogate_config: SurrogateConfig | None = field(default=None, compare=False)
    points: tuple[Experiment, ...] = field(default=(), compare=False, hash=False, repr=False)

    @property
    def duration(self) -> float:
        return self.run.duration

    @property
    def bilateral(self) -> bool:
        """The remote side is MuJoCo physics (``[remote] kind = "mujoco"``): the loop of ``physics.bilateral``."""
        return self.remote.kind == "mujoco"

    def physics_plan(self) -> PhysicsPlan:
        """The physics step and backward buffer this run uses (the bilateral plan's for kind = "mujoco")."""
        if self.bilateral:
            return _bilateral.plan_channels(self.delay, self.delay_forward, self.remote, self.device).physics
        return plan_physics(self.delay, self.environment, self.device, self.plant)

    def runs(self) -> list[Experiment]:
        """The single runs of this experiment: itself without a sweep, else one per sweep point (in order)."""
        return list(self.points) if self.sweep else [self]


# ------------------------------------------------------------------------------------------------ building

_SECTIONS = ("plant", "environment", "device", "run", "input", "delay", "output", "surrogate", "estimator",
             "controller", "remote", "delay_forward", "operator", "stability", "live", "workspace", "sweep")
assert _SECTIONS == tuple(t.name for t in schema.EXPERIMENT.tables)

#: the key of a delay profile that sets its largest delay (named when the buffer it needs is too long)
_LONGEST = {_profiles.Constant: "delay.value", _profiles.Sine: "delay.offset", _profiles.Uniform: "delay.hi",
            _profiles.Table: "delay.points"}


def _build(raw: dict, source: str) -> Experiment:
    """Validate a raw configuration mapping and build the typed Experiment; errors name ``source``."""
    try:
        check_depth(raw)
        return _experiment(copy.deepcopy(raw), source)
    except ConfigError as err:
        raise err.in_file(source) from None


def _experiment(raw: dict, source: str) -> Experiment:
    for key in raw:
        if key not in schema.EXPERIMENT.allowed():
            raise ConfigError(f"unknown key or table (allowed: {', '.join(schema.EXPERIMENT.allowed())})", key=key)
    sweep, options = _sweep(raw.pop("sweep", {}))
    if options.replicates > 1:
        _check_replicable(raw)
        sweep.append((REPLICATE_KEY, tuple(range(1, options.replicates + 1))))
    scenes: dict[str, tuple[str, Path]] = {}  # the remote scene files found, shared by the points
    # (a sweep's or a workspace map's runs are made from the base: its defaults are derived per run, not here)
    base = _single(raw, source, resolve=not sweep and "workspace" not in raw, scenes=scenes)
    if not sweep:
        return dataclasses.replace(base, sweep_options=options)
    if options.replicates > 1:  # the base wrote its derived seeds into raw: each replicate derives its own
        for table in _SEEDED_TABLES:
            if isinstance(raw.get(table), dict):
                raw[table].pop("seed", None)
    points = tuple(_points(raw, source, sweep, scenes))
    listed = {key: list(values) for key, values in sweep if key != REPLICATE_KEY}
    config = {**base.config, "sweep": {**listed, **options.to_table()}}
    return dataclasses.replace(base, sweep=tuple(sweep), config=config, points=points, sweep_options=options)


#: the sweep axis of ``[sweep] replicates`` (its values 1..N; the runs are named ``...__replicate=<i>``)
REPLICATE_KEY = "replicate"


def _check_replicable(raw: dict) -> None:
    """Replicates need the top-level seed, and no random table with a fixed seed of its own (every replicate
    would draw the same numbers)."""
    if raw.get("seed") is None:
        raise ConfigError("needs the top-level seed (each replicate spawns its own from it)", key="sweep.replicates")
    for table in _SEEDED_TABLES:
        body = raw.get(table)
        if isinstance(body, dict) and "seed" in body:
            raise ConfigError("a fixed seed draws the same numbers in every replicate: remove it (each replicate "
                              "derives its own from the top-level seed)", key=f"{table}.seed", value=body["seed"])


def _sweep(table: Any) -> tuple[list[tuple[str, tuple[Any, ...]]], SweepOptions]:
    """The sweep's keys and value lists, checked (keys of tables, non-empty lists, at most MAX_SWEEP_POINTS), and
    its options (the keys without a dot: ``schema.SWEEP``)."""
    if not isinstance(table, dict):
        raise ConfigError("expected a table of dotted keys to lists of values", key="sweep", value=table)
    reserved = {k: v for k, v in table.items() if "." not in k and k in {key.name for key in schema.SWEEP.keys}}
    options = SweepOptions(**schema.check_table(schema.SWEEP, reserved, "sweep"))
    sweep = []
    for key, values in table.items():
        if key in reserved:
            continue
        if key.split(".")[0] not in _SECTIONS[:-1] or "." not in key:
            raise ConfigError("does not name a key of a table (e.g. 'delay.value'), nor an option of the sweep "
                              f"({', '.join(k.name for k in schema.SWEEP.keys)})", key=f"sweep.{key}")
        if not isinstance(values, list) or not values:
            raise ConfigError("expected a non-empty list of values", key=f"sweep.{key}", value=values)
        sweep.append((key, tuple(values)))
    count = math.prod(len(values) for _, values in sweep) * options.replicates
    if count > schema.MAX_SWEEP_POINTS:
        sizes = " x ".join([*(str(len(values)) for _, values in sweep), *([f"{options.replicates} replicates"]
                                                                          if options.replicates > 1 else [])])
        raise ConfigError(f"{count} runs ({sizes}), above the limit of {schema.MAX_SWEEP_POINTS} runs of one sweep: "
                          "split it into several experiments", key="sweep")
    return sweep, options


def _points(base: dict, source: str, sweep: list[tuple[str, tuple[Any, ...]]],
            scenes: dict[str, tuple[str, Path]] | None = None) -> typing.Iterator[Experiment]:
    """Every point of the sweep built and checked, each under its own run name (linear in the point count);
    ``scenes``: the remote scene files found so far (``_remote``), looked up once per name."""
    keys = [key for key, _ in sweep]
    combos = list(itertools.product(*(values for _, values in sweep)))
    names = _run_names(str(base.get("name") or Path(source).stem), sweep, combos)
    for values, name in zip(combos, names, strict=True):
        raw = copy.deepcopy(base)
        for key, value in zip(keys, values, strict=True):
            if key == REPLICATE_KEY:  # the replicate's own top-level seed, spawned from the experiment's
                raw["seed"] = replicate_seed(base["seed"], value - 1)
            else:
                set_dotted(raw, key, value)
        raw["name"] = name
        try:
            yield _single(raw, source, resolve=True, scenes=scenes)
        except ConfigError as err:
            yield _point_error(err, keys, values)


def _point_error(err: ConfigError, keys: list[str], values: tuple[Any, ...]) -> typing.NoReturn:
    """The error of a sweep point, blamed on the swept key (and value) that caused it, or on the point."""
    if err.key in keys:
        value = values[keys.index(err.key)]
        raise ConfigError(err.reason, key=f"sweep.{err.key}", value=value) from None
    point = ", ".join(f"{k} = {v!r}" for k, v in zip(keys, values, strict=True))
    where = f"{err.key}: " if err.key else ""
    key = f"sweep.{keys[0]}" if len(keys) == 1 else "sweep"
    value = values[0] if len(keys) == 1 else NO_VALUE
    raise ConfigError(f"{where}{err.reason} (at the point {point})", key=key, value=value) from None


def _label(value: Any, precise: bool) -> str:
    """A sweep value in a run name: ``%g`` (``repr`` where %g would not tell the key's values apart)."""
    if isinstance(value, float):
        return repr(value) if precise else f"{value:g}"
    text = str(value)
    return "".join(c if c in schema._NAME_SET else "_" for c in text)


def _run_names(name: str, sweep: list[tuple[str, tuple[Any, ...]]],
               combos: list[tuple[Any, ...]]) -> list[str]:
    """One distinct, safe run name per point: ``<name>__<key>=<label>...``, labels precise enough to tell the
    values of a key apart, and ``__<i>`` (the point's number, from 1) on points that are still alike."""
    precise = []
    for _, values in sweep:
        distinct = set(values) if all(isinstance(v, (int, float, str, bool)) for v in values) else None
        labels = {_label(v, False) for v in distinct} if distinct is not None else None
        precise.append(distinct is not None and labels is not None and len(labels) < len(distinct))
    names = ["__".join([name, *(f"{key}={_label(v, p)}" for (key, _), v, p in zip(sweep, combo, precise,
                                                                                  strict=True))])
             for combo in combos]
    seen: dict[str, int] = {}
    for n in names:
        seen[n] = seen.get(n, 0) + 1
    names = [f"{n}__{i + 1}" if seen[n] > 1 else n for i, n in enumerate(names)]
    for n in names:
        if len(n) > schema.MAX_NAME_LENGTH:
            raise ConfigError(f"the run name {n[:40]!r}... is {len(n)} characters, above the limit of "
                              f"{schema.MAX_NAME_LENGTH}: shorten the name", key="sweep")
    return names


def _section(raw: dict, name: str) -> Any:
    return raw.get(name, {})


def _single(raw: dict, source: str, *, resolve: bool,
            scenes: dict[str, tuple[str, Path]] | None = None) -> Experiment:
    """One scenario (no sweep), checked; ``resolve``: write the defaults it derives into its configuration;
    ``scenes``: as in ``_remote``."""
    top = schema.check_table(schema.EXPERIMENT_TOP, {k: v for k, v in raw.items() if k not in _SECTIONS}, "")
    name = top["name"]
    if name is None:  # the file's name: a safe name too
        name = schema.EXPERIMENT_TOP.key("name").check(Path(source).stem, "name")
    top_seed = top["seed"]
    seeds: dict[str, int] = {}

    plant = build_dataclass(ImpedanceParams, _section(raw, "plant"), "plant")
    environment = build_dataclass(Environment, _section(raw, "environment"), "environment")
    if environment.kind == "virtual_wall" and environment.k is None:  # resolved: the plant's k, written out
        environment = dataclasses.replace(environment, k=plant.k)
    device = build_dataclass(DeviceConfig, _section(raw, "device"), "device")
    if schema.is_device_file(device.model):  # a device file: found as a remote scene is (read by device3)
        device = dataclasses.replace(device, model=_scene_file(device.model, source, "device.model")[0])
    run = build_dataclass(RunConfig, _section(raw, "run"), "run")
    for required in ("input", "delay"):
        if required not in raw:
            example = "step" if required == "input" else "constant"
            raise ConfigError(f"required table is missing (e.g. kind = '{example}')", key=required)
    operator = kinded("input", raw["input"], _inputs.KINDS, seeds, top_seed)
    if isinstance(raw["delay"], dict) and raw["delay"].get("kind") in _PACKET_KINDS:
        raw["delay"] = _packet_paths(raw["delay"], source)
    delay = kinded("delay", raw["delay"], _profiles.KINDS, seeds, top_seed)
    if getattr(delay, "network", False):  # packets: simulated (or replayed) over this run, period defaulted
        delay = _for_run(delay, run.duration, device.control_dt, resolve)
    output = build_dataclass(OutputConfig, _section(raw, "output"), "output")
    if isinstance(raw.get("delay_forward"), dict) and raw["delay_forward"].get("kind") in _PACKET_KINDS:
        raw["delay_forward"] = _packet_paths(raw["delay_forward"], source)
    remote, delay_forward, hand, scene = _remote(raw, source, seeds, top_seed, environment, scenes)
    if getattr(delay_forward, "network", False):  # the forward stream's packets, as the backward one's
        delay_forward = _for_run(delay_forward, run.duration, device.control_dt, resolve)
    if remote.kind == "mujoco" and device.servo(environment) is not None:
        raise ConfigError("the bilateral loop's master is the ideal device; the servo loop runs the single-channel "
                          "loop (spring or virtual wall)", key=f"device.{_servo_key(device)}")
    if remote.kind == "mujoco":  # a deadband's packets cannot be planned before its run: refused first
        _check_deadband(delay, delay_forward, remote, None, None)
    plan = _check_run(operator, delay, environment, device, run, remote, delay_forward, plant, hand)

    surrogate_config = surrogate = None
    if "surrogate" in raw:
        table = raw["surrogate"] if isinstance(raw["surrogate"], dict) else {"model": raw["surrogate"]}
        surrogate_config = build_dataclass(SurrogateConfig, table, "surrogate", skip=("model_hash",))
        surrogate = _surrogate(raw["surrogate"], source, delay)
    controller = None
    if "controller" in raw:
        from testbed.control.laws import controller_spec

        table = raw["controller"]
        if remote.kind == "mujoco" and isinstance(table, dict) and "observer" not in table:
            table = {**table, "observer": "one-port"}  # the only TDPA observer the bilateral loop takes
        controller = controller_spec(schema.check_table(schema.CONTROLLER, table), source)
        if remote.kind == "mujoco":
            _bilateral_controller(controller)
        if controller.kind == "tdpa" and device.servo(environment) is not None:
            raise ConfigError("TDPA's Python law and remote side run on the ideal device; the sampled device runs "
                              "the linear controllers (none, damping, tp) on its readings", key="controller.kind",
                              value="tdpa")
    stability = None
    if "stability" in raw:
        stability = build_dataclass(StabilityConfig, raw["stability"], "stability")
        if not (isinstance(operator, _inputs.Step) and environment.kind == "spring"):
            raise ConfigError("measures a step response against a spring: needs input.kind = 'step' and "
                              "environment.kind = 'spring'", key="stability")
    estimator = None
    if "estimator" in raw or surrogate is not None or (controller is not None and controller.kind == "tp"):
        table = seeded_table(schema.ESTIMATOR, _section(raw, "estimator"), "estimator", seeds, top_seed)
        raw["estimator"] = table
        estimator = build_dataclass(Estimator, table, "estimator")
    _check_deadband(delay, delay_forward, remote, surrogate, estimator)
    if device.model != "slider":  # the three-axis loop (testbed.physics.device3): what it runs, else one line
        from testbed.physics.device3 import check_experiment

        check_experiment(device, environment, delay, remote, controller, surrogate, stability, delay_forward, hand)
    for where, seed in seeds.items():  # write the derived seeds back: the resolved config says what was drawn
        raw[where]["seed"] = seed
    if resolve:
        operator, device = _resolved(operator, device, run, plan)

    resolved: dict[str, Any] = {"name": name, "description": top["description"], "seed": top_seed,
                                "plant": to_table(plant), "environment": to_table(environment),
                                "device": to_table(device), "run": to_table(run),
                                "input": to_table(operator, _inputs.KINDS), "delay": to_table(delay, _profiles.KINDS),
                                "output": to_table(output)}
    if surrogate is not None:
        resolved["surrogate"] = {**to_table(surrogate_config), **surrogate.to_table()}
    if estimator is not None:
        resolved["estimator"] = to_table(estimator)
    if controller is not None:
        resolved["controller"] = controller.to_table()
    if "remote" in raw:
        resolved["remote"] = to_table(remote)
    if delay_forward is not None:
        resolved["delay_forward"] = to_table(delay_forward, _profiles.KINDS)
    if "operator" in raw:
        resolved["operator"] = to_table(hand)
    if stability is not None:
        resolved["stability"] = to_table(stability)
    if "live" in raw:  # read by ``testbed.live`` (a later stage): checked here, kept in the resolved configuration
        resolved["live"] = schema.check_table(schema.LIVE, raw["live"], "live")
    if "workspace" in raw:  # read by ``testbed workspace`` (``execution.workspace``): checked here, kept here
        table = schema.check_table(schema.WORKSPACE, raw["workspace"], "workspace")
        resolved["workspace"] = {k: list(v) if isinstance(v, tuple) else v for k, v in table.items()}
    return Experiment(
        name=name, description=top["description"], seed=top_seed, plant=plant, environment=environment,
        device=device, run=run, input=operator, delay=delay, output=output, surrogate=surrogate,
        estimator=estimator, controller=controller, remote=remote, delay_forward=delay_forward, operator=hand,
        remote_scene=scene, stability=stability, config=resolved, source=source, surrogate_config=surrogate_config,
    )


def require_one_axis(exp, command: str) -> None:
    """ConfigError naming ``device.model`` when ``command``'s analysis, written for the one-axis slider, is asked
    about a three-axis device (its answers would be the slider's, not the device's)."""
    model = getattr(exp.device, "model", "slider")
    if model != "slider":
        raise ConfigError(f"testbed {command} analyses the one-axis slider's loop; a three-axis device has its own "
                          "(docs/devices.md: the linearized loop's roots in the summary)", key="device.model",
                          value=model)


def _servo_key(device: DeviceConfig) -> str:
    """The first ``[device]`` key that makes the device a servo loop (``sampled`` if none departs from its
    default)."""
    default = DeviceConfig()
    for name in ("encoder", "velocity", "velocity_cutoff", "force_limit", "coulomb", "compute_delay"):
        if getattr(device, name) != getattr(default, name):
            return name
    return "sampled"


def _bilateral_controller(controller) -> None:
    """The local controllers the bilateral loop takes (docs/bilateral.md, "Controllers"): none, damping and TDPA's
    one-port observer at the master; the tp design is of the spring loop's TP model, and TDPA's two-port needs a
    passivity controller on the slave side that the forward channel inside MuJoCo's coupling actuator has no
    place for."""
    if controller.kind == "tp":
        raise ConfigError("the tp controller is designed on the spring loop's TP model, not the bilateral loop's: "
                          "use none, damping or tdpa with [remote] kind = 'mujoco'", key="controller.kind",
                          value="tp")
    if controller.kind == "tdpa" and controller.observer != "one-port":
        raise ConfigError("the bilateral loop takes TDPA's one-port observer at the master (observer = 'one-port'); "
                          "the two-port needs a passivity controller on the slave side (docs/bilateral.md, "
                          "\"Controllers\")", key="controller.observer", value=controller.observer)


def _remote(raw: dict, source: str, seeds: dict, top_seed: int | None, environment: Environment,
            scenes: dict[str, tuple[str, Path]] | None = None):
    """(remote, forward delay or None, operator, resolved scene file or None) of the ``[remote]``,
    ``[delay_forward]`` and ``[operator]`` tables, checked against each other: a forward channel and the hand need
    a MuJoCo remote side, whose scene file is found here (its content is checked by the planning step:
    ``execution.plan``, ``bilateral.check_scene`` and ``check_assembly``; loading compiles no scene). ``scenes``:
    remote.scene -> (the value the configuration keeps, the file), filled here: the points of a sweep look a
    scene up once."""
    remote = build_dataclass(_bilateral.Remote, _section(raw, "remote"), "remote")
    hand = build_dataclass(_bilateral.Operator, _section(raw, "operator"), "operator")
    forward = None
    if "delay_forward" in raw:
        forward = kinded("delay_forward", raw["delay_forward"], _profiles.KINDS, seeds, top_seed)
    if remote.kind != "mujoco":
        if forward is not None:
            raise ConfigError("a forward channel needs a remote scene: set [remote] kind = 'mujoco'",
                              key="delay_forward")
        if hand.impedance:
            raise ConfigError("the hand's impedance drives the bilateral loop: set [remote] kind = 'mujoco'",
                              key="operator.kind", value=hand.kind)
        return remote, None, hand, None
    if environment != Environment():
        raise ConfigError("the remote side is the MuJoCo scene of [remote]: leave [environment] at its default",
                          key="environment.kind", value=environment.kind)
    scenes = {} if scenes is None else scenes
    if remote.scene not in scenes:
        scenes[remote.scene] = _scene_file(remote.scene, source)
    kept, scene = scenes[remote.scene]
    return dataclasses.replace(remote, scene=kept), forward, hand, scene


def _scene_file(name: str, source: str, key: str = "remote.scene") -> tuple[str, Path]:
    """(the value ``remote.scene`` (or ``key``: ``device.model``'s device file) keeps in the configuration, the
    file) of a remote scene: found here, read and compiled by the planning step. A shipped scene keeps its name; a
    user's scene the resolved file, so that the configuration finds it again."""
    base = Path(source).parent if Path(source).is_file() else None
    scene = _bilateral.resolve_scene(name, base, key)
    shipped = None
    if Path(name).name == name:
        try:
            shipped = _bilateral.resolve_scene(name, None, key)
        except ConfigError:  # no shipped scene of that name: the user's own
            pass
    return (name if shipped == scene else str(scene)), scene


def _check_deadband(delay, forward, remote, surrogate, estimator) -> None:
    """What a perceptual deadband (``delay.deadband``) is not taken with yet, refused in one line: its packets are
    decided while the loop runs, so nothing may need them before (the surrogates' schedules, NTP's round trips)
    or read the channel as a delay function (the bilateral loop's channels)."""
    for table, profile in (("delay", delay), ("delay_forward", forward)):
        if getattr(profile, "deadband", "off") == "off":
            continue
        if remote.kind == "mujoco":
            raise ConfigError("not taken yet with [remote] kind = 'mujoco': the bilateral loop reads its channels as "
                              "delay functions, a deadband decides its packets as the single-channel loop runs",
                              key=f"{table}.deadband")
        if surrogate is not None:
            raise ConfigError("not taken yet beside a deadband (delay.deadband): a surrogate's schedule is made from "
                              "the packets before the run, a deadband's are decided as it runs", key="surrogate")
        if estimator is not None and estimator.sync == "ntp":
            raise ConfigError("'ntp' is not taken yet beside a deadband (delay.deadband): NTP's offset reads the "
                              "round trips of packets the run has not decided yet; use 'none'", key="estimator.sync")


def _check_run(operator: _inputs.OperatorInput, delay: _profiles.DelayProfile, environment: Environment,
               device: DeviceConfig, run: RunConfig, remote: _bilateral.Remote | None = None,
               forward: _profiles.DelayProfile | None = None, plant: ImpedanceParams | None = None,
               hand: _bilateral.Operator | None = None) -> PhysicsPlan:
    """The checks across tables (``schema.EXPERIMENT.checks``); returns the run's physics plan."""
    dt = device.control_dt
    steps = round(run.duration / dt)
    if steps < 1:
        raise ConfigError(f"shorter than one control step ({dt:g} s)", key="run.duration", value=run.duration)
    if isinstance(operator, _inputs.Step) and operator.time > run.duration:
        raise ConfigError(f"after the end of the run ({run.duration:g} s)", key="input.time", value=operator.time)
    if isinstance(operator, _inputs.PRBS) and operator.hold is not None and operator.hold < dt * (1 - 1e-9):
        raise ConfigError(f"a bit shorter than one control step (device.control_dt = {dt:g} s) is never applied "
                          f"whole ({run.duration / operator.hold:.3g} bits)", key="input.hold", value=operator.hold)
    if remote is not None and remote.kind == "mujoco":
        if plant is not None and hand is not None:
            _bilateral.check_architecture(plant, remote, hand, delay, forward)
        channels = _bilateral.plan_channels(delay, forward, remote, device)
        plan = channels.physics
        if channels.forward_nsample > schema.MAX_BUFFER_SAMPLES:
            raise ConfigError(f"the forward delay buffer would hold {channels.forward_nsample} samples, above the "
                              f"limit of {schema.MAX_BUFFER_SAMPLES} samples", key="delay_forward")
    else:
        plan = plan_physics(delay, environment, device, plant)  # the buffer must hold the profile's longest delay
    if plan.nsample > schema.MAX_BUFFER_SAMPLES:
        key = "device.buffer_capacity" if device.buffer_capacity is not None else _LONGEST.get(type(delay), "delay")
        raise ConfigError(f"the delay buffer would hold {plan.nsample} samples ({plan.capacity:g} s at the physics "
                          f"step {plan.dt:.3g} s), above the limit of {schema.MAX_BUFFER_SAMPLES} samples", key=key,
                          value=device.buffer_capacity if device.buffer_capacity is not None else NO_VALUE)
    if plant is not None:
        _check_integrator(plan, plant, remote, hand)
    memory = schema.run_memory(steps, plan.substeps, not delay.constant or (forward is not None
                                                                           and not forward.constant))
    if memory > schema.MAX_RUN_MEMORY:
        raise ConfigError(f"{steps} control steps of {dt:g} s need about {memory / 2**30:.3g} GiB, above the limit "
                          f"of {schema.MAX_RUN_MEMORY / 2**30:g} GiB", key="run.duration", value=run.duration)
    return plan


#: RK4's stability limit on the negative real axis: |R(z)| <= 1 for z in [-2.785, 0] (R(z) = 1 + z + ... + z^4/24)
RK4_REAL_LIMIT = 2.785


def rk4_amplification(m: float, b: float, k: float, h: float) -> float:
    """The largest |R(lambda h)| over the roots lambda of m s^2 + b s + k (kg, N s/m, N/m) for RK4's step
    h (s), R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24: above 1 the integrated mode grows whatever the physics does."""
    import numpy as np

    z = np.roots([m, b, k]) * h
    return float(np.max(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)))


def _check_integrator(plan: PhysicsPlan, plant: ImpedanceParams, remote: _bilateral.Remote | None,
                      hand: _bilateral.Operator | None) -> None:
    """The modes RK4 integrates inside a physics step stay stable (``rk4_amplification`` <= 1): the handle's
    (mass, damping; the spring too when it is undelayed, an affine actuator inside the stages; the hand's
    impedance riding on it) and the slave's of a MuJoCo remote side (mass, damping and the coupling's own
    stiffness and damping). A delayed force is an input to a step, not part of it. ConfigError naming the key
    whose value puts the mode past the limit, with the figures."""
    h = plan.dt
    modes = []
    impedance = hand is not None and hand.impedance
    m = plant.m + (hand.mass if hand is not None and impedance else 0.0)
    b = plant.b + (hand.damping if hand is not None and impedance else 0.0)
    k = (hand.stiffness if hand is not None and impedance else 0.0) + (0.0 if plan.delayed else plant.k)
    modes.append(("plant", m, b, k, "plant.k" if not plan.delayed else "operator.stiffness"))
    if remote is not None and remote.kind == "mujoco":
        modes.append(("remote", remote.mass, remote.damping + remote.coupling_b, remote.coupling_k,
                      "remote.coupling_k"))
    for table, mass, damping, stiffness, spring in modes:
        growth = rk4_amplification(mass, damping, stiffness, h)
        if growth <= 1 + 1e-9:
            continue
        heavy = f"{table}.m" if table == "plant" else f"{table}.mass"
        over = damping * h / mass > RK4_REAL_LIMIT or stiffness == 0.0
        key = (f"{table}.b" if table == "plant" else "remote.damping") if over else spring
        raise ConfigError(f"with mass {mass:g} kg, damping {damping:g} N s/m and stiffness {stiffness:g} N/m the "
                          f"integrator's mode grows by {growth:.3g} a physics step (h = {h:.3g} s; RK4 is stable up "
                          f"to 1, b h / m = {damping * h / mass:.3g} up to {RK4_REAL_LIMIT}): the run would "
                          f"diverge; lower it, raise {heavy} or set more device.substeps", key=key,
                          value={"plant.b": plant.b, "remote.damping": getattr(remote, "damping", None)}.get(
                              key, stiffness))


def _resolved(operator: _inputs.OperatorInput, device: DeviceConfig, run: RunConfig,
              plan: PhysicsPlan) -> tuple[_inputs.OperatorInput, DeviceConfig]:
    """The input and device with the defaults a single run derives made explicit, exactly as the loop derives
    them (same numbers): a chirp's end t1, a PRBS's bit length and register order, the buffer capacity."""
    dt = device.control_dt
    t_end = round(run.duration / dt) * dt  # the last control instant (device.control_times)
    if isinstance(operator, _inputs.Chirp) and operator.t1 is None:
        operator = dataclasses.replace(operator, t1=max(t_end, operator.t0 + dt))
    if isinstance(operator, _inputs.PRBS):
        hold = operator.hold if operator.hold is not None else dt
        if operator.order is None:
            nbits = max(math.floor((t_end - operator.start) / hold + 1e-9), 0) + 1
            order = min(max(2, math.ceil(math.log2(nbits + 1))), 32)
            operator = dataclasses.replace(operator, order=order)
        operator = dataclasses.replace(operator, hold=hold)
    if device.buffer_capacity is None and plan.delayed and plan.capacity > 0:
        device = dataclasses.replace(device, buffer_capacity=plan.capacity)
    return operator, device


_PACKET_KINDS = ("network", "trace")


def _for_run(delay: Any, duration: float, control_dt: float, resolve: bool) -> Any:
    """A packet delay over this run (its packets simulated or replayed up to ``duration``, its period defaulted to
    ``control_dt``), a trace's content hash recorded when the configuration is resolved."""
    delay = delay.for_run(duration, control_dt)
    if isinstance(delay, _profiles.Trace) and delay.file_hash is None and resolve:
        delay = dataclasses.replace(delay, file_hash=delay.measured().content_hash)
    return delay


def _packet_paths(table: dict, source: str) -> dict:
    """A packet delay's files resolved against the experiment file's folder: the trace CSV (else a shipped one,
    ``experiments/traces/``) and a relative distribution table path in the netem descriptions, made absolute so
    that the resolved configuration (a recording's) finds them from anywhere. Nothing is read here."""
    from testbed.network.netem import resolve_paths
    from testbed.store.provenance import package_file

    base = Path(source).parent if Path(source).is_file() else Path.cwd()
    table = dict(table)
    for key in ("netem", "forward"):
        if isinstance(table.get(key), str):
            table[key] = resolve_paths(table[key], base)
    file = table.get("file")
    if table.get("kind") == "trace" and isinstance(file, str) and file:
        path = Path(file).expanduser()
        if not path.is_absolute():
            shipped = package_file("testbed.experiments", "experiments", file)
            path = base / path if (base / path).is_file() or shipped is None else shipped
        table["file"] = str(path.resolve())
    return table


def _surrogate(table: Any, source: str, delay: _profiles.DelayProfile) -> SurrogateSpec:
    """Resolve the [surrogate] table to paths (nothing is read: the planning step loads the model and checks the
    delay profile against its domain)."""
    import json

    del delay  # checked against the model's domain by the planning step
    cfg = build_dataclass(SurrogateConfig, table if isinstance(table, dict) else {"model": table}, "surrogate",
                          skip=("model_hash",))
    base = Path(source).parent if Path(source).is_file() else Path.cwd()
    expected = table.get("model_hash") if isinstance(table, dict) else None
    if expected is not None and not isinstance(expected, str):
        raise ConfigError(f"surrogate.model_hash = {expected!r}: expected the model file's content hash (a string)")
    if cfg.model == "auto":
        if isinstance(cfg.transform, dict):  # resolved inline, e.g. from a recording
            return SurrogateSpec(clamp=cfg.clamp, allow_mismatch=cfg.allow_mismatch,
                                 transform_json=json.dumps(cfg.transform, sort_keys=True))
        if not isinstance(cfg.transform, str) or not cfg.transform:
            raise ConfigError(f"surrogate.transform = {cfg.transform!r}: expected a transform TOML path")
        path = local_or_shipped(cfg.transform, base)
        return SurrogateSpec(clamp=cfg.clamp, allow_mismatch=cfg.allow_mismatch, transform_path=_absolute(path))
    if not cfg.model:
        raise ConfigError("surrogate.model = '': expected \"auto\" or the path of a TP model file")
    path = Path(cfg.model)
    path = path if path.is_absolute() else base / path
    return SurrogateSpec(clamp=cfg.clamp, allow_mismatch=cfg.allow_mismatch, model_path=_absolute(path),
                         model_hash=expected)


def _absolute(path: Path) -> Path:
    """The path made absolute without following links: a loop of links or a link to nothing is then named as
    given, by the reader that refuses it (``Path.resolve`` would raise, or name the link's target)."""
    import os

    return Path(os.path.abspath(path))


# ------------------------------------------------------------------------------------------------ loading


def load_experiment(path: str | Path, overrides: typing.Iterable[str | tuple[str, Any]] = ()) -> Experiment:
    """Load and validate an experiment file; ``overrides`` are ``key=value`` strings or (key, value) pairs.

    Pure: reads the file (and the transform TOML its ``[surrogate]`` names), writes nothing."""
    raw = read_toml(path)
    try:
        apply_overrides(raw, overrides)
    except ConfigError as err:
        raise err.in_file(str(path)) from None
    return _build(raw, str(path))


def from_config(config: Mapping[str, Any], source: str = "<config>") -> Experiment:
    """Rebuild an experiment from a resolved configuration (as stored in a run's JSON or recording)."""
    return _build(dict(config), source)
