"""Physical metrics of a reconstructed scene (the same definitions for every method).

The official code defines none (reference §2.7), so ours are, with the scene z up on a
ground plane at z = 0 (friction 1, the physics of `physics.PhysicsParams`: dt 1/60 s,
damping 0.3, convex hull shapes), fixed objects static, every other object dynamic:

- collision (scene level): 1.0 when any pair of objects' convex hulls intersects at the
  final poses (the exact GJK test of `collision.py`; touching counts), else 0.0; a
  benchmark's "collision rate" is its mean over scenes.
- pair collision rate: intersecting pairs / all pairs at the final poses (0 for < 2 objects).
- stability rate: the fraction of movable objects whose displacement (of the body origin,
  the mesh's AABB centre) is < 1 cm AND whose rotation is < 5° after a 2 s settle (120
  steps of 1/60 s) started at rest from the final poses.
- drift: the mean displacement (m) of the movable objects during that 2 s settle.
- linear / angular velocity: the mean norm (m/s, rad/s) of the movable objects' linear /
  angular velocities at the end of the first 0.25 s (15 steps) of that settle.
Fixed objects do not count in the stability, drift and velocity means (they cannot move).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from resem3d.reconstruction.collision import pair_collisions
from resem3d.reconstruction.energy import rotation_angle
from resem3d.reconstruction.physics import BatchScene, BodySpec, PhysicsParams

SETTLE_S = 2.0
VEL_S = 0.25
STABLE_DISP = 0.01
STABLE_ROT_DEG = 5.0


def physical_metrics(hulls: dict[str, np.ndarray], poses: dict[str, np.ndarray], fixed: set[str] = frozenset(),
                     params: PhysicsParams | None = None, ground_z: float = 0.0,
                     parts: dict[str, list[np.ndarray]] | None = None) -> dict:
    """The metrics above for objects given by local hulls (or, for open containers, their
    convex `parts`, used for both the collision test and physics) and 4x4 poses."""
    parts = parts or {}
    params = params or PhysicsParams()
    names = list(hulls)
    n = len(names)
    H = [parts[k] if parts.get(k) else np.asarray(hulls[k], float) for k in names]
    T = np.array([poses[k] for k in names], float)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    coll = pair_collisions(H, T, pairs)[0] if pairs else np.zeros(0, bool)
    out = {
        "collision": float(coll.any()) if pairs else 0.0,
        "pair_collision_rate": float(coll.mean()) if pairs else 0.0,
        "colliding_pairs": [[names[i], names[j]] for (i, j), c in zip(pairs, coll) if c],
    }
    dyn = [k for k in names if k not in fixed]
    if not dyn:
        out.update(stability_rate=1.0, drift=0.0, linear_velocity=0.0, angular_velocity=0.0, n_movable=0)
        return out
    steps = int(round(SETTLE_S / params.timestep))
    vsteps = int(round(VEL_S / params.timestep))
    p = replace(params, total_steps=steps, vel_steps=vsteps)
    stat = [k for k in names if k in fixed]
    bodies = [BodySpec(k, hulls[k], False, parts.get(k)) for k in stat] + [BodySpec(k, hulls[k], True, parts.get(k)) for k in dyn]
    scene = BatchScene(bodies, [poses[k] for k in stat], 1, p, ground_z)
    start = np.array([poses[k] for k in dyn], float)
    res = scene.settle(start[None])
    end = res.settled[0]
    disp = np.linalg.norm(end[:, :3, 3] - start[:, :3, 3], axis=1)
    rot = np.degrees(rotation_angle(end[:, :3, :3], start[:, :3, :3]))
    stable = (disp < STABLE_DISP) & (rot < STABLE_ROT_DEG)
    out.update(
        stability_rate=float(stable.mean()),
        drift=float(disp.mean()),
        linear_velocity=float(np.linalg.norm(res.velocity[0], axis=1).mean()),
        angular_velocity=float(np.linalg.norm(res.angular_velocity[0], axis=1).mean()),
        n_movable=len(dyn),
        per_object={k: {"displacement": float(d), "rotation_deg": float(r), "stable": bool(s)}
                    for k, d, r, s in zip(dyn, disp, rot, stable)},
    )
    return out
