"""Control in the loop: closed-loop matrices, exact roots, the LMI certificate, the device's controlled loop and
TDPA, each against an independent reference (hand-derived matrices, the analytic delay margin, a published root,
eigenvalues, a method-of-steps solution of the closed-loop DDE)."""

import bisect

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from testbed.control import closedloop, lmi, verify
from testbed.control.closedloop import Controller, PhysicalGains, closed_loop_matrices
from testbed.control.laws import TDPA
from testbed.errors import ConfigError, ModelFileError
from testbed.physics import device
from testbed.physics.inputs import Step
from testbed.physics.plant import ImpedanceParams, delay_margin
from testbed.physics.profiles import Constant

PAPER = ImpedanceParams(1.0, 100.0, 2000.0)


def _two_vertex_controller(mapping="state"):
    # vertex systems in canonical form [[-a1, 1], [-a2, 0]] | [beta1, beta2]
    v1 = [[-100.0, 1.0, 0.0], [-2000.0, 0.0, 1.0]]
    v2 = [[-2.0, 1.0, 0.004], [-400.0, 0.0, 0.2]]
    K = [[[10.0, 20.0]], [[30.0, 60.0]]]
    return Controller(grid=[0.0, 0.07], weights_table=[[1.0, 0.0], [0.0, 1.0]], vertices=[v1, v2], K=K,
                      X=np.eye(2), plant=PAPER, mapping=mapping)


def test_closed_loop_matrices_by_hand():
    c = _two_vertex_controller()
    # tau = 0.035: weights (0.5, 0.5); k = (20, 40); a1 = 51, beta1 = 0.002
    # state mapping: kx = k1 + k2 a1 = 20 + 40 * 51 = 2060, kv = 40
    A0, A1, B, C = c.closed_loop(0.035)
    np.testing.assert_allclose(A0, [[-(100 + 40), -2060], [1, 0]], rtol=1e-14)
    np.testing.assert_array_equal(A1, [[0, -2000], [0, 0]])
    np.testing.assert_array_equal(B, [[1], [0]])
    np.testing.assert_array_equal(C, [[0, 1]])
    # with the force term: d = 1 - 40 * 0.002 = 0.92; kx = 2060 / 0.92, kv = 40 / 0.92, kf = 0.08 / 0.92
    g = _two_vertex_controller("state+force").physical_gains(0.035)
    assert g.kx == pytest.approx(2060 / 0.92, rel=1e-13)
    assert g.kv == pytest.approx(40 / 0.92, rel=1e-13)
    assert g.kf == pytest.approx(0.08 / 0.92, rel=1e-13)
    A0, _, B, _ = _two_vertex_controller("state+force").closed_loop(0.035)
    assert B[0, 0] == pytest.approx(1 + 0.08 / 0.92, rel=1e-13)
    # static-gain feedforward: kf = kx / k, so that (1 + kf) / (k + kx) = 1 / k; A0 and A1 unchanged
    c_ff = Controller(c.grid, c.weights_table, c.vertices, c.K, c.X, PAPER, "state", "static_gain")
    A0f, A1f, Bf, _ = c_ff.closed_loop(0.035)
    np.testing.assert_array_equal(A0f, c.closed_loop(0.035)[0])
    np.testing.assert_array_equal(A1f, A1)
    assert Bf[0, 0] == pytest.approx(1 + 2060 / 2000, rel=1e-13)
    # static gain of the closed loop: x = C (-(A0 + A1))^-1 B F_h = 1/k
    assert (np.array([[0, 1]]) @ np.linalg.solve(-(A0f + A1f), Bf))[0, 0] == pytest.approx(1 / 2000, rel=1e-12)
    # outside the grid the gains are clamped to the end
    assert c.physical_gains(0.2) == c.physical_gains(0.07)
    np.testing.assert_allclose(c.physical_gains_table(np.array([0.035, 0.2]))[:, :2], [[2060, 40], [30 + 60 * 2, 60]])


def test_roots_of_known_delay_equations():
    # published: x' = -x(t - 1), rightmost roots W_0(-1) = -0.318131505204764 +- 1.337235701430689 i
    sa, root = verify.spectral_abscissa(np.zeros((1, 1)), -np.ones((1, 1)), 1.0)
    assert sa == pytest.approx(-0.318131505204764, abs=1e-12)
    assert abs(root.imag) == pytest.approx(1.337235701430689, abs=1e-12)
    # the open loop at 0.06 s: -1.40 +- 21.5j (domain notes); a closed loop's root solves its quasi-polynomial
    A0, A1, _, _ = closed_loop_matrices(PAPER, PhysicalGains(0.0, 0.0, 0.0))
    sa, root = verify.spectral_abscissa(A0, A1, 0.06)
    assert sa == pytest.approx(-1.40, abs=0.01) and abs(root.imag) == pytest.approx(21.5, abs=0.05)
    kx, kv, tau = 1500.0, 60.0, 0.05
    A0, A1, _, _ = closed_loop_matrices(PAPER, PhysicalGains(kx, kv, 0.0))
    _, s = verify.spectral_abscissa(A0, A1, tau)
    residual = s * s + (100 + kv) * s + kx + 2000 * np.exp(-s * tau)
    assert abs(residual) < 1e-9 * (abs(s) ** 2 + 2000)


def test_largest_stable_delay_is_the_analytic_margin():
    # damping injection only: the loop is m s^2 + (b + b_c) s + k e^{-s tau}, whose margin is analytic
    for bc in (0.0, 50.0):
        def loop(tau, bc=bc):
            return closed_loop_matrices(PAPER, PhysicalGains(0.0, bc, 0.0))
        found = verify.largest_stable_delay(loop, 0.0, 0.3, step=0.01, tol=1e-7)
        exact = delay_margin(ImpedanceParams(1.0, 100.0 + bc, 2000.0)).tau_star
        assert found == pytest.approx(exact, abs=1e-6)
    assert verify.largest_stable_delay(verify.open_loop(PAPER), 0.0, 0.3, tol=1e-7) == pytest.approx(0.0701636,
                                                                                                     abs=1e-6)


def test_lmi_certificate_on_a_known_polytope():
    # two vertices of x'' = a x' + u scheduled (double integrator with a varying damping), single input
    A = np.array([[[0.0, 1.0], [0.0, -1.0]], [[0.0, 1.0], [0.0, 2.0]]])
    B = np.array([[[0.0], [1.0]], [[0.0], [1.0]]])
    res = lmi.pdc_gains(A, B, 3.0)
    assert lmi.lmi_residual(A, B, res.K, res.X, 3.0) < 0
    # implied by the common Lyapunov function: every frozen convex combination decays at >= alpha
    for w in np.linspace(0, 1, 51):
        Acl = w * (A[0] - B[0] @ res.K[0]) + (1 - w) * (A[1] - B[1] @ res.K[1])
        assert np.max(np.linalg.eigvals(Acl).real) <= -3.0 + 1e-9
    with pytest.raises(lmi.DesignError):  # no input at all: the unstable vertex cannot be helped
        lmi.pdc_gains(A, np.zeros_like(B), 0.1)


def test_design_on_the_paper_model_meets_minus_4_2_exactly(paper_design):
    model, c = paper_design
    cert = c.metadata["certificate"]
    assert cert["alpha"] == 4.2 and cert["valid"]
    # the certificate, re-checked here with numpy: X > 0, every PDC block negative definite
    A, B = model.vertices[:, :, :2], model.vertices[:, :, 2:]
    assert np.linalg.eigvalsh(c.X).min() > 0
    for r in range(3):
        for s in range(3):
            def G(i, j):
                BKX = B[i] @ c.K[j] @ c.X
                return A[i] @ c.X + c.X @ A[i].T - BKX - BKX.T + 2 * 4.2 * c.X

            H = G(r, r) if r == s else G(r, s) + G(s, r)
            assert np.linalg.eigvalsh((H + H.T) / 2).max() < 0
    # the frozen TP closed loop decays at >= alpha at every delay (what the certificate implies)
    for tau in np.linspace(0, 0.07, 301):
        Am, Bm = model.system(tau)
        assert np.max(np.linalg.eigvals(Am - Bm @ c.gains(tau)).real) <= -4.2 + 1e-7
    # the exact delayed closed loop on the grid and the midpoints: at most -4.2 (independent of the design's own
    # verification: recomputed here from closed_loop and the roots)
    taus = verify.check_delays(model.grid)
    assert len(taus) == 273
    worst = max(verify.spectral_abscissa(*c.closed_loop(t)[:2], t)[0] for t in taus[::4])
    assert worst <= -4.2
    assert c.metadata["verification"]["max_abscissa"] <= -4.2
    assert c.metadata["verification"]["delays_checked"] == 273


def test_design_file_roundtrip_and_refusals(paper_design, tmp_path):
    _, c = paper_design
    npz, js = closedloop.save(c, tmp_path / "d")
    back = closedloop.load(tmp_path / "d")
    np.testing.assert_array_equal(back.K, c.K)
    for t in (0.0, 0.0312, 0.07):
        for a, b in zip(back.closed_loop(t), c.closed_loop(t), strict=True):
            np.testing.assert_array_equal(a, b)
    text = js.read_text().replace('"mapping": "state"', '"mapping": "state+force"')
    js.write_text(text)
    with pytest.raises(ModelFileError, match="content hash"):
        closedloop.load(tmp_path / "d")
    with pytest.raises(ModelFileError, match="no such controller"):
        closedloop.load(tmp_path / "missing")


# ----------------------------------------------------------------------------------------- the device loop


def _solve_closed_loop(A0, A1, Bf, tau, force, t_end, dt, sampled_gains=None):
    """Method of steps for w' = A0 w + A1 w(t - tau) + Bf F_h(t), w = [v, x], zero history, each control step
    integrated by DOP853 (rtol 1e-13). With sampled_gains = (kx, kv): the device's sampled controller instead,
    u held over [j dt, (j + 1) dt) from the state at j dt and A0 the plant's own (the gains not in A0)."""
    starts, pieces = [], []

    def w(t):
        if t <= 0 or not pieces:
            return np.zeros(2)
        i = max(bisect.bisect_right(starts, t) - 1, 0)
        return pieces[i](t)

    n = int(round(t_end / dt))
    y, xs = np.zeros(2), [0.0]
    for j in range(n):
        a, c = j * dt, (j + 1) * dt
        f = force(a)
        u = 0.0 if sampled_gains is None else -sampled_gains[0] * y[1] - sampled_gains[1] * y[0]
        def rhs(t, z, f=f, u=u):
            return A0 @ z + A1 @ w(t - tau) + Bf[:, 0] * (f + u)

        sol = solve_ivp(rhs, (a, c), y, method="DOP853", rtol=1e-13, atol=1e-17, dense_output=True)
        starts.append(a)
        pieces.append(sol.sol)
        y = sol.y[:, -1]
        xs.append(y[1])
    return np.array(xs)


def test_device_closed_loop_step_against_method_of_steps():
    tau, dur, dt = 0.06, 0.4, 1e-3
    kx, kv = 2199.0, 104.0  # about the designed controller's gains at 0.06 s
    n = int(round(dur / dt))
    law = device.LinearControl(np.full(n + 1, kx), np.full(n + 1, kv), np.zeros(n + 1))
    run = device.simulate(PAPER, device.Environment(), device.DeviceConfig(), Constant(tau), Step(1.0, 0.1), dur,
                          controller=law)
    x, u = run.trace["x_device"], run.trace["u_control"]
    np.testing.assert_array_equal(u, -kx * x - kv * run.trace["v_device"])  # what the motor was commanded
    def force(t):
        return 1.0 if t >= 0.1 - 1e-12 else 0.0

    a0 = np.array([[-100.0, 0.0], [1.0, 0.0]])
    A0, A1, B, _ = closed_loop_matrices(PAPER, PhysicalGains(kx, kv, 0.0))
    sampled = _solve_closed_loop(a0, A1, B, tau, force, dur, dt, sampled_gains=(kx, kv))
    assert np.max(np.abs(x - sampled)) < 1e-9  # the device is the sampled-data loop, exactly
    continuous = _solve_closed_loop(A0, A1, B, tau, force, dur, dt)
    # against the continuous linear closed loop: the 1 kHz sample-and-hold of u, within 1 % of the peak
    assert np.max(np.abs(x - continuous)) < 0.01 * np.max(np.abs(continuous))


def test_zero_controller_leaves_the_trace_bit_identical():
    args = (PAPER, device.Environment(), device.DeviceConfig(), Constant(0.03), Step(1.0, 0.1), 0.5)
    plain = device.simulate(*args)
    zero = np.zeros(501)
    controlled = device.simulate(*args, controller=device.LinearControl(zero, zero, zero))
    for key in plain.trace:
        np.testing.assert_array_equal(plain.trace[key], controlled.trace[key])


def _tdpa_run(tau, observer, max_damping=None, dur=20.0, profile=None):
    """A 1 N step at 0.1 s against the paper's spring under TDPA, built as a run builds it (default cap)."""
    from testbed.control.laws import ControllerSpec, build

    profile = profile if profile is not None else Constant(tau)
    n = int(round(dur / 1e-3))
    plan = device.plan_physics(profile, device.Environment(), device.DeviceConfig())
    ctl = build(ControllerSpec("tdpa", max_damping=max_damping, observer=observer), n, 1e-3, plan.dt, None,
                mass=PAPER.m)
    run = device.simulate(PAPER, device.Environment(), device.DeviceConfig(), profile, Step(1.0, 0.1), dur,
                          controller=ctl.law)
    return run, ctl


def _port_energy(trace, drift):
    """From the trace alone: E(t), the energy the handle has put into the channel and its passivity controllers
    (left-point sums of (F_d - u) v dt, the observers' quadrature); the spring's stored energy k x_r^2 / 2 at the
    remote contact point x_r = x - drift; and eps(t), a running bound on how far those sampled sums may differ
    from the continuous integrals: per step |dx| (|dF_d| + |du|) + k dx_r^2 + |dx - v dt| (|k x_r| + |F_d - u|)."""
    x, v, fd, u = (trace[k] for k in ("x_device", "v_device", "f_wall", "u_control"))
    dt = 1e-3
    xr = x - drift
    dx, dxr = np.diff(x), np.diff(xr)
    felt = fd - u
    e = np.concatenate([[0.0], np.cumsum(felt[:-1] * v[:-1] * dt)])
    slip = np.abs(dx - v[:-1] * dt)
    step = (np.abs(dx) * (np.abs(np.diff(fd)) + np.abs(np.diff(u))) + PAPER.k * dxr ** 2
            + slip * (np.abs(PAPER.k * xr[:-1]) + np.abs(felt[:-1])))
    return e, 0.5 * PAPER.k * xr ** 2, np.concatenate([[0.0], np.cumsum(step)])


@pytest.mark.parametrize("tau", [0.075, 0.14])
def test_tdpa_two_port_keeps_the_loop_stable_past_the_margin(tau):
    # tau* = 0.0702 s: the open loop grows out of the 1 m bound; Ryu, Artigas and Preusche's two-port holds it
    opened = device.simulate(PAPER, device.Environment(), device.DeviceConfig(), Constant(tau), Step(1.0, 0.1), 20.0)
    assert opened.stopped is not None
    run, ctl = _tdpa_run(tau, "two-port")
    law, x = ctl.law, run.trace["x_device"]
    n = len(x)
    assert run.stopped is None and n == 20001
    assert np.abs(x).max() < 1e-2  # m: bounded (20 static deflections)
    assert np.ptp(x[-2000:]) < 0.8 * np.ptp(x[2000:4000])  # the envelope shrinks over 20 s
    drift = law.drifts[:n]
    # the remote spring ends in balance with the operator's 1 N: k x_r = F_h (hand: x_r = 1 / 2000 m), within
    # 5 % over the last 2 s; the handle sits deeper by the drift, the scheme's cost
    assert abs(np.mean(x[-2000:] - drift[-2000:]) - 5e-4) < 0.05 * 5e-4
    assert drift[-1] > 2 * 5e-4 and np.all(np.diff(drift) >= -1e-18)  # the remote contact point only lags
    # the two-port with its controllers is passive, from the trace alone: what the handle put in covers what
    # the spring holds, to the quadrature bound
    e, spring, eps = _port_energy(run.trace, drift)
    assert np.all(e - spring >= -eps)
    assert np.min(e - spring) < 0  # the bound is needed (and used): sampled sums are not exact
    # each observer stayed non-negative but for the step the controller's cap carries over
    assert law.observed_remote[:n].min() >= 0.0
    active = law.damping[:n] > 0
    assert active.any() and np.all(law.observed[:n][active] < 0)
    v = run.trace["v_device"]
    np.testing.assert_allclose(run.trace["u_control"][active], -law.damping[:n][active] * v[active], rtol=1e-12)
    assert law.damping.max() <= PAPER.m / 1e-3  # the default cap m / control_dt


@pytest.mark.parametrize("tau", [0.075, 0.14])
def test_tdpa_one_port_brings_the_loop_to_rest_past_the_margin(tau):
    run, ctl = _tdpa_run(tau, "one-port")
    x = run.trace["x_device"]
    assert run.stopped is None and len(x) == 20001
    # at rest at the static deflection F_h / k = 0.5 mm (hand-computed), no drift: the remote tracks the handle
    assert np.ptp(x[-2000:]) < 1e-9 and abs(x[-1] - 5e-4) < 1e-9
    assert "passivity_drift" not in ctl.series(1) and ctl.law.damping.max() <= PAPER.m / 1e-3


@pytest.mark.parametrize("observer", ["two-port", "one-port"])
def test_tdpa_uncapped_observers_are_passive_from_the_trace(observer):
    run, ctl = _tdpa_run(0.14, observer, max_damping=1e12, dur=5.0)
    n = len(run.trace["t"])
    drift = ctl.law.drifts[:n] if observer == "two-port" else np.zeros(n)
    e, spring, eps = _port_energy(run.trace, drift)
    # two-port: the channel alone is passive (E >= stored); one-port: the channel with the spring (E >= 0)
    stored = spring if observer == "two-port" else 0.0
    assert np.all(e - stored >= -eps)
    # the same check fails without a controller: the delayed spring gives the handle energy
    none = device.simulate(PAPER, device.Environment(), device.DeviceConfig(), Constant(0.14), Step(1.0, 0.1), 5.0)
    tr = dict(none.trace, u_control=np.zeros_like(none.trace["t"]))
    e0, _, eps0 = _port_energy(tr, np.zeros_like(tr["t"]))
    assert np.min(e0 + eps0) < -1e-3


def test_tdpa_reads_the_force_that_acts_under_a_varying_delay():
    # the controller's delayed force is the one MuJoCo applies in the step it acts over (same buffer, same delay)
    from testbed.physics.profiles import Sine

    seen = []

    class Spy(TDPA):
        def __call__(self, k, x, v, f_h, f_delayed, e_delayed):
            seen.append(f_delayed)
            return super().__call__(k, x, v, f_h, f_delayed, e_delayed)

    profile = Sine(0.03, 0.025, np.pi)
    plan = device.plan_physics(profile, device.Environment(), device.DeviceConfig())
    law = Spy(2001, 1e-3, plan.dt, 1000.0)
    run = device.simulate(PAPER, device.Environment(), device.DeviceConfig(), profile, Step(1.0, 0.1), 2.0,
                          controller=law)
    np.testing.assert_array_equal(np.array(seen), run.trace["f_wall"])


def test_controller_table_errors():
    from testbed.execution.experiment import from_config

    def load(controller):
        return from_config({"name": "s", "run": {"duration": 0.1}, "input": {"kind": "step", "time": 0.05},
                            "delay": {"kind": "constant", "value": 0.03}, "controller": controller})

    with pytest.raises(ConfigError, match="controller.kind"):
        load({"kind": "pid"})
    with pytest.raises(ConfigError, match="controller.damping"):
        load({"kind": "damping"})
    with pytest.raises(ConfigError, match="controller.damping"):
        load({"kind": "damping", "damping": -1.0})
    with pytest.raises(ConfigError, match="controller.gain"):
        load({"kind": "damping", "gain": 1.0})
    with pytest.raises(ModelFileError):
        load({"kind": "tp", "design": "/nonexistent/dir"})
    with pytest.raises(ConfigError, match="controller.observer"):
        load({"kind": "tdpa", "observer": "three-port"})
    # a sweep may switch the kind: the resolved table keeps the keys of the other kinds
    exp = from_config({"name": "s", "run": {"duration": 0.1}, "input": {"kind": "step", "time": 0.05},
                       "delay": {"kind": "constant", "value": 0.03},
                       "controller": {"kind": "none", "damping": 40.0},
                       "sweep": {"controller.kind": ["none", "damping"]}})
    kinds = [(r.controller.kind, r.controller.damping) for r in exp.runs()]
    assert kinds == [("none", 40.0), ("damping", 40.0)]


def test_runner_records_the_controller(tmp_path):
    from testbed.execution.experiment import from_config
    from testbed.execution.runner import run_one
    from testbed.recording.record import load_trace

    exp = from_config({"name": "damped", "run": {"duration": 0.3}, "input": {"kind": "step", "time": 0.05},
                       "delay": {"kind": "constant", "value": 0.06},
                       "controller": {"kind": "damping", "damping": 100.0}})
    result = run_one(exp, tmp_path)
    trace = load_trace(result.recording)
    np.testing.assert_array_equal(trace["u_control"], result.trace["u_control"])
    np.testing.assert_allclose(trace["u_control"], -100.0 * trace["v_device"], rtol=0, atol=0)
    control = result.summary["control"]
    assert control["kind"] == "damping" and control["max_abs_u"] == pytest.approx(np.abs(trace["u_control"]).max())
    none = from_config({"name": "none", "run": {"duration": 0.3}, "input": {"kind": "step", "time": 0.05},
                        "delay": {"kind": "constant", "value": 0.06}, "controller": {"kind": "none"}})
    plain = from_config({"name": "plain", "run": {"duration": 0.3}, "input": {"kind": "step", "time": 0.05},
                         "delay": {"kind": "constant", "value": 0.06}})
    a, b = run_one(none), run_one(plain)
    assert set(a.trace) == set(b.trace)
    for key in a.trace:
        np.testing.assert_array_equal(a.trace[key], b.trace[key])


def test_tp_controller_on_the_device(paper_design, tmp_path):
    from testbed.execution.experiment import from_config
    from testbed.execution.runner import run_one
    from testbed.report.control import experiment_config

    _, c = paper_design
    closedloop.save(c, tmp_path / "design")
    step = {"kind": "constant", "value": 0.06}
    tp = run_one(from_config(experiment_config("tp", step, "exact", design=str(tmp_path / "design"))))
    none = run_one(from_config(experiment_config("none", step, "exact")))
    g = c.physical_gains(0.06)
    tr = tp.trace
    np.testing.assert_allclose(tr["control_kx"], g.kx, rtol=1e-15)
    law = -g.kx * tr["x_device"] - g.kv * tr["v_device"] + g.kf * tr["f_operator"]
    np.testing.assert_allclose(tr["u_control"], law, rtol=1e-12, atol=1e-15)
    ctl, opened = tp.summary["control"], none.summary["step"]
    # the step at 0.06 s settles (2 %) in under half the open loop's time, to the open loop's static deflection
    assert opened["settling_time"] > 2.5
    assert ctl["settling_time"] < 0.5 * opened["settling_time"]
    assert ctl["final_x"] == pytest.approx(1 / 2000, rel=1e-3)
    # measured decay on the device vs the exact rightmost root of closed_loop(0.06)
    exact = verify.spectral_abscissa(*c.closed_loop(0.06)[:2], 0.06)[0]
    assert ctl["decay_rate"] == pytest.approx(exact, rel=0.05)


def test_measures_against_closed_forms():
    from reference import undelayed_step

    from testbed.execution.control_measures import delay_free_response, run_measures
    from testbed.execution.experiment import from_config
    from testbed.execution.runner import run_one

    t = np.arange(501) * 1e-3
    f = np.where(t >= 0.1 - 1e-12, 1.0, 0.0)
    np.testing.assert_allclose(delay_free_response(1.0, 100.0, 2000.0, f, 1e-3),
                               undelayed_step(1.0, 100.0, 2000.0, 1.0, t, 0.1), atol=1e-15)
    # no delay: the device is the delay-free loop, the channel generates nothing and the felt force is k x
    exp = from_config({"name": "free", "run": {"duration": 0.5}, "input": {"kind": "step", "time": 0.1},
                       "delay": {"kind": "constant", "value": 0.0}, "output": {"record": False}})
    m = run_measures(exp, run_one(exp).trace)
    assert m["energy_generated"] == 0.0 and m["max_abs_u"] == 0.0
    assert m["transparency_force_rel_rms"] < 1e-12
    assert m["position_error_max"] < 1e-9  # RK4 at 1 kHz against the exact ZOH discretization


@pytest.mark.slow  # designs by LMIs twice through the command line
def test_design_cli_and_loading_writes_nothing(paper_transform, tmp_path, monkeypatch, capsys):
    from testbed.cli import main
    from testbed.config.load import shipped_experiment
    from testbed.execution.experiment import load_experiment

    config = shipped_experiment("tp_design.toml")
    # (one design, about 6 s: into a directory whose name has a dot, a directory and not a file stem)
    assert main(["design", str(config), "--out", str(tmp_path / "design.v2")]) == 0
    c = closedloop.load(tmp_path / "design.v2")
    assert c.feedforward == "static_gain" and c.metadata["verification"]["meets_target"]
    assert (tmp_path / "design.v2" / "controller.npz").is_file() and not (tmp_path / "controller.npz").exists()
    assert main(["design", str(config), "--out", str(tmp_path / "e"), "--set", "design.rounds=0"]) == 2
    assert "design.rounds" in capsys.readouterr().err
    for bad in ("-1", "500"):  # negative, or more than the model plant's b = 100 N s/m (the device's b < 0)
        assert main(["design", str(config), "--out", str(tmp_path / "f"), "--set", f"design.pre_damping={bad}"]) == 2
        assert "design.pre_damping" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()
    # loading the shipped controller experiment resolves its design config but designs nothing yet
    empty = tmp_path / "cache"
    empty.mkdir()
    monkeypatch.setenv("TESTBED_CACHE", str(empty))
    exp = load_experiment(shipped_experiment("control_step.toml"))
    assert exp.controller.kind == "tp" and exp.controller.config_path is not None
    assert list(empty.rglob("*")) == []


def test_a_tdpa_pickled_or_copied_records_into_its_own_arrays():
    # TDPA writes its records through memoryviews of its arrays; a copy (a process pool's pickle, a deepcopy) must
    # rebuild them on its own arrays and go on exactly as the original does
    import copy
    import pickle

    c = TDPA(10, 0.001, 0.001, 50.0, "two-port")
    c(0, 0.001, 0.2, 1.0, 5.0, 0.0)
    clones = [pickle.loads(pickle.dumps(c)), copy.deepcopy(c)]
    step = (1, 0.002, -0.3, 1.0, 6.0, 0.0)  # the channel gives energy back: the observer goes negative, it damps
    outputs = [clone(*step) for clone in clones]
    assert c.observed[1] == 0.0 and c.damping[1] == 0.0  # the clones wrote into their own arrays, not c's
    u = c(*step)
    assert u * step[2] < 0.0 and c.damping[1] > 0.0  # it damps: the force opposes the velocity
    for clone, out in zip(clones, outputs, strict=True):
        assert out == u
        for name in ("observed", "damping", "observed_remote", "drifts", "received"):
            assert np.array_equal(getattr(clone, name), getattr(c, name)), name
