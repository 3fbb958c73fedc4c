"""Damped least-squares inverse kinematics on the reduced Pinocchio model.

Used to seed and guide MPPI when the target is far. The task is the tool
position, plus an optional full orientation (error R·log3(Rᵀ R*) in the
world-aligned frame) and optional axis constraints (a, b, θ): the tool-frame
axis a should make the angle θ with the base-frame direction b (the cost's
axis terms). For θ = 0 (or π) the error is the cross product R·a × b, else
the scalar angle difference with its gradient −b·(ω_j × R·a)/sin∠. Each
iteration solves Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e, limits the step and clamps q to
[lower, upper].

Clamping at the limits can stall the iteration; `solve_ik_restarts` then
retries from seeded random configurations within the limits and keeps the
solution with the smallest (position + 0.1·rotation) error, stopping at the
first acceptable one (the start configuration is tried first).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pinocchio as pin

from .kinematics import ArmModel

Axis = tuple[np.ndarray, np.ndarray, float]     # tool axis a, base-frame direction b, angle θ (rad)


def _axes(axes: Sequence | None) -> list[Axis]:
    out = []
    for a, b, theta in axes or ():
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        out.append((a / np.linalg.norm(a), b / np.linalg.norm(b), float(theta)))
    return out


def _error(arm: ArmModel, q, target_pos, target_rot, axes: list[Axis]) -> tuple[float, float]:
    """(position error m, worst rotation/axis error rad)."""
    p, R = arm.tool_pose(q)
    rot = 0.0 if target_rot is None else float(np.linalg.norm(pin.log3(R.T @ np.asarray(target_rot, dtype=float))))
    for a, b, theta in axes:
        ang = math.acos(min(1.0, max(-1.0, float((R @ a) @ b))))
        rot = max(rot, abs(ang - theta))
    return float(np.linalg.norm(np.asarray(target_pos) - p)), rot


def solve_ik_restarts(arm: ArmModel, q0, target_pos, target_rot=None, *, axes=None, restarts: int = 8,
                      seed: int = 0, pos_tol: float = 2e-3, rot_tol: float = 2e-2, lower=None, upper=None,
                      **kw) -> tuple[np.ndarray, float, float]:
    """(q, position error m, rotation error rad): `solve_ik` from q0, then from random starts if needed."""
    rng = np.random.default_rng(seed)
    best = None
    lo = arm.spec.lower if lower is None else np.asarray(lower, dtype=float)
    hi = arm.spec.upper if upper is None else np.asarray(upper, dtype=float)
    axes = _axes(axes)
    kw.update(lower=lo, upper=hi, axes=axes)
    starts = [np.clip(np.asarray(q0, dtype=float), lo, hi)] + [rng.uniform(lo, hi) for _ in range(restarts)]
    for start in starts:
        q, _ = solve_ik(arm, start, target_pos, target_rot, **kw)
        pe, re = _error(arm, q, target_pos, target_rot, axes)
        score = pe + 0.1 * re
        if best is None or score < best[0]:
            best = (score, q, pe, re)
        if pe < pos_tol and re < rot_tol:
            break
    return best[1], best[2], best[3]


def solve_ik(arm: ArmModel, q0, target_pos, target_rot=None, *, axes=None, iters: int = 200,
             damping: float = 1e-2, tol: float = 1e-4, max_step: float = 0.2, rot_weight: float = 0.5,
             lower=None, upper=None) -> tuple[np.ndarray, float]:
    """(q, final position error m) from q0 towards the target (base frame), within [lower, upper]."""
    q = np.array(q0, dtype=float)
    lo = arm.spec.lower if lower is None else np.asarray(lower, dtype=float)
    hi = arm.spec.upper if upper is None else np.asarray(upper, dtype=float)
    target_pos = np.asarray(target_pos, dtype=float)
    axes = _axes(axes)
    for _ in range(iters):
        p, R = arm.tool_pose(q)
        J6 = arm.tool_jacobian(q)
        Jw = J6[3:]
        errs, rows = [target_pos - p], [J6[:3]]
        if target_rot is not None:
            errs.append(rot_weight * (R @ pin.log3(R.T @ np.asarray(target_rot, dtype=float))))
            rows.append(rot_weight * Jw)
        for a, b, theta in axes:
            v = R @ a
            dv = np.cross(Jw.T, v).T                    # (3, n): d(R a)/dq_j = ω_j × (R a)
            if theta < 1e-3 or theta > math.pi - 1e-3:
                bb = b if theta < 1e-3 else -b
                errs.append(rot_weight * -np.cross(v, bb))
                rows.append(rot_weight * -np.cross(bb, dv.T).T)   # d(v × b) = dv × b = -(b × dv)
            else:
                cos = float(np.clip(v @ b, -1.0, 1.0))
                sin = max(math.sqrt(1.0 - cos * cos), 1e-3)
                errs.append(np.array([rot_weight * -(math.acos(cos) - theta)]))
                rows.append(rot_weight * (-(b @ dv) / sin)[None, :])
        e = np.concatenate(errs)
        J = np.vstack(rows)
        if np.linalg.norm(e) < tol:
            break
        dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(J.shape[0]), e)
        step = np.max(np.abs(dq))
        if step > max_step:
            dq *= max_step / step
        q = np.clip(q + dq, lo, hi)
    p, _ = arm.tool_pose(q)
    return q, float(np.linalg.norm(target_pos - p))
