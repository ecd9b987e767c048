"""Rerun recordings: layout, self-description, reading back, atomic writes."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from testbed import load_experiment, run
from testbed.errors import RecordingError
from testbed.execution.experiment import from_config, shipped_experiment
from testbed.recording import record


@pytest.fixture(scope="module")
def fig4_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig4")
    exp = load_experiment(shipped_experiment("fig4_step_delays.toml"), ["run.duration=0.3"]).runs()[2]
    (result,) = run(exp, out)
    return result


def test_recording_has_the_entities_on_both_timelines(fig4_run):
    chunks = list(RrdReader(str(fig4_run.recording)).stream())
    by_path = {c.entity_path: c for c in chunks}
    for path in ("/device/x", "/device/v", "/force/operator", "/force/wall", "/delay/tau"):
        assert path in by_path, path
        assert set(by_path[path].timeline_names) >= {"sim_time", "step"}
        steps = by_path[path].to_record_batch().column("step").to_numpy()
        if path in ("/delay/tau", "/force/operator"):
            # piecewise constant here (constant delay, a step): sent at its corners only, first and last included
            assert steps[0] == 0 and steps[-1] == 300 and len(steps) < 10
        else:
            assert np.array_equal(steps, np.arange(301))
    assert "/scene/handle" in by_path and "/scene/wall" in by_path
    assert RrdReader(str(fig4_run.recording)).blueprints()  # a default blueprint is stored


def test_load_trace_gives_back_the_run_trace_exactly(fig4_run):
    trace = record.load_trace(fig4_run.recording)
    assert set(trace) == set(fig4_run.trace)
    for key, values in fig4_run.trace.items():
        assert np.array_equal(trace[key], values), key
    x = trace["x_device"]  # and the physics is there: a 1 N step against 2000 N/m heads for 0.5 mm
    assert 0.0004 < x[-1] < 0.0006


def test_a_settled_device_position_is_still_sent_at_every_step(tmp_path):
    # a run whose handle has come to rest holds x bit for bit constant over whole batches: the other series may be
    # sent at their corners, but x is the reference a reader aligns every series on (read back step by step)
    n = 200
    t = np.arange(n) * 1e-3
    x = np.full(n, 5e-4)
    x[:3] = [0.0, 1e-4, 3e-4]  # a short motion, then at rest
    trace = {"t": t, "x_device": x, "v_device": np.zeros(n), "f_operator": np.ones(n), "f_wall": np.full(n, 1.0),
             "tau": np.full(n, 0.02)}
    path = record.write_recording(tmp_path / "rest.rrd", trace, name="rest", config={}, summary={}, versions={},
                                  control_dt=1e-3)
    back = record.load_trace(path)
    for key, values in trace.items():
        assert np.array_equal(back[key], values), key
    steps = {c.entity_path: c.to_record_batch().column("step").to_numpy() for c in RrdReader(str(path)).stream()
             if "step" in c.to_record_batch().schema.names}
    assert np.array_equal(steps["/device/x"], np.arange(n)) and len(steps["/delay/tau"]) == 2


def test_a_settled_three_axis_tip_is_still_sent_at_every_step(tmp_path):
    """The same for a three-axis device: its (K, 3) x_device at rest on every axis reads back whole."""
    n = 200
    t = np.arange(n) * 1e-3
    x = np.tile([5e-4, -2e-4, 1e-4], (n, 1))
    x[:2] = 0.0
    trace = {"t": t, "x_device": x, "v_device": np.zeros((n, 3)), "f_operator": np.ones((n, 3)),
             "f_wall": np.full((n, 3), 1.0), "tau": np.full(n, 0.02)}
    path = record.write_recording(tmp_path / "rest3.rrd", trace, name="rest3", config={}, summary={}, versions={},
                                  control_dt=1e-3)
    back = record.load_trace(path)
    for key, values in trace.items():
        assert np.array_equal(back[key], values), key


def test_recording_alone_says_how_it_was_made(fig4_run):
    meta = record.load_metadata(fig4_run.recording)
    assert meta["layout_version"] == record.LAYOUT_VERSION
    assert from_config(meta["config"]) == fig4_run.experiment
    assert meta["versions"]["mujoco"] and meta["versions"]["rerun-sdk"].startswith("0.41")
    assert meta["summary"]["status"] == "completed"


def test_rerun_cli_verifies_the_file(fig4_run):
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    assert exe is not None, "the rerun-sdk wheel ships the rerun CLI"
    proc = subprocess.run([exe, "rrd", "verify", str(fig4_run.recording)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_a_second_recording_of_the_same_keys_stores_the_same_blueprint(tmp_path):
    # the first recording of a set of keys builds the blueprint; the later ones send its kept chunks: every file
    # holds one blueprint with the same entities and rows, and Rerun's own check accepts the file
    n = 50
    trace = {"t": np.arange(n) * 1e-3, "x_device": np.linspace(0.0, 1e-3, n), "v_device": np.ones(n),
             "f_operator": np.ones(n), "f_wall": np.linspace(0.0, 2.0, n), "tau": np.full(n, 0.02),
             "tau_hat": np.full(n, 0.021)}  # keys no other test of this process records
    stored = []
    for i in range(3):
        path = record.write_recording(tmp_path / f"r{i}.rrd", trace, name=f"r{i}", config={}, summary={},
                                      versions={}, control_dt=1e-3)
        reader = RrdReader(str(path))
        (blueprint,) = reader.blueprints()
        chunks = list(reader.stream(store=blueprint))
        stored.append(sorted((c.entity_path.split("/")[1], c.num_rows) for c in chunks))
        back = record.load_trace(path)
        assert all(np.array_equal(back[key], values) for key, values in trace.items())
    assert stored[0] == stored[1] == stored[2] and len(stored[0]) > 10
    assert frozenset(trace) in record._BLUEPRINTS  # the later ones sent the kept chunks
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    assert exe is not None
    proc = subprocess.run([exe, "rrd", "verify", str(tmp_path / "r2.rrd")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_truncated_garbage_and_foreign_files_are_refused(fig4_run, tmp_path):
    data = fig4_run.recording.read_bytes()
    (tmp_path / "cut.rrd").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.rrd").write_bytes(b"not a recording" * 10)
    foreign = tmp_path / "foreign.rrd"
    rec = rr.RecordingStream("someone-else", recording_id="x")
    rec.save(str(foreign))
    rec.send_columns("/a", indexes=[rr.TimeColumn("step", sequence=[0, 1])], columns=rr.Scalars.columns(scalars=[1, 2]))
    rec.flush()
    rec.disconnect()
    for name, reason in [("cut.rrd", "truncated or corrupt"), ("junk.rrd", "unreadable"),
                         ("foreign.rrd", "not self-describing"), ("missing.rrd", "no such recording")]:
        with pytest.raises(RecordingError, match=reason):
            record.load_trace(tmp_path / name)


def test_a_failed_write_leaves_nothing(tmp_path, monkeypatch, fig4_run):
    def broken(**kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(record.rr.Transform3D, "columns", broken)
    with pytest.raises(RuntimeError):
        record.write_recording(tmp_path / "r.rrd", fig4_run.trace, name="r", config={}, summary={}, versions={},
                               control_dt=1e-3, scene={"handle_half_size": [0.01] * 3, "wall_center": [0, 0, 0],
                                                       "wall_half_size": [0.01] * 3})
    assert list(tmp_path.iterdir()) == []
