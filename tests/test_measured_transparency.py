"""The felt impedance measured from multisine recordings (testbed/physics/frequency_response.py,
testbed/execution/measured_transparency.py, ``testbed transparency RUN.rrd``): the hold and the aliasing against
closed forms of a sampled mass and mass-damper, the period-averaged estimate on a synthetic signal with a known
response and known noise, a simulated run against the exact Z_t, the perception verdicts and the CLI's bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from testbed import cli
from testbed.physics import frequency_response as fr
from testbed.physics import perception as pc

T = 1e-3


def _run(tmp_path, name, body):
    from testbed.execution.experiment import load_experiment
    from testbed.execution.runner import run

    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\n' + body)
    run(load_experiment(path), tmp_path / "out", overwrite=True)
    return tmp_path / "out" / f"{name}.rrd"


FREE_PF = """
[remote]
kind = "mujoco"
architecture = "position-force"
wall_x = 0.5
[input]
kind = "multisine"
frequencies = [10, 20, 30, 50]
amplitude = 0.5
[delay]
kind = "constant"
value = 0.02
[delay_forward]
kind = "constant"
value = 0.02
[run]
duration = 0.7
"""


# ------------------------------------------------------------------------------------------------ closed forms


def test_the_hold_is_half_a_step_late_with_a_sinc_magnitude():
    # omega T = pi: (1 - e^{-j pi}) / (j pi) = 2 / (j pi), by hand
    assert fr.hold_transfer(math.pi / T, T)[()] == pytest.approx(2.0 / (1j * math.pi), rel=1e-12)
    w = np.array([1.0, 100.0, 1000.0, 3000.0])
    h = fr.hold_transfer(w, T)
    x = w * T / 2
    np.testing.assert_allclose(np.abs(h), np.sin(x) / x, rtol=1e-12)
    np.testing.assert_allclose(np.angle(h), -x, rtol=1e-9)


def test_sampled_response_of_a_mass_is_the_forward_euler_of_its_held_force():
    # v[n+1] = v[n] + T F[n] / m exactly for a mass under a held force: V / F = T / (m (e^{j w T} - 1)), and the
    # hold-corrected impedance reads m j w sinc^2(w T / 2): the aliasing left after the hold's correction
    m = 1.3
    w = 2 * np.pi * np.array([1.0, 10.0, 50.0, 200.0])
    got = fr.sampled_response(lambda x: 1.0 / (m * 1j * x), w, T)
    np.testing.assert_allclose(got, T / (m * (np.exp(1j * w * T) - 1.0)), rtol=1e-6)
    x = w * T / 2
    np.testing.assert_allclose(fr.hold_transfer(w, T) / got, m * 1j * w * (np.sin(x) / x) ** 2, rtol=1e-6)


def test_sampled_response_of_a_mass_damper_is_its_zero_order_hold_discretization():
    # the ZOH discretization of 1 / (m s + b): v[n+1] = a v[n] + (1 - a) F[n] / b, a = e^{-b T / m}
    m, b = 1.0, 100.0
    a = math.exp(-b * T / m)
    w = 2 * np.pi * np.array([2.0, 30.0, 120.0])
    z = np.exp(1j * w * T)
    got = fr.sampled_response(lambda x: 1.0 / (m * 1j * x + b), w, T)
    np.testing.assert_allclose(got, (1.0 - a) / (b * (z - a)), rtol=1e-6)


def test_base_frequency_and_period_samples():
    assert fr.base_frequency([0.5, 0.75, 2.0]) == pytest.approx(0.25)
    assert fr.period_samples([0.5, 0.75, 2.0], T) == 4000
    assert fr.period_samples([10.0, 30.0], T) == 100
    with pytest.raises(ValueError, match="whole number of control steps"):
        fr.period_samples([10.0], 3e-3)  # 0.1 s is 33.3 steps of 3 ms
    with pytest.raises(ValueError, match="Nyquist"):
        fr.period_samples([500.0], T)


# ------------------------------------------------------------------------------------------------ synthetic


def test_period_averaged_estimate_of_a_known_response_in_known_noise():
    rng = np.random.default_rng(7)
    n, periods, sigma, amp = 400, 60, 0.05, 1.0
    k = np.array([1, 3, 7, 12, 25, 40])
    g = 2.0 * np.exp(-0.7j * k / 10) / (1 + 0.05j * k)  # the known response at each bin
    t = np.arange(n * periods)
    phase = rng.uniform(0, 2 * np.pi, k.size)
    u = sum(amp * np.sin(2 * np.pi * kk * t / n + p) for kk, p in zip(k, phase, strict=True))
    clean = sum(amp * abs(gg) * np.sin(2 * np.pi * kk * t / n + p + np.angle(gg))
                for kk, gg, p in zip(k, g, phase, strict=True))
    y = clean + rng.normal(0.0, sigma, t.size)
    r = fr.averaged_ratio(y, u, n, k, T)
    assert r.periods == periods
    # the white noise's DFT has a standard deviation sigma sqrt(2 / N) in each part: the ratio's, over |U| = amp,
    # and the mean's over sqrt(P)
    theory = sigma * math.sqrt(2.0 / n) / amp / math.sqrt(periods)
    np.testing.assert_allclose(r.std_error.mean(), theory, rtol=0.15)
    assert np.all(np.abs(r.value - g) < 5 * theory * math.sqrt(2))
    # without noise, exact
    exact = fr.averaged_ratio(clean, u, n, k, T)
    np.testing.assert_allclose(exact.value, g, rtol=1e-10)
    np.testing.assert_allclose(exact.omega, 2 * np.pi * k / (n * T))


def test_fit_impedance_is_exact_for_a_mass_damper_spring():
    w = np.array([3.0, 10.0, 40.0])
    assert fr.fit_impedance(w, 1.5j * w + 20.0 + 300.0 / (1j * w)) == pytest.approx((1.5, 20.0, 300.0))


# ------------------------------------------------------------------------------------------------ perception


def test_a_spring_rendered_a_third_softer_is_perceivably_softer_and_five_percent_is_not():
    w = pc.WEBER["stiffness"].value
    soft = pc.judge(1000.0 * (1 - 0.33), 1000.0, "stiffness")
    assert soft["perceivable"] is True and soft["direction"] == "softer" and soft["weber_fraction"] == w
    assert pc.judge(950.0, 1000.0, "stiffness")["perceivable"] is False
    assert pc.judge(1.0, 0.0, "mass")["perceivable"] is None  # no Weber fraction of nothing
    assert pc.delay_detectable(0.04, "spring")["detectable"] is True  # above 36 ms
    assert pc.delay_detectable(0.03, "spring")["detectable"] is False
    assert list(pc.dominant(1e-3, 10.0, 1e4, [1.0, 2000.0, 1e5])) == ["stiffness", "damping", "mass"]


def test_the_exact_command_says_whether_the_rendered_wall_is_perceivably_softer(capsys):
    # the 1e4 N/m wall through the 2000 N/m coupling: 1 / (1 / 1e4 + 1 / 2000) = 1667 N/m, 83 % softer; through a
    # 1e5 N/m coupling 9091 N/m, 9 % softer: within the 0.23 Weber fraction
    for coupling, felt, perceivable in ((2000.0, 1e4 * 2000 / 12000, True), (1e5, 1e4 * 1e5 / 1.1e5, False)):
        assert cli.main(["transparency", "bilateral_contact", "--json", "--omega", "0.5", "1",
                         "--set", f"remote.coupling_k={coupling}", "--set", "remote.coupling_b=0"]) == 0
        out = json.loads(capsys.readouterr().out)
        verdict = out["summary"]["perceivable"]["stiffness"]
        assert verdict["rendered"] == pytest.approx(felt, rel=1e-3)
        assert verdict["perceivable"] is perceivable and verdict["direction"] == "softer"
        assert verdict["weber_fraction"] == pc.WEBER["stiffness"].value
        row = out["frequencies"][0]  # at 0.5 rad/s the wall's 2e4 N s/m of stiffness dominate its 10 N s/m
        assert row["perceivable_radius"] == pytest.approx(0.23 * abs(10 + 1e4 / 0.5j), rel=1e-9)
        assert row["perceivable"] is perceivable
    assert out["summary"]["delay"]["detectable"] is True  # 40 ms round trip, a spring's threshold is 36 ms
    # what the delay alone changes: the coupling's k_c T taken from its damping (docs/transparency.md) halves the
    # felt damping at 40 ms, beyond the 0.34 Weber fraction; without delay nothing changes
    assert cli.main(["transparency", "bilateral_contact", "--json", "--omega", "1"]) == 0
    damping = json.loads(capsys.readouterr().out)["summary"]["perceivable_delay"]["damping"]
    assert damping["relative_difference"] < -pc.WEBER["damping"].value and damping["perceivable"] is True
    assert cli.main(["transparency", "bilateral_contact", "--json", "--omega", "1", "--set", "delay.value=0",
                     "--set", "delay_forward.value=0"]) == 0
    same = json.loads(capsys.readouterr().out)["summary"]["perceivable_delay"]
    assert all(abs(v["relative_difference"]) < 1e-12 and v["perceivable"] is False for v in same.values())


# ------------------------------------------------------------------------------------------------ a run


def test_measured_z_t_of_a_free_position_force_run_is_the_exact_master(tmp_path, capsys):
    # in free space the position-force master feels itself, Z_t = m s + b (1 kg, 100 N s/m): the hold-corrected
    # estimate is within the aliasing (omega T)^2 / 12 of it, and the raw estimate is the mass-damper's exact ZOH
    # discretization (closed form) to RK4's error
    rrd = _run(tmp_path, "ms_free", FREE_PF)
    assert cli.main(["transparency", str(rrd), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["summary"]
    # the transient from rest is skipped until the slave's free roots (-30 1/s) have decayed by 1e-6: 5 periods
    assert s["contact"] == "free" and s["skipped_periods"] == 5 and s["periods"] == 2
    assert s["samples_per_period"] == 100
    w = np.array([r["omega"] for r in out["frequencies"]])
    z = np.array([complex(*r["z_t"]) for r in out["frequencies"]])
    np.testing.assert_allclose(w, 2 * np.pi * np.array([10, 20, 30, 50]))
    master = 1j * w + 100.0
    assert np.max(np.abs(z / master - 1)) < 0.01
    a = math.exp(-100.0 * T)
    zoh = fr.hold_transfer(w, T) * 100.0 * (np.exp(1j * w * T) - a) / (1.0 - a)
    np.testing.assert_allclose(z, zoh, rtol=1e-5)
    # the fit over 10-50 Hz carries the aliasing too (<= 0.7 % at 50 Hz)
    assert s["fit"]["mass"] == pytest.approx(1.0, rel=0.01) and s["fit"]["damping"] == pytest.approx(100, rel=0.01)
    exact = np.array([complex(*r["z_t_exact"]) for r in out["frequencies"]])
    np.testing.assert_allclose(exact, master, rtol=1e-12)


@pytest.mark.slow
def test_measured_z_t_pressed_on_the_wall_agrees_with_the_exact_to_well_under_a_percent(tmp_path, capsys):
    body = FREE_PF.replace("wall_x = 0.5", "wall_x = 0.0\nwall_k = 1e4\nwall_b = 10.0").replace(
        "frequencies = [10, 20, 30, 50]\namplitude = 0.5", "frequencies = [2, 4, 6, 10, 16, 26]\n"
        "amplitude = 0.1\noffset = 1.0").replace("duration = 0.7", "duration = 3.0")
    rrd = _run(tmp_path, "ms_wall", body)
    assert cli.main(["transparency", str(rrd), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["summary"]
    # the contact roots' -12.7 1/s take 1.09 s to fall by 1e-6: 3 periods of 0.5 s skipped
    assert s["contact"] == "contact" and s["skipped_periods"] == 3 and s["periods"] == 3
    assert s["max_relative_error"] < 0.005
    assert s["max_relative_error_sampled"] < 2e-4
    # the wall is felt through the 2000 N/m coupling: 1e4 in series with 2000, perceivably softer than 1e4 N/m
    assert s["fit"]["stiffness"] == pytest.approx(1e4 * 2000 / 12000, rel=0.02)
    assert s["perceivable"]["stiffness"]["perceivable"] is True
    assert s["perceivable"]["stiffness"]["direction"] == "softer"


@pytest.mark.parametrize("skip, duration, skipped", [
    (["--skip-periods", "3"], 0.7, 3),
    # the rule: the line's 58 Hz resonance at -6.41 1/s takes 2.16 s to fall by 1e-6: 22 periods of 0.1 s
    ([], 2.6, 22)])
def test_measured_z_t_of_a_free_wave_run_is_the_lines_input_impedance(tmp_path, capsys, skip, duration, skipped):
    # in free space the wave loop's operator feels the master and the channel's input impedance, a lossless line
    # of impedance b terminated by the slave body: Z_t = Z_m + b (1 + r E) / (1 - r E), r = (Z_s - b) / (Z_s + b),
    # E = e^{-s T} (written here from the scattering at the slave's port); its chain of roots approaches the axis,
    # so by default the transient is left out until the rightmost root up to 30 Hz and one chain spacing (50 Hz)
    # more has decayed by 1e-6
    body = FREE_PF.replace('architecture = "position-force"', 'architecture = "wave"\nwave_b = 100.0').replace(
        "frequencies = [10, 20, 30, 50]", "frequencies = [10, 20, 30]").replace("value = 0.02", "value = 0.01")
    rrd = _run(tmp_path, "ms_wave", body.replace("duration = 0.7", f"duration = {duration}"))
    assert cli.main(["transparency", str(rrd), "--json", *skip]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["summary"]
    assert s["contact"] == "free" and s["skipped_periods"] == skipped and s["periods"] == 4
    w = np.array([r["omega"] for r in out["frequencies"]])
    z = np.array([complex(*r["z_t"]) for r in out["frequencies"]])
    exact = np.array([complex(*r["z_t_exact"]) for r in out["frequencies"]])
    jw, b = 1j * w, 100.0
    r = (1.0 * jw + 10.0 - b) / (1.0 * jw + 10.0 + b)
    e = np.exp(-jw * 0.02)
    line = 1.0 * jw + 100.0 + b * (1 + r * e) / (1 - r * e)
    np.testing.assert_allclose(exact, line, rtol=1e-12)
    # within the hold's aliasing (omega T)^2 / 12 (0.3 % at 30 Hz) of it, and of the sampled estimator's value
    assert np.max(np.abs(z / line - 1)) < 0.005
    assert s["max_relative_error_sampled"] < 1e-3


FOUR = FREE_PF.replace('architecture = "position-force"', 'architecture = "four-channel"\nc1 = 0.5\nc4 = 0.8').replace(
    "duration = 0.7", "duration = 1.2")


def test_measured_z_t_of_a_free_four_channel_run_skips_its_counted_decay(tmp_path, capsys):
    # the four-channel loop's roots are counted, not located: the transient is left out until its certified decay
    # rate has done 1e-6; in free space the master's m s^2 + (b + b_c) s + k_c divides both P0 and P1, so its root
    # -75 + sqrt(75^2 - 2000) = -14.79 1/s is a root at every delay, the rightmost: ceil(ln(1e6) / 14.79 / 0.1) = 10
    rrd = _run(tmp_path, "ms_four", FOUR)
    assert cli.main(["transparency", str(rrd), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["summary"]
    assert s["contact"] == "free" and s["skipped_periods"] == 10 and s["periods"] == 2
    # first order in the physics step (2 per control step here): within a few percent, not better
    assert 0.005 < s["max_relative_error"] < 0.1


@pytest.mark.slow
def test_the_four_channel_measured_z_t_converges_at_first_order_in_the_physics_step(four_channel_pair, tmp_path,
                                                                                      capsys):
    # the channels carry the held operator force and the accelerations, which the delay buffer's cubic read spreads
    # over a physics step: four times more physics steps, about four times closer to the estimator's exact value
    errors = []
    for substeps in (8, 32):  # the run at 8 is the fixture's
        rrd = four_channel_pair[8] if substeps == 8 else _run(
            tmp_path, f"ms_four_{substeps}", FOUR.replace("[run]", f"[device]\nsubsteps = {substeps}\n[run]"))
        assert cli.main(["transparency", str(rrd), "--json"]) == 0
        errors.append(json.loads(capsys.readouterr().out)["summary"]["max_relative_error_sampled"])
    assert 2.5 < errors[0] / errors[1] < 6.0


def test_richardson_cancels_an_error_first_order_in_the_step():
    """Z(h) = Z + c h + d h^2 at h and h/2: 2 Z(h/2) - Z(h) = Z - d h^2 / 2 (by hand), the standard errors
    combined as sqrt(4 s_fine^2 + s_coarse^2) and the periods the fewer of the two."""
    from testbed.execution.measured_transparency import richardson

    w = np.array([1.0, 2.0])
    z, c, d, h = np.array([3.0 + 1.0j, -2.0 + 0.5j]), np.array([0.4 - 0.2j, 0.1j]), np.array([0.05, -0.02j]), 0.1
    coarse = fr.Response(w, z + c * h + d * h ** 2, np.array([[0.3, 0.1], [0.2, 0.2]]), 5)
    fine = fr.Response(w, z + c * h / 2 + d * h ** 2 / 4, np.array([[0.1, 0.2], [0.0, 0.1]]), 4)
    out = richardson(fine, coarse)
    assert np.allclose(out.value, z - d * h ** 2 / 2, rtol=0, atol=1e-15)
    assert np.allclose(out.std_error, [[np.sqrt(0.04 + 0.09), np.sqrt(0.16 + 0.01)], [0.2, np.sqrt(0.04 + 0.04)]])
    assert out.periods == 4 and np.array_equal(out.omega, w)


@pytest.fixture(scope="module")
def four_channel_pair(tmp_path_factory):
    """The free four-channel run at 8 and 16 physics steps per control step."""
    return {n: _run(tmp_path_factory.mktemp(f"steps{n}"), f"ms_four_{n}",
                    FOUR.replace("[run]", f"[device]\nsubsteps = {n}\n[run]")) for n in (8, 16)}


@pytest.mark.slow  # four short runs on the device
def test_the_four_channel_z_t_extrapolated_to_a_zero_physics_step_is_the_sampled_loops(four_channel_pair, capsys):
    """The first-order error in the physics step cancels: the extrapolation from 8 and 16 substeps lies several
    times closer to the estimator's exact value on the sampled loop than the finer run alone."""
    fine, coarse = str(four_channel_pair[16]), str(four_channel_pair[8])
    assert cli.main(["transparency", fine, "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)["summary"]["max_relative_error_sampled"]
    assert cli.main(["transparency", fine, "--coarse", coarse, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["extrapolated"]["substeps"] == [8, 16]
    assert s["max_relative_error_sampled"] < 0.2 * alone, (s["max_relative_error_sampled"], alone)
    # the coarse run must be the same run at half the fine one's steps: the other way round is refused
    assert cli.main(["transparency", coarse, "--coarse", fine]) == 2
    err = capsys.readouterr().err.strip()
    assert "device.substeps" in err and "\n" not in err


@pytest.mark.slow  # the pair of runs, and one more
def test_the_coarse_run_of_another_experiment_is_refused_naming_the_key(four_channel_pair, tmp_path, capsys):
    other = _run(tmp_path, "ms_four_8", FOUR.replace("[run]", "[device]\nsubsteps = 8\n[run]")
                 .replace("amplitude = 0.5", "amplitude = 0.4"))
    assert cli.main(["transparency", str(four_channel_pair[16]), "--coarse", str(other)]) == 2
    err = capsys.readouterr().err.strip()
    assert "another experiment (input.amplitude = 0.5 there, 0.4 here)" in err and "\n" not in err


def test_coarse_applies_to_a_recording_only(capsys):
    assert cli.main(["transparency", "experiments/transparency_four_channel.toml", "--coarse", "x.rrd"]) == 2
    assert "--coarse: applies to a recording" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ bad input


STEP = FREE_PF.replace("""kind = "multisine"
frequencies = [10, 20, 30, 50]
amplitude = 0.5""", """kind = "step"
amplitude = 1.0""").replace("duration = 0.7", "duration = 0.05")


@pytest.mark.parametrize("args, key", [
    (["{step}"], "input.kind = 'step'"),
    (["{missing}"], "no such recording"),
    (["{step}", "--set", "remote.wall_k=1"], "--set"),
    (["{step}", "--omega", "1"], "--omega"),
])
def test_transparency_of_a_recording_bad_input_is_one_line_exit_2(tmp_path, capsys, args, key):
    step = _run(tmp_path, "ms_step", STEP)
    names = {"step": str(step), "missing": str(tmp_path / "none.rrd")}
    assert cli.main(["transparency", *[a.format(**names) for a in args]]) == 2
    err = capsys.readouterr().err.strip()
    assert key in err and "\n" not in err and "Traceback" not in err


def test_a_recording_too_short_for_two_periods_after_the_skipped_one_is_refused(tmp_path, capsys):
    rrd = _run(tmp_path, "ms_short", FREE_PF.replace("duration = 0.7", "duration = 0.25"))
    assert cli.main(["transparency", str(rrd)]) == 2
    err = capsys.readouterr().err
    assert "run.duration" in err and "2 whole period(s)" in err


def test_a_tdpa_recording_has_no_exact_z_t_to_measure_against(tmp_path, capsys):
    rrd = _run(tmp_path, "ms_tdpa", FREE_PF.replace("[run]", '[controller]\nkind = "tdpa"\n\n[run]').replace(
        "duration = 0.7", "duration = 0.3"))
    assert cli.main(["transparency", str(rrd)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no exact Z_t to measure against: TDPA is nonlinear" in err and "\n" not in err


def test_a_wave_recording_with_drift_correction_has_no_exact_two_port_to_measure_against(tmp_path, capsys):
    body = FREE_PF.replace('architecture = "position-force"', 'architecture = "wave"\nwave_drift_k = 500.0')
    rrd = _run(tmp_path, "ms_drift", body.replace("duration = 0.7", "duration = 0.3"))
    assert cli.main(["transparency", str(rrd)]) == 2
    err = capsys.readouterr().err.strip()
    assert "remote.wave_drift_k = 500" in err and "\n" not in err and "Traceback" not in err
