"""Independent references for the tests: the delayed equation of motion solved without MuJoCo.

m x'' + b x' + F_e(t - tau(t)) = F_h(t), zero history (x = x' = 0 for t <= 0), solved by the method of steps:
on an interval [a, a + L] with L <= the shortest delay, every delayed argument t - tau(t) lies at or before a,
where the solution is already known as the dense output of earlier intervals. Each interval is integrated by
scipy's DOP853 at rtol 1e-13, with interval boundaries placed on every input discontinuity and every change of a
piecewise-constant delay.
"""

from __future__ import annotations

import bisect
import itertools
import math

import numpy as np
from scipy.integrate import solve_ivp


class Solution:
    """Dense solution z(t) = [x, v] (or ``size`` states) built from interval pieces; zero before the first piece."""

    def __init__(self, size: int = 2) -> None:
        self.size = size
        self.starts: list[float] = []
        self.pieces: list = []

    def add(self, start: float, sol) -> None:
        self.starts.append(start)
        self.pieces.append(sol)

    def __call__(self, t: float) -> np.ndarray:
        if t <= 0.0 or not self.pieces:
            return np.zeros(self.size)
        i = max(bisect.bisect_right(self.starts, t) - 1, 0)
        return self.pieces[i](t)

    def x(self, times: np.ndarray) -> np.ndarray:
        return np.array([self(float(t))[0] for t in times])

    def v(self, times: np.ndarray) -> np.ndarray:
        return np.array([self(float(t))[1] for t in times])


def _grid(t_end: float, interval: float, breakpoints) -> list[float]:
    """Interval ends of the method of steps: [0, t_end] cut at the breakpoints, each piece in steps <= interval."""
    cuts = sorted({0.0, t_end, *[float(p) for p in breakpoints if 0 < p < t_end]})
    grid = [0.0]
    for a, c in itertools.pairwise(cuts):
        n = max(1, math.ceil((c - a) / interval - 1e-9))
        grid.extend(np.linspace(a, c, n + 1)[1:].tolist())
    return grid


def solve_delayed(m: float, b: float, k: float, *, tau, force, t_end: float, interval: float,
                  breakpoints=(), wall=None) -> Solution:
    """Method-of-steps solution of m x'' + b x' + F_e(t - tau(t)) = force(t).

    tau(t): delay (s), >= interval > 0; tau=None solves the undelayed ODE.
    force(t): operator force (N). wall: None for F_e = k x, else (x_wall, c) for F_e = max(0, k (x - x_wall) + c v)
    while x > x_wall. interval: the step of the method (<= the shortest delay). breakpoints: times where the
    input or the delay jumps; intervals are cut there.
    """

    def fe(z: np.ndarray) -> float:
        if wall is None:
            return k * z[0]
        x_wall, c = wall
        if z[0] <= x_wall:
            return 0.0
        return max(0.0, k * (z[0] - x_wall) + c * z[1])

    sol = Solution()
    grid = _grid(t_end, interval, breakpoints)
    z0 = np.zeros(2)
    for a, c in itertools.pairwise(grid):
        if tau is None:
            rhs = lambda t, z: np.array([z[1], (force(0.5 * (a + c)) - b * z[1] - fe(z)) / m])
        else:
            rhs = lambda t, z: np.array([z[1], (force(0.5 * (a + c)) - b * z[1] - fe(sol(t - tau(t)))) / m])
        piece = solve_ivp(rhs, (a, c), z0, method="DOP853", rtol=1e-13, atol=1e-17, dense_output=True)
        sol.add(a, piece.sol)
        z0 = piece.y[:, -1]
    return sol


def solve_wall(m: float, b: float, k: float, x_wall: float, c: float, *, tau: float, force, t_end: float,
               breakpoints=()) -> tuple[Solution, list[float]]:
    """Event-located method of steps for the unilateral wall at a constant delay tau (s).

    m x'' + b x' + F_e(t - tau) = force(t), F_e = max(0, k (x - x_wall) + c v) while x > x_wall, else 0.
    F_e(t) has a kink (or, with contact damping c > 0, a jump) where contact begins (x = x_wall) and where it
    ends (k (x - x_wall) + c v = 0 with x > x_wall, or x = x_wall); the delayed term has them tau later. Each
    piece locates those events by root finding (``solve_ivp`` events) and every later piece is cut at
    event + tau, so DOP853 only ever integrates a smooth right-hand side. Returns the solution and the event
    times (s).
    """
    sol = Solution()

    def fe(z: np.ndarray) -> float:
        return 0.0 if z[0] <= x_wall else max(0.0, k * (z[0] - x_wall) + c * z[1])

    def contact(t, z):
        return z[0] - x_wall

    def release(t, z):
        return k * (z[0] - x_wall) + c * z[1] if z[0] > x_wall else -1.0

    cuts = sorted({float(p) for p in breakpoints if 0 < p < t_end} | {t_end})
    a, z0, events = 0.0, np.zeros(2), []
    while a < t_end - 1e-15:
        end = min([q for q in cuts if q > a + 1e-15] + [a + tau])
        fa = force(0.5 * (a + end))
        piece = solve_ivp(lambda t, z: np.array([z[1], (fa - b * z[1] - fe(sol(t - tau))) / m]), (a, end), z0,
                          method="DOP853", rtol=1e-13, atol=1e-17, dense_output=True, events=[contact, release])
        sol.add(a, piece.sol)
        for e in (float(e) for times in piece.t_events for e in times):
            if a < e < end:
                events.append(e)
                if e + tau < t_end:
                    bisect.insort(cuts, e + tau)
        a, z0 = end, piece.y[:, -1]
    return sol, events


def step_force(amplitude: float, time: float):
    return lambda t: amplitude if t >= time else 0.0


def undelayed_step(m: float, b: float, k: float, amplitude: float, t: np.ndarray, t_step: float) -> np.ndarray:
    """Closed form of m x'' + b x' + k x = amplitude H(t - t_step) for distinct real poles (overdamped)."""
    disc = b * b - 4 * m * k
    p1, p2 = (-b + math.sqrt(disc)) / (2 * m), (-b - math.sqrt(disc)) / (2 * m)
    s = np.clip(np.asarray(t) - t_step, 0, None)
    x = amplitude / k * (1 - (p2 * np.exp(p1 * s) - p1 * np.exp(p2 * s)) / (p2 - p1))
    return np.where(np.asarray(t) >= t_step, x, 0.0)


def solve_bilateral(*, m: float, b: float, ms: float, ds: float, kc: float, bc: float, tau_f: float, tau_b: float,
                    architecture: str, force, t_end: float, wall=None, hand=None, breakpoints=(),
                    rtol: float = 1e-10) -> Solution:
    """Method-of-steps solution of the bilateral loop, z = [x, v, x_s, v_s], zero history, written from the
    equations of docs/bilateral.md (no code of the testbed):

        F_c(t) = kc (x(t - tau_f) - x_s(t)) + bc (v(t - tau_f) - v_s(t))
        ms x_s'' = -ds v_s + F_c(t) - f(t),   f = kw (x_s - xw) + bw v_s in contact (``wall`` = (xw, kw, bw)), else 0
        m x'' = F_h(t) - b v - F_fb(t - tau_b),   F_fb = f ("position-force") or F_c ("position-position")

    ``wall`` holds the contact permanently (a linear spring-damper, no release: the caller checks f >= 0);
    ``hand`` = (mh, bh, kh): the hand's mass rides on the handle and F_h = kh (x_d - x) - bh v with x_d = force(t).
    Intervals are at most min(tau_f, tau_b) long, cut at ``breakpoints``; DOP853 at ``rtol`` (1e-10 moves the
    solution by 7e-13 m from rtol 1e-13 on a pressing case, measured, at half the cost).
    """
    sol = Solution(4)
    xw, kw, bw = wall if wall is not None else (0.0, 0.0, 0.0)
    mh, bh, kh = hand if hand is not None else (0.0, 0.0, 0.0)

    def coupling(t: float, z_now: np.ndarray) -> float:
        zf = sol(t - tau_f)
        return kc * (zf[0] - z_now[2]) + bc * (zf[1] - z_now[3])

    def contact(z: np.ndarray) -> float:
        return kw * (z[2] - xw) + bw * z[3] if wall is not None else 0.0

    def fed_back(t: float) -> float:
        if t - tau_b <= 0.0:
            return 0.0
        zb = sol(t - tau_b)
        return contact(zb) if architecture == "position-force" else coupling(t - tau_b, zb)

    grid = _grid(t_end, min(tau_f, tau_b), breakpoints)
    z0 = np.zeros(4)
    for a, c in itertools.pairwise(grid):
        w = force(0.5 * (a + c))

        def rhs(t, z, w=w):
            fh = kh * (w - z[0]) - bh * z[1] if hand is not None else w
            a_master = (fh - b * z[1] - fed_back(t)) / (m + mh)
            a_slave = (-ds * z[3] + coupling(t, z) - contact(z)) / ms
            return np.array([z[1], a_master, z[3], a_slave])

        piece = solve_ivp(rhs, (a, c), z0, method="DOP853", rtol=rtol, atol=rtol * 1e-4, dense_output=True)
        sol.add(a, piece.sol)
        z0 = piece.y[:, -1]
    return sol


def held_sample_loop(m: float, b: float, k: float, force: np.ndarray, stamp_steps: np.ndarray,
                     h: float) -> np.ndarray:
    """Positions at the physics instants 0, h, ..., J h of m x'' + b x' = F_h - k x(s*), with F_h = force[j] and
    s* = stamp_steps[j] h (an integer step index, -1: nothing applied, no spring force) held over step j: a packet
    receiver's held-sample loop. Each step is solved in closed form for a constant force F:
    v(t) = F/b + (v0 - F/b) e^(-b t/m), x(t) = x0 + F t / b + (v0 - F/b) (m/b) (1 - e^(-b t/m)) (b > 0)."""
    e = math.exp(-b * h / m)
    x = np.zeros(len(force) + 1)
    xj = vj = 0.0
    for j, (f_h, i) in enumerate(zip(force, stamp_steps, strict=True)):
        f = f_h - (k * x[i] if i >= 0 else 0.0)
        c = vj - f / b
        xj, vj = xj + f * h / b + c * (m / b) * (1.0 - e), f / b + c * e
        x[j + 1] = xj
    return x


def held_force_reference(m: float, b: float, k: float, *, send, arrival, period: float, step: float, steps: int,
                         operator, substeps: int, wall=None, damping: float = 0.0) -> np.ndarray:
    """The handle under a packet stream, integrated exactly: z = [x, v], z' = A z + B (F_h - F_held), with F_h
    held over each control step (``operator[k]``, N) and F_held the remote force of the held sample, constant over
    each physics step of length ``step`` (s). Written without the testbed's receiver or channel:

    - a packet sent at s carries the remote side's sample of the tick floor(s / period) period (its force k x
      there, or the wall's max(0, k (x - x_wall) + c v) while x > x_wall, of this solution);
    - at the start t_i = i step of each physics step the held sample is the one with the newest stamp among the
      packets arrived by t_i (1e-9 s tolerance); none before the first arrival (0 N);
    - a local damping controller (``damping`` c, N s/m) adds u = -c v(t_k), measured at each control instant and
      held over the control step;
    - each step is the exact solution of the linear ODE with its constant input, by the matrix exponential of
      [[A, B], [0, 0]] step (Van Loan).

    Returns z at the step starts 0..steps, shape (steps + 1, 2)."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0], [0.0, -b / m]])
    B = np.array([0.0, 1.0 / m])
    block = np.zeros((3, 3))
    block[:2, :2], block[:2, 2] = A * step, B * step
    E = expm(block)
    phi, gamma = E[:2, :2], E[:2, 2]
    send, arrival = np.asarray(send, dtype=float), np.asarray(arrival, dtype=float)
    arrived = [(a, math.floor(s / period + 1e-6) * period) for s, a in zip(send, arrival, strict=True)
               if math.isfinite(a)]
    arrived.sort(key=lambda pair: pair[0])

    def force(z: np.ndarray) -> float:
        if wall is None:
            return k * z[0]
        x_wall, c = wall
        return max(0.0, k * (z[0] - x_wall) + c * z[1]) if z[0] > x_wall else 0.0

    z = np.zeros((steps + 1, 2))
    held, p = None, 0
    for i in range(steps):
        t = i * step
        while p < len(arrived) and arrived[p][0] <= t + 1e-9:
            if held is None or arrived[p][1] > held:
                held = arrived[p][1]
            p += 1
        f = 0.0 if held is None else force(z[int(round(held / step))])
        u = -damping * z[(i // substeps) * substeps, 1]
        z[i + 1] = phi @ z[i] + gamma * (operator[i // substeps] - f + u)
    return z


def newton_zeros_right(q, re_seeds, im_seeds, *, tol: float = 1e-9, re_min: float = 1e-9) -> set[tuple[float, float]]:
    """The zeros of the analytic function ``q`` (complex -> complex) right of the imaginary axis that Newton's
    method (scipy's ``fsolve`` on the real and imaginary parts) reaches from the grid of seeds re_seeds x im_seeds:
    each as (re, |im|) rounded to 1e-6 (one per conjugate pair), kept where |q| < ``tol`` and re > ``re_min``."""
    import warnings

    from scipy.optimize import fsolve

    found = set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for re in re_seeds:
            for im in im_seeds:
                z = complex(*fsolve(lambda v: [q(complex(*v)).real, q(complex(*v)).imag], [re, im], xtol=1e-13))
                if abs(q(z)) < tol and z.real > re_min:
                    found.add((round(z.real, 6), round(abs(z.imag), 6)))
    return found


def zero_count(found: set[tuple[float, float]]) -> int:
    """How many zeros ``newton_zeros_right``'s pairs stand for: two for a complex pair, one on the real axis."""
    return sum(2 if im > 1e-6 else 1 for _, im in found)
