"""TOML configuration helpers shared by experiments and transform files: reading files, checking keys and types
against frozen dataclasses, kinded tables (``kind = ...``), derived seeds, dotted overrides; and the value checks
that the frozen dataclasses share (``finite``, ``seed_value``).

Every failure is a ``ConfigError`` whose message names the key (the caller prefixes the file).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from testbed.errors import ConfigError
from testbed.io.provenance import package_file


def finite(name: str, value: object, unit: str | None = None) -> float:
    """``value`` as a float, or ConfigError naming ``name`` when it is a bool, not a real number or not finite."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"{name} = {value!r}: must be a finite number" + (f" ({unit})" if unit else ""))
    return float(value)


def seed_value(name: str, value: object) -> int:
    """``value`` as an int, or ConfigError naming ``name`` when it is not an integer >= 0 (a bool is not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < 0:
        raise ConfigError(f"{name} = {value!r}: must be an integer >= 0")
    return int(value)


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


def require_seed(where: str, body: dict, why: str, seeds: dict, top_seed: int | None) -> None:
    """Give a random component's table a seed: its own, else one derived from the top-level seed (recorded in
    ``seeds`` under ``where``); with neither, a ConfigError saying why it needs one."""
    if "seed" in body:
        return
    if top_seed is None:
        raise ConfigError(f"{where}.seed: required {why} (or set the top-level seed): runs must be reproducible")
    body["seed"] = seeds[where] = derive_seed(top_seed, where)


def kinded(where: str, table: Any, kinds: dict[str, type], seeds: dict, top_seed: int | None) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table with a 'kind' key")
    kind = table.get("kind")
    if kind not in kinds:
        raise ConfigError(f"{where}.kind = {kind!r}: must be one of {', '.join(kinds)}")
    cls = kinds[kind]
    body = {k: v for k, v in table.items() if k != "kind"}
    if kind in ("uniform", "prbs") or (kind == "multisine" and body.get("phases") == "random"):
        require_seed(where, body, f"for kind = {kind!r}", seeds, top_seed)
    if kind == "table":
        times, values = _points(where, body)
        rest = {k: v for k, v in body.items() if k != "points"}
        obj = build_dataclass(cls, {**rest, "times": list(times), "values": list(values)}, where)
    else:
        if "frequencies" in body and isinstance(body["frequencies"], list):
            body = {**body, "frequencies": tuple(body["frequencies"])}
        obj = build_dataclass(cls, body, where)
    return obj


def set_dotted(raw: dict, key: str, value: Any) -> None:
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
    set_dotted(raw, key, value)


def shipped_experiment(name: str) -> Path:
    """Path of an experiment shipped with the package (``experiments/<name>``)."""
    path = package_file("testbed.experiments", "experiments", name)
    if path is None:
        raise ConfigError(f"experiments/{name}: not shipped with this package")
    return path
