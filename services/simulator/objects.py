"""Simulator-side object descriptions and their construction in a SAPIEN scene.

An object is a tree of links (one link: a rigid body; more: an articulation),
each link a list of primitive geoms tagged with the *part* they belong to, plus
named 3-D regions (oriented boxes in a link's frame) that give the ground truth
for grounding (``mug/handle``, ``flask/opening``...). Colours are per part but,
following the realism rules of benchmarks.md, a task gives all parts of one
material the same colour.

Collision and visual geometry are the same primitives. Visuals are built as
separate render-only entities, one per (link, part), whose poses follow their
link before every render: with shader ``minimal`` the segmentation channel
carries the *entity* id, so this is what gives part-level ground-truth
segmentation at no rendering cost.

Primitives: ``box`` (half extents), ``cylinder`` (radius, half length, along the
geom's local z), ``sphere`` (radius), ``capsule`` (radius, half length, along
local z). Helpers build hollow shapes (rings of boxes, cone shells) from them.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # w, x, y, z

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def quat_about(axis: Vec, angle: float) -> Quat:
    ax = np.asarray(axis, float)
    ax = ax / np.linalg.norm(ax)
    s = math.sin(angle / 2)
    return (math.cos(angle / 2), *(ax * s))


def quat_mul(a: Quat, b: Quat) -> Quat:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclass
class Geom:
    kind: str                      # box | cylinder | sphere | capsule | mesh (visual) | convex (collision)
    size: tuple[float, ...]        # mesh/convex: the scale (sx, sy, sz) of `file`
    part: str
    pos: Vec = (0.0, 0.0, 0.0)
    quat: Quat = IDENTITY
    collide: bool = True
    visual: bool = True
    file: str = ""                 # mesh/convex: an OBJ file in the link frame
    bounds: tuple = ()             # mesh/convex: (centre, half extents) of the file's vertices

    def scaled(self, s: float) -> "Geom":
        bounds = (tuple(v * s for v in self.bounds[0]), tuple(v * s for v in self.bounds[1])) if self.bounds else ()
        return Geom(self.kind, tuple(v * s for v in self.size), self.part,
                    tuple(v * s for v in self.pos), self.quat, self.collide, self.visual, self.file, bounds)


@dataclass
class Region:
    """An oriented box in the frame of `link` (centre, half extents, orientation)."""

    name: str
    link: str
    center: Vec
    half_extents: Vec
    part: str = ""
    quat: Quat = IDENTITY

    def scaled(self, s: float) -> "Region":
        return Region(self.name, self.link, tuple(v * s for v in self.center),
                      tuple(v * s for v in self.half_extents), self.part, self.quat)


@dataclass
class Link:
    name: str
    geoms: list[Geom]
    parent: str | None = None
    joint: str = "fixed"            # fixed | prismatic | revolute
    joint_pos: Vec = (0.0, 0.0, 0.0)  # joint frame in the parent link's frame
    joint_axis: Vec = (1.0, 0.0, 0.0)
    limits: tuple[float, float] = (0.0, 0.0)
    damping: float = 5.0
    friction: float = 0.0
    density: float = 800.0


@dataclass
class ObjectSpec:
    name: str
    links: list[Link]
    colors: dict[str, tuple[float, float, float, float]]
    regions: list[Region] = field(default_factory=list)
    kind: str = "dynamic"           # dynamic | static | kinematic (root link)
    material: str = "plastic"       # glass objects may lose depth (noise option)
    friction: float = 1.0
    scale: float = 1.0
    angular_damping: float = 1.0    # rolling resistance (PhysX has no rolling friction)

    def scaled(self, s: float) -> "ObjectSpec":
        """Uniform scale of geometry, joint placements, limits of prismatic joints."""
        if s == 1.0:
            return self
        links = []
        for link in self.links:
            limits = link.limits if link.joint != "prismatic" else (link.limits[0] * s, link.limits[1] * s)
            links.append(Link(link.name, [g.scaled(s) for g in link.geoms], link.parent, link.joint,
                              tuple(v * s for v in link.joint_pos), link.joint_axis, limits,
                              link.damping, link.friction, link.density))
        return ObjectSpec(self.name, links, dict(self.colors), [r.scaled(s) for r in self.regions],
                          self.kind, self.material, self.friction, self.scale * s, self.angular_damping)

    @property
    def parts(self) -> list[str]:
        seen: list[str] = []
        for link in self.links:
            for g in link.geoms:
                if g.part not in seen:
                    seen.append(g.part)
        return seen

    def part_aabb(self, part: str) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of a part in the root frame (fixed joints at zero)."""
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for link in self.links:
            for g in link.geoms:
                if g.part != part:
                    continue
                c, e = geom_bounds(g)
                off = np.asarray(link.joint_pos) if link.parent else 0.0
                lo = np.minimum(lo, c - e + off)
                hi = np.maximum(hi, c + e + off)
        return lo, hi


def geom_bounds(g: Geom) -> tuple[np.ndarray, np.ndarray]:
    """Centre and conservative half extents of a geom in its link frame."""
    if g.kind in ("mesh", "convex"):
        c, e = g.bounds
        return np.asarray(g.pos, float) + quat_to_matrix(g.quat) @ np.asarray(c), \
            np.abs(quat_to_matrix(g.quat)) @ np.asarray(e)
    if g.kind == "box":
        local = np.asarray(g.size)
    elif g.kind in ("cylinder", "capsule"):
        r, h = g.size
        local = np.array([r, r, h + (r if g.kind == "capsule" else 0.0)])
    else:
        local = np.full(3, g.size[0])
    rot = np.abs(quat_to_matrix(g.quat))
    return np.asarray(g.pos, float), rot @ local


# -- helpers for hollow shapes ---------------------------------------------

def ring(part: str, radius: float, z0: float, z1: float, thickness: float, n: int = 12,
         center: tuple[float, float] = (0.0, 0.0)) -> list[Geom]:
    """A cylindrical wall from z0 to z1 made of `n` boxes (outer radius `radius`)."""
    out = []
    r_mid = radius - thickness / 2
    half_w = r_mid * math.tan(math.pi / n) + thickness / 2
    for i in range(n):
        a = 2 * math.pi * i / n
        out.append(Geom("box", (thickness / 2, half_w, (z1 - z0) / 2), part,
                        (center[0] + r_mid * math.cos(a), center[1] + r_mid * math.sin(a), (z0 + z1) / 2),
                        quat_about((0, 0, 1), a)))
    return out


def cone_shell(part: str, r0: float, r1: float, z0: float, z1: float, thickness: float,
               n: int = 12) -> list[Geom]:
    """A truncated-cone wall (radius r0 at z0 to r1 at z1) of `n` tilted boxes."""
    out = []
    height = z1 - z0
    slant = math.hypot(r0 - r1, height)
    tilt = math.atan2(r0 - r1, height)   # inward lean
    r_mid = (r0 + r1) / 2 - thickness / 2
    half_w = max(r0, r1) * math.tan(math.pi / n) + thickness / 2
    for i in range(n):
        a = 2 * math.pi * i / n
        q = quat_mul(quat_about((0, 0, 1), a), quat_about((0, 1, 0), -tilt))
        out.append(Geom("box", (thickness / 2, half_w, slant / 2), part,
                        (r_mid * math.cos(a), r_mid * math.sin(a), (z0 + z1) / 2), q))
    return out


def disc(part: str, radius: float, z0: float, z1: float) -> Geom:
    return Geom("cylinder", (radius, (z1 - z0) / 2), part, (0.0, 0.0, (z0 + z1) / 2))


# -- construction in SAPIEN -------------------------------------------------

_Y_TO_Z = None


def _axis_fix():
    """SAPIEN's cylinders and capsules lie along x; ours along z."""
    import sapien

    global _Y_TO_Z
    if _Y_TO_Z is None:
        _Y_TO_Z = sapien.Pose(q=quat_about((0, 1, 0), -math.pi / 2))
    return _Y_TO_Z


def _geom_pose(g: Geom):
    import sapien

    pose = sapien.Pose(list(g.pos), list(g.quat))
    if g.kind in ("cylinder", "capsule"):
        pose = pose * _axis_fix()
    return pose


def add_collision(builder, g: Geom, material, density: float = 1000.0) -> None:
    pose = _geom_pose(g)
    if g.kind == "box":
        builder.add_box_collision(pose, half_size=list(g.size), material=material, density=density)
    elif g.kind == "cylinder":
        # a 16-sided convex prism: PhysX's exact cylinders roll without end on a table
        import sapien

        builder.add_convex_collision_from_file(str(_prism_file()), sapien.Pose(list(g.pos), list(g.quat)),
                                               scale=[g.size[0], g.size[0], g.size[1]], material=material,
                                               density=density)
    elif g.kind == "capsule":
        builder.add_capsule_collision(pose, radius=g.size[0], half_length=g.size[1], material=material, density=density)
    elif g.kind == "sphere":
        builder.add_sphere_collision(pose, radius=g.size[0], material=material, density=density)
    elif g.kind == "convex":
        builder.add_convex_collision_from_file(g.file, pose, scale=list(g.size), material=material, density=density)
    elif g.kind == "mesh":
        return
    else:
        raise ValueError(f"unknown geom kind {g.kind!r}")


PRISM_SIDES = 16


def _prism_file():
    """A unit prism (radius 1, z from -1 to 1) as an OBJ file in the project's cache."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / ".cache" / "simulator" / f"prism{PRISM_SIDES}.obj"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        lines = []
        for z in (-1.0, 1.0):
            for i in range(PRISM_SIDES):
                a = 2 * math.pi * (i + 0.5) / PRISM_SIDES
                lines.append(f"v {math.cos(a):.6f} {math.sin(a):.6f} {z}")
        n = PRISM_SIDES
        lines.append("f " + " ".join(str(i + 1) for i in reversed(range(n))))
        lines.append("f " + " ".join(str(n + i + 1) for i in range(n)))
        for i in range(n):
            j = (i + 1) % n
            lines.append(f"f {i + 1} {j + 1} {n + j + 1} {n + i + 1}")
        tmp = path.with_suffix(f".{id(path)}.tmp")
        tmp.write_text("\n".join(lines) + "\n")
        tmp.replace(path)
    return path


def render_shape(g: Geom, color):
    import sapien

    mat = sapien.render.RenderMaterial(base_color=list(color))
    if g.kind == "box":
        shape = sapien.render.RenderShapeBox(list(g.size), mat)
    elif g.kind == "cylinder":
        shape = sapien.render.RenderShapeCylinder(g.size[0], g.size[1], mat)
    elif g.kind == "capsule":
        shape = sapien.render.RenderShapeCapsule(g.size[0], g.size[1], mat)
    elif g.kind == "sphere":
        shape = sapien.render.RenderShapeSphere(g.size[0], mat)
    elif g.kind == "mesh":
        shape = sapien.render.RenderShapeTriangleMesh(g.file, list(g.size), mat)
    else:
        raise ValueError(f"unknown geom kind {g.kind!r}")
    shape.local_pose = _geom_pose(g)
    return shape


@dataclass
class BuiltObject:
    """An object in a scene: its physical bodies and its per-part visual entities."""

    spec: ObjectSpec
    root: object                               # sapien.Entity (actor) or PhysxArticulation
    links: dict[str, object]                   # link name -> physx component (rigid or link)
    visuals: list[tuple[object, str, str]]     # (render entity, link name, part)
    articulation: object | None = None

    @property
    def name(self) -> str:
        return self.spec.name

    def link_pose(self, link: str | None = None):
        comp = self.links[link or self.spec.links[0].name]
        return comp.entity.pose

    @property
    def pose(self):
        return self.link_pose()

    def set_pose(self, pose) -> None:
        if self.articulation is not None:
            self.articulation.set_root_pose(pose)
        else:
            self.root.set_pose(pose)
            comp = self.links[self.spec.links[0].name]
            if hasattr(comp, "set_linear_velocity") and not getattr(comp, "kinematic", False):
                comp.set_linear_velocity([0, 0, 0])
                comp.set_angular_velocity([0, 0, 0])

    def joint_positions(self) -> dict[str, float]:
        if self.articulation is None:
            return {}
        return {j.name: float(q) for j, q in zip(self.articulation.active_joints, self.articulation.qpos)}

    def sync_visuals(self) -> None:
        for ent, link, _part in self.visuals:
            ent.set_pose(self.links[link].entity.pose)

    def region_world(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centre, rotation 3x3, half extents) of a named region in the world."""
        for r in self.spec.regions:
            if r.name == name:
                pose = self.links[r.link].entity.pose
                rot = quat_to_matrix(pose.q)
                return pose.p + rot @ np.asarray(r.center), rot @ quat_to_matrix(r.quat), np.asarray(r.half_extents)
        raise KeyError(f"{self.name} has no region {name!r}; it has {[r.name for r in self.spec.regions]}")


def build_object(scene, spec: ObjectSpec, *, visuals: bool = True) -> BuiltObject:
    import sapien

    material = scene.create_physical_material(spec.friction, spec.friction, 0.05)
    links: dict[str, object] = {}
    articulation = None
    if len(spec.links) == 1:
        link = spec.links[0]
        b = scene.create_actor_builder()
        for g in link.geoms:
            if g.collide:
                add_collision(b, g, material, link.density)
        b.set_physx_body_type(spec.kind)
        root = b.build(name=spec.name)
        comp = root.find_component_by_type(sapien.physx.PhysxRigidBaseComponent)
        if spec.kind == "dynamic":
            comp.set_angular_damping(spec.angular_damping)
            # a thin rod's inertia about its axis is tiny and PhysX's contacts then
            # pump energy into rolling; keep every principal inertia >= 10% of the largest
            inertia = np.asarray(comp.inertia, float)
            comp.set_inertia(np.maximum(inertia, 0.1 * inertia.max()))
        links[link.name] = comp
    else:
        ab = scene.create_articulation_builder()
        builders = {}
        for link in spec.links:
            parent = builders.get(link.parent) if link.parent else None
            lb = ab.create_link_builder(parent)
            lb.set_name(f"{spec.name}/{link.name}")
            for g in link.geoms:
                if g.collide:
                    add_collision(lb, g, material, link.density)
            if parent is not None:
                axis = np.asarray(link.joint_axis, float)
                axis /= np.linalg.norm(axis)
                # SAPIEN joints move along/about the joint frame's x axis
                q = _rotation_x_to(axis)
                jtype = {"fixed": "fixed", "prismatic": "prismatic", "revolute": "revolute"}[link.joint]
                limits = [list(link.limits)] if jtype != "fixed" else []
                lb.set_joint_properties(jtype, limits, sapien.Pose(list(link.joint_pos), q), sapien.Pose([0, 0, 0], q),
                                        link.friction, link.damping)
                lb.set_joint_name(f"{spec.name}/{link.name}_joint")
            builders[link.name] = lb
        articulation = ab.build(fix_root_link=(spec.kind != "dynamic"))
        articulation.set_name(spec.name)
        for link, comp in zip(spec.links, articulation.links):
            links[link.name] = comp
        for j in articulation.active_joints:
            j.set_drive_properties(0.0, 0.0)
        # the links of one object do not collide with each other (a drawer slides in its carcass)
        bit = 1 << (8 + (zlib.crc32(spec.name.encode()) % 16))
        for comp in articulation.links:
            for shape in comp.collision_shapes:
                g = shape.get_collision_groups()
                shape.set_collision_groups([g[0], g[1], g[2] | bit, g[3]])
        root = articulation
    built_visuals = []
    for link in (spec.links if visuals else []):
        by_part: dict[str, list[Geom]] = {}
        for g in link.geoms:
            if g.visual:
                by_part.setdefault(g.part, []).append(g)
        for part, geoms in by_part.items():
            ent = sapien.Entity()
            ent.set_name(f"{spec.name}/{part}")
            body = sapien.render.RenderBodyComponent()
            color = spec.colors.get(part, spec.colors.get("*", (0.7, 0.7, 0.7, 1.0)))
            for g in geoms:
                body.attach(render_shape(g, color))
            ent.add_component(body)
            scene.add_entity(ent)
            built_visuals.append((ent, link.name, part))
    obj = BuiltObject(spec, root, links, built_visuals, articulation)
    obj.sync_visuals()
    return obj


def _rotation_x_to(axis: np.ndarray) -> list[float]:
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, axis))
    if c > 1 - 1e-9:
        return [1.0, 0.0, 0.0, 0.0]
    if c < -1 + 1e-9:
        return [0.0, 0.0, 0.0, 1.0]
    v = np.cross(x, axis)
    q = np.array([1 + c, *v])
    return list(q / np.linalg.norm(q))
