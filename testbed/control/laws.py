"""The local controllers the device runs every control step (the experiment's ``[controller]`` table), built for
one run: ``none``, ``damping`` (u = -b_c v), ``tp`` (the designed delay-scheduled controller, gains at tau_hat)
and ``tdpa`` (time-domain passivity approach on the delayed force channel).

TDPA (Ryu and Hannaford's passivity observer / controller, in the form of Artigas, Ryu and Preusche for
time-varying delay): the channel carries the handle's velocity to the remote spring undelayed and the spring's
force back with delay tau(t). Port powers are split into what enters and what leaves the channel:
remote side, power into the channel P_in_R = max(0, -F_e v) (the spring giving energy back), integrated every
physics step into E_in_R and sent with each force sample (it reaches the device through the same MuJoCo delay
buffer as the force); device side, P_out_L = max(0, -F_d v) with F_d = F_e(t - tau) the force acting now.
The passivity observer W = E_in_R(t - tau) - E_out_L(t) must stay >= 0 (the channel gives the device no more
energy than the remote side put in); when it would go negative the passivity controller adds damping
alpha = -W / (v^2 dt) at the local port (u = -alpha v, capped at ``max_damping``), which dissipates the deficit
over the control step, and E_out_L is credited with what it dissipates.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import ConfigError
from testbed.physics.device import LinearControl

KINDS = ("none", "damping", "tdpa", "tp")


@dataclass(frozen=True)
class ControllerSpec:
    """The ``[controller]`` table, checked (``testbed.config.schema.CONTROLLER``).

    kind: one of KINDS. damping: b_c of ``damping``, N s/m. max_damping: cap of TDPA's adaptive damping, N s/m
    (inf: none). design: for ``tp``, the directory of a design, or "auto" (design ``design_config`` when the run
    starts, cached by content: loading an experiment writes nothing). design_path: the design directory given;
    config_path: the design TOML for "auto" (both resolved against the experiment file at load).
    """

    kind: str = "none"
    damping: float | None = None
    max_damping: float = math.inf
    design: str = "auto"
    design_config: str = "tp_design.toml"
    design_path: Path | None = None
    config_path: Path | None = None

    def to_table(self) -> dict[str, Any]:
        """The resolved table: every key (those of other kinds too, so that a sweep can switch the kind)."""
        return {"kind": self.kind, "damping": self.damping,
                "max_damping": self.max_damping if math.isfinite(self.max_damping) else None,
                "design": str(self.design_path) if self.design_path is not None else self.design,
                "design_config": self.design_config}

    def resolve_design(self) -> Path:
        """The design directory of a ``tp`` controller: the one given, or the cached design of ``config_path``
        (designed there the first time)."""
        return self.design_path if self.design_path is not None else design_cache(self.config_path)


def controller_spec(table: dict[str, Any], source: str) -> ControllerSpec:
    """The ``[controller]`` table (already checked against the schema: typed, defaults filled in) resolved:
    a ``damping`` controller needs its ``damping``; a ``tp`` design directory must hold a readable design, a
    design config must exist (read, not designed: that happens when the run starts)."""
    kind = table.get("kind", "none")
    if kind not in KINDS:
        raise ConfigError(f"controller.kind = {kind!r}: must be one of {', '.join(KINDS)}")
    damping = table.get("damping")
    if kind == "damping" and damping is None:
        raise ConfigError("controller.damping: required for kind = 'damping' (N s/m)")
    cap = table.get("max_damping")
    spec = ControllerSpec(kind, damping=None if damping is None else float(damping),
                          max_damping=math.inf if cap is None else float(cap),
                          design=str(table.get("design", "auto")),
                          design_config=str(table.get("design_config", "tp_design.toml")))
    if kind != "tp":
        return spec
    base = Path(source).parent if Path(source).is_file() else Path.cwd()
    if spec.design == "auto":
        config = _design_config_path(spec.design_config, base)
        from testbed.control.design import load_config

        load_config(config)  # a bad design file is refused at load, with its key
        return dataclasses.replace(spec, config_path=config)
    from testbed.control.closedloop import load

    path = Path(spec.design)
    path = path if path.is_absolute() else base / path
    load(path)  # missing or corrupt: ModelFileError naming the file, before anything runs
    return dataclasses.replace(spec, design_path=path.resolve())


def _design_config_path(name: str, base: Path) -> Path:
    from testbed.config.load import shipped_experiment

    path = Path(name)
    path = path if path.is_absolute() else base / path
    return path if path.is_file() else shipped_experiment(name)


def design_cache(config_path: Path) -> Path:
    """The design of ``config_path`` in the cache (designed there once): $TESTBED_CACHE/controllers/<hash>."""
    from testbed.config.load import read_toml
    from testbed.control.closedloop import load
    from testbed.control.design import design_file, load_config, resolve_model
    from testbed.errors import ModelFileError
    from testbed.io.provenance import canonical_json, code_hash, content_hash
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


class TDPA:
    """The passivity observer and controller of the delayed force channel (module docstring); one per run.

    control_dt, physics_dt: s; max_damping: N s/m. Records, per control instant, the observed energy W (J,
    before the controller acts) and the damping it applied (N s/m).
    """

    energy = True

    def __init__(self, n: int, control_dt: float, physics_dt: float, max_damping: float = math.inf) -> None:
        self.dt, self.h, self.cap = float(control_dt), float(physics_dt), float(max_damping)
        self.e_in_remote = 0.0  # remote side: energy the spring put into the channel, J
        self.e_received = 0.0  # device side: the largest remote energy received so far, J
        self.e_out_local = 0.0  # device side: energy the channel gave the device, net of what the PC dissipated
        self.observed = np.zeros(n)
        self.damping = np.zeros(n)

    def remote(self, x: float, v: float, f_e: float) -> float:
        """At the remote side, every physics step: integrate the power the spring returns; the sample sent."""
        p = -f_e * v
        if p > 0.0:
            self.e_in_remote += p * self.h
        return self.e_in_remote

    def __call__(self, k: int, x: float, v: float, f_h: float, f_delayed: float, e_delayed: float) -> float:
        # the remote energy only grows; a delay that grows faster than time reads older samples, so the device
        # keeps the largest energy received so far (Artigas et al.: the newest packet's counter)
        if e_delayed > self.e_received:
            self.e_received = e_delayed
        e_delayed = self.e_received
        p_out = -f_delayed * v  # power the channel's force gives the device now
        if p_out > 0.0:
            self.e_out_local += p_out * self.dt
        w = e_delayed - self.e_out_local
        self.observed[k] = w
        if w < 0.0 and v != 0.0:
            alpha = min(-w / (v * v * self.dt), self.cap)
            self.e_out_local -= alpha * v * v * self.dt
            self.damping[k] = alpha
            return -alpha * v
        return 0.0

    def series(self, count: int) -> dict[str, np.ndarray]:
        return {"passivity_energy": self.observed[:count].copy(), "passivity_damping": self.damping[:count].copy()}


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
          tau_hat: np.ndarray | None) -> RunController | None:
    """The controller of one run of n + 1 control instants; tau_hat (n + 1,) s for ``tp`` (its scheduling)."""
    if spec.kind == "none":
        return None
    if spec.kind == "damping":
        zero = np.zeros(n + 1)
        return RunController(spec, LinearControl(zero, np.full(n + 1, float(spec.damping)), zero), {})
    if spec.kind == "tdpa":
        return RunController(spec, TDPA(n + 1, control_dt, physics_dt, spec.max_damping), {})
    from testbed.control.closedloop import load

    path = spec.resolve_design()
    controller = load(path)
    if tau_hat is None:
        raise ConfigError("controller.kind = 'tp' needs tau_hat: add an [estimator] table")
    g = controller.physical_gains_table(tau_hat)
    w = controller.weights(tau_hat)
    extra = {"control_weights": w, "control_kx": g[:, 0], "control_kv": g[:, 1]}
    info = {"design": str(path), "design_hash": controller.content_hash,
            "certified_alpha": controller.metadata.get("certificate", {}).get("alpha")}
    return RunController(spec, LinearControl(g[:, 0], g[:, 1], g[:, 2]), extra, info)
