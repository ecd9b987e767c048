"""The ``testbed`` command: a thin layer over the Python API.

Exit codes: 0 success; 1 a check found a deviation (``verify``), or some points of a sweep failed or a run diverged
(``run``: the others are kept, the failures listed); 2 bad input (one line on stderr, no traceback, nothing
half-written); 3 the watchdog stopped a live loop (``live``: too many missed deadlines in a row), 4 its device stopped
answering mid-run; 130 interrupted
(SIGINT); 143 terminated (SIGTERM; ``run`` drops the run in progress, ``probe`` its session, ``live`` zeroes the
force and keeps what it ran); 141 the reader of standard output went away (``| head``), without a traceback.

Start-up is kept short: this module imports only the standard library and ``testbed.errors`` at the top; every
command imports what it needs inside its handler, so ``testbed --help`` and ``testbed <command> --help`` never
load MuJoCo, Rerun, SciPy or Matplotlib (``benchmarks/bench_cli.py`` measures it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from testbed import __version__
from testbed.errors import ConfigError, TestbedError

#: ``testbed verify`` defaults, the same numbers as ``testbed.execution.verify.RTOL`` / ``ATOL`` (importing that
#: module loads MuJoCo; ``tests/test_cli.py`` checks that the two agree)
VERIFY_RTOL = 0.0  # no widening: each series is held to the bound derived from its conditioning
VERIFY_ATOL = 0.0


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, like every other bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    return value


def _params(args):
    from testbed.physics.plant import ImpedanceParams

    return ImpedanceParams(m=args.m, b=args.b, k=args.k)


def _add_params(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--m", type=_float, default=1.0, help="virtual mass, kg (default 1)")
    parser.add_argument("--b", type=_float, default=100.0, help="virtual damping, N s/m (default 100)")
    parser.add_argument("--k", type=_float, default=2000.0, help="environment stiffness, N/m (default 2000)")
    parser.add_argument("--json", action="store_true", help="print JSON")


def _margin(args) -> int:
    from testbed.config.schema import number
    from testbed.physics.plant import delay_margin, stiffness_margin

    if args.experiment is not None:
        return _experiment_margin(args)
    params = _params(args)
    margin = delay_margin(params)
    delay_free = params.k == 0.0  # m s^2 + b s: the delayed term vanishes
    out: dict[str, Any] = {"tau_star": None if delay_free else margin.tau_star,
                           "omega_c": None if delay_free else margin.omega_c, "k_max": None}
    if args.tau is not None:
        number("--tau", args.tau, lo=0.0, unit="s")
        sm = stiffness_margin(params, args.tau)
        out.update(tau=args.tau, k_max=sm.k_max, omega_k=sm.omega)
    if args.json:
        print(json.dumps({key: _json_number(v) for key, v in out.items()}))
        return 0
    if delay_free:
        print("k = 0: the loop m s^2 + b s does not depend on the delay: stable at every delay (tau* none; "
              "marginally: the root s = 0 stays)")
    else:
        print(f"delay margin tau* = {margin.tau_star:.7g} s, crossing frequency omega_c = {margin.omega_c:.9g} rad/s")
    if args.tau is not None:
        print(f"largest stable stiffness at tau = {args.tau:g} s: k_max = {out['k_max']:.7g} N/m (crossing at "
              f"{out['omega_k']:.7g} rad/s)")
    return 0


def _json_number(value):
    """JSON has no inf: an unbounded margin is null."""
    return None if isinstance(value, float) and value == float("inf") else value


def _experiment_margin(args) -> int:
    from testbed.execution.experiment import load_experiment
    from testbed.execution.margins import experiment_margin

    exp = load_experiment(args.experiment, args.set)
    if exp.sweep:
        raise ConfigError(f"{args.experiment}: a sweep; give one point with --set (or pin the swept keys)")
    out = experiment_margin(exp)
    if args.json:
        print(json.dumps({key: _json_number(v) for key, v in out.items()}))
        return 0
    if out["exact"] is None:
        print(f"{exp.name}: {out['reason']}")
        return 0
    delay = f"tau_f = {out['tau_f']:g} s, tau_b = {out['tau']:g} s" if "tau_f" in out else f"tau = {out['tau']:g} s"
    print(f"{exp.name}: {out['loop']}, {delay}")
    what = "round trip margin" if out.get("round_trip") else "delay margin"
    if out["tau_star"] is None:
        reach = out.get("scanned_to")
        print(f"  {what}: none: stable at every delay" + (f" scanned, up to {reach:g} s" if reach else ""))
    else:
        print(f"  {what} tau* = {out['tau_star']:.7g} s" + (" (the run's delay is beyond it)"
                                                              if out.get("beyond_margin") else ""))
    if out.get("k_max") is not None:
        which = "wall stiffness" if out.get("round_trip") else "stiffness"
        print(f"  largest stable {which} at the run's delay: k_max = {out['k_max']:.7g} N/m")
    if out.get("sampled"):
        passive = (f"k_passive = {out['k_passive']:.7g} N/m" if out["k_passive"] is not None
                   else f"k_passive: none ({out['k_passive_reason']})")
        print(f"  {passive}; spectral radius at K: {out['spectral_radius']:.9g} "
              f"({'stable' if out['stable'] else 'UNSTABLE'})")
    return 0


#: the most roots ``testbed roots`` computes: 50 converge within the collocation cap at every delay of the paper's
#: range (checked at 0.001 and 0.07 s); more are refused up front rather than after a minute of collocation
MAX_ROOTS = 50


def _roots(args) -> int:
    from testbed.config.schema import integer, number
    from testbed.physics.plant import impedance_roots

    number("--tau", args.tau, lo=0.0, unit="s")
    integer("--count", args.count, lo=1, hi=MAX_ROOTS)
    roots = impedance_roots(_params(args), args.tau, count=args.count)
    # the rightmost root decides; k = 0 (or tau = 0 with b = 0) leaves a root on the axis: marginal, not stable
    stable = bool(roots[0].real < 0.0)
    if args.json:
        print(json.dumps({"tau": args.tau, "stable": stable,
                          "roots": [[float(r.real), float(r.imag)] for r in roots]}))
    else:
        verdict = "stable" if stable else "unstable"
        print(f"rightmost characteristic roots at tau = {args.tau:g} s (1/s): {verdict} (rightmost real part "
              f"{roots[0].real:+.6g} 1/s)")
        for r in roots:
            print(f"  {r.real:+.10g} {r.imag:+.10g}j")
    return 0


def _bilateral_roots(args) -> int:
    from testbed.config.schema import integer
    from testbed.execution.experiment import load_experiment, require_one_axis
    from testbed.execution.stability import exact_loop
    from testbed.physics.bilateral import loop_stability

    integer("--count", args.count, lo=1, hi=MAX_ROOTS)
    args.experiment = _experiment_file(args.experiment, "bilateral-roots")
    exp = load_experiment(args.experiment, _overrides(args.set))
    require_one_axis(exp, "bilateral-roots")
    where = args.experiment
    if exp.sweep:
        raise ConfigError(f"{where}: a sweep; give one point with --set (or pin the swept keys)")
    if not exp.bilateral:
        raise ConfigError(f"{where}: no bilateral loop ([remote] kind = 'mujoco'); for the spring loop use: "
                          "testbed roots --tau T")
    forward = exp.delay_forward
    if not exp.delay.constant or (forward is not None and not forward.constant):
        raise ConfigError(f"{where}: the roots are those of constant delays: give [delay] and [delay_forward] of "
                          "kind = 'constant' (e.g. --set delay.kind=constant --set delay.value=0.02)")
    tau_b, tau_f = float(exp.delay.hi), float(forward.hi) if forward is not None else 0.0
    result: dict[str, Any] = {"architecture": exp.remote.architecture, "tau_f": tau_f, "tau_b": tau_b}
    loop = exact_loop(exp)
    result["controller"] = loop.controller
    if loop.reason is not None:  # TDPA: no linear loop; its roots are not the uncontrolled loop's
        result.update(exact=None, reason=loop.reason)
        print(json.dumps(result) if args.json else f"{exp.remote.architecture} loop, controller {loop.controller}: "
              f"{loop.reason}")
        return 0
    for case, contact in (("free", False), ("contact", True)):
        result[case] = loop_stability(exp.plant, exp.remote, exp.operator, tau_f, tau_b, contact=contact,
                                      count=args.count, gains=(loop.kx, loop.kv + loop.damping))
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{exp.remote.architecture} loop, {loop.label}, tau_f = {tau_f:g} s, tau_b = {tau_b:g} s: rightmost "
          "roots (1/s)")
    for case, label in (("free", "free space"), ("contact", "in permanent contact")):
        facts = result[case]
        verdict = "stable" if facts["stable"] else "UNSTABLE"
        drift = " (and s = 0: the drift of master and slave together)" if facts["drift_mode"] else ""
        print(f"  {label}: {verdict}{drift}")
        for re_, im in facts["roots"]:
            print(f"    {re_:+.10g} {im:+.10g}j")
    return 0


def _measured_transparency(args) -> int:
    """``testbed transparency RUN.rrd``: Z_t measured from a multisine recording, beside the exact."""
    from testbed.execution.measured_transparency import recording_transparency

    given = [flag for flag, value in (("--set", args.set), ("--omega", args.omega),
                                      ("--architecture", args.architecture),
                                      ("--wave-impedance", args.wave_impedance)) if value]
    if given:
        raise ConfigError(f"{given[0]}: applies to an experiment, not to a recording ({args.experiment}: its "
                          "configuration is the run's)")
    if args.skip_periods is not None and args.skip_periods < 0:
        raise ConfigError(f"--skip-periods = {args.skip_periods}: must be >= 0")
    out = recording_transparency(args.experiment, skip_periods=args.skip_periods,
                                 coarse=args.coarse)
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["summary"]
    print(f"{out['architecture']} ({s['contact']}), round trip {out['round_trip']:g} s, {s['periods']} periods of "
          f"{s['period']:g} s: measured Z_t (N s/m) beside the exact")
    for r in out["frequencies"]:
        print(f"  {r['frequency']:8.4g} Hz  {complex(*r['z_t']):.6g}  exact {complex(*r['z_t_exact']):.6g}  "
              f"error {r['relative_error']:.2e} (sampled exact: {r['relative_error_sampled']:.2e})")
    f, e = s["fit"], s["fit_exact"]
    print(f"  fit over {s['fit_band'][0]:.4g}-{s['fit_band'][1]:.4g} rad/s: mass {f['mass']:.6g} kg, damping "
          f"{f['damping']:.6g} N s/m, stiffness {f['stiffness']:.6g} N/m (exact: {e['mass']:.6g}, {e['damping']:.6g}, "
          f"{e['stiffness']:.6g})")
    return 0


def _transparency(args) -> int:
    from testbed.config.schema import number
    from testbed.execution.experiment import load_experiment
    from testbed.execution.transparency import experiment_transparency

    if str(args.experiment).endswith(".rrd"):
        return _measured_transparency(args)
    if args.coarse is not None:
        raise ConfigError(f"--coarse: applies to a recording (RUN.rrd), not to an experiment ({args.experiment})")
    for value in args.omega or ():
        number("--omega", value, lo=0.0, lo_open=True, unit="rad/s")
    if args.wave_impedance is not None:
        number("--wave-impedance", args.wave_impedance, lo=0.0, lo_open=True, unit="N s/m")
    args.experiment = _experiment_file(args.experiment, "transparency")
    exp = load_experiment(args.experiment, _overrides(args.set))
    out = experiment_transparency(exp, args.omega, architecture=args.architecture,
                                  wave_impedance=args.wave_impedance)
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["summary"]
    print(f"{out['architecture']}, round trip {out['round_trip']:g} s (tau_f {out['tau_f']:g}, tau_b "
          f"{out['tau_b']:g}), master damping {out['master_damping']:g} N s/m; fit over {s['fit_band']} rad/s:")
    for key, label in (("z_t_min", "free space (Z_t,min)"), ("z_t_max", "rigid wall (Z_t,max)"),
                       ("z_t", f"the wall ({out['wall_k']:g} N/m, {out['wall_b']:g} N s/m)")):
        f = {k: "none" if v is None else f"{v:.6g}" for k, v in s[key].items()}
        print(f"  {label}: mass {f['mass']} kg, damping {f['damping']} N s/m, stiffness {f['stiffness']} N/m")
    print(f"  eta_min = {s['eta_min']:.6g} at {s['omega_eta_min']:.6g} rad/s: "
          + ("absolutely stable" if s["absolutely_stable"] else "not absolutely stable" if s["absolutely_stable"]
             is False else "absolute stability undecided") + " on the grid"
          + (f" (first failing condition: {s['first_failing']})" if s.get("first_failing") else ""))
    return 0


def _frontier(args) -> int:
    """``testbed frontier``: the stability-transparency frontier of the bilateral loop, exact."""
    from pathlib import Path

    from testbed.execution.frontier import frontier

    out_dir = Path(args.out) if args.out else None
    if out_dir is not None:
        from testbed.execution.plan import check_destination

        check_destination(out_dir, "--out")
    numbers = frontier(measured=args.measured)
    if out_dir is not None:
        from testbed.report import frontier as report_frontier
        from testbed.store.provenance import write_atomic

        out_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(out_dir / "frontier.json", json.dumps(numbers, indent=1))
        write_atomic(out_dir / report_frontier.FIGURE, report_frontier.figure({"frontier": numbers}))
        write_atomic(out_dir / "frontier.md", "\n".join(report_frontier.markdown({"frontier": numbers})) + "\n")
    if args.json:
        print(json.dumps(numbers))
        return 0
    for p in numbers["points"]:
        k = p["largest_stable_wall_k"]
        print(f"{1e3 * p['round_trip']:5g} ms  {p['architecture']:17s} {p['controller']:8s} coupling "
              f"{p['coupling_k']:7g} N/m: transparency error {p['transparency_error']['max']:8.4g}, felt stiffness "
              f"{p['transparency_error']['stiffness']:8.4g} N/m, largest stable wall "
              + ("not computed" if not p["stability"].startswith(("exact", "measured")) else "unstable" if k is None
                 else f"{k:.5g} N/m") + (" (measured)" if p["stability"].startswith("measured") else ""))
    if out_dir is not None:
        print(f"wrote {out_dir / 'frontier.json'}, {out_dir / 'frontier.md'} and "
              f"{out_dir / 'frontier_transparency.png'}")
    return 0


def _zwidth(args) -> int:
    from pathlib import Path

    from testbed.execution import zwidth
    from testbed.execution.experiment import load_experiment
    from testbed.execution.plan import check_destination
    from testbed.sweep.zwidth import run_maps

    args.experiment = _experiment_file(args.experiment, "zwidth")
    _refuse_other_kind(args.experiment, expected="experiment")
    exp = load_experiment(args.experiment, _overrides(args.set))
    zwidth.check_map_experiment(exp)
    out = Path(args.out)
    check_destination(out, "--out")
    if args.runs is not None:
        maps = zwidth.maps_from_folder(exp, Path(args.runs))
    else:
        runs = out / "runs"
        maps = _pressing_runs("zwidth", exp.name, runs, lambda started, progress: run_maps(
            exp, runs, jobs=args.jobs, backend=args.backend, resume=args.resume, overwrite=args.overwrite,
            on_start=started, progress=progress), f"testbed zwidth {args.experiment} --runs {runs} --out DIR maps "
            "them once complete")
        if isinstance(maps, int):
            return maps
    from testbed.report.zwidth import write_maps

    out.mkdir(parents=True, exist_ok=True)
    for path in write_maps(maps, out, exp.name):
        print(path)
    for line in zwidth.map_lines(maps):
        print(line, file=sys.stderr)
    return 0


def _workspace(args) -> int:
    from pathlib import Path

    from testbed.execution import workspace
    from testbed.execution.experiment import load_experiment
    from testbed.execution.plan import check_destination
    from testbed.sweep.workspace import run_map

    args.experiment = _experiment_file(args.experiment, "workspace")
    _refuse_other_kind(args.experiment, expected="experiment")
    exp = load_experiment(args.experiment, _overrides(args.set))
    spec = workspace.workspace_spec(exp)
    out = Path(args.out)
    check_destination(out, "--out")
    runs = out / "runs"
    print(f"{exp.name}: the exact K_max at {len(spec.poses())} poses x {len(spec.delays)} delays", file=sys.stderr,
          flush=True)

    result = _pressing_runs("workspace", exp.name, runs, lambda started, progress: run_map(
        exp, runs, jobs=args.jobs, backend=args.backend, resume=args.resume, overwrite=args.overwrite,
        on_start=started, progress=progress), "--resume runs the rest")
    if isinstance(result, int):
        return result
    from testbed.report.workspace import write_map

    for path in write_map(result, out, exp.name):
        print(path)
    for line in workspace.map_lines(result):
        print(line, file=sys.stderr)
    return 0


def _pressing_runs(command: str, name: str, runs, start, resume_hint: str):
    """The pressing runs of a map (``testbed zwidth``, ``testbed workspace``) on the sweep engine: ``start(started,
    progress)`` runs them, with a line when they start and one per finished run on stderr; returns its result, or
    the exit code (1: runs failed, kept for --resume; 143: SIGTERM, finished runs kept)."""
    import signal

    from testbed.execution.runner import Terminated
    from testbed.sweep.engine import PointsFailed

    def started(to_run: int, skipped: int, jobs: int, backend: str) -> None:
        how = f"{jobs} job(s)" if backend == "local" else f"Ray{f' ({jobs} CPUs)' if jobs else ''}"
        kept = f", {skipped} finished run(s) kept (--resume)" if skipped else ""
        print(f"running {name}: {to_run} pressing run(s) -> {runs} on {how}{kept}", file=sys.stderr, flush=True)

    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return start(started, lambda i, n, r: print(_run_line(i, n, r), file=sys.stderr, flush=True))
    except PointsFailed as err:
        print(f"testbed {command}: {len(err.failures)} pressing run(s) failed (the others are kept in {runs}; "
              "--resume runs them again):", file=sys.stderr)
        for number, point, why in err.failures:
            print(f"  [{number}] {point}: {why}", file=sys.stderr)
        return 1
    except Terminated:
        print(f"testbed {command}: terminated (SIGTERM): the run in progress was dropped, finished runs are kept in "
              f"{runs} ({resume_hint})", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)


def _pressing_options(p, jobs_default: str, backend_default: str) -> None:
    """A map command's options for its pressing runs on the sweep engine (``testbed zwidth``, ``workspace``)."""
    p.add_argument("--overwrite", action="store_true", help="replace the files of earlier runs of the same names")
    p.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                   help=f"pressing runs at once (the sweep engine; default: {jobs_default})")
    p.add_argument("--backend", choices=("local", "ray"), default=None,
                   help=f"the sweep engine's backend (default: {backend_default})")
    p.add_argument("--resume", action="store_true", help="keep the runs already in DIR/runs with the same "
                                                         "configuration and run the rest")


def _on_sigterm(signum, frame):
    """SIGTERM (what ``timeout`` and schedulers send): the run in progress stops at its next block and is
    dropped, like Ctrl-C."""
    from testbed.execution.runner import request_stop

    request_stop()


def _experiment_file(name: str, command: str) -> str:
    """The experiment a command line names: the file in the current folder, else a shipped one of that name
    (with or without ``.toml``; said on stderr)."""
    from testbed.config.load import find_experiment

    path, shipped = find_experiment(name)
    if shipped:
        print(f"testbed {command}: no {name} in this folder: the shipped {path.name} ({path})", file=sys.stderr)
    return str(path)


def _overrides(items: Sequence[str]) -> list:
    """``--set`` items, a relative path among them taken from the current folder (``command_line_overrides``; a
    netem line's ``distribution PATH`` too, ``netem.resolve_paths``)."""
    from pathlib import Path

    from testbed.config.load import command_line_overrides

    out = command_line_overrides(items)
    if any(key.endswith(".netem") and isinstance(value, str) for key, value in out):
        from testbed.network.netem import resolve_paths

        out = [(key, resolve_paths(value, Path.cwd()) if key.endswith(".netem") and isinstance(value, str)
                else value) for key, value in out]
    return out


def _loss_warnings(planned) -> list[str]:
    """One line per netem channel of the runs whose real loss differs from the rate written by more than a
    factor of 2 (``Netem.loss_warning``)."""
    seen: dict[str, str | None] = {}
    for r in planned.runs:
        for delay in (r.experiment.delay, r.experiment.delay_forward):
            channel = getattr(delay, "channel", None) if getattr(delay, "network", False) else None
            if channel is None:
                continue
            netem = channel().netem
            if netem.text not in seen:
                seen[netem.text] = netem.loss_warning()
    return [line for line in seen.values() if line]


def _experiments(args) -> int:
    from testbed.config.load import shipped_experiments

    rows = shipped_experiments()
    if args.json:
        print(json.dumps([{"name": n, "kind": k, "description": d} for n, k, d in rows]))
        return 0
    width = max((len(n) for n, _, _ in rows), default=4)
    for name, kind, description in rows:
        print(f"{name:<{width}}  {kind:<10}  {description}")
    print("testbed run NAME runs an experiment or sweep, testbed transform NAME --out DIR a transform, testbed design "
          "NAME --out DIR a design (a file of that name in this folder comes first)", file=sys.stderr)
    return 0


def _run_line(i: int, n: int, result) -> str:
    s = result.summary
    bits = [f"[{i}/{n}] {result.name}: {_verdict(s)}"]
    step = s.get("step") or {}
    if step.get("overshoot_percent") is not None:
        bits.append(f"overshoot {step['overshoot_percent']:.1f} %, settling {step['settling_time']:.3f} s")
    elif step.get("undefined_reason"):
        bits.append(f"step metrics undefined ({step['undefined_reason']})")
    sur = s.get("surrogate") or {}
    if sur.get("max_abs_error") is not None:
        bits.append(f"surrogate max error {sur['max_abs_error']:.3g} m")
    if sur.get("stop_reason"):
        bits.append(sur["stop_reason"])
    if s.get("stop_reason") and s["stop_reason"] not in ", ".join(bits):  # said once
        bits.append(s["stop_reason"])
    network = s.get("network") or {}
    configured, effective = network.get("configured_loss"), network.get("effective_loss")
    if configured:  # a lossy channel: what was lost, and what netem's generator loses when it is not the rate written
        real = (f" (netem's generator loses {effective:.3g}, not the {configured:.3g} written)"
                if effective is not None and not configured / 2 <= effective <= 2 * configured else "")
        bits.append(f"lost {network['lost']} of {network['sent']} packets{real}")
    return ", ".join(bits)


def _verdict(summary: dict) -> str:
    """The console's word for a run: stable / unstable / undecided with its decay rate or reason
    (``runner.run_verdict``); a failed run (the sweep engine's) says failed."""
    verdict = summary.get("verdict")
    if summary.get("status") == "failed" or verdict is None:
        return str(summary.get("status"))
    rate = verdict.get("decay_rate")
    on = " of the contact force" if verdict.get("judged_on") == "f_contact" else ""
    if verdict["class"] != "undecided" and rate is not None:
        return f"{verdict['class']} (decay rate{on} {rate:+.3g} 1/s)"
    return f"{verdict['class']} ({verdict['reason']}" + (f", decay rate{on} {rate:+.3g} 1/s)" if rate is not None
                                                          else ")")


def _run(args) -> int:
    import signal
    from pathlib import Path

    if (args.jobs or 1) > 1 and args.backend != "ray" and not args.plan:
        from testbed.sweep.local import start_workers

        start_workers()  # the pool's forkserver imports the testbed while this process loads and plans
    from testbed.execution.experiment import load_experiment
    from testbed.execution.plan import plan
    from testbed.execution.runner import Terminated, sweep_table
    from testbed.sweep.engine import PointsFailed, rows, run, spread_path

    args.experiment = _experiment_file(args.experiment, "run")
    _refuse_other_kind(args.experiment, expected="experiment")
    exp = load_experiment(args.experiment, _overrides(args.set))
    out = Path(args.out) if args.out else Path(exp.output.dir) / exp.name
    planned = plan(exp, out, overwrite=args.overwrite or args.resume, where="--out" if args.out else "output.dir")
    if args.plan:
        print(planned)
        return 0
    for line in (*planned.warnings(), *_loss_warnings(planned)):  # e.g. a model unstable where the delay goes
        print(f"testbed run: warning: {line}", file=sys.stderr)
    if "workspace" in exp.config:  # a map's file: its [workspace] grid is testbed workspace's, not this run's
        print(f"testbed run: warning: [workspace] is read by `testbed workspace {args.experiment} --out DIR`; this "
              "runs the file's single base run at its [device] pose", file=sys.stderr)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    bar = _Bar()

    def started(to_run: int, skipped: int, jobs: int, backend: str) -> None:
        how = f"{jobs} job(s)" if backend == "local" else f"Ray{f' ({jobs} CPUs)' if jobs else ''}"
        kept = f", {skipped} finished run(s) kept (--resume)" if skipped else ""
        print(f"running {exp.name}: {to_run} run(s) -> {out} on {how}{kept}", file=sys.stderr, flush=True)

    def progress(i: int, n: int, result) -> None:
        if bar.live and n > 1:  # a bar over points on a terminal, the failed ones said as they fail
            if result.summary["status"] == "failed":
                bar.write(_run_line(i, n, result))
            bar("points", i, n)
        else:
            print(_run_line(i, n, result), file=sys.stderr, flush=True)

    failed = None
    try:
        try:
            results = run(planned, progress=progress, build_progress=bar, jobs=args.jobs, backend=args.backend,
                          resume=args.resume, load_traces=False, on_start=started)
        except PointsFailed as err:
            failed, results = err, err.results
    except Terminated:
        print("testbed run: terminated (SIGTERM): the run in progress was dropped, finished runs are kept",
              file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)
    for result in results:
        print(result.recording or result.json_path)
    if planned.summary_csv is not None and results:
        print(planned.summary_csv)
        if "replicate" in planned.sweep_keys:
            print(spread_path(planned))
        table = rows(planned, results)
        print(sweep_table(table), file=sys.stderr)
        if any("rate_reduction" in row for row in table):  # a deadband's sweep: the literature beside it
            from testbed.network.deadband import PUBLISHED

            print(PUBLISHED, file=sys.stderr)
    if exp.stability is not None and planned.summary_csv is not None and results:
        from testbed.report.stability import write_maps

        for line in write_maps(planned, results):
            print(line)
    if failed is not None:
        print(f"testbed run: {len(failed.failures)} of {len(planned.runs)} run(s) failed (the others are kept; "
              "--resume runs them again):", file=sys.stderr)
        for number, name, why in failed.failures:
            print(f"  [{number}] {name}: {why}", file=sys.stderr)
        return 1
    reset = [r.name for r in results if r.summary.get("status") == "diverged"]
    if reset:  # MuJoCo reset the simulation: its numbers past that point are not physics, never a success
        print(f"testbed run: {len(reset)} of {len(results)} run(s) diverged: MuJoCo reset the simulation "
              f"({', '.join(reset[:3])}{', ...' if len(reset) > 3 else ''}; the summary's stop_reason says why)",
              file=sys.stderr)
        return 1
    return 0


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive number of jobs (points run at once)")
    return value


def _refuse_other_kind(path: str, *, expected: str, raw: dict | None = None) -> None:
    """A transform configuration given to ``run`` (or an experiment given to ``transform``): one line that names
    the command the file is for. Files that cannot be read are left to the loader, which says why; ``raw``: the
    file's table, when the caller has read it already."""
    from testbed.config.load import read_toml

    if raw is None:
        try:
            raw = read_toml(path)
        except ConfigError:
            return
    is_transform = isinstance(raw.get("transform"), dict)
    if expected == "experiment" and is_transform:
        raise ConfigError(f"{path}: a transform configuration (it has a [transform] table), not an experiment; "
                          f"build its TP model with: testbed transform {path} --out DIR")
    if expected == "transform" and not is_transform and any(k in raw for k in ("input", "delay", "run")):
        raise ConfigError(f"{path}: an experiment (it has no [transform] table), not a transform configuration; "
                          f"run it with: testbed run {path}")


class _Bar:
    """``bar(stage, done, total)``: a tqdm bar per stage on stderr when it is a terminal (count, rate, time left);
    silent otherwise, where the callers say each finished point in a line. tqdm is imported at the first update
    (``testbed --help`` loads the standard library only)."""

    def __init__(self) -> None:
        self.live = sys.stderr.isatty()
        self.bar: Any = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.live:
            return
        from tqdm import tqdm

        if self.bar is None or self.bar.desc != stage:
            if self.bar is not None:  # a stage left unfinished stays on screen as it stood
                self.bar.close()
            self.bar = tqdm(desc=stage, total=total, file=sys.stderr, dynamic_ncols=True)
        self.bar.total = total  # a stage may learn its total as it goes
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.bar.close()
            self.bar = None

    def write(self, line: str) -> None:
        """A line above the bar (the bar is drawn again below it)."""
        from tqdm import tqdm

        tqdm.write(line, file=sys.stderr)


def _transform(args) -> int:
    from importlib import import_module
    from pathlib import Path

    from testbed.config.load import apply_overrides, read_toml, shipped_experiment
    from testbed.tp.transform import DEFAULT_FILE, check_folder, config_from_mapping

    if args.config:
        args.config = _experiment_file(args.config, "transform")
    path = Path(args.config) if args.config else shipped_experiment(DEFAULT_FILE)
    raw = read_toml(path)  # read once: the kind check and the config are made from the same table
    if args.config:
        _refuse_other_kind(args.config, expected="transform", raw=raw)
    apply_overrides(raw, args.set)
    config = config_from_mapping(raw, str(path))  # any kind; refuses what the work would only find later
    kind = config.transformation
    out = check_folder(Path(args.out), "--out", kind.files)  # before the work, not after it
    bar = _Bar()
    if bar.live:
        print(f"transforming {config.name} (kind {config.kind}): {kind.outline(config)} -> {out}", file=sys.stderr,
              flush=True)
    result = kind.build(config, progress=bar)
    pngs = {}
    if args.figures and kind.figures:  # drawn by the report stage, before anything is written
        module, _, function = kind.figures.partition(":")
        pngs = getattr(import_module(module), function)(result)
    written = kind.write(result, out, pngs=pngs)
    line = kind.describe(result)
    if line:
        print(line, file=sys.stderr)
    for path in written:
        print(path)
    return 0


def _design(args) -> int:
    from testbed.control.design import design_file

    args.config = _experiment_file(args.config, "design")
    controller, out = design_file(args.config, args.out, _overrides(args.set))
    md = controller.metadata
    cert, ver, g = md["certificate"], md["verification"], md["physical_gains"]
    print(f"certified decay alpha = {cert['alpha']:.4g} 1/s on the TP model ({cert['status']}, lmi residual "
          f"{cert['lmi_residual']:.2e}); exact closed loop at {ver['delays_checked']} delays in "
          f"[{ver['tau_range'][0]:g}, {ver['tau_range'][1]:g}] s: max spectral abscissa {ver['max_abscissa']:.4g} "
          f"1/s at {ver['max_abscissa_at']:g} s (open loop {ver['open_loop_max_abscissa']:.4g}); K_x in "
          f"[{g['kx'][0]:.4g}, {g['kx'][1]:.4g}] N/m, K_v in [{g['kv'][0]:.4g}, {g['kv'][1]:.4g}] N s/m",
          file=sys.stderr)
    print(out / "controller.npz")
    if not ver["stable"] or not ver.get("meets_target", True):
        print(f"design {args.config}: the exact closed loop misses its target (max abscissa "
              f"{ver['max_abscissa']:.4g} 1/s, target {ver.get('target')})", file=sys.stderr)
        return 1
    return 0


def _certify(args) -> int:
    import json

    from testbed.control.certificate import certify_design

    rate = args.rate_bound if args.rate_bound == "unbounded" else _float(args.rate_bound)
    out = certify_design(args.design, args.tau_lo, args.tau_hi, rate_bound=rate, epsilon=args.epsilon,
                         inequality=args.inequality, summary=args.summary, out=args.out)
    print(f"network certificate of {args.design}: {out['status']} for every delay signal in "
          f"[{out['tau_lo']:g}, {out['tau_hi']:g}] s with rate <= {out['rate_bound']} (|tau_hat - tau| <= "
          f"{out['epsilon']:g} s)" + (f", decay {out['alpha']:.3g} 1/s" if out.get("alpha") else ""), file=sys.stderr)
    if args.device is not None:  # the device under the worst sawtooths inside the range (certificate_check)
        from testbed.execution.certificate_check import device_checks

        out["device"] = device_checks(args.design, out["tau_lo"], out["tau_hi"], duration=args.device)
        for row in out["device"]:
            print(f"  device, {row['signal']}: bounded {row['bounded']}, decay rate {row['decay_rate']:.3g} 1/s, "
                  f"in class {row['in_class']}", file=sys.stderr)
        if args.out is not None:
            from testbed.store.provenance import write_json

            write_json(args.out, out)
    if args.out is None:
        print(json.dumps(out, indent=2, sort_keys=True))
    else:
        print(args.out)
    return 0 if out["status"] == "certified" else 1


def _report(args) -> int:
    import time

    from testbed.report.job import build

    start = time.perf_counter()
    numbers = build(args.out, progress=_Bar())
    ratios = [row["max_ratio"] for row in numbers["table2"] if row["max_ratio"] is not None]
    worst = f" (Table 2 max errors at most {max(ratios):.3f} x the paper's)" if ratios else ""
    print(f"report written to {args.out}/report.md in {time.perf_counter() - start:.1f} s{worst}", file=sys.stderr)
    print(f"{args.out}/report.md")
    return 0


def _plot(args) -> int:
    from testbed.report.plot import plot_recording

    for path in plot_recording(args.recording, args.out):
        print(path)
    return 0


def _verify(args) -> int:
    from testbed.execution.verify import verify

    result = verify(args.recording, rtol=args.rtol, atol=args.atol)
    width = max((len(d.key) for d in result.deviations), default=14)
    for d in result.deviations:
        if d.note.startswith("not compared"):
            print(f"{d.key:<{width}} {d.note}")
            continue
        where = f" at t = {d.at_time:.3f} s" if d.at_time is not None and d.max_abs > 0 else ""
        status = "ok" if d.ok else "DEVIATES"
        print(f"{d.key:<{width}} max |re-run - recorded| = {d.max_abs:.3g}{where} (bound {d.bound:.3g})  {status}"
              + (f" ({d.note})" if d.note else ""))
    if result.model_note:
        print(f"note: {result.model_note}")
    verdict = "matches" if result.ok else "deviates from"
    widened = f" (bounds widened by rtol {args.rtol:g}, atol {args.atol:g})" if args.rtol or args.atol else ""
    print(f"{result.name}: the re-run {verdict} the recording within each series' derived bound{widened}",
          file=sys.stderr)
    return 0 if result.ok else 1


def _probe(args) -> int:
    """``testbed probe --listen PORT`` (the echo side) or ``testbed probe HOST:PORT`` (the sender); SIGINT and
    SIGTERM stop either cleanly: the listener with its summary (exit 0), the sender dropping its session with
    nothing written (130 / 143)."""
    import signal
    import threading

    from testbed.network import probe

    if (args.peer is None) == (args.listen is None):
        raise ConfigError("give either HOST:PORT (the sender) or --listen PORT (the echo side)")
    if args.peer is not None and args.host is not None:
        raise ConfigError("--host is the listener's local address; the sender takes the host in HOST:PORT")
    if args.listen is not None and args.out is not None:
        raise ConfigError("--out is the sender's: the listener only echoes, the sender writes the trace")
    stop, caught = threading.Event(), []

    def on_signal(signum, frame):
        caught.append(signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if args.listen is not None:
            with probe.Listener(args.listen, args.host or probe.LOOPBACK) as listener:
                until = " until Ctrl-C" if args.duration is None else f" for {args.duration:g} s"
                print(f"testbed probe: listening on UDP {listener.address}{until}", file=sys.stderr, flush=True)
                stats = listener.serve(args.duration, stop)
            print(f"testbed probe: echoed {stats.echoed} probe packets of {stats.sessions} session(s) in "
                  f"{stats.seconds:.1f} s ({stats.ignored} other datagrams ignored)", file=sys.stderr)
            return 0
        try:
            duration = 10.0 if args.duration is None else args.duration
            result = probe.run(args.peer, rate=args.rate, duration=duration, size=args.size,
                               timeout=args.timeout, drift=not args.no_drift, out=args.out, direction=args.direction,
                               overwrite=args.overwrite, spin=args.spin, stop=stop,
                               started=lambda line: print(f"testbed probe: {line}", file=sys.stderr, flush=True))
        except probe.Stopped:
            name = "SIGTERM" if caught and caught[-1] == signal.SIGTERM else "SIGINT"
            print(f"testbed probe: interrupted ({name}): the session was dropped, nothing written", file=sys.stderr)
            return 143 if name == "SIGTERM" else 130
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    n = result.summary()
    us = 1e6
    print(f"testbed probe {n['peer']}: {n['sent']} packets at {n['achieved_rate']:.1f} /s (requested "
          f"{n['rate']:g}); round trip min {n['rtt_min'] * us:.1f} us, median {(n['rtt_median'] or 0) * us:.1f} us; "
          f"forward delay median {(n['forward_delay_median'] or 0) * us:.1f} us (bias up to "
          f"{n['bias_bound'] * us:.1f} us); lost {n['lost_forward']} forward, {n['lost_return']} return, "
          f"{n['lost_unknown']} either; duplicates {n['duplicates_forward']} / {n['duplicates_return']}; "
          f"reordered {n['reordered_forward']} / {n['reordered_return']}; clock offset {n['offset']:.6f} s, "
          f"drift {n['drift_ppm']:+.2f} ppm", file=sys.stderr)
    if args.out:
        print(args.out)
    return 0


def _live(args) -> int:
    """``testbed live EXP``: the experiment live (the device loop here at the wall-clock servo rate, the remote side
    in a process started here, at ``--remote HOST:PORT``, or ``--serve PORT`` being that remote side)."""
    from testbed.execution.experiment import load_experiment
    from testbed.live import loop, remote
    from testbed.network.probe import parse_peer

    if args.serve is not None and (args.remote is not None or args.view or args.device is not None):
        raise ConfigError("--serve is the remote side: --remote, --device and --view are the device side's")
    args.experiment = _experiment_file(args.experiment, "live")
    exp = load_experiment(args.experiment, _overrides(args.set))
    if exp.sweep:
        raise ConfigError(f"{args.experiment}: a sweep; give one point with --set (or pin the swept keys)")
    if args.serve is not None:
        return _live_serve(args, exp, remote)
    peer = parse_peer(args.remote) if args.remote is not None else None
    device = parse_peer(args.device) if args.device is not None else None
    result = loop.run_live(exp, duration=args.duration, remote=peer, out=args.out, view=args.view,
                           device_address=device,
                           started=lambda line: print(f"testbed live: {line}", file=sys.stderr, flush=True))
    s = result.summary["live"]
    us = 1e6
    print(f"testbed live {result.name}: {result.summary['samples']} ticks at {1 / s['period_s']:g} Hz; lateness "
          f"p50 {s['lateness_p50_s'] * us:.1f} us, p99 {s['lateness_p99_s'] * us:.1f} us, max "
          f"{s['lateness_max_s'] * us:.1f} us; missed {s['missed']}, stale {s['stale_ticks']}"
          + (f"; stopped: {s['stopped']}" if s["stopped"] else ""), file=sys.stderr)
    for path in result.files.values():
        print(path)
    return result.status


def _live_serve(args, exp, remote) -> int:
    """``testbed live EXP --serve PORT``: the remote side for devices elsewhere, one session after another, until
    SIGINT / SIGTERM (exit 0)."""
    import signal

    from testbed.live.loop import check_live

    check_live(exp)  # what the device side would refuse is not served either
    law = remote.environment_law(exp.environment, exp.plant)
    sock = remote.bind(args.serve, args.host or "127.0.0.1")
    caught: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum))
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"testbed live: the remote side of {exp.name} on UDP {args.host or '127.0.0.1'}:"
              f"{sock.getsockname()[1]} until Ctrl-C", file=sys.stderr, flush=True)
        sessions = 0
        while not caught:
            if remote.serve_session(sock, law, profile=exp.delay, stop=lambda: bool(caught)) is not None:
                sessions += 1
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        sock.close()
    print(f"testbed live: served {sessions} session(s)", file=sys.stderr)
    return 0


def _schema(args) -> int:
    """``testbed schema [--json] [--kind experiment|transform]``: the file's JSON Schema, or its key reference."""
    if args.json:
        from testbed.config import jsonschema

        print(json.dumps(jsonschema.document(args.kind), indent=2))
    else:
        from testbed.config import reference, schema

        print(reference.markdown((schema.EXPERIMENT if args.kind == "experiment" else schema.TRANSFORM,)), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="testbed", description="A MuJoCo haptic testbed for force feedback under network delay: "
                     "the extended TP model transformation of the paper, run headless, recorded to Rerun.",
                     epilog="Start with: testbed report --out report (the paper's validation, headless). "
                            "Each command has its own --help.")
    parser.add_argument("--version", action="version", version=f"testbed {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    p = sub.add_parser("run", help="run an experiment headless; writes <run>.rrd and <run>.json per run")
    p.add_argument("experiment", help="experiment TOML file, or the name of a shipped one (testbed experiments)")
    p.add_argument("--out", help="output directory (default: the experiment's output.dir / name)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set delay.value=0.03 (value read as TOML; a swept key is then pinned); "
                        "--set 'sweep.delay.value=[0.01, 0.02]' sets a sweep")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files of earlier runs of the same names (refused without it)")
    p.add_argument("--plan", action="store_true",
                   help="print what each run will do (physics, TP model built or cached, cost, files) and stop")
    p.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                   help="points run at once (default: [sweep] jobs, else all cores; one process for a short sweep)")
    p.add_argument("--backend", choices=("local", "ray"), default=None,
                   help="local: a process pool (default); ray: Ray tasks on RAY_ADDRESS's cluster or a local Ray "
                        "(pip install 'testbed[ray]')")
    p.add_argument("--resume", action="store_true",
                   help="keep the runs already in the folder with the same configuration and run the rest "
                        "(refused, naming the key, if the folder holds another configuration)")
    p.set_defaults(handler=_run)

    p = sub.add_parser("experiments", help="list the shipped experiments (testbed run NAME runs one)",
                       description="List the experiments, transform and design files shipped with the package, each "
                                   "with its kind and description. Any command taking such a file finds a shipped one "
                                   "by name (with or without .toml) when no file of that name is in the current "
                                   "folder, and says on stderr which it took.")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_experiments)

    p = sub.add_parser("margin", help="delay margin tau* and the largest stable stiffness k_max of a loop",
                       description="The impedance loop's analytic delay margin tau* for --k, and with --tau the "
                                   "largest stable stiffness k_max at that delay; or, given an experiment file, "
                                   "the margins of that experiment's loop (its controller, its delay). --json: "
                                   "keys tau_star, omega_c, k_max (null where there is none).")
    p.add_argument("experiment", nargs="?", default=None, help="experiment TOML file (optional)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a key of EXPERIMENT")
    p.add_argument("--tau", type=_float, default=None, help="delay, s: also k_max at this delay")
    _add_params(p)
    p.set_defaults(handler=_margin)

    p = sub.add_parser("roots", help="rightmost characteristic roots of the delayed loop")
    p.add_argument("--tau", type=_float, required=True, help="delay, s")
    p.add_argument("--count", type=int, default=6, help=f"number of roots, 1 to {MAX_ROOTS} (default 6)")
    _add_params(p)
    p.set_defaults(handler=_roots)

    p = sub.add_parser("bilateral-roots", help="rightmost roots of an experiment's bilateral loop (both channels)",
                       description="Rightmost characteristic roots of the bilateral loop of an experiment with "
                                   "[remote] kind = 'mujoco', at its constant delays, in free space and in permanent "
                                   "contact (docs/bilateral.md).")
    p.add_argument("experiment", help="experiment TOML file with [remote] kind = 'mujoco'")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set remote.architecture=position-position")
    p.add_argument("--count", type=int, default=6, help=f"number of roots, 1 to {MAX_ROOTS} (default 6)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_bilateral_roots)

    p = sub.add_parser("transparency", help="the impedance the operator feels through a bilateral loop, exact",
                       description="The two-port of an experiment's bilateral loop as a hybrid matrix at its constant "
                                   "delays: the felt impedance Z_t against its wall, in free space (Z_t,min) and "
                                   "against a rigid wall (Z_t,max), and Llewellyn's eta, per angular frequency "
                                   "(docs/transparency.md).")
    p.add_argument("experiment", help="experiment TOML file with [remote] kind = 'mujoco', or a recording RUN.rrd "
                                      "of a run with a multisine input: Z_t measured beside the exact")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set remote.architecture=position-position")
    p.add_argument("--omega", type=_float, nargs="+", default=None, metavar="W",
                   help="angular frequencies, rad/s (default: 10 a decade from 0.1 rad/s to 10 / T_remote)")
    p.add_argument("--architecture", choices=("position-force", "position-position", "four-channel", "wave"),
                   default=None, help="the experiment's (default), or the four-channel or wave formulas")
    p.add_argument("--wave-impedance", type=_float, default=None, metavar="B",
                   help="the wave impedance b, N s/m (--architecture wave; default remote.wave_b for a wave "
                   "experiment, else remote.coupling_b)")
    p.add_argument("--skip-periods", type=int, default=None, metavar="N",
                   help="a recording: whole multisine periods left out at the start (default: until the loop's "
                        "rightmost root has decayed by 1e-6)")
    p.add_argument("--coarse", default=None, metavar="RUN.rrd",
                   help="a recording: the same run at half its device.substeps; Z_t extrapolated to a zero physics "
                        "step, 2 Z(h/2) - Z(h) (the four-channel loop is first order in the step)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_transparency)

    p = sub.add_parser("frontier", help="the stability-transparency frontier of the bilateral loop, exact",
                       description="Per round trip (10, 20, 40, 100 ms), architecture and controller, the coupling "
                                   "stiffness swept: the transparency error against a 1 kN/m wall over the operator's "
                                   "band beside the largest stable wall stiffness (docs/transparency.md, \"The "
                                   "frontier\").")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="also write DIR/frontier.json, its table DIR/frontier.md and its figure")
    p.add_argument("--measured", action="store_true",
                   help="also TDPA and the simulated wave loop, their largest stable wall measured by pressing runs "
                        "(about a minute)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_frontier)

    p = sub.add_parser("zwidth", help="Z-width maps of a bilateral sweep: measured on the device, beside the exact",
                       description="Run a sweep of pressing runs over remote.wall_k x remote.wall_b (e.g. the shipped "
                                   "experiments/zwidth_position_force.toml), classify each by the decay of its "
                                   "contact force, compute the exact class of each cell from the characteristic "
                                   "roots, and write DIR/<name>_zwidth.json and one PNG per architecture; prints the "
                                   "agreement away from the boundary (docs/bilateral.md, \"Z-width maps\"). A "
                                   "virtual wall on the sampled device swept over environment.k x environment.damping "
                                   "is mapped per servo rate and delay against the spectral radius of its sampled "
                                   "loop (docs/sampled.md, \"The sampled Z-width\").")
    p.add_argument("experiment", help="a Z-width experiment TOML file ([remote] kind = 'mujoco', a sweep over "
                                      "remote.wall_k and remote.wall_b, constant delays; or [environment] kind = "
                                      "'virtual_wall', a sweep over environment.k and environment.damping)")
    p.add_argument("--out", required=True, help="output directory: the maps, and the runs under DIR/runs")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set 'sweep.delay.value=[0.015]'")
    p.add_argument("--runs", metavar="DIR", help="map a sweep already run into DIR (testbed run EXP --out DIR) instead "
                                                "of running it")
    _pressing_options(p, "[sweep] jobs, else all cores", "[sweep] backend, else local")
    p.set_defaults(handler=_zwidth)

    p = sub.add_parser("workspace", help="the PHANToM's largest stable spring across its workspace: exact, beside "
                                         "measured pressing runs",
                       description="Compute the exact K_max of the PHANToM's loop linearized at every pose of the "
                                   "[workspace] grid per delay (e.g. the shipped experiments/workspace_phantom.toml), "
                                   "run a pressing run per pose, delay and factor of K_max on the sweep engine, "
                                   "classify each by the decay of its spring force, and write DIR/<name>_workspace."
                                   "json, .csv and .png; prints the agreement away from the boundary (docs/devices.md, "
                                   "\"Stability across the workspace\").")
    p.add_argument("experiment", help="a workspace-map experiment TOML file (device.model = 'phantom_premium_1_5', "
                                      "the spring, a step, a constant delay, a [workspace] table)")
    p.add_argument("--out", required=True, help="output directory: the map, and the runs under DIR/runs")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set 'workspace.delays=[0.01]'")
    _pressing_options(p, "all cores, or one for a short map", "local")
    p.set_defaults(handler=_workspace)

    p = sub.add_parser("transform", help="extended TP model transformation of the device's delayed loop")
    p.add_argument("config", nargs="?", help="transform TOML file (default: the shipped paper_transform.toml)")
    p.add_argument("--out", required=True, help="output directory for tpmodel.npz, tpmodel.json and figures")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set transform.keep=2")
    p.add_argument("--figures", action="store_true", help="also write PNG figures (Figs. 5, 6, 7, singular values)")
    p.set_defaults(handler=_transform)

    p = sub.add_parser("design", help="LMI design of a delay-scheduled controller on the TP model, verified exactly")
    p.add_argument("config", help="design TOML file (e.g. the shipped experiments/tp_design.toml)")
    p.add_argument("--out", required=True, help="output directory for controller.npz and controller.json")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set design.alpha=2")
    p.set_defaults(handler=_design)

    p = sub.add_parser("certify", help="certify a design for every delay signal in a range with rate <= 1 (packets)",
                       description="Prove the designed controller's exact delayed closed loop stable for every delay "
                                   "signal tau(t) in [tau_lo, tau_hi] with tau' <= 1 (the age of a held packet), "
                                   "by Lyapunov-Krasovskii LMIs (docs/control.md). Exit 0 certified, 1 not, 2 bad "
                                   "input. Prints the certificate as JSON (or writes it to --out).")
    p.add_argument("design", help="a design directory (controller.npz + controller.json, from testbed design)")
    p.add_argument("--tau-lo", type=_float, default=None, help="smallest delay, s (default: the design's domain)")
    p.add_argument("--tau-hi", type=_float, default=None, help="largest delay, s (default: the design's domain)")
    p.add_argument("--rate-bound", default="1", help="the delay's rate bound: 1 (default) or 'unbounded'")
    p.add_argument("--epsilon", type=_float, default=None,
                   help="bound on the scheduling error |tau_hat - tau|, s (default 0.002: the timestamp estimator)")
    p.add_argument("--inequality", default="wirtinger", help="integral inequality: wirtinger (default) or jensen")
    p.add_argument("--summary", action="store_true",
                   help="also the largest certified tau_hi (bisection), the decay rate and the constant-delay margin")
    p.add_argument("--device", type=_float, default=None, metavar="SECONDS",
                   help="also run the design on the device under the worst sawtooth delays inside the range "
                        "(1 N step, runs of SECONDS, e.g. 20): bounded and decay rate per signal")
    p.add_argument("--out", default=None, help="write the certificate JSON to this file (atomically)")
    p.set_defaults(handler=_certify)

    p = sub.add_parser("report", help="the main job: build the TP model, run every paper experiment, write the report",
                       description="Build (or reuse from the cache) the paper's TP model, run every paper experiment "
                                   "headless and write DIR/report.md, DIR/report.json, the figures and every run's "
                                   "recording. A progress bar shows on a terminal.")
    p.add_argument("--out", default="report", help="output directory (default: report)")
    p.set_defaults(handler=_report)

    p = sub.add_parser("verify", help="re-run the scenario stored in a recording and compare trace by trace")
    p.add_argument("recording", help="a .rrd written by testbed run or report")
    p.add_argument("--rtol", type=_float, default=VERIFY_RTOL,
                   help=f"widen every series' derived bound by rtol |recorded| (default {VERIFY_RTOL:g})")
    p.add_argument("--atol", type=_float, default=VERIFY_ATOL,
                   help=f"widen every series' derived bound by atol, series units (default {VERIFY_ATOL:g})")
    p.set_defaults(handler=_verify)

    p = sub.add_parser("plot", help="PNG figures of a recording, without a display",
                       description="Draw PNGs of any testbed recording from the recording alone: positions (device "
                                   "and surrogate), error device - surrogate, forces, the delay and its estimate, "
                                   "the TP weights. Needs no display and no viewer.")
    p.add_argument("recording", help="a .rrd written by testbed run or report")
    p.add_argument("--out", required=True, help="output directory for the PNGs")
    p.set_defaults(handler=_plot)

    p = sub.add_parser("probe", help="measure a network path with UDP echoes; write the trace CSV that "
                                     "delay.kind = \"trace\" replays",
                       description="Measure the path between two hosts: run `testbed probe --listen PORT` on one, "
                                   "`testbed probe HOST:PORT --out trace.csv` on the other. One-way delays come "
                                   "from NTP's four timestamps of each exchange, with one clock offset and drift "
                                   "per session (wrong by half the path asymmetry: docs/probe.md).")
    p.add_argument("peer", nargs="?", metavar="HOST:PORT", help="the listener to probe ([v6-address]:PORT for IPv6)")
    p.add_argument("--listen", type=int, metavar="PORT", help="be the echo side on this UDP port (0: a free one)")
    p.add_argument("--host", help="with --listen: the local address to listen on (default 127.0.0.1, the loopback: "
                                  "only this machine reaches it; 0.0.0.0 every IPv4 interface, :: every IPv6 one, "
                                  "or one address of this machine: docs/probe.md)")
    p.add_argument("--rate", type=_float, default=1000.0, help="packets per second (default 1000)")
    p.add_argument("--duration", type=_float, help="s (default 10 for the sender; the listener runs until "
                                                   "interrupted)")
    p.add_argument("--size", type=int, default=128, help="UDP payload bytes per packet (default 128, at least 116)")
    p.add_argument("--timeout", type=_float, default=1.0,
                   help="s to wait for the peer's first answer and, after the last send, for the last echoes "
                        "(default 1)")
    p.add_argument("--no-drift", action="store_true",
                   help="a constant clock offset (default: an offset and a drift, fitted over the session)")
    p.add_argument("--direction", choices=("forward", "return"), default="forward",
                   help="the leg written: forward = this host -> the listener (default), return = back")
    p.add_argument("--spin", type=_float, default=2e-4,
                   help="s of busy-wait before each send deadline (default 0.0002; 0 sleeps, at a cost in jitter)")
    p.add_argument("--out", help="the trace CSV to write (atomically; none: print the summary only)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.set_defaults(handler=_probe)

    p = sub.add_parser("live", help="run an experiment live: the device loop at the wall-clock servo rate, the remote "
                                    "side in a second process, one UDP datagram a sample each way",
                       description="The device loop at device.control_dt by the wall clock against the remote side "
                                   "(the experiment's spring or virtual wall) in a process started here, at --remote "
                                   "HOST:PORT, or --serve PORT to be that remote side. Exit 3: the watchdog stopped "
                                   "the loop (live.max_misses); docs/live.md.")
    p.add_argument("experiment", help="experiment TOML file, or the name of a shipped one")
    p.add_argument("--duration", type=_float, help="s (default: run.duration)")
    p.add_argument("--remote", metavar="HOST:PORT", help="the remote side, started there with --serve")
    p.add_argument("--serve", type=int, metavar="PORT", help="be the remote side on this UDP port (0: a free one)")
    p.add_argument("--host", help="with --serve: the local address (default 127.0.0.1; 0.0.0.0 every interface)")
    p.add_argument("--device", metavar="HOST:PORT", help="device.backend = 'udp': the external device's address")
    p.add_argument("--out", help="folder of <run>.json, <run>.rrd and the packet logs (none: print the summary)")
    p.add_argument("--view", action="store_true", help="stream the run to the Rerun viewer")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a key (as testbed run)")
    p.set_defaults(handler=_live)

    p = sub.add_parser("schema", help="the keys of experiment or transform files: a JSON Schema for editors (--json) "
                                      "or the Markdown reference",
                       description="Print the schema of a kind of file, generated from testbed/config/schema.py: "
                                   "with --json a JSON Schema (draft 2020-12) that taplo / Even Better TOML check "
                                   "TOML files against (docs/experiments.md says how), else the Markdown reference "
                                   "of docs/experiments.md.")
    p.add_argument("--json", action="store_true", help="a JSON Schema document (default: the Markdown reference)")
    p.add_argument("--kind", choices=("experiment", "transform"), default="experiment",
                   help="the kind of file (default experiment)")
    p.set_defaults(handler=_schema)

    return parser


#: MuJoCo's OpenGL context, off for the command's processes (and the workers they start) unless the user chose one:
#: no command renders with MuJoCo (the pictures are Rerun's), and looking for a GL library makes ``import mujoco``
#: start a Python subprocess (GLFW's library search), 0.11 s of every command that runs physics (``MUJOCO_GL`` is
#: read once, at MuJoCo's import; a Python API user keeps MuJoCo's own default)
MUJOCO_GL = "disable"


def main(argv: Sequence[str] | None = None) -> int:
    if "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", MUJOCO_GL)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except TestbedError as err:
        print(f"testbed {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"testbed {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`testbed schema --json | head`): quietly, as a shell tool
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit would fail again
        return 141  # 128 + SIGPIPE

