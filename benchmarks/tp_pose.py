"""The PHANToM's TP model over the delay and the pose (experiments/phantom_pose_transform.toml) off its grid, its
size beside a family of per-pose models, and its surrogate beside the device while the handle moves slowly
through the workspace.

    TESTBED_CACHE=... python benchmarks/tp_pose.py [--points 6] [--seed 5] [--cold]

1. Off the grid: ``--points`` (tau, q2, q3) drawn uniformly in the model's domain (seeded), each at least a third
   of a grid step from every grid value. At each: a fresh identification there (three device runs, as at a grid
   point), the frozen TP model's [A | B] against it (relative max entry error), its rightmost root and the fresh
   model's against the exact linearized delayed loop's (``device3.linearized_phantom``), and the frozen TP model's
   small-motion response (the transform's PRBS along each axis) against the device's (relative max error).
2. Size: vertices per mode, their product, the stored numbers (vertices, weight tables), beside a family of
   per-pose LTI models at the same grid (one [A | B] per grid point), and beside the numbers that family really
   varies in (P's six entries per point).
3. The surrogate: the shipped phantom_pose_surrogate experiment's device run (simulated here, the same settings),
   the pose-scheduled TP surrogate (exact delay: the estimator is not the point here), the per-pose LTI model of
   the start pose, and the same LPV structure with the closed-form P(q(t)) (the best any model of this structure
   scheduled by (tau, q) can do: what remains is the dynamics it leaves out, C(q, q') q' and the time variation
   of P along the motion).
``--cold`` builds the model afresh (timed) instead of reusing the cache.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from testbed.config.load import shipped_experiment  # noqa: E402
from testbed.execution.experiment import load_experiment  # noqa: E402
from testbed.online import pose_surrogate  # noqa: E402
from testbed.physics import device3  # noqa: E402
from testbed.tp import pose_kind  # noqa: E402
from testbed.tp.kinds import load_config  # noqa: E402
from testbed.tp.structured import collocation_nodes  # noqa: E402
from testbed.tp.transform import build_or_load  # noqa: E402


def off_grid_points(config, count: int, seed: int) -> list[tuple[float, float, float]]:
    """(tau, q2, q3) uniformly in the domain, each at least a third of a grid step from every grid value."""
    rng = np.random.default_rng(seed)
    grids = config.settings.grids()
    out: list[tuple[float, float, float]] = []
    while len(out) < count:
        point = [rng.uniform(g[0], g[-1]) for g in grids]
        if all(np.min(np.abs(g - p)) > np.min(np.diff(g)) / 3 for g, p in zip(grids, point, strict=True)):
            out.append((point[0], point[1], point[2]))
    return out


def rightmost(A: np.ndarray) -> complex:
    eig = np.linalg.eigvals(A)
    return complex(eig[np.argmax(eig.real)])


def off_grid(config, model, points) -> None:
    s, p = config.settings, config.plant
    dt = config.device.control_dt
    structure = pose_kind.transport(collocation_nodes(s.collocation))
    n = model.states
    print(f"\n1. off the grid ({len(points)} points; relative errors; roots in 1/s)")
    print(f"{'tau s':>8} {'q2':>6} {'q3':>6} | {'[A|B] vs fresh':>14} | {'exact root':>20} {'TP':>9} {'fresh':>9} | "
          f"{'response':>9}")
    rows = []
    for tau, q2, q3 in points:
        runs = pose_kind.point_runs(config, tau, q2, q3)
        fresh = pose_kind.identify_point(runs, tau, dt, p.b, p.k, nodes=s.ident_nodes)
        S_fresh = structure.slice(tau, fresh.P, p.b, p.k)
        A, B = model.system(tau, q2, q3)
        S_tp = np.concatenate([A, B], axis=1)
        slice_error = float(np.max(np.abs(S_tp - S_fresh)) / np.max(np.abs(S_fresh)))
        exact = complex(device3.linearized_phantom((0.0, q2, q3), p.b, p.k).roots(tau, 1)[0])
        tp_root, fresh_root = rightmost(A), rightmost(S_fresh[:, :n])
        forces = np.stack([r["f"] for r in runs])
        positions = np.stack([r["x"] for r in runs])
        y = np.stack([pose_surrogate.simulate(model, f, np.full(len(f), tau), np.tile([0.0, q2, q3], (len(f), 1)),
                                              dt).y for f in forces])
        response = float(np.max(np.abs(y - positions)) / np.max(np.abs(positions)))
        rows.append((slice_error, abs(tp_root - exact) / abs(exact), abs(fresh_root - exact) / abs(exact), response))
        print(f"{tau:8.4f} {q2:6.3f} {q3:6.3f} | {slice_error:14.2e} | {exact.real:9.3f}{exact.imag:+9.3f}j "
              f"{abs(tp_root - exact) / abs(exact):9.2e} {abs(fresh_root - exact) / abs(exact):9.2e} | "
              f"{response:9.2e}")
    worst = np.max(np.array(rows), axis=0)
    print(f"{'worst':>22} | {worst[0]:14.2e} | {'':>20} {worst[1]:9.2e} {worst[2]:9.2e} | {worst[3]:9.2e}")


def size(config, model) -> None:
    grids = config.settings.grids()
    n, m = model.states, model.inputs
    points = math.prod(len(g) for g in grids)
    tp_numbers = model.vertices.size + sum(W.size for W in model.weights_tables)
    family = points * n * (n + m)
    print("\n2. size")
    print(f"modes {', '.join(f'{name} ({len(g)} points)' for name, g in zip(model.parameters, grids, strict=True))}")
    print(f"vertices per mode {' x '.join(map(str, model.vertex_counts))} = {model.n_vertices} "
          f"(kept singular values {' x '.join(map(str, model.kept))}; numerical ranks "
          f"{' x '.join(map(str, model.rank))})")
    print(f"TP model: {model.n_vertices} vertex systems of {n} x {n + m} + weight tables = {tp_numbers} numbers")
    print(f"per-pose family at the grid: {points} LTI models of {n} x {n + m} = {family} numbers "
          f"({family / tp_numbers:.2f} x the TP model's); the numbers that vary in it: {points} x 6 entries of P = "
          f"{points * 6}")


def surrogate(model, config) -> None:
    from testbed.physics.profiles import Constant

    exp = load_experiment(shipped_experiment("phantom_pose_surrogate.toml"))
    dt = exp.device.control_dt
    run = device3.simulate3(exp.plant, exp.environment, exp.device, exp.delay, exp.input, exp.duration)
    trace = run.trace
    x, f, q = np.asarray(trace["x_device"]), np.asarray(trace["f_operator"]), np.asarray(trace["joint_angles"])
    tau = np.asarray(trace["tau"])
    assert isinstance(exp.delay, Constant)
    scheduled = pose_surrogate.simulate(model, f, tau, q, dt).y
    frozen = pose_surrogate.simulate(model, f, tau, np.broadcast_to(q[0], q.shape), dt).y

    def closed_form(nodes: int) -> np.ndarray:  # the LPV structure with P(q(t)) exact (workspace frame), ZOH steps
        structure = pose_kind.transport(collocation_nodes(nodes))
        k = structure.states
        z, out = np.zeros(k), np.zeros_like(x)
        from testbed.tp.lti import expm_batch

        for i in range(len(x)):
            out[i] = structure.C @ z
            M = np.zeros((k + 3, k + 3))
            M[:k] = structure.slice(float(tau[i]), pose_kind.inverse_inertia(q[i]), exp.plant.b, exp.plant.k)
            E = expm_batch(M[None] * dt)[0]
            z = E[:k, :k] @ z + E[:k, k:] @ f[i]
        return out

    peak = float(np.max(np.linalg.norm(x, axis=1)))
    print(f"\n3. the surrogate beside the device (phantom_pose_surrogate: {exp.duration:g} s, tau = "
          f"{float(tau[0]):g} s; the tip travels up to {peak * 1e3:.1f} mm; q2 in [{q[:, 1].min():.3f}, "
          f"{q[:, 1].max():.3f}], q3 in [{q[:, 2].min():.3f}, {q[:, 2].max():.3f}], q1 in [{q[:, 0].min():.3f}, "
          f"{q[:, 0].max():.3f}] rad); |x_device - x| m")
    nodes = config.settings.collocation
    for label, y in (("TP, scheduled by (tau, q2, q3) and q1", scheduled),
                     ("per-pose LTI model of the start pose", frozen),
                     (f"closed-form P(q(t)), {nodes} nodes", closed_form(nodes)),
                     ("closed-form P(q(t)), 16 nodes", closed_form(16))):
        e = np.linalg.norm(x - y, axis=1)
        print(f"{label:>42}: max {np.max(e):.3e}  rms {math.sqrt(np.mean(e ** 2)):.3e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=6)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--cold", action="store_true", help="build the model afresh (timed)")
    args = parser.parse_args()
    config = load_config(shipped_experiment("phantom_pose_transform.toml"))
    t0, c0 = time.perf_counter(), time.process_time()
    model = pose_kind.build(config) if args.cold else build_or_load(config)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"model: {'built' if args.cold else 'built or reused'} in {wall:.1f} s wall, {cpu:.1f} s CPU of this "
          f"process; {model.states} states, {model.n_vertices} vertices, largest identification residual "
          f"{model.metadata['identification']['max_residual_m']:.2e} m, P within "
          f"{model.metadata['identification']['max_relative_error_inverse_inertia']:.2e} of the closed form, "
          f"reconstruction error {model.metadata['reconstruction_error']:.2e}")
    off_grid(config, model, off_grid_points(config, args.points, args.seed))
    size(config, model)
    surrogate(model, config)


if __name__ == "__main__":
    main()
