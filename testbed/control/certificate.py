"""The network certificate of a designed controller: its exact delayed closed loop proven stable (with a decay
rate) for every delay signal tau(t) in [tau_lo, tau_hi] whose rate is at most 1 (the sawtooth of a packet
channel: the age of the held sample), by the Lyapunov-Krasovskii LMIs of ``krasovskii`` (docs/control.md, "A
certificate that covers the network").

The loop: m v' = F_h + u - b v - k x(t - tau(t)), u = -K_x(tau_hat(t)) x - K_v(tau_hat(t)) v (+ K_f F_h, which
does not enter stability), tau_hat the controller's schedule, |tau_hat - tau| <= epsilon (the timestamp
estimator: the age of the applied sample, read at the control instant and held over the control step, so
epsilon = one physics step plus one control step). In w = [v, x]: w' = A0(K(t)) w + A1 w(t - tau(t)),
A0(K) = [[-(b + K_v)/m, -K_x/m], [1, 0]], A1 = [[0, -k/m], [0, 0]]: affine in the physical gains, so the loop
lies in the convex hull of the vertex systems at the vertices of the hull of the gain curve
{(K_x, K_v)(s) : s in [tau_lo - epsilon, tau_hi + epsilon] clamped to the design's grid}. The gain curve is
piecewise quadratic (weights linear between grid delays, K_x = k1 + k2 a1 a product of two linear functions):
each piece lies in the hull of its three Bezier control points, so the polytope contains the curve exactly
(``mapping = "state"``; for ``"state+force"`` K_x is rational and the curve is sampled densely instead).
A common functional for all vertices certifies any gain signal in the hull, whatever its relation to tau(t).

Pure functions: ``gain_vertices``, ``certify`` (the report's ``{"tau_lo", "tau_hi", "rate_bound", "status",
...}``), ``largest_certified_delay`` (bisection on tau_hi), ``certificate_summary`` (all of it beside the
constant-delay margin and the design range). ``check_request`` refuses a request the design does not cover.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.control import krasovskii
from testbed.control.closedloop import Controller, PhysicalGains, closed_loop_matrices
from testbed.errors import ConfigError

#: default scheduling error bound, s: one physics step (the timestamp estimator's age lies in [tau, tau + h))
#: plus one control step (tau_hat is held over it while tau grows at rate 1), at the device's 1 ms steps
DEFAULT_EPSILON = 2e-3
#: the rate bounds the certificate supports: the packet channel's tau' <= 1, or no bound at all (the theorem
#: uses none, so it holds for both; a bound < 1 would call for a slowly-varying theorem, not implemented)
RATE_BOUNDS = (1.0, "unbounded")
THEOREM = ("Lyapunov-Krasovskii functional for interval fast-varying delays (no term needing 1 - tau' > 0), "
           "Wirtinger-based integral inequality (Seuret and Gouaisbaut 2013) with the reciprocally convex "
           "combination (Park, Ko and Jeong 2011); common matrices over the vertices of the gain polytope")


@dataclass(frozen=True)
class CertificateRequest:
    """What to certify: delays in [tau_lo, tau_hi] (s), rate bound (1.0 or "unbounded"), scheduling error bound
    epsilon (s), decay rate alpha (1/s, >= 0; 0: asymptotic stability) and the integral inequality."""

    tau_lo: float
    tau_hi: float
    rate_bound: float | str = 1.0
    epsilon: float = DEFAULT_EPSILON
    alpha: float = 0.0
    inequality: str = "wirtinger"


def check_request(controller: Any, req: CertificateRequest, where: str = "certificate") -> None:
    """Refuse a request the design does not cover, with one line naming the key and why (ConfigError);
    ``controller``: anything with the design's delay ``domain`` (lo, hi), s."""
    lo, hi = controller.domain
    for key in ("tau_lo", "tau_hi", "epsilon", "alpha"):
        v = getattr(req, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError("must be a finite number", key=f"{where}.{key}", value=v)
    if req.tau_lo < 0:
        raise ConfigError("a delay is never negative (s)", key=f"{where}.tau_lo", value=req.tau_lo)
    if req.tau_lo > req.tau_hi:
        raise ConfigError(f"above tau_hi = {req.tau_hi:g} s: the range is empty", key=f"{where}.tau_lo",
                          value=req.tau_lo)
    if req.tau_hi <= 0:
        raise ConfigError("must be > 0 s", key=f"{where}.tau_hi", value=req.tau_hi)
    if req.tau_hi > hi + 1e-12:
        raise ConfigError(f"above the design's delay domain [{lo:g}, {hi:g}] s: the controller's gains are not "
                          "designed there (its TP model has no delay past it)", key=f"{where}.tau_hi",
                          value=req.tau_hi)
    if req.tau_lo < lo - 1e-12:
        raise ConfigError(f"below the design's delay domain [{lo:g}, {hi:g}] s", key=f"{where}.tau_lo",
                          value=req.tau_lo)
    rb = req.rate_bound
    if not (rb == "unbounded" or (not isinstance(rb, bool) and isinstance(rb, (int, float)) and rb == 1.0)):
        raise ConfigError("supported: 1 (a packet channel's tau' <= 1) or 'unbounded' (the theorem uses no rate "
                          "bound, so it holds for both; a slowly-varying certificate, rate < 1, is not implemented)",
                          key=f"{where}.rate_bound", value=rb)
    if req.epsilon < 0:
        raise ConfigError("must be >= 0 s", key=f"{where}.epsilon", value=req.epsilon)
    if req.alpha < 0:
        raise ConfigError("must be >= 0 1/s", key=f"{where}.alpha", value=req.alpha)
    if req.inequality not in krasovskii.INEQUALITIES:
        raise ConfigError(f"must be one of {', '.join(krasovskii.INEQUALITIES)}", key=f"{where}.inequality",
                          value=req.inequality)


def _hull(points: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull of 2-D points (a segment's ends or a single point when degenerate)."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) <= 2:
        return pts
    try:
        return pts[ConvexHull(pts).vertices]
    except QhullError:  # collinear: the two extreme points along the line
        c = pts - pts.mean(axis=0)
        u = np.linalg.svd(c, full_matrices=False)[2][0]
        s = c @ u
        return pts[[int(np.argmin(s)), int(np.argmax(s))]]


def _circumscribed(points: np.ndarray, sides: int) -> np.ndarray:
    """Vertices of a ``sides``-gon that contains the points: the support lines of their hull along ``sides``
    equally spaced directions (in coordinates normalised by the points' ranges), intersected in turn."""
    lo, span = points.min(axis=0), np.ptp(points, axis=0)
    if np.any(span <= 0):
        return _hull(points)
    q = (points - lo) / span
    th = 2 * np.pi * np.arange(sides) / sides
    u = np.stack([np.cos(th), np.sin(th)], axis=1)
    h = (q @ u.T).max(axis=0)
    out = []
    for i in range(sides):
        j = (i + 1) % sides
        out.append(np.linalg.solve(np.stack([u[i], u[j]]), [h[i], h[j]]))
    return lo + np.array(out) * span


def gain_vertices(controller: Controller, lo: float, hi: float, sides: int | None = 8) -> np.ndarray:
    """(V, 2) vertices [K_x, K_v] (N/m, N s/m) of a polygon holding the controller's gains at every schedule
    tau_hat in [lo, hi] (s; clamped to the design's grid as the controller clamps it): see the module docstring.
    ``sides``: the polygon circumscribed with that many sides (fewer vertices, a slightly larger set, a faster
    LMI); None: the exact hull of the Bezier control points."""
    g0, g1 = controller.domain
    a, b = float(np.clip(lo, g0, g1)), float(np.clip(hi, g0, g1))
    grid = controller.grid
    knots = np.unique(np.concatenate([[a, b], grid[(grid > a) & (grid < b)]]))
    if len(knots) == 1:
        pts = controller.physical_gains_table(knots)[:, :2]
        return _hull(pts)
    left, right = knots[:-1], knots[1:]
    if controller.mapping == "state":
        mid = 0.5 * (left + right)
        p0 = controller.physical_gains_table(left)[:, :2]
        p2 = controller.physical_gains_table(right)[:, :2]
        pm = controller.physical_gains_table(mid)[:, :2]
        p1 = 2 * pm - 0.5 * (p0 + p2)  # the quadratic Bezier control point of each piece
        pts = np.concatenate([p0, p1, p2])
    else:
        s = np.linspace(0.0, 1.0, 33)
        taus = (left[:, None] + (right - left)[:, None] * s[None, :]).ravel()
        pts = controller.physical_gains_table(taus)[:, :2]
    hull = _hull(pts)
    return hull if sides is None or len(hull) <= sides else _circumscribed(hull, sides)


def vertex_systems(controller: Controller, gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A0 (V, 2, 2), A1 (2, 2)) of the closed loop w' = A0 w + A1 w(t - tau) at each gain vertex [K_x, K_v]."""
    A0 = np.array([closed_loop_matrices(controller.plant, PhysicalGains(float(kx), float(kv), 0.0))[0]
                   for kx, kv in gains])
    A1 = closed_loop_matrices(controller.plant, PhysicalGains(0.0, 0.0, 0.0))[1]
    return A0, A1


def _solve(controller: Controller, req: CertificateRequest) -> tuple[krasovskii.LKResult, np.ndarray]:
    gains = gain_vertices(controller, req.tau_lo - req.epsilon, req.tau_hi + req.epsilon)
    A0, A1 = vertex_systems(controller, gains)
    return krasovskii.lk_certificate(A0, A1, req.tau_lo, req.tau_hi, req.alpha, inequality=req.inequality), gains


def certify(controller: Controller, tau_lo: float, tau_hi: float, *, rate_bound: float | str = 1.0,
            epsilon: float = DEFAULT_EPSILON, alpha: float = 0.0, inequality: str = "wirtinger") -> dict:
    """The certificate of ``controller`` on [tau_lo, tau_hi] (s): ``{"tau_lo", "tau_hi", "rate_bound", "status"
    ("certified" or "not certified"), "alpha", "epsilon", "inequality", "gain_vertices", "residual", "slack",
    "solver", "solve_s"}``. Refuses a range the design does not cover (``check_request``)."""
    req = CertificateRequest(tau_lo, tau_hi, rate_bound, epsilon, alpha, inequality)
    check_request(controller, req)
    t0 = time.perf_counter()
    res, gains = _solve(controller, req)
    return {"tau_lo": float(tau_lo), "tau_hi": float(tau_hi), "rate_bound": rate_bound,
            "status": "certified" if res.feasible else "not certified", "alpha": float(alpha),
            "epsilon": float(epsilon), "inequality": inequality, "gain_vertices": gains.tolist(),
            "residual": res.residual, "slack": res.slack, "solver": krasovskii.SOLVER,
            "solver_status": res.status, "solve_s": time.perf_counter() - t0}


def largest_certified_delay(controller: Controller, tau_lo: float, hi: float | None = None, *,
                            epsilon: float = DEFAULT_EPSILON, alpha: float = 0.0, inequality: str = "wirtinger",
                            tol: float = 1e-4, clamp: bool = False) -> float | None:
    """The largest tau_hi in (tau_lo, hi] (s; default: the design domain's end) the certificate holds for, by
    bisection to ``tol`` s; None if not even [tau_lo, tau_lo + tol]. ``clamp``: allow hi past the design domain
    (the gains of the domain's end, as the controller clamps tau_hat), to measure the certificate's own reach."""
    hi = controller.domain[1] if hi is None else float(hi)
    if not clamp:
        check_request(controller, CertificateRequest(tau_lo, hi, 1.0, epsilon, alpha, inequality))

    def ok(h2: float) -> bool:
        req = CertificateRequest(tau_lo, h2, 1.0, epsilon, alpha, inequality)
        return _solve(controller, req)[0].feasible

    return krasovskii.largest_feasible(ok, tau_lo, hi, tol)


def largest_certified_decay(controller: Controller, tau_lo: float, tau_hi: float, *,
                            epsilon: float = DEFAULT_EPSILON, inequality: str = "wirtinger",
                            hi: float = 50.0, tol: float = 0.05) -> float | None:
    """The largest decay rate alpha (1/s) certified on [tau_lo, tau_hi], by bisection to ``tol``; None if not
    even alpha = 0 is."""
    def ok(alpha: float) -> bool:
        return _solve(controller, CertificateRequest(tau_lo, tau_hi, 1.0, epsilon, alpha, inequality))[0].feasible

    if not ok(0.0):
        return None
    a, b = 0.0, hi
    while b - a > tol:
        mid = 0.5 * (a + b)
        a, b = (mid, b) if ok(mid) else (a, mid)
    return float(a)


def certificate_summary(controller: Controller, tau_lo: float | None = None, tau_hi: float | None = None, *,
                        epsilon: float = DEFAULT_EPSILON, inequality: str = "wirtinger",
                        margin_hi: float = 0.3) -> dict:
    """The certificate over the requested range (default: the design range) with its largest certified decay
    rate, beside the largest tau_hi certified from tau_lo and from 0, the certificate's own reach with the gains
    clamped past the domain, the controller's exact constant-delay margin (``largest_stable_delay``, scanned to
    ``margin_hi`` s) and the design range. Every delay in s, every rate in 1/s."""
    from testbed.control.verify import largest_stable_delay

    d0, d1 = controller.domain
    lo = d0 if tau_lo is None else float(tau_lo)
    hi = d1 if tau_hi is None else float(tau_hi)
    t0 = time.perf_counter()
    out = certify(controller, lo, hi, epsilon=epsilon, inequality=inequality)
    alpha = largest_certified_decay(controller, lo, hi, epsilon=epsilon, inequality=inequality)
    if alpha is not None and alpha > 0:
        out["alpha"] = alpha
    t_range = time.perf_counter() - t0
    t0 = time.perf_counter()
    from_lo = largest_certified_delay(controller, lo, epsilon=epsilon, inequality=inequality)
    from_zero = largest_certified_delay(controller, d0, epsilon=epsilon, inequality=inequality)
    t_bisect = time.perf_counter() - t0
    margin = largest_stable_delay(controller.closed_loop, 0.0, margin_hi)
    reach = largest_certified_delay(controller, d0, max(margin, d1), epsilon=epsilon, inequality=inequality,
                                    clamp=True, tol=1e-3)
    out.update({
        "theorem": THEOREM,
        "design_range": [d0, d1],
        "largest_tau_hi": {"from_tau_lo": from_lo, "from_zero": from_zero},
        "reach_clamped_gains": reach,
        "constant_delay_margin": margin,
        "constant_delay_margin_scanned_to": margin_hi,
        "timings": {"range_and_decay_s": t_range, "bisections_s": t_bisect},
    })
    return out


def certify_design(design, tau_lo: float | None = None, tau_hi: float | None = None, *,
                   rate_bound: float | str = 1.0, epsilon: float | None = None, inequality: str = "wirtinger",
                   summary: bool = False, out=None) -> dict:
    """``testbed certify DESIGN``: load a design directory (or take a ``Controller``), check the request, certify
    (``certify``, or ``certificate_summary`` with ``summary``), write the JSON to ``out`` atomically if given.
    Nothing is written when the request is refused."""
    from pathlib import Path

    from testbed.control.closedloop import load
    from testbed.store.provenance import write_json

    controller = design if isinstance(design, Controller) else load(design)
    d0, d1 = controller.domain
    eps = DEFAULT_EPSILON if epsilon is None else epsilon
    req = CertificateRequest(d0 if tau_lo is None else tau_lo, d1 if tau_hi is None else tau_hi, rate_bound, eps,
                             0.0, inequality)
    check_request(controller, req)
    if summary:
        result = certificate_summary(controller, req.tau_lo, req.tau_hi, epsilon=eps, inequality=inequality)
        result["rate_bound"] = rate_bound
    else:
        result = certify(controller, req.tau_lo, req.tau_hi, rate_bound=rate_bound, epsilon=eps,
                         inequality=inequality)
    if out is not None:
        write_json(Path(out), result)
    return result
