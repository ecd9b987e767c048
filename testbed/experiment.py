"""Experiments as TOML files: load, validate and expand them into typed, frozen run configurations.

A file holds one scenario (plant, environment, device, duration, operator input, delay profile, output options)
and optionally a ``[sweep]`` table of dotted keys to lists of values: the scenario is then run once per point of
the Cartesian product of those lists, in file order. Every key is checked: unknown keys, wrong types and
non-physical values raise ``ConfigError`` naming the file and the key, before anything runs.

Seeds are explicit: a random component (uniform delay, PRBS, random-phase multisine, estimator noise) takes its
``seed`` key, or derives one from the top-level ``seed``; with neither the file is rejected. The derived seed is
written into the resolved configuration, so a run's JSON and recording say exactly which numbers it drew.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from . import inputs as _inputs
from . import profiles as _profiles
from .device import DeviceConfig, Environment, plan_physics
from .errors import ConfigError
from .plant import ImpedanceParams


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
    sweep: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    extras: tuple[tuple[str, Any], ...] = ()
    config: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    source: str | None = field(default=None, compare=False)

    @property
    def duration(self) -> float:
        return self.run.duration

    def section(self, name: str) -> Any:
        """A typed extra section (``surrogate``, ``estimator``, ...) or None when the file has none."""
        return dict(self.extras).get(name)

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
                _set_dotted(raw, key, value)
            label = "__".join(f"{key}={_label(value)}" for key, value in zip(keys, values))
            raw["name"] = f"{self.name}__{label}"
            out.append(_build(raw, self.source or "<sweep>"))
        return out


# ------------------------------------------------------------------------------------------------ schema

#: extra sections (added by later stages: surrogate, estimator, ...): name -> builder(table, where) -> object
EXTRA_SECTIONS: dict[str, typing.Callable[[dict, str, dict], Any]] = {}

_TOP_KEYS = {"name": str, "description": str, "seed": int}
_SECTIONS = ("plant", "environment", "device", "run", "input", "delay", "output", "sweep")


def _type_name(tp: Any) -> str:
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(tp, str(tp))


def _check_type(where: str, key: str, value: Any, annotation: str) -> Any:
    """Check a TOML value against a dataclass field annotation (as a string); return the coerced value."""
    ann = annotation.replace(" ", "")
    optional = "None" in ann
    base = ann.replace("|None", "").replace("None|", "")
    if value is None and optional:
        return None
    if base.startswith("tuple[float") or base.startswith("tuple[tuple"):
        if not isinstance(value, list):
            raise ConfigError(f"{where}.{key} = {value!r}: expected a list")
        return value
    if base == "int|str":  # "auto" or an integer
        if isinstance(value, (int, str)) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{where}.{key} = {value!r}: expected an integer or a string")
    tp = {"float": float, "int": int, "str": str, "bool": bool}.get(base)
    if tp is None:
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}.{key} = {value!r}: expected a number")
        if not math.isfinite(value):
            raise ConfigError(f"{where}.{key} = {value!r}: must be finite")
        return float(value)
    if tp is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f"{where}.{key} = {value!r}: expected an integer")
    if tp is bool and not isinstance(value, bool):
        raise ConfigError(f"{where}.{key} = {value!r}: expected true or false")
    if tp is str and not isinstance(value, str):
        raise ConfigError(f"{where}.{key} = {value!r}: expected a string")
    return value


def build_dataclass(cls: type, table: Mapping[str, Any], where: str, *, skip: tuple[str, ...] = ()) -> Any:
    """Build a validated frozen dataclass from a TOML table: unknown keys and wrong types raise ConfigError."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key, value in table.items():
        if key in skip:
            continue
        if key not in fields:
            allowed = ", ".join(sorted(set(fields) | set(skip)))
            raise ConfigError(f"{where}.{key}: unknown key (allowed: {allowed})")
        kwargs[key] = _check_type(where, key, value, str(fields[key].type))
    missing = [name for name, f in fields.items() if name not in kwargs and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{where}.{missing[0]}: required key is missing")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        message = str(err)
        raise ConfigError(message if message.startswith(where) else f"{where}.{message}") from None
    except TypeError as err:  # a value of the right TOML type that the dataclass cannot take
        raise ConfigError(f"{where}: {err}") from None


def derive_seed(seed: int, section: str) -> int:
    """A component's seed from the experiment's top-level seed: independent streams per component."""
    tag = int.from_bytes(section.encode(), "little")
    return int(np.random.SeedSequence([seed, tag]).generate_state(1)[0])


def _points(where: str, table: dict) -> tuple[tuple[float, ...], tuple[float, ...]]:
    points = table.get("points")
    if not isinstance(points, list) or not points or not all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
        for p in points
    ):
        raise ConfigError(f"{where}.points: expected a list of [time, value] pairs of numbers")
    return tuple(float(p[0]) for p in points), tuple(float(p[1]) for p in points)


def _kinded(where: str, table: Any, kinds: dict[str, type], seeds: dict, top_seed: int | None) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table with a 'kind' key")
    kind = table.get("kind")
    if kind not in kinds:
        raise ConfigError(f"{where}.kind = {kind!r}: must be one of {', '.join(kinds)}")
    cls = kinds[kind]
    body = {k: v for k, v in table.items() if k != "kind"}
    random = kind in ("uniform", "prbs") or (kind == "multisine" and body.get("phases") == "random")
    if random and "seed" not in body:
        if top_seed is None:
            raise ConfigError(f"{where}.seed: required for kind = {kind!r} (or set the top-level seed): "
                              "runs must be reproducible")
        body["seed"] = derive_seed(top_seed, where)
        seeds[where] = body["seed"]
    if kind == "table":
        times, values = _points(where, body)
        rest = {k: v for k, v in body.items() if k != "points"}
        obj = build_dataclass(cls, {**rest, "times": list(times), "values": list(values)}, where)
    else:
        if "frequencies" in body and isinstance(body["frequencies"], list):
            body = {**body, "frequencies": tuple(body["frequencies"])}
        obj = build_dataclass(cls, body, where)
    return obj


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _set_dotted(raw: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = raw
    for part in parts[:-1]:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"{key}: {part!r} is not a table")
        node = child
    node[parts[-1]] = value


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
            if _TOP_KEYS[key] is int and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise ConfigError(f"{key} = {value!r}: expected an integer >= 0")
            if _TOP_KEYS[key] is str and not isinstance(value, str):
                raise ConfigError(f"{key} = {value!r}: expected a string")
        elif key not in _SECTIONS and key not in EXTRA_SECTIONS:
            allowed = ", ".join([*_TOP_KEYS, *_SECTIONS, *EXTRA_SECTIONS])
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
    operator = _kinded("input", raw["input"], _inputs.KINDS, seeds, top_seed)
    delay = _kinded("delay", raw["delay"], _profiles.KINDS, seeds, top_seed)
    output = build_dataclass(OutputConfig, raw.get("output", {}), "output")
    plan_physics(delay, environment, device)  # the buffer must hold the profile's longest delay
    if operator.__class__ is _inputs.Step and operator.time > run.duration:
        raise ConfigError(f"input.time = {operator.time!r}: after the end of the run ({run.duration:g} s)")

    extras = []
    for section, builder in EXTRA_SECTIONS.items():
        if section in raw:
            extras.append((section, builder(raw[section], section, {"seeds": seeds, "top_seed": top_seed,
                                                                        "raw": raw, "source": source})))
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
        if key.split(".")[0] not in (*_SECTIONS, *EXTRA_SECTIONS) or key.startswith("sweep"):
            raise ConfigError(f"sweep.{key}: does not name a key of a table (e.g. 'delay.value')")
        for value in values:  # every point must be valid before anything runs
            probe = copy.deepcopy(raw)
            probe.pop("sweep")
            _set_dotted(probe, key, value)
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
    for section, obj in extras:
        resolved[section] = to_table(obj)
    if sweep:
        resolved["sweep"] = {key: list(values) for key, values in sweep}
    return Experiment(
        name=name, description=resolved["description"], seed=top_seed, plant=plant,
        environment=environment, device=device, run=run, input=operator, delay=delay, output=output,
        sweep=tuple(sweep), extras=tuple(extras), config=resolved, source=source,
    )


def to_table(obj: Any, kinds: Mapping[str, type] | None = None) -> dict[str, Any]:
    """A typed section back to its TOML table, every key resolved (defaults filled in, None left out)."""
    if hasattr(obj, "to_table"):
        return obj.to_table()
    table: dict[str, Any] = {}
    if kinds is not None:
        table["kind"] = next(kind for kind, cls in kinds.items() if cls is type(obj))
    values = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}
    if "times" in values and "values" in values:
        values["points"] = [[t, v] for t, v in zip(values.pop("times"), values.pop("values"))]
    for key, value in values.items():
        if value is None:
            continue
        table[key] = list(value) if isinstance(value, tuple) else value
    return table


# ------------------------------------------------------------------------------------------------ loading

def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` from the command line: the value is read as a TOML value, else taken as a string."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected key=value, e.g. delay.value=0.03")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: empty key")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def read_toml(path: str | Path) -> dict:
    """Read a TOML file; a missing or malformed file is a ConfigError naming it."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a TOML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot be read ({err.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: malformed TOML: {err}") from None


def load_experiment(path: str | Path, overrides: typing.Iterable[str | tuple[str, Any]] = ()) -> Experiment:
    """Load and validate an experiment file; ``overrides`` are ``key=value`` strings or (key, value) pairs."""
    raw = read_toml(path)
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        apply_override(raw, key, value)
    return _build(raw, str(path))


def apply_override(raw: dict, key: str, value: Any) -> None:
    """Set a dotted key. ``sweep.<key>`` sets a sweep list; setting a swept key pins it (removes it from the sweep)."""
    if key.startswith("sweep."):
        sweep = raw.setdefault("sweep", {})
        if not isinstance(sweep, dict):
            raise ConfigError("sweep: expected a table of dotted keys to lists of values")
        sweep[key[len("sweep."):]] = value
        return
    if isinstance(raw.get("sweep"), dict):
        raw["sweep"].pop(key, None)
    _set_dotted(raw, key, value)


def from_config(config: Mapping[str, Any], source: str = "<config>") -> Experiment:
    """Rebuild an experiment from a resolved configuration (as stored in a run's JSON or recording)."""
    return _build(copy.deepcopy(dict(config)), source)


def shipped_experiment(name: str) -> Path:
    """Path of an experiment shipped with the package (``experiments/<name>``)."""
    from importlib import resources

    try:
        path = Path(str(resources.files("testbed.experiments") / name))
        if path.is_file():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    path = Path(__file__).resolve().parent.parent / "experiments" / name
    if not path.is_file():
        raise ConfigError(f"experiments/{name}: not shipped with this package")
    return path
