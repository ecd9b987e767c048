"""Rerun recordings: every Rerun call of the package lives here (writing, the blueprint, reading back).

Layout (version ``LAYOUT_VERSION``), on a ``sim_time`` timeline (s) and an integer ``step`` timeline (control steps):
every series of ``testbed.recording.trace.SERIES`` at its entity path (``/device/x``, ``/force/wall``,
``/delay/tau_hat``, ``/surrogate/x``, ...; a column series such as the TP weights at ``<entity>/<i>``, i = 1..R,
and a three-axis device's own series at ``<entity>/1..3``, x, y, z),
``/scene/handle`` and ``/scene/wall`` for the 3D view (true scale, m; a three-axis device: its scene's geoms at
``/scene/bodies/<body>/<geom>``, each body's pose per frame at ``/scene/bodies/<body>``, the fixed geoms and the
environment at ``/scene/world/<name>``, ``/scene/force`` and ``/scene/trail/<i>``), and ``/meta`` (static: layout
version, resolved config, summary, versions as JSON strings). A packet delay's log is on a ``packet`` timeline at
``/network/packets/<name>`` (``trace.PACKET_SERIES``), its arrivals and losses marked on the delay plot at
``/delay/packets/*``.

The recording alone says how it was made: ``load_metadata(path)["config"]`` rebuilds the experiment.
Samples are buffered by the run and sent as columns, never logged row by row. Files are written under a
temporary name and renamed on success, so a failed run leaves no partial ``.rrd``.
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from testbed.errors import RecordingError
from testbed.recording import trace as _trace
from testbed.store.files import check_regular
from testbed.store.provenance import temporary_path

LAYOUT_VERSION = 1
APPLICATION_ID = "testbed"

_META = "/meta"
#: the packets marked on the delay plot: arrivals (applied; duplicate, late or stale) and losses
PACKET_MARKS = "/delay/packets"
MARK_COLORS = {"applied": [40, 150, 60], "not_applied": [230, 140, 20], "lost": [200, 30, 30]}
MARK_SHAPES: dict[str, Any] = {"applied": "circle", "not_applied": "diamond", "lost": "cross"}
MARK_NAMES = {"applied": "arrival (applied): its age", "not_applied": "arrival (duplicate, late, stale): its age",
              "lost": "lost (at its send time)"}
#: a three-axis device's remote force drawn as an arrow at its tip: m per N
FORCE_ARROW_SCALE = 0.01
#: the 3D scene is updated every this many control steps
SCENE_EVERY = 10
#: a three-axis scene: each body's entity (its pose per frame; its geoms below it) and the fixed geoms' parent
BODIES, WORLD = "/scene/bodies", "/scene/world"


def _part(name: str) -> str:
    """A MuJoCo name as one part of an entity path (an attached scene's prefix ``remote/`` becomes ``remote_``)."""
    return name.replace("/", "_")


def _shape(shape) -> Any:
    """The Rerun archetype of a ``devices3.Shape`` (its pose in its body, its colour; a plane as a thin box)."""
    quat = [[*shape.quat[1:], shape.quat[0]]]  # Rerun's order: x, y, z, w
    color = [[int(round(255 * c)) for c in shape.rgba]]
    if shape.kind in ("sphere", "ellipsoid"):
        return rr.Ellipsoids3D(centers=[shape.pos], half_sizes=[shape.half_sizes()], quaternions=quat, colors=color,
                               fill_mode="solid")
    if shape.kind == "capsule":  # Rerun's capsule starts at its translation and runs along +z
        return rr.Capsules3D(lengths=[2 * shape.size[1]], radii=[shape.size[0]], translations=[shape.axis_start()],
                             quaternions=quat, colors=color)
    if shape.kind == "cylinder":
        return rr.Cylinders3D(lengths=[2 * shape.size[1]], radii=[shape.size[0]], centers=[shape.pos],
                              quaternions=quat, colors=color)
    return rr.Boxes3D(centers=[shape.pos], half_sizes=[shape.half_sizes()], quaternions=quat, colors=color,
                      fill_mode="solid")


HANDLE_COLOR, WALL_COLOR = (51, 115, 204), (191, 77, 64)


@functools.lru_cache(maxsize=32)
def _box(center: tuple[float, ...] | None, half_size: tuple[float, ...], color: tuple[int, ...]) -> Any:
    """A static box of the one-axis scene (m), built once per geometry (Rerun's archetype costs 0.2 ms to build;
    logging a built one again sends the same components)."""
    return rr.Boxes3D(centers=None if center is None else [list(center)], half_sizes=[list(half_size)],
                      colors=[list(color)])


def _changes(values: np.ndarray) -> np.ndarray | None:
    """Indices that describe a piecewise-constant series exactly (first, last, and both sides of every change),
    or None when the series changes too often for that to be worth it.

    Reading back fills each step with the latest value sent at or before it ("latest at", as the viewer does),
    which reproduces the series exactly; the corners keep the viewer's line plot identical to the dense one.
    """
    n = len(values)
    if n < 4:
        return None
    changed = np.flatnonzero(values[1:] != values[:-1]) + 1
    if 4 * (2 * len(changed) + 2) > n:
        return None
    return np.unique(np.concatenate([[0, n - 1], changed, changed - 1]))


def blueprint(trace_keys: set[str]) -> rrb.Blueprint:
    """The default layout: position (device and surrogate overlaid), forces, delay, weights, 3D scene."""
    entity = {name: _trace.BY_NAME[name].entity for name in ("x_device", "x_surrogate", "error_x", "x_remote")}
    positions = [f"{entity['x_device']}/**", *([entity["x_surrogate"]] if "x_surrogate" in trace_keys else []),
                 *([entity["x_remote"]] if "x_remote" in trace_keys else [])]
    plots = [rrb.TimeSeriesView(name="Position x (m)", origin="/", contents=positions)]
    if "error_x" in trace_keys:
        plots.append(rrb.TimeSeriesView(name="Error x device - surrogate (m)", origin=entity["error_x"]))
    plots.append(rrb.TimeSeriesView(name="Forces (N)", origin="/force"))
    plots.append(rrb.TimeSeriesView(name="Delay (s)", origin="/delay"))
    if "weights" in trace_keys:
        plots.append(rrb.TimeSeriesView(name="TP weights", origin=_trace.BY_NAME["weights"].entity))
    if "joint_angles" in trace_keys:  # the PHANToM: q1, q2, q3
        plots.append(rrb.TimeSeriesView(name="Joint angles q1, q2, q3 (rad)",
                                        origin=_trace.BY_NAME["joint_angles"].entity))
    if "f_applied" in trace_keys:  # the sampled device: its servo's forces, velocity estimate and counts
        servo = {name: _trace.BY_NAME[name].entity for name in ("f_command", "f_applied", "v_estimate", "v_device",
                                                                "encoder_count")}
        plots.append(rrb.TimeSeriesView(name="Servo force (N)", origin="/",
                                        contents=[servo["f_command"], servo["f_applied"]]))
        plots.append(rrb.TimeSeriesView(name="Velocity and its estimate (m/s)", origin="/",
                                        contents=[servo["v_device"], servo["v_estimate"]]))
        plots.append(rrb.TimeSeriesView(name="Encoder (counts)", origin=servo["encoder_count"]))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*plots),
            rrb.Vertical(rrb.Spatial3DView(name="Device", origin="/scene"),
                         rrb.TextDocumentView(name="Run", origin="/meta/readme")),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


#: the default blueprint as Rerun chunks, per set of trace keys, once a second recording in this process asks for it
_BLUEPRINTS: dict[frozenset[str], list] = {}
_ASKED: set[frozenset[str]] = set()


def _blueprint_chunks(keys: frozenset[str]) -> list:
    """``blueprint(keys)`` as the chunks Rerun stores for it (written with ``Blueprint.save`` and read back once)."""
    import tempfile

    from rerun.chunk import RrdReader

    chunks = _BLUEPRINTS.get(keys)
    if chunks is None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "blueprint.rbl"
            blueprint(set(keys)).save(APPLICATION_ID, path)
            reader = RrdReader(str(path))
            chunks = _BLUEPRINTS[keys] = list(reader.stream(store=reader.blueprints()[0]))
    return chunks


def _save_with_blueprint(rec: rr.RecordingStream, path: Path, keys: frozenset[str]) -> None:
    """``rec.save(path, default_blueprint=blueprint(keys))``: the first recording of a set of keys in a process
    builds the blueprint as that call does (Rerun logs each view, container and property into a stream of its own,
    about 3 ms); from the second on, the same chunks, kept, are sent into that stream instead (about 1 ms), through
    the calls ``rerun.sinks.save`` makes (Rerun 0.41's; the public call if they are not there). The viewer reads
    the same blueprint (its views' ids are those of the first build, the same in every recording of the process)."""
    if keys not in _ASKED:
        _ASKED.add(keys)
        rec.save(str(path), default_blueprint=blueprint(set(keys)))
        return
    try:
        from rerun import bindings
        from rerun.recording_stream import RecordingStream

        stream = RecordingStream._from_native(bindings.new_blueprint(
            application_id=APPLICATION_ID, make_default=False, make_thread_default=False, default_enabled=True))
        memory = stream.memory_recording()
        stream.send_chunks(_blueprint_chunks(keys))
        bindings.save(path=str(path), default_blueprint=memory.storage, recording=rec.to_native(), write_footer=True)
    except (AttributeError, TypeError, ImportError):  # another Rerun: its public call
        rec.save(str(path), default_blueprint=blueprint(set(keys)))


class RecordingWriter:
    """A run's recording, written while the run goes: ``send`` blocks of the trace, then ``finish``.

    The file is written under a temporary name and renamed by ``finish``; ``abort`` (or leaving a ``with``
    block by an exception) deletes it. Blocks may come in any number; each series is sent as columns.
    keys: the trace keys the run will send (for the blueprint); scene: None, or ``handle_half_size``,
    ``wall_center`` and ``wall_half_size`` (m) to draw the 3D view; a bilateral run has, instead of the wall, the
    slave's tip
    (``slave_center``, ``slave_radius``, moved by ``x_remote``) and the remote wall (``remote_wall_center``,
    ``remote_wall_half_size``); a three-axis device has ``bodies`` (a ``devices3.BodyView``: its scene's shapes,
    logged once under their bodies, and the kinematics that poses the bodies at each frame from the recorded joints)
    and ``tip_start`` (m, workspace frame: where its (K, 3) ``x_device``, a displacement, starts from; default the
    origin), for the force arrow and the trail.
    """

    def __init__(self, path: str | Path, *, name: str, control_dt: float, keys: set[str],
                 scene: Mapping[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.name = name
        self.tmp = temporary_path(self.path)
        self.control_dt = control_dt
        self.scene = scene
        self._pending: list[dict[str, np.ndarray]] = []
        self._pending_rows = 0
        self._trail: list[np.ndarray] = []  # a three-axis tip's path: the last point of each strip drawn
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=name, send_properties=False)
        try:
            self.rec.set_log_time_enabled(False)  # no wall clock in the data: same run, same contents
            _save_with_blueprint(self.rec, self.tmp, frozenset(keys))
            self.rec.send_recording_name(name)
            if scene is not None and "bodies" in scene:  # a three-axis scene: its own geoms under their bodies
                for shape in scene["bodies"].shapes:
                    entity = f"{BODIES}/{_part(shape.body)}/{_part(shape.name)}" if shape.body != "world" else \
                        f"{WORLD}/{_part(shape.name)}"
                    self.rec.log(entity, _shape(shape), static=True)
            elif scene is not None:
                self.rec.log("/scene/handle", _box(None, tuple(scene["handle_half_size"]), HANDLE_COLOR), static=True)
                if "wall_center" in scene:  # the single-channel loop's wall, drawn beside the handle
                    self.rec.log("/scene/wall", _box(tuple(scene["wall_center"]), tuple(scene["wall_half_size"]),
                                                     WALL_COLOR), static=True)
                if "slave_center" in scene:  # the bilateral loop's remote side: the slave's tip and the wall
                    r = float(scene["slave_radius"])
                    self.rec.log("/scene/slave", rr.Ellipsoids3D(centers=[scene["slave_center"]],
                                                                 half_sizes=[[r, r, r]], colors=[[77, 179, 89]]),
                                 static=True)
                    self.rec.log("/scene/remote_wall", rr.Boxes3D(centers=[scene["remote_wall_center"]],
                                                                  half_sizes=[scene["remote_wall_half_size"]],
                                                                  colors=[[191, 77, 64]]), static=True)
        except BaseException:
            self.abort()
            raise

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, kind, value, tb) -> None:
        if kind is not None:
            self.abort()

    #: rows buffered before they are sent: Rerun's cost is per call (about 70 us, beside about 40 ns a row), so
    #: blocks are sent in big batches (a 20 s run at 1 kHz in one; a longer run streams a batch every 32 s)
    BATCH_ROWS = 32768

    def send(self, block: Mapping[str, np.ndarray]) -> None:
        """Queue a block of the trace: ``t`` and any series of ``trace.SERIES``, all one length.

        Blocks are sent as columns once ``BATCH_ROWS`` rows are queued (and by ``finish``); Rerun then encodes
        and writes them on its own threads while the run goes on.
        """
        if len(block["t"]) == 0:
            return
        self._pending.append({key: np.array(values, copy=True) for key, values in block.items()})
        self._pending_rows += len(block["t"])
        if self._pending_rows >= self.BATCH_ROWS:
            self.send_queued()

    def send_queued(self) -> None:
        """Send the queued blocks now (``finish`` does it too): a run calls it as its loop ends, so that Rerun's
        threads encode the columns while the run computes its summary, instead of after it."""
        if not self._pending:
            return
        keys = set.intersection(*(set(b) for b in self._pending))
        block = {key: np.concatenate([b[key] for b in self._pending]) for key in keys}
        self._pending, self._pending_rows = [], 0
        steps = np.rint(block["t"] / self.control_dt).astype(np.int64)
        indexes = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=block["t"])]
        for key in sorted(block):
            series = _trace.BY_NAME.get(key)
            if series is None or not series.entity:
                continue
            if series.columns_of(block[key]):  # a (K, R) series, or a three-axis device's (K, 3): a column each
                columns = np.asarray(block[key])
                for i in range(columns.shape[1]):
                    self._send_series(f"{series.entity}/{i + 1}", columns[:, i], steps, block["t"], indexes,
                                      key == "x_device")
            else:  # the device position is the reference every reader aligns on: sent at every step
                self._send_series(series.entity, block[key], steps, block["t"], indexes, key == "x_device")
        if self.scene is not None and "x_device" in block:
            # the 3D view moves at SCENE_EVERY control steps (100 Hz at 1 kHz): plenty for the eye
            pick = np.flatnonzero(steps % SCENE_EVERY == 0)
            scene_index = [rr.TimeColumn("step", sequence=steps[pick]),
                           rr.TimeColumn("sim_time", duration=block["t"][pick])]
            if "bodies" in self.scene:  # a three-axis device: its bodies, the force arrow at its tip, the trail
                self._send_bodies(block, pick, scene_index)
                return
            for path, key in (("/scene/handle", "x_device"), ("/scene/slave", "x_remote")):
                if key not in block or (path == "/scene/slave" and "slave_center" not in self.scene):
                    continue
                translation = np.zeros((len(pick), 3))
                translation[:, 0] = block[key][pick]
                self.rec.send_columns(path, indexes=scene_index,
                                      columns=rr.Transform3D.columns(translation=translation))

    def _send_bodies(self, block: Mapping[str, np.ndarray], pick: np.ndarray, scene_index) -> None:
        """A three-axis scene's frames (the control steps ``pick`` of ``block``): each body's pose
        (``/scene/bodies/<body>``, MuJoCo's xpos and xquat of the recorded joints), the remote force as an arrow at
        the tip and the tip's path (one static strip per batch, joined to the previous one: the whole trail)."""
        assert self.scene is not None
        view = self.scene["bodies"]
        frames = {source.series: np.asarray(block[source.series])[pick] for source in view.sources}
        xpos, xquat = view.poses(frames)
        for b, body in enumerate(view.bodies):
            self.rec.send_columns(f"{BODIES}/{_part(body)}", indexes=scene_index,
                                  columns=rr.Transform3D.columns(translation=xpos[:, b],
                                                                 quaternion=xquat[:, b][:, [1, 2, 3, 0]]))
        tip = np.asarray(block["x_device"])[pick] + np.asarray(self.scene.get("tip_start", np.zeros(3)))
        force = -np.asarray(block["f_wall"])[pick] * FORCE_ARROW_SCALE  # the remote force on the tip: -F_e
        self.rec.send_columns("/scene/force", indexes=scene_index,
                              columns=rr.Arrows3D.columns(origins=tip, vectors=force))
        if len(tip):
            strip = tip if not self._trail else np.vstack([self._trail[-1], tip])
            self._trail.append(tip[-1])
            self.rec.log(f"/scene/trail/{len(self._trail)}", rr.LineStrips3D([strip], radii=[0.0005]),
                         static=True)

    def _send_series(self, entity: str, values: np.ndarray, steps: np.ndarray, t: np.ndarray, indexes,
                     dense: bool = False) -> None:
            keep = None if dense else _changes(values)
            if keep is not None:  # piecewise constant (a constant delay, a step): its corners say it all
                self.rec.send_columns(entity, indexes=[rr.TimeColumn("step", sequence=steps[keep]),
                                                       rr.TimeColumn("sim_time", duration=t[keep])],
                                      columns=rr.Scalars.columns(scalars=values[keep]))
            else:
                self.rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))

    def send_packets(self, packets: Mapping[str, np.ndarray]) -> None:
        """Record a packet delay's log (``trace.PACKET_SERIES``: send, arrival, stamp, duplicate, sequence, fate,
        one entry per packet, on the ``packet`` timeline) and mark it on the delay plot: each arrival at its time
        (the age it lands with; applied ones apart from those never applied) and each loss at its send time."""
        n = len(packets["send"])
        index = [rr.TimeColumn("packet", sequence=np.arange(n, dtype=np.int64))]
        for series in _trace.PACKET_SERIES:
            self.rec.send_columns(series.entity, indexes=index,
                                  columns=rr.Scalars.columns(scalars=np.asarray(packets[series.name], dtype=float)))
        from testbed.network.receiver import FATES

        fate = np.asarray(packets["fate"]).astype(np.int64)
        arrival, send, stamp = (np.asarray(packets[k], dtype=float) for k in ("arrival", "send", "stamp"))
        rejected = np.isin(fate, np.array([FATES.index(f) for f in ("duplicate", "late", "stale")]), kind="table")
        groups = {"applied": (fate == FATES.index("applied"), arrival, arrival - stamp),
                  "not_applied": (rejected, arrival, arrival - stamp),
                  "lost": (fate == FATES.index("lost"), send, np.zeros(n))}
        for name, (chosen, when, value) in groups.items():
            entity = f"{PACKET_MARKS}/{name}"
            self.rec.log(entity, rr.SeriesPoints(colors=[MARK_COLORS[name]], markers=[MARK_SHAPES[name]],
                                                 names=[MARK_NAMES[name]], marker_sizes=[3.0]), static=True)
            if not chosen.any():
                continue
            order = np.argsort(when[chosen], kind="stable")
            t, v = when[chosen][order], value[chosen][order]
            steps = np.floor(t / self.control_dt + 1e-9).astype(np.int64)
            self.rec.send_columns(entity, indexes=[rr.TimeColumn("step", sequence=steps),
                                                   rr.TimeColumn("sim_time", duration=t)],
                                  columns=rr.Scalars.columns(scalars=v))

    def finish(self, *, config: Mapping[str, Any], summary: Mapping[str, Any],
               versions: Mapping[str, str]) -> Path:
        """Store the metadata that makes the recording self-describing, flush, and rename into place."""
        try:
            self.send_queued()
            meta: dict[str, Any] = {
                "layout_version": LAYOUT_VERSION,
                "config_json": json.dumps(config, sort_keys=True),
                "summary_json": json.dumps(summary, sort_keys=True),
                "versions_json": json.dumps(versions, sort_keys=True),
            }
            self.rec.log(_META, rr.AnyValues(**meta), static=True)
            self.rec.log(f"{_META}/readme", rr.TextDocument(_readme(self.name, config, summary, versions),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)
            self.rec.disconnect()  # flushes the batches and the file sink, writes the footer (no flush before it:
            os.replace(self.tmp, self.path)  # that waited for the same encoding twice)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        """Drop the recording: nothing is left on disk."""
        try:
            self.rec.disconnect()
        finally:
            self.tmp.unlink(missing_ok=True)


def write_recording(path: str | Path, trace: Mapping[str, np.ndarray], *, name: str, config: Mapping[str, Any],
                    summary: Mapping[str, Any], versions: Mapping[str, str], control_dt: float,
                    scene: Mapping[str, Any] | None = None) -> Path:
    """Write a whole trace as one recording (atomically); see ``RecordingWriter``."""
    with RecordingWriter(path, name=name, control_dt=control_dt, keys=set(trace), scene=scene) as writer:
        writer.send(trace)
        return writer.finish(config=config, summary=summary, versions=versions)


def _readme(name: str, config: Mapping[str, Any], summary: Mapping[str, Any], versions: Mapping[str, str]) -> str:
    lines = [f"# {name}", "", str(config.get("description", "")), "", "## Summary", "```json",
             json.dumps(summary, indent=2, sort_keys=True), "```", "## Configuration", "```json",
             json.dumps(config, indent=2, sort_keys=True), "```", "## Versions",
             ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))]
    return "\n".join(lines)


def _chunks(path: Path):
    from rerun.chunk import RrdReader

    def refuse(reason: str) -> RecordingError:
        return RecordingError(f"{path}: {'no such recording' if reason == 'no such file' else reason}")

    check_regular(path, refuse)  # a FIFO is never opened for a blocking read; a loop of links is named
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # "no footer/manifest": a file cut short at a frame boundary
            reader = RrdReader(str(path))
        return list(reader.stream())
    except (RuntimeError, ValueError, OSError, Warning) as err:
        text = str(err).replace(str(path), "").strip() or type(err).__name__
        if "footer" in text:
            reason = "truncated or corrupt (no footer: the file was cut short)"
        elif "exceeds file size" in text or "decode" in text.lower():
            reason = f"truncated or corrupt ({text.splitlines()[0]})"
        else:
            reason = text.splitlines()[0]
        raise RecordingError(f"{path}: unreadable recording: {reason}") from None


def _steps(batch, column: str) -> np.ndarray | None:
    """A chunk's ``step`` timeline (int64) where it also holds ``column``, else None (a static chunk, another
    component)."""
    names = batch.schema.names
    if "step" not in names or column not in names:
        return None
    return np.asarray(batch.column("step").to_numpy(zero_copy_only=False), dtype=np.int64)


def _meta_from(chunks, path: Path) -> dict[str, Any]:
    for chunk in chunks:
        if chunk.entity_path == _META:
            batch = chunk.to_record_batch()
            values = {}
            for column in batch.schema.names:
                if column.endswith("layout_version") or column.endswith("_json"):
                    cell = batch.column(column).to_pylist()[-1]
                    values[column.split(":")[-1]] = cell[0] if isinstance(cell, list) else cell
            if "layout_version" in values:
                version = int(values["layout_version"])
                if version != LAYOUT_VERSION:
                    raise RecordingError(f"{path}: recording layout version {version}, this testbed reads version "
                                         f"{LAYOUT_VERSION}; re-record it with the matching testbed version")
                try:
                    return {
                        "layout_version": version,
                        "config": json.loads(values["config_json"]),
                        "summary": json.loads(values["summary_json"]),
                        "versions": json.loads(values["versions_json"]),
                    }
                except (KeyError, TypeError, ValueError, RecursionError):  # JSONDecodeError is a ValueError
                    raise RecordingError(f"{path}: its /meta entity is incomplete or not JSON") from None
    raise RecordingError(f"{path}: not self-describing: no {_META} entity with the layout version and config "
                         "(not a testbed recording?)")


def load_metadata(path: str | Path) -> dict[str, Any]:
    """The recording's layout version, resolved config, summary and versions."""
    path = Path(path)
    return _meta_from(_chunks(path), path)


def load_trace(path: str | Path) -> _trace.Trace:
    """Read a recording back into the ``Trace`` a run's ``.trace`` is (same series, same values).

    ``t`` is rebuilt as step * control_dt from the stored config, exactly as the run computed it.
    """
    return load_recording(path)[1]


def load_recording(path: str | Path) -> tuple[dict[str, Any], _trace.Trace]:
    """(``load_metadata``, ``load_trace``) of one recording, read once."""
    path = Path(path)
    chunks = _chunks(path)
    meta = _meta_from(chunks, path)
    return meta, _trace_from(chunks, meta, path)


def load_packets(path: str | Path) -> dict[str, np.ndarray] | None:
    """A recording's packet log (``trace.PACKET_SERIES`` by name, one entry per packet in sending order), or None
    when its delay was no packet stream."""
    path = Path(path)
    by_entity = {s.entity: s.name for s in _trace.PACKET_SERIES}
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in _chunks(path):
        name = by_entity.get(chunk.entity_path)
        if name is None:
            continue
        batch = chunk.to_record_batch()
        if "packet" not in batch.schema.names or "Scalars:scalars" not in batch.schema.names:
            continue
        index = np.asarray(batch.column("packet").to_numpy(zero_copy_only=False), dtype=np.int64)
        values = batch.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False)
        parts.setdefault(name, []).append((index, np.asarray(values, dtype=float)))
    if not parts:
        return None
    out = {}
    for series in _trace.PACKET_SERIES:
        if series.name not in parts:
            raise RecordingError(f"{path}: its packet log has no {series.name!r} column")
        index = np.concatenate([p[0] for p in parts[series.name]])
        values = np.concatenate([p[1] for p in parts[series.name]])
        order = np.argsort(index, kind="stable")
        if not np.array_equal(index[order], np.arange(len(index))):
            raise RecordingError(f"{path}: its packet log's {series.name!r} column has gaps")
        out[series.name] = values[order]
    if len({len(v) for v in out.values()}) != 1:
        raise RecordingError(f"{path}: its packet log's columns differ in length")
    return out


def load_body_poses(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """A three-axis recording's bodies as the 3D view moves them: by body name (``/`` written ``_``), ``step``
    (the frames' control steps), ``translation`` (F x 3, m, world frame) and ``quaternion`` (F x 4, w, x, y, z);
    empty for a recording without bodies (the slider's)."""
    path = Path(path)
    parts: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for chunk in _chunks(path):
        parent, _, body = chunk.entity_path.rpartition("/")
        if parent != BODIES:
            continue
        batch = chunk.to_record_batch()
        step = _steps(batch, "Transform3D:translation")
        if step is None:
            continue
        translation = np.array(batch.column("Transform3D:translation").flatten().to_pylist(), dtype=float)
        quaternion = np.array(batch.column("Transform3D:quaternion").flatten().to_pylist(), dtype=float)
        parts.setdefault(body, []).append((step, translation.reshape(-1, 3), quaternion.reshape(-1, 4)))
    out = {}
    for body, blocks in parts.items():
        step = np.concatenate([b[0] for b in blocks])
        order = np.argsort(step, kind="stable")
        out[body] = {"step": step[order], "translation": np.concatenate([b[1] for b in blocks])[order],
                     "quaternion": np.concatenate([b[2] for b in blocks])[order][:, [3, 0, 1, 2]]}
    return out


def load_shapes(path: str | Path) -> dict[str, str]:
    """A recording's static 3D shapes of a three-axis scene: entity path -> archetype (``Capsules3D``, ...)."""
    out = {}
    for chunk in _chunks(Path(path)):
        if chunk.entity_path.startswith((BODIES + "/", WORLD + "/")):
            kinds = {name.split(":")[0] for name in chunk.to_record_batch().schema.names if ":" in name}
            kinds.discard("Transform3D")
            if kinds:
                out[chunk.entity_path] = kinds.pop()
    return out


def _series_of(entity: str) -> tuple[str, int | None] | None:
    """(series name, column index or None) of a recorded entity path, or None for an entity that is no series."""
    series = _trace.BY_ENTITY.get(entity)
    if series is not None and not series.columns:
        return series.name, None
    parent, _, last = entity.rpartition("/")
    series = _trace.BY_ENTITY.get(parent)
    if series is not None and (series.columns or series.axes) and last.isdigit() and int(last) >= 1:
        return series.name, int(last) - 1
    return None


def _trace_from(chunks, meta: dict[str, Any], path: Path) -> _trace.Trace:
    control_dt = float(meta["config"].get("device", {}).get("control_dt", 1e-3))
    device_x = _trace.BY_NAME["x_device"].entity
    parts: dict[tuple[str, int | None], list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in chunks:
        entity = chunk.entity_path
        key = _series_of(entity)
        if key is None:
            continue
        batch = chunk.to_record_batch()
        step = _steps(batch, "Scalars:scalars")
        if step is None:
            continue
        values = batch.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False)
        if len(values) != len(step):
            raise RecordingError(f"{path}: {entity} has {len(values)} values for {len(step)} steps")
        parts.setdefault(key, []).append((step, np.asarray(values, dtype=float)))
    device_key = ("x_device", None) if ("x_device", None) in parts else ("x_device", 0)  # a three-axis tip: x
    if device_key not in parts:
        raise RecordingError(f"{path}: no {device_x} series: not a testbed run recording")

    def joined(key):
        step = np.concatenate([p[0] for p in parts[key]])
        values = np.concatenate([p[1] for p in parts[key]])
        order = np.argsort(step, kind="stable")
        return step[order], values[order]

    steps_ref, _ = joined(device_key)  # the device position is sent at every step
    if len(steps_ref) and (np.any(np.diff(steps_ref) != 1) or steps_ref[0] != 0):
        raise RecordingError(f"{path}: {device_x} is not sampled at every step: truncated?")
    series: dict[str, np.ndarray] = {"t": steps_ref * control_dt}
    columns: dict[str, dict[int, np.ndarray]] = {}
    for key in parts:
        step, values = joined(key)
        # series sent sparsely (piecewise constant) are filled with the latest value at each step
        at = np.searchsorted(step, steps_ref, side="right") - 1
        if len(step) == 0 or at[0] < 0 or step[-1] != steps_ref[-1]:
            raise RecordingError(f"{path}: series {key[0]} does not cover the run's steps")
        name, column = key
        if column is None:
            series[name] = values[at]
        else:
            columns.setdefault(name, {})[column] = values[at]
    for name, by_index in columns.items():
        if sorted(by_index) != list(range(len(by_index))):
            raise RecordingError(f"{path}: series {name} has columns {sorted(i + 1 for i in by_index)}: one "
                                 "is missing")
        series[name] = np.column_stack([by_index[i] for i in range(len(by_index))])
    return _trace.Trace.of(series)


def live_view(name: str, control_dt: float, *, spawn: bool = True):
    """A live loop's stream to the Rerun viewer (``testbed live --view``): returns ``send(block)``, which logs a
    block of the trace (``t`` and ``trace.SERIES`` series) as columns on the ``step`` and ``sim_time`` timelines.
    spawn: start the viewer (False: the stream keeps the data in memory, for a check without a display)."""
    if spawn and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RecordingError("--view: no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY unset); "
                             "record with --out and open the .rrd elsewhere")
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{name}-live", send_properties=False)
    rec.set_log_time_enabled(False)
    if spawn:
        rec.spawn(connect=True)

    def send(block: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(block["t"], dtype=float)
        if len(t) == 0:
            return
        steps = np.rint(t / control_dt).astype(np.int64)
        indexes = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=t)]
        for key in sorted(block):
            series = _trace.BY_NAME.get(key)
            if series is None or not series.entity or series.columns_of(block[key]):
                continue
            rec.send_columns(series.entity, indexes=indexes,
                             columns=rr.Scalars.columns(scalars=np.asarray(block[key], dtype=float)))

    send.stream = rec  # type: ignore[attr-defined]
    return send
