"""Damped least-squares inverse kinematics on the reduced Pinocchio model.

Used to seed MPPI's nominal sequence when the target is far: the error is the
tool position error (and, when an orientation target is given, the rotation
error log3(Rᵀ R*) in the world-aligned frame); each iteration solves
Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e, limits the step, and clamps q to the joint range.

Clamping at the limits can stall the iteration; `solve_ik_restarts` then
retries from seeded random configurations within the limits and keeps the
solution with the smallest (position + 0.1·rotation) error, preferring the
first acceptable one (the one closest to the start, which is tried first).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .kinematics import ArmModel


def _error(arm: ArmModel, q, target_pos, target_rot) -> tuple[float, float]:
    p, R = arm.tool_pose(q)
    rot = 0.0 if target_rot is None else float(np.linalg.norm(pin.log3(R.T @ np.asarray(target_rot, dtype=float))))
    return float(np.linalg.norm(np.asarray(target_pos) - p)), rot


def solve_ik_restarts(arm: ArmModel, q0, target_pos, target_rot=None, *, restarts: int = 8, seed: int = 0,
                      pos_tol: float = 2e-3, rot_tol: float = 2e-2, lower=None, upper=None,
                      **kw) -> tuple[np.ndarray, float, float]:
    """(q, position error m, rotation error rad): `solve_ik` from q0, then from random starts if needed."""
    rng = np.random.default_rng(seed)
    best = None
    lo = arm.spec.lower if lower is None else np.asarray(lower, dtype=float)
    hi = arm.spec.upper if upper is None else np.asarray(upper, dtype=float)
    kw.update(lower=lo, upper=hi)
    starts = [np.clip(np.asarray(q0, dtype=float), lo, hi)] + [rng.uniform(lo, hi) for _ in range(restarts)]
    for start in starts:
        q, _ = solve_ik(arm, start, target_pos, target_rot, **kw)
        pe, re = _error(arm, q, target_pos, target_rot)
        score = pe + 0.1 * re
        if best is None or score < best[0]:
            best = (score, q, pe, re)
        if pe < pos_tol and re < rot_tol:
            break
    return best[1], best[2], best[3]


def solve_ik(arm: ArmModel, q0, target_pos, target_rot=None, *, iters: int = 200, damping: float = 1e-2,
             tol: float = 1e-4, max_step: float = 0.2, rot_weight: float = 0.5, lower=None,
             upper=None) -> tuple[np.ndarray, float]:
    """(q, final position error m) from q0 towards the target pose (base frame), within [lower, upper]."""
    q = np.array(q0, dtype=float)
    lo = arm.spec.lower if lower is None else np.asarray(lower, dtype=float)
    hi = arm.spec.upper if upper is None else np.asarray(upper, dtype=float)
    target_pos = np.asarray(target_pos, dtype=float)
    err_norm = np.inf
    for _ in range(iters):
        p, R = arm.tool_pose(q)
        e_pos = target_pos - p
        J = arm.tool_jacobian(q)
        if target_rot is not None:
            e_rot = R @ pin.log3(R.T @ np.asarray(target_rot, dtype=float))
            e = np.concatenate([e_pos, rot_weight * e_rot])
            J = np.vstack([J[:3], rot_weight * J[3:]])
        else:
            e = e_pos
            J = J[:3]
        err_norm = float(np.linalg.norm(e_pos))
        if np.linalg.norm(e) < tol:
            break
        dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(J.shape[0]), e)
        step = np.max(np.abs(dq))
        if step > max_step:
            dq *= max_step / step
        q = np.clip(q + dq, lo, hi)
    p, _ = arm.tool_pose(q)
    return q, float(np.linalg.norm(target_pos - p))
