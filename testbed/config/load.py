"""Reading configuration files into checked values: TOML files (bounded nesting), ``--set`` overrides, dotted
keys, derived seeds, and the tables of a file built through the schema (``build_dataclass`` for a plain table,
``kinded`` for a table with a ``kind``), and a typed section back to its table (``to_table``).

Pure: nothing here writes a file; the only files read are the TOML files named.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError


def read_toml(path: str | Path) -> dict:
    """Read a TOML file; a missing, unreadable, malformed or too deeply nested file is a ConfigError naming it, as
    is a path that is no regular file (a directory, a FIFO, a device, a loop of links: never opened for a blocking
    read) and a file above ``schema.MAX_FILE_BYTES`` (``store.files.read_bounded``)."""
    from testbed.store.files import read_bounded

    path = Path(path)
    file = str(path)
    data = read_bounded(path, schema.MAX_FILE_BYTES, lambda reason: ConfigError(reason, file=file))
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark (some editors write one) is not content
    except UnicodeDecodeError as err:
        raise ConfigError(f"not UTF-8 text (byte {err.start}); a TOML file is UTF-8", file=file) from None
    raw = _loads(text, file)
    check_depth(raw, file)
    return raw


def _loads(text: str, file: str | None) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"malformed TOML: {err}", file=file) from None
    except RecursionError:
        raise ConfigError(f"nested too deeply to parse (the limit is {schema.MAX_DEPTH} levels)", file=file) from None


def check_depth(raw: Mapping[str, Any], file: str | None = None) -> None:
    """ConfigError naming the first top-level key whose value nests deeper than ``schema.MAX_DEPTH``."""
    for key, value in raw.items():
        levels = schema.depth(value) + 1
        if levels > schema.MAX_DEPTH:
            raise ConfigError(f"nested {levels}{'+' if levels > schema.MAX_DEPTH + 1 else ''} levels deep, above "
                              f"the limit of {schema.MAX_DEPTH}", key=key, file=file)


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` from the command line: the value is read as a TOML value, else taken as a string. A value
    with a line break is refused (it would silently end the value)."""
    if "=" not in text:
        raise ConfigError("expected key=value, e.g. delay.value=0.03", key="--set", value=text)
    key, value = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError("empty key", key="--set", value=text)
    if any(c in value for c in "\n\r"):
        raise ConfigError("a value is one line: it holds a line break", key=f"--set {key}", value=value)
    try:
        parsed = _loads(f"v = {value}", None)["v"]
    except ConfigError as err:
        if "nested" in err.reason:
            raise ConfigError(err.reason, key=f"--set {key}") from None
        parsed = value
    return key, parsed


def set_dotted(raw: dict, key: str, value: Any) -> None:
    """Set ``a.b.c`` in nested tables, creating the tables on the way."""
    parts = key.split(".")
    node = raw
    for part in parts[:-1]:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"{part!r} is not a table", key=key)
        node = child
    node[parts[-1]] = value


def apply_override(raw: dict, key: str, value: Any) -> None:
    """Set a dotted key. ``sweep.<key>`` sets a sweep list; setting a swept key pins it (removes it from the sweep)."""
    if key.startswith("sweep."):
        sweep = raw.setdefault("sweep", {})
        if not isinstance(sweep, dict):
            raise ConfigError("expected a table of dotted keys to lists of values", key="sweep")
        sweep[key[len("sweep."):]] = value
        return
    if isinstance(raw.get("sweep"), dict):
        raw["sweep"].pop(key, None)
    set_dotted(raw, key, value)


def apply_overrides(raw: dict, overrides) -> None:
    """Apply ``key=value`` strings or (key, value) pairs, in order."""
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        apply_override(raw, key, value)


def shipped_experiment(name: str) -> Path:
    """Path of an experiment shipped with the package (``experiments/<name>``)."""
    from testbed.store.provenance import package_file

    path = package_file("testbed.experiments", "experiments", name)
    if path is None:
        raise ConfigError("not shipped with this package", key=f"experiments/{name}")
    return path


def local_or_shipped(name: str, base: Path) -> Path:
    """The file ``name`` names: absolute, or relative to ``base`` when anything is there (a file, but also a
    folder, a FIFO or a broken link: its reader then says what is wrong with it), else the shipped experiment of
    that name (``shipped_experiment``)."""
    import os

    path = Path(name)
    if path.is_absolute():
        return path
    local = base / path
    return local if os.path.lexists(local) else shipped_experiment(name)


def shipped_folder() -> Path | None:
    """The folder of the shipped experiments (package data ``testbed.experiments``, else a source checkout's
    ``experiments/``), or None."""
    from importlib import resources

    from testbed.store.provenance import PACKAGE_DIR

    try:  # an installed data folder without __init__.py is a namespace package: a MultiplexedPath, whose str() is
        # no path; its entries are real paths
        files = resources.files("testbed.experiments")
        folder = next((Path(str(entry)).parent for entry in files.iterdir() if entry.name.endswith(".toml")), None)
        if folder is not None and folder.is_dir():
            return folder
    except (ModuleNotFoundError, TypeError, FileNotFoundError, NotADirectoryError):
        pass
    folder = PACKAGE_DIR.parent / "experiments"
    return folder if folder.is_dir() else None


def find_experiment(name: str | Path, cwd: Path | None = None) -> tuple[Path, bool]:
    """The file a command line names: (path, shipped). ``name`` relative to ``cwd`` (default: the current folder)
    when anything is there (its reader says what is wrong with it), else, for a bare name with or without
    ``.toml``, the shipped experiment of that name (``shipped=True``); else the path as given (its reader then
    says that no such file exists)."""
    import os

    path = Path(name)
    here = path if path.is_absolute() else (cwd or Path.cwd()) / path
    if os.path.lexists(here) or path.is_absolute() or len(path.parts) != 1:
        return path, False
    for candidate in (path.name, f"{path.name}.toml"):
        if candidate.endswith(".toml") and (found := _shipped_or_none(candidate)) is not None:
            return found, True
    return path, False


def _shipped_or_none(name: str) -> Path | None:
    from testbed.store.provenance import package_file

    return package_file("testbed.experiments", "experiments", name)


def shipped_experiments() -> list[tuple[str, str, str]]:
    """Every shipped TOML file: (name without ``.toml``, what it is, its description), by name. What it is: an
    ``experiment`` (``testbed run``), a ``sweep`` (an experiment with a [sweep] table), a ``transform``
    (``testbed transform``, a [transform] table) or a ``design`` (``testbed design``, a [design] table)."""
    folder = shipped_folder()
    if folder is None:
        return []
    out = []
    for path in sorted(folder.glob("*.toml")):
        raw = read_toml(path)
        what = ("transform" if isinstance(raw.get("transform"), dict) else
                "design" if isinstance(raw.get("design"), dict) else
                "sweep" if isinstance(raw.get("sweep"), dict) else "experiment")
        out.append((path.stem, what, str(raw.get("description", ""))))
    return out


#: the keys of an experiment whose value is a file or folder path: given on the command line (``--set``), a
#: relative one names a file of the current folder (as a shell argument does), not one beside the experiment file
#: (the keys of a file that can also name a shipped one keep that when nothing of the name is here)
COMMAND_LINE_PATHS = {"surrogate.model": False, "controller.design": False, "surrogate.transform": True,
                      "controller.design_config": True, "remote.scene": True, "delay.file": True,
                      "delay_forward.file": True, "model.model": False, "model.transform": True,
                      "device.model": True}  # (device.model: a device file, ending in .xml; else a device's name)


def command_line_overrides(overrides, cwd: Path | None = None) -> list[tuple[str, Any]]:
    """``--set`` strings parsed (``parse_override``), a relative path of ``COMMAND_LINE_PATHS`` made absolute
    against ``cwd`` (default: the current folder): always for a key that names no shipped file, when anything of
    that name is there for one that can (else it stays as given: beside the experiment file, else shipped)."""
    import os

    base = cwd or Path.cwd()
    out = []
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        shipped = COMMAND_LINE_PATHS.get(key)
        if key == "device.model" and isinstance(value, str) and not schema.is_device_file(value):
            shipped = None  # a device's name, not a file
        if shipped is not None and isinstance(value, str) and value and value != "auto" \
                and not Path(value).is_absolute() and (not shipped or os.path.lexists(base / value)):
            value = os.path.abspath(base / value)
        out.append((key, value))
    return out


def derive_seed(seed: int, section: str) -> int:
    """A component's seed from the experiment's top-level seed: independent streams per component."""
    tag = int.from_bytes(section.encode(), "little")
    return int(np.random.SeedSequence([seed, tag]).generate_state(1)[0])


def require_seed(where: str, body: dict, why: str, seeds: dict, top_seed: int | None) -> None:
    """Give a random component's table a seed: its own, else one derived from the top-level seed (recorded in
    ``seeds`` under ``where``); with neither, a ConfigError saying why it needs one."""
    if "seed" in body:
        return
    if top_seed is None:
        raise ConfigError(f"required {why} (or set the top-level seed): runs must be reproducible",
                          key=f"{where}.seed")
    body["seed"] = seeds[where] = derive_seed(top_seed, where)


def _spec(where: str) -> schema.Table | schema.Kinded:
    spec = schema.TABLES.get(where)
    if spec is None:
        raise KeyError(f"no table {where!r} in testbed.config.schema")  # a bug, not the user's input
    return spec


def _construct(cls: type, values: Mapping[str, Any], spec: schema.Table) -> Any:
    """``cls`` from checked values: points split into their stored columns, keys the class has no field for
    (``kind`` of a kinded table, ``model_hash``) left out."""
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key in spec.keys:
        value = values[key.name]
        if key.columns is not None:
            kwargs[key.columns[0]] = tuple(p[0] for p in value)
            kwargs[key.columns[1]] = tuple(p[1] for p in value)
        elif key.name in names:
            kwargs[key.name] = value
    return cls(**kwargs)


def build_dataclass(cls: type, table: Any, where: str, *, skip: tuple[str, ...] = ()) -> Any:
    """A frozen dataclass from the TOML table at ``where`` (a table of the schema), checked against its spec:
    unknown keys, wrong types, ranges and rules raise ConfigError naming ``where.key``. ``skip``: keys allowed in
    the table and not passed on."""
    spec = _spec(where)
    assert isinstance(spec, schema.Table), where
    if isinstance(table, Mapping):
        table = {k: v for k, v in table.items() if k not in skip}
    return _construct(cls, schema.check_table(spec, table, where, extra=skip), spec)


def kinded(where: str, table: Any, kinds: Mapping[str, type], seeds: dict, top_seed: int | None) -> Any:
    """The object of a kinded TOML table at ``where`` (``kind`` picks the class in ``kinds`` and the keys): a
    random kind without a ``seed`` gets one derived from ``top_seed`` (recorded in ``seeds``), or is refused."""
    spec = _spec(where)
    assert isinstance(spec, schema.Kinded), where
    body_spec = schema.check_kind(spec, table, where)
    body = {k: v for k, v in table.items() if k != "kind"}
    if (body_spec.seeded is not None and "seed" not in body
            and body_spec.seeded(schema.check_table(body_spec, {**body, "seed": 0}, where, extra=("kind",)))):
        require_seed(where, body, f"for kind = {body_spec.kind!r}", seeds, top_seed)
    values = schema.check_table(body_spec, body, where, extra=("kind",))
    assert body_spec.kind is not None  # check_kind returns one of the kinds' tables, each names its kind
    try:
        return _construct(kinds[body_spec.kind], values, body_spec)
    except ConfigError as err:  # the class checks its values under its table's own name: name this table instead
        home = spec.home
        if home is None or err.key is None or not err.key.startswith(home + "."):
            raise
        raise ConfigError(err.reason, key=where + err.key[len(home):], value=err.value, file=err.file) from None


def seeded_table(spec: schema.Table, table: Any, where: str, seeds: dict, top_seed: int | None) -> dict:
    """A copy of a plain table with a seed derived when ``spec.seeded`` says it needs one (see ``kinded``)."""
    body = dict(table) if isinstance(table, Mapping) else table
    if (spec.seeded is not None and isinstance(body, dict) and "seed" not in body
            and spec.seeded(schema.check_table(spec, {**body, "seed": 0}, where))):
        require_seed(where, body, spec.seeded_doc, seeds, top_seed)
    return body


def to_table(obj: Any, kinds: Mapping[str, type] | None = None) -> dict[str, Any]:
    """A typed section back to its TOML table, every key resolved (defaults filled in, None left out)."""
    if hasattr(obj, "to_table"):
        return obj.to_table()
    table: dict[str, Any] = {}
    if kinds is not None:
        table["kind"] = next(kind for kind, cls in kinds.items() if cls is type(obj))
    values = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}
    if "times" in values and "values" in values:
        values["points"] = [[t, v] for t, v in zip(values.pop("times"), values.pop("values"), strict=True)]
    for key, value in values.items():
        if value is None:
            continue
        table[key] = list(value) if isinstance(value, tuple) else value
    return table


def _flat(table: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(table, Mapping):
        return {prefix: table}
    out: dict[str, Any] = {}
    for key, value in table.items():
        out.update(_flat(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def first_difference(theirs: Mapping[str, Any], ours: Mapping[str, Any]) -> str | None:
    """The first dotted key whose value differs between two configurations, as ``key = theirs there, ours
    here`` (and how many more differ), or None when they are the same."""
    import json

    from testbed.store.provenance import canonical_json

    a, b = _flat(json.loads(canonical_json(theirs))), _flat(json.loads(canonical_json(ours)))
    keys = [k for k in dict.fromkeys([*a, *b]) if a.get(k, "<absent>") != b.get(k, "<absent>")]
    if not keys:
        return None
    k = keys[0]
    more = f" (and {len(keys) - 1} more key(s))" if len(keys) > 1 else ""
    return f"{k} = {a.get(k, '<absent>')!r} there, {b.get(k, '<absent>')!r} here{more}"
