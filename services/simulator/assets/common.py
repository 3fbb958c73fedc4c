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


def _cross2(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _hull_2d(p: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise) of 2-D points, monotone chain."""
    p = np.unique(np.round(p, 12), axis=0)
    if len(p) < 3:
        return p

    def half(points):
        out = []
        for q in points:
            while len(out) >= 2 and _cross2(out[-1] - out[-2], q - out[-2]) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _inside_polygon(poly: np.ndarray, q: np.ndarray, margin: float) -> bool:
    if len(poly) < 3:
        return False
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        if _cross2(e, q - a) / np.linalg.norm(e) < margin:
            return False
    return True


def lying_pose(parts: list[Part]) -> np.ndarray:
    """The pose lying on a table, for elongated objects (pen, rod, tube,
    dropper, pestle): among the faces of the convex hull of all collision
    pieces whose normal is near horizontal in the asset frame (the object's
    z axis ends up horizontal) and that hold the centre of mass above them
    (stable), the one with the lowest centre of mass; ties go to the first
    face found. The result puts that face on z = 0, the object's axis along
    +x and the centre of mass above the table origin. Deterministic.
    """
    pts = np.vstack([c.vertices for p in parts for c in p.collision])
    h = trimesh.convex.convex_hull(pts)
    com = _center_of_mass(parts)
    normals = np.unique(np.round(h.face_normals, 6), axis=0)
    best = None
    for n in normals:
        n = n / np.linalg.norm(n)
        if abs(n[2]) > 0.5:
            continue
        d = h.vertices @ n
        dmax = d.max()
        on_face = h.vertices[d > dmax - 1e-7]
        # 2-D basis of the face plane
        u = np.cross(n, [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        poly = _hull_2d(np.c_[on_face @ u, on_face @ w])
        if not _inside_polygon(poly, np.array([com @ u, com @ w]), 1e-6):
            continue
        height = dmax - com @ n
        if best is None or height < best[0] - 1e-9:
            best = (height, n)
    if best is None:
        raise ValueError("lying_pose: no stable face with a horizontal axis")
    n = best[1]
    # R (world = R @ asset) takes n to -z (the face down) and the asset z
    # axis, projected into the face plane, to +x: rows x_new, (-n) x x_new, -n.
    z_img = np.array([0.0, 0.0, 1.0]) - n[2] * n
    x_new = z_img / np.linalg.norm(z_img)
    R = np.stack([x_new, np.cross(-n, x_new), -n])
    T = np.eye(4)
    T[:3, :3] = R
    c = R @ com
    T[:3, 3] = [-c[0], -c[1], -(pts @ R.T)[:, 2].min()]
    return T
