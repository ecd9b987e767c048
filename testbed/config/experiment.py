"""Experiments as TOML files: load, validate and expand them into typed, frozen run configurations.

A file holds one scenario (plant, environment, device, duration, operator input, delay profile, output options)
and optionally a ``[sweep]`` table of dotted keys to lists of values: the scenario is then run once per point of
the Cartesian product of those lists, in file order. Every key is checked: unknown keys, wrong types and
non-physical values raise ``ConfigError`` naming the file and the key, before anything runs.

Optional ``[surrogate]`` and ``[estimator]`` tables put the TP surrogate beside the device (see ``SurrogateConfig``
and ``estimator.Estimator``); the surrogate's TP model is resolved (and its delay domain checked) at load time.

Seeds are explicit: a random component (uniform delay, PRBS, random-phase multisine, estimator noise) takes its
``seed`` key, or derives one from the top-level ``seed``; with neither the file is rejected. The derived seed is
written into the resolved configuration, so a run's JSON and recording say exactly which numbers it drew.
"""

from __future__ import annotations

import copy
import itertools
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from testbed.physics import inputs as _inputs
from testbed.physics import profiles as _profiles
from testbed.config.schema import (apply_override, build_dataclass, kinded, parse_override, read_toml, require_seed, seed_value,
                     set_dotted, shipped_experiment, to_table)
from testbed.physics.device import DeviceConfig, Environment, plan_physics
from testbed.errors import ConfigError
from testbed.online.estimator import Estimator
from testbed.physics.plant import ImpedanceParams

__all__ = ["Experiment", "OutputConfig", "RunConfig", "SurrogateConfig", "SurrogateSpec", "from_config",
           "load_experiment", "parse_override", "shipped_experiment"]


@dataclass(frozen=True)
class OutputConfig:
    """Output options: record the Rerun file (``record``), draw the 3D scene in it (``scene``), and the default
    output directory (``dir``, relative to the current directory) when none is given on the command line."""

    record: bool = True
    scene: bool = True
    dir: str = "runs"


@dataclass(frozen=True)
class RunConfig:
    """duration: simulated time, s; settling_band: relative band for the settling time of step responses."""

    duration: float = 1.0
    settling_band: float = 0.02


@dataclass(frozen=True)
class SurrogateConfig:
    """The ``[surrogate]`` table.

    model: "auto" (build the TP model of ``transform``, or reuse the cached one whose settings hash matches) or
    the path of a TP model file (relative to the experiment file). transform: for "auto", the transform TOML
    (relative to the experiment file; default: the shipped ``paper_transform.toml``), or its resolved table (as
    stored in recordings, which makes them self-describing). clamp: allow tau_hat outside the model's delay
    domain (clamped to it and counted); without it a profile outside the domain is rejected.
    """

    model: str = "auto"
    transform: Any = "paper_transform.toml"
    clamp: bool = False


@dataclass(frozen=True)
class SurrogateSpec:
    """A resolved ``[surrogate]``: the transform configuration ("auto") or the model file, and the domain (s)."""

    clamp: bool
    domain: tuple[float, float]
    transform: Any = None  # transform.TransformConfig for "auto"
    model_path: Path | None = None
    model_hash: str | None = None

    def to_table(self) -> dict[str, Any]:
        table: dict[str, Any] = {"clamp": self.clamp}
        if self.transform is not None:
            table.update(model="auto", transform=dict(self.transform.config))
        else:
            table.update(model=str(self.model_path), model_hash=self.model_hash)
        return table


@dataclass(frozen=True)
class Experiment:
    """One scenario, fully validated; ``runs()`` expands its sweep into single runs.

    ``config`` is the resolved configuration as plain TOML-able data (what was run, seeds included); it is what
    the run's JSON and recording store, and ``from_config(config)`` rebuilds the same experiment from it.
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
    sweep: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    config: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    source: str | None = field(default=None, compare=False)

    @property
    def duration(self) -> float:
        return self.run.duration

    def runs(self) -> list[Experiment]:
        """The single runs of this experiment: itself without a sweep, else one per sweep point."""
        if not self.sweep:
            return [self]
        keys = [key for key, _ in self.sweep]
        out = []
        for values in itertools.product(*(vals for _, vals in self.sweep)):
            raw = copy.deepcopy(dict(self.config))
            raw.pop("sweep", None)
            for key, value in zip(keys, values):
                set_dotted(raw, key, value)
            label = "__".join(f"{key}={_label(value)}" for key, value in zip(keys, values))
            raw["name"] = f"{self.name}__{label}"
            out.append(_build(raw, self.source or "<sweep>"))
        return out


# ------------------------------------------------------------------------------------------------ schema

_TOP_KEYS = {"name": str, "description": str, "seed": int}
_SECTIONS = ("plant", "environment", "device", "run", "input", "delay", "output", "surrogate", "estimator", "sweep")


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _build(raw: dict, source: str) -> Experiment:
    """Validate a raw configuration mapping and build the typed Experiment."""
    where_file = source
    try:
        return _build_unprefixed(raw, source)
    except ConfigError as err:
        message = str(err)
        if message.startswith(where_file):
            raise
        raise ConfigError(f"{where_file}: {message}") from None


def _build_unprefixed(raw: dict, source: str) -> Experiment:
    raw = copy.deepcopy(raw)
    for key, value in raw.items():
        if key in _TOP_KEYS:
            if _TOP_KEYS[key] is int:
                seed_value(key, value)
            if _TOP_KEYS[key] is str and not isinstance(value, str):
                raise ConfigError(f"{key} = {value!r}: expected a string")
        elif key not in _SECTIONS:
            allowed = ", ".join([*_TOP_KEYS, *_SECTIONS])
            raise ConfigError(f"{key}: unknown key or table (allowed: {allowed})")
    name = raw.get("name") or Path(source).stem
    if not isinstance(name, str) or not name or any(c in name for c in '/\\\0'):
        raise ConfigError(f"name = {name!r}: must be a non-empty file-name-safe string")
    raw["name"] = name
    top_seed = raw.get("seed")
    seeds: dict[str, int] = {}

    plant = build_dataclass(ImpedanceParams, raw.get("plant", {}), "plant")
    environment = build_dataclass(Environment, raw.get("environment", {}), "environment")
    device = build_dataclass(DeviceConfig, raw.get("device", {}), "device")
    run = build_dataclass(RunConfig, raw.get("run", {}), "run")
    if run.duration <= 0:
        raise ConfigError(f"run.duration = {run.duration!r}: must be > 0 (s)")
    if not 0 < run.settling_band < 1:
        raise ConfigError(f"run.settling_band = {run.settling_band!r}: must be in (0, 1)")
    if "input" not in raw:
        raise ConfigError("input: required table is missing (e.g. kind = 'step')")
    if "delay" not in raw:
        raise ConfigError("delay: required table is missing (e.g. kind = 'constant')")
    operator = kinded("input", raw["input"], _inputs.KINDS, seeds, top_seed)
    delay = kinded("delay", raw["delay"], _profiles.KINDS, seeds, top_seed)
    output = build_dataclass(OutputConfig, raw.get("output", {}), "output")
    plan_physics(delay, environment, device)  # the buffer must hold the profile's longest delay
    if operator.__class__ is _inputs.Step and operator.time > run.duration:
        raise ConfigError(f"input.time = {operator.time!r}: after the end of the run ({run.duration:g} s)")

    surrogate = None
    if "surrogate" in raw:
        surrogate = _surrogate(raw["surrogate"], source, delay)
    estimator = None
    if "estimator" in raw or surrogate is not None:
        table = dict(raw.get("estimator", {}))
        if table.get("noise", 0):
            require_seed("estimator", table, "with noise > 0", seeds, top_seed)
        estimator = build_dataclass(Estimator, table, "estimator")
    for where, seed in seeds.items():  # write the derived seeds back: the resolved config says what was drawn
        section = raw
        for part in where.split("."):
            section = section[part]
        section["seed"] = seed

    sweep_table = raw.get("sweep", {})
    if not isinstance(sweep_table, dict):
        raise ConfigError("sweep: expected a table of dotted keys to lists of values")
    sweep = []
    for key, values in sweep_table.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"sweep.{key}: expected a non-empty list of values")
        if key.split(".")[0] not in _SECTIONS or key.startswith("sweep"):
            raise ConfigError(f"sweep.{key}: does not name a key of a table (e.g. 'delay.value')")
        for value in values:  # every point must be valid before anything runs
            probe = copy.deepcopy(raw)
            probe.pop("sweep")
            set_dotted(probe, key, value)
            try:
                _build_unprefixed(probe, source)
            except ConfigError as err:
                raise ConfigError(f"sweep.{key} = {value!r}: {err}") from None
        sweep.append((key, tuple(values)))

    resolved = {"name": name, "description": str(raw.get("description", ""))}
    if top_seed is not None:
        resolved["seed"] = top_seed
    resolved.update({
        "plant": to_table(plant), "environment": to_table(environment), "device": to_table(device),
        "run": to_table(run), "input": to_table(operator, _inputs.KINDS), "delay": to_table(delay, _profiles.KINDS),
        "output": to_table(output),
    })
    if surrogate is not None:
        resolved["surrogate"] = surrogate.to_table()
    if estimator is not None:
        resolved["estimator"] = to_table(estimator)
    if sweep:
        resolved["sweep"] = {key: list(values) for key, values in sweep}
    return Experiment(
        name=name, description=resolved["description"], seed=top_seed, plant=plant,
        environment=environment, device=device, run=run, input=operator, delay=delay, output=output,
        surrogate=surrogate, estimator=estimator, sweep=tuple(sweep), config=resolved, source=source,
    )


def _surrogate(table: Any, source: str, delay: _profiles.DelayProfile) -> SurrogateSpec:
    """Resolve the [surrogate] table: the transform config or the model file, and check the delay domain."""
    from testbed.tp import tpmodel
    from testbed.tp import transform

    cfg = build_dataclass(SurrogateConfig, table if isinstance(table, dict) else {"model": table}, "surrogate",
                          skip=("model_hash",))
    base = Path(source).parent if Path(source).is_file() else Path.cwd()
    if cfg.model == "auto":
        if isinstance(cfg.transform, dict):  # resolved inline, e.g. from a recording
            tcfg = transform.config_from_mapping(cfg.transform, f"{source} [surrogate.transform]")
        elif isinstance(cfg.transform, str):
            path = base / cfg.transform
            if not path.is_file():
                path = shipped_experiment(cfg.transform) if not Path(cfg.transform).is_absolute() else path
            tcfg = transform.load_config(path)
        else:
            raise ConfigError(f"surrogate.transform = {cfg.transform!r}: expected a transform TOML path")
        spec = SurrogateSpec(clamp=cfg.clamp, domain=(tcfg.settings.lo, tcfg.settings.hi), transform=tcfg)
    else:
        path = Path(cfg.model)
        path = path if path.is_absolute() else base / path
        model = tpmodel.load(path)  # missing, corrupt or foreign: ModelFileError naming the file
        spec = SurrogateSpec(clamp=cfg.clamp, domain=model.domain, model_path=path.resolve(),
                             model_hash=model.content_hash)
        expected = table.get("model_hash") if isinstance(table, dict) else None
        if expected is not None and expected != spec.model_hash:
            raise ConfigError(f"surrogate.model = {str(path)!r}: content hash {spec.model_hash[:12]}... is not the "
                              f"recorded {str(expected)[:12]}...: a different model file")
    lo, hi = spec.domain
    if (delay.lo < lo or delay.hi > hi) and not cfg.clamp:
        raise ConfigError(f"surrogate: the delay profile spans [{delay.lo:g}, {delay.hi:g}] s, outside the TP "
                          f"model's delay domain [{lo:g}, {hi:g}] s; set surrogate.clamp = true to clamp tau_hat "
                          "into it (counted)")
    return spec


# ------------------------------------------------------------------------------------------------ loading


def load_experiment(path: str | Path, overrides: typing.Iterable[str | tuple[str, Any]] = ()) -> Experiment:
    """Load and validate an experiment file; ``overrides`` are ``key=value`` strings or (key, value) pairs."""
    raw = read_toml(path)
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        apply_override(raw, key, value)
    return _build(raw, str(path))


def from_config(config: Mapping[str, Any], source: str = "<config>") -> Experiment:
    """Rebuild an experiment from a resolved configuration (as stored in a run's JSON or recording)."""
    return _build(copy.deepcopy(dict(config)), source)


