"""The transparency of a bilateral loop, exact (docs/transparency.md): each architecture's two-port as a hybrid matrix
H(j omega) built from the loop's continuous-time equations with both channels' delays as e^{-s tau}, the impedance
the operator feels against an environment, its range (free space to a rigid wall), the transparency error, the
perceived mass, damping and stiffness, and Llewellyn's absolute stability.

Convention (Lawrence 1993; Hashtrudi-Zaad and Salcudean 2001), every quantity along x, positive toward the wall:

    [F_h; -v_e] = H [v_h; F_e],    F_e = Z_e v_e

v_h the handle's velocity (m/s), F_h the operator's force on it (N), v_e the slave's velocity (m/s), F_e the force
the slave exerts on the environment (N; the wall's contact force f_contact), Z_e the environment's impedance
(N s/m; a wall of stiffness k and damping b: Z_e = b + k / s). The felt impedance is

    Z_t = F_h / v_h = (h11 + det(H) Z_e) / (1 + h22 Z_e),   Z_t,min = h11 (free space),   Z_t,max = det(H) / h22

(the rigid wall, Z_e -> infinity). The ideal two-port is H = [[0, 1], [-1, 0]]: Z_t = Z_e. The power entering the
two-port is F_h v_h - F_e v_e = [F_h; -v_e] . [v_h; F_e], so H + H^* >= 0 is passivity. Impedances are of
velocity: the master Z_m = m s + b, the slave Z_s = mass s + damping, the coupling C = coupling_b + coupling_k / s.

Position-force, position-position: ``docs/bilateral.md``'s equations, linearized (their constant wall offset drops
out of an impedance). The four-channel scheme and the wave-variable channel: docs/transparency.md; the simulated
loop runs all four (``bilateral.py``; its wave loop's two-port is ``wave_port``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.physics.bilateral import FourChannel, Remote
from testbed.physics.plant import ImpedanceParams

#: the architectures of ``hybrid`` (beside "wave-port", the simulated wave loop's own two-port)
ARCHITECTURES = ("position-force", "position-position", "four-channel", "wave")
#: the low band (rad/s) where ``perceived`` fits mass, damping and stiffness to the felt impedance
FIT_BAND = (0.1, 1.0)
#: points of the fit over FIT_BAND (log-spaced)
FIT_POINTS = 9

#: the four-channel gains that make the loop transparent without delay (``FourChannel``'s defaults)
TRANSPARENT = FourChannel()

Environment = Callable[[np.ndarray], Any] | complex | float | np.ndarray


# ------------------------------------------------------------------------------------------------ the parts


def laplace(omega) -> np.ndarray:
    """s = j omega (rad/s) as a complex array; omega must be > 0 (the coupling's k / s has a pole at 0). A complex
    omega is s / j: the formulas hold at any s (a characteristic root, for one)."""
    w = np.atleast_1d(np.asarray(omega))
    return 1j * (w.astype(complex) if np.iscomplexobj(w) else w.astype(float))


def master_impedance(params: ImpedanceParams, s: np.ndarray) -> np.ndarray:
    """Z_m = m s + b (N s/m): the handle's mass and damping (``params.k`` is the spring loop's, not used here)."""
    return params.m * s + params.b


def slave_impedance(remote: Remote, s: np.ndarray) -> np.ndarray:
    """Z_s = mass s + damping (N s/m): the slave body on its slide joint."""
    return remote.mass * s + remote.damping


def coupling_impedance(remote: Remote, s: np.ndarray) -> np.ndarray:
    """C = coupling_b + coupling_k / s (N s/m): the PD coupling, a force per velocity difference."""
    return remote.coupling_b + remote.coupling_k / s


def matrix(h11, h12, h21, h22) -> np.ndarray:
    """H (n, 2, 2), complex, from its four entries (scalars or arrays of one length)."""
    h11, h12, h21, h22 = np.broadcast_arrays(h11, h12, h21, h22)
    return np.stack([np.stack([h11, h12], axis=-1), np.stack([h21, h22], axis=-1)], axis=-2).astype(complex)


# ------------------------------------------------------------------------------------------------ architectures


def position_force(params: ImpedanceParams, remote: Remote, omega, tau_f: float, tau_b: float) -> np.ndarray:
    """H (n, 2, 2) of the position-force loop: the master feels the contact force tau_b late.

    Master: Z_m v_h = F_h - e^{-s tau_b} F_e; slave: Z_s v_e = C (e^{-s tau_f} v_h - v_e) - F_e. So
    h11 = Z_m, h12 = e^{-s tau_b}, h21 = -C e^{-s tau_f} / (Z_s + C), h22 = 1 / (Z_s + C), and
    Z_t = Z_m + C e^{-s T} Z_e / (Z_s + C + Z_e) with T = tau_f + tau_b."""
    s = laplace(omega)
    zm, zs, c = master_impedance(params, s), slave_impedance(remote, s), coupling_impedance(remote, s)
    return matrix(zm, np.exp(-s * tau_b), -c * np.exp(-s * tau_f) / (zs + c), 1.0 / (zs + c))


def position_position(params: ImpedanceParams, remote: Remote, omega, tau_f: float, tau_b: float) -> np.ndarray:
    """H (n, 2, 2) of the position-position loop: the master feels the coupling force F_c, tau_b late.

    F_c = C (e^{-s tau_f} v_h - v_e) at the slave; master: Z_m v_h = F_h - e^{-s tau_b} F_c; slave:
    Z_s v_e = F_c - F_e. So h11 = Z_m + C e^{-s T} Z_s / (Z_s + C), h12 = C e^{-s tau_b} / (Z_s + C),
    h21 = -C e^{-s tau_f} / (Z_s + C), h22 = 1 / (Z_s + C), and Z_t = Z_m + C e^{-s T} (Z_s + Z_e) / (Z_s + C + Z_e)."""
    s = laplace(omega)
    zm, zs, c = master_impedance(params, s), slave_impedance(remote, s), coupling_impedance(remote, s)
    return matrix(zm + c * np.exp(-s * (tau_f + tau_b)) * zs / (zs + c), c * np.exp(-s * tau_b) / (zs + c),
                  -c * np.exp(-s * tau_f) / (zs + c), 1.0 / (zs + c))


def four_channel(params: ImpedanceParams, remote: Remote, omega, tau_f: float, tau_b: float,
                 gains: FourChannel = TRANSPARENT) -> np.ndarray:
    """H (n, 2, 2) of the four-channel scheme (``FourChannel``). With Z_cm = Z_m + C_m, Z_cs = Z_s + C_s,
    D = (1 + C_6) Z_cs - C_3 C_4 e^{-s T}:

        h11 = (Z_cs Z_cm + C_1 C_4 e^{-s T}) / D           h12 = e^{-s tau_b} (C_2 Z_cs - C_4 (1 + C_5)) / D
        h21 = -e^{-s tau_f} (C_1 (1 + C_6) + C_3 Z_cm) / D   h22 = ((1 + C_5)(1 + C_6) - C_2 C_3 e^{-s T}) / D

    With the transparent gains and no delay: H = [[0, 1], [-1, 0]], Z_t = Z_e."""
    s = laplace(omega)
    zm, zs = master_impedance(params, s), slave_impedance(remote, s)
    zcm = zm + gains.master_b + gains.master_k / s
    zcs = zs + coupling_impedance(remote, s)
    c1, c4 = gains.c1 * zcs, -gains.c4 * zcm
    c2, c3 = gains.force_back, gains.force_forward
    ef, eb = np.exp(-s * tau_f), np.exp(-s * tau_b)
    e = ef * eb
    d = (1.0 + gains.c6) * zcs - c3 * c4 * e
    return matrix((zcs * zcm + c1 * c4 * e) / d, eb * (c2 * zcs - c4 * (1.0 + gains.c5)) / d,
                  -ef * (c1 * (1.0 + gains.c6) + c3 * zcm) / d, ((1.0 + gains.c5) * (1.0 + gains.c6) - c2 * c3 * e) / d)


def wave_channel(b: float, omega, tau_f: float, tau_b: float) -> np.ndarray:
    """H (n, 2, 2) of the wave-variable channel alone (Niemeyer and Slotine), wave impedance b (N s/m).

    Waves u = (F + b v) / sqrt(2 b) forward, w = (F - b v) / sqrt(2 b) back, at the master's port (F_m, v_m) and
    the slave's (F_s, v_s); u_s = e^{-s tau_f} u_m, w_m = e^{-s tau_b} w_s. With E = e^{-s T}:
    h11 = b (1 - E) / (1 + E) = b tanh(s T / 2), h12 = 2 e^{-s tau_b} / (1 + E), h21 = -2 e^{-s tau_f} / (1 + E),
    h22 = tanh(s T / 2) / b: a lossless line (Re h11 = Re h22 = 0, h12 = -conj(h21))."""
    s = laplace(omega)
    e = np.exp(-s * (tau_f + tau_b))
    t = (1.0 - e) / (1.0 + e)
    return matrix(b * t, 2.0 * np.exp(-s * tau_b) / (1.0 + e), -2.0 * np.exp(-s * tau_f) / (1.0 + e), t / b)


def wave(params: ImpedanceParams, remote: Remote, omega, tau_f: float, tau_b: float, b: float) -> np.ndarray:
    """H (n, 2, 2) of wave-variable teleoperation: the master (Z_m) on the channel's first port (F_h = Z_m v_h + F_m),
    the channel's velocity v_s tracked by the slave's PD coupling (F_s = C (v_s - v_e), Z_s v_e = F_s - F_e).
    With the channel's h and G = Z_s + C + C Z_s h22:

        H11 = Z_m + h11 - h12 h21 C Z_s / G,  H12 = h12 C / G,  H21 = h21 C / G,  H22 = (1 + C h22) / G

    (without delay the channel is ideal and this is the position-position loop's H)."""
    s = laplace(omega)
    h = wave_channel(b, omega, tau_f, tau_b)
    zm, zs, c = master_impedance(params, s), slave_impedance(remote, s), coupling_impedance(remote, s)
    g = zs + c + c * zs * h[:, 1, 1]
    return matrix(zm + h[:, 0, 0] - h[:, 0, 1] * h[:, 1, 0] * c * zs / g, h[:, 0, 1] * c / g, h[:, 1, 0] * c / g,
                  (1.0 + c * h[:, 1, 1]) / g)


def wave_port(params: ImpedanceParams, remote: Remote, omega, tau_f: float, tau_b: float, b: float) -> np.ndarray:
    """H (n, 2, 2) of the simulated wave loop (docs/bilateral.md, "Wave variables"): the master (Z_m) on the channel's
    first port, the slave body itself on the second (its velocity the port's, F_s the channel's force on it:
    Z_s v_e = F_s - F_e; no PD coupling). With the channel's h and G = 1 + h22 Z_s:

        H11 = Z_m + h11 - h12 h21 Z_s / G,  H12 = h12 / G,  H21 = h21 / G,  H22 = h22 / G

    (``wave`` in the limit of an infinitely stiff coupling; the drift correction, ``wave_drift_k``, is not in it)."""
    s = laplace(omega)
    h = wave_channel(b, omega, tau_f, tau_b)
    zm, zs = master_impedance(params, s), slave_impedance(remote, s)
    g = 1.0 + h[:, 1, 1] * zs
    return matrix(zm + h[:, 0, 0] - h[:, 0, 1] * h[:, 1, 0] * zs / g, h[:, 0, 1] / g, h[:, 1, 0] / g, h[:, 1, 1] / g)


def hybrid(architecture: str, params: ImpedanceParams, remote: Remote, omega, tau_f: float, tau_b: float, *,
           gains: FourChannel = TRANSPARENT, wave_impedance: float | None = None) -> np.ndarray:
    """H (n, 2, 2) of ``architecture`` (one of ARCHITECTURES) at the angular frequencies ``omega`` (rad/s, > 0)
    with the forward and backward delays tau_f, tau_b (s). ``wave_impedance`` (N s/m) is the wave's b; "wave" is
    the slave tracking the channel through its PD coupling (``wave``), "wave-port" the simulated loop's slave on the
    port itself (``wave_port``)."""
    if architecture == "position-force":
        return position_force(params, remote, omega, tau_f, tau_b)
    if architecture == "position-position":
        return position_position(params, remote, omega, tau_f, tau_b)
    if architecture == "four-channel":
        return four_channel(params, remote, omega, tau_f, tau_b, gains)
    if architecture in ("wave", "wave-port"):
        if wave_impedance is None:
            raise ValueError("the wave architecture needs its wave impedance b")
        loop = wave_port if architecture == "wave-port" else wave
        return loop(params, remote, omega, tau_f, tau_b, wave_impedance)
    raise ValueError(f"architecture {architecture!r}: one of {', '.join(ARCHITECTURES)}")


# ------------------------------------------------------------------------------------------------ impedances


def wall(k: float, b: float, omega) -> np.ndarray:
    """Z_e = b + k / (j omega) (N s/m) of a spring k (N/m) and damper b (N s/m); free space is k = b = 0."""
    return b + k / laplace(omega)


def environment_values(z_e: Environment, omega) -> np.ndarray:
    """Z_e at ``omega`` (complex, N s/m) from a callable of omega (rad/s), a scalar, or an array of omega's
    length; np.inf is the rigid wall."""
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    value = z_e(w) if callable(z_e) else z_e
    return np.broadcast_to(np.asarray(value, dtype=complex), w.shape).copy()


def felt_impedance(h: np.ndarray, z_e: np.ndarray) -> np.ndarray:
    """Z_t = (h11 + det(H) Z_e) / (1 + h22 Z_e) (N s/m); where Z_e is infinite, the rigid wall's det(H) / h22."""
    z = np.asarray(z_e, dtype=complex)
    det = h[..., 0, 0] * h[..., 1, 1] - h[..., 0, 1] * h[..., 1, 0]
    rigid = np.isinf(z)
    safe = np.where(rigid, 0.0, z)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(rigid, det / h[..., 1, 1], (h[..., 0, 0] + det * safe) / (1.0 + h[..., 1, 1] * safe))


def z_t_min(h: np.ndarray) -> np.ndarray:
    """Z_t,min = h11 (N s/m): what the operator feels in free space (Z_e = 0)."""
    return h[..., 0, 0]


def z_t_max(h: np.ndarray) -> np.ndarray:
    """Z_t,max = det(H) / h22 (N s/m): the rigid wall (the limit Z_e -> infinity)."""
    return felt_impedance(h, np.full(h.shape[:-2], np.inf))


def z_width(h: np.ndarray) -> np.ndarray:
    """|Z_t,max / Z_t,min| (1): Colgate's Z-width, the span of impedances the two-port renders, per frequency."""
    return np.abs(z_t_max(h) / z_t_min(h))


def transparency_error(z_t: np.ndarray, z_e: np.ndarray) -> np.ndarray:
    """|Z_t / Z_e - 1| (1) per frequency; NaN where Z_e = 0 (free space: no ratio; Z_t itself is the error)."""
    z_e = np.asarray(z_e, dtype=complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(z_e == 0, np.nan, np.abs(z_t / np.where(z_e == 0, 1.0, z_e) - 1.0))


def band_errors(omega, error: np.ndarray) -> list[dict[str, Any]]:
    """The transparency error per decade of ``omega`` (rad/s): ``band`` [lo, hi) rad/s, ``max`` and ``mean`` over
    the points in it (None in free space)."""
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    decades = np.floor(np.log10(w) + 1e-12)
    out = []
    for d in np.unique(decades):
        pick = decades == d
        e = error[pick]
        finite = bool(np.all(np.isfinite(e)))
        out.append({"band": [float(10.0 ** d), float(10.0 ** (d + 1))], "points": int(pick.sum()),
                    "max": float(np.max(e)) if finite else None, "mean": float(np.mean(e)) if finite else None})
    return out


@dataclass(frozen=True)
class Perceived:
    """A felt impedance as Z(s) ~ mass s + damping + stiffness / s over a low band: kg, N s/m, N/m."""

    mass: float
    damping: float
    stiffness: float


def perceived(z: Callable[[np.ndarray], np.ndarray], band: tuple[float, float] = FIT_BAND,
              points: int = FIT_POINTS) -> Perceived:
    """Least-squares fit of Re Z = damping and Im Z = mass omega - stiffness / omega over ``points`` log-spaced
    frequencies of ``band`` (rad/s); ``z`` maps omega (rad/s) to Z (N s/m). Exact for a mass-damper-spring; for
    a delayed loop the terms of order omega^2 (T omega)^2 and past are the fit's error."""
    w = np.geomspace(band[0], band[1], points)
    values = np.asarray(z(w), dtype=complex)
    if not np.all(np.isfinite(values)):  # an ideal two-port's rigid wall: no finite fit
        return Perceived(math.nan, math.nan, math.nan)
    a = np.column_stack([w, -1.0 / w])
    scale = np.linalg.norm(a, axis=0)
    (mass, stiffness), *_ = np.linalg.lstsq(a / scale, values.imag, rcond=None)
    return Perceived(float(mass / scale[0]), float(np.mean(values.real)), float(stiffness / scale[1]))


# ------------------------------------------------------------------------------------------------ Llewellyn


def llewellyn_eta(h: np.ndarray) -> np.ndarray:
    """eta = (2 Re h11 Re h22 - Re(h12 h21)) / |h12 h21| (1) per frequency: >= 1 (with Re h11, Re h22 >= 0) is
    Llewellyn's absolute stability; a lossless two-port has eta = 1."""
    p = h[..., 0, 1] * h[..., 1, 0]
    return (2.0 * h[..., 0, 0].real * h[..., 1, 1].real - p.real) / np.abs(p)


@dataclass(frozen=True)
class Denominator:
    """The denominator of a hybrid parameter as a quasi-polynomial q(s) = P0(s) - P1(s) e^{-s delay}: P0, P1 real
    polynomials (coefficients, highest power first), ``delay`` (s). Its zeros are the parameter's poles (counted
    as such: a zero the numerator shares would cancel; none does for the architectures here)."""

    p0: tuple[float, ...]
    p1: tuple[float, ...]
    delay: float


def _poly(*coefficients: float) -> tuple[float, ...]:
    return tuple(float(c) for c in coefficients)


def denominators(architecture: str, params: ImpedanceParams, remote: Remote, tau_f: float, tau_b: float, *,
                 gains: FourChannel = TRANSPARENT,
                 wave_impedance: float | None = None) -> dict[str, Denominator | None]:
    """The denominators of h11 and h22 (None: a polynomial, no finite pole) of ``hybrid``'s two-port, cleared of
    s (the coupling's k / s) and of common factors (docs/transparency.md, "Llewellyn's absolute stability"). With
    q_s = mass s^2 + (damping + coupling_b) s + coupling_k (the slave's PD loop), E = e^{-s T}:

    - position-force: h11 = Z_m (none), h22 = s / q_s; position-position: h11 = Z_m + E (s C Z_s) / q_s, h22 as
      position-force: both q_s;
    - four-channel: s D = (1 + C_6) s Z_cs + C_3 c4 s Z_cm E, for both;
    - wave (the PD-tracked slave): the channel's tanh(s T / 2) poles cancel in the terminated loop (the numerator
      of H11 vanishes where E = -1), leaving s b G' = (b q_s + r) + (b q_s - r) E with r = s C Z_s;
    - wave-port (the slave on the port): b G' = (b + Z_s) + (b - Z_s) E."""
    q_s = _poly(remote.mass, remote.damping + remote.coupling_b, remote.coupling_k)
    sc = _poly(remote.coupling_b, remote.coupling_k)
    trip = tau_f + tau_b
    if architecture == "position-force":
        return {"h11": None, "h22": Denominator(q_s, (0.0,), trip)}
    if architecture == "position-position":
        return {"h11": Denominator(q_s, (0.0,), trip), "h22": Denominator(q_s, (0.0,), trip)}
    if architecture == "four-channel":
        s_zcm = _poly(params.m, params.b + gains.master_b, gains.master_k)
        d = Denominator(tuple((1.0 + gains.c6) * c for c in q_s),
                        tuple(-gains.force_forward * gains.c4 * c for c in s_zcm), trip)
        return {"h11": d, "h22": d}
    if architecture in ("wave", "wave-port"):
        if wave_impedance is None:
            raise ValueError("the wave architecture needs its wave impedance b")
        b = wave_impedance
        if architecture == "wave-port":
            d = Denominator(_poly(remote.mass, remote.damping + b), _poly(remote.mass, remote.damping - b), trip)
        else:
            r = np.polymul(sc, _poly(remote.mass, remote.damping))
            bq = b * np.asarray(q_s)
            d = Denominator(tuple(float(c) for c in bq + r), tuple(float(c) for c in r - bq), trip)
        return {"h11": d, "h22": d}
    raise ValueError(f"architecture {architecture!r}: one of {', '.join(ARCHITECTURES)}")


def _on_axis_squared(p: np.ndarray) -> np.ndarray:
    """|P(j omega)|^2 as a polynomial in omega (coefficients, highest first; real): P(j omega) has the coefficients
    a_k j^k in omega, times its conjugate's."""
    n = p.size - 1
    c = p * (1j ** np.arange(n, -1, -1))
    return np.real(np.polymul(c, np.conj(c)))


def closed_rhp_zeros(q: Denominator) -> dict[str, Any]:
    """The zeros of q(s) = P0(s) - P1(s) e^{-s delay} in the closed right half plane (Re s >= 0): ``count`` (an int;
    None: infinitely many or undecided), ``free`` (none there: true; some: false; None: undecided, or zeros on the
    axis, whose residues are not checked), ``method`` and ``reason`` (why not counted; None when counted). In turn:

    - P1 = 0: the polynomial P0's roots;
    - deg P1 < deg P0, or equal with |lead P1| < |lead P0|: the argument principle (``dde.right_half_plane_zeros``);
    - |lead P1| > |lead P0|: a neutral equation whose difference part is unstable: infinitely many;
    - |lead P1| = |lead P0| (the difference part of gain 1, its chain of zeros approaching the axis): on the axis
      |e^{-s delay}| = 1, so the side of the chain is the sign of W(omega) = |P0(j omega)|^2 - |P1(j omega)|^2 at
      large omega (zeros where e^{-s delay} = P0 / P1: Re s > 0 when |P0 / P1| < 1): W < 0 there, infinitely many
      right of the axis; W > 0 for every omega > 0 and P0 without zeros in the closed right half plane: none (the
      delay-independent bound: |P1 e^{-s delay} / P0| < 1 in the open right half plane and on the axis, q != 0 at
      the zeros of W checked directly); W = 0 identically: zeros on the axis (a lossless termination); else
      undecided."""
    from testbed.errors import ConfigError, ConvergenceError
    from testbed.physics.dde import right_half_plane_zeros

    a = np.trim_zeros(np.asarray(q.p0, dtype=float), "f")
    b = np.trim_zeros(np.asarray(q.p1, dtype=float), "f")
    if b.size == 0 or q.delay == 0.0:
        poly = a if b.size == 0 else np.polysub(a, b)
        roots = np.roots(poly)
        tol = 1e-9 * max(1.0, float(np.max(np.abs(roots)))) if roots.size else 0.0
        n = int(np.sum(roots.real >= -tol))
        return {"count": n, "free": n == 0, "method": "polynomial roots", "reason": None}
    if b.size < a.size or abs(b[0]) < abs(a[0]) * (1.0 - 1e-12):
        try:
            n = right_half_plane_zeros(a, b, q.delay)
            return {"count": n, "free": n == 0, "method": "argument principle", "reason": None}
        except ConvergenceError:
            return {"count": None, "free": None, "method": "argument principle",
                    "reason": "a zero on the imaginary axis (its residue not checked)"}
        except ConfigError as e:  # not expected here: the class was checked above
            return {"count": None, "free": None, "method": "argument principle", "reason": str(e)}
    if abs(b[0]) > abs(a[0]) * (1.0 + 1e-12):
        return {"count": None, "free": False, "method": "neutral chain",
                "reason": f"infinitely many: the difference part has gain |lead P1 / lead P0| = "
                          f"{abs(b[0] / a[0]):.6g} > 1"}
    w = np.trim_zeros(np.polysub(_on_axis_squared(a), _on_axis_squared(b)), "f")
    scale = float(np.max(np.abs(_on_axis_squared(a))))
    w[np.abs(w) <= 1e-12 * scale] = 0.0
    w = np.trim_zeros(w, "f")
    if w.size == 0:
        return {"count": None, "free": None, "method": "neutral chain", "reason": "zeros on the imaginary axis: "
                "|P0| = |P1| all along it (a lossless termination; their residues not checked)"}
    if w[0] < 0:
        return {"count": None, "free": False, "method": "neutral chain",
                "reason": "infinitely many: the chain of the difference part of gain 1 approaches the imaginary "
                          "axis from the right (|P1| > |P0| at large omega)"}
    p0_free = not np.any(np.roots(a).real >= 0.0) if a.size > 1 else True
    crossings = np.sort(np.roots(w))
    real = np.unique(crossings[(np.abs(crossings.imag) <= 1e-9 * np.maximum(1.0, np.abs(crossings)))
                               & (crossings.real >= 0.0)].real)
    probes = np.concatenate([[0.5 * real[0]] if real.size and real[0] > 0 else [], 0.5 * (real[:-1] + real[1:]),
                             [2.0 * real[-1] + 1.0] if real.size else [1.0]])
    positive = bool(np.all(np.polyval(w, probes) > 0.0))

    def q_at(x: np.ndarray) -> np.ndarray:
        s = 1j * x
        return np.polyval(a, s) - np.polyval(b, s) * np.exp(-s * q.delay)

    touch = bool(real.size and np.any(np.abs(q_at(real)) <= 1e-9 * np.abs(np.polyval(a, 1j * real)) + 1e-300))
    if p0_free and positive and not touch:
        return {"count": 0, "free": True, "method": "delay-independent bound", "reason": None}
    return {"count": None, "free": None, "method": "neutral chain",
            "reason": "undecided: the difference part has gain 1 and |P1| reaches |P0| on the axis"}


def pole_conditions(architecture: str, params: ImpedanceParams, remote: Remote, tau_f: float, tau_b: float, *,
                    gains: FourChannel = TRANSPARENT, wave_impedance: float | None = None) -> dict[str, Any]:
    """The poles of h11 and h22 in the closed right half plane (``denominators``, ``closed_rhp_zeros``): per
    parameter ``count`` (0 for a polynomial), ``free``, ``method``, ``reason``."""
    out = {}
    for name, q in denominators(architecture, params, remote, tau_f, tau_b, gains=gains,
                                wave_impedance=wave_impedance).items():
        out[name] = {"count": 0, "free": True, "method": "polynomial (no finite pole)", "reason": None} if q is None \
            else closed_rhp_zeros(q)
    return out


#: Llewellyn's conditions in the order they are checked (``absolute_stability``'s ``first_failing``)
CONDITIONS = ("h11_poles", "h22_poles", "re_h11", "re_h22", "eta")


def absolute_stability(omega, h: np.ndarray, poles: dict[str, Any] | None = None) -> dict[str, Any]:
    """Llewellyn's criterion in Hashtrudi-Zaad and Salcudean's form: h11 and h22 without poles in the closed right
    half plane (``poles``: ``pole_conditions``' answer; None: not checked), Re h11 >= 0, Re h22 >= 0 and eta >= 1
    at every omega of the grid ``omega`` (rad/s). ``eta_min``, ``omega_eta_min`` (rad/s), ``re_h11_min``,
    ``re_h22_min`` (N s/m, m/(N s)); ``h11_rhp_poles``, ``h22_rhp_poles`` (counts, None where not counted) with
    ``h11_poles_reason``, ``h22_poles_reason``; ``conditions`` (per CONDITIONS: true, false, or None where
    undecided or not checked) and ``first_failing`` (the first of CONDITIONS that is false, else the first
    undecided, else None), ``omega_first_fails`` (per frequency condition, the lowest omega where it fails, rad/s;
    None where it holds); ``absolutely_stable`` (every condition true; None when only undecided ones remain)."""
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    eta = llewellyn_eta(h)
    i = int(np.argmin(eta))
    re11, re22 = h[..., 0, 0].real, h[..., 1, 1].real
    tol = 1e-12
    fails = {"re_h11": re11 < -tol, "re_h22": re22 < -tol, "eta": eta < 1.0 - tol}
    conditions: dict[str, bool | None] = {}
    out: dict[str, Any] = {"eta_min": float(eta[i]), "omega_eta_min": float(w[i]),
                           "re_h11_min": float(np.min(re11)), "re_h22_min": float(np.min(re22))}
    for name in ("h11", "h22"):
        facts = (poles or {}).get(name)
        count = None if facts is None else facts["count"]
        out[f"{name}_rhp_poles"] = count
        out[f"{name}_poles_reason"] = "not checked" if facts is None else facts["reason"]
        conditions[f"{name}_poles"] = None if facts is None else facts["free"]
    for name, bad in fails.items():
        conditions[name] = not bool(np.any(bad))
    out["conditions"] = conditions
    out["omega_first_fails"] = {name: float(w[np.argmax(bad)]) if np.any(bad) else None for name, bad in fails.items()}
    failing = [c for c in CONDITIONS if conditions[c] is False]
    undecided = [c for c in CONDITIONS if conditions[c] is None]
    out["first_failing"] = failing[0] if failing else undecided[0] if undecided else None
    out["absolutely_stable"] = False if failing else None if undecided else True
    return out
