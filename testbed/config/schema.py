"""The schema of every table and key of an experiment file and of a transform file, and the one validator.

Each key is a ``Key`` (type, unit, range, default, doc), each table a ``Table`` (its keys, the rules between
them, whether it is a random component that needs a seed), a table with a ``kind`` a ``Kinded`` (one ``Table``
per kind); a file is a ``FileSchema`` (its tables, the limits, the checks across tables). ``check_table``
validates a TOML table against a ``Table`` (unknown keys, types, ranges, rules; defaults filled in) and
``check_fields`` validates a frozen dataclass's fields against the same ``Table`` in its ``__post_init__``, so
a value is checked by one piece of code whether it comes from a file or from Python. The reference
(``docs/experiments.md``) is rendered from this module by ``testbed.config.reference``.

The shared value checks ``finite``, ``number``, ``integer``, ``seed_value`` and ``finite_array`` are for modules
that take numbers from Python rather than from a file (the TP algorithms, identification, the command line).
Every failure is a ``ConfigError`` with the key, the value and the reason. This module imports nothing of the
package but ``testbed.errors`` and the nesting bound ``MAX_DEPTH`` / ``depth`` of ``testbed.store.files`` (the
store sits below the configuration: it never imports it).
"""

from __future__ import annotations

import itertools
import math
import numbers
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from testbed.errors import NO_VALUE, ConfigError
from testbed.store.files import MAX_DEPTH, depth  # noqa: F401  (the nesting bound, shared with artifact headers)

REQUIRED: Any = NO_VALUE
"""``Key.default`` of a key that has no default."""

# ---------------------------------------------------------------------------------------------- limits

MAX_NAME_LENGTH = 200
"""Characters of a name (an experiment's, or a run's with its sweep labels): with ``.rrd`` and a temporary name's
``.<pid>.tmp`` around it a run's file name stays below the 255 bytes every common file system allows."""

NAME_CHARACTERS = "letters, digits and the characters `_-.+=,`"
"""The characters of a name, in words (``is_safe_name``): a run name is a file name on every system."""

_NAME_SET = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-.+=,")

MAX_FILE_BYTES = 64 * 2**20
"""Bytes of a configuration file (an experiment, transform or design TOML): the largest list a key takes
(``MAX_LIST_ITEMS`` numbers) is about 2 MB of text; anything far beyond is not a configuration, and is refused
before it is read into memory."""


MAX_BUFFER_SAMPLES = 2**20
"""Samples of the delay buffer (capacity / physics step + 3): about 16 MiB in MuJoCo, a 1000 s delay at 1 kHz
or 16 s at the 64-substep physics step of a 1 ms delay."""

MAX_RUN_MEMORY = 2 * 2**30
"""Bytes a run may need for its series (``run_memory``): refused above, with the number."""

BYTES_PER_CONTROL_STEP = 1024
"""Estimated bytes a run holds per control step: the device's sensor rows, the sampled force and delay as arrays
and Python lists, the trace and its copies, the surrogate's series and weights, the recorder's batches.
Measured (``benchmarks/run_memory.py``): a recorded 100 s run with tau_hat and no surrogate peaks 41 MB above its
start, 430 B a step; the surrogate's series and weights add to it; rounded up to 1 KiB."""

BYTES_PER_PHYSICS_STEP = 48
"""Estimated bytes per physics step of a run whose delay varies (the delay at every step, array and list;
measured: a uniform delay at 3 substeps adds 130 B a control step, 44 B a physics step)."""

MAX_SWEEP_POINTS = 1000
"""Runs of one sweep (the product of its lists): more is refused with the count and the simulated time."""

MAX_LIST_ITEMS = 100_000
"""Items of a list value (frequencies, points, a sweep's values)."""

MIN_CONTROL_DT = 1e-6
"""s: the shortest control step (1 MHz; the physics step is at most 64 times shorter)."""

MAX_TRACE_ROWS = 2**22
"""Packets of a measured trace (``delay.kind = "trace"``): 4194304 rows, 70 min of a 1 kHz stream (two floats a
row, about 70 MB as arrays with the replayed log)."""


@dataclass(frozen=True)
class Scale:
    """The physical range of the numbers of one unit, for every key of that unit whose own range is wider:
    ``|x| <= largest``, and a nonzero ``|x| >= smallest`` (0 stays allowed where the key allows it). Beyond them a
    number is no physical value of the testbed but a typing slip or a probe of floating point (1e308, 5e-324),
    and derived quantities (steps = delay / dt, buffer sizes, a force times a gain) would overflow or lose every
    digit; ``large`` and ``small`` say why each bound is where it is."""

    unit: str
    largest: float
    smallest: float
    large: str
    small: str


SCALES = {scale.unit: scale for scale in (
    Scale("s", 1e9, 1e-12, "31 years: no run's time (the memory limit refuses runs above 2e6 control steps, the "
          "buffer limit delays above 2**20 physics steps, each with its own figures)",
          "100 times shorter than the shortest physics step (control_dt >= 1e-6 s over at most 10000 substeps): "
          "no different from 0 in any run, and 3 control_dt / tau would overflow"),
    Scale("kg", 1e6, 1e-6, "a thousand tonnes on a desk-sized device",
          "a milligram: MuJoCo refuses a body below 1e-15 kg, and the integrator's stability bounds a light mass "
          "further against its damping and stiffness (the checks across tables)"),
    Scale("N s/m", 1e9, 1e-9, "1e9 N s/m stops a kilogram in a nanosecond, far past the integrator's stability "
          "bound b h / m < 2.785 for any mass of the testbed", "no different from 0 over any run"),
    Scale("N/m", 1e9, 1e-9, "steel against steel, the stiffest contact of the physical world",
          "no different from 0 over any run"),
    Scale("N", 1e9, 1e-12, "a billion newtons (a rocket's thrust is 1e7 N): on a mass below 0.1 kg already an "
          "acceleration MuJoCo refuses as divergent (1e10 m/s^2)", "below the force any sensor resolves"),
    Scale("m", 1e3, 1e-12, "a kilometre, for a desk-sized device", "below every position the loop resolves"),
    Scale("Hz", 1e7, 1e-9, "20 times the Nyquist frequency of the shortest control step (5e5 Hz)",
          "a period of 30 years"),
    Scale("rad/s", 1e8, 1e-9, "above 2 pi times the largest frequency (1e7 Hz)", "a period of 200 years"),
    Scale("rad", 1e6, 1e-12, "beyond 1e6 rad a sine's argument loses its digits", "no different from 0"),
    Scale("s/s", 1e3, 1e-12, "a delay's physical rates are within (-1, 1)", "no different from 0"),
    Scale("m/N", 1e6, 1e-12, "the inverse of the stiffness bounds, with margin", "the inverse of the stiffness "
          "bounds, with margin"),
    Scale("ppm", 1e5, 1e-9, "a tenth of the clock's rate", "no different from 0"),
    Scale("percent", 100.0, 1e-9, "a percentage", "no different from 0"),
    Scale("", 1e9, 1e-15, "a ratio or count without unit", "below double precision's resolution of 1 (2.2e-16)"),
)}
"""The scale of each unit of a number key (``Scale``): every number key of the schema's tables lies within it."""


def is_safe_name(name: str) -> bool:
    """A name made of ``NAME_CHARACTERS`` only, not starting with a dot (no ``..``, no hidden file)."""
    return bool(name) and not name.startswith(".") and set(name) <= _NAME_SET


def run_memory(control_steps: int, substeps: int, varying_delay: bool) -> int:
    """Bytes a run of ``control_steps`` control steps needs, estimated (``BYTES_PER_CONTROL_STEP``)."""
    physics = control_steps * substeps * BYTES_PER_PHYSICS_STEP if varying_delay else 0
    return (control_steps + 1) * BYTES_PER_CONTROL_STEP + physics


# ---------------------------------------------------------------------------------------------- shared checks


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_finite(value: Any) -> bool:
    """A real number that is a finite double: not inf or nan, and not an integer beyond the doubles (TOML's
    reader takes integers of any length)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def finite(name: str, value: object, unit: str | None = None) -> float:
    """``value`` as a float, or ConfigError naming ``name`` when it is a bool, not a real number or not finite."""
    if not isinstance(value, numbers.Real) or not _is_real(value) or not _is_finite(value):
        raise ConfigError("must be a finite number" + (f" ({unit})" if unit else ""), key=name, value=value)
    return float(value)


def seed_value(name: str, value: object) -> int:
    """``value`` as an int, or ConfigError naming ``name`` when it is not an integer >= 0 (a bool is not)."""
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)) or value < 0:
        raise ConfigError("must be an integer >= 0", key=name, value=value)
    return int(value)


def finite_array(name: str, value: object, ndim: int | None = None) -> np.ndarray:
    """``value`` as a float array, or ConfigError naming ``name`` when it is not numeric, has another number of
    dimensions than ``ndim`` (if given), is empty, or holds a non-finite entry (the count and the first index)."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"not a numeric array ({exc})", key=name) from None
    if (ndim is not None and array.ndim != ndim) or array.size == 0:
        raise ConfigError(f"shape {array.shape}, expected a non-empty {ndim}-D array" if ndim is not None
                          else "an empty array", key=name)
    bad = ~np.isfinite(array)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ConfigError(f"{int(bad.sum())} non-finite entries (first at index {first})", key=name)
    return array


# ---------------------------------------------------------------------------------------------- the spec types

TYPES = {
    "float": "number",
    "int": "integer",
    "bool": "true or false",
    "str": "string",
    "name": "name",
    "seed": "integer seed",
    "floats": "list of numbers",
    "points": "list of [time, value] pairs",
    "path|table": "file name or table",
}
"""The value types of keys, with the words the reference and the errors use for them."""


@dataclass(frozen=True)
class Key:
    """One key: ``type`` (one of ``TYPES``), ``doc``, ``unit``, the range [lo, hi] (``lo_open`` / ``hi_open``:
    excluded; for lists, of every item; for points, of the values), ``smallest`` (the smallest nonzero magnitude;
    0: any), ``choices`` (strings allowed: the only values of a ``str`` key, or the alternatives beside a number),
    ``default`` (``REQUIRED`` if none; None: not set, ``default_doc`` says what then), and for stored columns
    ``columns`` (points kept as times, values). A table's number keys are ``scaled`` to their unit's ``SCALES``."""

    name: str
    type: str
    doc: str
    default: Any = REQUIRED
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    default_doc: str = ""
    columns: tuple[str, str] | None = None
    smallest: float = 0.0
    #: a ``str`` key with ``choices`` also takes a string this regular expression finds (``re.search``; also the
    #: JSON Schema's ``pattern``), with ``or_doc`` saying what such a string is (e.g. a device file's path)
    or_pattern: str = ""
    or_doc: str = ""

    def scaled(self) -> Key:
        """This key with its range narrowed to its unit's ``Scale`` (a number key; others unchanged): [lo, hi]
        within [-largest, largest], a range open at 0 starting at ``smallest``, else nonzero values at least
        ``smallest`` in magnitude."""
        scale = SCALES.get(self.unit) if self.type in ("float", "floats", "points") else None
        if scale is None:
            return self
        lo, lo_open, hi, hi_open = self.lo, self.lo_open, self.hi, self.hi_open
        if hi is None or hi > scale.largest:
            hi, hi_open = scale.largest, False
        if lo is None or lo < -scale.largest:
            lo, lo_open = -scale.largest, False
        smallest = max(self.smallest, scale.smallest)
        if lo == 0.0 and lo_open:
            lo, lo_open, smallest = smallest, False, 0.0
        elif lo > 0.0:
            smallest = 0.0
        return replace(self, lo=lo, lo_open=lo_open, hi=hi, hi_open=hi_open, smallest=smallest)

    def range_text(self) -> str:
        """The range in words: "> 0", ">= 0", "in [2, 64]", "in (0, 1)", "" without one; with ``smallest``, the
        nonzero values' smallest magnitude after it ("in [0, 1e+09], 0 or >= 1e-09")."""
        text = self._interval()
        if self.smallest > 0:
            text += f", 0 or {'|x| ' if self.lo is None or self.lo < 0 else ''}>= {self.smallest:g}"
        return text

    def _interval(self) -> str:
        lo = None if self.lo is None else f"{self.lo:g}"
        hi = None if self.hi is None else f"{self.hi:g}"
        if lo is not None and hi is not None:
            return f"in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {lo}"
        if hi is not None:
            return f"{'<' if self.hi_open else '<='} {hi}"
        return ""

    def in_range(self, x: float) -> bool:
        if x != 0 and abs(x) < self.smallest:
            return False
        return ((self.lo is None or (x > self.lo if self.lo_open else x >= self.lo))
                and (self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)))

    def _unit(self) -> str:
        return f" ({self.unit})" if self.unit else ""

    def _why(self, x: float) -> str:
        """Why the unit's scale refuses ``x`` when it does (beyond ``largest``, or nonzero below ``smallest``)."""
        scale = SCALES.get(self.unit) if self.type in ("float", "floats", "points") else None
        if scale is None or not (abs(x) > scale.largest or 0 < abs(x) < scale.smallest):
            return ""
        return f": {scale.large if abs(x) > scale.largest else scale.small}"

    def check(self, value: Any, key: str) -> Any:
        """The value checked against this key and coerced (ints to floats, lists to tuples), or ConfigError."""
        if value is None and self.default is None:
            return None
        if self.choices and isinstance(value, str):
            if value in self.choices or (self.or_pattern and re.search(self.or_pattern, value)):
                return value
            if self.type == "str" and self.or_pattern:
                raise ConfigError(f"must be one of {', '.join(self.choices)} or {self.or_doc}", key=key, value=value)
            if self.type == "str":
                raise ConfigError(_choice_reason(self.choices, key), key=key, value=value)
        if self.choices and self.type in ("float", "int"):  # a number or one of the choices
            alternatives = f" or one of {', '.join(self.choices)}"
            if not _is_real(value) or (self.type == "int" and not isinstance(value, numbers.Integral)):
                raise ConfigError(f"must be a{'n integer' if self.type == 'int' else ' number'}{self._unit()}"
                                  f"{alternatives}", key=key, value=value)
            if not (_is_finite(value) and self.in_range(value)):
                raise ConfigError(f"must be a finite {TYPES[self.type]} {self.range_text()}{self._unit()}"
                                  f"{alternatives}{self._why(value)}", key=key, value=value)
            return float(value) + 0.0 if self.type == "float" else int(value)
        return _CHECKS[self.type](self, value, key)


def _choice_reason(choices: tuple[str, ...], key: str) -> str:
    """"must be one of ...", and for a ``kind``: "unknown <table>, must be one of ..."."""
    table, _, name = key.rpartition(".")
    return ("unknown " + table + ", must" if name == "kind" and table else "must") + f" be one of {', '.join(choices)}"


def _check_number(spec: Key, value: Any, key: str) -> float:
    if not _is_real(value):
        raise ConfigError("expected a number" + spec._unit(), key=key, value=value)
    if not _is_finite(value):
        raise ConfigError("must be finite" + spec._unit(), key=key, value=value)
    value = float(value) + 0.0  # -0.0 is read as 0.0
    if not spec.in_range(value):
        raise ConfigError(f"must be {spec.range_text()}{spec._unit()}{spec._why(value)}", key=key, value=value)
    return value


def _check_integer(spec: Key, value: Any, key: str) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ConfigError("expected an integer", key=key, value=value)
    if not spec.in_range(int(value)):
        raise ConfigError(f"must be an integer {spec.range_text()}{spec._unit()}", key=key, value=value)
    return int(value)


def _check_seed(spec: Key, value: Any, key: str) -> int:
    seed = seed_value(key, value)
    if not spec.in_range(seed):
        raise ConfigError(f"must be an integer {spec.range_text()}", key=key, value=value)
    return seed


def _check_bool(spec: Key, value: Any, key: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError("expected true or false", key=key, value=value)
    return bool(value)


def _check_string(spec: Key, value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ConfigError("expected a string", key=key, value=value)
    if spec.hi is not None and len(value) > spec.hi:
        raise ConfigError(f"{len(value)} characters, above the limit of {spec.hi:g}", key=key, value=value)
    return value


def _check_name(spec: Key, value: Any, key: str) -> str:
    value = _check_string(spec, value, key)
    if not is_safe_name(value):
        raise ConfigError(f"a name is a safe file name: 1 to {spec.hi:g} of the {NAME_CHARACTERS}, not starting "
                          "with a dot", key=key, value=value)
    return value


def _items(spec: Key, value: Any, key: str, what: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"expected a list of {what}", key=key, value=value)
    if not value:
        raise ConfigError(f"needs at least one of {what}", key=key, value=value)
    if len(value) > MAX_LIST_ITEMS:
        raise ConfigError(f"{len(value)} items, above the limit of {MAX_LIST_ITEMS}", key=key)
    return list(value)


def _check_numbers(spec: Key, value: Any, key: str) -> tuple[float, ...]:
    return tuple(_check_number(spec, x, key) for x in _items(spec, value, key, f"numbers{spec._unit()}"))


def _check_points(spec: Key, value: Any, key: str) -> tuple[tuple[float, float], ...]:
    what = f"[time (s), value{spec._unit()}] pairs"
    pairs = _items(spec, value, key, what)
    out = []
    for pair in pairs:
        if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not all(_is_real(x) for x in pair):
            raise ConfigError(f"expected a list of {what} of numbers", key=key, value=pair)
        t = _POINT_TIME.check(finite(key, pair[0], "s"), key)
        out.append((t, _check_number(spec, pair[1], key)))
    if any(b[0] <= a[0] for a, b in itertools.pairwise(out)):
        raise ConfigError("times must be strictly increasing", key=key)
    return tuple(out)


#: the time column of a list of points
_POINT_TIME = Key("time", "float", "", unit="s").scaled()


def _check_path_or_table(spec: Key, value: Any, key: str) -> Any:
    if isinstance(value, str) and value:
        return value
    if isinstance(value, Mapping):
        return dict(value)
    raise ConfigError("expected a file name or a table", key=key, value=value)


def number(name: str, value: object, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float in the range, or ConfigError naming ``name`` (the check of a number key, for
    arguments given in Python: tolerances, step sizes)."""
    return Key(name, "float", "", unit=unit, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open).check(value, name)


def integer(name: str, value: object, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int in [lo, hi] (a bool is not one), or ConfigError naming ``name`` (counts, orders)."""
    return Key(name, "int", "", lo=lo, hi=hi).check(value, name)


_CHECKS: dict[str, Callable[[Key, Any, str], Any]] = {
    "float": _check_number, "int": _check_integer, "seed": _check_seed, "bool": _check_bool, "str": _check_string,
    "name": _check_name, "floats": _check_numbers, "points": _check_points, "path|table": _check_path_or_table,
}


@dataclass(frozen=True)
class Rule:
    """A check between the keys of a table: ``holds(values)`` (the checked values, defaults filled in) must be
    true, else a ConfigError blaming ``key`` with ``reason`` (formatted with the values)."""

    key: str
    reason: str
    holds: Callable[[Mapping[str, Any]], bool]


@dataclass(frozen=True)
class Table:
    """A table: ``name`` (its dotted place in the file), ``doc``, ``keys``, ``rules``; ``required`` tables must be
    present. ``seeded(values)``: the table is random and needs a ``seed`` then (its own, or one derived from the
    top-level seed), ``seeded_doc`` says when. ``kind``: the kind this table is the body of (in a ``Kinded``)."""

    name: str
    doc: str
    keys: tuple[Key, ...]
    rules: tuple[Rule, ...] = ()
    required: bool = False
    seeded: Callable[[Mapping[str, Any]], bool] | None = None
    seeded_doc: str = ""
    kind: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "keys", tuple(k.scaled() for k in self.keys))

    def key(self, name: str) -> Key:
        return next(k for k in self.keys if k.name == name)

    def defaults(self) -> dict[str, Any]:
        return {k.name: k.default for k in self.keys if k.default is not REQUIRED}


@dataclass(frozen=True)
class Kinded:
    """A table whose ``kind`` key picks its other keys: one ``Table`` per kind, in ``kinds``; ``default``: the
    kind of a table without a ``kind`` key (None: the key is required)."""

    name: str
    doc: str
    kinds: tuple[Table, ...]
    required: bool = False
    default: str | None = None
    #: the table name the kinds' classes give their own errors (a second table of the same kinds, as
    #: ``delay_forward`` of ``delay``'s): ``load.kinded`` names this table instead (None: ``name``)
    home: str | None = None

    def names(self) -> tuple[str, ...]:
        names = tuple(t.kind for t in self.kinds if t.kind is not None)
        assert len(names) == len(self.kinds), f"{self.name}: every kind's table names its kind"
        return names

    def of(self, kind: str) -> Table:
        return next(t for t in self.kinds if t.kind == kind)


@dataclass(frozen=True)
class Limit:
    """A limit the loader enforces beyond single keys: a name, its value and unit, and why it is there."""

    name: str
    value: float
    unit: str
    doc: str


@dataclass(frozen=True)
class FileSchema:
    """A kind of file: its top-level keys, its tables (in reference order), its limits and its checks across
    tables (in words; the loader enforces them)."""

    name: str
    doc: str
    top: Table
    tables: tuple[Table | Kinded, ...]
    limits: tuple[Limit, ...] = ()
    checks: tuple[str, ...] = ()

    def section(self, name: str) -> Table | Kinded:
        return next(t for t in self.tables if t.name == name)

    def allowed(self) -> tuple[str, ...]:
        return (*(k.name for k in self.top.keys), *(t.name.split(".")[0] for t in self.tables
                                                    if "." not in t.name))


# ---------------------------------------------------------------------------------------------- the validator


def check_table(spec: Table, raw: Any, where: str | None = None, *, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """The table ``raw`` checked against ``spec`` at ``where`` (default ``spec.name``): every key known, typed and
    in range, required keys present, defaults filled in, rules held. ``extra``: further keys allowed (and left
    out of the result), e.g. ``kind``."""
    where = spec.name if where is None else where
    if not isinstance(raw, Mapping):
        raise ConfigError("expected a table", key=where or "<file>", value=raw)
    known = {k.name: k for k in spec.keys}
    for name in raw:
        if name not in known and name not in extra:
            allowed = ", ".join(sorted([*known, *extra]))
            raise ConfigError(f"unknown key (allowed: {allowed})", key=_join(where, name))
    values: dict[str, Any] = {}
    for key in spec.keys:
        if key.name in raw:
            values[key.name] = key.check(raw[key.name], _join(where, key.name))
        elif key.default is REQUIRED:
            raise ConfigError("required key is missing", key=_join(where, key.name))
        else:
            values[key.name] = key.default
    for rule in spec.rules:
        if not rule.holds(values):
            raise ConfigError(rule.reason.format(**values), key=_join(where, rule.key),
                              value=values.get(rule.key, NO_VALUE))
    return values


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def check_kind(spec: Kinded, raw: Any, where: str | None = None) -> Table:
    """The kind's table of a kinded TOML table, or ConfigError for a missing or unknown ``kind``."""
    where = spec.name if where is None else where
    if not isinstance(raw, Mapping):
        raise ConfigError("expected a table with a 'kind' key", key=where, value=raw)
    kind = raw.get("kind", spec.default)
    if kind not in spec.names():
        raise ConfigError(_choice_reason(spec.names(), f"{where}.kind"), key=f"{where}.kind",
                          value=kind if "kind" in raw else NO_VALUE)
    return spec.of(kind)


def check_fields(obj: Any, spec: Table) -> None:
    """Validate a frozen dataclass's fields against ``spec`` (in its ``__post_init__``) and store the coerced
    values: the same checks, reasons and keys as a TOML table of ``spec.name``."""
    names = {f.name for f in fields(obj)}
    raw = {}
    for key in spec.keys:
        if key.columns is None and key.name not in names:
            continue  # a key the dataclass does not keep (checked where the table is read)
        if key.columns is not None:
            times, values = (tuple(getattr(obj, c)) for c in key.columns)
            if len(times) != len(values):
                raise ConfigError(f"{len(times)} times but {len(values)} values", key=f"{spec.name}.{key.name}")
            raw[key.name] = list(zip(times, values, strict=True))
        else:
            raw[key.name] = getattr(obj, key.name)
    checked = check_table(spec, raw)
    for key in spec.keys:
        value = checked[key.name]
        if key.columns is not None:
            object.__setattr__(obj, key.columns[0], tuple(p[0] for p in value))
            object.__setattr__(obj, key.columns[1], tuple(p[1] for p in value))
        elif key.name in names:
            object.__setattr__(obj, key.name, value)


# ---------------------------------------------------------------------------------------------- the tables

_SEED_DOC = "seed of this part's random numbers (a derived one is written into the resolved configuration)"
_TOP_SEED = Key("seed", "seed", "top-level seed: a random part without its own `seed` derives one from it "
                "(independent streams per table); without it such a part is refused", default=None,
                hi=2**63 - 1, default_doc="none: every random part needs its own seed")


def _seed(default: int = 0) -> Key:
    return Key("seed", "seed", _SEED_DOC, default=default, hi=2**63 - 1)


PLANT = Table("plant", "The impedance loop m x'' = F_h - b x' - k x(t - tau).", (
    Key("m", "float", "virtual mass of the handle", 1.0, "kg", lo=0.0, lo_open=True),
    Key("b", "float", "virtual damping", 100.0, "N s/m", lo=0.0),
    Key("k", "float", "stiffness of the remote environment", 2000.0, "N/m", lo=0.0),
))

ENVIRONMENT = Table("environment", "The remote environment whose force comes back delayed.", (
    Key("kind", "str", "`spring`: F_e = k x (bilateral, the paper's); `wall`: F_e = max(0, k (x - x_wall) + "
        "c x') while x > x_wall (unilateral: pushes, never pulls); `virtual_wall`: a wall the sampled device "
        "renders itself, F = max(0, k (x_r - x_wall) + B v_r) from its own reading x_r and velocity estimate v_r "
        "(delayed by `[delay]`'s delay, in whole servo periods: the device runs as a servo loop)", "spring",
        choices=("spring", "wall", "virtual_wall")),
    Key("x_wall", "float", "position of the wall (kind = wall or virtual_wall)", 0.0, "m"),
    Key("damping", "float", "contact damping c of the wall (kind = wall), the virtual damper B on the estimated "
        "velocity (kind = virtual_wall)", 0.0, "N s/m", lo=0.0),
    Key("k", "float", "stiffness K of the virtual wall (kind = virtual_wall only)", None, "N/m", lo=0.0,
        default_doc="the plant's `k`"),
    Key("normal", "floats", "the plane's normal (x, y, z) in the device's workspace frame (a three-axis "
        "`[device] model` with kind = wall only; normalized): the wall is n . (x - x0) = x_wall, x0 the start "
        "point, and pushes along -n", None, default_doc="(1, 0, 0): toward the operator"),
), rules=(Rule("kind", "x_wall and damping apply to kind = 'wall' or 'virtual_wall' only",
               lambda v: v["kind"] != "spring" or (v["x_wall"] == 0.0 and v["damping"] == 0.0)),
          Rule("k", "applies to kind = 'virtual_wall' only (the other kinds use the plant's k)",
               lambda v: v["kind"] == "virtual_wall" or v["k"] is None),
          Rule("normal", "must hold 3 numbers (x, y, z), not all zero ({normal!r} given)",
               lambda v: v["normal"] is None or (len(v["normal"]) == 3 and any(v["normal"]))),
          Rule("normal", "applies to kind = 'wall' only", lambda v: v["normal"] is None or v["kind"] == "wall")))

DEVICE_MODELS = ("slider", "cartesian3", "phantom_premium_1_5")
"""The shipped devices of ``[device] model`` (``testbed.physics.device3.MODELS``); the key also takes the path of
a user's device file (``.xml``, ``testbed.physics.devices3.user_device``)."""

VELOCITY_ESTIMATES = ("exact", "backward", "filtered")
"""The sampled device's velocity estimates (``testbed.physics.servo``)."""


def is_device_file(model) -> bool:
    """Whether ``[device] model`` names an MJCF file of the user's (a path ending in ``.xml``) rather than a
    shipped device."""
    return isinstance(model, str) and model.lower().endswith(".xml")


INTERPOLATIONS = ("zoh", "linear", "cubic")
"""How the delay buffer is read between samples (MuJoCo's actuator ``interp``, in its order)."""

DEVICE = Table("device", "How the device is simulated (MuJoCo RK4 behind its native delay buffer).", (
    Key("control_dt", "float", "control and recording period", 1e-3, "s", lo=MIN_CONTROL_DT, hi=1.0),
    Key("substeps", "int", "physics steps per control step, or `auto`: ceil(3 control_dt / tau_min), so that the "
        "shortest delay spans 3 physics steps (capped at 64)", "auto", lo=1, hi=10_000, choices=("auto",)),
    Key("interp", "str", "how the buffer is read between samples (`cubic` is exact)", "cubic",
        choices=INTERPOLATIONS),
    Key("buffer_capacity", "float", "the longest delay the buffer serves", None, "s", lo=0.0, lo_open=True,
        default_doc="the delay profile's maximum (written into the resolved configuration when > 0)"),
    Key("position_bound", "float", "|x| beyond which a run stops cleanly (an unstable loop is not integrated to "
        "overflow)", 1.0, "m", lo=0.0, lo_open=True),
    Key("sampled", "bool", "run the device as a servo loop (the force computed once per `control_dt` from its "
        "readings and held) even with ideal sensors; any of the servo keys below, or a `virtual_wall`, makes it "
        "one", False),
    Key("encoder", "float", "encoder resolution, m per count (the servo reads the nearest count of the true "
        "position, count 0 at the joint's zero); 0: the exact position", 0.0, "m", lo=0.0),
    Key("velocity", "str", "the servo's velocity estimate: `exact` (the device's), `backward` (x_k - x_(k-1)) / "
        "control_dt of the readings, or `filtered`: the backward difference through a first-order low-pass of "
        "cut-off `velocity_cutoff`, discretized exactly for a held input (a = exp(-2 pi f_c control_dt))",
        "exact", choices=VELOCITY_ESTIMATES),
    Key("velocity_cutoff", "float", "cut-off of the velocity low-pass (velocity = filtered only), below the "
        "Nyquist rate 1 / (2 control_dt)", 0.0, "Hz", lo=0.0),
    Key("force_limit", "float", "the amplifier's limit: the commanded force saturates at +-force_limit; 0: none",
        0.0, "N", lo=0.0),
    Key("coulomb", "float", "Coulomb friction of the handle's joint (MuJoCo's `frictionloss`)", 0.0, "N", lo=0.0),
    Key("compute_delay", "int", "whole servo periods between a reading and the force computed from it being "
        "applied", 0, lo=0, hi=1000),
    Key("backend", "str", "the device `testbed live` drives (`testbed run` always simulates the slider): `mujoco` "
        "(the simulated slider in real time), `udp` (an external device process, docs/live.md's wire format), "
        "`forcedimension` or `haply` (the vendors' Python packages, optional extras)", "mujoco",
        choices=("mujoco", "udp", "forcedimension", "haply")),
    Key("model", "str", "the device: `slider` (the one-axis handle of docs/device.md), `cartesian3` (a handle on "
        "three slide joints, the plant's m and b per axis), `phantom_premium_1_5` (the PHANToM Premium 1.5 "
        "linkage, gravity compensated, the plant's b as a tip damper): docs/devices.md, \"In the loop\"; or the "
        "path of an MJCF file ending in `.xml` (relative to the experiment file's folder; a bare name also from "
        "the shipped scenes, e.g. `arm3.xml`): a three-axis device of your own with a site `tip` and three hinge "
        "or slide joints `j1`, `j2`, `j3`, run like the PHANToM (docs/devices.md, \"A device of your own\")",
        "slider", choices=DEVICE_MODELS, or_pattern=r"\.[xX][mM][lL]$", or_doc="the path of an MJCF device file "
        "ending in '.xml'"),
    Key("direction", "floats", "the direction (x, y, z) of the operator's force `[input]` in the workspace frame "
        "(x toward the operator, y right, z up; normalized: F_h(t) d), three-axis models only", (1.0, 0.0, 0.0)),
    Key("pose", "floats", "the PHANToM's joint angles (q1, q2, q3) where a run starts at rest (a device file: "
        "its joints j1, j2, j3, rad for a hinge, m for a slide)", (0.0, 0.0, 0.0), "rad"),
    Key("joint_encoders", "bool", "the PHANToM's sampled servo reads its joints through its own encoders (1024 "
        "counts per motor revolution through the cable ratios; count 0 at `pose`); false: the exact angles", False),
), rules=(Rule("direction", "must hold 3 numbers (x, y, z), not all zero ({direction!r} given)",
               lambda v: len(v["direction"]) == 3 and any(v["direction"])),
          Rule("direction", "applies to a three-axis model only (device.model = {model!r})",
               lambda v: v["model"] != "slider" or tuple(v["direction"]) == (1.0, 0.0, 0.0)),
          Rule("pose", "must hold the 3 joint angles (q1, q2, q3) ({pose!r} given)", lambda v: len(v["pose"]) == 3),
          Rule("pose", "applies to model = 'phantom_premium_1_5' or a device file only (device.model = {model!r})",
               lambda v: v["model"] == "phantom_premium_1_5" or is_device_file(v["model"])
               or tuple(v["pose"]) == (0.0, 0.0, 0.0)),
          Rule("joint_encoders", "needs model = 'phantom_premium_1_5' and sampled = true (the PHANToM's joint servo)",
               lambda v: not v["joint_encoders"] or (v["model"] == "phantom_premium_1_5" and v["sampled"])),
          Rule("velocity_cutoff", "needs velocity = 'filtered' and 0 < velocity_cutoff < 1 / (2 control_dt) ("
               "{velocity_cutoff:g} Hz given; the Nyquist rate of the servo, control_dt = {control_dt:g} s)",
               lambda v: (v["velocity"] == "filtered") == (v["velocity_cutoff"] > 0.0)
               and v["velocity_cutoff"] < 0.5 / v["control_dt"]),))

RUN = Table("run", "How long, and how step responses are measured.", (
    Key("duration", "float", "simulated time (at least one control step; see the memory limit)", 1.0, "s", lo=0.0,
        lo_open=True),
    Key("settling_band", "float", "relative band of the settling time of a step response", 0.02, lo=0.0, hi=1.0,
        lo_open=True, hi_open=True),
))

OUTPUT = Table("output", "What a run writes.", (
    Key("record", "bool", "write the Rerun recording `<run>.rrd`", True),
    Key("scene", "bool", "draw the 3D scene in the recording", True),
    Key("dir", "str", "output directory (relative to the current one) when the command line gives none", "runs"),
))


def _amplitude(doc: str = "amplitude") -> Key:
    return Key("amplitude", "float", doc, 1.0, "N")


def _offset() -> Key:
    return Key("offset", "float", "constant added", 0.0, "N")


def _start(doc: str = "zero before this time") -> Key:
    return Key("start", "float", doc, 0.0, "s")


INPUT_KINDS = (
    Table("input", "F_h = amplitude for t >= time, 0 before.", (
        _amplitude(), Key("time", "float", "time of the step (within the run)", 0.0, "s"),
    ), kind="step"),
    Table("input", "Square wave of +-amplitude around offset, starting high at `start`, zero before.", (
        _amplitude(), Key("frequency", "float", "frequency", 1.0, "Hz", lo=0.0, lo_open=True), _offset(),
        Key("duty", "float", "fraction of each period spent high", 0.5, lo=0.0, hi=1.0, lo_open=True, hi_open=True),
        _start(),
    ), kind="square"),
    Table("input", "Maximum-length LFSR sequence of +-amplitude around offset; the seed picks its phase.", (
        _amplitude(), _seed(),
        Key("hold", "float", "each bit holds this long (at least one control step: a shorter bit is never applied "
            "whole)", None, "s", lo=MIN_CONTROL_DT, default_doc="one control step"),
        Key("order", "int", "register length (the sequence repeats after 2**order - 1 bits)", None, lo=2, hi=32,
            default_doc="the shortest that covers the run"),
        _offset(), _start(),
    ), seeded=lambda v: True, seeded_doc="always", kind="prbs"),
    Table("input", "Sum of sines at `frequencies`, each of `amplitude`, plus offset.", (
        Key("frequencies", "floats", "the frequencies of the sines", REQUIRED, "Hz", lo=0.0, lo_open=True),
        _amplitude("amplitude of each sine"),
        Key("phases", "str", "`schroeder` (deterministic, low crest factor) or `random` (uniform, from `seed`)",
            "schroeder", choices=("schroeder", "random")),
        _seed(), _offset(),
    ), seeded=lambda v: v["phases"] == "random", seeded_doc="with phases = 'random'", kind="multisine"),
    Table("input", "Swept sine of `amplitude` from f0 at t0 to f1 at t1, zero outside [t0, t1].", (
        _amplitude(), Key("f0", "float", "start frequency", 0.1, "Hz", lo=0.0, lo_open=True),
        Key("f1", "float", "end frequency", 50.0, "Hz", lo=0.0, lo_open=True),
        Key("t0", "float", "start", 0.0, "s"),
        Key("t1", "float", "end", None, "s", default_doc="the end of the run (written into the resolved "
            "configuration)"),
        Key("method", "str", "frequency sweep", "linear", choices=("linear", "logarithmic")),
    ), rules=(Rule("t1", "must be > input.t0 = {t0!r}", lambda v: v["t1"] is None or v["t1"] > v["t0"]),),
        kind="chirp"),
    Table("input", "F_h through the points (t_i, F_i), end values held outside them.", (
        Key("points", "points", "[time, force] pairs, times strictly increasing", REQUIRED, "N",
            columns=("times", "values")),
        Key("interpolation", "str", "`linear`, or `hold` (zero-order)", "linear", choices=("linear", "hold")),
    ), kind="table"),
)

INPUT = Kinded("input", "The operator's force F_h(t) on the handle, sampled at the control instants and held "
               "over each control step.", INPUT_KINDS, required=True)

_DELAY: dict[str, Any] = {"unit": "s", "lo": 0.0}


DEADBAND_KINDS = ("off", "weber")
#: the perceptual deadband of a packet stream (``testbed.network.deadband``, docs/network.md)
DEADBAND_KEYS = (
    Key("deadband", "str", "haptic data reduction at the sender: `weber` (the perceptual deadband of Hinterseer, "
        "Steinbach et al.: a sample is sent only when it differs from the last one sent by more than `deadband_k` "
        "of it, or by `deadband_floor`, or `deadband_max_interval` after the last; the receiver holds) or `off` "
        "(every sample is sent)", "off", choices=DEADBAND_KINDS),
    Key("deadband_k", "float", "the deadband's Weber fraction k (0.1 in the TUM studies; 0 sends every change)", 0.1,
        lo=0.0),
    Key("deadband_floor", "float", "the deadband's absolute threshold: a change is sent when it exceeds "
        "max(k |F_sent|, floor)", 0.0, "N", lo=0.0),
    Key("deadband_max_interval", "float", "the longest time between two packets of the deadband (a sample is sent "
        "then whatever its change); at least `period`", None, "s", lo=0.0, lo_open=True,
        default_doc="no limit (the published rule)"),
)


def _network_keys(seed_doc: str, seed_default: Any = 0) -> tuple[Key, ...]:
    """The keys the two packet kinds of ``[delay]`` share: the sampling period, the seed, the forward timing
    stream and the two hosts' clocks."""
    return (
        Key("period", "float", "the remote side samples its force and sends it every period (a packet carries the "
            "latest sample); at least one physics step and at most the run", None, "s", lo=0.0, lo_open=True,
            default_doc="device.control_dt (written into the resolved configuration)"),
        Key("seed", "seed", seed_doc, seed_default, hi=2**63 - 1),
        Key("forward", "str", "the device's timing stream to the remote side (the round trips of the clocks' "
            "offset estimate, `estimator.sync`), in netem's words; empty: the same as the force's way back (a "
            "trace: the trace itself)", "", hi=10_000),
        Key("remote_clock_offset", "float", "the remote side's clock minus true time", 0.0, "s"),
        Key("remote_clock_drift", "float", "the remote side's clock rate error", 0.0, "ppm", lo=-1e5, hi=1e5),
        Key("device_clock_offset", "float", "the device's clock minus true time", 0.0, "s"),
        Key("device_clock_drift", "float", "the device's clock rate error", 0.0, "ppm", lo=-1e5, hi=1e5),
        *DEADBAND_KEYS,
    )

DELAY_KINDS = (
    Table("delay", "tau(t) = value.", (Key("value", "float", "the delay", 0.0, **_DELAY),), kind="constant"),
    Table("delay", "tau(t) = offset + amplitude sin(omega t + phase).", (
        Key("offset", "float", "mean delay", REQUIRED, "s"),
        Key("amplitude", "float", "amplitude", REQUIRED, **_DELAY),
        Key("omega", "float", "angular frequency", REQUIRED, "rad/s"),
        Key("phase", "float", "phase", 0.0, "rad"),
    ), rules=(Rule("offset", "offset - amplitude = {offset} - {amplitude}: the delay would go negative (s)",
                   lambda v: v["offset"] - v["amplitude"] >= 0),), kind="sine"),
    Table("delay", "tau uniform in [lo, hi], drawn afresh every control step from `seed`.", (
        Key("lo", "float", "smallest delay", REQUIRED, **_DELAY), Key("hi", "float", "largest delay", REQUIRED,
                                                                       **_DELAY),
        _seed(REQUIRED),
    ), rules=(Rule("hi", "must be >= delay.lo = {lo!r}", lambda v: v["hi"] >= v["lo"]),),
        seeded=lambda v: True, seeded_doc="always", kind="uniform"),
    Table("delay", "tau(t) piecewise linear through the points (t_i, tau_i), end values held outside them.", (
        Key("points", "points", "[time, delay] pairs, times strictly increasing, delays >= 0", REQUIRED, **_DELAY,
            columns=("times", "values")),
    ), kind="table"),
    Table("delay", "A smooth trapezoid: base, a raised-cosine rise by `height` over `rise` from `start`, held "
          "`hold`, a raised-cosine fall over `fall`, base again (max |tau'| = |height| pi / (2 min(rise, fall))).", (
        Key("base", "float", "delay before and after", REQUIRED, **_DELAY),
        Key("height", "float", "change of the delay (base + height >= 0)", REQUIRED, "s"),
        Key("start", "float", "start of the rise", 0.0, "s"),
        Key("rise", "float", "duration of the rise", 1.0, "s", lo=0.0, lo_open=True),
        Key("hold", "float", "duration at base + height", 1.0, "s", lo=0.0),
        Key("fall", "float", "duration of the fall", None, "s", lo=0.0, lo_open=True, default_doc="the rise's"),
    ), rules=(Rule("height", "base + height = {base} + {height}: the delay would go negative (s)",
                   lambda v: v["base"] + v["height"] >= 0),), kind="trapezoid"),
    Table("delay", "Packets through a network described in Linux netem's words (`docs/network.md`): the remote "
          "side sends its force sample every `period`; the device holds the sample with the newest send stamp, "
          "from the first physics step at or after its arrival. tau is the age of the held sample.", (
        Key("netem", "str", "the options of a `tc qdisc ... netem` line, e.g. `delay 30ms 10ms 25% distribution "
            "normal loss gemodel 1% 10% 70% 0.1%` (times and rates with their units; netem's `seed` word "
            "overrides `seed`)", REQUIRED, hi=10_000),
        *_network_keys("the netem channel's random draws (netem's own `seed` word wins)"),
        Key("order", "str", "`netem`: packets leave in order of their time to send (jitter reorders them, as in "
            "netem); `fifo`: none leaves before the one sent before it", "netem", choices=("netem", "fifo")),
        Key("packet_size", "int", "bytes of one packet at the qdisc (`rate` serializes it): Ethernet, IPv4 and "
            "UDP headers and a 32-byte payload", 74, "bytes", lo=1, hi=65_535),
    ), seeded=lambda v: True, seeded_doc="always (netem's `seed` word, when given, wins)", kind="network"),
    Table("delay", "Packets replayed from a measured trace, a CSV of `send_time,delay` or `send_time,receive_time` "
          "rows (s; an empty field or nan is a lost packet), under the same receiver rule as `network`.", (
        Key("file", "str", "the trace CSV (relative to the experiment file, else a shipped one, e.g. "
            "`traces/loopback_probe.csv`)", REQUIRED, hi=4096),
        Key("file_hash", "str", "content hash of the trace (written by the resolved configuration; a different "
            "file is refused)", None, default_doc="not checked"),
        Key("loop", "bool", "repeat the trace (every first-to-last send plus one typical gap) to cover the run",
            False),
        Key("offset", "float", "the trace time at the run's start: a packet sent at trace time s is sent at "
            "s - offset", None, "s", default_doc="the first send time"),
        *_network_keys("the forward timing stream's random draws, when `forward` is a netem description", 0),
    ), kind="trace"),
)

DELAY = Kinded("delay", "The network delay tau(t) of the wall force on its way back to the handle.", DELAY_KINDS,
               required=True)

SURROGATE = Table("surrogate", "The TP surrogate beside the device (resolved by the planning step, not at load).", (
    Key("model", "str", "`auto` (the TP model of `transform`, built or reused from the cache) or the path of a TP "
        "model file (relative to the experiment file)", "auto"),
    Key("transform", "path|table", "for `auto`: the transform TOML (relative to the experiment file, else a "
        "shipped one), or its resolved table (as recordings store it)", "paper_transform.toml"),
    Key("clamp", "bool", "allow tau_hat outside the model's delay domain (clamped to it and counted); without it "
        "a delay profile outside the domain is refused", False),
    Key("allow_mismatch", "bool", "use a model file whose plant, environment or control rate differ from the "
        "experiment's (the summary and the recording say so)", False),
    Key("model_hash", "str", "content hash of the model file (written by the resolved configuration; a different "
        "file is refused)", None, default_doc="not checked"),
))

ESTIMATOR_KINDS = ("exact", "timestamp")

ESTIMATOR = Table("estimator", "The delay estimate tau_hat the surrogate is scheduled with: the true delay "
                  "(`exact`) or the age of the applied force sample (`timestamp`), then bias, noise, "
                  "quantization and a low-pass filter, in that order.", (
                      Key("kind", "str", "`exact` or `timestamp`", "exact", choices=ESTIMATOR_KINDS),
                      Key("bias", "float", "constant bias", 0.0, "s"),
                      Key("noise", "float", "standard deviation of white Gaussian noise", 0.0, "s", lo=0.0),
                      Key("quantization", "float", "rounding to multiples of this (0: none)", 0.0, "s", lo=0.0),
                      Key("filter", "float", "first-order low-pass time constant (0: none)", 0.0, "s", lo=0.0),
                      _seed(),
                      # the delay's rate, for a surrogate scheduled by (tau, tau') (online.estimator)
                      Key("rate_window", "float", "the rate is the slope of the least-squares line through the "
                          "ages of this last stretch (timestamp kind)", 0.04, "s", lo=0.0, lo_open=True),
                      Key("rate_bias", "float", "constant bias of the rate", 0.0, "s/s"),
                      Key("rate_noise", "float", "standard deviation of white Gaussian noise on the rate", 0.0,
                          "s/s", lo=0.0),
                      Key("rate_filter", "float", "first-order low-pass time constant of the rate (0: none)", 0.0,
                          "s", lo=0.0),
                      # the clocks of a packet delay (delay.kind = network or trace)
                      Key("sync", "str", "for the packet kinds of `[delay]` with clocks: `none` (the age read "
                          "through the device's clock, biased by the clocks' offset) or `ntp` (the remote stamps "
                          "corrected by NTP's offset estimate from the round trips)", "none",
                          choices=("none", "ntp")),
                      Key("sync_samples", "int", "NTP's clock filter: the offset of the exchange with the least "
                          "round trip among the last this many", 8, lo=1, hi=4096),
                  ), seeded=lambda v: v["noise"] > 0 or v["rate_noise"] > 0,
                  seeded_doc="with noise > 0 or rate_noise > 0")

CONTROLLER_KINDS = ("none", "damping", "tdpa", "tp")
TDPA_OBSERVERS = ("two-port", "one-port")

CONTROLLER = Table("controller", "A local controller on the device side: every control step it reads the measured "
                   "position and velocity, the operator force, the delayed remote force and tau_hat, and commands "
                   "the motor force u on the handle (see `testbed.control`). Keys of other kinds are allowed (and "
                   "unused), so that a sweep can switch the kind.", (
                       Key("kind", "str", "`none`; `damping` (u = -b_c v); `tdpa` (time-domain passivity observer "
                           "and controller on the delayed force channel); `tp` (the LMI-designed delay-scheduled "
                           "controller)", "none", choices=CONTROLLER_KINDS),
                       Key("damping", "float", "b_c of kind = damping (required there)", None, "N s/m", lo=0.0,
                           default_doc="none"),
                       Key("max_damping", "float", "cap of the passivity controllers' adaptive damping (tdpa); the "
                           "default m / device.control_dt is the largest damping whose force, held over a control "
                           "step, does not reverse the handle's velocity", None, "N s/m", lo=0.0, lo_open=True,
                           default_doc="m / control_dt"),
                       Key("observer", "str", "for tdpa: `two-port` (Ryu, Artigas and Preusche: the channel's energy "
                           "flows observed at both ends, each side's input energy sent to the other, a passivity "
                           "controller at each end: adaptive damping at the handle, a slowed remote contact point "
                           "whose lag is the position drift) or `one-port` (Hannaford and Ryu: the channel and the "
                           "environment observed as one port at the handle, adaptive damping only)", "two-port",
                           choices=TDPA_OBSERVERS),
                       Key("design", "str", "for tp: a design directory written by `testbed design` (relative to "
                           "the experiment file), or `auto` (design `design_config` when the run starts, cached by "
                           "content)", "auto"),
                       Key("design_config", "str", "for tp with design = auto: the design TOML (relative to the "
                           "experiment file, else a shipped one)", "tp_design.toml"),
                   ))

REMOTE_KINDS = ("spring", "mujoco")
ARCHITECTURES = ("position-force", "position-position", "four-channel", "wave")

REMOTE = Table("remote", "The remote side (docs/bilateral.md): the paper's spring behind one delayed channel, or a "
               "MuJoCo slave body coupled to the delayed master position, touching a MuJoCo wall, with a forward and a "
               "backward channel. The keys of kind = mujoco are allowed (and unused) with kind = spring, so that a "
               "sweep can switch the kind.", (
    Key("kind", "str", "`spring` (F_e of `[plant]` and `[environment]`, the paper's case) or `mujoco` (a slave body "
        "and a wall in MuJoCo, their contact MuJoCo's own)", "spring", choices=REMOTE_KINDS),
    Key("scene", "str", "the remote MJCF scene: a file relative to the experiment file, else a shipped one "
        "(`assets/mjcf/`); it needs the body `slave`, its slide joint `slave_slide`, a sphere geom `tip` on it and "
        "a plane geom `wall`", "remote_wall.xml", hi=4096),
    Key("architecture", "str", "`position-force` (the master feels the measured contact force), "
        "`position-position` (the master feels the coupling force F_c, computed on the slave side), `four-channel` "
        "(Lawrence's four channels with local force feedback, gains `c1` .. `c6`) or `wave` (wave variables of "
        "impedance `wave_b` in both channels)", "position-force", choices=ARCHITECTURES),
    Key("mass", "float", "slave mass", 1.0, "kg", lo=0.0, lo_open=True),
    Key("damping", "float", "slave damping (to the ground)", 10.0, "N s/m", lo=0.0),
    Key("coupling_k", "float", "stiffness of the PD coupling that pulls the slave toward the received master "
        "position", 2000.0, "N/m", lo=0.0, lo_open=True),
    Key("coupling_b", "float", "damping of the coupling (on the received master velocity)", 50.0, "N s/m", lo=0.0),
    Key("wall_x", "float", "position of the wall's face (the slave starts at 0, outside the wall)", 0.005, "m",
        lo=0.0),
    Key("wall_k", "float", "contact stiffness of the wall", 1e4, "N/m", lo=0.0, lo_open=True, hi=1e7),
    Key("wall_b", "float", "contact damping of the wall", 10.0, "N s/m", lo=0.0),
    Key("c1", "float", "four-channel: the forward velocity channel C_1 as a multiple of the transparent "
        "Z_s + C_s (the slave's impedance and its coupling; 1: transparent)", 1.0, "", lo=-1e3, hi=1e3),
    Key("c2", "float", "four-channel: the backward force channel C_2 (the contact force to the master)", None, "",
        lo=-1e3, hi=1e3, default_doc="1 + c6 (transparent)"),
    Key("c3", "float", "four-channel: the forward force channel C_3 (the operator's force to the slave)", None, "",
        lo=-1e3, hi=1e3, default_doc="1 + c5 (transparent)"),
    Key("c4", "float", "four-channel: the backward velocity channel C_4 as a multiple of the transparent "
        "-(Z_m + C_m) (the master's impedance and its coupling; 1: transparent)", 1.0, "", lo=-1e3, hi=1e3),
    Key("c5", "float", "four-channel: the slave's local force feedback C_5 (on the contact force), > -1", 0.0, "",
        lo=-1.0, lo_open=True, hi=1e3),
    Key("c6", "float", "four-channel: the master's local force feedback C_6 (on the operator's force), > -1", 0.0,
        "", lo=-1.0, lo_open=True, hi=1e3),
    Key("wave_b", "float", "wave: the wave impedance b of u = (F + b v) / sqrt(2 b), w = (F - b v) / sqrt(2 b)",
        50.0, "N s/m", lo=0.0, lo_open=True),
    Key("wave_drift_k", "float", "wave: the position drift correction, a spring between the slave and the master "
        "position sent beside the forward wave (0: none, the channel passive)", 0.0, "N/m", lo=0.0),
))

DELAY_FORWARD = Kinded("delay_forward", "The network delay of the forward channel (master position and velocity to "
                       "the slave; `[remote] kind = 'mujoco'` only): the kinds and keys of `[delay]`. Absent: no "
                       "forward delay.", tuple(replace(t, name="delay_forward") for t in DELAY_KINDS), home="delay")

OPERATOR_KINDS = ("force", "impedance")

#: the hand's impedance by default: one participant's fitted arm end-point dynamics holding a haptic device's
#: handle (van Beek, Bergmann Tiest, Mugge and Kappers, "Haptic perception of force magnitude and its relation to
#: postural arm dynamics in 3D", Scientific Reports 5, 18004, 2015, Fig. 3: M = 0.554 kg, B = 6.45 N s/m,
#: K = 135 N/m); docs/bilateral.md
HAND_MASS, HAND_DAMPING, HAND_STIFFNESS = 0.554, 6.45, 135.0

OPERATOR = Table("operator", "The operator (`[remote] kind = 'mujoco'` only for `impedance`): a force F_h from "
                 "`[input]`, or a hand that pulls the handle toward a reference position x_d(t) from `[input]` (then "
                 "read in metres): its mass rides on the handle, F_h = stiffness (x_d - x) - damping x'.", (
    Key("kind", "str", "`force` (F_h = the input, N) or `impedance` (the hand, x_d = the input, m)", "force",
        choices=OPERATOR_KINDS),
    Key("mass", "float", "hand mass (impedance)", HAND_MASS, "kg", lo=0.0),
    Key("damping", "float", "hand damping (impedance)", HAND_DAMPING, "N s/m", lo=0.0),
    Key("stiffness", "float", "hand stiffness (impedance)", HAND_STIFFNESS, "N/m", lo=0.0),
))

SWEEP_DOC = ("Dotted keys to lists of values (`\"delay.value\" = [0.0, 0.02]`): one run per point of the "
             "Cartesian product, in file order, each named `<name>__<key>=<value>...` (values printed precisely "
             "enough to tell them apart; identical points get an index suffix `__<i>`). Every point is checked "
             "before the first runs.")

SWEEP_BACKENDS = ("local", "ray")
MAX_REPLICATES = 1000
"""Replicates of one sweep point (``[sweep] replicates``); the sweep's point limit holds for the product too."""

SWEEP_DOC = SWEEP_DOC + (" Beside the dotted keys, three keys without a dot say how the sweep runs (they are not "
                         "swept): `backend`, `jobs` (neither changes a number) and `replicates` (it adds points).")

SWEEP = Table("sweep", SWEEP_DOC, (
    Key("backend", "str", "where the points run: `local` (a local process pool) or `ray` (Ray tasks: "
        "the cluster named by `RAY_ADDRESS`, else a local Ray; `pip install 'testbed[ray]'`); `--backend` "
        "overrides it", None, choices=SWEEP_BACKENDS, default_doc="local"),
    Key("jobs", "int", "points run at once (local: this process and jobs - 1 worker processes; ray: CPUs of a "
        "local Ray); `--jobs` overrides it", None, lo=1, hi=4096,
        default_doc="all cores (one process when the sweep is short)"),
    Key("replicates", "int", "runs of every point, each with its own top-level seed spawned from `seed` "
        "(`numpy.random.SeedSequence(seed).spawn`: replicate i draws the same numbers whatever the count); needs "
        "the top-level seed and no fixed `seed` in a random table; the runs are named `...__replicate=<i>` and "
        "the sweep's table gets the spread (mean, 95 % intervals) of every measure over them", 1, lo=1,
        hi=MAX_REPLICATES),
))

STABILITY = Table("stability", "Measure each run's decay rate on the device and compute the exact rightmost "
                  "characteristic root of its delayed loop (the summary's `stability` section; see "
                  "`testbed.execution.stability`). Needs a step input and a spring environment.", (
    Key("skip", "float", "time after the step before the decay is fitted (the fastest modes die out)", 0.02, "s",
        lo=0.0),
    Key("floor", "float", "peaks of |x - x_final| below floor * |x_final| are not fitted (rounding, not decay)",
        1e-9, lo=0.0, lo_open=True, hi=1e-2),
))

LIVE = Table("live", "The live loop of `testbed live` (docs/live.md): its safety and its port. `testbed run` "
             "ignores it.", (
    Key("stale_after", "float", "the device commands zero force while the newest remote sample is older than this "
        "(by the device's clock: now - the send time of the reading it was computed from); counted in the "
        "summary's `live.stale_ticks`", 0.1, "s", lo=0.0, lo_open=True, hi=60.0),
    Key("max_misses", "int", "the watchdog: this many consecutive missed deadlines (a tick started a period or "
        "more late) stop the loop with zero force (exit 3)", 50, lo=1, hi=1_000_000),
    Key("udp_port", "int", "the UDP port of the remote side (`--serve` listens there; the device sends there); 0: "
        "a free port chosen for the remote process `testbed live` starts on this machine", 0, lo=0, hi=65535),
))

WORKSPACE = Table("workspace", "The PHANToM's largest stable spring across its workspace, exact beside measured "
                  "(`testbed workspace`, docs/devices.md, \"Stability across the workspace\"): the exact K_max of the "
                  "loop linearized at every pose (q1 = 0, q2, q3) of the grid within the joint limits, per delay, and "
                  "one pressing run per pose, delay and factor, the spring at factor x K_max (the experiment's other "
                  "tables: the run, with `device.pose`, `delay.value` and `plant.k` set per run). `testbed run` "
                  "ignores it.", (
    Key("q2", "floats", "the grid's shoulder angles q2 (each within the joint's limits)", REQUIRED, "rad"),
    Key("q3", "floats", "the grid's elbow angles q3 (each within the joint's limits; a pose (q2, q3) whose q3 - q2 "
        "is outside the parallelogram's range is left out)", REQUIRED, "rad"),
    Key("delays", "floats", "the constant delays of the map", REQUIRED, "s", lo=0.0, lo_open=True, hi=1.0),
    Key("factors", "floats", "the pressing runs' springs as multiples of each cell's exact K_max (exactly stable "
        "below 1)", REQUIRED, lo=0.0, lo_open=True, hi=100.0),
    Key("near", "float", "the band next to the boundary: a run with |factor - 1| <= near is not counted in the "
        "agreement away from the boundary", 0.1, lo=0.0, hi=1.0, hi_open=True),
), rules=(Rule("factors", "must not hold 1 (a spring at K_max exactly is on the boundary): {factors!r}",
               lambda v: 1.0 not in v["factors"]),))

NAME_DOC = (f"the name (of the runs and their files): {NAME_CHARACTERS}, not starting with a dot, at most "
            f"{MAX_NAME_LENGTH} characters")

EXPERIMENT_TOP = Table("", "Top-level keys.", (
    Key("name", "name", NAME_DOC, None, hi=MAX_NAME_LENGTH, default_doc="the file name without `.toml`"),
    Key("description", "str", "one line for summaries", "", hi=1000),
    _TOP_SEED,
))

_LIMITS = (
    Limit("name length", MAX_NAME_LENGTH, "characters", "an experiment's name, or a run's with its sweep labels: "
          "with `.rrd` and a temporary name's `.<pid>.tmp` around it, below the 255 bytes file systems allow"),
    Limit("file size", MAX_FILE_BYTES, "bytes", "a configuration file (refused before it is read)"),
    Limit("nesting depth", MAX_DEPTH, "levels", "tables and lists inside each other"),
    Limit("list items", MAX_LIST_ITEMS, "items", "items of one list value"),
)

EXPERIMENT = FileSchema(
    "experiment", "An experiment file: one scenario, optionally swept.", EXPERIMENT_TOP,
    (PLANT, ENVIRONMENT, DEVICE, RUN, INPUT, DELAY, OUTPUT, SURROGATE, ESTIMATOR, CONTROLLER, REMOTE, DELAY_FORWARD,
     OPERATOR, STABILITY, LIVE, WORKSPACE, SWEEP),
    limits=(*_LIMITS,
            Limit("delay buffer", MAX_BUFFER_SAMPLES, "samples", "capacity / physics step + 3 samples (about 16 "
                  "bytes each in MuJoCo): a 1000 s delay at 1 kHz"),
            Limit("run memory", MAX_RUN_MEMORY, "bytes", f"estimated {BYTES_PER_CONTROL_STEP} bytes per control "
                  f"step, plus {BYTES_PER_PHYSICS_STEP} per physics step when the delay varies (2 GiB: about 2e6 "
                  "control steps, 35 min at 1 kHz)"),
            Limit("sweep points", MAX_SWEEP_POINTS, "runs", "runs of one sweep (the product of its lists and "
                  "`replicates`)"),
            Limit("trace packets", MAX_TRACE_ROWS, "rows", "packets of a measured trace (`delay.kind = \"trace\"`): "
                  "70 min of a 1 kHz stream")),
    checks=(
        "`input.time` of a step is within the run; `run.duration` is at least one control step.",
        "A PRBS bit (`input.hold`) is at least one control step (`device.control_dt`).",
        ("The delay profile's maximum is within `device.buffer_capacity`, and the buffer it needs within the "
        "buffer limit."),
        "The run's estimated memory is within the memory limit.",
        ("RK4 is stable on the modes it integrates inside a physics step h: the largest |R(lambda h)| over the "
         "roots of m s^2 + b s + k, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, is at most 1 (a damper alone: "
         "b h / m <= 2.785), for the handle (`plant.m` with the hand's mass, `plant.b` with its damping, the "
         "hand's stiffness, and `plant.k` when the spring is undelayed) and a MuJoCo slave (`remote.mass`, "
         "`remote.damping` + `remote.coupling_b`, `remote.coupling_k`); beyond it the run would diverge."),
        ("A random part (`uniform` delay, `prbs`, random-phase `multisine`, estimator with noise) has a seed: "
        "its own or one derived from the top-level `seed`."),
        "Every point of a sweep is a valid experiment, and every run of it has its own name.",
        "`[surrogate]` without `[estimator]` gets the default estimator (`exact`).",
        ("The delay profile lies in the surrogate's delay domain, unless `surrogate.clamp` (checked where the "
        "surrogate's model is resolved)."),
        ("`[delay_forward]` and `[operator] kind = 'impedance'` need `[remote] kind = 'mujoco'`; with it, the remote "
         "scene is read (a missing or invalid file, or one without the names it needs, is refused), `[environment]` "
         "stays the default, a `[surrogate]` needs a transform of kind `bilateral`, and `[controller]` takes "
         "`none`, `damping` and `tdpa` with the one-port observer."),
        ("A packet delay (`network`, `trace`): its `period` is at least one physics step (and a whole number of "
         "them) and at most the run; its netem description and its trace file are read and checked, and the "
         "trace's content hash matches `file_hash` when given."),
    ))

# ------------------------------------------------------------------------------------------- the transform file

HULL_KINDS = ("snnn", "cno", "mvs")
STATIC_GAINS = ("free", "measured")

TRANSFORM_SETTINGS = Table("transform", "The paper's extended TP model transformation: an LTI model identified on "
                           "the device at every delay of an equidistant grid, HOSVD, convex hull (the keys of "
                           "`testbed.tp.transform.TransformSettings`; the default kind).", (
    Key("lo", "float", "smallest delay of the grid", 0.0, "s", lo=0.0),
    Key("hi", "float", "largest delay of the grid (below the delay margin unless `allow_past_margin`)", 0.07, "s",
        lo=0.0),
    Key("points", "int", "delays of the equidistant grid (each costs an identification, and one more at its "
        "midpoint with `validation`; a grid whose cost is beyond the transformation's limit is refused with its "
        "estimate; at most as many as the structured kinds' grids)", 137, lo=2, hi=100_000),
    Key("duration", "float", "excitation per delay", 2.0, "s", lo=0.0, lo_open=True),
    Key("nb", "int", "OE numerator order (at most 64, as the collocation's states: a device model, not a fit of "
        "noise)", 2, lo=1, hi=64),
    Key("nf", "int", "OE denominator order (states; at most 64, as `nb`)", 2, lo=1, hi=64),
    Key("nk", "int", "input delay, samples (at most 10000: 10 s at 1 kHz, beyond the buffer of any grid delay)", 1,
        lo=0, hi=10_000),
    Key("error_norm", "float", "p of the OE criterion sum |e|^p (2: least squares)", 2.0, lo=2.0, hi=64.0),
    Key("static_gain", "float", "`free` (each model's own), `measured` (a static test on the device) or a number "
        "every model's static gain is fixed to", "free", "m/N", lo=0.0, lo_open=True, choices=STATIC_GAINS),
    Key("keep", "int", "singular values kept (at most `points`, checked with the tensor's rank at load)", None, lo=1,
        hi=100_000, default_doc="all (or those above `tol`)"),
    Key("tol", "float", "keep the singular values above this", None, lo=0.0, default_doc="not used"),
    Key("hull", "str", "convex hull of the weighting functions", "cno", choices=HULL_KINDS),
    Key("hull_seed", "seed", "random starts of CNO", 0, hi=2**63 - 1),
    Key("sn_tol", "float", "RMS residual below which the constant function is in the span of the weights", 1e-4,
        lo=0.0, hi=1.0, lo_open=True, hi_open=True),
    Key("validation", "bool", "identify at the grid midpoints too, for gamma", True),
    Key("min_fit", "float", "an identification below this fit fails", 90.0, "percent", lo=0.0, hi=100.0,
        hi_open=True),
    Key("allow_past_margin", "bool", "identify delays at or past the delay margin (unstable loop)", False),
    Key("nthread", "int", "threads of the batch simulation (0: all CPUs; at most 4096, as `sweep.jobs`)", 0, lo=0,
        hi=4096),
), rules=(Rule("hi", "must be > lo = {lo!r} (s)", lambda v: v["hi"] > v["lo"]),
          Rule("keep", "give at most one of keep and tol", lambda v: v["keep"] is None or v["tol"] is None)),
    kind="grid")

SPACINGS = ("geometric", "uniform")
"""Delay grids of the structured kind: constant ratio or equidistant."""


def _nodes_increase(nodes: Any) -> bool:
    return nodes is None or (len(nodes) >= 2 and nodes[0] == 0.0 and nodes[-1] == 1.0
                             and all(b > a for a, b in itertools.pairwise(nodes)))


#: the CNO seed and the identification runs of the structured transport models (structured, network)
_TRANSPORT_IDENT_KEYS = (
    Key("hull_seed", "seed", "random starts of CNO", 1, hi=2**63 - 1),
    Key("ident_delays", "floats", "constant delays of the identification runs", (0.02, 0.05), "s", lo=0.0,
        lo_open=True),
    Key("ident_duration", "float", "excitation per identification run", 2.0, "s", lo=0.0, lo_open=True),
    Key("ident_nodes", "int", "Chebyshev nodes of the identification's simulator", 24, lo=2, hi=64),
)

STRUCTURED_SETTINGS = Table("transform", "The structured TP model (`testbed.tp.structured`, "
                            "docs/structured-model.md): the plant identified from device runs, the delay a "
                            "collocated transport, scheduled by tau and its rate tau' (the keys of "
                            "`testbed.tp.structured.StructuredSettings`).", (
    Key("lo", "float", "smallest delay of the grid (> 0: the transport is scheduled by 1/tau)", 0.002, "s",
        lo=0.0, lo_open=True),
    Key("hi", "float", "largest delay of the grid", 0.07, "s", lo=0.0, lo_open=True),
    Key("points", "int", "delays of the grid", 1001, lo=2, hi=100_000),
    Key("spacing", "str", "`geometric` or `uniform` delay grid", "geometric", choices=SPACINGS),
    Key("rate_lo", "float", "smallest rate of the grid (above -1: causality)", -0.5, "s/s", lo=-1.0, lo_open=True),
    Key("rate_hi", "float", "largest rate of the grid (below 1: the transport's outflow speed (1 - tau') / tau "
        "stays positive)", 0.5, "s/s", hi=1.0, hi_open=True),
    Key("rate_points", "int", "rates of the grid (0: tau only, a one-parameter model)", 11, lo=0, hi=10_000),
    Key("collocation", "int", "delay states N (Chebyshev nodes) unless `nodes` is given", 6, lo=1, hi=64),
    Key("nodes", "floats", "all N + 1 collocation nodes, increasing from 0 to 1", None, lo=0.0, hi=1.0,
        default_doc="Chebyshev"),
    Key("hull", "str", "hull per mode (closed two-vertex form for rank 2)", "cno", choices=HULL_KINDS),
    *_TRANSPORT_IDENT_KEYS,
), rules=(Rule("hi", "must be > lo = {lo!r} (s)", lambda v: v["hi"] > v["lo"]),
          Rule("rate_points", "0 (tau only) or >= 2 with rate_lo < rate_hi (got {rate_lo!r}, {rate_hi!r})",
               lambda v: v["rate_points"] == 0 or (v["rate_points"] >= 2 and v["rate_lo"] < v["rate_hi"])),
          Rule("nodes", "must increase strictly from 0 to 1", lambda v: _nodes_increase(v["nodes"])),
          Rule("nodes", "at most 65 nodes (64 delay states, as `collocation`)",
               lambda v: v["nodes"] is None or len(v["nodes"]) <= 65)),
    kind="structured")

NETWORK_SETTINGS = Table("transform", "The network TP model (`testbed.tp.network_model`, "
                         "docs/network-surrogate.md): the structured transport held between packet arrivals and "
                         "re-mapped at each, scheduled by the window length a (the age of the held sample) and, at "
                         "an arrival, by the ratio a'/a (the keys of `testbed.tp.network_model.NetworkSettings`).", (
    Key("lo", "float", "smallest window length (age of the held sample) of the grid (> 0: the flow is scheduled "
        "by 1/a; the flow is held at each physics step's midpoint, at least half the physics step: 0.5 ms under "
        "packets every 1 ms control step, one physics step each)", 0.00025, "s",
        lo=0.0, lo_open=True),
    Key("hi", "float", "largest window length of the grid (a longer hold is clamped and counted)", 0.25, "s",
        lo=0.0, lo_open=True),
    Key("points", "int", "window lengths of the grid", 2001, lo=2, hi=100_000),
    Key("spacing", "str", "`geometric` or `uniform` window grid", "geometric", choices=SPACINGS),
    Key("collocation", "int", "window states N (Chebyshev nodes) unless `nodes` is given", 12, lo=1, hi=64),
    Key("nodes", "floats", "all N + 1 collocation nodes, increasing from 0 to 1", None, lo=0.0, hi=1.0,
        default_doc="Chebyshev"),
    Key("hull", "str", "hull of the flow's mode (closed two-vertex form: rank 2)", "cno", choices=HULL_KINDS),
    *_TRANSPORT_IDENT_KEYS,
), rules=(Rule("hi", "must be > lo = {lo!r} (s)", lambda v: v["hi"] > v["lo"]),
          Rule("nodes", "must increase strictly from 0 to 1", lambda v: _nodes_increase(v["nodes"])),
          Rule("nodes", "at most 65 nodes (64 window states, as `collocation`)",
               lambda v: v["nodes"] is None or len(v["nodes"]) <= 65)),
    kind="network")

BILATERAL_SETTINGS = Table("transform", "The TP model of the bilateral loop scheduled by both delays "
                           "(`testbed.tp.bilateral_kind`, docs/bilateral.md): the plant parts (master, slave, "
                           "coupling, wall) identified from bilateral device runs, the two delays collocated "
                           "transports, one HOSVD and one hull per delay (the keys of "
                           "`testbed.tp.bilateral_kind.BilateralSettings`). An experiment's `auto` surrogate sets "
                           "`architecture`, `mass` ... `wall_b` from its `[remote]` and `contact` from its "
                           "`remote.wall_x` (0: pressed against the wall from the start).", (
    Key("lo", "float", "smallest backward delay tau_b of the grid (> 0: the transport is scheduled by 1/tau)", 0.002,
        "s", lo=0.0, lo_open=True),
    Key("hi", "float", "largest backward delay of the grid", 0.05, "s", lo=0.0, lo_open=True),
    Key("points", "int", "backward delays of the grid", 101, lo=2, hi=10_000),
    Key("forward_lo", "float", "smallest forward delay tau_f of the grid", 0.002, "s", lo=0.0, lo_open=True),
    Key("forward_hi", "float", "largest forward delay of the grid", 0.05, "s", lo=0.0, lo_open=True),
    Key("forward_points", "int", "forward delays of the grid", 101, lo=2, hi=10_000),
    Key("spacing", "str", "`geometric` or `uniform` grids (both delays)", "geometric", choices=SPACINGS),
    Key("collocation", "int", "delay states N of each channel (Chebyshev nodes) unless `nodes` is given", 6, lo=1,
        hi=64),
    Key("nodes", "floats", "all N + 1 collocation nodes of each channel, increasing from 0 to 1", None, lo=0.0,
        hi=1.0, default_doc="Chebyshev"),
    Key("hull", "str", "hull per delay (closed two-vertex form for rank 2)", "cno", choices=HULL_KINDS),
    Key("hull_seed", "seed", "random starts of CNO", 1, hi=2**63 - 1),
    Key("architecture", "str", "the loop's architecture (as `remote.architecture`; the two-channel ones: the "
        "four-channel and wave loops have no TP model)", "position-force", choices=ARCHITECTURES[:2]),
    Key("contact", "bool", "the loop in permanent contact with the wall (else in free space)", False),
    Key("mass", "float", "slave mass of the identification runs", 1.0, "kg", lo=0.0, lo_open=True),
    Key("damping", "float", "slave damping of the identification runs", 10.0, "N s/m", lo=0.0),
    Key("coupling_k", "float", "coupling stiffness of the identification runs", 2000.0, "N/m", lo=0.0, lo_open=True),
    Key("coupling_b", "float", "coupling damping of the identification runs", 50.0, "N s/m", lo=0.0),
    Key("wall_k", "float", "wall stiffness of the identification runs (contact)", 1e4, "N/m", lo=0.0, lo_open=True,
        hi=1e7),
    Key("wall_b", "float", "wall damping of the identification runs (contact)", 10.0, "N s/m", lo=0.0),
    Key("ident_forward", "floats", "forward delays of the identification runs (paired with `ident_backward`)",
        (0.01, 0.03), "s", lo=0.0, lo_open=True),
    Key("ident_backward", "floats", "backward delays of the identification runs", (0.03, 0.01), "s", lo=0.0,
        lo_open=True),
    Key("ident_duration", "float", "excitation per identification run", 2.0, "s", lo=0.0, lo_open=True),
    Key("ident_nodes", "int", "Chebyshev nodes of each channel in the identification's simulator", 24, lo=2, hi=64),
), rules=(Rule("hi", "must be > lo = {lo!r} (s)", lambda v: v["hi"] > v["lo"]),
          Rule("forward_hi", "must be > forward_lo = {forward_lo!r} (s)", lambda v: v["forward_hi"] > v["forward_lo"]),
          Rule("ident_backward", "must pair with ident_forward: as many delays ({ident_forward!r})",
               lambda v: len(v["ident_backward"]) == len(v["ident_forward"])),
          Rule("nodes", "must increase strictly from 0 to 1", lambda v: _nodes_increase(v["nodes"])),
          Rule("nodes", "at most 65 nodes (64 delay states, as `collocation`)",
               lambda v: v["nodes"] is None or len(v["nodes"]) <= 65)),
    kind="bilateral")

POSE_PARAMETERS = ("tau,q2,q3", "tau,q2", "tau,q3")
"""The modes a PHANToM model may be scheduled by (``[transform] parameters`` of kind ``phantom_pose``): the delay and
the joint angles M(q) and J(q) depend on (q1 only rotates the arm: the model is written in the arm's frame)."""

POSE_SETTINGS = Table("transform", "The TP model of the PHANToM's delayed loop scheduled by the delay and the pose "
                      "(`testbed.tp.pose_kind`, docs/tp-pose.md): the tip-space inverse inertia identified from "
                      "device runs at every grid point (q1 = 0: the arm's frame), the delay a collocated transport, "
                      "one HOSVD and one hull per mode (the keys of `testbed.tp.pose_kind.PoseSettings`). The "
                      "`[device]` must be `model = \"phantom_premium_1_5\"`.", (
    Key("parameters", "str", "the modes, comma-separated: the delay and the joint angles scheduled (q1 is a known "
        "rotation of the arm's frame, not a mode)", "tau,q2,q3", choices=POSE_PARAMETERS),
    Key("lo", "float", "smallest delay of the grid (> 0: the transport is scheduled by 1/tau)", 0.005, "s", lo=0.0,
        lo_open=True),
    Key("hi", "float", "largest delay of the grid", 0.04, "s", lo=0.0, lo_open=True),
    Key("points", "int", "delays of the grid", 6, lo=2, hi=200),
    Key("spacing", "str", "`geometric` or `uniform` delay grid", "geometric", choices=SPACINGS),
    Key("q2_lo", "float", "smallest q2 of the grid (the upper link above the horizontal)", -0.1, "rad"),
    Key("q2_hi", "float", "largest q2 of the grid", 0.5, "rad"),
    Key("q2_points", "int", "q2 values of the grid", 4, lo=2, hi=50),
    Key("q3_lo", "float", "smallest q3 of the grid (the lower link from the downward vertical)", 0.0, "rad"),
    Key("q3_hi", "float", "largest q3 of the grid", 0.6, "rad"),
    Key("q3_points", "int", "q3 values of the grid", 4, lo=2, hi=50),
    Key("pose", "floats", "(q2, q3) where a joint angle left out of `parameters` is held", (0.2, 0.3), "rad"),
    Key("collocation", "int", "delay states N per axis (Chebyshev nodes) of the model", 8, lo=1, hi=32),
    Key("hull", "str", "hull per mode (closed two-vertex form for rank 2)", "mvs", choices=HULL_KINDS),
    Key("hull_seed", "seed", "random starts of CNO", 1, hi=2**63 - 1),
    Key("rel_tol", "float", "singular values of a mode below rel_tol times its largest are dropped (0: every one "
        "above rounding kept, the model exact at the grid points)", 0.0, lo=0.0, hi=1.0, hi_open=True),
    Key("ident_duration", "float", "excitation per identification run (three per grid point, one per axis)", 0.5,
        "s", lo=0.0, lo_open=True),
    Key("ident_nodes", "int", "Chebyshev nodes per axis in the identification's simulator", 16, lo=2, hi=48),
), rules=(Rule("hi", "must be > lo = {lo!r} (s)", lambda v: v["hi"] > v["lo"]),
          Rule("q2_hi", "must be > q2_lo = {q2_lo!r} (rad)", lambda v: v["q2_hi"] > v["q2_lo"]),
          Rule("q3_hi", "must be > q3_lo = {q3_lo!r} (rad)", lambda v: v["q3_hi"] > v["q3_lo"]),
          Rule("pose", "must hold 2 joint angles (q2, q3)", lambda v: len(v["pose"]) == 2)),
    kind="phantom_pose")

TRANSFORM_KIND_TABLES = (TRANSFORM_SETTINGS, STRUCTURED_SETTINGS, NETWORK_SETTINGS, BILATERAL_SETTINGS,
                         POSE_SETTINGS)
"""The ``[transform]`` table of each kind of transformation (``kind`` picks one; none: ``grid``). A new kind adds
its table here and its entry to ``testbed.tp.kinds.KINDS`` (docs/transformation.md, "Adding a kind")."""

TRANSFORM_KINDS = Kinded("transform", "The transformation that turns the device into a TP model: `kind` picks "
                         "it and its keys (without `kind`: the paper's, `grid`).", TRANSFORM_KIND_TABLES,
                         default="grid")

EXCITATION = Kinded("transform.excitation", "The operator force that excites the device at every delay (the "
                    "kinds and keys of `[input]`).", INPUT_KINDS)

EXCITATION_DEFAULT = {"kind": "prbs", "amplitude": 1.0, "hold": 0.05, "seed": 1}
"""The excitation when a transform file of kind ``grid`` has no ``[transform.excitation]``."""

STRUCTURED_EXCITATION_DEFAULT = {"kind": "prbs", "amplitude": 1.0, "hold": 0.15, "seed": 1}
"""The excitation of the identification runs when a transform file of kind ``structured`` has none."""

POSE_EXCITATION_DEFAULT = {"kind": "prbs", "amplitude": 0.2, "hold": 0.02, "seed": 1}
"""The excitation of the PHANToM's identification runs without a ``[transform.excitation]``: small motions."""

BILATERAL_EXCITATION_DEFAULT = {"kind": "prbs", "amplitude": 0.5, "offset": 1.0, "hold": 0.15, "seed": 1}
"""The excitation of the identification runs of kind ``bilateral`` without one: a push between 0.5 and 1.5 N, so
that a slave pressed against the wall stays in contact."""

TRANSFORM_TOP = Table("", "Top-level keys.", (
    Key("name", "name", NAME_DOC, None, hi=MAX_NAME_LENGTH, default_doc="the file name without `.toml`"),
    Key("description", "str", "one line for summaries", "", hi=1000),
    _TOP_SEED,
))

TRANSFORM = FileSchema(
    "transform", "A transform file: the plant, the device and the transformation's settings.", TRANSFORM_TOP,
    (PLANT, DEVICE, TRANSFORM_KINDS, EXCITATION), limits=_LIMITS,
    checks=("The excitation has energy (it is not constant over `transform.duration`, kind `grid`, or "
            "`transform.ident_duration`, kind `structured`).",
            "The device's delay buffer holds the grid's longest delay (`grid`) and every identification delay "
            "(`structured`).",
            "`transform.hi` is below the delay margin, unless `transform.allow_past_margin` (kind `grid`).",
            "`keep` is at most the largest rank the model tensor can have (2n + 1 for n states, one less with a "
            "fixed static gain, at most `points`; checked when the file is loaded) and at most its numerical rank "
            "(checked after identification).",
            "The grid identification's cost is within its limits (the positions held at once, the MuJoCo steps; "
            "checked when the file is loaded)."))

FILES = (EXPERIMENT, TRANSFORM)

TABLES: dict[str, Table | Kinded] = {t.name: t for f in FILES for t in f.tables}
"""Every table by its dotted name: where ``build_dataclass`` and ``kinded`` find the spec of a table."""
