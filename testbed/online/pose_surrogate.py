"""The PHANToM's pose-scheduled TP surrogate (``tpmodel.ModesTPModel`` of kind ``phantom_pose``): the qLPV model
z' = A(tau_hat, q2, q3) z + B(tau_hat, q2, q3) F_h, x = C z in the arm's frame, turned into the workspace frame by
the measured q1 (``phantom.base_rotation``), stepped at the control rate beside the device with the operator's force
vector (N), the estimated delay tau_hat (s) and the measured joint angles q (rad).

The frame: the model's states are the arm's (v, x, w_1 .. w_N, three axes each, the axes innermost); every block
of A is a multiple of P (the tip-space inverse inertia) or of the identity, so in the workspace frame
A_w = (I (x) R) A (I (x) R)^T, B_w = (I (x) R) B R^T, C_w = R C (I (x) R)^T with R = R(q1): exact for a frozen q1.
Over each control step the schedule and the force are held and the step is the exact zero-order-hold transition
of the frozen model (as ``surrogate.simulate``): no integration error beyond rounding for that schedule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.physics.phantom import base_rotation as rotation
from testbed.tp.lti import affine_scan, expm_batch
from testbed.tp.tpmodel import ModesTPModel

#: the joint angle of each pose mode's name in the measured q (q1, q2, q3)
JOINT = {"q2": 1, "q3": 2}


@dataclass(frozen=True)
class PoseSurrogateTrace:
    """A simulated stretch: the tip's displacement y (K, 3) m in the workspace frame at the control instants, the
    weights (K, R), how many instants had a parameter clamped into the model's domain, and the (workspace-frame)
    state after the last step."""

    y: np.ndarray
    weights: np.ndarray
    clamped: int
    x_end: np.ndarray


def schedule(model: ModesTPModel, tau_hat, q) -> list[np.ndarray]:
    """The model's parameter values (one array per mode, in its order) from tau_hat (K,) s and q (K, 3) rad."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    return [np.asarray(tau_hat, dtype=float) if name == "tau" else q[:, JOINT[name]] for name in model.parameters]


def frozen_world(model: ModesTPModel, tau_hat, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """(A (K, n, n), B (K, n, 3), C (K, 3, n), W (K, R), clamped) of the frozen model in the workspace frame at
    each instant's delay (s) and pose (K, 3) rad."""
    values, clamped = model.clamp(*schedule(model, tau_hat, q))
    W = model.weights(*values)
    S = np.tensordot(W, model.vertices, axes=([-1], [0]))
    n = model.states
    blocks = n // 3
    R = np.stack([rotation(float(a)) for a in np.atleast_2d(q)[:, 0]])  # (K, 3, 3)
    A = S[:, :, :n].reshape(len(S), blocks, 3, blocks, 3)
    A = np.einsum("kia,kxayb,kjb->kxiyj", R, A, R).reshape(len(S), n, n)
    B = S[:, :, n:].reshape(len(S), blocks, 3, 3)
    B = np.einsum("kia,kxab,kjb->kxij", R, B, R).reshape(len(S), n, 3)
    C = model.C.reshape(3, blocks, 3)
    C = np.einsum("kia,axb,kjb->kixj", R, C, R).reshape(len(S), 3, n)
    return A, B, C, W, clamped


def simulate(model: ModesTPModel, force: np.ndarray, tau_hat: np.ndarray, q: np.ndarray, dt: float,
             x0: np.ndarray | None = None) -> PoseSurrogateTrace:
    """Whole-trace simulation from the workspace-frame state x0 (default 0): y_k = C(q1_k) z_k at the K control
    instants of the force (K, 3) N, tau_hat (K,) s and the measured pose q (K, 3) rad; sample k of each acts over
    [t_k, t_k+1)."""
    force = np.asarray(force, dtype=float)
    A, B, C, W, clamped = frozen_world(model, tau_hat, q)
    n = model.states
    M = np.zeros((len(A), n + 3, n + 3))
    M[:, :n, :n], M[:, :n, n:] = A, B
    # one exponential per distinct frozen model (a held pose and delay repeat it at every step), as
    # ``surrogate.transitions`` does: the rows compared by their bytes, and expm_batch's scaling is the batch's
    # largest norm, the same over the distinct rows, so every exponential has the bits of the whole batch's
    rows = np.ascontiguousarray(M).reshape(len(M), -1)
    _, first, inverse = np.unique(rows.view(np.dtype((np.void, rows.shape[1] * rows.itemsize))).ravel(),
                                         return_index=True, return_inverse=True)
    E = expm_batch(M[first] * dt)[inverse.ravel()]
    z = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).copy()
    states, z = affine_scan(E[:, :n, :n], np.einsum("kij,kj->ki", E[:, :n, n:], force), z)
    return PoseSurrogateTrace(np.einsum("kin,kn->ki", C, states), W, clamped, z)



def pose_summary(model: ModesTPModel, trace, dt: float) -> dict:
    """The pose part of a run's surrogate summary: the modes and their vertices, the joint angles the run swept
    (rad, [min, max] each), and beside the scheduled surrogate the per-pose LTI model of the start pose (the same
    TP model with its pose frozen at the run's first q, fed the same force and delay): its tip error, max and RMS of
    the error vector's norm (m)."""
    q = np.asarray(trace["joint_angles"])
    frozen = simulate(model, trace["f_operator"], trace["tau_hat"], np.broadcast_to(q[0], q.shape), dt)
    error = np.linalg.norm(np.asarray(trace["x_device"]) - frozen.y, axis=1)
    return {"parameters": list(model.parameters), "vertices_per_mode": list(model.vertex_counts),
            **{f"q{i + 1}_range": [float(q[:, i].min()), float(q[:, i].max())] for i in range(3)},
            "frozen": {"pose": q[0].tolist(), "max_abs_error": float(np.max(error)),
                       "rms_error": float(np.sqrt(np.mean(error ** 2)))}}
