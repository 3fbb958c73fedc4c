"""Per-object meshes: amodal completion of the visible points, and the plug-in backends.

Mesh backends (`MESH_BACKENDS`, chosen by name):
- `embedded` (default): the visible points (scene frame, z up) are completed amodally by
  extruding them straight down to the support surface under them (the top of the object
  they stand on, or the floor z = 0) and closing the union with a convex hull (trimesh).
  Points outside the 1.5-98.5 % range on any axis (flying pixels at mask edges) are
  dropped first; a hull thinner than `min_thickness` is thickened downwards. Objects
  that hold others ("inside" parents in the tree of the visible points) are built as
  open containers instead (`container_shell`: convex wall and floor slabs), since a
  convex hull would fill them; their contents are extruded down to the inner floor.
- `image_to_3d`: an image-to-3-D model (the paper uses SAM 3D) as a TorchScript file
  (`model_path`), called as `model(rgb_crop [1,3,H,W] float 0..1, mask [1,1,H,W] float)`
  and returning (vertices [V,3], faces [F,3]) in a normalised object frame, which is then
  scaled and placed onto the object's visible points. Raises `BackendUnavailable` when
  torch or the model file is missing (no such weights exist on this machine).

Depth backends (`DEPTH_BACKENDS`), for RGB-only input:
- `sensor` (default): the depth given with the input; RGB-only input raises `BackendUnavailable`.
- `monocular_depth`: an ONNX monocular depth model (`model_path`, e.g. a Depth Anything
  metric export) run with onnxruntime on the RGB image, resized to `input_size`, ImageNet
  normalisation; its output is metric depth times `scale` (or inverse depth when
  `inverse`). Raises `BackendUnavailable` when onnxruntime or the file is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from resem3d import config as cfg


class BackendUnavailable(RuntimeError):
    """A chosen backend cannot run here; the message says what is missing."""


# -- embedded amodal completion -----------------------------------------------------------
def trim_outliers(points: np.ndarray, q: float = 0.5) -> np.ndarray:
    pts = np.asarray(points, float)
    if len(pts) < 50:
        return pts
    lo, hi = np.percentile(pts, [q, 100 - q], axis=0)
    keep = ((pts >= lo) & (pts <= hi)).all(1)
    return pts[keep]


def amodal_hull(points: np.ndarray, support_z: float = 0.0, *, max_points: int = 3000,
                min_thickness: float = 0.005, trim: float = 0.5, seed: int = 0) -> trimesh.Trimesh:
    """Convex hull of the visible points and their vertical projections onto z = support_z.

    Points below the support are clipped to it. Raises ValueError for fewer than 4
    points or a hull with no extent in x or y.
    """
    pts = trim_outliers(points, trim)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < 4:
        raise ValueError(f"amodal_hull needs at least 4 points, got {len(pts)}")
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    pts = pts.copy()
    pts[:, 2] = np.maximum(pts[:, 2], support_z)
    top = pts[:, 2].max()
    base_z = min(support_z, top - min_thickness)
    base = pts.copy()
    base[:, 2] = base_z
    allp = np.vstack([pts, base])
    ext = allp.max(0) - allp.min(0)
    if ext[0] < 1e-4 or ext[1] < 1e-4:
        raise ValueError(f"points span {ext[:2]} m horizontally: no hull")
    hull = trimesh.convex.convex_hull(allp)
    if not hull.is_volume:
        hull = trimesh.Trimesh(hull.vertices, hull.faces).convex_hull
    return hull


def top_plane_height(z: np.ndarray, *, bin_m: float = 0.001, bandwidth: float = 0.004) -> float:
    """The height of an object's flat top face from its visible points' heights `z`.

    A horizontal top face seen under depth noise is a Gaussian bump in the heights at its
    true height; the side faces spread evenly over the object's height below it. The top
    is therefore the densest height (1 mm histogram smoothed by a Gaussian of
    `bandwidth`) among the points above their median. The hull of the points, in
    contrast, reaches the noise's upper tail (about +2σ, 1-1.5 cm on the D435-like frames)
    and is domed: a child placed on its highest vertex rests on a peak and tips."""
    z = np.asarray(z, float)
    z = z[np.isfinite(z)]
    if len(z) < 10:
        return float(z.max()) if len(z) else 0.0
    up = z[z >= np.median(z)]
    lo, hi = float(up.min()), float(up.max())
    if hi - lo < 2 * bin_m:
        return float(np.median(up))
    edges = np.arange(lo, hi + bin_m, bin_m)
    hist, edges = np.histogram(up, edges)
    k = max(1, int(round(3 * bandwidth / bin_m)))
    g = np.exp(-0.5 * (np.arange(-k, k + 1) * bin_m / bandwidth) ** 2)
    dens = np.convolve(hist.astype(float), g, mode="full")[k:k + len(hist)]    # centred, len(hist) even when shorter than g
    i = int(np.argmax(dens))
    return float((edges[i] + edges[i + 1]) / 2)


def flatten_top(mesh: trimesh.Trimesh, height: float, *, min_thickness: float = 0.005) -> trimesh.Trimesh:
    """The convex hull of `mesh`'s vertices with z clamped to `height`: a flat top face at
    `height` (never below the mesh's bottom + `min_thickness`; a mesh already lower is
    returned as it is)."""
    v = np.asarray(mesh.vertices, float).copy()
    h = max(float(height), float(v[:, 2].min()) + min_thickness)
    if v[:, 2].max() <= h:
        return mesh
    v[:, 2] = np.minimum(v[:, 2], h)
    return trimesh.convex.convex_hull(v)


def _inside_convex(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points xy (N x 2) inside the counter-clockwise convex polygon."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    cross = (b[None, :, 0] - a[None, :, 0]) * (xy[:, None, 1] - a[None, :, 1]) - \
            (b[None, :, 1] - a[None, :, 1]) * (xy[:, None, 0] - a[None, :, 0])
    return (cross >= 0).all(1)


def _simplify_polygon(poly: np.ndarray, max_sides: int) -> np.ndarray:
    """At most `max_sides` vertices of a convex polygon: its support points in evenly spread directions."""
    if len(poly) <= max_sides:
        return poly
    ang = np.linspace(0, 2 * np.pi, max_sides, endpoint=False)
    dirs = np.c_[np.cos(ang), np.sin(ang)]
    idx = sorted(set(int(i) for i in np.argmax(poly @ dirs.T, axis=0)))
    return poly[idx]


def container_shell(points: np.ndarray, support_z: float = 0.0, *, thickness: float | None = None,
                    max_sides: int = 8, trim: float = 0.5) -> tuple[trimesh.Trimesh, list[np.ndarray], float]:
    """An open container (tray, bowl) from its visible points: (mesh, convex parts, inner floor z).

    The footprint is the convex hull of the points' x, y (at most `max_sides` sides); every
    side becomes a vertical convex wall slab of `thickness` (default 8 % of the smaller
    extent, 4-15 mm) from the support up to the rim (the 99th percentile height); the floor
    is a slab from the support up to the inner floor height (the 10th percentile of the
    points well inside the walls, or support + thickness when none is seen). The parts are
    convex, so physics and the hull collision test can hold objects inside.
    """
    from resem3d.reconstruction.scene_tree import footprint

    pts = trim_outliers(points, trim)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < 10:
        raise ValueError(f"container_shell needs at least 10 points, got {len(pts)}")
    F = _simplify_polygon(footprint(pts), max_sides)
    ext = np.ptp(F, axis=0)
    t = float(thickness if thickness is not None else np.clip(0.08 * ext.min(), 0.004, 0.015))
    c = F.mean(0)
    rim = max(float(np.percentile(pts[:, 2], 99)), support_z + 2 * t)
    dirs = c - F
    G = F + dirs / np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-9) * t * 1.2
    inner = c + (F - c) * 0.7
    ins = _inside_convex(inner, pts[:, :2])
    floor_top = support_z + t
    if ins.sum() >= 5:
        floor_top = float(np.clip(np.percentile(pts[ins, 2], 10), support_z + 0.003, rim - t))
    parts = []
    n = len(F)
    for i in range(n):
        j = (i + 1) % n
        quad = np.array([F[i], F[j], G[j], G[i]])
        parts.append(np.vstack([np.c_[quad, np.full(4, support_z)], np.c_[quad, np.full(4, rim)]]))
    parts.append(np.vstack([np.c_[G, np.full(len(G), support_z)], np.c_[G, np.full(len(G), floor_top)]]))
    mesh = trimesh.util.concatenate([trimesh.convex.convex_hull(p) for p in parts])
    return mesh, [np.asarray(trimesh.convex.convex_hull(p).vertices) for p in parts], floor_top


@dataclass(kw_only=True)
class EmbeddedMeshConfig:
    max_points: int = 3000
    min_thickness: float = 0.005
    trim: float = 1.5             # percent cut at each end of every axis (depth noise inflates hulls)

    def __post_init__(self) -> None:
        s = "reconstruction.mesh.embedded"
        cfg.check(self.max_points >= 10, s, "max_points", self.max_points, "an integer >= 10")
        cfg.check(0 < self.min_thickness < 0.5, s, "min_thickness", self.min_thickness, "metres in (0, 0.5)")
        cfg.check(0 <= self.trim < 10, s, "trim", self.trim, "a percentile in [0, 10)")


class EmbeddedMeshBackend:
    name = "embedded"

    def __init__(self, config: EmbeddedMeshConfig | None = None) -> None:
        self.config = config or EmbeddedMeshConfig()

    def mesh(self, points: np.ndarray, support_z: float, *, rgb=None, mask=None) -> trimesh.Trimesh:
        c = self.config
        return amodal_hull(points, support_z, max_points=c.max_points, min_thickness=c.min_thickness, trim=c.trim)

    def container(self, points: np.ndarray, support_z: float) -> tuple[trimesh.Trimesh, list[np.ndarray], float]:
        return container_shell(points, support_z, trim=self.config.trim)


# -- image-to-3-D (TorchScript) -----------------------------------------------------------
@dataclass(kw_only=True)
class ImageTo3DConfig:
    model_path: str = ""          # a local TorchScript file; never downloaded
    device: str = "cpu"
    crop_size: int = 256

    def __post_init__(self) -> None:
        cfg.check(self.crop_size >= 16, "reconstruction.mesh.image_to_3d", "crop_size", self.crop_size, "an integer >= 16")


class ImageTo3DBackend:
    name = "image_to_3d"

    def __init__(self, config: ImageTo3DConfig | None = None) -> None:
        self.config = config or ImageTo3DConfig()
        c = self.config
        if not c.model_path:
            raise BackendUnavailable("mesh backend 'image_to_3d' needs an image-to-3-D model (e.g. SAM 3D exported "
                                     "to TorchScript): set mesh_options.model_path to a local file; none is configured")
        if not Path(c.model_path).is_file():
            raise BackendUnavailable(f"mesh backend 'image_to_3d': model file {c.model_path} does not exist")
        try:
            import torch
        except ImportError:
            raise BackendUnavailable("mesh backend 'image_to_3d' needs torch, which is not installed") from None
        self._torch = torch
        self.model = torch.jit.load(c.model_path, map_location=c.device).eval()

    def mesh(self, points: np.ndarray, support_z: float, *, rgb=None, mask=None) -> trimesh.Trimesh:
        import cv2

        torch = self._torch
        if rgb is None or mask is None:
            raise ValueError("image_to_3d needs the RGB image and the object's mask")
        ys, xs = np.nonzero(mask)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        s = self.config.crop_size
        crop = cv2.resize(np.asarray(rgb)[y0:y1, x0:x1], (s, s)).astype(np.float32) / 255.0
        m = cv2.resize(np.asarray(mask)[y0:y1, x0:x1].astype(np.float32), (s, s))
        with torch.no_grad():
            verts, faces = self.model(torch.from_numpy(crop).permute(2, 0, 1)[None].to(self.config.device),
                                      torch.from_numpy(m)[None, None].to(self.config.device))
        v = verts.detach().cpu().numpy().reshape(-1, 3).astype(float)
        f = faces.detach().cpu().numpy().reshape(-1, 3).astype(int)
        # place: scale the normalised mesh's horizontal extent to the visible points', rest it on the support
        pts = trim_outliers(points)
        ext_v = np.ptp(v[:, :2], axis=0).max()
        ext_p = np.ptp(pts[:, :2], axis=0).max()
        v = v * (ext_p / max(ext_v, 1e-9))
        v[:, :2] += pts[:, :2].mean(0) - v[:, :2].mean(0)
        v[:, 2] += support_z - v[:, 2].min()
        return trimesh.Trimesh(v, f, process=True)


# -- monocular depth (ONNX) ---------------------------------------------------------------
@dataclass(kw_only=True)
class SensorDepthConfig:
    pass


class SensorDepthBackend:
    name = "sensor"

    def __init__(self, config=None) -> None:
        pass

    def depth(self, rgb: np.ndarray, intrinsics=None, given: np.ndarray | None = None) -> np.ndarray:
        if given is None:
            raise BackendUnavailable("RGB-only input: depth backend 'sensor' needs the depth image; choose "
                                     "depth_backend='monocular_depth' with a model file for RGB-only input")
        return np.asarray(given, dtype=np.float32)


@dataclass(kw_only=True)
class MonocularDepthConfig:
    model_path: str = ""          # a local ONNX file; never downloaded
    input_size: int = 518
    scale: float = 1.0            # metres per output unit (metric models: 1)
    inverse: bool = False         # the output is inverse depth (disparity-like)

    def __post_init__(self) -> None:
        s = "reconstruction.depth.monocular_depth"
        cfg.check(self.input_size >= 16, s, "input_size", self.input_size, "an integer >= 16")
        cfg.check(self.scale > 0, s, "scale", self.scale, "a number > 0")


class MonocularDepthBackend:
    name = "monocular_depth"

    def __init__(self, config: MonocularDepthConfig | None = None) -> None:
        self.config = config or MonocularDepthConfig()
        c = self.config
        if not c.model_path:
            raise BackendUnavailable("depth backend 'monocular_depth' needs a monocular depth model (ONNX): set "
                                     "depth_options.model_path to a local file; none is configured")
        if not Path(c.model_path).is_file():
            raise BackendUnavailable(f"depth backend 'monocular_depth': model file {c.model_path} does not exist")
        try:
            import onnxruntime
        except ImportError:
            raise BackendUnavailable("depth backend 'monocular_depth' needs onnxruntime, which is not installed") from None
        self.session = onnxruntime.InferenceSession(c.model_path, providers=["CPUExecutionProvider"])

    def depth(self, rgb: np.ndarray, intrinsics=None, given: np.ndarray | None = None) -> np.ndarray:
        import cv2

        c = self.config
        h, w = np.shape(rgb)[:2]
        x = cv2.resize(np.asarray(rgb), (c.input_size, c.input_size)).astype(np.float32) / 255.0
        x = (x - np.array([0.485, 0.456, 0.406], np.float32)) / np.array([0.229, 0.224, 0.225], np.float32)
        inp = self.session.get_inputs()[0].name
        out = np.asarray(self.session.run(None, {inp: x.transpose(2, 0, 1)[None]})[0], np.float32).squeeze()
        out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
        if c.inverse:
            out = np.where(out > 1e-6, 1.0 / np.maximum(out, 1e-6), 0.0)
        return (out * c.scale).astype(np.float32)


MESH_BACKENDS = {"embedded": (EmbeddedMeshBackend, EmbeddedMeshConfig), "image_to_3d": (ImageTo3DBackend, ImageTo3DConfig)}
DEPTH_BACKENDS = {"sensor": (SensorDepthBackend, SensorDepthConfig),
                  "monocular_depth": (MonocularDepthBackend, MonocularDepthConfig)}


def _make(registry: dict, kind: str, name: str, options: dict | None):
    if name not in registry:
        raise cfg.ConfigError(f"[reconstruction] {kind} = {name!r} is not valid: expected one of {sorted(registry)}")
    cls, conf = registry[name]
    return cls(cfg.build(conf, f"reconstruction.{kind}.{name}", dict(options or {})))


def make_mesh_backend(name: str = "embedded", options: dict | None = None):
    return _make(MESH_BACKENDS, "mesh_backend", name, options)


def make_depth_backend(name: str = "sensor", options: dict | None = None):
    return _make(DEPTH_BACKENDS, "depth_backend", name, options)
