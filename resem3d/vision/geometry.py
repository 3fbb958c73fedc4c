"""Camera geometry: poses, intrinsics and lifting pixels to 3-D world points.

Conventions (the same as `proto/sensors.proto`):
- The camera frame is OpenCV's: x right, y down, z forward along the optical axis.
- Pixel coordinates (u, v) are continuous with the centre of pixel column i at
  u = i (row j at v = j), so a pixel index lifts with p_cam = z·K⁻¹[u, v, 1]ᵀ.
- Poses are T_world_camera, 4x4 homogeneous; quaternions are scalar first (w, x, y, z).
- Depth is the z-depth in metres (float32); NaN, 0 or a negative value means "no depth".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from resem3d import rotations


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> "Intrinsics":
        """The intrinsics of the same camera at `factor` times the resolution."""
        return Intrinsics(self.fx * factor, self.fy * factor, (self.cx + 0.5) * factor - 0.5,
                          (self.cy + 0.5) * factor - 0.5, int(round(self.width * factor)),
                          int(round(self.height * factor)))

    @staticmethod
    def from_fov(width: int, height: int, fov_y_deg: float) -> "Intrinsics":
        f = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)
        return Intrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height)


def quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    return rotations.quat_to_matrix((w, x, y, z))

def matrix_to_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0."""
    return tuple(float(v) for v in rotations.matrix_to_quat(R))

def pose_matrix(position, quat_wxyz) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(*quat_wxyz)
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera of an OpenCV camera at `eye` looking at `target` (world z up)."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Boolean map of pixels that carry a depth (finite and > 0)."""
    d = np.asarray(depth)
    return np.isfinite(d) & (d > 0)


def backproject(depth: np.ndarray, intr: Intrinsics, T_world_cam: np.ndarray | None = None) -> np.ndarray:
    """H x W x 3 points (world frame when a pose is given, camera frame otherwise); NaN where no depth."""
    h, w = depth.shape
    z = np.where(valid_depth(depth), depth, np.nan).astype(np.float64)
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    pts = np.empty((h, w, 3))
    pts[..., 0] = (u - intr.cx) / intr.fx * z
    pts[..., 1] = (v - intr.cy) / intr.fy * z
    pts[..., 2] = z
    if T_world_cam is not None:
        pts = pts @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    return pts


def sample_depth(depth: np.ndarray, uv: np.ndarray, *, edge_tol: float = 0.02,
                 hole_radius: int = 4) -> np.ndarray:
    """Bilinear depth at continuous pixels `uv` (N x 2), robust to holes and depth edges.

    - The four neighbours (x0 = floor u, x1 = min(x0 + 1, W − 1), likewise for v) are
      weighted bilinearly; neighbours without depth are dropped and the weights renormalised.
    - When the valid neighbours differ by more than `edge_tol` metres (a depth edge), the
      depth of the nearest valid neighbour is taken instead of a blend of foreground and
      background (a blend would be a point in mid-air).
    - When none of the four has depth, the median of the valid depths in the
      (2·hole_radius + 1)² window around the pixel is taken; NaN when that window is empty too.
    Points outside the image give NaN.
    """
    depth = np.asarray(depth)           # indexed first, converted after: no full-image copy
    h, w = depth.shape
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64)).reshape(-1, 2)
    n = len(uv)
    out = np.full(n, np.nan)
    if n == 0:
        return out
    u, v = uv[:, 0], uv[:, 1]
    inside = np.isfinite(u) & np.isfinite(v) & (u >= -0.5) & (v >= -0.5) & (u <= w - 0.5) & (v <= h - 0.5)
    u = np.clip(np.where(inside, u, 0.0), 0.0, w - 1.0)
    v = np.clip(np.where(inside, v, 0.0), 0.0, h - 1.0)
    x0, y0 = np.floor(u).astype(int), np.floor(v).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    ax, ay = u - x0, v - y0
    ys = np.stack([y0, y0, y1, y1], 1)
    xs = np.stack([x0, x1, x0, x1], 1)
    wts = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], 1)
    d = depth[ys, xs].astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    wv = np.where(ok, wts, 0.0)
    dv = np.where(ok, d, np.nan)
    any_ok = ok.any(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.nanmax(np.where(ok, d, -np.inf), 1) - np.nanmin(np.where(ok, d, np.inf), 1)
        blend = (np.nan_to_num(dv) * wv).sum(1) / wv.sum(1)
    # nearest valid neighbour: the largest weight among the valid ones
    nearest = d[np.arange(n), np.argmax(np.where(ok, wts + 1e-9, -1.0), 1)]
    use_nearest = any_ok & ((spread > edge_tol) | (wv.sum(1) <= 1e-12))
    out = np.where(any_ok, np.where(use_nearest, nearest, blend), np.nan)
    for k in np.nonzero(inside & ~any_ok)[0]:       # a hole: median of the window around it
        ya, yb = max(0, y0[k] - hole_radius), min(h, y0[k] + hole_radius + 2)
        xa, xb = max(0, x0[k] - hole_radius), min(w, x0[k] + hole_radius + 2)
        win = depth[ya:yb, xa:xb].astype(np.float64)
        win = win[np.isfinite(win) & (win > 0)]
        if win.size:
            out[k] = float(np.median(win))
    out[~inside] = np.nan
    return out


def surface_depth(depth: np.ndarray, uv: np.ndarray, *, radius: int = 2, tol: float = 0.012,
                  min_pixels: int = 5) -> np.ndarray:
    """Depth at pixels `uv` (N x 2) with less noise than one pixel's: the median of the
    (2·radius + 1)² window's depths that lie within `tol` of `sample_depth`'s there (the same
    surface: a thin part's background stays out), and again within `tol` of that median;
    `sample_depth` where fewer than `min_pixels` qualify. On a plane the median is the centre's
    depth; with per-pixel noise σ its error is about 1.25·σ/√n instead of σ. The 5x5 window is
    6 mm wide at 0.75 m, inside a mug handle's 1 cm bar; 1.2 cm keeps the body behind it out."""
    depth = np.asarray(depth)
    h, w = depth.shape
    z0 = sample_depth(depth, uv)
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64)).reshape(-1, 2)
    out = z0.copy()
    for k, (u, v) in enumerate(uv):
        if not np.isfinite(z0[k]):
            continue
        x, y = int(round(u)), int(round(v))
        win = depth[max(0, y - radius):min(h, y + radius + 1), max(0, x - radius):min(w, x + radius + 1)]
        win = win.astype(np.float64)
        win = win[np.isfinite(win) & (win > 0)]
        same = win[np.abs(win - z0[k]) < tol]
        if same.size >= min_pixels:
            # again about that median: a band about the noisy centre pulls the median towards it
            again = win[np.abs(win - np.median(same)) < tol]
            out[k] = float(np.median(again if again.size >= min_pixels else same))
    return out


def lift(uv, depth: np.ndarray, intr: Intrinsics, T_world_cam: np.ndarray | None = None,
         *, interpolation: str = "bilinear", **kw) -> np.ndarray:
    """Pixels (N x 2, or one (u, v)) -> world points N x 3 (NaN rows where no depth).

    p_cam = z·K⁻¹[u, v, 1]ᵀ, p_world = T_world_cam·p_cam. `interpolation` "bilinear"
    uses `sample_depth` (the extraction's lift, [R] `_get_3d_point_bilinear`); "nearest"
    reads depth[int(v), int(u)] as the official refinement lift does; "surface" uses
    `surface_depth` (a window's median on the same surface: less noise).
    """
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    if interpolation == "bilinear":
        z = sample_depth(depth, uv, **kw)
    elif interpolation == "surface":
        z = surface_depth(depth, uv, **kw)
    elif interpolation == "nearest":
        h, w = depth.shape
        xi = np.clip(uv[:, 0].astype(int), 0, w - 1)
        yi = np.clip(uv[:, 1].astype(int), 0, h - 1)
        z = np.asarray(depth)[yi, xi].astype(np.float64)
        z = np.where(valid_depth(z), z, np.nan)
    else:
        raise ValueError(f"interpolation {interpolation!r}: expected 'bilinear', 'nearest' or 'surface'")
    p = np.stack([(uv[:, 0] - intr.cx) / intr.fx * z, (uv[:, 1] - intr.cy) / intr.fy * z, z], axis=1)
    if T_world_cam is not None:
        p = p @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    return p


def plane_normal(points: np.ndarray, towards: np.ndarray | None = None, *, max_points: int = 4000,
                 min_points: int = 20) -> np.ndarray | None:
    """Unit normal of the least-squares plane through `points` (N x 3; the eigenvector of
    the smallest eigenvalue of their scatter), turned towards `towards` (the camera). None
    with fewer than `min_points` finite points. On a curved part it is the normal of the
    plane that fits it best; callers use it where the part is flat (a drawer's front)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < min_points:
        return None
    if len(pts) > max_points:    # evenly spaced subsample: deterministic
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    centre = pts.mean(axis=0)
    q = pts - centre
    _, vecs = np.linalg.eigh(q.T @ q)
    n = vecs[:, 0]
    if towards is not None and float(n @ (np.asarray(towards, dtype=float) - centre)) < 0:
        n = -n
    return n / np.linalg.norm(n)


def project(points_world: np.ndarray, intr: Intrinsics, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points N x 3 -> (pixels N x 2, z-depth N)."""
    T_cw = np.linalg.inv(T_world_cam)
    pc = np.atleast_2d(points_world) @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    uv = np.stack([intr.fx * pc[:, 0] / z + intr.cx, intr.fy * pc[:, 1] / z + intr.cy], axis=1)
    return uv, z
