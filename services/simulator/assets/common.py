"""Helpers shared by the generators."""

from __future__ import annotations

import numpy as np
import trimesh

from .materials import material
from .model import Part


def make_part(name: str, visual: trimesh.Trimesh, collision: list[trimesh.Trimesh],
              mat: str, link: str = "base", mass: float | None = None) -> Part:
    """A Part in material ``mat``; with ``mass`` given, the density becomes the
    effective one that gives that mass over the collision volume (hollow
    housings whose collision is solid)."""
    m = material(mat)
    vol = float(sum(abs(c.volume) for c in collision))
    density = m.density if mass is None else mass / vol
    return Part(name=name, visual=visual, collision=collision, color=m.color,
                density=float(density), link=link, material=mat, friction=m.friction)


def _center_of_mass(parts: list[Part]) -> np.ndarray:
    tot, acc = 0.0, np.zeros(3)
    for p in parts:
        for c in p.collision:
            m = abs(c.volume) * p.density
            tot += m
            acc += m * c.center_mass
    return acc / tot


def lying_pose(parts: list[Part]) -> np.ndarray:
    """The most probable stable pose, among those with the asset's z axis
    near horizontal, of the convex hull of all collision pieces (resting on
    z = 0). For elongated objects (pen, rod, tube, dropper, pestle)."""
    pts = np.vstack([c.vertices for p in parts for c in p.collision])
    h = trimesh.convex.convex_hull(pts)
    com = _center_of_mass(parts)
    transforms, probs = trimesh.poses.compute_stable_poses(h, center_mass=com)
    best = None
    for T, pr in zip(transforms, probs):
        if abs((T[:3, :3] @ [0, 0, 1])[2]) < 0.5 and (best is None or pr > best[1]):
            best = (T, pr)
    if best is None:
        raise ValueError("lying_pose: no stable pose with a horizontal axis")
    T = np.array(best[0], float)
    # Put the object's centre of mass above the table origin, axis along x.
    z_axis = T[:3, :3] @ [0, 0, 1]
    yaw = -np.arctan2(z_axis[1], z_axis[0])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0, 0], [np.sin(yaw), np.cos(yaw), 0, 0],
                   [0, 0, 1, 0], [0, 0, 0, 1]])
    T = Rz @ T
    c = T[:3, :3] @ com + T[:3, 3]
    T[0, 3] -= c[0]
    T[1, 3] -= c[1]
    T[2, 3] -= (T[:3, :3] @ pts.T + T[:3, 3:4])[2].min()
    return T
