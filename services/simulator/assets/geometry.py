"""Analytic mesh builders: watertight visuals and exact convex collision pieces.

Everything here is deterministic (no random sampling) and fast: collision
pieces are convex hulls of a handful of analytically placed points, so a hollow
container is a ring of thin convex wall segments plus a bottom piece, and its
cavity stays empty.
"""

from __future__ import annotations

import numpy as np
import trimesh


def hull(points) -> trimesh.Trimesh:
    """Convex hull of points as a mesh (outward normals, positive volume)."""
    m = trimesh.convex.convex_hull(np.asarray(points, float))
    if m.volume < 0:
        m.invert()
    return m


def box(half_size, center=(0, 0, 0)) -> trimesh.Trimesh:
    """Axis-aligned box tagged as a primitive (see Part.collision)."""
    T = np.eye(4)
    T[:3, 3] = center
    m = trimesh.creation.box(extents=2 * np.asarray(half_size, float), transform=T)
    m.metadata["primitive"] = {"type": "box", "half_size": [float(h) for h in half_size],
                               "transform": T.tolist()}
    return m


def box_between(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return box((hi - lo) / 2, (hi + lo) / 2)


def prism(poly_xy, z0: float, z1: float) -> trimesh.Trimesh:
    """Convex prism of a convex 2-D polygon between heights z0 < z1."""
    p = np.asarray(poly_xy, float)
    pts = np.vstack([np.c_[p, np.full(len(p), z0)], np.c_[p, np.full(len(p), z1)]])
    return hull(pts)


def ngon(radius: float, n: int, phase: float = 0.0, center=(0.0, 0.0)) -> np.ndarray:
    a = phase + 2 * np.pi * np.arange(n) / n
    return np.c_[center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)]


def cylinder_piece(radius: float, z0: float, z1: float, n: int = 16,
                   center=(0.0, 0.0)) -> trimesh.Trimesh:
    """Convex n-gon prism approximating a vertical cylinder."""
    return prism(ngon(radius, n, center=center), z0, z1)


def revolve_solid(profile_rz, sections: int = 64) -> trimesh.Trimesh:
    """Watertight solid of revolution about z from an (r, z) polyline that
    starts and ends on the axis (r = 0)."""
    p = np.asarray(profile_rz, float)
    if abs(p[0, 0]) > 1e-12 or abs(p[-1, 0]) > 1e-12:
        raise ValueError("revolve_solid: the profile must start and end on the axis")
    m = trimesh.creation.revolve(p, sections=sections)
    m.merge_vertices()
    if m.volume < 0:
        m.invert()
    return m


def revolved_shell(outer, inner, sections: int = 64) -> trimesh.Trimesh:
    """Watertight visual of a container wall: ``outer`` runs from the axis at
    the bottom up to the rim, ``inner`` from the axis at the inner bottom up to
    the rim; the rim closes them."""
    outer = np.asarray(outer, float)
    inner = np.asarray(inner, float)
    return revolve_solid(np.vstack([outer, inner[::-1]]), sections)


def revolved_pieces(outer, inner, segments: int = 24) -> list[trimesh.Trimesh]:
    """Convex pieces of a wall of revolution.

    ``outer`` and ``inner`` are paired (r, z) polylines of the same length:
    the cross-section quad k is (outer[k], outer[k+1], inner[k+1], inner[k]).
    The quad is split into ``segments`` angular sectors, each the convex hull
    of its corner points (so the cavity inside stays empty). A quad that
    touches the axis with a flat or domed top and a flat or convex bottom
    (a cup's bottom) becomes a single convex n-gon solid instead.

    All radii are divided by cos(pi / segments): the polygonal pieces
    circumscribe the true surfaces, so their flat faces touch the true inner
    and outer radii and the wall keeps its thickness at every angle. A
    Cavity made from ``inner`` is thus free of collision, and the collision
    stands out of the visual by at most r * (1 / cos(pi / segments) - 1).
    """
    outer = np.array(outer, float)
    inner = np.array(inner, float)
    if outer.shape != inner.shape:
        raise ValueError("revolved_pieces: outer and inner must be paired (same length)")
    k_circ = 1.0 / np.cos(np.pi / segments)
    outer[:, 0] *= k_circ
    inner[:, 0] *= k_circ
    ang = 2 * np.pi * np.arange(segments + 1) / segments
    pieces = []
    for k in range(len(outer) - 1):
        quad = np.array([outer[k], outer[k + 1], inner[k + 1], inner[k]])
        if np.abs(quad[:, 0]).max() < 1e-12:
            continue
        on_axis = abs(outer[k, 0]) < 1e-12 and abs(inner[k, 0]) < 1e-12
        convex_solid = (on_axis and inner[k, 1] >= inner[k + 1, 1] - 1e-12
                        and outer[k, 1] <= outer[k + 1, 1] + 1e-12)
        if convex_solid:
            pts = []
            for r, z in quad:
                if r < 1e-12:
                    pts.append([0.0, 0.0, z])
                else:
                    pts.extend(np.c_[r * np.cos(ang[:-1]), r * np.sin(ang[:-1]), np.full(segments, z)])
            pieces.append(hull(pts))
            continue
        for s in range(segments):
            a0, a1 = ang[s], ang[s + 1]
            pts = []
            for r, z in quad:
                pts.append([r * np.cos(a0), r * np.sin(a0), z])
                pts.append([r * np.cos(a1), r * np.sin(a1), z])
            pieces.append(hull(np.unique(np.round(pts, 12), axis=0)))
    return pieces


def solid_revolved_pieces(profile_rz, segments: int = 16) -> list[trimesh.Trimesh]:
    """Convex frustum pieces of a solid of revolution (profile from the axis at
    the bottom to the axis at the top): one piece per profile segment."""
    p = np.asarray(profile_rz, float)
    pieces = []
    ang = 2 * np.pi * np.arange(segments) / segments
    for k in range(len(p) - 1):
        pts = []
        for r, z in (p[k], p[k + 1]):
            if r < 1e-12:
                pts.append([[0.0, 0.0, z]])
            else:
                pts.append(np.c_[r * np.cos(ang), r * np.sin(ang), np.full(segments, z)])
        pts = np.vstack(pts)
        if np.ptp(pts[:, 2]) < 1e-9:
            continue
        pieces.append(hull(pts))
    return pieces


def offset_inward(outer, t: float) -> np.ndarray:
    """Offset an (r, z) wall profile (axis -> rim, bottom first) by ``t`` into
    the material's inside (to the left of the walking direction), mitred."""
    p = np.asarray(outer, float)
    d = np.diff(p, axis=0)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    nrm = np.c_[-d[:, 1], d[:, 0]]  # left normals of the segments
    out = np.empty_like(p)
    out[0] = p[0] + t * nrm[0]
    out[-1] = p[-1] + t * nrm[-1]
    for i in range(1, len(p) - 1):
        m = nrm[i - 1] + nrm[i]
        m = m / np.linalg.norm(m)
        out[i] = p[i] + t * m / max(float(m @ nrm[i]), 0.2)
    out[0, 0] = 0.0
    return out


def resample(poly, n: int) -> np.ndarray:
    """n points evenly spaced by arc length along a polyline."""
    p = np.asarray(poly, float)
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    u = np.linspace(0, s[-1], n)
    return np.c_[[np.interp(u, s, p[:, i]) for i in range(p.shape[1])]].T


def smooth_profile(control_rz, n: int) -> np.ndarray:
    """A smooth (r, z) curve through control points (Catmull-Rom), n points."""
    c = np.asarray(control_rz, float)
    P = np.vstack([2 * c[0] - c[1], c, 2 * c[-1] - c[-2]])
    seg = len(c) - 1
    out = []
    for i in range(seg):
        p0, p1, p2, p3 = P[i], P[i + 1], P[i + 2], P[i + 3]
        for t in np.linspace(0, 1, 16, endpoint=False):
            t2, t3 = t * t, t * t * t
            out.append(0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t2
                              + (-p0 + 3 * p1 - 3 * p2 + p3) * t3))
    out.append(c[-1])
    return resample(np.array(out), n)


def sweep(path, half_n: float, half_b: float, sides: int = 12, binormal_hint=(0, 1, 0)):
    """Elliptical tube along a 3-D path (e.g. a mug handle).

    The cross-section has half size ``half_n`` in the path's plane and
    ``half_b`` along the binormal (``binormal_hint``, e.g. +y for a path in
    the xz plane). Returns ``(visual, pieces)``: a watertight capped tube and
    one convex piece per path segment (hull of two consecutive rings).
    """
    path = np.asarray(path, float)
    hint = np.asarray(binormal_hint, float)
    rings = []
    ang = 2 * np.pi * np.arange(sides) / sides
    for i in range(len(path)):
        tan = path[min(i + 1, len(path) - 1)] - path[max(i - 1, 0)]
        t = tan / np.linalg.norm(tan)
        b = hint - (hint @ t) * t
        b = b / np.linalg.norm(b)
        n = np.cross(b, t)
        rings.append(path[i] + np.outer(half_n * np.cos(ang), n) + np.outer(half_b * np.sin(ang), b))
    rings = np.array(rings)
    verts = rings.reshape(-1, 3)
    faces = []
    m = len(path)
    for i in range(m - 1):
        for k in range(sides):
            a = i * sides + k
            b_ = i * sides + (k + 1) % sides
            c = (i + 1) * sides + (k + 1) % sides
            d = (i + 1) * sides + k
            faces += [[a, b_, c], [a, c, d]]
    c0 = len(verts)
    c1 = c0 + 1
    verts = np.vstack([verts, path[0], path[-1]])
    for k in range(sides):
        faces.append([c0, (k + 1) % sides, k])
        faces.append([c1, (m - 1) * sides + k, (m - 1) * sides + (k + 1) % sides])
    vis = trimesh.Trimesh(verts, np.array(faces), process=True)
    if vis.volume < 0:
        vis.invert()
    trimesh.repair.fix_normals(vis)
    pieces = [hull(np.vstack([rings[i], rings[i + 1]])) for i in range(m - 1)]
    return vis, pieces


def _clip(poly, a, b):
    """Clip a convex polygon to the half-plane a . x <= b (Sutherland-Hodgman)."""
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        fp, fq = a @ p - b, a @ q - b
        if fp <= 0:
            out.append(p)
        if fp * fq < 0:
            out.append(p + (q - p) * (fp / (fp - fq)))
    return np.array(out)


def plate_with_hole(x0, x1, y0, y1, z0, z1, hole_center, hole_radius, n: int = 8):
    """Convex prisms tiling a rectangular plate with a polygonal hole.

    The hole is a regular n-gon whose inscribed circle has ``hole_radius``;
    each of the n pieces is the rectangle cut to one angular wedge of the
    polygon and to the outside of that polygon edge (all convex).
    """
    c = np.asarray(hole_center, float)
    rc = hole_radius / np.cos(np.pi / n)
    verts = ngon(rc, n, phase=np.pi / n, center=c)
    rect = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    pieces = []
    for k in range(n):
        v0, v1 = verts[k], verts[(k + 1) % n]
        poly = rect
        # keep the wedge between the rays c->v0 and c->v1 (counter-clockwise)
        d0, d1 = v0 - c, v1 - c
        poly = _clip(poly, np.array([d0[1], -d0[0]]), d0[1] * c[0] - d0[0] * c[1])
        if len(poly) < 3:
            continue
        poly = _clip(poly, np.array([-d1[1], d1[0]]), -d1[1] * c[0] + d1[0] * c[1])
        if len(poly) < 3:
            continue
        # keep the outside of the edge v0-v1
        e = v1 - v0
        nout = np.array([e[1], -e[0]])  # outward (away from c) for CCW polygon
        poly = _clip(poly, -nout, -nout @ v0)
        if len(poly) < 3:
            continue
        pieces.append(prism(poly, z0, z1))
    return pieces


def union(meshes) -> trimesh.Trimesh:
    """Boolean union (manifold3d) of watertight meshes; a single mesh is
    returned as is."""
    meshes = list(meshes)
    if len(meshes) == 1:
        return meshes[0]
    return trimesh.boolean.union(meshes, engine="manifold")


def difference(a, others) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *others], engine="manifold")


def arc(center, radius_x, radius_z, a0, a1, n):
    """Points of an elliptic arc in the xz plane (angles from +x towards +z)."""
    a = np.linspace(a0, a1, n)
    return np.c_[center[0] + radius_x * np.cos(a), np.full(n, center[1]), center[2] + radius_z * np.sin(a)]
