"""``testbed plot``: PNG figures of any testbed recording, drawn from the recording alone (no display, no viewer).

One PNG per view, each written only when the recording holds its series: ``<run>_position.png`` (device and
surrogate), ``<run>_error.png`` (device - surrogate), ``<run>_forces.png`` (operator and wall force),
``<run>_delay.png`` (tau and tau_hat, and the histogram of tau_hat - tau), ``<run>_weights.png`` (the TP
weights at tau_hat) and, for a packet delay, ``<run>_packets.png`` (the age of the held sample with every
packet's arrival, loss and rejection marked); a bilateral run's slave beside the device in the position view, its
contact and coupling forces in ``<run>_remote_forces.png`` and its forward delay in the delay view. A three-axis
run instead: ``<run>_tip.png``, ``<run>_tip_forces.png`` and ``<run>_tip_error.png`` (one panel per axis x, y, z;
``tip_panels``), the PHANToM's ``<run>_joint_angles.png`` and the delay view.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import ConfigError


def _figures(name: str, tr: dict[str, np.ndarray], meta: dict[str, Any],
             packets: dict[str, np.ndarray] | None = None) -> dict[str, bytes]:
    from testbed.report import figures

    t = tr["t"]
    summary = meta.get("summary", {}) if isinstance(meta.get("summary"), dict) else {}
    status = summary.get("status")
    head = name + (f" ({status}: {summary.get('stop_reason')})" if status == "stopped" else "")
    tip = _three_axis(tr)
    if tip:
        return _figures3(head, t, tip, tr)
    out = {}
    lines = [(t, tr["x_device"] * 1e3, "device")]
    if "x_surrogate" in tr:
        lines.append((t, tr["x_surrogate"] * 1e3, "TP surrogate"))
    if "x_remote" in tr:
        lines.append((t, tr["x_remote"] * 1e3, "slave"))
    out["position"] = figures.traces([{"ylabel": "x (mm)", "lines": lines}], f"{head}: position")
    if "error_x" in tr:
        panel = {"ylabel": "device - surrogate (um)", "lines": [(t, tr["error_x"] * 1e6, None)]}
        out["error"] = figures.traces([panel],
                                      f"{head}: error = device - surrogate")
    forces = [(t, tr[key], label) for key, label in (("f_operator", "operator F_h"), ("f_wall", "wall F_e (delayed)"))
              if key in tr]
    if forces:
        out["forces"] = figures.traces([{"ylabel": "force (N)", "lines": forces}], f"{head}: forces on the handle")
    remote = [(t, tr[key], label) for key, label in (("f_contact", "contact f_contact (MuJoCo)"),
                                                     ("f_coupling", "coupling F_c")) if key in tr]
    if remote:
        out["remote_forces"] = figures.traces([{"ylabel": "force (N)", "lines": remote}],
                                              f"{head}: forces on the slave")
    if "tau" in tr and "tau_forward" in tr:
        out["delay"] = figures.traces([{"ylabel": "tau (ms)", "lines": [(t, tr["tau"] * 1e3, "backward tau"),
                                                                        (t, tr["tau_forward"] * 1e3, "forward")]}],
                                      f"{head}: delays")
    elif "tau" in tr and "tau_hat" in tr:
        zoom = float(t[len(t) // 4]) if len(t) else 0.0
        out["delay"] = figures.delay_view(tr, title=f"{head}: delay and its estimate", zoom_at=zoom)
    elif "tau" in tr:
        out["delay"] = figures.traces([{"ylabel": "tau (ms)", "lines": [(t, tr["tau"] * 1e3, "tau")]}],
                                      f"{head}: delay")
    if packets is not None and "tau" in tr:
        zoom = float(t[len(t) // 4]) if len(t) else 0.0
        out["packets"] = figures.packet_ages(t, tr["tau"], packets, title=f"{head}: packets and the age of the held "
                                             "sample", zoom_at=zoom, window=figures.ZOOM_WINDOW,
                                             tau_hat=tr.get("tau_hat"))
    if "weights" in tr:  # (K, R): one column per vertex
        w = tr["weights"]
        out["weights"] = figures.traces([{"ylabel": "weight (1)", "lines": [(t, w[:, r], f"weight {r + 1}")
                                                                            for r in range(w.shape[1])]}],
                                        f"{head}: TP weights at tau_hat")
    return out


#: a three-axis run's (K, 3) series (x, y, z of the workspace frame) by role: the tip's displacement from its start,
#: the operator's force, the remote force F_e (the tip feels -F_e), the slave's displacement, its contact and
#: coupling forces
THREE_AXIS = {"tip": "x_device", "f_operator": "f_operator", "f_remote": "f_wall", "slave": "slave_position",
              "f_contact": "f_contact3", "f_coupling": "f_coupling3"}
AXES = ("x", "y", "z")


def _three_axis(tr: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A three-axis run's (K, 3) series by role (``THREE_AXIS``), empty for a one-axis run."""
    out = {role: np.asarray(tr[name]) for role, name in THREE_AXIS.items() if name in tr and np.ndim(tr[name]) == 2}
    return out if "tip" in out else {}


def tip_panels(t: np.ndarray, tip: dict[str, np.ndarray], tr: dict[str, np.ndarray]) -> dict[str, list[dict]]:
    """The panels of a three-axis run's views, one per axis x, y, z: ``tip`` (the tip's displacement from its start,
    mm; a bilateral run's slave beside it), ``tip_forces`` (the operator's and the remote force on the tip, a
    bilateral run's contact and coupling forces on the slave, N) and ``tip_error`` where the run has errors (a
    bilateral run's master - slave, um; a surrogate run's device - surrogate per axis, its x beside the tip)."""
    x = tip["tip"]
    views: dict[str, list[dict]] = {"tip": [], "tip_forces": []}
    errors = []
    for i, axis in enumerate(AXES):
        lines = [(t, x[:, i] * 1e3, "master tip" if "slave" in tip else "tip")]
        if "slave" in tip:
            lines.append((t, tip["slave"][:, i] * 1e3, "slave tip"))
            errors.append({"ylabel": f"master - slave {axis} (um)",
                           "lines": [(t, (x[:, i] - tip["slave"][:, i]) * 1e6, None)]})
        views["tip"].append({"ylabel": f"{axis} (mm)", "lines": lines})
        forces = [(t, tip[role][:, i], label) for role, label in
                  (("f_operator", "operator F_h d"), ("f_remote", "remote F_e (delayed; the tip feels -F_e)"),
                   ("f_contact", "contact on the slave (MuJoCo)"), ("f_coupling", "coupling on the slave"))
                  if role in tip]
        views["tip_forces"].append({"ylabel": f"F {axis} (N)", "lines": forces})
    if "error_x" in tr:  # the PHANToM's pose-scheduled surrogate: (K, 3), one panel per axis
        err = np.asarray(tr["error_x"]).reshape(len(t), -1)
        errors += [{"ylabel": f"device - surrogate {axis} (um)" if err.shape[1] == 3 else "device - surrogate (um)",
                    "lines": [(t, err[:, i] * 1e6, None)]} for i, axis in enumerate(AXES[:err.shape[1]])]
    if "x_surrogate" in tr and np.ndim(tr["x_surrogate"]) == 2:  # the surrogate beside the tip
        for i, panel in enumerate(views["tip"]):
            panel["lines"].append((t, np.asarray(tr["x_surrogate"])[:, i] * 1e3, "TP surrogate"))
    if errors:
        views["tip_error"] = errors
    return views


def _figures3(head: str, t: np.ndarray, tip: dict[str, np.ndarray], tr: dict[str, np.ndarray]) -> dict[str, bytes]:
    """The PNGs of a three-axis run (``tip_panels``), with its joint angles where it has them (the PHANToM)."""
    from testbed.report import figures

    titles = {"tip": "the tip's displacement from its start (workspace frame)", "tip_forces": "forces (x, y, z)",
              "tip_error": "errors"}
    out = {view: figures.traces(panels, f"{head}: {titles[view]}") for view, panels in tip_panels(t, tip, tr).items()}
    if "joint_angles" in tr:
        q = np.asarray(tr["joint_angles"])
        out["joint_angles"] = figures.traces([{"ylabel": f"q{i + 1} (rad)", "lines": [(t, q[:, i], None)]}
                                              for i in range(3)], f"{head}: joint angles")
    if "tau" in tr:
        lines = [(t, tr["tau"] * 1e3, "backward tau" if "tau_forward" in tr else "tau")]
        if "tau_forward" in tr:
            lines.append((t, tr["tau_forward"] * 1e3, "forward"))
        out["delay"] = figures.traces([{"ylabel": "tau (ms)", "lines": lines}], f"{head}: delay")
    return out


def plot_recording(path: str | Path, out_dir: str | Path) -> list[Path]:
    """Draw the PNGs of the recording ``path`` into ``out_dir`` (module docstring); return the files written.
    The recording is checked (readable, a testbed recording) and the PNGs drawn before anything is written."""
    from testbed.execution.plan import check_destination
    from testbed.recording.record import load_metadata, load_packets, load_trace
    from testbed.store.provenance import write_atomic

    path, out = Path(path), Path(out_dir)
    check_destination(out, "--out")  # a file, a FIFO or a loop of links in the way, a read-only folder
    tr = {key: np.asarray(value) for key, value in load_trace(path).items()}
    meta = load_metadata(path)
    config = meta.get("config")
    name = str((config.get("name") if isinstance(config, dict) else None) or path.stem)
    pngs = _figures(name, tr, meta, load_packets(path))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot create the directory ({err.strerror})") from None
    return [write_atomic(out / f"{path.stem}_{view}.png", data) for view, data in pngs.items()]
