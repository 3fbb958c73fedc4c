"""Liquid as small spheres: deterministic particle fills of a container cavity."""

from __future__ import annotations

import numpy as np

from .materials import material
from .model import Cavity

LIQUID_COLOR = material("liquid").color
WATER_DENSITY = material("liquid").density


def fill_particles(cavity: Cavity, count: int, radius: float = 0.004,
                   clearance: float = 0.0005, max_fill: float = 0.95) -> np.ndarray:
    """Centres (count, 3) of ``count`` spheres of ``radius`` stacked in the
    cavity (asset frame of the container), layer by layer from the bottom on a
    square lattice of pitch 2 * radius + clearance, each at least
    ``radius + clearance`` from the walls; within a layer the spheres nearest
    the axis come first. Deterministic. Raises ValueError when the spheres
    would rise above ``max_fill`` of the cavity height.

    Spawn the spheres as dynamic actors (density ``WATER_DENSITY``, colour
    ``LIQUID_COLOR``, low friction) after placing the container; they settle
    in a few hundred steps.
    """
    if count <= 0:
        raise ValueError(f"count: must be > 0, got {count}")
    if radius <= 0:
        raise ValueError(f"radius: must be > 0, got {radius}")
    pitch = 2 * radius + clearance
    keep = radius + clearance
    z_top = cavity.bottom_z + max_fill * (cavity.rim_z - cavity.bottom_z)
    r_max = float(cavity.profile[:, 0].max())
    n = int(np.ceil(r_max / pitch)) + 1
    ij = np.arange(-n, n + 1) * pitch
    gx, gy = np.meshgrid(ij, ij, indexing="ij")
    grid = np.c_[gx.ravel(), gy.ravel()]
    # Layers alternate a half-pitch offset so spheres nest a little.
    out = []
    z = cavity.bottom_z + keep
    layer = 0
    while len(out) < count:
        if z + radius > z_top:
            raise ValueError(f"fill_particles: {count} spheres of radius {radius} do not fit in "
                             f"{cavity.name!r} (only {len(out)} below {max_fill:.0%} of its height)")
        r_allowed = min(float(cavity.radius_at(zz)) for zz in (z - radius, z, z + radius)) - keep
        if r_allowed > 0:
            off = (pitch / 2) * (layer % 2)
            pts = grid + off
            d = np.linalg.norm(pts, axis=1)
            order = np.lexsort((pts[:, 1], pts[:, 0], np.round(d, 9)))
            for k in order:
                if d[k] <= r_allowed:
                    out.append([pts[k, 0] + cavity.axis_xy[0], pts[k, 1] + cavity.axis_xy[1], z])
                    if len(out) == count:
                        break
        z += pitch
        layer += 1
    return np.array(out)


def particle_mass(radius: float, density: float = WATER_DENSITY) -> float:
    """Mass of one liquid sphere (kg)."""
    return float(4.0 / 3.0 * np.pi * radius**3 * density)
