"""Synthetic reconstruction scenes with ground truth, settled and rendered in the simulator.

    from resem3d.reconstruction.synthetic import make_scene, save, load
    scene = make_scene(10, seed=0)                 # table, D435i-like depth noise on
    scene.rgb, scene.depth, scene.labels, scene.intrinsics, scene.camera_pose
    scene.objects[0].mesh, scene.objects[0].pose   # GT mesh (object frame) and 4x4 pose (world)
    scene.tree                                     # GT scene tree (REST3D JSON form)
    save(scene, "out/scene0")                      # rgb.png depth.png labels.png intrinsics.json gt.json meshes/

What a scene is (every choice below is fixed; only the seed varies a scene):

- World frame: z up, metres. The support surface is z = 0: the top of a
  1.3 m x 1.1 m table (``floor=False``; the real floor is then 0.75 m below,
  seen beyond the table's far edge) or the floor itself (``floor=True``; a
  wall stands 0.6 m behind the objects). The support surface is background
  (label 0), not an object: in the GT scene tree it is the root ``"floor"``
  in both settings (what a reconstruction treats as its ground plane).
- Objects (kinds): ``box`` and ``cylinder`` (solid), ``tray`` (a floor and
  four walls) and ``bowl`` (a disc and a flaring cone wall), both primitives,
  and the asset library's ``mug`` (``library.from_asset``). Sizes are drawn
  per object and shrink a little for 10 and 20 objects so that all fit the
  camera's view. Relations: ``on`` (a box or cylinder standing on the flat top
  of a box or cylinder, stacks up to 3 high), ``inside`` (a box or cylinder on
  the floor of a tray, up to 2, or of a bowl, 1) and on the support surface.
  From 3 objects on, every scene has at least one ``on`` and one ``inside``
  edge (object 0 is a container, object 1 lies in it, object 2 stands on
  object 1); the rest are drawn at random.
- Physics: the layout is placed 2 mm apart and settled in SAPIEN (CPU PhysX,
  240 Hz, 1.5 s, SAPIEN 3.0.3's default solver settings pinned: TGS, 10 position / 1
  velocity iterations, contact offset 1 cm, rest offset 0). A layout is kept only if it is then at rest (no object
  moves more than 2 mm or turns more than 1 deg over the last 0.5 s), every
  intended relation still holds at the settled poses (a child's lowest point
  within 1 cm of its parent's top, or, inside, its centre within the
  container's footprint and its bottom inside the container's height), and
  every object is seen by at least ``max(20, 0.0003 * W * H)`` pixels of the
  instance label image; otherwise the layout is redrawn (seeded, up to 40
  times). The GT poses are the settled ones.
- Camera: one fixed pinhole camera, the project's D435i-like intrinsics
  (``simulator.camera``, 42 deg vertical field of view, principal point at
  the centre: cx = (W - 1)/2, cy = (H - 1)/2 in OpenCV's convention, that of
  ``resem3d.vision.geometry.backproject``, where pixel (u, v) is the ray
  through the pixel's centre at index u; the simulator reports it so), eye (-0.62, 0, 0.72) looking at (0.04, 0, 0): 0.98 m from the
  centre of the layout, 47 deg down. Rendering: shader ``minimal`` on the
  software Vulkan; depth noise ``simulator.camera.apply_depth_noise`` with
  its defaults (sigma = 0.01 z^2, 1 mm quantisation, holes at depth edges) is
  on unless ``noise=False`` (the kinder, noiseless setting).
- Ground truth: per object its mesh in its own frame (origin at the bottom
  centre, z up), its convex collision pieces as SAPIEN simulated them
  (``parts``: boxes, 16-sided prisms for cylinders, the mug's convex pieces), its settled 6-DoF pose (4x4, world), its label in
  ``labels`` (object i has label i + 1; 0 = background), its parent and
  relation (the GT scene tree, every edge ``movable``), its visible pixels;
  the camera's intrinsics and pose (T_world_camera, OpenCV axes: x right,
  y down, z forward).

Files (``save``/``load``), the conventions of ``resem3d sim --save``:
``rgb.png`` (8-bit RGB), ``depth.png`` (uint16 millimetres, 0 = no depth),
``labels.png`` (uint16 instance ids), ``intrinsics.json`` (fx, fy, cx, cy,
width, height, camera_pose as a 4x4 list), ``gt.json`` (everything else;
each object's mesh in ``meshes/<name>.obj``, object frame).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

KINDS = ("box", "cylinder", "tray", "bowl", "mug")
CONTAINERS = ("tray", "bowl")
SOLIDS = ("box", "cylinder")
CAMERA_EYE = (-0.62, 0.0, 0.72)
CAMERA_TARGET = (0.04, 0.0, 0.0)
# the part of the support surface where objects stand (inside the camera's view at 640x480)
AREA_X = (-0.20, 0.26)
AREA_Y = (-0.25, 0.25)
TABLE_HALF = (0.65, 0.55)
TABLE_CENTER = (0.05, 0.0)
TABLE_HEIGHT = 0.75
WALL_X = 0.85
SETTLE_S = 1.5
CHECK_S = 0.5
PHYSICS_HZ = 240.0
GAP = 0.002
MAX_ATTEMPTS = 40
MAX_LEVEL = 3


# SAPIEN frees its render pipelines when the last scene goes, and compiling them again costs
# 5-15 s on the software Vulkan: the last rendered scene is kept alive here.
_KEEP_ALIVE: list = []


class SceneError(RuntimeError):
    """No layout satisfying the checks was found."""


@dataclass
class GTObject:
    name: str
    label: int
    kind: str
    mesh: trimesh.Trimesh        # object frame (origin at the bottom centre, z up)
    pose: np.ndarray             # 4x4 world pose
    parent: str                  # an object's name or "floor"
    relation: str                # "on" | "inside"
    visible_pixels: int = 0
    parts: list = field(default_factory=list)   # convex collision pieces (V x 3, object frame) SAPIEN simulated

    def world_mesh(self) -> trimesh.Trimesh:
        m = self.mesh.copy()
        m.apply_transform(self.pose)
        return m


@dataclass
class SyntheticScene:
    n_objects: int
    seed: int
    floor: bool
    noise: bool
    rgb: np.ndarray              # (H, W, 3) uint8
    depth: np.ndarray            # (H, W) float32 metres, 0 = missing
    labels: np.ndarray           # (H, W) int32, object i -> i + 1, 0 = background
    intrinsics: dict             # fx fy cx cy width height
    camera_pose: np.ndarray      # 4x4 T_world_camera (OpenCV axes)
    objects: list[GTObject]
    support_height: float = 0.0
    attempts: int = 1
    extra: dict = field(default_factory=dict)

    @property
    def tree(self) -> dict:
        """The GT scene tree in REST3D's JSON form (roots, nodes, edges)."""
        return {"roots": ["floor"], "nodes": [o.name for o in self.objects],
                "edges": [{"child": o.name, "parent": o.parent, "relation": o.relation, "type": "movable"}
                          for o in self.objects]}

    def world_meshes(self) -> list[trimesh.Trimesh]:
        return [o.world_mesh() for o in self.objects]

    def object(self, name: str) -> GTObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)


# -- object shapes ---------------------------------------------------------------------------------

def _geom_piece(g) -> np.ndarray:
    """Vertices (link frame) of a collision geom's convex piece, as the simulator builds it."""
    from resem3d.simulator.objects import PRISM_SIDES, quat_to_matrix

    if g.kind == "box":
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * np.asarray(g.size)
    elif g.kind == "cylinder":       # the simulator collides cylinders as a 16-sided prism
        a = 2 * np.pi * (np.arange(PRISM_SIDES) + 0.5) / PRISM_SIDES
        ring = np.stack([np.cos(a), np.sin(a)], 1) * g.size[0]
        local = np.concatenate([np.c_[ring, np.full(PRISM_SIDES, z)] for z in (-g.size[1], g.size[1])])
    elif g.kind == "convex":
        local = np.asarray(trimesh.load(g.file, force="mesh", process=False).vertices, float) * np.asarray(g.size)
    else:
        raise ValueError(f"no collision piece for geom kind {g.kind!r}")
    return local @ quat_to_matrix(g.quat).T + np.asarray(g.pos, float)


def _spec_parts(spec) -> list[np.ndarray]:
    return [_geom_piece(g) for link in spec.links for g in link.geoms if g.collide]


@dataclass
class _Shape:
    kind: str
    spec: object                 # simulator ObjectSpec (object frame: bottom centre at the origin)
    mesh: trimesh.Trimesh
    radius: float                # footprint circumradius (xy)
    height: float
    top_radius: float = 0.0      # inscribed radius of a flat top (0: nothing stands on it)
    floor_z: float = 0.0         # containers: height of the inside floor
    slots: list = field(default_factory=list)   # containers: (x, y, max child radius) in the object frame


def _geom_mesh(g) -> trimesh.Trimesh:
    from resem3d.simulator.objects import quat_to_matrix

    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(g.quat)
    T[:3, 3] = g.pos
    if g.kind == "box":
        m = trimesh.creation.box(extents=2 * np.asarray(g.size))
    elif g.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=g.size[0], height=2 * g.size[1], sections=32)
    elif g.kind == "mesh":
        m = trimesh.load(g.file, force="mesh", process=False)
        m.apply_scale(np.asarray(g.size, float))
    else:
        raise ValueError(f"no mesh for geom kind {g.kind!r}")
    m.apply_transform(T)
    return m


def _spec_mesh(spec) -> trimesh.Trimesh:
    meshes = [_geom_mesh(g) for link in spec.links for g in link.geoms if g.visual]
    return trimesh.util.concatenate(meshes)


def _color(rng) -> tuple:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(float(rng.uniform(0, 1)), float(rng.uniform(0.45, 0.9)),
                                  float(rng.uniform(0.55, 0.95)))
    return (r, g, b, 1.0)


def _make_shape(kind: str, name: str, rng, scale: float, max_radius: float | None = None) -> _Shape:
    """A shape of `kind`; solids fit a footprint circle of `max_radius` when given."""
    from resem3d.simulator.objects import Geom, Link, ObjectSpec, cone_shell, disc

    color = _color(rng)
    if kind == "box":
        hx, hy = rng.uniform(0.022, 0.055, 2) * scale
        if max_radius is not None:
            f = min(1.0, max_radius / math.hypot(hx, hy))
            hx, hy = hx * f, hy * f
        hz = float(rng.uniform(0.018, 0.045) * scale)
        spec = ObjectSpec(name, [Link("body", [Geom("box", (hx, hy, hz), "body", (0, 0, hz))], density=500.0)],
                          {"body": color})
        return _Shape(kind, spec, _spec_mesh(spec), math.hypot(hx, hy), 2 * hz, top_radius=min(hx, hy))
    if kind == "cylinder":
        r = float(rng.uniform(0.022, 0.045) * scale)
        if max_radius is not None:
            r = min(r, max_radius)
        h = float(rng.uniform(0.02, 0.05) * scale)
        spec = ObjectSpec(name, [Link("body", [Geom("cylinder", (r, h), "body", (0, 0, h))], density=500.0)],
                          {"body": color})
        return _Shape(kind, spec, _spec_mesh(spec), r, 2 * h, top_radius=r * math.cos(math.pi / 16))
    if kind == "tray":
        hx, hy = float(rng.uniform(0.085, 0.11) * scale), float(rng.uniform(0.06, 0.08) * scale)
        t, hb, hw = 0.006, 0.004, float(rng.uniform(0.022, 0.032))
        geoms = [Geom("box", (hx, hy, hb), "body", (0, 0, hb)),
                 Geom("box", (t / 2, hy, hw / 2), "body", (hx - t / 2, 0, 2 * hb + hw / 2)),
                 Geom("box", (t / 2, hy, hw / 2), "body", (-hx + t / 2, 0, 2 * hb + hw / 2)),
                 Geom("box", (hx - t, t / 2, hw / 2), "body", (0, hy - t / 2, 2 * hb + hw / 2)),
                 Geom("box", (hx - t, t / 2, hw / 2), "body", (0, -hy + t / 2, 2 * hb + hw / 2))]
        spec = ObjectSpec(name, [Link("body", geoms, density=600.0)], {"body": color})
        ix, iy = hx - t - 0.004, hy - t - 0.004
        half = ix / 2
        slots = [(-half, 0.0, min(half, iy) * 0.9), (half, 0.0, min(half, iy) * 0.9)]
        return _Shape(kind, spec, _spec_mesh(spec), math.hypot(hx, hy), 2 * hb + hw, floor_z=2 * hb, slots=slots)
    if kind == "bowl":
        r0 = float(rng.uniform(0.045, 0.06) * scale)
        r1 = r0 + float(rng.uniform(0.02, 0.03))
        h, t, hb = float(rng.uniform(0.035, 0.05)), 0.005, 0.005
        geoms = [disc("body", r0, 0.0, hb), *cone_shell("body", r0, r1, hb, hb + h, t, n=14)]
        spec = ObjectSpec(name, [Link("body", geoms, density=600.0)], {"body": color})
        return _Shape(kind, spec, _spec_mesh(spec), r1, hb + h, floor_z=hb,
                      slots=[(0.0, 0.0, (r0 - t) * 0.85)])
    if kind == "mug":
        from resem3d.simulator.library import from_asset

        spec = from_asset("mug", spec_name=name)
        for part in spec.colors:
            spec.colors[part] = color
        mesh = _spec_mesh(spec)
        lo, hi = mesh.bounds
        return _Shape(kind, spec, mesh, float(np.max(np.linalg.norm(mesh.vertices[:, :2], axis=1))), float(hi[2]))
    raise ValueError(f"unknown kind {kind!r}; expected one of {KINDS}")


# -- layout ----------------------------------------------------------------------------------------

@dataclass
class _Placed:
    name: str
    shape: _Shape
    xy: np.ndarray
    yaw: float
    z: float                     # bottom height (world) at placement
    parent: int                  # -1 = support surface
    relation: str
    level: int
    used_slots: list = field(default_factory=list)
    has_child: bool = False

    def pose(self) -> np.ndarray:
        T = np.eye(4)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = [self.xy[0], self.xy[1], self.z]
        return T


def _ground_xy(rng, radius: float, placed: list[_Placed]) -> np.ndarray | None:
    ground = [p for p in placed if p.parent < 0]
    for _ in range(300):
        xy = np.array([rng.uniform(AREA_X[0] + radius, AREA_X[1] - radius),
                       rng.uniform(AREA_Y[0] + radius, AREA_Y[1] - radius)])
        if all(np.linalg.norm(xy - p.xy) > radius + p.shape.radius + 0.015 for p in ground):
            return xy
    return None


def _local_to_world(parent: _Placed, local_xy) -> np.ndarray:
    c, s = math.cos(parent.yaw), math.sin(parent.yaw)
    return parent.xy + np.array([c * local_xy[0] - s * local_xy[1], s * local_xy[0] + c * local_xy[1]])


def _layout(n: int, rng, scale: float) -> list[_Placed]:
    placed: list[_Placed] = []
    for i in range(n):
        if n >= 3 and i < 3:
            forced = ("ground", "inside", "on")[i]
        else:
            forced = None
        options: list[tuple[str, int, float]] = [("ground", -1, 1.0)]
        for j, p in enumerate(placed):
            if p.shape.top_radius > 0.018 and not p.has_child and p.level < MAX_LEVEL - 1:
                options.append(("on", j, 0.8))
            free = [k for k in range(len(p.shape.slots)) if k not in p.used_slots]
            if free and p.level == 0:
                options.append(("inside", j, 1.0))
        if forced is not None:
            options = [o for o in options if o[0] == forced]
            if forced == "on":
                options = [o for o in options if o[1] == 1] or options
        if not options:
            raise SceneError("no place for the next object")
        w = np.array([o[2] for o in options])
        relation, j, _ = options[int(rng.choice(len(options), p=w / w.sum()))]
        name_idx = i
        if relation == "ground":
            if forced == "ground":
                kind = str(rng.choice(CONTAINERS))
            else:
                kind = str(rng.choice(KINDS, p=[0.32, 0.28, 0.14, 0.14, 0.12]))
            shape = _make_shape(kind, f"{kind}_{name_idx}", rng, scale)
            xy = _ground_xy(rng, shape.radius, placed)
            if xy is None:
                # full: stack instead if possible
                alt = [o for o in options if o[0] != "ground"]
                if not alt:
                    raise SceneError("the support surface is full")
                relation, j, _ = alt[int(rng.integers(len(alt)))]
            else:
                placed.append(_Placed(f"{kind}_{name_idx}", shape, xy,
                                      float(rng.uniform(-math.pi, math.pi)), 0.0, -1, "on", 0))
                continue
        parent = placed[j]
        kind = str(rng.choice(SOLIDS))
        if relation == "on":
            shape = _make_shape(kind, f"{kind}_{name_idx}", rng, scale * 0.85,
                                max_radius=parent.shape.top_radius * float(rng.uniform(0.75, 1.0)))
            off = rng.uniform(-1, 1, 2) * 0.25 * max(parent.shape.top_radius - shape.radius, 0.0)
            xy = parent.xy + off
            z = parent.z + parent.shape.height + GAP
            parent.has_child = True
        else:
            free = [k for k in range(len(parent.shape.slots)) if k not in parent.used_slots]
            k = free[int(rng.integers(len(free)))]
            parent.used_slots.append(k)
            sx, sy, rmax = parent.shape.slots[k]
            shape = _make_shape(kind, f"{kind}_{name_idx}", rng, scale * 0.8, max_radius=rmax)
            xy = _local_to_world(parent, (sx, sy))
            z = parent.z + parent.shape.floor_z + GAP
        placed.append(_Placed(f"{kind}_{name_idx}", shape, xy, float(rng.uniform(-math.pi, math.pi)), z, j,
                              relation, parent.level + 1))
    return placed


# -- simulation ------------------------------------------------------------------------------------

def _build_support(scene, floor: bool) -> None:
    import sapien

    mat = scene.create_physical_material(0.8, 0.8, 0.0)
    b = scene.create_actor_builder()
    if floor:
        b.add_box_collision(sapien.Pose([0, 0, -0.05]), half_size=[3, 3, 0.05], material=mat)
        b.add_box_visual(sapien.Pose([0, 0, -0.05]), half_size=[3, 3, 0.05], material=[0.42, 0.40, 0.37, 1.0])
        b.add_box_visual(sapien.Pose([WALL_X + 0.01, 0, 1.3]), half_size=[0.01, 3, 1.3],
                         material=[0.85, 0.83, 0.78, 1.0])
    else:
        c = [TABLE_CENTER[0], TABLE_CENTER[1], -0.025]
        half = [TABLE_HALF[0], TABLE_HALF[1], 0.025]
        b.add_box_collision(sapien.Pose(c), half_size=half, material=mat)
        b.add_box_visual(sapien.Pose(c), half_size=half, material=[0.55, 0.40, 0.27, 1.0])
        b.add_box_visual(sapien.Pose([0, 0, -TABLE_HEIGHT - 0.01]), half_size=[3, 3, 0.01],
                         material=[0.35, 0.33, 0.30, 1.0])
    b.set_physx_body_type("static")
    b.build(name="support")


def _pose_of(built) -> np.ndarray:
    return built.pose.to_transformation_matrix()


def _angle(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (np.trace(R1.T @ R2) - 1) / 2
    return float(math.acos(max(-1.0, min(1.0, c))))


def _relations_hold(placed: list[_Placed], poses: list[np.ndarray]) -> bool:
    lo, hi = [], []
    for p, T in zip(placed, poses):
        v = trimesh.transform_points(p.shape.mesh.vertices, T)
        lo.append(v.min(0))
        hi.append(v.max(0))
    for i, (p, T) in enumerate(zip(placed, poses)):
        if p.parent < 0:
            if abs(lo[i][2]) > 0.01:
                return False
            continue
        j = p.parent
        c = (lo[i] + hi[i]) / 2
        if not (lo[j][0] - 0.005 <= c[0] <= hi[j][0] + 0.005 and lo[j][1] - 0.005 <= c[1] <= hi[j][1] + 0.005):
            return False
        if p.relation == "on" and abs(lo[i][2] - hi[j][2]) > 0.01:
            return False
        if p.relation == "inside" and not (lo[j][2] - 0.005 <= lo[i][2] <= hi[j][2]):
            return False
    return True


def _simulate(placed: list[_Placed], floor: bool):
    """Settle the layout: (scene, built objects, settled poses, at rest)."""
    from resem3d.simulator import vulkan

    vulkan.configure()
    import sapien

    from resem3d.simulator.objects import build_object

    sapien.render.set_camera_shader_dir("minimal")
    # PhysX settings are process-wide in SAPIEN and other code (the reconstruction's physics)
    # changes them: pin SAPIEN 3.0.3's defaults so that a seed gives the same scene anywhere
    sapien.physx.set_scene_config(gravity=np.array([0, 0, -9.81], np.float32), enable_tgs=True)
    sapien.physx.set_body_config(solver_position_iterations=10, solver_velocity_iterations=1)
    sapien.physx.set_shape_config(contact_offset=0.01, rest_offset=0.0)
    scene = sapien.Scene()
    scene.set_timestep(1.0 / PHYSICS_HZ)
    _build_support(scene, floor)
    built = []
    for p in placed:
        obj = build_object(scene, p.shape.spec, visuals=True)
        obj.set_pose(sapien.Pose(p.pose()))
        built.append(obj)
    steps = int(SETTLE_S * PHYSICS_HZ)
    check = int(CHECK_S * PHYSICS_HZ)
    mid = None
    for k in range(steps):
        scene.step()
        if k == steps - check - 1:
            mid = [_pose_of(b) for b in built]
    poses = [_pose_of(b) for b in built]
    stable = all(np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.002 and _angle(a[:3, :3], b[:3, :3]) < math.radians(1.0)
                 for a, b in zip(mid, poses))
    return scene, built, poses, stable


def _render(scene, built, width: int, height: int):
    from resem3d.simulator.camera import Camera, CameraSpec

    scene.set_ambient_light([0.45, 0.45, 0.45])
    scene.add_directional_light([0.3, 0.6, -1.0], [0.8, 0.8, 0.8])
    scene.add_directional_light([-0.5, -0.3, -1.0], [0.3, 0.3, 0.3])
    cam = Camera(scene, CameraSpec(name="recon", eye=CAMERA_EYE, target=CAMERA_TARGET, width=width, height=height))
    for b in built:
        b.sync_visuals()
    scene.update_render()
    frame = cam.capture(0.0)
    labels = np.zeros(frame.ids.shape, np.int32)
    for i, b in enumerate(built):
        ids = [ent.per_scene_id for ent, _link, _part in b.visuals]
        labels[np.isin(frame.ids, ids)] = i + 1
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = frame.rotation, frame.position
    return frame, labels, T


def min_visible_pixels(width: int, height: int) -> int:
    """The fewest label pixels an object must have (see the module docstring)."""
    return max(20, int(0.0003 * width * height))


def make_scene(n_objects: int, seed: int, *, floor: bool = False, noise: bool = True,
               width: int = 640, height: int = 480) -> SyntheticScene:
    """A settled, rendered scene of `n_objects` objects (1..30), the same for the same arguments.

    Layout draws come from ``numpy.random.default_rng([seed, n_objects, floor, attempt])``, the
    depth noise from ``default_rng([seed, n_objects, floor, 2**20])``. Raises SceneError when
    no layout passes the checks in MAX_ATTEMPTS draws."""
    from resem3d.simulator.camera import DepthNoise, apply_depth_noise

    if not (1 <= int(n_objects) <= 30):
        raise ValueError(f"n_objects {n_objects!r} is not valid: expected 1..30")
    if not (16 <= width <= 1920 and 16 <= height <= 1080):
        raise ValueError(f"width/height {(width, height)!r} not valid: expected 16..1920 x 16..1080")
    n = int(n_objects)
    scale = 1.0 if n <= 5 else (0.85 if n <= 10 else 0.72)
    need = min_visible_pixels(width, height)
    reasons: dict[str, int] = {}
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), n, int(floor), attempt])
        try:
            placed = _layout(n, rng, scale)
        except SceneError as exc:
            reasons[str(exc)] = reasons.get(str(exc), 0) + 1
            continue
        scene, built, poses, stable = _simulate(placed, floor)
        if not stable:
            reasons["not at rest"] = reasons.get("not at rest", 0) + 1
            continue
        if not _relations_hold(placed, poses):
            reasons["relation broken by settling"] = reasons.get("relation broken by settling", 0) + 1
            continue
        frame, labels, cam_pose = _render(scene, built, width, height)
        _KEEP_ALIVE[:] = [scene]
        counts = np.bincount(labels.ravel(), minlength=n + 1)[1:]
        if counts.min() < need:
            reasons["object hidden"] = reasons.get("object hidden", 0) + 1
            continue
        depth = frame.depth
        if noise:
            depth = apply_depth_noise(depth, np.random.default_rng([int(seed), n, int(floor), 2 ** 20]),
                                      DepthNoise(enabled=True))
        objects = []
        for i, (p, T) in enumerate(zip(placed, poses)):
            parent = "floor" if p.parent < 0 else placed[p.parent].name
            objects.append(GTObject(p.name, i + 1, p.shape.kind, p.shape.mesh, T, parent, p.relation,
                                    int(counts[i]), _spec_parts(p.shape.spec)))
        intr = dict(frame.intrinsics)   # cx = (W - 1) / 2: OpenCV's (index) convention, see the docstring
        return SyntheticScene(n, int(seed), bool(floor), bool(noise), frame.rgb, depth.astype(np.float32), labels,
                              intr, cam_pose, objects, 0.0, attempt + 1,
                              {"rejected": reasons})
    raise SceneError(f"no valid layout for n_objects={n}, seed={seed}, floor={floor} in {MAX_ATTEMPTS} "
                     f"attempts: {reasons}")


# -- files -----------------------------------------------------------------------------------------

def save(scene: SyntheticScene, folder) -> Path:
    """Write the scene into `folder` (see the module docstring); returns the folder."""
    import cv2

    out = Path(folder)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "rgb.png"), cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(out / "depth.png"), np.clip(np.round(scene.depth * 1000), 0, 65535).astype(np.uint16))
    cv2.imwrite(str(out / "labels.png"), scene.labels.astype(np.uint16))
    intr = {k: scene.intrinsics[k] for k in ("fx", "fy", "cx", "cy", "width", "height")}
    intr["camera_pose"] = np.asarray(scene.camera_pose, float).tolist()
    (out / "intrinsics.json").write_text(json.dumps(intr, indent=2) + "\n")
    objs = []
    for o in scene.objects:
        path = f"meshes/{o.name}.obj"
        o.mesh.export(str(out / path))
        objs.append({"name": o.name, "label": o.label, "kind": o.kind, "pose": np.asarray(o.pose).tolist(),
                     "parent": o.parent, "relation": o.relation, "visible_pixels": o.visible_pixels, "mesh": path,
                     "parts": [np.round(np.asarray(q, float), 6).tolist() for q in o.parts]})
    gt = {"n_objects": scene.n_objects, "seed": scene.seed, "support": "floor" if scene.floor else "table",
          "support_height": scene.support_height, "up": [0.0, 0.0, 1.0], "noise": scene.noise,
          "attempts": scene.attempts, "intrinsics": intr, "camera_pose": intr["camera_pose"],
          "objects": objs, "scene_tree": scene.tree, "extra": scene.extra}
    (out / "gt.json").write_text(json.dumps(gt, indent=2) + "\n")
    return out


def load(folder) -> SyntheticScene:
    """Read a folder written by `save`."""
    import cv2

    src = Path(folder)
    gt = json.loads((src / "gt.json").read_text())
    rgb = cv2.cvtColor(cv2.imread(str(src / "rgb.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(src / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    labels = cv2.imread(str(src / "labels.png"), cv2.IMREAD_UNCHANGED).astype(np.int32)
    intr = json.loads((src / "intrinsics.json").read_text())
    objects = []
    for o in gt["objects"]:
        mesh = trimesh.load(str(src / o["mesh"]), force="mesh", process=False)
        objects.append(GTObject(o["name"], int(o["label"]), o["kind"], mesh, np.asarray(o["pose"], float),
                                o["parent"], o["relation"], int(o["visible_pixels"]),
                                [np.asarray(q, float) for q in o.get("parts", [])]))
    return SyntheticScene(int(gt["n_objects"]), int(gt["seed"]), gt["support"] == "floor", bool(gt["noise"]),
                          rgb, depth, labels, {k: intr[k] for k in ("fx", "fy", "cx", "cy", "width", "height")},
                          np.asarray(intr["camera_pose"], float), objects, float(gt["support_height"]),
                          int(gt.get("attempts", 1)), gt.get("extra", {}))
