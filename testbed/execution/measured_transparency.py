"""The felt impedance measured from a recording (``testbed transparency RUN.rrd``): a bilateral run driven by a
multisine operator force, F_h / v_h at the excited frequencies from whole periods of the recorded series, the
control step's zero-order hold corrected, averaged over periods with its spread, beside the exact Z_t of
``physics.transparency`` (position-force, position-position, the four-channel scheme with the run's gains, the
wave loop's own two-port ``wave_port``) and the exact value of the same estimator on the sampled loop; the
perceived mass, damping and stiffness fitted from both; and whether a human could tell the difference
(``physics.perception``).
docs/transparency.md, "Measured"."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

#: the transient from rest is left out until the rightmost root's e^{Re s t} is below this (whole periods)
SETTLE = 1e-6
#: fewest whole periods analysed (the spread between periods needs two)
MIN_PERIODS = 2


def _pair(z: complex) -> list[float]:
    return [float(z.real), float(z.imag)]


def loop_two_port(exp):
    """(``execution.stability.ExactLoop``, omega -> H) of ``exp``'s bilateral loop as ``experiment_transparency``
    takes it: the constant delays, a damping injection added to the master's damping, the experiment's
    architecture. ConfigError (one line) where there is no exact linear loop (TDPA, a varying or packet delay)."""
    from testbed.errors import ConfigError
    from testbed.execution.stability import exact_loop
    from testbed.physics import transparency as tr
    from testbed.physics.plant import ImpedanceParams

    where = exp.source if getattr(exp, "source", None) else exp.name
    loop = exact_loop(exp)
    if loop.reason is not None:
        raise ConfigError(f"{where}: no exact Z_t to measure against: {loop.reason}")
    remote = exp.remote
    if remote.wave and remote.wave_drift_k != 0.0:
        raise ConfigError(f"{where}: remote.wave_drift_k = {remote.wave_drift_k:g}: the simulated wave loop's exact "
                          "two-port (transparency.wave_port) is the channel without drift correction; set it to 0")
    # the simulated wave loop's slave is the channel's port itself (``wave_port``), the four-channel's gains its own
    arch = "wave-port" if remote.wave else remote.architecture
    params = ImpedanceParams(m=exp.plant.m, b=exp.plant.b + loop.kv + loop.damping, k=exp.plant.k)

    def h_of(w):
        return tr.hybrid(arch, params, remote, w, loop.tau_f, loop.tau, gains=remote.gains,
                         wave_impedance=remote.wave_b)

    return loop, h_of


def contact_state(f_contact: np.ndarray, where: str) -> str:
    """"free" (no contact force over the analysed periods) or "contact" (a contact force all along); ConfigError
    when the contact was made or released in between (the loop is not linear then)."""
    from testbed.errors import ConfigError

    touching = np.asarray(f_contact) > 0.0
    if not touching.any():
        return "free"
    if touching.all():
        return "contact"
    raise ConfigError(f"{where}: the slave touched the wall in {touching.mean():.1%} of the analysed samples: the "
                      "contact was made or released, so the loop is not linear; press it all along (a multisine "
                      "offset, wall_x = 0) or keep the wall out of reach")


def counted_decay(exp, loop, state: str, band: float) -> float:
    """A decay rate (1/s) of the loops whose roots are counted, not located (four-channel, wave): the largest sigma
    with no characteristic root at Re s >= -sigma and |Im s| <= ``band`` (rad/s; ``dde.decay_margin`` on the
    loop's quasi-polynomial, ``state`` "free" or "contact", the damping injection with it), up to DECAY_CAP. The
    band, not the whole plane: the wave loop's chain of roots approaches the imaginary axis (gain 1), so no rate
    bounds every mode, and its modes far above the excited frequencies are barely excited."""
    from testbed.physics import bilateral as bl
    from testbed.physics.dde import decay_margin

    polynomials = bl.four_channel_quasi_polynomial if exp.remote.four_channel else bl.wave_quasi_polynomial
    p0, p1 = polynomials(exp.plant, exp.remote, exp.operator, contact=state == "contact",
                         damping=loop.kv + loop.damping)
    return decay_margin(p0, p1, loop.tau_f + loop.tau, band=band, cap=DECAY_CAP)


#: the largest decay rate ``counted_decay`` certifies (1/s): faster transients are gone within a period anyway
DECAY_CAP = 200.0


def settle_periods(rightmost: float, period: float) -> int:
    """Whole periods (s) until a transient decaying at ``rightmost`` (Re s of the loop's rightmost root, 1/s,
    < 0) is below SETTLE of its start: ceil(ln(1 / SETTLE) / -rightmost / period), at least 1."""
    return max(1, math.ceil(math.log(1.0 / SETTLE) / -rightmost / period - 1e-9))


def richardson(fine, coarse):
    """The measured response of a loop whose error is first order in the physics step (the four-channel scheme's:
    its channels carry held forces and accelerations, docs/bilateral.md) extrapolated to a zero step from runs at
    steps h / 2 (``fine``) and h (``coarse``), identical otherwise: Z = 2 Z_fine - Z_coarse (Richardson's first
    step: the O(h) terms cancel, O(h^2) remains), its standard error (re, im) sqrt(4 s_fine^2 + s_coarse^2), the
    two runs' periods independent."""
    from testbed.physics.frequency_response import Response

    return Response(fine.omega, 2.0 * fine.value - coarse.value,
                    np.sqrt(4.0 * fine.std_error ** 2 + coarse.std_error ** 2), min(fine.periods, coarse.periods))


def _same_but_substeps(fine: dict, coarse: dict, where: str) -> int:
    """The coarse run's physics steps per control step, once its configuration is the fine run's but for
    ``device.substeps`` at half of it; else ConfigError naming the first key that differs."""
    import copy

    from testbed.config.load import first_difference
    from testbed.errors import ConfigError

    steps = (fine.get("device", {}).get("substeps"), coarse.get("device", {}).get("substeps"))
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in steps) or steps[0] != 2 * steps[1]:
        raise ConfigError(f"{where}: --coarse needs device.substeps as integers, the coarse run's half the fine "
                          f"run's (fine {steps[0]!r}, coarse {steps[1]!r})", key="device.substeps")
    a, b = copy.deepcopy(fine), copy.deepcopy(coarse)
    for config in (a, b):
        config.get("device", {}).pop("substeps", None)
        config.pop("name", None)
        config.pop("output", None)
    differs = first_difference(a, b)
    if differs is not None:
        raise ConfigError(f"{where}: --coarse is another experiment ({differs}): the extrapolation takes two "
                          "runs of one experiment at two physics steps", key=differs.split(" = ", 1)[0])
    return int(steps[1])


def recording_transparency(path: str | Path, *, skip_periods: int | None = None,
                           coarse: str | Path | None = None) -> dict[str, Any]:
    """The measured felt impedance of the run recorded at ``path`` (a Rerun ``.rrd`` of a bilateral run with
    ``[input] kind = "multisine"`` and a force operator).

    The periods: the multisine's period 1 / f_0 (f_0 the frequencies' largest common divisor) must be a whole
    number N of control steps T; the first ``skip_periods`` are left out (the transient from rest; None: until
    the rightmost characteristic root of the run's case, free or in contact, from the recorded summary, has
    decayed by SETTLE, ``settle_periods``; for the loops whose roots are counted, not located (four-channel,
    wave), the rightmost root with |Im s| up to the highest excited omega plus 2 pi / T_round, one spacing of the
    round trip's chain, ``counted_decay``) and the whole periods after them analysed (at least two).

    The estimate: Z_t(omega_k) = hold_transfer(omega_k) F[k] / V[k], F and V the period-averaged DFTs of
    ``f_operator`` and ``v_device`` at the excited bins; the hold's factor (1 - e^{-j omega T}) / (j omega T) turns
    the held force's samples into the continuous force the handle feels (its phase -omega T / 2 and magnitude
    sinc(omega T / 2)). What remains between it and the continuous Z_t is the aliasing of the held force's
    images, of order (omega T)^2 / 12 for a mass-like loop: the exact value of the estimator on the sampled loop
    (``frequency_response.sampled_response``) is given beside it.

    Returns ``frequencies`` (per excited omega, rad/s: ``z_t`` measured, ``z_t_std`` its standard error (re, im),
    ``z_t_exact`` the continuous loop's, ``z_t_exact_sampled`` the estimator's exact value, ``relative_error``
    |z_t / z_t_exact - 1|, ``relative_error_sampled``, the Weber band (``perceivable_radius``, ``perceivable``
    against the environment)), ``summary`` (the fits, the largest errors, the perception verdicts). Raises
    RecordingError for an unreadable file and ConfigError (one line) for a recording this cannot measure."""
    from testbed.errors import ConfigError
    from testbed.execution.experiment import from_config
    from testbed.physics import frequency_response as fr
    from testbed.physics import perception as pc
    from testbed.physics import transparency as tr
    from testbed.physics.inputs import Multisine
    from testbed.recording.record import load_recording

    path = Path(path)
    meta, trace = load_recording(path)
    exp = from_config(meta["config"], source=str(path))
    where = str(path)
    if not isinstance(exp.input, Multisine):
        kind = meta["config"].get("input", {}).get("kind", "?")
        raise ConfigError(f"{where}: input.kind = {kind!r}: the measured transparency needs a multisine operator "
                          "force ([input] kind = 'multisine')")
    if not exp.bilateral:
        raise ConfigError(f"{where}: remote.kind = {exp.remote.kind!r}: the transparency is the bilateral loop's")
    if exp.operator.kind != "force":
        raise ConfigError(f"{where}: operator.kind = {exp.operator.kind!r}: the measured Z_t needs the force "
                          "operator (a hand's mass rides on the handle)")
    loop, h_of = loop_two_port(exp)
    dt = exp.device.control_dt
    try:
        n = fr.period_samples(exp.input.frequencies, dt)
    except ValueError as e:
        raise ConfigError(f"{where}: input.frequencies: {e}") from None
    total = len(trace["t"])
    if skip_periods is None:
        state0 = "contact" if np.asarray(trace["f_contact"])[total // 2:].min() > 0 else "free"
        roots = meta.get("summary", {}).get("bilateral", {}).get(f"roots_{state0}") or {}
        if not roots.get("stable", False):
            raise ConfigError(f"{where}: the loop {'in contact' if state0 == 'contact' else 'in free space'} is "
                              f"not stable at its delays (summary bilateral.roots_{state0}): no steady response")
        if roots.get("rightmost"):
            rightmost = float(roots["rightmost"][0])
        else:  # counted: the rightmost root up to the excitation's top and one more of the round trip's chain
            trip = loop.tau_f + loop.tau
            top = 2.0 * np.pi * max(exp.input.frequencies) + (2.0 * np.pi / trip if trip > 0 else 0.0)
            rightmost = -counted_decay(exp, loop, state0, top)
        if not rightmost < 0:
            raise ConfigError(f"{where}: no decay rate of the loop's transient in the excited band: "
                              "give --skip-periods")
        skip_periods = settle_periods(rightmost, n * dt)
    periods = total // n - skip_periods
    if periods < MIN_PERIODS:
        raise ConfigError(f"{where}: run.duration: {total} samples hold {total // n} whole period(s) of "
                          f"{n * dt:g} s; the measurement skips {skip_periods} and needs {MIN_PERIODS} more")
    window = slice(skip_periods * n, (skip_periods + periods) * n)
    state = contact_state(trace["f_contact"][window], where)
    k = fr.bins(exp.input.frequencies, n, dt)
    w = 2.0 * np.pi * k / (n * dt)
    hold = fr.hold_transfer(w, dt)
    measured = fr.averaged_ratio(trace["f_operator"][window], trace["v_device"][window], n, k, dt, scale=hold)
    extrapolated = None
    if coarse is not None:  # Richardson: the same window of a run at twice the physics step
        coarse_meta, coarse_trace = load_recording(Path(coarse))
        coarse_steps = _same_but_substeps(meta["config"], coarse_meta["config"], f"{where}, {coarse}")
        if len(coarse_trace["t"]) != total:
            raise ConfigError(f"{coarse}: {len(coarse_trace['t'])} samples, {total} in {where}: not the same run")
        measured = richardson(measured, fr.averaged_ratio(coarse_trace["f_operator"][window],
                                                          coarse_trace["v_device"][window], n, k, dt, scale=hold))
        extrapolated = {"coarse": str(coarse), "substeps": [coarse_steps, 2 * coarse_steps],
                        "rule": "2 Z(h/2) - Z(h): first order in the physics step h cancelled"}

    remote = exp.remote

    def z_e(x):
        return tr.wall(remote.wall_k, remote.wall_b, x) if state == "contact" else np.zeros(np.size(x), complex)

    def z_exact(x):
        return tr.felt_impedance(h_of(x), z_e(x))

    exact = z_exact(w)
    sampled = hold / fr.sampled_response(lambda x: 1.0 / z_exact(x), w, dt)
    z = measured.value
    err, err_s = np.abs(z / exact - 1.0), np.abs(z / sampled - 1.0)

    fit = fr.fit_impedance(w, z)
    fit_exact = fr.fit_impedance(w, exact)
    ref = (0.0, remote.wall_b, remote.wall_k) if state == "contact" else (0.0, 0.0, 0.0)
    ze = z_e(w)
    band = pc.band_verdicts(w, z, ze, *ref)
    rows = []
    for i in range(w.size):
        rows.append({"omega": float(w[i]), "frequency": float(w[i] / (2 * np.pi)), "z_t": _pair(z[i]),
                     "z_t_std": [float(v) for v in measured.std_error[i]], "z_t_exact": _pair(exact[i]),
                     "z_t_exact_sampled": _pair(sampled[i]), "relative_error": float(err[i]),
                     "relative_error_sampled": float(err_s[i]), "z_e": _pair(ze[i]),
                     "weber_quantity": str(band["quantity"][i]), "weber_fraction": float(band["weber_fraction"][i]),
                     "perceivable_radius": float(band["radius"][i]), "perceivable": bool(band["perceivable"][i])})
    names = ("mass", "damping", "stiffness")
    rendered, real = dict(zip(names, fit, strict=True)), dict(zip(names, ref, strict=True))
    perception = {q: pc.judge(rendered[q], real[q], q) for q in pc.QUANTITIES}
    environment = "spring" if state == "contact" else "damped mass"
    summary = {
        "contact": state, "periods": measured.periods, "skipped_periods": skip_periods, "period": n * dt,
        "samples_per_period": n, "control_dt": dt,
        "max_relative_error": float(err.max()), "max_relative_error_sampled": float(err_s.max()),
        "fit": rendered, "fit_exact": dict(zip(names, fit_exact, strict=True)),
        "fit_band": [float(w.min()), float(w.max())],
        "fit_exact_low_band": _perceived(tr.perceived(z_exact)), "low_band": list(tr.FIT_BAND),
        "perceivable": perception,
        "delay": pc.delay_detectable(loop.tau_f + loop.tau, environment)}
    if extrapolated is not None:
        summary["extrapolated"] = extrapolated
    return {"recording": str(path), "architecture": remote.architecture, "controller": loop.controller,
            "tau_f": loop.tau_f, "tau_b": loop.tau, "round_trip": loop.tau_f + loop.tau,
            "wall_k": remote.wall_k, "wall_b": remote.wall_b, "frequencies": rows, "summary": summary}


def _perceived(p) -> dict[str, float | None]:
    return {k: (float(v) if math.isfinite(v) else None) for k, v in
            (("mass", p.mass), ("damping", p.damping), ("stiffness", p.stiffness))}
