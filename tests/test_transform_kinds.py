"""One settings type for every kind of transformation: ``[transform] kind`` picks the kind
through one registry (``testbed.tp.kinds``), the default kind keeps every existing file resolving as it did, the
planning step reads a transform file once, and a new kind is one schema table, one registry entry and its module:
the planning step, the cache, the runner and ``testbed transform`` take it without a branch."""

import dataclasses
import textwrap

import numpy as np
import pytest

from testbed import load_experiment, plan, run
from testbed.cli import main
from testbed.config import load, schema
from testbed.errors import ConfigError
from testbed.tp import kinds, structured, tpmodel, transform
from testbed.tp.settings import TransformKind


def test_the_registry_and_the_schema_name_the_same_kinds_with_the_same_keys():
    assert list(kinds.KINDS) == list(schema.TRANSFORM_KINDS.names()) == ["grid", "structured", "network", "bilateral",
                                                                            "phantom_pose"]
    assert schema.TRANSFORM_KINDS.default == "grid"
    for table in schema.TRANSFORM_KIND_TABLES:
        fields = {f.name: f.default for f in dataclasses.fields(kinds.KINDS[table.kind].settings)}
        assert fields == {k.name: k.default for k in table.keys}, table.kind
    assert kinds.KINDS["structured"] is structured.KIND and structured.StructuredSettings in \
        {k.settings for k in kinds.KINDS.values()}


def test_the_default_kind_is_the_papers_and_naming_it_changes_nothing(tmp_path):
    plain, named = tmp_path / "plain.toml", tmp_path / "named.toml"
    plain.write_text("[transform]\npoints = 5\nvalidation = false\n")
    named.write_text('[transform]\nkind = "grid"\npoints = 5\nvalidation = false\n')
    a, b = transform.load_config(plain), transform.load_config(named)
    assert a.kind == b.kind == "grid" and isinstance(a.settings, transform.TransformSettings)
    assert "kind" not in a.config["transform"] and a.config["transform"] == b.config["transform"]
    assert a.settings_hash == b.settings_hash  # the same model, the same cache entry (names are not hashed)
    assert a.transformation.files == transform.MODEL_FILES


def test_a_structured_file_resolves_with_its_kind_and_its_files(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[transform]\nkind = "structured"\npoints = 11\nrate_points = 0\n')
    config = transform.load_config(path)
    assert config.kind == "structured" and config.config["transform"]["kind"] == "structured"
    assert config.domain == (0.002, 0.07) and config.transformation.files == ("tpmodel.npz", "tpmodel.json")
    assert config.config["transform"]["excitation"]["hold"] == schema.STRUCTURED_EXCITATION_DEFAULT["hold"]


@pytest.mark.parametrize("table, key, reason", [
    ('kind = "neural"', "transform.kind", "unknown transform, must be one of grid, structured"),
    ("kind = 3", "transform.kind", "unknown transform"),
    ('kind = "structured"\nkeep = 3', "transform.keep", "unknown key"),  # a key of another kind
    ('kind = "grid"\nrate_points = 3', "transform.rate_points", "unknown key"),
    ('kind = "structured"\nnodes = [0.0, 0.6, 0.4, 1.0]', "transform.nodes", "must increase strictly from 0 to 1"),
    ('kind = "structured"\nrate_points = 1', "transform.rate_points", "0 (tau only) or >= 2"),
    ('kind = "structured"\nident_duration = 1e-5', "transform.ident_duration", "shorter than one control step"),
])
def test_a_kind_and_its_keys_are_checked_in_one_line_naming_the_file(tmp_path, table, key, reason):
    path = tmp_path / "t.toml"
    path.write_text(f"[transform]\n{table}\n")
    with pytest.raises(ConfigError) as info:
        transform.load_config(path)
    assert info.value.key == key and reason in info.value.reason and info.value.file == str(path), info.value
    assert "\n" not in str(info.value)


def test_planning_reads_the_transform_file_once(tmp_path, monkeypatch):
    (tmp_path / "t.toml").write_text('[transform]\nkind = "structured"\npoints = 11\nrate_points = 0\n')
    exp_path = tmp_path / "e.toml"
    exp_path.write_text(textwrap.dedent("""\
        name = "once"
        run = {duration = 0.05}
        input = {kind = "step", amplitude = 1.0}
        delay = {kind = "constant", value = 0.01}
        surrogate = {transform = "t.toml"}
        """))
    exp = load_experiment(exp_path)
    reads = []
    real = load.read_toml
    monkeypatch.setattr(load, "read_toml", lambda path: reads.append(str(path)) or real(path))
    (r,) = plan(exp).runs
    assert reads == [str(tmp_path / "t.toml")] and r.model.transform.kind == "structured"


# ------------------------------------------------------------------------------------------ a kind added


@dataclasses.dataclass(frozen=True)
class _ToySettings:
    hi: float = 0.05


def _toy_build(config, progress=None):
    """The undelayed plant as a one-vertex TP model (state [v, x], output x), by hand: m v' = u - b v - k x."""
    p = config.plant
    vertex = np.array([[[-p.b / p.m, -p.k / p.m, 1.0 / p.m], [1.0, 0.0, 0.0]]])
    return tpmodel.TPModel(grid=np.array([0.0, config.settings.hi]), weights_table=np.ones((2, 1)), vertices=vertex,
                           C=np.array([[0.0, 1.0]]), D=np.zeros((1, 1)), hull="none", singular_values=np.ones(1),
                           rank=1, kept=1, metadata={"settings_hash": config.settings_hash})


def _toy_write(model, folder, pngs=None):
    return list(tpmodel.save(model, folder / "tpmodel"))


@pytest.fixture
def toy_kind(monkeypatch, tmp_path):
    """A kind added as the docs say: a table in the schema, an entry in the registry, its functions (here)."""
    table = schema.Table("transform", "A toy kind.", (schema.Key("hi", "float", "end of the domain", 0.05, "s",
                                                                lo=0.0, lo_open=True),), kind="toy")
    monkeypatch.setattr(schema, "TRANSFORM_KINDS", dataclasses.replace(
        schema.TRANSFORM_KINDS, kinds=(*schema.TRANSFORM_KINDS.kinds, table)))
    built = []
    kind = TransformKind("toy", _ToySettings, schema.EXCITATION_DEFAULT, ("tpmodel.npz", "tpmodel.json"),
                         build=lambda config, progress=None: built.append(config) or _toy_build(config),
                         write=_toy_write, domain=lambda settings: (0.0, settings.hi),
                         outline=lambda config: "a toy", describe=lambda model: "toy built")
    monkeypatch.setitem(kinds.KINDS, "toy", kind)
    monkeypatch.setenv("TESTBED_CACHE", str(tmp_path / "cache"))
    (tmp_path / "toy.toml").write_text('[transform]\nkind = "toy"\nhi = 0.04\n')
    return tmp_path / "toy.toml", built


def test_a_new_kind_needs_no_branch_in_the_cli_the_planning_step_the_cache_or_the_runner(toy_kind, tmp_path,
                                                                                         capsys):
    path, built = toy_kind
    assert main(["transform", str(path), "--out", str(tmp_path / "out")]) == 0
    streams = capsys.readouterr()
    assert "toy built" in streams.err and streams.out.split() == [str(tmp_path / "out" / f) for f in
                                                                 ("tpmodel.npz", "tpmodel.json")]
    exp_path = tmp_path / "e.toml"
    exp_path.write_text('name = "toyrun"\nrun = {duration = 0.05}\ninput = {kind = "step", amplitude = 1.0}\n'
                        'delay = {kind = "constant", value = 0.0}\nsurrogate = {transform = "toy.toml"}\n')
    planned = plan(load_experiment(exp_path))
    (r,) = planned.runs
    assert r.model.domain == (0.0, 0.04) and not r.model.cached
    assert r.config["surrogate"]["transform"]["transform"]["kind"] == "toy"  # inline: verify rebuilds it
    (result,) = run(planned)
    again = plan(load_experiment(exp_path))
    assert len(built) == 2 and again.runs[0].model.cached  # built once by the CLI, once into the cache; reused
    # the one-vertex model is the undelayed plant, so at zero delay it follows the device to the physics error
    assert result.summary["surrogate"]["max_abs_error"] < 1e-3 * np.max(np.abs(result.trace["x_device"]))
