"""The placement energy of reference §2.3 (the official reward's negative).

Per candidate, summed over the optimised (dynamic) objects j, with p_j / s_j the body
origin (its canonical mesh's AABB centre, so the official c_j offset is built in) at the
placed / settled pose, o_j / q_orig,j the reference (canonicalised, or carried with an
already settled group root) position / orientation, v_j the linear velocity after 15
steps and θ(q1, q2) = 2·acos(min(|q1·q2|, 1)) (computed as the angle of R1ᵀR2 by atan2,
the same angle but exact near 0):

    E = 1·Σ‖s_j − p_j‖ + 1·Σθ(q_s,j, q_p,j) + 6·Σ‖s_j − o_j‖ + 1·Σθ(q_s,j, q_orig,j)
      + 1·Σ‖v_j‖ + 0.5·#pairs colliding when settled + 0.5·#pairs colliding when placed

Terms are returned in that order (TERM_NAMES), metres / radians / m/s / counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TERM_NAMES = ("pos_stab", "rot_stab", "pos_layout", "rot_layout", "vel", "settled_pen", "place_pen")


@dataclass(frozen=True, kw_only=True)
class EnergyWeights:
    pos_stab: float = 1.0
    rot_stab: float = 1.0
    pos_layout: float = 6.0
    rot_layout: float = 1.0
    vel: float = 1.0
    settled_pen: float = 0.5
    place_pen: float = 0.5

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in TERM_NAMES])


def rotation_angle(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between R1 and R2, broadcast over leading axes."""
    R = np.swapaxes(R1, -1, -2) @ R2
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    return np.arctan2(0.5 * np.linalg.norm(v, axis=-1), 0.5 * (tr - 1.0))


def energy_terms(placed: np.ndarray, settled: np.ndarray, velocity: np.ndarray, reference: np.ndarray,
                 settled_pen: np.ndarray, place_pen: np.ndarray) -> np.ndarray:
    """(P, 7) raw terms. placed, settled: (P, n, 4, 4); velocity (P, n, 3); reference (n, 4, 4)
    or (P, n, 4, 4); settled_pen, place_pen: (P,) pair counts."""
    placed, settled, reference = (np.asarray(a, float) for a in (placed, settled, reference))
    if reference.ndim == 3:
        reference = np.broadcast_to(reference, placed.shape)
    s, p, o = settled[..., :3, 3], placed[..., :3, 3], reference[..., :3, 3]
    terms = np.stack([
        np.linalg.norm(s - p, axis=-1).sum(-1),
        rotation_angle(settled[..., :3, :3], placed[..., :3, :3]).sum(-1),
        np.linalg.norm(s - o, axis=-1).sum(-1),
        rotation_angle(settled[..., :3, :3], reference[..., :3, :3]).sum(-1),
        np.linalg.norm(np.asarray(velocity, float), axis=-1).sum(-1),
        np.asarray(settled_pen, float),
        np.asarray(place_pen, float),
    ], -1)
    return terms


def total_energy(terms: np.ndarray, weights: EnergyWeights = EnergyWeights()) -> np.ndarray:
    return np.asarray(terms) @ weights.vector()
