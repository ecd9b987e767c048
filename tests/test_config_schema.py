"""The one schema of experiment and transform files: every key of every table in it with the
dataclass defaults, one error type with the key, the reference docs/experiments.md generated from it, resolved
configurations holding every default, and loading that writes nothing."""

import dataclasses
import pickle
import textwrap
from pathlib import Path

import numpy as np
import pytest

from testbed import load_experiment
from testbed.config import reference, schema
from testbed.errors import NO_VALUE, ConfigError
from testbed.execution.experiment import (
    OutputConfig,
    RunConfig,
    SurrogateConfig,
    from_config,
    shipped_experiment,
)
from testbed.online.estimator import Estimator
from testbed.physics import inputs, profiles
from testbed.physics.device import DeviceConfig, Environment
from testbed.physics.plant import ImpedanceParams

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ("fig4_step_delays.toml", "table2_constant.toml", "fig10_sine_delay.toml", "fig11_random_delay.toml")


def test_docs_experiments_md_is_the_reference_rendered_from_the_schema():
    shipped = (ROOT / reference.DOC_PATH).read_text()
    assert shipped == reference.markdown(), "docs/experiments.md is stale: run python -m testbed.config.reference"


def test_the_reference_names_every_table_key_and_limit():
    text = reference.markdown()
    for file in schema.FILES:
        for table in file.tables:
            assert f"### `[{table.name}]`" in text
            for body in (table.kinds if isinstance(table, schema.Kinded) else (table,)):
                for key in body.keys:
                    assert f"| `{key.name}` |" in text
        for limit in file.limits:
            assert f"| {limit.name} | {limit.value:,.0f} |" in text
    # type, unit, range, default of one key, by hand
    assert "| `duration` | number | s | in [1e-12, 1e+09] | `1` |" in text
    assert "| delay buffer | 1,048,576 | samples |" in text


DATACLASSES = [
    (ImpedanceParams, schema.PLANT), (Environment, schema.ENVIRONMENT), (DeviceConfig, schema.DEVICE),
    (RunConfig, schema.RUN), (OutputConfig, schema.OUTPUT), (SurrogateConfig, schema.SURROGATE),
    (Estimator, schema.ESTIMATOR),
    *[(inputs.KINDS[t.kind], t) for t in schema.INPUT_KINDS],
    *[(profiles.KINDS[t.kind], t) for t in schema.DELAY_KINDS],
]


@pytest.mark.parametrize("cls, spec", DATACLASSES, ids=[f"{c.__module__}.{c.__name__}" for c, _ in DATACLASSES])
def test_every_field_is_a_key_of_the_schema_with_the_same_default(cls, spec):
    keys = {k.name: k for k in spec.keys}
    for f in dataclasses.fields(cls):
        if f.name in getattr(cls, "DERIVED_FIELDS", ()):  # set from other tables (a packet delay's horizon)
            continue
        name = "points" if f.name in ("times", "values") else f.name
        assert name in keys, f"{cls.__name__}.{f.name} is not in the schema"
        if f.default is not dataclasses.MISSING:
            assert keys[name].default == f.default, name
        elif keys[name].default is not schema.REQUIRED:
            pytest.fail(f"{cls.__name__}.{f.name} has no default but the schema gives one")
    field_names = {f.name for f in dataclasses.fields(cls)} | {"points"}
    assert not set(getattr(cls, "DERIVED_FIELDS", ())) & set(keys)
    assert set(keys) - field_names <= {"model_hash"}  # the schema knows no key the class lacks (but the hash)


def test_the_transform_table_matches_transform_settings():
    from testbed.tp import hull, transform

    keys = {k.name: k for k in schema.TRANSFORM_SETTINGS.keys}
    fields = {f.name: f for f in dataclasses.fields(transform.TransformSettings)}
    assert set(keys) == set(fields)
    assert all(keys[n].default == fields[n].default for n in fields)
    assert schema.HULL_KINDS == hull.HULL_KINDS and schema.STATIC_GAINS == transform.STATIC_GAINS
    assert schema.TRANSFORM_SETTINGS.key("error_norm").hi == transform.MAX_ERROR_NORM


def test_a_transform_file_without_excitation_gets_the_schemas_default(tmp_path):
    from testbed.tp.transform import load_config

    path = tmp_path / "t.toml"
    path.write_text("[transform]\npoints = 3\n")
    config = load_config(path)
    assert config.excitation == inputs.PRBS(amplitude=1.0, hold=0.05, seed=1)
    assert {k: v for k, v in config.config["transform"]["excitation"].items() if k in schema.EXCITATION_DEFAULT} \
        == schema.EXCITATION_DEFAULT


def test_one_error_type_carries_key_value_reason_and_file():
    err = ConfigError("must be > 0 (kg)", key="plant.m", value=-1.0)
    assert str(err) == "plant.m = -1.0: must be > 0 (kg)"
    located = err.in_file("exp.toml")
    assert str(located) == "exp.toml: plant.m = -1.0: must be > 0 (kg)"
    assert (located.key, located.value, located.reason, located.file) == ("plant.m", -1.0, "must be > 0 (kg)",
                                                                         "exp.toml")
    assert located.in_file("other.toml") is located
    again = pickle.loads(pickle.dumps(located))
    assert str(again) == str(located) and again.value == -1.0
    assert str(ConfigError("no such file", file="x.toml")) == "x.toml: no such file"
    assert ConfigError("required", key="input.seed").value is NO_VALUE
    long = ConfigError("too long", key="name", value="n" * 300)
    assert len(str(long)) < 100  # the value is shown cut short


def test_python_and_toml_get_the_same_check(tmp_path):
    """A dataclass built in Python and the same key read from a file fail with the same key and reason."""
    path = tmp_path / "e.toml"
    path.write_text(textwrap.dedent("""
        seed = 1
        [plant]
        m = -1
        [input]
        kind = "square"
        duty = 1.5
        [delay]
        kind = "constant"
    """))
    with pytest.raises(ConfigError) as from_file:
        load_experiment(path)
    with pytest.raises(ConfigError) as from_python:
        ImpedanceParams(m=-1)
    assert from_file.value.key == from_python.value.key == "plant.m"
    assert from_file.value.reason == from_python.value.reason == "must be in [1e-06, 1e+06] (kg)"
    with pytest.raises(ConfigError) as duty:
        load_experiment(path, ["plant.m=1"])
    with pytest.raises(ConfigError) as duty_python:
        inputs.Square(duty=1.5)
    assert duty.value.key == duty_python.value.key == "input.duty"
    assert duty.value.reason == duty_python.value.reason == "must be in [1e-15, 1)"


CHIRP = """
name = "chirp"
[device]
control_dt = 0.002
[run]
duration = 0.0509
[input]
kind = "chirp"
f0 = 1.0
f1 = 30.0
[delay]
kind = "constant"
value = 0.01
"""


def test_the_resolved_configuration_holds_every_default(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(CHIRP)
    exp = load_experiment(path)
    cfg = exp.config
    assert cfg["seed"] is None  # no top-level seed: said so, not left out
    assert cfg["input"]["t1"] == 25 * 0.002  # the last control instant, round(0.0509 / 0.002) = 25 steps
    assert cfg["device"]["buffer_capacity"] == 0.01  # the profile's maximum
    for name in ("plant", "environment", "run", "output"):
        applies = {k.name for k in schema.EXPERIMENT.section(name).keys} - ({"k", "normal"} if name == "environment"
                                                                             else set())
        # environment.k: a virtual wall's only (the spring's is the plant's); environment.normal: a three-axis plane's
        assert set(cfg[name]) == applies, name
    assert set(cfg["input"]) == {"kind"} | {k.name for k in schema.INPUT.of("chirp").keys}
    assert set(cfg["device"]) == {k.name for k in schema.DEVICE.keys}
    assert from_config(cfg) == exp
    t = np.arange(26) * 0.002
    unresolved = inputs.Chirp(f0=1.0, f1=30.0)
    assert np.array_equal(exp.input.sample(t, 0.002), unresolved.sample(t, 0.002))  # same numbers


def test_a_prbs_resolves_its_bit_length_and_order_to_the_same_sequence(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(CHIRP.replace('kind = "chirp"\nf0 = 1.0\nf1 = 30.0', 'kind = "prbs"\nseed = 5'))
    exp = load_experiment(path)
    # 26 bits of one control step: the shortest register covering them has ceil(log2(27)) = 5 stages
    assert exp.config["input"]["hold"] == 0.002 and exp.config["input"]["order"] == 5
    t = np.arange(26) * 0.002
    assert np.array_equal(exp.input.sample(t, 0.002), inputs.PRBS(seed=5).sample(t, 0.002))


def test_a_sweep_resolves_each_point_for_itself(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(CHIRP + '[sweep]\n"run.duration" = [0.02, 0.04]\n')
    runs = load_experiment(path).runs()
    assert [r.config["input"]["t1"] for r in runs] == [10 * 0.002, 20 * 0.002]


@pytest.mark.parametrize("name", SHIPPED)
def test_loading_a_shipped_experiment_writes_nothing(tmp_path, monkeypatch, name):
    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setenv("TESTBED_CACHE", str(cache))
    monkeypatch.chdir(tmp_path)
    exp = load_experiment(shipped_experiment(name))
    assert exp.runs()
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["cache"]


def test_golden_recordings_configurations_still_load():
    from testbed.recording import record

    for path in sorted((ROOT / "tests" / "data").glob("*.rrd")):
        recorded = record.load_metadata(path)["config"]
        exp = from_config(recorded, str(path))
        for table, values in recorded.items():  # every recorded key rebuilds to the same value
            if isinstance(values, dict) and table != "surrogate":
                assert {k: exp.config[table][k] for k in values} == values, (path.name, table)


def test_the_shared_checks_for_arguments_given_in_python():
    assert schema.number("tol", 3) == 3.0 and isinstance(schema.number("tol", 3), float)
    assert schema.integer("count", 5, lo=1) == 5
    for call, reason in ((lambda: schema.number("tol", -1.0, lo=0.0), "must be >= 0"),
                         (lambda: schema.number("tol", float("nan")), "must be finite"),
                         (lambda: schema.number("tol", True), "expected a number"),
                         (lambda: schema.integer("count", 5000, lo=1, hi=1000), "must be an integer in [1, 1000]"),
                         (lambda: schema.integer("count", 2.0), "expected an integer"),
                         (lambda: schema.seed_value("seed", -1), "must be an integer >= 0"),
                         (lambda: schema.finite_array("U", [[1.0, np.inf]], ndim=2),
                          "1 non-finite entries (first at index (0, 1))"),
                         (lambda: schema.finite_array("U", [1.0, 2.0], ndim=2), "expected a non-empty 2-D array")):
        with pytest.raises(ConfigError) as info:
            call()
        assert reason in info.value.reason, info.value.reason
    assert schema.finite_array("U", [[1, 2]], ndim=2).dtype == float


def _reference(cwd: Path, *args: str):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "testbed.config.reference", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_the_reference_generator_answers_help_with_its_usage_and_writes_nothing(tmp_path):
    for flag in ("--help", "-h"):
        out = _reference(tmp_path, flag)
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith("usage: python -m testbed.config.reference [PATH]")
        assert out.stderr == ""
    assert list(tmp_path.iterdir()) == []  # no file named --help (the generator once wrote 52 KB there)


def test_the_reference_generator_refuses_an_option_like_path_in_one_line(tmp_path):
    for args in (("--out",), ("-o",), ("--out=x.md",), ("a.md", "b.md")):
        out = _reference(tmp_path, *args)
        assert out.returncode == 2, (args, out)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("python -m testbed.config.reference: error:"), out.stderr
        assert "Traceback" not in out.stderr and out.stdout == ""
    assert list(tmp_path.iterdir()) == []
    written = _reference(tmp_path, "./-odd.md")  # a name starting with '-' is still writable, spelled as a path
    assert written.returncode == 0 and (tmp_path / "-odd.md").read_text() == reference.markdown()


def test_no_file_at_the_repository_root_is_named_like_an_option():
    assert [p.name for p in ROOT.iterdir() if p.name.startswith("-")] == []


# ------------------------------------------------------------------------------- the JSON Schema of the files


def _json_schemas():
    from testbed.config import jsonschema as js

    return {kind: js.document(kind) for kind in ("experiment", "transform")}


def _validator(kind: str):
    import jsonschema

    return jsonschema.Draft202012Validator(_json_schemas()[kind])


def _key_schemas(kind: str):
    """(dotted key, Key, its JSON subschema) of every key of every table (and of every kind of a kinded table)."""
    doc = _json_schemas()[kind]
    spec = schema.EXPERIMENT if kind == "experiment" else schema.TRANSFORM
    for key in spec.top.keys:
        yield key.name, key, doc["properties"][key.name]
    for table in spec.tables:
        head, _, sub = table.name.partition(".")
        node = doc["properties"][head]
        if sub:  # [transform.excitation]: inside each kind of [transform]
            for parent in node.get("oneOf") or [node]:
                for body, branch in zip(table.kinds, parent["properties"][sub]["oneOf"], strict=True):
                    for key in body.keys:
                        yield f"{table.name}.{key.name}", key, branch["properties"][key.name]
            continue
        tables = ([(table, node)] if isinstance(table, schema.Table)
                  else list(zip(table.kinds, node["oneOf"], strict=True)))
        for body, branch in tables:
            for key in body.keys:
                yield f"{table.name}.{key.name}", key, branch["properties"][key.name]


#: the JSON types of the schema's key types (by the words of the reference: a number, an integer, ...)
JSON_TYPES = {"float": "number", "int": "integer", "seed": "integer", "bool": "boolean", "str": "string",
              "name": "string", "floats": "array", "points": "array"}


@pytest.mark.parametrize("kind", ["experiment", "transform"])
def test_the_json_schema_is_a_valid_draft_2020_12_document(kind):
    import jsonschema

    doc = _json_schemas()[kind]
    assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(doc)


@pytest.mark.parametrize("kind", ["experiment", "transform"])
def test_every_key_has_its_type_unit_range_enum_and_default_in_the_json_schema(kind):
    seen = 0
    for dotted, key, node in _key_schemas(kind):
        seen += 1
        number = node
        if key.type in ("float", "int") and key.choices:
            number, words = node["oneOf"]
            assert words == {"type": "string", "enum": list(key.choices)}, dotted
        if key.type == "path|table":
            assert [b["type"] for b in node["oneOf"]] == ["string", "object"], dotted
        else:
            assert number["type"] == JSON_TYPES[key.type], dotted
        if key.type in ("floats", "points"):
            number = number["items"] if key.type == "floats" else number["items"]["prefixItems"][1]
            assert node["minItems"] == 1 and node["maxItems"] == schema.MAX_LIST_ITEMS, dotted
        if key.type in ("float", "int", "floats", "points"):
            bounds = {k: v for k, v in number.items() if "imum" in k}
            expected = {}
            if key.lo is not None:
                expected["exclusiveMinimum" if key.lo_open else "minimum"] = key.lo
            if key.hi is not None:
                expected["exclusiveMaximum" if key.hi_open else "maximum"] = key.hi
            assert bounds == expected, dotted
        if key.type == "str" and key.choices and key.or_pattern:  # a choice or a string of the pattern
            assert node["anyOf"] == [{"enum": list(key.choices)}, {"pattern": key.or_pattern}], dotted
        elif key.type == "str" and key.choices:
            assert node["enum"] == list(key.choices), dotted
        if key.unit:
            assert f"(unit: {key.unit})" in node["description"] and node["x-unit"] == key.unit, dotted
        assert node["description"].startswith(key.doc.rstrip(".")), dotted
        if key.default is schema.REQUIRED or key.default is None:
            assert "default" not in node, dotted
        else:
            default = list(key.default) if isinstance(key.default, tuple) else key.default
            assert node["default"] == default and type(node["default"]) is type(default), dotted
    assert seen >= (150 if kind == "experiment" else 60)


def test_the_json_schema_holds_hand_picked_keys_as_the_reference_states_them():
    """A few keys as docs/experiments.md states them (independent of the walk above)."""
    exp = _json_schemas()["experiment"]["properties"]
    m = exp["plant"]["properties"]["m"]
    # "in [1e-06, 1e+06]": the kilogram's scale (schema.SCALES) narrows "> 0"
    assert (m["type"], m["minimum"], m["maximum"], m["default"], m["x-unit"]) == ("number", 1e-6, 1e6, 1.0, "kg")
    band = exp["run"]["properties"]["settling_band"]
    assert (band["minimum"], band["exclusiveMaximum"], band["default"]) == (1e-15, 1.0, 0.02)
    substeps = exp["device"]["properties"]["substeps"]
    assert substeps["default"] == "auto"
    assert substeps["oneOf"] == [{"type": "integer", "minimum": 1, "maximum": 10_000},
                                 {"type": "string", "enum": ["auto"]}]
    assert exp["seed"]["minimum"] == 0 and exp["seed"]["maximum"] == 2**63 - 1 and "default" not in exp["seed"]
    assert exp["delay"]["required"] == ["kind"]  # no default kind
    assert {b["properties"]["kind"]["const"] for b in exp["delay"]["oneOf"]} == set(schema.DELAY.names())
    transform = _json_schemas()["transform"]["properties"]["transform"]
    assert transform["properties"]["kind"]["default"] == "grid" and "required" not in transform
    grid = next(b for b in transform["oneOf"] if b["properties"]["kind"]["const"] == "grid")
    assert grid["properties"]["hull"]["enum"] == ["snnn", "cno", "mvs"]
    assert grid["properties"]["points"]["default"] == 137


def _kind_of_file(raw: dict) -> str | None:
    if isinstance(raw.get("transform"), dict):
        return "transform"
    return None if "design" in raw else "experiment"  # a controller design file has neither schema


def test_every_shipped_file_validates_against_its_json_schema():
    import tomllib

    checked = {"experiment": 0, "transform": 0}
    for path in sorted((ROOT / "experiments").glob("*.toml")):
        raw = tomllib.loads(path.read_text())
        kind = _kind_of_file(raw)
        if kind is None:
            continue
        errors = [f"{e.json_path}: {e.message[:200]}" for e in _validator(kind).iter_errors(raw)]
        assert not errors, (path.name, errors)
        checked[kind] += 1
    assert checked["experiment"] >= 20 and checked["transform"] >= 5, checked


BAD_EXPERIMENTS = {  # each refused by the loader, and so by the JSON Schema (the loader is the reference)
    "a mass of zero": {"plant": {"m": 0.0}},
    "an unknown key": {"plant": {"mass": 1.0}},
    "an unknown table": {"plants": {"m": 1.0}},
    "a string for a number": {"run": {"duration": "1"}},
    "an integer for a bool": {"output": {"record": 1}},
    "an unknown interpolation": {"device": {"interp": "quadratic"}},
    "substeps as a word but auto": {"device": {"substeps": "many"}},
    "substeps below one": {"device": {"substeps": 0}},
    "a settling band of one": {"run": {"settling_band": 1.0}},
    "a negative seed": {"seed": -1},
    "a hidden name": {"name": ".hidden"},
    "a name with a slash": {"name": "a/b"},
    "an unknown delay kind": {"delay": {"kind": "gamma", "value": 0.01}},
    "a delay without a kind": {"delay": {"value": 0.01}},
    "a key of another delay kind": {"delay": {"kind": "constant", "value": 0.01, "amplitude": 0.01}},
    "a swept key without a dot": {"sweep": {"duration": [1.0, 2.0]}},
    "an empty sweep list": {"sweep": {"delay.value": []}},
}

GOOD_BASE = {"name": "base", "run": {"duration": 0.1}, "input": {"kind": "step", "amplitude": 1.0, "time": 0.01},
             "delay": {"kind": "constant", "value": 0.01}}


@pytest.mark.parametrize("case", sorted(BAD_EXPERIMENTS))
def test_the_json_schema_refuses_what_the_loader_refuses(case, tmp_path):
    import tomllib

    def toml(table: dict, prefix: str = "") -> str:
        import json

        lines, tables = [], []
        for key, value in table.items():
            if isinstance(value, dict):
                tables.append((key, value))
            else:
                lines.append(f"{json.dumps(key)} = {json.dumps(value)}")
        for key, value in tables:
            lines += [f"[{prefix}{key}]", toml(value, f"{prefix}{key}.")]
        return "\n".join(lines)

    base = tmp_path / "base.toml"
    base.write_text(toml(GOOD_BASE) + "\n")
    assert not list(_validator("experiment").iter_errors(tomllib.loads(base.read_text())))
    load_experiment(base)  # the base is good for both
    raw = {**GOOD_BASE, **{k: ({**GOOD_BASE.get(k, {}), **v} if isinstance(v, dict) and k != "delay" else v)
                           for k, v in BAD_EXPERIMENTS[case].items()}}
    bad = tmp_path / "bad.toml"
    bad.write_text(toml(raw) + "\n")
    with pytest.raises(ConfigError):
        load_experiment(bad)
    assert list(_validator("experiment").iter_errors(tomllib.loads(bad.read_text()))), case


def test_testbed_schema_prints_the_json_schema_of_either_kind(capsys):
    import json

    from testbed.cli import main

    for argv, kind in ((["schema", "--json"], "experiment"), (["schema", "--json", "--kind", "transform"],
                                                               "transform")):
        assert main(argv) == 0
        assert json.loads(capsys.readouterr().out) == _json_schemas()[kind]
    assert main(["schema", "--kind", "transform"]) == 0
    assert capsys.readouterr().out.startswith("# Experiment and transform files")
    with pytest.raises(SystemExit) as exit_:
        main(["schema", "--json", "--kind", "design"])
    assert exit_.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_the_reference_says_how_to_point_an_editor_at_the_json_schema():
    text = reference.markdown()
    assert "testbed schema --json > experiment.schema.json" in text
    assert "#:schema ./experiment.schema.json" in text and "[[rule]]" in text and "[rule.schema]" in text


def test_the_device_model_is_a_shipped_name_or_a_device_file_for_the_editor_and_the_loader():
    """An editor's validator (jsonschema, draft 2020-12) and the loader agree on `[device] model`: the shipped names
    and any path ending in .xml pass, a typo of a name fails both, with the loader's one line naming the key."""
    import jsonschema

    from testbed.config import jsonschema as ours

    key = next(k for k in schema.DEVICE.keys if k.name == "model")
    node = ours.key_schema(key)
    for good in ("slider", "phantom_premium_1_5", "my/arm.XML", "arm3.xml"):
        jsonschema.validate(good, node)
        assert key.check(good, "device.model") == good
    for bad in ("phantom", "arm3.xml.bak", ""):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, node)
        with pytest.raises(schema.ConfigError, match="must be one of slider, cartesian3, phantom_premium_1_5 or the "
                           "path of an MJCF device file"):
            key.check(bad, "device.model")
