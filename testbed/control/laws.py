"""The local controllers the device runs every control step (the experiment's ``[controller]`` table), built for
one run: ``none``, ``damping`` (u = -b_c v), ``tp`` (the designed delay-scheduled controller, gains at tau_hat)
and ``tdpa`` (time-domain passivity approach on the delayed force channel).

TDPA. The channel carries the handle's velocity to the remote environment undelayed and the environment's force
back with delay tau(t); the handle feels F_d = F_e(t - tau). Power into the channel at the handle P_L = F_d v,
out of it into the environment P_R = F_e v_r (v_r the remote contact point's velocity).

- ``observer = "two-port"`` (Ryu, Artigas and Preusche's scheme for time-varying delay): each power is split
  into its input and output parts. The device side integrates E_in_L (P_L > 0) and sends it with the velocity;
  the remote side integrates E_in_R (P_R < 0, the environment giving energy back) every physics step and sends
  it with each force sample, through the same MuJoCo delay buffer. Two observers: at the handle
  W_L = E_in_R(t - tau) - E_out_L(t), at the remote side W_R = E_in_L(t) - E_out_R(t); each must stay >= 0
  (the channel gives out no more, in each direction, than was put in). Input energies only grow, so a delayed
  one is a lower bound and the scheme holds for any delay curve; the device keeps the largest received.
  Passivity controllers: at the handle adaptive damping alpha = -W_L / (v^2 dt) when W_L < 0 (u = -alpha v,
  the deficit dissipated over the control step, E_out_L credited with it); at the remote side, when the
  environment would take more than W_R over a physics step, its contact point is slowed to v_r with
  F_e v_r h = max(W_R, 0) (impedance causality: the remote PC acts on the velocity). The lag it accumulates,
  the drift x - x_r, is this scheme's known cost: a softer wall (the handle ends deeper than F_h / k).
- ``observer = "one-port"`` (Hannaford and Ryu's observer for haptic interfaces): the channel and the
  environment together are one port at the handle, W = integral F_d v dt (the environment's stored energy
  counts as available); adaptive damping at the handle when W < 0. Needs nothing from the remote side and
  moves no contact point: no drift, force distortion only.

Both keep the device's side passive whatever the delay; the device's own damping b then makes the loop decay.
The damping is capped at ``max_damping`` (default m / control_dt, ``default_max_damping``: why).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.config import schema
from testbed.errors import ConfigError
from testbed.physics.device import LinearControl, ScheduledControl

KINDS = ("none", "damping", "tdpa", "tp")


@dataclass(frozen=True)
class ControllerSpec:
    """The ``[controller]`` table, checked (``testbed.config.schema.CONTROLLER``).

    kind: one of KINDS. damping: b_c of ``damping``, N s/m. max_damping: cap of TDPA's adaptive damping, N s/m
    (None: m / control_dt, ``default_max_damping``). observer: TDPA's, one of OBSERVERS. design: for ``tp``,
    the directory of a design, or "auto" (design ``design_config`` when the run starts, cached by content:
    loading an experiment writes nothing). design_path: the design directory given;
    config_path: the design TOML for "auto" (both resolved against the experiment file at load).
    """

    kind: str = "none"
    damping: float | None = None
    max_damping: float | None = None
    observer: str = "two-port"
    design: str = "auto"
    design_config: str = "tp_design.toml"
    design_path: Path | None = None
    config_path: Path | None = None

    def to_table(self) -> dict[str, Any]:
        """The resolved table: every key (those of other kinds too, so that a sweep can switch the kind)."""
        return {"kind": self.kind, "damping": self.damping,
                "max_damping": self.max_damping, "observer": self.observer,
                "design": str(self.design_path) if self.design_path is not None else self.design,
                "design_config": self.design_config}

    def resolve_design(self) -> Path:
        """The design directory of a ``tp`` controller: the one given, or the cached design of ``config_path``
        (designed there the first time)."""
        if self.design_path is not None:
            return self.design_path
        assert self.config_path is not None  # controller_spec resolves one of the two for a tp controller
        return design_cache(self.config_path)


def controller_spec(table: dict[str, Any], source: str) -> ControllerSpec:
    """The ``[controller]`` table (already checked against the schema: typed, defaults filled in) resolved:
    a ``damping`` controller needs its ``damping``; a ``tp`` design directory must hold a readable design, a
    design config must exist and be TOML (its keys and its model's transform are checked by the planning step,
    ``execution.plan.check_design``: loading stays light; it is designed when the run starts)."""
    kind = table.get("kind", "none")
    if kind not in KINDS:
        raise ConfigError(f"controller.kind = {kind!r}: must be one of {', '.join(KINDS)}")
    damping = table.get("damping")
    if kind == "damping" and damping is None:
        raise ConfigError("controller.damping: required for kind = 'damping' (N s/m)")
    cap = table.get("max_damping")
    spec = ControllerSpec(kind, damping=None if damping is None else float(damping),
                          max_damping=None if cap is None else float(cap),
                          observer=str(table.get("observer", "two-port")),
                          design=str(table.get("design", "auto")),
                          design_config=str(table.get("design_config", "tp_design.toml")))
    if kind != "tp":
        return spec
    base = Path(source).parent if Path(source).is_file() else Path.cwd()
    if spec.design == "auto":
        config = _design_config_path(spec.design_config, base)
        from testbed.config.load import read_toml

        read_toml(config)  # a missing or malformed file is refused at load; its keys by the plan (check_design)
        return dataclasses.replace(spec, config_path=config)
    from testbed.control.closedloop import load

    path = Path(spec.design)
    path = path if path.is_absolute() else base / path
    load(path)  # missing or corrupt: ModelFileError naming the file, before anything runs
    return dataclasses.replace(spec, design_path=path.resolve())


def _design_config_path(name: str, base: Path) -> Path:
    from testbed.config.load import local_or_shipped

    return local_or_shipped(name, base)


def design_cache(config_path: Path) -> Path:
    """The design of ``config_path`` in the cache (designed there once): $TESTBED_CACHE/controllers/<hash>."""
    from testbed.config.load import read_toml
    from testbed.control.closedloop import load
    from testbed.control.design import design_file, load_config, resolve_model
    from testbed.errors import ModelFileError
    from testbed.store.provenance import canonical_json, code_hash, content_hash
    from testbed.tp.transform import cache_dir

    cfg = load_config(config_path)
    model = resolve_model(cfg)
    raw = dict(read_toml(config_path))
    raw.pop("name", None)
    raw.pop("description", None)
    # the design's content, the model's and the code's: a cached design never outlives a change of the designer
    key = content_hash(canonical_json({"design": raw, "model": model.content_hash, "code": code_hash()}))[:16]
    entry = cache_dir() / "controllers" / key
    try:
        load(entry)
        return entry
    except ModelFileError:
        design_file(config_path, entry)
        return entry


# ------------------------------------------------------------------------------------------------ the laws


OBSERVERS = schema.TDPA_OBSERVERS


def default_max_damping(mass: float, control_dt: float) -> float:
    """TDPA's damping cap when none is given, N s/m: m / control_dt, the largest damping whose force, held over
    one control step, does not reverse the handle's velocity (v_{k+1} = (1 - alpha dt / m) v_k >= 0). Above it
    the held force overshoots and the energy the observer is credited (alpha v^2 dt) is no longer what was
    dissipated: the loop chatters where it should come to rest."""
    return float(mass) / float(control_dt)


class TDPA:
    """The passivity observers and controllers of the delayed force channel (module docstring); one per run.

    control_dt, physics_dt: s; max_damping: N s/m; observer: "two-port" (both ports of the channel, energy
    flows split and exchanged, a PC at each end) or "one-port" (the device's port alone). Records, per control
    instant: the device side's observed energy W_L (J, before its PC acts), the damping it applied (N s/m),
    and for the two-port the remote side's W_R (J) and the drift x - x_r of the remote contact point (m).
    """

    def __init__(self, n: int, control_dt: float, physics_dt: float, max_damping: float = math.inf,
                 observer: str = "two-port") -> None:
        if observer not in OBSERVERS:
            raise ConfigError(f"controller.observer = {observer!r}: must be one of {', '.join(OBSERVERS)}")
        self.dt, self.h, self.cap = float(control_dt), float(physics_dt), float(max_damping)
        self.observer = observer
        self.energy = observer == "two-port"  # a remote side, and the energy sent with the force
        self._one_port = observer == "one-port"  # tested every control step: a bool, not a string comparison
        self.e_in_left = 0.0  # device side: energy the handle put into the channel (sent forward), J
        self.e_out_left = 0.0  # device side: energy the channel gave the handle, net of what its PC dissipated
        self.e_received = 0.0  # device side: the largest remote input energy received so far, J
        self.e_in_remote = 0.0  # remote side: energy the environment put into the channel (sent back), J
        self.e_out_remote = 0.0  # remote side: energy the channel gave the environment, J
        self.drift = 0.0  # remote side: x - x_r, how far its contact point lags the handle, m
        self.e_port = 0.0  # one-port: net energy the handle put into the channel and environment, J
        self.observed = np.zeros(n)
        self.damping = np.zeros(n)
        self.observed_remote = np.zeros(n)
        self.drifts = np.zeros(n)
        self.received = np.zeros(n)  # two-port: the remote input energy the device holds at each instant, J
        self._views()

    def _views(self) -> None:
        # the record arrays as memoryviews, written at every control instant: a Python float goes in without
        # NumPy's scalar conversion (20 ns a write instead of 33)
        self._rec: Any = tuple(memoryview(a.data) for a in (self.observed, self.damping, self.observed_remote,
                                                             self.drifts, self.received))

    def __getstate__(self) -> dict[str, Any]:  # pickled and copied without its views (they cannot be)
        return {k: v for k, v in self.__dict__.items() if k != "_rec"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    def remote(self, x: float, v: float, force) -> tuple[float, float]:
        """The remote side, every physics step: the environment's force at the contact point x_r = x - drift,
        its power accounted; when the channel would give the environment more than the handle put in
        (W_R = E_in_L - E_out_R < 0), the remote PC slows the contact point (the force's work over the step is
        at most W_R) and the drift grows. Returns (force, E_in_R: the sample sent back)."""
        f = force(x - self.drift, v)
        p = f * v  # power the channel gives the environment if the contact point moves with the handle
        if p > 0.0:
            w = self.e_in_left - self.e_out_remote
            if p * self.h > w:  # deficit: the contact point moves at v_r, f v_r h = max(w, 0)
                v_r = max(w, 0.0) / (f * self.h)
                self.drift += (v - v_r) * self.h
                p = f * v_r
            self.e_out_remote += p * self.h
        else:
            self.e_in_remote -= p * self.h
        return f, self.e_in_remote

    def __call__(self, k: int, x: float, v: float, f_h: float, f_delayed: float, e_delayed: float) -> float:
        p = f_delayed * v  # power into the channel at the handle (the delayed force pushes towards -x)
        observed, damping, observed_remote, drifts, received = self._rec
        if self._one_port:
            self.e_port += p * self.dt
            w = self.e_port
        else:
            if p > 0.0:
                self.e_in_left += p * self.dt
            else:
                self.e_out_left -= p * self.dt
            # the remote energy only grows; a delay that grows faster than time reads older samples, so the
            # device keeps the largest energy received so far (Artigas et al.: the newest packet's counter)
            if e_delayed > self.e_received:
                self.e_received = e_delayed
            received[k] = self.e_received
            w = self.e_received - self.e_out_left
            observed_remote[k] = self.e_in_left - self.e_out_remote
            drifts[k] = self.drift
        observed[k] = w
        if w < 0.0 and v != 0.0:
            alpha = min(-w / (v * v * self.dt), self.cap)
            dissipated = alpha * v * v * self.dt
            if self._one_port:
                self.e_port += dissipated
            else:
                self.e_out_left -= dissipated
            damping[k] = alpha
            return -alpha * v
        return 0.0

    def series(self, count: int) -> dict[str, np.ndarray]:
        out = {"passivity_energy": self.observed[:count].copy(), "passivity_damping": self.damping[:count].copy()}
        if self.energy:
            out["passivity_energy_remote"] = self.observed_remote[:count].copy()
            out["passivity_drift"] = self.drifts[:count].copy()
        return out


@dataclass
class RunController:
    """A controller built for one run: what the device loop takes (``law``) and the series it adds."""

    spec: ControllerSpec
    law: Any
    extra: dict[str, np.ndarray]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def series(self, count: int) -> dict[str, np.ndarray]:
        out = {k: v[:count].copy() for k, v in self.extra.items()}
        if isinstance(self.law, TDPA):
            out.update(self.law.series(count))
        return out

    def keys(self) -> set[str]:
        """The trace keys this controller adds (``u_control`` and its own series)."""
        return {"u_control", *self.series(1)}

    def block(self, block: dict[str, np.ndarray], control_dt: float) -> dict[str, np.ndarray]:
        """A block of the device loop with this controller's series over the same instants added."""
        if not len(block["t"]):
            return block
        k0 = int(round(block["t"][0] / control_dt))
        k1 = k0 + len(block["t"])
        out = dict(block)
        out.update({k: v[k0:k1] for k, v in self.series(k1).items()})
        return out


def build(spec: ControllerSpec, n: int, control_dt: float, physics_dt: float,
          tau_hat: np.ndarray | None, mass: float = 1.0, online=None) -> RunController | None:
    """The controller of one run of n + 1 control instants; tau_hat (n + 1,) s for ``tp`` (its scheduling);
    mass (kg): the handle's, for TDPA's default damping cap m / control_dt. online: for a delay known only as the
    loop runs (a deadband's packets), the ``testbed.online.estimator.OnlineEstimate`` that gives tau_hat instant
    by instant instead (``tau_hat`` None): ``tp`` then schedules its gains in the loop (``ScheduledControl``)."""
    if spec.kind == "none":
        return None
    if spec.kind == "damping":
        assert spec.damping is not None  # controller_spec requires it for this kind
        zero = np.zeros(n + 1)
        return RunController(spec, LinearControl(zero, np.full(n + 1, float(spec.damping)), zero), {})
    if spec.kind == "tdpa":
        cap = spec.max_damping if spec.max_damping is not None else default_max_damping(mass, control_dt)
        return RunController(spec, TDPA(n + 1, control_dt, physics_dt, cap, spec.observer), {},
                             {"observer": spec.observer, "max_damping": cap})
    from testbed.control.closedloop import load

    path = spec.resolve_design()
    controller = load(path)
    info = {"design": str(path), "design_hash": controller.content_hash,
            "certified_alpha": controller.metadata.get("certificate", {}).get("alpha")}
    if tau_hat is None and online is not None:
        law, extra = scheduled(controller, n, online)
        return RunController(spec, law, extra, info)
    if tau_hat is None:
        raise ConfigError("controller.kind = 'tp' needs tau_hat: add an [estimator] table")
    g = controller.physical_gains_table(tau_hat)
    w = controller.weights(tau_hat)
    extra = {"control_weights": w, "control_kx": g[:, 0], "control_kv": g[:, 1]}
    return RunController(spec, LinearControl(g[:, 0], g[:, 1], g[:, 2]), extra, info)


def scheduled(controller, n: int, online) -> tuple[ScheduledControl, dict[str, np.ndarray]]:
    """The designed controller scheduled in the loop: at control instant k, tau_hat = ``online.at(k, age)`` and
    its gains there (the same ``physical_gains_table`` rows a precomputed schedule takes), kept in the series of
    ``build`` as they are used. Gains are cached by tau_hat (the ages of held samples repeat)."""
    weights = np.full((n + 1, controller.weights_table.shape[1]), np.nan)
    kx, kv = np.full(n + 1, np.nan), np.full(n + 1, np.nan)
    cache: dict[float, tuple[tuple[float, float, float], np.ndarray]] = {}

    def gains(k: int, age: float) -> tuple[float, float, float]:
        tau = online.at(k, age)
        found = cache.get(tau)
        if found is None:
            g = controller.physical_gains_table(np.array([tau]))[0]
            found = cache[tau] = ((float(g[0]), float(g[1]), float(g[2])), controller.weights(np.array([tau]))[0])
        weights[k] = found[1]
        kx[k], kv[k] = found[0][0], found[0][1]
        return found[0]

    return ScheduledControl(gains), {"control_weights": weights, "control_kx": kx, "control_kv": kv}
