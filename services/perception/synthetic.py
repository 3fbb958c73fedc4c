"""A small analytic ray caster for synthetic RGB-D scenes with ground truth.

Used by the tests and the `perception` benchmark where simulator frames are not
at hand. Scenes are made of solids with named parts (a mug's body, handle and
opening; a beaker's outer wall, rim and inside), each single-coloured as real
objects are, Lambertian-shaded under one directional light. Rendering returns
colour, z-depth, per-pixel object and part ids, and the camera, so every
perception stage can be scored against ground truth.

Primitives are defined in a local frame (axis = local z) placed by a 4x4 pose:
- `Tube`: an open-top cylinder with walls and a bottom (beaker, cup, vase neck);
  parts "outer" (outer wall and underside), "rim" (top annulus), "inner" (inner wall
  and inner bottom), so the opening's mask is rim ∪ inner or inner alone.
- `Cylinder` (capped), `Box`, `Sphere`, `Capsule` (a handle segment).
The optional depth noise imitates a D435i: Gaussian noise with σ = k·z² and holes
(no depth) at depth edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from resem3d.vision.geometry import Intrinsics, look_at

EPS = 1e-6


def _local(O: np.ndarray, D: np.ndarray, pose: np.ndarray):
    Rw = pose[:3, :3]
    return (O - pose[:3, 3]) @ Rw, D @ Rw


def _quad_roots(a, b, c):
    disc = b * b - 4 * a * c
    ok = (disc >= 0) & (np.abs(a) > 1e-12)
    s = np.sqrt(np.where(ok, disc, 0.0))
    a2 = np.where(ok, 2 * a, 1.0)
    return np.where(ok, (-b - s) / a2, np.inf), np.where(ok, (-b + s) / a2, np.inf)


class _Hits:
    """Nearest hit accumulator in a primitive's local frame."""

    def __init__(self, n: int) -> None:
        self.t = np.full(n, np.inf)
        self.n = np.zeros((n, 3))
        self.part = np.full(n, -1, dtype=np.int32)

    def offer(self, t, normal, part: int) -> None:
        better = np.isfinite(t) & (t > EPS) & (t < self.t)
        if not better.any():
            return
        self.t[better] = t[better]
        self.n[better] = normal[better] if normal.ndim == 2 else normal
        self.part[better] = part


def _cyl_surface(hits, o, d, r, z0, z1, part, inward=False):
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
    for t in _quad_roots(a, b, c):
        p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
        t = np.where((p[:, 2] >= z0) & (p[:, 2] <= z1), t, np.inf)
        nrm = np.stack([p[:, 0], p[:, 1], np.zeros(len(p))], 1) / r
        hits.offer(t, -nrm if inward else nrm, part)


def _disk(hits, o, d, z, r_in, r_out, part, up=True):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - o[:, 2]) / d[:, 2]
    t = np.where(np.isfinite(t), t, np.inf)
    p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
    rr = np.hypot(p[:, 0], p[:, 1])
    t = np.where((rr >= r_in) & (rr <= r_out), t, np.inf)
    hits.offer(t, np.array([0.0, 0.0, 1.0 if up else -1.0]), part)


def _sphere(hits, o, d, center, r, part):
    oc = o - center
    a = (d * d).sum(1)
    b = 2 * (oc * d).sum(1)
    c = (oc * oc).sum(1) - r * r
    t0, t1 = _quad_roots(a, b, c)
    for t in (t0, t1):
        p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
        hits.offer(t, p / r, part)


@dataclass
class Tube:
    radius: float
    height: float
    wall: float = 0.004
    bottom: float = 0.005
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    parts: tuple[str, str, str] = ("outer", "rim", "inner")

    def bound(self):
        return self.pose[:3, 3] + self.pose[:3, 2] * self.height / 2, np.hypot(self.radius, self.height / 2)

    def hit(self, o, d):
        h = _Hits(len(o))
        ri = self.radius - self.wall
        _cyl_surface(h, o, d, self.radius, 0.0, self.height, 0)
        _disk(h, o, d, 0.0, 0.0, self.radius, 0, up=False)
        _disk(h, o, d, self.height, ri, self.radius, 1)
        _cyl_surface(h, o, d, ri, self.bottom, self.height, 2, inward=True)
        _disk(h, o, d, self.bottom, 0.0, ri, 2)
        return h


@dataclass
class Cylinder:
    radius: float
    height: float
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    parts: tuple[str, ...] = ("side", "top", "bottom")

    def bound(self):
        return self.pose[:3, 3] + self.pose[:3, 2] * self.height / 2, np.hypot(self.radius, self.height / 2)

    def hit(self, o, d):
        h = _Hits(len(o))
        _cyl_surface(h, o, d, self.radius, 0.0, self.height, 0)
        _disk(h, o, d, self.height, 0.0, self.radius, min(1, len(self.parts) - 1))
        _disk(h, o, d, 0.0, 0.0, self.radius, min(2, len(self.parts) - 1), up=False)
        return h


@dataclass
class Box:
    size: tuple[float, float, float]
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))   # pose of the box centre
    parts: tuple[str, ...] = ("box",)

    def bound(self):
        return self.pose[:3, 3], 0.5 * float(np.linalg.norm(self.size))

    def hit(self, o, d):
        h = _Hits(len(o))
        half = np.asarray(self.size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (-half - o) * inv
            t2 = (half - o) * inv
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        okh = (tmax >= np.maximum(tmin, EPS))
        t = np.where(okh & (tmin > EPS), tmin, np.inf)
        axis = np.nanargmax(np.minimum(t1, t2), axis=1)
        nrm = np.zeros((len(o), 3))
        nrm[np.arange(len(o)), axis] = -np.sign(d[np.arange(len(o)), axis])
        h.offer(t, nrm, 0)
        return h


@dataclass
class Sphere:
    radius: float
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    parts: tuple[str, ...] = ("sphere",)

    def bound(self):
        return self.pose[:3, 3], self.radius

    def hit(self, o, d):
        h = _Hits(len(o))
        _sphere(h, o, d, np.zeros(3), self.radius, 0)
        return h


@dataclass
class Capsule:
    """A rod of `radius` from local origin along +z for `length`, with spherical ends."""
    radius: float
    length: float
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    parts: tuple[str, ...] = ("capsule",)

    def bound(self):
        return self.pose[:3, 3] + self.pose[:3, 2] * self.length / 2, self.length / 2 + self.radius

    def hit(self, o, d):
        h = _Hits(len(o))
        _cyl_surface(h, o, d, self.radius, 0.0, self.length, 0)
        _sphere(h, o, d, np.zeros(3), self.radius, 0)
        _sphere(h, o, d, np.array([0, 0, self.length]), self.radius, 0)
        return h


def pose_at(x=0.0, y=0.0, z=0.0, yaw=0.0, axis=None) -> np.ndarray:
    """A pose at (x, y, z) rotated by `yaw` about world z; `axis` (3,) re-aims local z."""
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    if axis is not None:
        zl = np.asarray(axis, float) / np.linalg.norm(axis)
        ref = np.array([1.0, 0, 0]) if abs(zl[0]) < 0.9 else np.array([0, 1.0, 0])
        xl = np.cross(ref, zl)
        xl /= np.linalg.norm(xl)
        R = np.stack([xl, np.cross(zl, xl), zl], 1)
    T[:3, :3] = R
    T[:3, 3] = (x, y, z)
    return T


@dataclass
class SceneObject:
    name: str
    color: tuple[int, int, int]
    prims: list = field(default_factory=list)   # each prim's parts are named "<object>/<part>"


@dataclass
class Render:
    rgb: np.ndarray          # H x W x 3 uint8
    depth: np.ndarray        # H x W float32 metres (NaN = no depth)
    object_id: np.ndarray    # H x W int32, 0 = nothing, k = objects[k - 1]
    part_id: np.ndarray      # H x W int32, 0 = nothing, k = part_names[k - 1]
    part_names: list[str]
    object_names: list[str]
    intrinsics: Intrinsics
    T_world_cam: np.ndarray

    def part_mask(self, *names: str) -> np.ndarray:
        ids = [self.part_names.index(n) + 1 for n in names]
        return np.isin(self.part_id, ids)

    def object_mask(self, name: str) -> np.ndarray:
        return self.object_id == self.object_names.index(name) + 1

    def gt_masks(self, level: str = "both") -> np.ndarray:
        """Ground-truth masks: per object, per part, or both (N x H x W bool)."""
        out = []
        if level in ("object", "both"):
            out += [self.object_id == k + 1 for k in range(len(self.object_names))]
        if level in ("part", "both"):
            out += [self.part_id == k + 1 for k in range(len(self.part_names))]
        out = [m for m in out if m.any()]
        h, w = self.depth.shape
        return np.array(out, dtype=bool).reshape(-1, h, w)


@dataclass
class Scene:
    objects: list[SceneObject]
    table_height: float = 0.0
    table_color: tuple[int, int, int] = (150, 120, 90)
    table_extent: float = 0.6
    light: tuple[float, float, float] = (0.3, -0.4, 1.0)

    def render(self, intr: Intrinsics, T_world_cam: np.ndarray, *, depth_noise: float = 0.0,
               edge_holes: bool = False, rng: np.random.Generator | None = None) -> Render:
        h, w = intr.height, intr.width
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        dc = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
        R, eye = T_world_cam[:3, :3], T_world_cam[:3, 3]
        D = dc @ R.T                      # ray direction with unit z-depth per unit t
        O = np.broadcast_to(eye, D.shape)
        n = len(D)
        best_t = np.full(n, np.inf)
        best_n = np.zeros((n, 3))
        best_obj = np.zeros(n, np.int32)
        best_part = np.zeros(n, np.int32)
        part_names: list[str] = []
        colors = np.zeros((len(self.objects) + 2, 3))
        # table: the plane z = table_height within +-extent of the origin
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = (self.table_height - eye[2]) / D[:, 2]
        p = eye + np.where(np.isfinite(tt), tt, 0)[:, None] * D
        tt = np.where((tt > EPS) & (np.abs(p[:, 0]) <= self.table_extent)
                      & (np.abs(p[:, 1]) <= self.table_extent), tt, np.inf)
        table = np.isfinite(tt)
        best_t[table] = tt[table]
        best_n[table] = (0, 0, 1)
        part_names.append("table/top")
        best_part[table] = 1
        best_obj[table] = len(self.objects) + 1
        colors[len(self.objects) + 1] = self.table_color
        for k, obj in enumerate(self.objects):
            colors[k + 1] = obj.color
            for prim in obj.prims:
                c, r = prim.bound()
                oc = eye - c
                b = D @ oc
                a = (D * D).sum(1)
                disc = b * b - a * ((oc * oc).sum() - r * r)
                cand = np.nonzero(disc >= 0)[0]
                base = len(part_names)
                for pn in prim.parts:
                    name = f"{obj.name}/{pn}"
                    if name not in part_names:
                        part_names.append(name)
                pid = np.array([part_names.index(f"{obj.name}/{pn}") + 1 for pn in prim.parts])
                del base
                if cand.size == 0:
                    continue
                o_l, d_l = _local(O[cand], D[cand], prim.pose)
                hits = prim.hit(o_l, d_l)
                better = hits.t < best_t[cand]
                idx = cand[better]
                best_t[idx] = hits.t[better]
                best_n[idx] = hits.n[better] @ prim.pose[:3, :3].T
                best_obj[idx] = k + 1
                best_part[idx] = pid[hits.part[better]]
        hit = np.isfinite(best_t)
        depth = np.where(hit, best_t, np.nan)       # t is the z-depth: D has unit camera z
        nrm = best_n / np.maximum(np.linalg.norm(best_n, axis=1, keepdims=True), 1e-12)
        facing = np.sign(-(nrm * D).sum(1))
        nrm = nrm * np.where(facing == 0, 1, facing)[:, None]
        light = np.asarray(self.light, float)
        light /= np.linalg.norm(light)
        shade = 0.35 + 0.65 * np.clip(nrm @ light, 0, 1)
        rgb = colors[best_obj] * shade[:, None]
        rgb[~hit] = (40, 40, 48)
        rgb = np.clip(rgb, 0, 255).astype(np.uint8).reshape(h, w, 3)
        depth = depth.reshape(h, w).astype(np.float32)
        if depth_noise > 0 or edge_holes:
            rng = rng or np.random.default_rng(0)
            if depth_noise > 0:
                depth = depth + rng.normal(size=depth.shape).astype(np.float32) * depth_noise * depth ** 2
            if edge_holes:
                import cv2
                filled = np.nan_to_num(depth, nan=10.0)
                rng_ = cv2.dilate(filled, np.ones((3, 3))) - cv2.erode(filled, np.ones((3, 3)))
                holes = (rng_ > 0.03) & (rng.random(depth.shape) < 0.5)
                depth[holes] = np.nan
        obj_id = best_obj.reshape(h, w)
        names = [o.name for o in self.objects] + ["table"]
        return Render(rgb, depth, obj_id, best_part.reshape(h, w), part_names, names, intr, T_world_cam)


# -- ready-made objects -------------------------------------------------------------
def beaker(name: str, x: float, y: float, z: float = 0.0, *, radius=0.04, height=0.10, wall=0.004,
           color=(190, 215, 230)) -> SceneObject:
    return SceneObject(name, color, [Tube(radius, height, wall, pose=pose_at(x, y, z))])


def mug(name: str, x: float, y: float, z: float = 0.0, *, radius=0.04, height=0.09, yaw=0.0,
        color=(200, 60, 50)) -> SceneObject:
    """A mug: tube body + a C-shaped handle of three capsules (part 'handle')."""
    body = Tube(radius, height, 0.005, pose=pose_at(x, y, z, yaw), parts=("body", "rim", "inner"))
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.array([c, s, 0.0])
    rr, hr = 0.007, radius + 0.028
    a1 = np.array([x, y, z]) + out * (radius + 0.003) + [0, 0, height * 0.8]
    a2 = np.array([x, y, z]) + out * hr + [0, 0, height * 0.8]
    a3 = np.array([x, y, z]) + out * hr + [0, 0, height * 0.25]
    a4 = np.array([x, y, z]) + out * (radius + 0.003) + [0, 0, height * 0.25]
    caps = []
    for p, q in ((a1, a2), (a2, a3), (a3, a4)):
        T = pose_at(*p, axis=q - p)
        caps.append(Capsule(rr, float(np.linalg.norm(q - p)), pose=T, parts=("handle",)))
    return SceneObject(name, color, [body, *caps])


def box(name: str, x, y, size=(0.08, 0.06, 0.05), yaw=0.0, z=0.0, color=(60, 140, 70)) -> SceneObject:
    return SceneObject(name, color, [Box(size, pose=pose_at(x, y, z + size[2] / 2, yaw))])


def vase(name, x, y, scale=1.0, color=(90, 110, 190)) -> SceneObject:
    """Body (capped cylinder) + neck (open tube on top): target region 'neck' (its opening)."""
    r, hb = 0.05 * scale, 0.12 * scale
    body = Cylinder(r, hb, pose=pose_at(x, y, 0.0), parts=("body", "shoulder", "body"))
    neck = Tube(0.022 * scale, 0.07 * scale, 0.004 * min(scale, 1.0) + 0.001, 0.004,
                pose=pose_at(x, y, hb - 0.005), parts=("neck", "neck_rim", "neck_inner"))
    return SceneObject(name, color, [body, neck])


def toaster(name, x, y, scale=1.0, color=(170, 170, 175)) -> SceneObject:
    """A box body with a lever on its side: target part 'lever'."""
    sx, sy, sz = 0.24 * scale, 0.14 * scale, 0.17 * scale
    body = Box((sx, sy, sz), pose=pose_at(x, y, sz / 2), parts=("body",))
    lever = Box((0.035 * scale, 0.03 * scale, 0.015 * scale),
                pose=pose_at(x + sx / 2 + 0.0175 * scale, y, sz * 0.7), parts=("lever",))
    return SceneObject(name, color, [body, lever])


def pestle(name, x, y, scale=1.0, color=(225, 225, 215)) -> SceneObject:
    """A capsule handle lying on the table, slightly raised, with a spherical head: target 'head'."""
    L, r, hr = 0.14 * scale, 0.011 * scale, 0.024 * scale
    handle = Capsule(r, L, pose=pose_at(x - L / 2, y, hr, axis=(1, 0, 0.0)), parts=("handle",))
    head = Sphere(hr, pose=pose_at(x + L / 2 + hr * 0.6, y, hr), parts=("head",))
    return SceneObject(name, color, [handle, head])


def workcell_camera(width=640, height=480, *, eye=(0.0, -0.55, 0.55), target=(0.0, 0.0, 0.04),
                    fov_y_deg=50.0):
    """A fixed camera looking down at the table at ~45°, as a workcell's would be mounted."""
    return Intrinsics.from_fov(width, height, fov_y_deg), look_at(eye, target)


def demo_scene(seed: int = 0) -> Scene:
    """A table with a mug, two beakers and a box in a seeded layout."""
    rng = np.random.default_rng(seed)
    jitter = lambda: rng.uniform(-0.02, 0.02)  # noqa: E731
    return Scene([
        mug("mug", -0.12 + jitter(), 0.02 + jitter(), yaw=rng.uniform(-0.5, 0.5) + np.pi),
        beaker("beaker", 0.08 + jitter(), 0.06 + jitter()),
        beaker("tube", 0.16 + jitter(), -0.06 + jitter(), radius=0.022, height=0.12, color=(215, 225, 200)),
        box("box", -0.02 + jitter(), -0.12 + jitter(), yaw=rng.uniform(0, 1)),
    ])
