"""Values at the limits of floating point in every number key of the schema, read from the schema itself: each
extreme (huge, tiny, subnormal, infinite, not a number, negative zero) through ``testbed run`` ends in one line
naming the key, exit code 2 and nothing written, or in a run whose summary holds finite numbers. Beside them:
the extremes in tables (a delay table's points), in sweeps and through ``--set``; the RK4 stability bound against
its closed form; and a run that MuJoCo resets is marked ``diverged``, without ``MUJOCO_LOG.TXT``."""

import copy
import json
import math
import os
import textwrap

import numpy as np
import pytest

from testbed import cli
from testbed.cli import main
from testbed.config import schema
from testbed.execution.experiment import RK4_REAL_LIMIT, rk4_amplification

#: the extremes, as TOML values (TOML writes inf and nan; a float it parses is a double)
#: (-inf takes the path of inf, 1e-300 that of -1e-300 and 5e-324)
#: an integer beyond the doubles (TOML's reader takes integers of any length): a number key's value too
BEYOND_DOUBLES = "1" + "0" * 400
EXTREMES = ("1e308", "-1e308", "-1e-300", "5e-324", "inf", "nan", "-0.0", BEYOND_DOUBLES)
INT_EXTREMES = ("9223372036854775807", "-9223372036854775808", BEYOND_DOUBLES)

_PARSER = cli.build_parser()


@pytest.fixture(autouse=True)
def _one_parser(monkeypatch):
    """The command line's parser built once (building it is most of a refused run's time, and it is the same)."""
    monkeypatch.setattr(cli, "build_parser", lambda: _PARSER)


#: the parts of the experiments the keys are tried in, as TOML literals (a table: key -> literal)
_TOP = {"name": '"lim"', "seed": "1", "run": {"duration": "0.005"}, "output": {"record": "false"},
        "input": {"kind": '"step"'}, "delay": {"kind": '"constant"', "value": "0.01"}}
_DELAYS = {
    "constant": {"value": "0.01"},
    "sine": {"offset": "0.02", "amplitude": "0.01", "omega": "10.0"},
    "uniform": {"lo": "0.01", "hi": "0.02"},
    "table": {"points": "[[0.0, 0.01], [1.0, 0.02]]"},
    "trapezoid": {"base": "0.01", "height": "0.01"},
    "network": {"netem": '"delay 5ms"'},
    "trace": {"file": '"traces/loopback_probe.csv"'},
}
_INPUTS = {"step": {}, "square": {}, "prbs": {}, "multisine": {"frequencies": "[1.0, 2.0]"}, "chirp": {},
           "table": {"points": "[[0.0, 0.0], [1.0, 1.0]]"}}
#: the tables a table's keys need beside it (a MuJoCo remote side for the forward channel and the hand)
_BESIDE = {"delay_forward": {"remote": {"kind": '"mujoco"'}}, "operator": {"remote": {"kind": '"mujoco"'}},
           "remote": {}, "controller": {}, "environment": {}}
_OWN = {"remote": {"kind": '"mujoco"'}, "operator": {"kind": '"impedance"'},
        "controller": {"kind": '"damping"', "damping": "1.0"}, "environment": {"kind": '"wall"'},
        "workspace": {"q2": "[0.0]", "q3": "[0.0]", "delays": "[0.01]", "factors": "[0.5]"}}


def _base(table: str, kind: str | None) -> dict:
    """A valid experiment holding ``table`` (of ``kind``), as tables of TOML literals."""
    base = {k: dict(v) if isinstance(v, dict) else v for k, v in _TOP.items()}
    base.update({k: dict(v) for k, v in _BESIDE.get(table, {}).items()})
    if table in ("delay", "delay_forward"):
        base[table] = {"kind": f'"{kind}"', **_DELAYS[kind]}
    elif table == "input":
        base[table] = {"kind": f'"{kind}"', **_INPUTS[kind]}
    else:
        base[table] = {**base.get(table, {}), **_OWN.get(table, {})}
    return base


def _toml(tables: dict) -> str:
    top = [f"{k} = {v}" for k, v in tables.items() if not isinstance(v, dict)]
    return "\n".join([*top, *(f"[{name}]\n" + "\n".join(f"{k} = {v}" for k, v in body.items())
                               for name, body in tables.items() if isinstance(body, dict))]) + "\n"


def _number_keys(file_schema):
    """(table, kind, key) of every number key of a file's tables (``schema.EXPERIMENT``, ``schema.TRANSFORM``),
    read from the schema."""
    for table in file_schema.tables:
        bodies = table.kinds if isinstance(table, schema.Kinded) else (table,)
        for body in bodies:
            for key in body.keys:
                if key.type in ("float", "int", "seed", "floats", "points"):
                    yield table.name, body.kind, key


KEYS = list(_number_keys(schema.EXPERIMENT))


def _value(key: schema.Key, extreme: str) -> str:
    """The extreme as the key's TOML value: itself, a one-item list, or a point's value and time."""
    if key.type == "floats":
        return f"[{extreme}]"
    if key.type == "points":
        return f"[[0.0, {extreme}], [{extreme}, 0.0]]" if extreme != "-0.0" else "[[-0.0, -0.0], [1.0, 0.0]]"
    return extreme


def _finite_numbers(node) -> list:
    """Every number of a JSON tree that is not finite (a summary's non-finite floats are written as null, so a
    null where the number belongs is caught by the caller's checks on the main figures)."""
    if isinstance(node, dict):
        return [bad for value in node.values() for bad in _finite_numbers(value)]
    if isinstance(node, list):
        return [bad for value in node for bad in _finite_numbers(value)]
    if isinstance(node, float) and not math.isfinite(node):
        return [node]
    return []


def _run(tmp_path, text: str, capsys, *args: str) -> tuple[int, str, list[str]]:
    path = tmp_path / "lim.toml"
    path.write_text(text)
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), *args])
    err = capsys.readouterr().err
    written = sorted(str(p.relative_to(tmp_path)) for p in out.rglob("*")) if out.exists() else []
    return code, err, written


def _check_outcome(code: int, err: str, written: list[str], out, named: str) -> None:
    """Refused: exit code 2, one line naming the key, nothing written. Run: exit code 0 and finite figures."""
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and named in lines[0] and "Traceback" not in err, err
        assert written == [], written
        return
    assert code == 0, err
    (summary_file,) = [p for p in out.glob("*.json") if p.name == "lim.json"]
    summary = json.loads(summary_file.read_text())["summary"]
    assert summary["status"] == "completed", summary
    assert not _finite_numbers(summary)
    assert summary["peak_abs_x"] is not None and math.isfinite(summary["peak_abs_x"])
    assert summary["simulated_time"] is not None


@pytest.mark.parametrize("table, kind, key", KEYS, ids=[f"{t}.{k or ''}.{key.name}" for t, k, key in KEYS])
def test_every_number_key_refuses_or_runs_the_extremes_of_floating_point(tmp_path, capsys, table, kind, key):
    extremes = INT_EXTREMES + ("-0.0",) if key.type in ("int", "seed") else EXTREMES
    for extreme in extremes:
        tables = _base(table, kind)
        tables[table][key.name] = _value(key, extreme)
        code, err, written = _run(tmp_path, _toml(tables), capsys)
        _check_outcome(code, err, written, tmp_path / "out", f"{table}.{key.name}")
        if code == 0:  # a run: its folder goes before the next extreme
            for p in sorted((tmp_path / "out").rglob("*"), reverse=True):
                p.unlink() if p.is_file() else p.rmdir()
            (tmp_path / "out").rmdir()
        if extreme in ("inf", "nan", "1e308", "5e-324", BEYOND_DOUBLES):
            assert code == 2, (extreme, err)  # never a physical value of any key


def test_the_extremes_are_refused_through_set_in_sweeps_and_in_tables(tmp_path, capsys):
    base = _toml(_TOP)
    for args, named in [
        (["--set", "delay.value=1e308"], "delay.value"),
        (["--set", "plant.m=1e-300"], "plant.m"),
        (["--set", "plant.b=1e308"], "plant.b"),
        (["--set", "sweep.delay.value=[0.01, 1e308]"], "sweep.delay.value"),
        (["--set", "sweep.plant.m=[1.0, 5e-324]"], "sweep.plant.m"),
        (["--set", "delay.kind='table'", "--set", "delay.points=[[0.0, 0.01], [1.0, 1e308]]"], "delay.points"),
        (["--set", "delay.kind='table'", "--set", "delay.points=[[0.0, 0.01], [1e308, 0.02]]"], "delay.points"),
        (["--set", "input.kind='table'", "--set", "input.points=[[0.0, 0.0], [1.0, 1e308]]"], "input.points"),
    ]:
        code, err, written = _run(tmp_path, base if "points" not in args[-1] else base.replace("value = 0.01\n", ""),
                                  capsys, *args)
        assert code == 2, (args, err)
        assert named in err and len(err.strip().splitlines()) == 1 and written == [], (args, err)


def test_negative_zero_is_read_as_zero(tmp_path, capsys):
    code, err, _ = _run(tmp_path, _toml({**_TOP, "delay": {"kind": '"constant"', "value": "-0.0"}}), capsys)
    assert code == 0, err
    config = json.loads((tmp_path / "out" / "lim.json").read_text())["config"]
    assert config["delay"]["value"] == 0.0 and math.copysign(1.0, config["delay"]["value"]) == 1.0


def test_rk4_amplification_agrees_with_its_closed_form_and_the_real_limit():
    # s^2 + 3000 s + 2e6 = (s + 1000)(s + 2000): at h = 1 ms z = -1 and -2, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24
    # by hand: R(-1) = 3/8, R(-2) = 1/3
    assert rk4_amplification(1.0, 3000.0, 2e6, 1e-3) == pytest.approx(3 / 8)
    # RK4's stability interval on the negative real axis ends at z = -2.7853, where R(z) = 1 again: the real root
    # of R(z) - 1 = z (1 + z/2 + z^2/6 + z^3/24)
    roots = np.roots([1 / 24, 1 / 6, 1 / 2, 1])
    edge = float(roots[np.abs(roots.imag) < 1e-9].real.max())
    assert edge == pytest.approx(-2.7853, abs=1e-4) and RK4_REAL_LIMIT == pytest.approx(-edge, abs=1e-3)
    assert rk4_amplification(1.0, 2780.0, 0.0, 1e-3) <= 1 < rk4_amplification(1.0, 2790.0, 0.0, 1e-3)
    # an undamped spring, z = +-i w h: |R| = 1 at w h = 2 sqrt(2), inside below it
    assert rk4_amplification(1.0, 0.0, 2.8**2, 1.0) < 1 < rk4_amplification(1.0, 0.0, 2.9**2, 1.0)


def test_a_damping_past_the_integrators_bound_is_refused_at_load(tmp_path, capsys):
    # b h / m = 3 > 2.785 at h = 1 ms (a 10 ms delay takes one substep): the run would diverge
    code, err, written = _run(tmp_path, _toml({**_TOP, "plant": {"b": "3000.0", "k": "0.0"}}), capsys)
    assert code == 2 and "plant.b = 3000.0" in err and "2.785" in err and written == [], err
    # the same damping, with 2 substeps (h = 0.5 ms, b h / m = 1.5): it runs
    code, err, _ = _run(tmp_path, _toml({**_TOP, "plant": {"b": "3000.0", "k": "0.0"},
                                             "device": {"substeps": "2"}}), capsys)
    assert code == 0, err


def test_a_run_mujoco_resets_is_marked_diverged_and_writes_no_log(tmp_path, capsys, monkeypatch):
    # 1e9 N on 1 mg of handle: x'' = 1e15 m/s^2, past MuJoCo's 1e10, which resets the simulation
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    text = _toml({**_TOP, "input": {"kind": '"step"', "amplitude": "1e9"}, "plant": {"m": "1e-6", "b": "0.0"}})
    code, err, _ = _run(tmp_path, text, capsys)
    assert code == 1 and "1 of 1 run(s) diverged" in err, err  # kept, but never a success
    summary = json.loads((tmp_path / "out" / "lim.json").read_text())["summary"]
    assert summary["status"] == "diverged"
    assert "mjWARN_BADQACC" in summary["stop_reason"] and "reset" in summary["stop_reason"]
    assert any("QACC" in message for message in summary["mujoco_warnings"])
    assert "lim: unstable (diverged)" in err and err.count("mjWARN_BADQACC") == 1, err  # the verdict, its reason once
    assert summary["step"]["overshoot_percent"] is None  # no step metrics of a run MuJoCo reset
    assert not os.path.exists(cwd / "MUJOCO_LOG.TXT") and os.listdir(cwd) == []


def test_mujoco_warnings_are_recorded_without_a_log_file(tmp_path, monkeypatch):
    import mujoco

    from testbed.physics import mujoco_warnings

    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_string(textwrap.dedent("""\
        <mujoco><option integrator="RK4" gravity="0 0 0"/><worldbody><body><joint name="j" type="slide"/>
        <geom size=".1" mass="1"/></body></worldbody><actuator><motor joint="j"/></actuator></mujoco>"""))
    data = mujoco.MjData(model)
    data.ctrl[0] = 1e300  # a control MuJoCo refuses: it warns and zeroes the controls
    with mujoco_warnings.recording() as messages:
        mujoco.mj_step(model, data)
    assert messages and "CTRL" in messages[0]
    assert mujoco_warnings.divergence(data).startswith(mujoco_warnings.PREFIX + "mjWARN_BADCTRL")
    assert data.qvel[0] == 0.0  # the force was zeroed, as the warning says
    assert mujoco_warnings.divergence(mujoco.MjData(model)) is None
    assert os.listdir(tmp_path) == []


#: a shipped transform file of each kind (the base the transform file's keys are tried in)
_TRANSFORMS = {"grid": "paper_transform.toml", "structured": "rate_transform.toml",
               "network": "network_transform.toml", "bilateral": "bilateral_transform.toml",
               "phantom_pose": "phantom_pose_transform.toml"}
_EXCITATIONS = {"step": {}, "square": {}, "prbs": {"seed": 1}, "multisine": {"frequencies": [1.0, 2.0]},
                "chirp": {}, "table": {"points": [[0.0, 0.0], [1.0, 1.0]]}}


TRANSFORM_KEYS = list(_number_keys(schema.TRANSFORM))


def _python_value(key: schema.Key, extreme: str):
    import tomllib

    return tomllib.loads(f"v = {_value(key, extreme)}")["v"]


@pytest.mark.parametrize("table, kind, key", TRANSFORM_KEYS,
                         ids=[f"{t}.{k or ''}.{key.name}" for t, k, key in TRANSFORM_KEYS])
def test_every_number_key_of_a_transform_file_refuses_or_loads_the_extremes(table, kind, key):
    from testbed.config.load import read_toml, shipped_experiment
    from testbed.errors import ConfigError
    from testbed.tp.kinds import config_from_mapping

    transform_kind = kind if table == "transform" else "grid"
    path = shipped_experiment(_TRANSFORMS[transform_kind])
    shipped = read_toml(path)
    extremes = INT_EXTREMES + ("-0.0",) if key.type in ("int", "seed") else EXTREMES
    for extreme in extremes:
        raw = copy.deepcopy(shipped)
        if table == "transform.excitation":
            raw["transform"]["excitation"] = {"kind": kind, **_EXCITATIONS[kind]}
            target = raw["transform"]["excitation"]
        else:
            target = raw.setdefault(table, {})
        target[key.name] = _python_value(key, extreme)
        try:
            config_from_mapping(raw, str(path))
        except ConfigError as err:
            assert "\n" not in str(err)
            if extreme != "-0.0":  # zero is a value of the key: another key's check may refuse it (a margin of 0)
                assert f"{table}.{key.name}" in str(err), (extreme, str(err))
            continue
        assert extreme not in ("inf", "nan", "1e308", "5e-324", BEYOND_DOUBLES), (extreme, key)


def test_a_bilateral_run_mujoco_meets_diverging_is_marked_diverged_and_writes_no_log(tmp_path, capsys, monkeypatch):
    # 1e9 N on a 1 g master: its coupling command to the slave passes MuJoCo's 1e10, which zeroes the controls
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    text = _toml({**_TOP, "run": {"duration": "0.2"}, "input": {"kind": '"step"', "amplitude": "1e9"},
                  "plant": {"m": "1e-3", "b": "0.0"}, "remote": {"kind": '"mujoco"'}})
    code, err, _ = _run(tmp_path, text, capsys)
    assert code == 1, err
    summary = json.loads((tmp_path / "out" / "lim.json").read_text())["summary"]
    assert summary["status"] == "diverged" and "MuJoCo" in summary["stop_reason"], summary["stop_reason"]
    assert summary["mujoco_warnings"] and "lim: unstable (diverged)" in err
    assert os.listdir(cwd) == []
