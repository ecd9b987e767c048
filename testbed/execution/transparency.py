"""The transparency of an experiment's bilateral loop (``testbed transparency EXP.toml``): the impedance the operator
feels against the experiment's wall, in free space and against a rigid wall, and Llewellyn's absolute stability,
exact, per angular frequency (``physics.transparency``; docs/transparency.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: the default grid: POINTS_PER_DECADE log-spaced angular frequencies from OMEGA_LO to BAND_FACTOR / T_remote
OMEGA_LO = 0.1
BAND_FACTOR = 10.0
POINTS_PER_DECADE = 10


def default_omega(remote) -> np.ndarray:
    """The loop's band (rad/s): from 0.1 rad/s on the tenths of each decade (0.1, 0.126, 0.158, ...) to
    10 / T_remote, its last point, T_remote the remote side's fastest time constant (``bilateral.time_constant``:
    the slave against wall and coupling; 9.1 ms for the shipped remote side, so up to 1095 rad/s)."""
    from testbed.physics.bilateral import time_constant

    hi = BAND_FACTOR / time_constant(remote)
    steps = np.arange(math.floor(POINTS_PER_DECADE * math.log10(hi / OMEGA_LO) + 1e-9) + 1)
    w = OMEGA_LO * 10.0 ** (steps / POINTS_PER_DECADE)  # on the tenths of a decade, then the band's end
    return w if math.isclose(w[-1], hi, rel_tol=1e-9) else np.append(w, hi)


def _pair(z: complex) -> list[float] | None:
    """[re, im] of a complex number, None where it is not finite (the rigid wall of an ideal two-port)."""
    return [float(z.real), float(z.imag)] if np.isfinite(z) else None


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def experiment_transparency(exp, omega: Sequence[float] | None = None, *, architecture: str | None = None,
                            wave_impedance: float | None = None) -> dict[str, Any]:
    """The transparency of ``exp``'s bilateral loop at its constant delays, its controller's damping injection
    added to the master's damping, against its wall (Z_e = wall_b + wall_k / s: the slave in contact).

    ``omega`` (rad/s, each > 0; None: ``default_omega``), ``architecture`` (None: the experiment's; or
    ``"four-channel"`` with the experiment's gains c1 .. c6 (default the transparent ones) and C_m = C_s = the
    coupling, or ``"wave"`` with ``wave_impedance`` b, N s/m, default the experiment's wave_b for a wave experiment
    (its simulated loop: the slave on the port, ``transparency.wave_port``), else coupling_b (the slave tracking
    the channel through the PD coupling, ``transparency.wave``)). Returns
    ``frequencies`` (per omega: ``z_t``, ``z_e``, ``z_t_min``, ``z_t_max`` as [re, im] N s/m, ``z_width``,
    ``transparency_error``, ``eta``) and ``summary`` (``z_t``, ``z_t_min``, ``z_t_max``: mass kg, damping
    N s/m, stiffness N/m fitted over ``fit_band``; ``eta_min`` and the rest of ``absolute_stability``, with the
    poles of h11 and h22 in the closed right half plane (``transparency.pole_conditions``); the
    transparency error per decade). Raises ConfigError (one line naming the key) for a sweep, a spring loop,
    a varying delay, TDPA, a bad omega or wave impedance, a three-axis device."""
    from testbed.config.schema import number
    from testbed.errors import ConfigError
    from testbed.execution.experiment import require_one_axis
    from testbed.execution.stability import exact_loop
    from testbed.physics import transparency as tr
    from testbed.physics.plant import ImpedanceParams

    require_one_axis(exp, "transparency")
    where = exp.source if getattr(exp, "source", None) else exp.name
    if exp.sweep:
        raise ConfigError(f"{where}: a sweep; give one point with --set (or pin the swept keys)")
    if not exp.bilateral:
        raise ConfigError(f"{where}: remote.kind = {exp.remote.kind!r}: the transparency is the bilateral loop's "
                          "([remote] kind = 'mujoco')")
    loop = exact_loop(exp)
    if loop.reason is not None:
        raise ConfigError(f"{where}: {loop.reason}")
    arch = architecture or exp.remote.architecture
    if arch not in tr.ARCHITECTURES:
        raise ConfigError(f"architecture = {arch!r}: one of {', '.join(tr.ARCHITECTURES)}")
    remote = exp.remote
    b_wave = None
    if arch == "wave":
        default_b = remote.wave_b if remote.wave else remote.coupling_b
        b_wave = number("wave_impedance", default_b if wave_impedance is None else wave_impedance, lo=0.0,
                        lo_open=True, unit="N s/m")
    if omega is None:
        w = default_omega(remote)
        grid = (f"default: {POINTS_PER_DECADE} points a decade from {OMEGA_LO:g} rad/s to {BAND_FACTOR:g} / "
                f"T_remote = {w[-1]:.6g} rad/s (T_remote the remote side's fastest time constant)")
    else:
        if len(omega) == 0:
            raise ConfigError("omega: give at least one angular frequency (rad/s)")
        w = np.array([number("omega", x, lo=0.0, lo_open=True, unit="rad/s") for x in omega])
        grid = "given"
    params = ImpedanceParams(m=exp.plant.m, b=exp.plant.b + loop.kv + loop.damping, k=exp.plant.k)
    gains = remote.gains  # the experiment's c1 .. c6 (the transparent defaults), C_m = C_s = the coupling
    # a wave experiment's own loop has the slave on the port (docs/bilateral.md); another's what-if the PD-tracked one
    kind = "wave-port" if arch == "wave" and remote.wave else arch

    def h_of(x):
        return tr.hybrid(kind, params, remote, x, loop.tau_f, loop.tau, gains=gains, wave_impedance=b_wave)

    with np.errstate(all="ignore"):  # an ideal two-port: h11 = h22 = 0, its rigid wall infinite (null below)
        h = h_of(w)
        z_e = tr.wall(remote.wall_k, remote.wall_b, w)
        z_t = tr.felt_impedance(h, z_e)
        lo, hi = tr.z_t_min(h), tr.z_t_max(h)
        err = tr.transparency_error(z_t, z_e)
        eta = tr.llewellyn_eta(h)
        ratio = np.abs(hi / lo)
        undelayed = tr.perceived(lambda x: tr.felt_impedance(
            tr.hybrid(arch, params, remote, x, 0.0, 0.0, gains=gains, wave_impedance=b_wave),
            tr.wall(remote.wall_k, remote.wall_b, x)))
        fits = {"z_t": tr.perceived(lambda x: tr.felt_impedance(h_of(x), tr.wall(remote.wall_k, remote.wall_b, x))),
                "z_t_min": tr.perceived(lambda x: tr.z_t_min(h_of(x))),
                "z_t_max": tr.perceived(lambda x: tr.z_t_max(h_of(x)))}
        poles = tr.pole_conditions(kind, params, remote, loop.tau_f, loop.tau, gains=gains, wave_impedance=b_wave)
        stability = tr.absolute_stability(w, h, poles)
    rows = [{"omega": float(w[i]), "z_t": _pair(z_t[i]), "z_e": _pair(z_e[i]), "z_t_min": _pair(lo[i]),
             "z_t_max": _pair(hi[i]), "z_width": _finite(ratio[i]), "transparency_error": _finite(err[i]),
             "eta": _finite(eta[i])} for i in range(w.size)]
    summary: dict[str, Any] = {
        **{k: {"mass": _finite(p.mass), "damping": _finite(p.damping), "stiffness": _finite(p.stiffness)}
           for k, p in fits.items()},
        "fit_band": list(tr.FIT_BAND), **{k: _finite(v) if isinstance(v, float) else v for k, v in stability.items()},
        "transparency_error": tr.band_errors(w, err)}
    out: dict[str, Any] = {"architecture": arch, "tau_f": loop.tau_f, "tau_b": loop.tau,
                           "round_trip": loop.tau_f + loop.tau, "controller": loop.controller,
                           "master_damping": params.b, "wall_k": remote.wall_k, "wall_b": remote.wall_b,
                           "omega_grid": grid, "frequencies": rows, "summary": summary}
    if b_wave is not None:
        out["wave_impedance"] = b_wave
    out["summary"]["z_t_no_delay"] = {"mass": _finite(undelayed.mass), "damping": _finite(undelayed.damping),
                                      "stiffness": _finite(undelayed.stiffness)}
    return with_perception(out)


def with_perception(out: dict[str, Any]) -> dict[str, Any]:
    """``experiment_transparency``'s answer with what a human can tell apart (``physics.perception``; the
    environment is the wall, Z_e = wall_b + wall_k / s): per frequency ``perceivable_radius`` (N s/m, the
    Weber fraction of the wall's dominant term times |Z_e|) and ``perceivable`` (|Z_t - Z_e| beyond it); in the
    summary ``perceivable`` (the fitted stiffness, damping and mass of Z_t against the wall's, each with its
    Weber fraction: "is the rendered spring perceivably softer"), ``perceivable_delay`` (the same fit against the
    loop's own without delay, ``z_t_no_delay``: what the delay alone changes) and ``delay`` (the round trip
    against the delay-detection threshold of a spring)."""
    from testbed.physics import perception as pc

    rows = out["frequencies"]
    w = np.array([r["omega"] for r in rows])
    z_t = np.array([complex(*r["z_t"]) if r["z_t"] is not None else complex("nan") for r in rows])
    z_e = np.array([complex(*r["z_e"]) for r in rows])
    band = pc.band_verdicts(w, z_t, z_e, 0.0, out["wall_b"], out["wall_k"])
    new_rows = [{**r, "weber_fraction": float(band["weber_fraction"][i]),
                 "perceivable_radius": float(band["radius"][i]), "perceivable": bool(band["perceivable"][i])}
                for i, r in enumerate(rows)]
    fit = out["summary"]["z_t"]
    real = {"stiffness": out["wall_k"], "damping": out["wall_b"], "mass": 0.0}
    verdicts = {q: pc.judge(math.nan if fit[q] is None else fit[q], real[q], q) for q in pc.QUANTITIES}
    base = out["summary"].get("z_t_no_delay") or {}
    by_delay = {q: pc.judge(math.nan if fit[q] is None else fit[q],
                            0.0 if base.get(q) is None else base[q], q) for q in pc.QUANTITIES}
    summary = {**out["summary"], "perceivable": verdicts, "perceivable_delay": by_delay,
               "delay": pc.delay_detectable(out["round_trip"], "spring")}
    return {**out, "frequencies": new_rows, "summary": summary}
