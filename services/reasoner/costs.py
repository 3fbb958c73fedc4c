"""The cost a generated cost program returns: a weighted sum of a few terms
the controller knows how to evaluate in batch (reference-facts 1.f).

A cost program builds it with arithmetic on the cost primitives:

    ret_val = 10 * reach_cost(target) + 0.05 * axis_cost("z", [0, 0, -1])

Terms (c = the per-step cost the controller adds to its rollout cost):

* ``position``: c = w * ||p_ee - target||                         (metres)
* ``quaternion``: c = w * 2 * acos(|q_ee . target|)               (radians)
* ``axis``: c = w * |angle(R_ee * v_ee, world_axis) - degree|     (degrees;
  v_ee is an end-effector-frame vector: "x", "y", "z" or 3 numbers), the
  reference's ``compute_world_vector_cost``, generalised from EE axes to any
  EE-frame vector so that a grasped tool's direction can be controlled.

The weights keep the reference's scale: 10 for position with 2 for the
quaternion term, or about 0.05-0.09 for the degree-valued axis term.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

TermKind = Literal["position", "quaternion", "axis"]
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def _vec(value: Any, n: int, what: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class CostTerm:
    kind: TermKind
    weight: float
    target: tuple[float, ...]           # position (3), quaternion wxyz (4) or world axis (3)
    ee_vector: tuple[float, ...] = ()   # axis terms: EE-frame vector (3)
    degree: float = 0.0                 # axis terms: wanted angle, degrees

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "weight": self.weight, "target": list(self.target)}
        if self.kind == "axis":
            out["ee_vector"] = list(self.ee_vector)
            out["degree"] = self.degree
        return out

    def evaluate(self, position: np.ndarray, quat: np.ndarray) -> float:
        """This term's cost at one end-effector pose (for checks and fakes)."""
        from resem3d.reasoner.geometry import quat_angle, quat_rotate, vector_angle_deg

        if self.kind == "position":
            return self.weight * float(np.linalg.norm(np.asarray(position) - np.asarray(self.target)))
        if self.kind == "quaternion":
            return self.weight * quat_angle(quat, np.asarray(self.target))
        v = quat_rotate(quat, np.asarray(self.ee_vector))
        return self.weight * abs(vector_angle_deg(v, np.asarray(self.target)) - self.degree)


class CostSpec:
    """An immutable weighted sum of `CostTerm`s; supports ``w * spec`` and ``a + b``."""

    __array_ufunc__ = None   # let numpy scalars defer to __rmul__

    def __init__(self, terms: tuple[CostTerm, ...] = ()) -> None:
        self.terms = tuple(terms)

    def __add__(self, other: Any) -> "CostSpec":
        if isinstance(other, CostSpec):
            return CostSpec(self.terms + other.terms)
        if isinstance(other, (int, float)) and other == 0:
            return self
        return NotImplemented

    __radd__ = __add__

    def __mul__(self, other: Any) -> "CostSpec":
        if isinstance(other, (int, float, np.floating, np.integer)) and not isinstance(other, bool):
            w = float(other)
            if not np.isfinite(w) or w < 0:
                raise ValueError(f"cost weight must be finite and >= 0, got {other!r}")
            return CostSpec(tuple(CostTerm(t.kind, t.weight * w, t.target, t.ee_vector, t.degree)
                                  for t in self.terms))
        return NotImplemented

    __rmul__ = __mul__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, CostSpec) and self.terms == other.terms

    def __hash__(self) -> int:
        return hash(self.terms)

    def __repr__(self) -> str:
        return "CostSpec(" + " + ".join(f"{t.weight:g}*{t.kind}{list(t.target)}" for t in self.terms) + ")"

    def to_dict(self) -> dict[str, Any]:
        return {"terms": [t.to_dict() for t in self.terms]}

    def evaluate(self, position: np.ndarray, quat: np.ndarray) -> float:
        return float(sum(t.evaluate(position, quat) for t in self.terms))

    def position_target(self) -> np.ndarray | None:
        """The weighted mean of the position targets (None if there is none)."""
        pos = [(t.weight, np.asarray(t.target)) for t in self.terms if t.kind == "position" and t.weight > 0]
        if not pos:
            return None
        w = sum(p[0] for p in pos)
        return sum(p[0] * p[1] for p in pos) / w


    def goal_signature(self) -> np.ndarray:
        """The goal's numbers (position, orientation and axis targets, in term order): a goal that
        moves or turns changes it, so a lagging controller is not taken for a stalled one."""
        parts = [np.asarray(t.target, dtype=float) for t in self.terms if t.weight > 0
                 and t.kind in ("position", "quaternion", "axis")]
        return np.concatenate(parts) if parts else np.zeros(0)


def reach_cost(target: Any) -> CostSpec:
    return CostSpec((CostTerm("position", 1.0, _vec(target, 3, "reach_cost target")),))


def orientation_cost(quat: Any) -> CostSpec:
    q = np.asarray(_vec(quat, 4, "orientation_cost quaternion"))
    n = float(np.linalg.norm(q))
    if n < 1e-9:
        raise ValueError("orientation_cost quaternion must not be zero")
    return CostSpec((CostTerm("quaternion", 1.0, tuple(float(v) for v in q / n)),))


def axis_cost(ee_vector: Any, world_axis: Any, degree: float = 0.0) -> CostSpec:
    if isinstance(ee_vector, str):
        if ee_vector not in AXES:
            raise ValueError(f"axis_cost: EE axis must be 'x', 'y' or 'z', got {ee_vector!r}")
        v = AXES[ee_vector]
    else:
        v = _vec(ee_vector, 3, "axis_cost EE vector")
    a = _vec(world_axis, 3, "axis_cost world axis")
    if np.linalg.norm(v) < 1e-9 or np.linalg.norm(a) < 1e-9:
        raise ValueError("axis_cost vectors must not be zero")
    vn = tuple(float(x) for x in np.asarray(v) / np.linalg.norm(v))
    an = tuple(float(x) for x in np.asarray(a) / np.linalg.norm(a))
    return CostSpec((CostTerm("axis", 1.0, an, vn, float(degree)),))
