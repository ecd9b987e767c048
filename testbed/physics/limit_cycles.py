"""The nonlinear side of the sampled virtual wall: encoder quantization, Coulomb friction, the limit cycles they
make (describing-function prediction) and the passivity conditions of Abbott and Okamura and of Diolaiti et al.

The loop (docs/servo-nonlinear.md): a handle of mass m, viscous damping b and Coulomb friction f_c, pressed by
the operator with a constant force F_h towards +x, against a sampled wall: every period T the encoder reads
q_k = Delta round(x_k / Delta), the servo computes F_k = K (q_{k-d} - x_wall) + B vhat_{k-d} (vhat: the exact
velocity, the backward difference of the readings, or that difference through a first-order filter) and holds it
over the period (zero-order hold), pushing towards -x.

The prediction is a harmonic balance on the sampled loop's exact frequency response: x = x0 + A sin(w t); the
quantizer is replaced by its describing function N(A, x0) (it acts on the samples, whose phases are spread
evenly over the cycle when w T / 2 pi is irrational; the continuous-time describing function is then the
sampled one), the Coulomb relay by its equivalent damping 4 f_c / (pi A w) inside the plant, which is then
discretized exactly (zero-order hold); the cycle satisfies 1 + N L_q(e^{jwT}) + L_u(e^{jwT}) = 0 (L_q: the
loop through the quantizer, L_u: the exact-velocity path, which bypasses it) and the mean balance
K (mean q - x_wall) = F_h. Pure functions, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from testbed.config import schema
from testbed.errors import ConfigError

__all__ = [
    "quantize",
    "quantizer_describing_function",
    "quantizer_mean",
    "relay_describing_function",
    "coulomb_equivalent_damping",
    "friction_equivalent_damping",
    "largest_passive_stiffness",
    "passive_with_quantization",
    "diolaiti_coordinates",
    "delayed_viscous_stiffness_bound",
    "rest_count",
    "WallLoop",
    "LimitCycle",
    "zoh_handle_response",
    "loop_response",
    "critical_gain",
    "balance_bias",
    "predict_limit_cycles",
]

VELOCITY_ESTIMATES = schema.VELOCITY_ESTIMATES

#: beyond this many encoder steps of amplitude the quantizer is taken as the identity (N = 1, mean = x0): the
#: error of that is below (Delta / A)^1.5 (under 4e-4 here), and the sums stay short
_FINE = 200.0


def _positive(name: str, value: float, *, zero: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not zero):
        raise ConfigError(f"must be a finite number {'>= 0' if zero else '> 0'}", key=name, value=value)
    return v


# --------------------------------------------------------------------------------------------------------------
# The two nonlinearities and their describing functions
# --------------------------------------------------------------------------------------------------------------


def quantize(x: np.ndarray | float, step: float) -> np.ndarray:
    """The encoder reading of the true position x (m): step round(x / step) (count 0 at x = 0; step 0: exact)."""
    x = np.asarray(x, dtype=float)
    return x.copy() if step == 0.0 else step * np.round(x / step)


def _thresholds(amplitude: float, step: float, bias: float) -> np.ndarray:
    """The count boundaries (n + 1/2) step strictly inside (bias - amplitude, bias + amplitude), m."""
    lo = math.floor((bias - amplitude) / step - 0.5) + 1
    hi = math.ceil((bias + amplitude) / step - 0.5) - 1
    c = (np.arange(lo, hi + 1) + 0.5) * step
    return c[np.abs(c - bias) < amplitude]


def quantizer_describing_function(amplitude: float, step: float, bias: float = 0.0) -> float:
    """N(A, x0): the first-harmonic gain (dimensionless) of the rounding quantizer ``quantize(., step)`` for the input
    x0 + A sin(theta), x0 = ``bias`` (m), A = ``amplitude`` (m) > 0: (1 / (pi A)) times the integral over one period of
    q(x0 + A sin theta) sin theta. Each count boundary c within reach adds (2 step / (pi A)) sqrt(1 - ((c - x0) / A)^2).
    Unbiased (x0 = 0): (4 step / (pi A)) sum over i of sqrt(1 - ((2 i - 1) step / (2 A))^2), 0 below A = step / 2,
    largest 4 / pi at A = step / sqrt 2, tending to 1. ``step`` 0 (exact encoder): 1."""
    A = _positive("amplitude", amplitude)
    step = _positive("step", step, zero=True)
    if step == 0.0 or A > _FINE * step:
        return 1.0
    s = (_thresholds(A, step, bias) - bias) / A
    return float(2.0 * step / (math.pi * A) * np.sum(np.sqrt(1.0 - s * s)))


def quantizer_mean(amplitude: float, step: float, bias: float = 0.0) -> float:
    """The mean (m) of q(x0 + A sin theta) over a period: the count at x0 - A, plus, for each boundary c within reach,
    step times the fraction of the period spent above it, 1/2 - asin((c - x0) / A) / pi. ``amplitude`` 0: q(x0)."""
    A = _positive("amplitude", amplitude, zero=True)
    step = _positive("step", step, zero=True)
    if step == 0.0 or A > _FINE * step:
        return float(bias)
    if A == 0.0:
        return float(quantize(bias, step))
    s = (_thresholds(A, step, bias) - bias) / A
    base = float(quantize(bias - A, step))
    return base + step * float(np.sum(0.5 - np.arcsin(s) / math.pi))


def relay_describing_function(height: float, amplitude: float) -> float:
    """The ideal relay's describing function h sgn(u) for u = A sin theta: 4 h / (pi A) (units of h per unit of u)."""
    return 4.0 * _positive("height", height, zero=True) / (math.pi * _positive("amplitude", amplitude))


def coulomb_equivalent_damping(coulomb: float, amplitude: float, omega: float) -> float:
    """The viscous damping (N s/m) with the first harmonic of Coulomb friction f_c sgn(v) for x = A sin(w t): the
    relay's 4 f_c / (pi A w) on the velocity amplitude A w. f_c in N, A in m, w in rad/s."""
    return relay_describing_function(coulomb, _positive("amplitude", amplitude) * _positive("omega", omega))


def friction_equivalent_damping(coulomb: float, slope: float, amplitude: float, omega: float) -> float:
    """The equivalent viscous damping (N s/m) of a regularized Coulomb friction, f = c v for |v| <= f_c / c and
    f_c sgn(v) beyond (a saturation of slope c = ``slope``, N s/m, on the velocity: MuJoCo's ``frictionloss``
    behaves so, docs/servo-nonlinear.md), for x = A sin(w t): with a = A w and r = f_c / (c a), c if r >= 1, else
    (2 c / pi)(asin r + r sqrt(1 - r^2)). Slope 0: the ideal relay, 4 f_c / (pi A w)."""
    c = _positive("slope", slope, zero=True)
    if c == 0.0:
        return coulomb_equivalent_damping(coulomb, amplitude, omega)
    r = _positive("coulomb", coulomb, zero=True) / (c * _positive("amplitude", amplitude) * _positive("omega", omega))
    if r >= 1.0:
        return c
    return 2.0 * c / math.pi * (math.asin(r) + r * math.sqrt(1.0 - r * r))


# --------------------------------------------------------------------------------------------------------------
# Passivity conditions as the papers state them
# --------------------------------------------------------------------------------------------------------------


def largest_passive_stiffness(b: float, T: float, coulomb: float, step: float) -> float:
    """Abbott and Okamura (IEEE T-RO 21(5), 2005): the virtual wall F = K (q - x_wall) (a spring on the encoder
    reading, no virtual damper, no delay, zero-order hold) on a mass with viscous b (N s/m) and Coulomb friction
    f_c = ``coulomb`` (N), encoder resolution Delta = ``step`` (m), period T (s), is passive if and only if
    K <= min(2 b / T, 2 f_c / Delta). Returns that bound, N/m (Delta 0: 2 b / T alone). See docs/servo-nonlinear.md
    for what of this was read in the paper and what in restatements."""
    b, T = _positive("b", b, zero=True), _positive("T", T)
    coulomb, step = _positive("coulomb", coulomb, zero=True), _positive("step", step, zero=True)
    viscous = 2.0 * b / T
    return viscous if step == 0.0 else min(viscous, 2.0 * coulomb / step)


def passive_with_quantization(K: float, b: float, T: float, coulomb: float, step: float) -> bool:
    """Abbott and Okamura's condition: K <= min(2 b / T, 2 f_c / Delta) (units as ``largest_passive_stiffness``),
    equality within 1e-12 relative (2 * 0.5 / 1e-5 is 99999.99999999999 in floating point)."""
    return _positive("K", K, zero=True) <= largest_passive_stiffness(b, T, coulomb, step) * (1.0 + 1e-12)


def diolaiti_coordinates(K: float, b: float, T: float, coulomb: float, step: float) -> tuple[float, float]:
    """(beta, sigma) = (b / (K T), f_c / (K Delta)): the plane of Diolaiti et al. (IEEE T-RO 22(2), 2006), both
    dimensionless; Abbott and Okamura's condition is beta >= 1/2 and sigma >= 1/2. Delta 0: sigma = inf."""
    K = _positive("K", K)
    beta = _positive("b", b, zero=True) / (K * _positive("T", T))
    step = _positive("step", step, zero=True)
    sigma = math.inf if step == 0.0 else _positive("coulomb", coulomb, zero=True) / (K * step)
    return beta, sigma


def delayed_viscous_stiffness_bound(b: float, T: float, delay: float) -> float:
    """Diolaiti et al.'s dissipation criterion with a loop delay t_d (s): beta >= 1/2 + t_d / T, that is
    K <= b / (T / 2 + t_d) (N/m), for b in N s/m and the period T in s."""
    return _positive("b", b, zero=True) / (_positive("T", T) / 2.0 + _positive("delay", delay, zero=True))


def rest_count(f_operator: float, K: float, step: float, x_wall: float, coulomb: float) -> int | None:
    """The encoder count n at which the pressed handle can rest on the quantized wall, or None: at rest the force
    K (n step - x_wall) is held and friction balances the rest if |F_h - K (n step - x_wall)| <= f_c. The count
    nearest x_wall + F_h / K is the best; so every pressing force has a rest point iff K step <= 2 f_c (Abbott and
    Okamura's 2 f_c / Delta bound seen statically). F_h, f_c in N, K in N/m, step and x_wall in m (step > 0)."""
    K, step = _positive("K", K), _positive("step", step)
    n = round((x_wall + f_operator / K) / step)
    return int(n) if abs(f_operator - K * (n * step - x_wall)) <= _positive("coulomb", coulomb, zero=True) else None


# --------------------------------------------------------------------------------------------------------------
# The sampled loop's frequency response
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WallLoop:
    """The sampled virtual wall pressed by the operator, as the device's servo runs it.

    m: handle mass, kg (> 0). b: its viscous damping, N s/m (>= 0). T: servo period, s (> 0). K: wall stiffness,
    N/m (>= 0). B: wall damping on the velocity estimate, N s/m (>= 0). delay: compute delay, whole periods (>= 0).
    velocity: "exact" (the true velocity at the sample), "backward" ((q_k - q_{k-1}) / T) or "filtered" (that
    through vf_k = a vf_{k-1} + (1 - a) vbd_k, a = exp(-2 pi fc T)); velocity_cutoff: fc, Hz. encoder: Delta, m per
    count (0: exact). coulomb: f_c, N (>= 0). x_wall: wall face, m. f_operator: the operator's constant push
    towards +x, N.
    """

    m: float = 1.0
    b: float = 100.0
    T: float = 1e-3
    K: float = 1e5
    B: float = 0.0
    delay: int = 0
    velocity: str = "backward"
    velocity_cutoff: float = 100.0
    encoder: float = 0.0
    coulomb: float = 0.0
    friction_slope: float = 0.0
    x_wall: float = 0.0
    f_operator: float = 1.0

    def __post_init__(self) -> None:
        _positive("m", self.m)
        _positive("b", self.b, zero=True)
        _positive("T", self.T)
        _positive("K", self.K, zero=True)
        _positive("B", self.B, zero=True)
        _positive("encoder", self.encoder, zero=True)
        _positive("coulomb", self.coulomb, zero=True)
        _positive("friction_slope", self.friction_slope, zero=True)
        _positive("velocity_cutoff", self.velocity_cutoff)
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise ConfigError("must be a whole number of periods >= 0", key="delay", value=self.delay)
        if self.velocity not in VELOCITY_ESTIMATES:
            raise ConfigError(f"must be one of {', '.join(VELOCITY_ESTIMATES)}", key="velocity", value=self.velocity)
        for name in ("x_wall", "f_operator"):
            if not math.isfinite(float(getattr(self, name))):
                raise ConfigError("must be a finite number", key=name, value=getattr(self, name))


def zoh_handle_response(m: float, b: np.ndarray | float, T: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G_x(z), G_v(z)): the exact zero-order-hold discretization of the handle m x'' + b x' = F (F in N, x in m, v in
    m/s), from the held force to the sampled position and velocity, at the points z (b may be an array broadcast
    with z). Closed form: with a = b / m, p = exp(-a T), phi = (1 - p) / a, gx = (T - phi) / (a m), gv = phi / m,
    G_x = (gx (z - p) + phi gv) / ((z - 1)(z - p)), G_v = gv / (z - p); as a -> 0, T^2 (z + 1) / (2 m (z - 1)^2)."""
    a = np.asarray(b, dtype=float) / m
    aT = a * T
    small = aT < 1e-4
    safe = np.where(small, 1.0, a)
    p = np.exp(-aT)
    phi = np.where(small, T * (1.0 - aT / 2.0 + aT * aT / 6.0), -np.expm1(-aT) / safe)
    # (T - phi) / a, by its series where a T is small (the difference cancels)
    rest = np.where(small, T * T * (0.5 - aT / 6.0 + aT * aT / 24.0), (T - phi) / safe)
    gx, gv = rest / m, phi / m
    gxz = (gx * (z - p) + phi * gv) / ((z - 1.0) * (z - p))
    return gxz, gv / (z - p)


def loop_response(loop: WallLoop, omega: np.ndarray, b_total: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """(L_q, L_u) at the frequencies ``omega`` (rad/s, 0 < w <= pi / T) with the handle's damping ``b_total``
    (N s/m; b plus Coulomb's equivalent damping): L_q = z^-d (K + B D(z)) G_x(z), the loop through the encoder (D:
    the velocity estimate's transfer from readings, (1 - 1/z) / T, or that times (1 - a) / (1 - a / z); 0 for the
    exact velocity), and L_u = z^-d B G_v(z), the exact velocity's path (0 otherwise). The wall's force pushes
    towards -x, so the loop closes with a minus sign: 1 + N L_q + L_u = 0 on a cycle. Dimensionless."""
    z = np.exp(1j * np.asarray(omega, dtype=float) * loop.T)
    gx, gv = zoh_handle_response(loop.m, b_total, loop.T, z)
    late = z ** (-loop.delay)
    if loop.velocity == "exact":
        return late * loop.K * gx, late * loop.B * gv
    d = (1.0 - 1.0 / z) / loop.T
    if loop.velocity == "filtered":
        a = math.exp(-2.0 * math.pi * loop.velocity_cutoff * loop.T)
        d = d * (1.0 - a) / (1.0 - a / z)
    return late * (loop.K + loop.B * d) * gx, np.zeros_like(z)


def _friction_damping(loop: WallLoop, amplitude: float, omega: np.ndarray) -> np.ndarray:
    """The friction's equivalent damping (N s/m) at the amplitude A (m) and the frequencies w (rad/s), vectorized."""
    w = np.asarray(omega, dtype=float)
    if loop.coulomb == 0.0:
        return np.zeros_like(w)
    relay = 4.0 * loop.coulomb / (math.pi * amplitude * w)
    c = loop.friction_slope
    if c == 0.0:
        return relay
    r = np.minimum(loop.coulomb / (c * amplitude * w), 1.0)
    return 2.0 * c / math.pi * (np.arcsin(r) + r * np.sqrt(1.0 - r * r))


def _ratio(loop: WallLoop, omega: np.ndarray, amplitude: float) -> np.ndarray:
    """R(w) = -(1 + L_u) / L_q: the quantizer gain N that closes the loop at w (real and > 0 where a cycle can be)."""
    b_total = loop.b + _friction_damping(loop, amplitude, omega)
    lq, lu = loop_response(loop, omega, b_total)
    return -(1.0 + lu) / lq


def critical_gain(loop: WallLoop, amplitude: float, points: int = 600) -> tuple[float, float] | None:
    """(R, w): the smallest quantizer gain R (dimensionless) at which the loop, with Coulomb friction replaced by its
    equivalent damping at the amplitude A (m), has a closed-loop pole on the unit circle, and that pole's frequency w
    (rad/s): the phase crossover where -(1 + L_u) / L_q is real and positive. For an exact encoder (N = 1) the loop
    is stable if R > 1 (R is then K_max / K for B = 0). None when no crossover lies in (0, pi / T]."""
    A = _positive("amplitude", amplitude)
    nyquist = math.pi / loop.T
    w = nyquist * np.logspace(-5.0, 0.0, points)
    w[-1] = nyquist * (1.0 - 1e-9)
    r = _ratio(loop, w, A)
    im = r.imag
    best: tuple[float, float] | None = None
    for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) <= 0.0)[0]:
        if im[i] == 0.0:
            wi = float(w[i])
        else:
            wi = scipy.optimize.brentq(lambda x: float(_ratio(loop, np.array([x]), A)[0].imag),
                                       float(w[i]), float(w[i + 1]), xtol=1e-12 * nyquist)
        ri = _ratio(loop, np.array([wi]), A)[0]
        if ri.real > 0.0 and abs(ri.imag) <= 1e-6 * abs(ri) and (best is None or ri.real < best[0]):
            best = (float(ri.real), wi)
    return best


def balance_bias(loop: WallLoop, amplitude: float) -> float:
    """x0 (m): the centre of a cycle of amplitude A (m) at which the mean wall force balances the operator's push,
    K (mean q - x_wall) = F_h (friction and the damper average to zero over a symmetric cycle). The mean is
    increasing and continuous in x0 (A > 0); Brent's method to 1e-12 of a step."""
    target = loop.x_wall + loop.f_operator / loop.K
    step, A = loop.encoder, _positive("amplitude", amplitude)
    if step == 0.0 or A > _FINE * step:
        return target
    # at x0 = target -+ (A + step) the mean is at least step / 2 below / above the target
    return float(scipy.optimize.brentq(lambda x0: quantizer_mean(A, step, x0) - target,
                                       target - A - step, target + A + step, xtol=1e-12 * step))


# --------------------------------------------------------------------------------------------------------------
# Harmonic balance: the predicted cycles
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LimitCycle:
    """One predicted cycle x = x0 + A sin(w t) of the pressed wall.

    amplitude: A, m. frequency: w / 2 pi, Hz. bias: x0, m. gain: the quantizer's describing function there
    (dimensionless). stable: neighbouring amplitudes return to it (the quantizer gain N(A) falls through the
    critical gain R(A) as A grows); an unstable cycle is a threshold: smaller oscillations die out, larger ones grow.
    contact: the wall force stays > 0 over the cycle (K (x0 - A - x_wall) - B A w > 0), as the prediction assumes.
    samples_per_period: 2 pi / (w T); near 2 the sampled describing function is far from the continuous one.
    """

    amplitude: float
    frequency: float
    bias: float
    gain: float
    stable: bool
    contact: bool
    samples_per_period: float


def _mismatch(loop: WallLoop, amplitude: float, fixed: tuple[float, float] | None = None) -> tuple[float, float] | None:
    """(N(A, x0(A)) - R(A), w(A)): positive where the quantizer's gain exceeds the critical gain (oscillations of
    amplitude A grow), negative where they decay. ``fixed``: R and w when they do not depend on A (no friction)."""
    crit = fixed if fixed is not None else critical_gain(loop, amplitude)
    if crit is None:
        return None
    gain = quantizer_describing_function(amplitude, loop.encoder, balance_bias(loop, amplitude))
    return gain - crit[0], crit[1]


def predict_limit_cycles(loop: WallLoop, amplitudes: tuple[float, float] | None = None,
                         points: int = 240) -> tuple[LimitCycle, ...]:
    """The cycles of the harmonic balance 1 + N(A, x0) L_q + L_u = 0, K (mean q - x_wall) = F_h, with Coulomb
    friction as its equivalent damping: the amplitudes A (m) where N(A, x0(A)) crosses the critical gain R(A) on a
    log grid of ``points`` amplitudes over ``amplitudes`` (m; default from a thousandth of a step, or 1e-9 m for an
    exact encoder, to 0.1 m), refined by Brent's method; smallest amplitude first. The describing function assumes a
    near-sinusoidal x with no sticking: a cycle at a few samples per period, or one whose velocity would stop long
    against the friction, is only indicative (docs/servo-nonlinear.md)."""
    if loop.K == 0.0:
        return ()
    lo, hi = amplitudes if amplitudes is not None else (loop.encoder * 1e-3 if loop.encoder > 0 else 1e-9, 0.1)
    grid = np.logspace(math.log10(_positive("amplitude", lo)), math.log10(_positive("amplitude", hi)), points)
    fixed = critical_gain(loop, 1.0) if loop.coulomb == 0.0 else None  # without friction R does not depend on A
    if loop.coulomb == 0.0 and fixed is None:
        return ()
    values = [_mismatch(loop, float(a), fixed) for a in grid]
    cycles = []
    for i in range(points - 1):
        left, right = values[i], values[i + 1]
        if left is None or right is None or np.sign(left[0]) == np.sign(right[0]) or left[0] == 0.0:
            continue

        def h(log_a: float) -> float:
            got = _mismatch(loop, math.exp(log_a), fixed)
            return math.nan if got is None else got[0]

        a0, a1 = math.log(grid[i]), math.log(grid[i + 1])
        try:
            root = math.exp(scipy.optimize.brentq(h, a0, a1, xtol=1e-13))
        except ValueError:  # a NaN inside the bracket (no crossover there): keep the grid's midpoint
            root = math.exp(0.5 * (a0 + a1))
        got = _mismatch(loop, root, fixed)
        if got is None:
            continue
        w = got[1]
        x0 = balance_bias(loop, root)
        cycles.append(LimitCycle(
            amplitude=root, frequency=w / (2.0 * math.pi), bias=x0,
            gain=quantizer_describing_function(root, loop.encoder, x0),
            stable=bool(left[0] > 0.0 > right[0]),
            contact=bool(loop.K * (x0 - root - loop.x_wall) - loop.B * root * w > 0.0),
            samples_per_period=2.0 * math.pi / (w * loop.T)))
    return tuple(cycles)
