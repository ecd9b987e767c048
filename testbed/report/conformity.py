"""The conformity study: how closely each TP surrogate follows the device under a varying delay, against the
delay curve's characteristics (its largest rate max |tau'| and its bandwidth), answering the paper's open
question ("smooth tau(t) with bounded gradients results better conformity").

``conformity_rows(experiments, models)`` runs the device once per run of each experiment (every sweep point)
and every model beside it on the same trace, and returns one row per (model, run):
``{"model", "profile", "offset", "amplitude", "omega", "max_rate", "bandwidth", "max_abs_error", "rms_error",
"relative_error", "clamped", "run"}`` (s, s, rad/s, s/s, rad/s, m, m, -, count). For a sine the profile
parameters are its own; for a trapezoid offset = base, amplitude = height, omega = pi / min(rise, fall) (the
raised cosine's angular frequency). bandwidth is the delay's RMS frequency sqrt(mean(tau'^2) / var(tau))
(rad/s; omega for a sine). ``conformity_figure`` draws the rows, ``conformity_answer`` states the relationship
the numbers show, ``conformity_models`` builds (or reuses) the shipped models.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Mapping

import numpy as np

from testbed.online import surrogate as _surrogate
from testbed.online.estimator import Estimator
from testbed.physics import device as _device
from testbed.physics import profiles as _profiles

#: the shipped models of the study: label -> transform file in experiments/
SHIPPED_MODELS = {"paper (2 states, tau)": "paper_transform.toml",
                  "hifi (8 states, tau)": "hifi_transform.toml",
                  "rate (8 states, tau and tau')": "rate_transform.toml"}
#: the shipped experiments of the study: the sine family and the smooth trapezoid / ramp family
SHIPPED_EXPERIMENTS = ("conformity_sine.toml", "conformity_trapezoid.toml")


def conformity_models(names: Mapping[str, str] = SHIPPED_MODELS) -> dict:
    """label -> TP model, each built from its shipped transform file or reused from the cache."""
    from testbed.config.schema import read_toml, shipped_experiment
    from testbed.tp import structured, transform

    models = {}
    for label, file in names.items():
        path = shipped_experiment(file)
        if structured.is_structured(read_toml(path)):
            models[label] = structured.build_or_load(structured.load_config(path))
        else:
            models[label] = transform.build_or_load(transform.load_config(path))
    return models


def profile_parameters(profile) -> tuple[str, float, float, float]:
    """(kind, offset s, amplitude s, omega rad/s) of a delay profile, as the rows report them."""
    if isinstance(profile, _profiles.Sine):
        return "sine", profile.offset, profile.amplitude, profile.omega
    if isinstance(profile, _profiles.Trapezoid):
        return "trapezoid", profile.base, profile.height, math.pi / min(profile.rise, profile.fall_time)
    if isinstance(profile, _profiles.Constant):
        return "constant", profile.value, 0.0, 0.0
    kind = next(k for k, cls in _profiles.KINDS.items() if isinstance(profile, cls))
    return kind, float("nan"), float("nan"), float("nan")


def delay_characteristics(t: np.ndarray, tau: np.ndarray) -> tuple[float, float]:
    """(max |tau'| s/s, RMS frequency sqrt(mean(tau'^2) / var(tau)) rad/s) of a sampled delay curve."""
    rate = np.gradient(tau, t)
    var = float(np.var(tau))
    return float(np.max(np.abs(rate))), math.sqrt(float(np.mean(rate**2)) / var) if var > 0 else 0.0


def conformity_rows(experiments: Iterable, models: Mapping[str, object], *,
                    estimator: Estimator | None = None) -> list[dict]:
    """One row per (model, run) of every experiment's runs (module docstring). The surrogates get the delay
    estimated by ``estimator`` (default: each run's own estimator, else the exact one), and a rate model the
    estimated rate as well; delays outside a model's domain are clamped and counted."""
    rows = []
    for experiment in experiments:
        for run in experiment.runs():
            trace = _device.simulate(run.plant, run.environment, run.device, run.delay, run.input,
                                     run.duration).trace
            plan = _device.plan_physics(run.delay, run.environment, run.device)
            est = estimator or run.estimator or Estimator(kind="exact")
            dt = run.device.control_dt
            t, tau = trace["t"], trace["tau"]
            tau_hat, rate_hat = est.estimate(t, tau, plan.dt, dt), est.estimate_rate(t, tau, plan.dt, dt)
            kind, offset, amplitude, omega = profile_parameters(run.delay)
            max_rate, bandwidth = delay_characteristics(t, tau)
            scale = float(np.max(np.abs(trace["x_device"])))
            for label, model in models.items():
                sim = _surrogate.simulate(model, trace["f_operator"], tau_hat, dt,
                                          rate_hat=rate_hat if hasattr(model, "rate_grid") else None)
                error = trace["x_device"] - sim.y
                max_error = float(np.max(np.abs(error)))
                rows.append({"model": label, "profile": kind, "offset": offset, "amplitude": amplitude,
                             "omega": omega, "max_rate": max_rate, "bandwidth": bandwidth,
                             "max_abs_error": max_error, "rms_error": float(np.sqrt(np.mean(error**2))),
                             "relative_error": max_error / scale if scale > 0 else float("nan"),
                             "clamped": sim.clamped, "run": run.name})
    return rows


def power_law(rows: list[dict], model: str, x: str = "max_rate", y: str = "max_abs_error") -> tuple[float, float]:
    """Least-squares fit log y = log c + p log x over one model's rows: (p, c)."""
    sel = [r for r in rows if r["model"] == model and r[x] > 0 and r[y] > 0]
    if len(sel) < 2:
        return float("nan"), float("nan")
    lx, ly = np.log([r[x] for r in sel]), np.log([r[y] for r in sel])
    p, logc = np.polyfit(lx, ly, 1)
    return float(p), float(math.exp(logc))


def _residual_correlation(rows: list[dict], model: str) -> float:
    """Correlation of log error with log bandwidth after the power law in max_rate is removed."""
    sel = [r for r in rows if r["model"] == model and r["max_rate"] > 0 and r["max_abs_error"] > 0
           and r["bandwidth"] > 0]
    if len(sel) < 3:
        return float("nan")
    lx = np.log([r["max_rate"] for r in sel])
    ly = np.log([r["max_abs_error"] for r in sel])
    lb = np.log([r["bandwidth"] for r in sel])
    res = ly - np.polyval(np.polyfit(lx, ly, 1), lx)
    if np.std(res) == 0 or np.std(lb) == 0:
        return float("nan")
    return float(np.corrcoef(res, lb)[0, 1])


def conformity_answer(rows: list[dict]) -> str:
    """One paragraph stating, from the rows, how each model's error depends on max |tau'| and bandwidth."""
    models = list(dict.fromkeys(r["model"] for r in rows))
    parts = []
    for model in models:
        sel = [r for r in rows if r["model"] == model]
        p, _ = power_law(rows, model)
        rho = _residual_correlation(rows, model)
        lo, hi = min(r["max_abs_error"] for r in sel), max(r["max_abs_error"] for r in sel)
        parts.append(f"{model}: max error {lo:.2g} to {hi:.2g} m, growing as max|tau'|^{p:.2f} "
                     f"(bandwidth at a given max|tau'|: correlation {rho:+.2f} with the remaining error)")
    rates = [r["max_rate"] for r in rows]
    text = (f"Over {len(rows) // max(len(models), 1)} delay curves (max |tau'| {min(rates):.2g} to "
            f"{max(rates):.2g}), " + "; ".join(parts) + ". ")
    if len(models) >= 2:
        base, best = models[0], models[-1]
        ratios = [a["max_abs_error"] / b["max_abs_error"]
                  for a, b in zip([r for r in rows if r["model"] == best], [r for r in rows if r["model"] == base],
                                  strict=True)]
        text += (f"The {best} model is below the {base} model on {sum(q < 1 for q in ratios)} of {len(ratios)} "
                 f"curves (error ratio {min(ratios):.2g} to {max(ratios):.2g}). ")
    exponents = [power_law(rows, m)[0] for m in models]
    rhos = [abs(_residual_correlation(rows, m)) for m in models]
    linear = all(0.7 <= p <= 1.3 for p in exponents)
    text += ("So the answer to the open question: the error grows "
             + ("about linearly with the largest rate of the delay, max |tau'|, " if linear else
                f"as max |tau'|^({min(exponents):.2f}..{max(exponents):.2f}), ")
             + ("and the bandwidth adds little once max |tau'| is fixed (|correlation| <= "
                f"{max(rhos):.2f})" if max(rhos) < 0.5 else
                f"and also with the bandwidth at a fixed max |tau'| (|correlation| up to {max(rhos):.2f})")
             + ": a bounded gradient is what gives conformity, and a model scheduled by tau alone cannot do "
               "better than a floor set by it.")
    if len(models) >= 2:
        text += (f" Scheduling by the rate as well follows the same curves {1 / max(ratios):.0f} to "
                 f"{1 / min(ratios):.0f} times more closely.")
    return text


def conformity_figure(rows: list[dict]) -> bytes:
    """PNG: max error against max |tau'| and against the bandwidth, per model and profile kind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    markers = {"sine": "o", "trapezoid": "s", "constant": "^"}
    models = list(dict.fromkeys(r["model"] for r in rows))
    for ax, key, label in ((axes[0], "max_rate", "max |tau'| (s/s)"), (axes[1], "bandwidth", "bandwidth (rad/s)")):
        for i, model in enumerate(models):
            for kind, marker in markers.items():
                sel = [r for r in rows if r["model"] == model and r["profile"] == kind]
                if sel:
                    ax.loglog([r[key] for r in sel], [r["max_abs_error"] for r in sel], marker, color=f"C{i}",
                              label=f"{model}, {kind}", alpha=0.8, markersize=5)
        ax.set_xlabel(label)
        ax.set_ylabel("max |x_device - x_surrogate| (m)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Conformity under varying delay")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()
