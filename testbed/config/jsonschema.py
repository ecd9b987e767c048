"""The JSON Schema (draft 2020-12) of experiment and transform files, generated from ``testbed.config.schema``.

``document(kind)`` returns the schema of one kind of file as a JSON-ready dict; ``testbed schema --json [--kind
experiment|transform]`` prints it, for editors that check TOML against a JSON Schema (taplo, Even Better TOML:
docs/experiments.md says how). Every key's type, unit (in its ``description``, and as ``x-unit``), range
(``minimum`` / ``exclusiveMinimum`` / ``maximum`` / ``exclusiveMaximum``), choices (``enum``) and default come
from the one schema the loader checks with; a table with a ``kind`` is a ``oneOf`` of its kinds. What the schema
cannot say (the rules between keys, the checks across tables, the limits of memory and buffers) stays the
loader's: a file the JSON Schema accepts can still be refused, with the loader's one-line reason.
"""

from __future__ import annotations

from typing import Any

from testbed.config import schema

DRAFT = "https://json-schema.org/draft/2020-12/schema"
"""The dialect of the documents (``$schema``)."""

KINDS = {"experiment": schema.EXPERIMENT, "transform": schema.TRANSFORM}
"""The kinds of file with a JSON Schema, by the name ``--kind`` takes."""

SEED_MAX = 2**63 - 1
"""The largest seed (a seed is an integer in [0, 2^63 - 1])."""

NAME_PATTERN = "^[A-Za-z0-9_+=,-][A-Za-z0-9_.+=,-]*$"
"""A name: ``schema.NAME_CHARACTERS`` only, not starting with a dot (``schema.is_safe_name``)."""

SWEEP_KEY_PATTERN = r"^[^.]+(\.[^.]+)+$"
"""A swept key: a dotted key of a table (``"delay.value"``)."""


def _bounds(key: schema.Key) -> dict[str, float]:
    out: dict[str, float] = {}
    if key.lo is not None:
        out["exclusiveMinimum" if key.lo_open else "minimum"] = key.lo
    if key.hi is not None:
        out["exclusiveMaximum" if key.hi_open else "maximum"] = key.hi
    return out


def _number(key: schema.Key) -> dict[str, Any]:
    """A finite number in the key's range (TOML's inf and nan are refused by the loader: not in any range)."""
    return {"type": "number", **_bounds(key)}


def _items(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item, "minItems": 1, "maxItems": schema.MAX_LIST_ITEMS}


def _value(key: schema.Key) -> dict[str, Any]:
    """The schema of one key's values, without its description and default."""
    kind = key.type
    if kind == "float" or kind == "int":
        number = _number(key) if kind == "float" else {"type": "integer", **_bounds(key)}
        if key.choices:  # a number, or one of the words beside it (`"auto"`, `"free"`)
            return {"oneOf": [number, {"type": "string", "enum": list(key.choices)}]}
        return number
    if kind == "seed":
        return {"type": "integer", "minimum": 0 if key.lo is None else key.lo,
                "maximum": SEED_MAX if key.hi is None else min(key.hi, SEED_MAX)}
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "str":
        out: dict[str, Any] = {"type": "string"}
        if key.choices and key.or_pattern:  # a choice, or a string of the pattern (a file's path)
            out["anyOf"] = [{"enum": list(key.choices)}, {"pattern": key.or_pattern}]
        elif key.choices:
            out["enum"] = list(key.choices)
        if key.hi is not None:
            out["maxLength"] = int(key.hi)
        return out
    if kind == "name":
        return {"type": "string", "pattern": NAME_PATTERN, "minLength": 1,
                **({"maxLength": int(key.hi)} if key.hi is not None else {})}
    if kind == "floats":
        return _items(_number(key))
    if kind == "points":  # [time (s), value]: the times strictly increasing (the loader checks it)
        pair = {"type": "array", "prefixItems": [{"type": "number"}, _number(key)], "items": False,
                "minItems": 2, "maxItems": 2}
        return _items(pair)
    if kind == "path|table":
        return {"oneOf": [{"type": "string", "minLength": 1}, {"type": "object"}]}
    raise ValueError(f"{key.name}: no JSON Schema for the key type {kind!r}")


def _json(value: Any) -> Any:
    """A default as JSON (tuples as lists)."""
    if isinstance(value, tuple):
        return [_json(v) for v in value]
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    return value


def description(key: schema.Key) -> str:
    """The key's doc, its unit and, without a default value, what then: ``"virtual mass of the handle (unit:
    kg)"``."""
    text = key.doc.rstrip(".")
    if key.unit:
        text += f" (unit: {key.unit})"
    if key.default is None and key.default_doc:
        text += f" (not set: {key.default_doc})"
    return text


def key_schema(key: schema.Key) -> dict[str, Any]:
    """One key: its values' schema, description, unit and default (a key whose default is "not set" has none)."""
    out = {**_value(key), "description": description(key)}
    if key.unit:
        out["x-unit"] = key.unit
    if key.default is not schema.REQUIRED and key.default is not None:
        out["default"] = _json(key.default)
    return out


def table_schema(spec: schema.Table, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """A table: its keys (and ``extra`` properties, e.g. ``kind`` or a sub-table), nothing else, the required
    ones required."""
    properties = {key.name: key_schema(key) for key in spec.keys}
    properties.update(extra or {})
    out: dict[str, Any] = {"type": "object", "description": spec.doc, "properties": properties,
                           "additionalProperties": False}
    required = [key.name for key in spec.keys if key.default is schema.REQUIRED]
    if required:
        out["required"] = required
    return out


def kinded_schema(spec: schema.Kinded, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """A table whose ``kind`` picks its keys: one branch per kind (``kind`` required but in the default's)."""
    kinds = list(spec.names())
    branches = []
    for table in spec.kinds:
        branch = table_schema(table, {"kind": {"const": table.kind, "description": f"{spec.name}: {table.kind}"},
                                      **(extra or {})})
        branch["title"] = f"kind = {table.kind!r}"
        if table.kind != spec.default:
            branch["required"] = ["kind", *branch.get("required", [])]
        branches.append(branch)
    kind_doc = (f"one of {', '.join(kinds)}" + (f"; without it {spec.default}" if spec.default else " (required)"))
    out: dict[str, Any] = {"type": "object", "description": spec.doc,
                           "properties": {"kind": {"type": "string", "enum": kinds, "description": kind_doc}},
                           "oneOf": branches}
    if spec.default is not None:
        out["properties"]["kind"]["default"] = spec.default
    else:
        out["required"] = ["kind"]
    return out


def _sweep_schema() -> dict[str, Any]:
    out = table_schema(schema.SWEEP)
    out["patternProperties"] = {SWEEP_KEY_PATTERN: {
        "type": "array", "minItems": 1, "maxItems": schema.MAX_LIST_ITEMS,
        "description": "the values of a swept key (one run per point of the product of the lists)"}}
    return out


def _section(spec: schema.Table | schema.Kinded, subtables: dict[str, Any]) -> dict[str, Any]:
    if spec is schema.SWEEP:
        return _sweep_schema()
    if isinstance(spec, schema.Kinded):
        return kinded_schema(spec, subtables)
    return table_schema(spec, subtables)


def document(kind: str = "experiment") -> dict[str, Any]:
    """The JSON Schema of one kind of file (``KINDS``), draft 2020-12; a ValueError for another kind."""
    if kind not in KINDS:
        raise ValueError(f"{kind!r}: no such kind of file (one of {', '.join(KINDS)})")
    spec = KINDS[kind]
    nested = {t.name: t for t in spec.tables if "." in t.name}  # [transform.excitation] inside [transform]
    properties = {key.name: key_schema(key) for key in spec.top.keys}
    required = []
    for table in spec.tables:
        if "." in table.name:
            continue
        subtables = {child.partition(".")[2]: _section(sub, {}) for child, sub in nested.items()
                     if child.partition(".")[0] == table.name}
        properties[table.name] = _section(table, subtables)
        if table.required:
            required.append(table.name)
    out: dict[str, Any] = {
        "$schema": DRAFT,
        "title": f"testbed {spec.name} file",
        "description": f"{spec.doc} Generated from testbed/config/schema.py (`testbed schema --json --kind "
                       f"{kind}`); the loader checks more (rules between keys, checks across tables, limits).",
        "type": "object", "properties": properties, "additionalProperties": False,
    }
    if required:
        out["required"] = required
    return out

