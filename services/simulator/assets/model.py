"""Data model of the procedural assets: parts, joints, regions and cavities.

Conventions (every asset follows them):

- Units are metres, kilograms, radians.
- The asset frame is z-up. An object stands in its natural upright pose with
  its lowest point on z = 0. Elongated objects (pen, glass rod, test tube,
  dropper, pestle) are defined upright too, with their functional lower end
  (pen tip, rod end, tube bottom, dropper tip, pestle head) at z = 0;
  ``Asset.rest_poses["lying"]`` gives the transform that lays them on a table.
- Objects with a front (cabinet, toaster, magnetic stirrer) face +x: the
  drawer opens towards +x, the toaster lever and the stirrer knobs are on the
  +x face.
- Links: the root link is called ``"base"``. All link frames are parallel to
  the asset frame; a link's frame origin sits at the origin of the joint that
  moves it (``Asset.link_origin(link)``, in the asset frame at q = 0). Part
  meshes, regions and cavities are all stored in the asset frame with every
  joint at q = 0; ``resem3d.simulator.assets.export`` converts to link frames.
- Joint coordinates are 0 at rest (drawer closed, lever up) and grow towards
  the task's goal (drawer opening, lever pressed), so "70 % of travel" is
  ``q >= lo + 0.7 * (hi - lo)`` with ``(lo, hi) = joint.limits``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import trimesh

from resem3d.rotations import matrix_to_quat as _quat_from_matrix

RGBA = tuple[float, float, float, float]

_KINDS = ("point", "box", "disc")
_JOINT_TYPES = ("prismatic", "revolute", "fixed")


@dataclass
class Part:
    """One rigid piece of one material.

    Fields:
      name: unique within the asset (e.g. ``"handle"``).
      visual: watertight triangle mesh (asset frame) used for rendering.
      collision: convex pieces (asset frame) that together approximate the
        part; hollow objects are hollow here too. A piece that is an exact
        box carries ``piece.metadata["primitive"] = {"type": "box",
        "half_size": [hx, hy, hz], "transform": 4x4 list}`` so an engine may
        use a native box shape instead of a convex mesh.
      color: RGBA in 0..1 (glass has alpha < 1).
      density: kg/m^3 applied to the collision volume (what a physics engine
        integrates); for hollow housings (toaster, stirrer) it is an effective
        density chosen so that ``mass`` matches the real object.
      link: the articulation link the part belongs to (``"base"`` if rigid).
      material: name of the material (``"ceramic"``, ``"glass"`` ...).
      friction: (static, dynamic) friction coefficient suggestion.
    """

    name: str
    visual: trimesh.Trimesh
    collision: list[trimesh.Trimesh]
    color: RGBA
    density: float
    link: str = "base"
    material: str = ""
    friction: tuple[float, float] = (0.8, 0.6)

    @property
    def volume(self) -> float:
        """Sum of the collision pieces' volumes (m^3)."""
        return float(sum(abs(p.volume) for p in self.collision))

    @property
    def mass(self) -> float:
        """density x collision volume (kg), i.e. what the physics engine gets."""
        return self.density * self.volume

    @property
    def transparent(self) -> bool:
        """Translucent material (glass): depth sensors may miss it."""
        return self.color[3] < 1.0


@dataclass
class JointSpec:
    """A joint of an articulated asset (URDF semantics, translation-only frames).

    Fields:
      name: joint name (e.g. ``"drawer_joint"``).
      type: ``"prismatic"``, ``"revolute"`` or ``"fixed"``.
      parent, child: link names.
      axis: unit vector, in the parent (= asset) frame orientation.
      origin: position of the child link frame in the parent link frame at
        q = 0 (a revolute axis passes through this point).
      limits: (lower, upper), metres or radians; rest is q = lower = 0.
      friction, damping: suggested joint friction / damping for a drive.
    """

    name: str
    type: str
    parent: str
    child: str
    axis: np.ndarray
    origin: np.ndarray
    limits: tuple[float, float]
    friction: float = 0.0
    damping: float = 0.0

    def __post_init__(self):
        if self.type not in _JOINT_TYPES:
            raise ValueError(f"JointSpec.type: {self.type!r} not in {_JOINT_TYPES}")
        self.axis = np.asarray(self.axis, float)
        self.axis = self.axis / np.linalg.norm(self.axis)
        self.origin = np.asarray(self.origin, float)
        self.limits = (float(self.limits[0]), float(self.limits[1]))

    @property
    def travel(self) -> float:
        return self.limits[1] - self.limits[0]

    def frame_quat_wxyz(self) -> np.ndarray:
        """Quaternion (w, x, y, z) of a frame whose x axis is ``axis``.

        SAPIEN/PhysX joints move along/about the x axis of the joint frame:
        use ``sapien.Pose(origin, q)`` as ``pose_in_parent`` and
        ``sapien.Pose([0,0,0], q)`` as ``pose_in_child``.
        """
        return _quat_x_to(self.axis)


@dataclass
class Region:
    """A named 3-D region: the ground truth for grounding and scoring.

    Fields:
      name: e.g. ``"mug_handle"``, ``"flask_opening"``.
      kind: ``"point"`` (a point; use a tolerance), ``"box"`` (oriented box
        with half sizes ``extents`` along the columns of ``axes``) or
        ``"disc"`` (a flat disc of ``radius`` whose normal is ``axes[:, 2]``,
        e.g. an opening; the normal points out of the container).
      center: (3,) in the asset frame at q = 0.
      link: the link the region moves with.
      extents: (3,) half sizes (box only).
      radius: disc radius (disc only).
      axes: 3x3 rotation, columns are the region's local x, y, z.
      part: name of the part the region belongs to (or None).
    """

    name: str
    kind: str
    center: np.ndarray
    link: str = "base"
    extents: np.ndarray | None = None
    radius: float | None = None
    axes: np.ndarray = field(default_factory=lambda: np.eye(3))
    part: str | None = None

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"Region.kind: {self.kind!r} not in {_KINDS}")
        self.center = np.asarray(self.center, float)
        self.axes = np.asarray(self.axes, float)
        if self.kind == "box":
            if self.extents is None:
                raise ValueError("Region.extents: required for a box")
            self.extents = np.asarray(self.extents, float)
        if self.kind == "disc" and (self.radius is None or self.radius <= 0):
            raise ValueError("Region.radius: a disc needs a positive radius")

    @property
    def normal(self) -> np.ndarray:
        return self.axes[:, 2].copy()

    @property
    def half_extents(self) -> np.ndarray:
        """The region as an oriented box (along ``axes``): a box's extents, a
        disc's (radius, radius, 0), a point's zeros."""
        if self.kind == "box":
            return self.extents.copy()
        if self.kind == "disc":
            return np.array([self.radius, self.radius, 0.0])
        return np.zeros(3)

    @property
    def quat_wxyz(self) -> np.ndarray:
        """Orientation of ``axes`` as a quaternion (w, x, y, z)."""
        return _quat_from_matrix(self.axes)

    def distance(self, points) -> np.ndarray | float:
        """Euclidean distance from point(s) (..., 3) to the region (0 inside)."""
        p = np.asarray(points, float)
        local = (p - self.center) @ self.axes  # coordinates along the axes
        if self.kind == "point":
            d = np.linalg.norm(local, axis=-1)
        elif self.kind == "box":
            out = np.maximum(np.abs(local) - self.extents, 0.0)
            d = np.linalg.norm(out, axis=-1)
        else:  # disc
            radial = np.linalg.norm(local[..., :2], axis=-1)
            d = np.hypot(np.maximum(radial - self.radius, 0.0), local[..., 2])
        return d if d.ndim else float(d)

    def contains(self, points, tol: float = 0.0):
        """True where the point(s) lie within ``tol`` metres of the region."""
        return self.distance(points) <= tol

    def transformed(self, T: np.ndarray) -> "Region":
        """The region moved by a 4x4 rigid transform (e.g. a link's world pose
        applied to ``Asset.region_in_link``)."""
        T = np.asarray(T, float)
        r = copy.deepcopy(self)
        r.center = T[:3, :3] @ self.center + T[:3, 3]
        r.axes = T[:3, :3] @ self.axes
        return r


@dataclass
class Cavity:
    """The inside of a container, as a solid of revolution about a vertical axis.

    Fields:
      name: e.g. ``"beaker"``.
      profile: (K, 2) array of (r, z) points of the inner surface, from the
        inner bottom on the axis (r = 0) up to the rim; z never decreases.
      axis_xy: (2,) position of the axis in the asset frame.
      link: the link the cavity moves with.

    ``contains(points)`` answers "is this point inside the liquid volume"
    (e.g. for the pouring success check), ``volume`` is in m^3.

    The profile is the inner surface of the *collision* pieces (what the
    physics engine sees; polygon faces touch it, see
    ``geometry.revolved_pieces``), so no collision piece enters the cavity;
    the visual's inner surface lies within about a millimetre of it.
    """

    name: str
    profile: np.ndarray
    axis_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    link: str = "base"

    def __post_init__(self):
        self.profile = np.asarray(self.profile, float)
        self.axis_xy = np.asarray(self.axis_xy, float)
        if np.any(np.diff(self.profile[:, 1]) < -1e-12):
            raise ValueError("Cavity.profile: z must not decrease")

    @property
    def bottom_z(self) -> float:
        return float(self.profile[0, 1])

    @property
    def rim_z(self) -> float:
        return float(self.profile[-1, 1])

    @property
    def opening_radius(self) -> float:
        return float(self.profile[-1, 0])

    def radius_at(self, z) -> np.ndarray:
        """Inner radius at height(s) z (0 outside [bottom_z, rim_z])."""
        z = np.asarray(z, float)
        prof = self.profile
        # Where several points share a z (the flat bottom), the widest wins.
        zs, rs = [], []
        for r, zz in prof:
            if zs and abs(zz - zs[-1]) < 1e-12:
                rs[-1] = max(rs[-1], r)
            else:
                zs.append(zz)
                rs.append(r)
        zs, rs = np.array(zs), np.array(rs)
        if len(zs) == 1:
            out = np.where(np.isclose(z, zs[0]), rs[0], 0.0)
        else:
            out = np.interp(z, zs, rs)
        return np.where((z >= zs[0]) & (z <= zs[-1]), out, 0.0)

    def contains(self, points, margin: float = 0.0):
        """True for point(s) (..., 3) inside the cavity, at least ``margin``
        from its walls and bottom (a negative margin is a tolerance)."""
        p = np.asarray(points, float)
        r = np.linalg.norm(p[..., :2] - self.axis_xy, axis=-1)
        z = p[..., 2]
        inside_z = (z >= self.bottom_z + margin) & (z <= self.rim_z)
        return inside_z & (r <= self.radius_at(z) - margin)

    @property
    def volume(self) -> float:
        zs = np.linspace(self.bottom_z, self.rim_z, 400)
        r = self.radius_at(zs)
        return float(np.trapezoid(np.pi * r**2, zs))

    def mesh(self, sections: int = 48) -> trimesh.Trimesh:
        """A closed mesh of the cavity volume (for visualisation / checks)."""
        prof = self.profile
        line = np.vstack([prof, [[0.0, prof[-1, 1]]]])
        m = trimesh.creation.revolve(line, sections=sections)
        if m.volume < 0:
            m.invert()
        m.apply_translation([*self.axis_xy, 0.0])
        return m


@dataclass
class Asset:
    """A procedurally generated object.

    Fields:
      name: registry name (``"mug"``).
      parts: the rigid pieces (see Part).
      joints: JointSpec list (empty for rigid objects).
      regions: named Region list (ground truth for grounding / scoring).
      cavities: Cavity list for containers.
      scale: the uniform scale the asset was generated at (1.0 = real size).
      category: ``"household"`` or ``"lab"``.
      fixed_base: suggestion: fix the root link to the world (cabinet).
      rest_poses: name -> 4x4 transform (asset frame -> table frame) of a
        resting pose: ``"upright"`` (identity) always, ``"lying"`` for
        elongated objects (stable pose lying on the table, lowest point z=0).
      description: one line, what the object is and its real size.
    """

    name: str
    parts: list[Part]
    joints: list[JointSpec] = field(default_factory=list)
    regions: list[Region] = field(default_factory=list)
    cavities: list[Cavity] = field(default_factory=list)
    scale: float = 1.0
    category: str = "household"
    fixed_base: bool = False
    rest_poses: dict[str, np.ndarray] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self):
        self.rest_poses.setdefault("upright", np.eye(4))
        names = [p.name for p in self.parts]
        if len(set(names)) != len(names):
            raise ValueError(f"Asset.parts: duplicate part names in {names}")
        rnames = [r.name for r in self.regions]
        if len(set(rnames)) != len(rnames):
            raise ValueError(f"Asset.regions: duplicate region names in {rnames}")
        links = set(self.links)
        for p in self.parts:
            if p.link not in links:
                raise ValueError(f"Part {p.name!r}: unknown link {p.link!r}")
        for r in self.regions:
            if r.link not in links:
                raise ValueError(f"Region {r.name!r}: unknown link {r.link!r}")

    # --- look-ups -----------------------------------------------------------
    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(f"{self.name}: no part {name!r}; parts: {[p.name for p in self.parts]}")

    def region(self, name: str) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(f"{self.name}: no region {name!r}; regions: {[r.name for r in self.regions]}")

    def cavity(self, name: str | None = None) -> Cavity:
        """The named cavity, or the only one if ``name`` is None."""
        if name is None:
            if len(self.cavities) != 1:
                raise KeyError(f"{self.name}: {len(self.cavities)} cavities, name one")
            return self.cavities[0]
        for c in self.cavities:
            if c.name == name:
                return c
        raise KeyError(f"{self.name}: no cavity {name!r}")

    def joint(self, name: str) -> JointSpec:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"{self.name}: no joint {name!r}")

    # --- links --------------------------------------------------------------
    @property
    def articulated(self) -> bool:
        return bool(self.joints)

    @property
    def links(self) -> list[str]:
        """Link names, root first, each after its parent."""
        out = ["base"]
        pending = list(self.joints)
        while pending:
            progressed = False
            for j in list(pending):
                if j.parent in out:
                    out.append(j.child)
                    pending.remove(j)
                    progressed = True
            if not progressed:
                raise ValueError(f"{self.name}: joints do not form a tree from 'base'")
        return out

    def parent_joint(self, link: str) -> JointSpec | None:
        for j in self.joints:
            if j.child == link:
                return j
        return None

    def link_origin(self, link: str) -> np.ndarray:
        """Origin of the link frame in the asset frame at q = 0."""
        o = np.zeros(3)
        j = self.parent_joint(link)
        while j is not None:
            o = o + j.origin
            j = self.parent_joint(j.parent)
        return o

    def region_in_link(self, name: str) -> Region:
        """The region expressed in its link's frame (compose with the link's
        world pose via ``Region.transformed``)."""
        r = self.region(name)
        T = np.eye(4)
        T[:3, 3] = -self.link_origin(r.link)
        return r.transformed(T)

    # --- geometry -----------------------------------------------------------
    @property
    def mass(self) -> float:
        return float(sum(p.mass for p in self.parts))

    def link_mass(self, link: str) -> float:
        return float(sum(p.mass for p in self.parts if p.link == link))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds of all visual meshes at q = 0."""
        b = np.array([p.visual.bounds for p in self.parts])
        return np.array([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    def visual_scene(self) -> trimesh.Scene:
        """A coloured trimesh scene (for quick looks / image export)."""
        scene = trimesh.Scene()
        for p in self.parts:
            m = p.visual.copy()
            m.visual.face_colors = (np.array(p.color) * 255).astype(np.uint8)
            scene.add_geometry(m, node_name=p.name)
        return scene

    def copy(self) -> "Asset":
        return copy.deepcopy(self)

    def scaled(self, s: float) -> "Asset":
        """A uniformly scaled copy (mass grows with s^3 at fixed density)."""
        if not s > 0:
            raise ValueError(f"scale: must be > 0, got {s}")
        a = self.copy()
        S = np.diag([s, s, s, 1.0])
        for p in a.parts:
            p.visual.apply_transform(S)
            for c in p.collision:
                c.apply_transform(S)
                prim = c.metadata.get("primitive")
                if prim:
                    prim["half_size"] = [h * s for h in prim["half_size"]]
                    T = np.array(prim["transform"], float)
                    T[:3, 3] *= s
                    prim["transform"] = T.tolist()
        for j in a.joints:
            j.origin = j.origin * s
            if j.type == "prismatic":
                j.limits = (j.limits[0] * s, j.limits[1] * s)
        for r in a.regions:
            r.center = r.center * s
            if r.extents is not None:
                r.extents = r.extents * s
            if r.radius is not None:
                r.radius = r.radius * s
        for c in a.cavities:
            c.profile = c.profile * s
            c.axis_xy = c.axis_xy * s
        for k, T in a.rest_poses.items():
            T = np.array(T, float)
            T[:3, 3] *= s
            a.rest_poses[k] = T
        a.scale = self.scale * s
        return a


def _quat_x_to(axis: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) rotating the unit x axis onto ``axis``."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0])
    c = float(x @ a)
    if c < -1 + 1e-9:  # opposite: 180 deg about z
        return np.array([0.0, 0.0, 0.0, 1.0])
    v = np.cross(x, a)
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


