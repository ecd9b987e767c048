"""The one trace type: every series a run can produce, declared once (name, unit, entity path, how ``verify``
compares it and why), and ``Trace``, the arrays of one run that the device loop's output is wrapped in, the
recorder logs, ``record.load_trace`` returns, ``verify`` compares and the report reads.

Adding a series (a controller's force, a channel's packet ages) is one entry in ``SERIES``; a stage that
produces it fills it in the ``Trace`` (``Trace.with_series``), and recording, reading back and ``verify`` follow.

How a series is compared (``Series.compare``; the bound is |re-run - recorded| <= bound, sample by sample,
NaN equal to NaN; ``tolerance`` computes it, ``verify`` supplies the scales):

- ``"exact"``: bit for bit. For series computed by integer arithmetic or a seeded generator only.
- ``"elementwise"``: 4 ulp of the series' peak, 4 eps max|s|: a closed-form function of time evaluated
  elementwise (a delay profile, an operator force, an estimate of the delay); numpy's transcendental kernels
  (sin, exp) may differ by an ulp or two between CPUs (SIMD dispatch), nothing accumulates.
- ``"integration"``: the rounding a stable RK4 loop accumulates, 4 s N eps max|s|: 4 stages per physics step, s
  physics steps per control step, N control steps, each stage adding at most an eps-relative error that a stable
  loop carries forward without growth (MuJoCo's C code: no BLAS, one thread; same wheel, same bits, which is
  what is measured across mujoco 4.0.1 and 4.1.0). A change of the physics by 1e-6 relative moves x by
  ~1e-6 max|x|, about 1e6 times more than this bound over 1000 steps.
- ``"model"``: the TP surrogate's output. Its TP model is rebuilt by the re-run, and the identified slices
  S_i = [A_i | B_i] are optimizer end points, known only to about sqrt(eps) relative (a smooth minimum is
  located to sqrt(eps) of its argument; measured 1.5e-8 between two BLAS kernels); the bound is the first-order
  response of the output to a relative change of sqrt(eps) in every non-structural entry of S, summed in
  absolute value (``verify`` computes it by perturbing the re-run's model). The hull's weights are not unique
  to rounding (CNO's Nelder-Mead end point): S(tau) = sum_r w_r S_r and its output are, and are what is compared.
- ``"difference"``: a difference of two series (``Series.of``): the sum of their bounds.
- ``"none"``: recorded for display, not compared, with the reason.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

EPS = float(np.finfo(float).eps)

#: the axes of a three-axis device (x, y, z of its workspace frame): the columns of an ``axes`` series there
AXES3 = 3

#: comparison rules of ``verify`` (see the module docstring)
COMPARISONS = ("exact", "elementwise", "integration", "model", "difference", "none")


@dataclass(frozen=True)
class Series:
    """One series of a trace: its key, unit, Rerun entity path and description; how ``verify`` compares it
    (``compare``, one of ``COMPARISONS``) and why; ``columns``: True for a (K, R) series recorded one entity per
    column (``entity/<i>``, i = 1..R); ``axes``: True for a series with one column per axis of the device, (K,) on
    the one-axis slider (recorded at ``entity``) and (K, 3) on a three-axis device (columns x, y, z of the
    workspace frame, recorded at ``entity/1..3``); ``optional``: produced only by some runs (a surrogate, a
    controller); ``of``: for ``compare = "difference"``, the two series it is the difference of."""

    name: str
    unit: str
    entity: str
    doc: str
    compare: str
    why: str
    optional: bool = True
    columns: bool = False
    axes: bool = False
    of: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.compare not in COMPARISONS:
            raise ValueError(f"series {self.name}: compare = {self.compare!r} is not one of {COMPARISONS}")

    def shape_ok(self, shape: tuple[int, ...]) -> bool:
        """Whether an array of ``shape`` (samples first) is this series: (K,) for a scalar series, (K, R) for a
        ``columns`` one, (K,) or (K, ``AXES3``) for an ``axes`` one."""
        if self.axes:
            return len(shape) == 1 or (len(shape) == 2 and shape[1] == AXES3)
        return len(shape) == (2 if self.columns else 1)

    def columns_of(self, values: np.ndarray) -> bool:
        """Whether ``values`` of this series are recorded one entity per column (``entity/<i>``)."""
        return self.columns or (self.axes and np.ndim(values) == 2)


#: the bound's reason for the controllers' series computed from the loop's signals (running sums among them)
_LOOP_WHY = "computed from the loop's signals (running sums among them): the loop's accumulated rounding"
_DEVICE_WHY = ("MuJoCo's RK4 loop: accumulated rounding of a stable loop, 4 s N eps max|s| (bit-identical "
               "on the supported mujoco range, measured 4.0.1 vs 4.1.0)")

#: the bound's reason for a packet delay's series: the seeded channel (or a trace read) and the receiver's rule
_PACKET_WHY = ("seeded draws from platform-independent PCG64 streams mapped elementwise (send + delay; netem's "
               "correlation recursion adds rounding below eps / (1 - rho) of the jitter): 4 ulp of the peak")

#: every series a run can produce, in recording order; ``t`` first
SERIES: tuple[Series, ...] = (
    Series("t", "s", "", "control instants k control_dt (the step timeline)", "exact",
           "integer step times the control period", optional=False),
    # the device's own series: one column per axis (``Series.axes``): (K,) on the slider, (K, 3) on a three-axis
    # device (columns x, y, z of the workspace frame: x toward the operator, y right, z up)
    Series("x_device", "m", "/device/x", "handle position (three axes: the tip's displacement from the run's start "
           "point)", "integration", _DEVICE_WHY, optional=False, axes=True),
    Series("v_device", "m/s", "/device/v", "handle velocity (three axes: the tip's)", "integration", _DEVICE_WHY,
           optional=False, axes=True),
    Series("f_operator", "N", "/force/operator", "operator force F_h (zero-order held; three axes: F_h(t) d, along "
           "the operator's direction d)", "elementwise", "a closed-form input (times a constant direction) "
           "evaluated elementwise (4 ulp of its peak)", optional=False, axes=True),
    Series("f_wall", "N", "/force/wall", "environment force F_e as it reaches the handle (delayed; positive pushing "
           "it towards -x: the handle feels -F_e; three axes: the remote force vector F_e, the tip feels -F_e)",
           "integration", _DEVICE_WHY, optional=False, axes=True),
    Series("tau", "s", "/delay/tau", "delay applied at each control instant", "elementwise",
           "a closed-form or seeded profile evaluated elementwise (4 ulp of its peak)", optional=False),
    Series("tau_hat", "s", "/delay/tau_hat", "estimated delay that schedules the surrogate", "elementwise",
           "a function of the delay schedule and a seeded noise, elementwise (4 ulp of its peak)"),
    Series("x_surrogate", "m", "/surrogate/x", "TP surrogate position (NaN after it was stopped; three axes: the "
           "PHANToM's pose-scheduled surrogate's tip displacement)", "model",
           "the output of S(tau_hat) = sum_r w_r S_r, hull-invariant; slices known to sqrt(eps): first-order "
           "sensitivity of the output to that", axes=True),
    Series("error_x", "m", "/error/x", "device - surrogate position (three axes: per axis)", "difference",
           "x_device - x_surrogate: the sum of their bounds", of=("x_device", "x_surrogate"), axes=True),
    Series("weights", "1", "/surrogate/weights", "TP weighting functions at tau_hat, one column per vertex",
           "none", "not unique to rounding: the hull (CNO's Nelder-Mead end point) moves them by ~1e-7 between "
           "BLAS kernels while S(tau) = sum_r w_r S_r does not; x_surrogate checks S(tau)", columns=True),
    # the controllers' series (testbed.control.laws): present in runs with a controller
    Series("u_control", "N", "/control/u", "controller force", "integration", _LOOP_WHY),
    Series("passivity_energy", "J", "/passivity/energy", "passivity observer energy", "integration", _LOOP_WHY),
    Series("passivity_damping", "N s/m", "/passivity/damping", "passivity controller damping", "integration",
           _LOOP_WHY),
    Series("passivity_energy_remote", "J", "/passivity/energy_remote", "remote passivity observer energy "
           "(two-port TDPA)", "integration", _LOOP_WHY),
    Series("passivity_drift", "m", "/passivity/drift", "lag x - x_r of the remote contact point behind the handle "
           "(two-port TDPA)", "integration", _LOOP_WHY),
    Series("control_kx", "N/m", "/control/kx", "stiffness gain of a tp controller at tau_hat", "elementwise",
           "the design's gains interpolated at tau_hat, elementwise (4 ulp of its peak)"),
    Series("control_kv", "N s/m", "/control/kv", "damping gain of a tp controller at tau_hat", "elementwise",
           "the design's gains interpolated at tau_hat, elementwise (4 ulp of its peak)"),
    Series("control_weights", "1", "/control/weights", "a tp controller's scheduling weights at tau_hat, one "
           "column per vertex", "elementwise", "the design's weight table interpolated at tau_hat, elementwise",
           columns=True),
    Series("rate_hat", "1", "/delay/rate_hat", "estimated delay rate d tau / dt", "elementwise",
           "a function of the delay schedule, elementwise (4 ulp of its peak)"),
    # the sampled device's servo (testbed.physics.servo): present in runs on the sampled device
    Series("encoder_count", "count", "/servo/encoder_count", "the encoder's count at each tick (0 with an exact "
           "encoder)", "integration", "the nearest count of the integrated position: equal unless the position "
           "lies within the loop's rounding (4 s N eps max|x|) of a half count", axes=True),
    Series("v_estimate", "m/s", "/servo/v_estimate", "the servo's velocity estimate at each tick", "integration",
           _LOOP_WHY, axes=True),
    Series("f_command", "N", "/servo/f_command", "the force the servo commands (along +x: -F_e + u; three axes: "
           "the tip force commanded)", "integration", _LOOP_WHY, axes=True),
    Series("f_applied", "N", "/servo/f_applied", "the force applied over the period (the command of compute_delay "
           "periods before, saturated at force_limit; along +x; three axes: the tip force the held motor "
           "commands exert)", "integration", _LOOP_WHY, axes=True),
    # the bilateral loop's series (testbed.physics.bilateral): present in runs with [remote] kind = "mujoco"
    Series("x_remote", "m", "/remote/x", "slave position", "integration", _DEVICE_WHY),
    Series("v_remote", "m/s", "/remote/v", "slave velocity", "integration", _DEVICE_WHY),
    Series("f_contact", "N", "/force/contact", "MuJoCo's contact force of the slave's tip on the wall (>= 0)",
           "integration", "MuJoCo's constraint solve inside its RK4 loop: the loop's accumulated rounding, "
           "4 s N eps max|s|"),
    Series("f_coupling", "N", "/force/coupling", "coupling force F_c on the slave (MuJoCo's actuator force)",
           "integration", _DEVICE_WHY),
    Series("tau_forward", "s", "/delay/tau_forward", "forward delay applied at each control instant",
           "elementwise", "a closed-form or seeded profile evaluated elementwise (4 ulp of its peak)"),
    # a packet delay's receiver (delay.kind = network or trace): present in runs whose delay is packets
    Series("packet_stamp", "s", "/network/held_stamp", "send stamp s* of the sample held at each control instant "
           "(NaN before the first arrival)", "elementwise", _PACKET_WHY),
    Series("packet_arrival", "s", "/network/held_arrival", "arrival time of the packet held at each control "
           "instant (NaN before the first arrival)", "elementwise", _PACKET_WHY),
    Series("tau_forward_hat", "s", "/delay/tau_forward_hat", "estimated forward delay that schedules a bilateral "
           "surrogate", "elementwise", "a function of the delay schedule and a seeded noise, elementwise (4 ulp of "
           "its peak)"),
    # the PHANToM (testbed.physics.device3): its joints, beside the device's own series (x_device .. f_wall, (K, 3))
    Series("joint_angles", "rad", "/device3/q", "the PHANToM's joint angles q1, q2, q3", "integration", _DEVICE_WHY,
           columns=True),
    Series("joint_positions", "rad or m", "/device3/joints", "a device file's joints j1, j2, j3 (rad for a hinge, "
           "m for a slide: docs/devices.md, \"A device of your own\")", "integration", _DEVICE_WHY, columns=True),
    Series("joint_torque_remote", "N m", "/device3/torque_remote", "the PHANToM's joint torques J(q)^T F of the "
           "remote tip force, joints 1, 2, 3", "integration", _DEVICE_WHY, columns=True),
    Series("joint_counts", "count", "/device3/counts", "the PHANToM's joint encoder counts (its sampled servo; 0 "
           "with exact angles), joints 1, 2, 3", "integration", "the nearest count of the integrated angles: equal "
           "unless an angle lies within the loop's rounding of a half count", columns=True),
    Series("motor_current", "A", "/device3/current", "the PHANToM's motor currents applied over each servo period "
           "(clipped at the peak current), motors 1, 2, 3", "integration", _LOOP_WHY, columns=True),
    # the three-axis bilateral loop (testbed.physics.remote3): a three-axis device with [remote] kind = "mujoco"
    Series("slave_position", "m", "/remote3/x", "the slave tip's displacement from its start, columns x, y, z",
           "integration", _DEVICE_WHY, columns=True),
    Series("slave_velocity", "m/s", "/remote3/v", "the slave tip's velocity, columns x, y, z", "integration",
           _DEVICE_WHY, columns=True),
    Series("f_contact3", "N", "/remote3/f_contact", "MuJoCo's contact force on the slave tip, columns x, y, z",
           "integration", "MuJoCo's constraint solve inside its RK4 loop: the loop's accumulated rounding, "
           "4 s N eps max|s|", columns=True),
    Series("f_coupling3", "N", "/remote3/f_coupling", "the coupling force on the slave, columns x, y, z",
           "integration", _DEVICE_WHY, columns=True),
)

#: a packet delay's log, one entry per packet put on the wire (``testbed.network.PacketLog`` and the receiver's
#: fate of each), recorded on the ``packet`` timeline (the packet's index) at ``/network/packets/<name>``
PACKET_SERIES: tuple[Series, ...] = (
    Series("send", "s", "/network/packets/send", "send time", "elementwise", _PACKET_WHY, optional=False),
    Series("arrival", "s", "/network/packets/arrival", "arrival time (NaN: lost)", "elementwise", _PACKET_WHY,
           optional=False),
    Series("stamp", "s", "/network/packets/stamp", "send stamp: the time of the remote sample it carries",
           "elementwise", _PACKET_WHY, optional=False),
    Series("duplicate", "1", "/network/packets/duplicate", "1 for a copy made on the way (netem's duplicate)",
           "exact", "a decision of the seeded channel (a comparison of a draw with a probability)", optional=False),
    Series("sequence", "1", "/network/packets/sequence", "index of the sample it carries", "exact",
           "integer counting", optional=False),
    Series("fate", "1", "/network/packets/fate", "the receiver's verdict, an index into "
           "testbed.network.receiver.FATES (applied, lost, duplicate, late, stale, in_flight)", "exact",
           "comparisons of arrival times with the physics steps (1 ns tolerance: round-off cannot flip them)",
           optional=False),
)
PACKET_BY_NAME: dict[str, Series] = {s.name: s for s in PACKET_SERIES}

BY_NAME: dict[str, Series] = {s.name: s for s in SERIES}
BY_ENTITY: dict[str, Series] = {s.entity: s for s in SERIES if s.entity}
#: the series every device run has
DEVICE = tuple(s.name for s in SERIES if not s.optional)


def spec(name: str) -> Series:
    """The declaration of series ``name`` (KeyError naming the known ones otherwise)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"{name!r} is not a declared series (known: {', '.join(BY_NAME)})") from None


@dataclass(frozen=True)
class Trace(Mapping):
    """The series of one run, all sampled at the same control instants ``t`` (s): a read-only mapping from
    series name (``SERIES``) to array, ``t`` first, then in declaration order. A ``columns`` series is (K, R), an
    ``axes`` series (K,) on the slider and (K, 3) on a three-axis device.

    Build one with ``Trace.of(mapping)``: unknown names and series of another length are refused.
    """

    arrays: Mapping[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def of(cls, values: Mapping[str, np.ndarray]) -> Trace:
        if "t" not in values:
            raise ValueError("a trace needs its time series 't'")
        n = len(values["t"])
        ordered = {}
        for s in SERIES:
            if s.name in values:
                a = np.array(values[s.name], dtype=float, copy=True)
                if len(a) != n or not s.shape_ok(a.shape):
                    raise ValueError(f"series {s.name}: shape {a.shape} for {n} samples")
                a.setflags(write=False)
                ordered[s.name] = a
        unknown = set(values) - set(ordered)
        if unknown:
            raise ValueError(f"not declared series: {', '.join(sorted(unknown))} (see trace.SERIES)")
        return cls(ordered)

    def with_series(self, **values: np.ndarray) -> Trace:
        """A trace with more series (or replaced ones)."""
        return Trace.of({**self.arrays, **values})

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.arrays)

    def __len__(self) -> int:
        return len(self.arrays)

    @property
    def samples(self) -> int:
        return len(self.arrays["t"])

    def specs(self) -> tuple[Series, ...]:
        return tuple(BY_NAME[name] for name in self.arrays)


def along(values: Mapping[str, np.ndarray], direction: Sequence[float]) -> Trace:
    """The one-axis view of a three-axis trace: every ``axes`` series (``x_device``, ``v_device``, ``f_operator``,
    ``f_wall``, the servo's) that is (K, 3) replaced by its component along the operator's unit direction d,
    values @ d (what the one-axis summaries and the verdict read; with the slider's sign: ``f_wall`` . d positive
    pushes the tip back along -d); the other series as they are, ``encoder_count`` among them (counts are per
    axis: a count has no component along d)."""
    d = np.asarray(direction, dtype=float)
    return Trace.of({key: np.asarray(v) @ d if key in BY_NAME and BY_NAME[key].axes and np.ndim(v) == 2
                     and key != "encoder_count" else v for key, v in values.items()})


def concatenate(parts: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Blocks of the same series joined in time (the keys every block has)."""
    if not parts:
        return {}
    keys = [k for k in parts[0] if all(k in p for p in parts)]
    return {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in keys}


def tolerance(series: Series, recorded: Mapping[str, np.ndarray], *, steps: int, substeps: int,
              model_bound: float = 0.0) -> float:
    """The bound of ``series.compare`` for its recorded series (units of the series; see the module docstring).

    recorded: the recorded trace (a difference needs the series it is made of); steps: control steps of the
    run; substeps: physics steps per control step; model_bound: the surrogate output's first-order bound (m),
    computed by ``verify`` from the re-run's model.
    """
    rule = series.compare
    if rule == "difference":
        return sum(tolerance(BY_NAME[name], recorded, steps=steps, substeps=substeps, model_bound=model_bound)
                   for name in series.of)
    values = np.asarray(recorded[series.name], dtype=float)
    finite = values[np.isfinite(values)]
    peak = float(np.max(np.abs(finite))) if finite.size else 0.0
    if rule == "exact":
        return 0.0
    if rule == "elementwise":
        return 4 * EPS * peak
    if rule == "integration":
        return 4 * substeps * max(steps, 1) * EPS * peak
    if rule == "model":
        return model_bound
    return float("inf")
