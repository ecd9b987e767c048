"""The report's network parts of issue 17.2 and 17.3, computed here so that the network section only has to call
them: the perceptual deadband's trade-off (the shipped sweep over k, ``experiments/network_deadband.toml``: packets
sent against the felt-force error beside the same run without the deadband, the published range beside it) and
the network comparison table of the local controllers (``experiments/network_tdpa.toml`` and
``experiments/network_control.toml``: controller x channel, with bounded, decay rate, settling, felt-force RMS
error, channel energy generated, packets sent). ``report.json["network"]`` gets ``"deadband"`` and
``"controllers"``; the figure ``network_deadband.png``; the markdown lines ``markdown(n)``.

Time: the report runs the deadband sweep as shipped (8 points of 4 s) and the controller experiments shortened to
``REPORT_DURATION`` s (20 points); their 20 s targets are those of the shipped files (``testbed run
experiments/network_tdpa.toml``), docs/network.md.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

#: the deadband sweep and the controller experiments, shipped under experiments/
DEADBAND_EXPERIMENT = "network_deadband"
CONTROL_EXPERIMENTS = ("network_tdpa", "network_control")
#: the controller experiments' duration in the report (s; the shipped files run 20 s): the report's added time
REPORT_DURATION = 5.0
#: the published reduction printed beside the curve (a reference, not a target): up to about 90 % fewer packets
PUBLISHED_REDUCTION = 0.9

Run = Callable[[Any, Path], list]


def _label(config: Mapping[str, Any]) -> str:
    """The controller of a run's resolved config, as the table names it."""
    c = config.get("controller") or {"kind": "none"}
    return f"tdpa {c.get('observer', 'two-port')}" if c["kind"] == "tdpa" else c["kind"]


def _channel(delay: Mapping[str, Any]) -> str:
    text = f"{delay['netem']} ({delay.get('order', 'netem')})"
    if delay.get("deadband", "off") != "off":
        text += f" + deadband k = {delay['deadband_k']:g}"
    return text


def deadband_rows(results: list) -> list[dict[str, Any]]:
    """One row per k of the sweep: packets sent and applied, the rate reduction against the same run without the
    deadband, the felt-force error RMS(F - F_ref) / RMS(F_ref) and its largest size (N)."""
    rows = []
    for r in results:
        net = r.summary["network"]
        band = net["deadband"]
        rows.append({"k": band["k"], "floor": band["floor"], "max_interval": band["max_interval"],
                     "packets_sent": net["sent"], "packets_applied": net["applied"],
                     "reference_sent": band["reference_sent"], "rate_reduction": band["packet_reduction"],
                     "force_rel_rms": band["force_rel_rms"], "force_max_abs_diff": band["force_max_abs_diff"],
                     "run": r.name})
    return rows


def controller_rows(results: list) -> list[dict[str, Any]]:
    """One row per run (controller x channel) with the measures of ``control_measures`` (for the loop without a
    controller the same measures from its trace); ``force_rel_rms`` is the felt-force RMS error against the
    delay-free environment's k x (``transparency_force_rel_rms``)."""
    from testbed.execution.control_measures import run_measures

    rows = []
    for r in results:
        m = r.summary.get("control") or run_measures(r.experiment, r.trace)
        net = r.summary["network"]
        rows.append({"controller": _label(r.config), "channel": _channel(r.config["delay"]),
                     "status": r.summary["status"], "bounded": m.get("bounded") and r.summary["status"] == "completed",
                     "decay_rate": m.get("decay_rate"), "settling_time": m.get("settling_time"),
                     "force_rel_rms": m.get("transparency_force_rel_rms"),
                     "energy_generated": m.get("energy_generated"), "packets_sent": net["sent"],
                     "packets_applied": net["applied"], "loss_fraction": net.get("loss_fraction"),
                     "max_drift": m.get("max_drift"), "duration": r.experiment.duration, "run": r.name})
    return rows


def section(out: Path, run: Run, say: Callable[[str], None]) -> dict[str, Any]:
    """Run the deadband sweep and the controller experiments into ``out/runs/<name>`` and return the numbers
    ``report.json["network"]`` gains: ``deadband``, ``controllers`` and how they were run (``deadband_setup``,
    ``controllers_setup``)."""
    from testbed.execution.experiment import load_experiment, shipped_experiment

    exp = load_experiment(shipped_experiment(f"{DEADBAND_EXPERIMENT}.toml"))
    say(f"[network] {DEADBAND_EXPERIMENT} ({len(exp.runs())} run(s), each beside the same run without deadband)")
    band = deadband_rows(run(exp, out / "runs" / DEADBAND_EXPERIMENT))
    first = exp.runs()[0]
    rows = []
    for name in CONTROL_EXPERIMENTS:
        control = load_experiment(shipped_experiment(f"{name}.toml"), [("run.duration", REPORT_DURATION)])
        say(f"[network] {name} ({len(control.runs())} run(s) of {REPORT_DURATION:g} s)")
        rows += controller_rows(run(control, out / "runs" / name))
    return {"deadband": band, "controllers": rows,
            "deadband_setup": {"file": f"experiments/{DEADBAND_EXPERIMENT}.toml", "duration": exp.duration,
                               "input": dict(first.config["input"]), "channel": first.config["delay"]["netem"],
                               "order": first.config["delay"]["order"], "samples": band[0]["reference_sent"] if band
                               else None, "published_reduction": PUBLISHED_REDUCTION},
            "controllers_setup": {"files": [f"experiments/{name}.toml" for name in CONTROL_EXPERIMENTS],
                                  "duration": REPORT_DURATION, "shipped_duration": 20.0}}


#: the figure of this part: file, what it shows
ORDER = (("network_deadband.png", "Under a packet network, the perceptual deadband"),)


def figures(numbers: Mapping[str, Any]) -> dict[str, bytes]:
    """``network_deadband.png``: the packet rate (% of the full stream) against the felt-force error, one point
    per k, with the published reduction as a line."""
    import matplotlib.pyplot as plt

    from testbed.report.figures import _png

    rows = numbers["deadband"]
    if not rows:
        return {}
    fig, ax = plt.subplots(figsize=(6.0, 4.0), layout="constrained")
    err = [100 * (r["force_rel_rms"] or 0.0) for r in rows]
    rate = [100 * (1 - r["rate_reduction"]) for r in rows]
    ax.plot(err, rate, "o-", color="C0", label="deadband, this testbed")
    for r, x, y in zip(rows, err, rate, strict=True):
        ax.annotate(f"k = {r['k']:g}", (x, y), textcoords="offset points", xytext=(5, 4), fontsize="x-small")
    ax.axhline(100 * (1 - PUBLISHED_REDUCTION), color="0.4", ls="--", lw=1.0,
               label="published: up to ~90 % fewer packets (1-DoF studies; a reference)")
    ax.set_xlabel("felt-force error against the run without deadband, RMS (%)")
    ax.set_ylabel("packets sent (% of every sample)")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="x-small", loc="upper right")
    return {"network_deadband.png": _png(fig)}


def caption(file: str, n: Mapping[str, Any]) -> str | None:
    """The caption of this part's figure, None for another file."""
    if file != "network_deadband.png":
        return None
    from testbed.report.markdown import input_text

    s = n["network"]["deadband_setup"]
    return (f"The perceptual deadband's trade-off (`{s['file']}`): one point per Weber fraction k, the packets "
            f"sent as a share of the {s['samples']} samples of the full stream against the felt-force error "
            "RMS(F - F_ref) / RMS(F_ref), F_ref the same run without the deadband (the same channel and seed); "
            f"`{s['channel']}` in {s['order']} order, {input_text(s['input'])}, {s['duration']:g} s. The dashed "
            "line is the published reduction of 1-DoF studies (Hinterseer et al. 2008), a reference and not a "
            "target. At k = 0 the error is that of the channel alone: the packets sent take the channel's draws "
            "in sending order (as netem does), so a different set of packets meets different delays and losses.")


def markdown(n: Mapping[str, Any]) -> list[str]:
    """The report's lines of this part (after the network section's), empty when the numbers lack it."""
    from testbed.report.markdown import _figure, _g, _pct, _table

    w = n.get("network") or {}
    if "deadband" not in w or "controllers" not in w:
        return []
    band = [[_g(r["k"]), _g(r["packets_sent"]), _g(r["packets_applied"]), _pct(r["rate_reduction"]),
             _pct(r["force_rel_rms"]), _g(r["force_max_abs_diff"], 3)] for r in w["deadband"]]
    control = [[r["controller"], f"`{r['channel']}`", _g(r["bounded"]), _g(r["decay_rate"], 3),
                _g(r["settling_time"], 3), _pct(r["force_rel_rms"]), _g(None if r["energy_generated"] is None
                                                                          else 1e3 * r["energy_generated"], 3),
                _g(r["packets_sent"]), _g(None if r["max_drift"] is None else 1e3 * r["max_drift"], 3)]
               for r in w["controllers"]]
    s = w["controllers_setup"]
    return [
        "### The perceptual deadband", "",
        "The sender sends a force sample only when it differs from the last one sent by more than the Weber "
        "fraction k of it (Hinterseer, Steinbach et al.; the data reduction of IEEE 1918.1.1's haptic codecs), with "
        "an absolute floor and a longest interval between packets; the receiver holds (`docs/network.md`).", "",
        *_figure(n, "network_deadband.png"),
        *_table(["k", "packets sent", "applied", "rate reduction", "felt-force error (RMS)", "max |F - F_ref| (N)"],
                band), "",
        f"Published (a reference, not a target): up to about {100 * w['deadband_setup']['published_reduction']:g} % "
        "fewer packets in 1-DoF studies at k of 5 to 20 %.", "",
        "### Controllers under the channel", "",
        f"Every shipped controller on a 1 N step at 0.1 s under packets ({', '.join(f'`{f}`' for f in s['files'])}, "
        f"here {_g(s['duration'])} s each to keep the report short; the files run {_g(s['shipped_duration'])} s). "
        "TDPA's energy counters travel inside the force packets; the TP controller is scheduled by the age of the "
        "held sample. *felt-force error*: RMS(F_felt - k x) / RMS(k x); *energy generated*: the most the channel "
        "gave out beyond what was put in; *drift*: the two-port scheme's lag of the remote contact point.", "",
        *_table(["controller", "channel", "bounded", "decay rate (1/s)", "settling 2 % (s)", "felt-force error",
                 "channel energy generated (mJ)", "packets sent", "max drift (mm)"], control), ""]
