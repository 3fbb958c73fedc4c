"""Objects from the procedural asset library (``resem3d.simulator.assets``) as ObjectSpecs.

``from_asset("mug", scale=1.0)`` exports the asset (one OBJ per visual part and
per convex collision piece, cached by the assets package) and describes it for
``objects.build_object``: visual meshes per part with the asset's colours,
convex collision pieces with the asset's densities, joints, and the asset's
named regions as oriented boxes in their link's frame (a disc region becomes a
thin box of its radius, a point region a 5 mm box). Link frames of the assets
are translation-only, so a region's centre in its link frame is its centre in
the asset frame minus the link's origin.

The ten tasks still use the simulator's own primitive props (``props.py``):
their scripted solutions are tuned to those shapes. This module is the path to
the asset meshes (and to scenes such as the scale study's vase).
"""

from __future__ import annotations

import numpy as np
import trimesh

from .objects import Geom, Link, ObjectSpec, Region

_MATERIAL_KIND = {"glass": "glass", "ceramic": "ceramic", "metal": "metal", "wood": "wood", "stone": "stone"}


def _bounds(path: str) -> tuple:
    mesh = trimesh.load(path, force="mesh", process=False)
    lo, hi = mesh.bounds
    return (tuple((lo + hi) / 2), tuple((hi - lo) / 2))


def _wxyz(axes: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(axes).as_quat()
    return (float(w), float(x), float(y), float(z))


def from_asset(name: str, scale: float = 1.0, *, spec_name: str | None = None,
               kind: str | None = None) -> ObjectSpec:
    from .assets import export_asset, get_asset

    asset = get_asset(name, scale=scale)
    exported = export_asset(asset)
    links: list[Link] = []
    origins = {}
    colors: dict[str, tuple] = {}
    materials = []
    for ls in exported.links:
        origins[ls.name] = np.asarray(ls.origin, float)
        geoms: list[Geom] = []
        for v in ls.visuals:
            geoms.append(Geom("mesh", (1.0, 1.0, 1.0), v.part, collide=False, visual=True, file=v.file,
                              bounds=_bounds(v.file)))
            colors.setdefault(v.part, tuple(v.color))
            materials.append(v.material)
        density = 1000.0
        for c in ls.collisions:
            geoms.append(Geom("convex", (1.0, 1.0, 1.0), c.part, collide=True, visual=False, file=c.file,
                              bounds=_bounds(c.file)))
            density = c.density
        link = Link(ls.name, geoms, density=density)
        if ls.joint is not None:
            j = ls.joint
            link.parent = ls.parent
            link.joint = j.type
            link.joint_pos = tuple(float(v) for v in j.origin)
            link.joint_axis = tuple(float(v) for v in j.axis)
            link.limits = (float(j.limits[0]), float(j.limits[1]))
            link.damping = float(j.damping) or 5.0
            link.friction = float(j.friction)
        links.append(link)
    regions = []
    for r in asset.regions:
        half = r.half_extents
        if r.kind == "disc":
            half = np.array([r.radius, r.radius, 0.003])
        elif r.kind == "point":
            half = np.full(3, 0.005)
        center = np.asarray(r.center, float) - origins.get(r.link, np.zeros(3))
        regions.append(Region(r.name, r.link, tuple(center), tuple(float(v) for v in half), r.part or "",
                              _wxyz(r.axes)))
    material = next((k for m in materials for k in _MATERIAL_KIND if k in (m or "")), "plastic")
    return ObjectSpec(spec_name or name, links, colors, regions,
                      kind=kind or ("static" if asset.fixed_base else "dynamic"), material=material)
