"""Gravity alignment: the scene frame is z-up with the floor (support plane) at z = 0.

Convention: **up = +z** in the reconstructed scene frame; gravity is (0, 0, -9.81).

Coarse (the scene): `fit_support_plane` fits the floor/table plane to the depth points by
RANSAC (the embedded default; the official code instead averages the up axes of
floor-like objects' PCA frames, which needs named objects). Several planes are found in
turn; among those holding at least `min_share` of the largest one's inliers and whose
normal is within `max_tilt_deg` of the prior up, the lowest is the support plane (a box
top seen large must not be taken for the floor). The prior up is the world +z when a
camera pose is given, else the camera's -y (image up); the normal is turned towards the
camera. `gravity_transform` is then the 4x4 T_scene_input: the smallest rotation taking
the plane normal to +z followed by a vertical shift putting the plane at z = 0 (with a
pose given and a level world floor at z = 0 this is close to the identity, so the scene
frame is the world frame).

Fine (each object): `object_up_rotation` aligns an object's most vertical principal axis
with +z by a rotation about the object's vertex centroid. The axes are those of the
minimum-volume oriented bounding box (trimesh) rather than the PCA of its corners that the
official code uses, because PCA axes are arbitrary for cube-like shapes (equal variances);
for box-like objects the two coincide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Plane:
    normal: np.ndarray        # unit, pointing up (towards the camera)
    offset: float             # plane: normal . p = offset
    inliers: int


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b (Rodrigues)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        return 2 * np.outer(perp, perp) - np.eye(3)      # 180° about a perpendicular axis
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = np.arctan2(s, c)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def ransac_plane(points: np.ndarray, *, threshold: float = 0.01, iterations: int = 300,
                 rng: np.random.Generator | None = None, prior_up=None, max_tilt_deg: float = 180.0) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(unit normal, offset, inlier mask) of the plane with most points within `threshold` m.

    Candidate planes whose normal is more than `max_tilt_deg` from ±`prior_up` are skipped.
    The winner is refined by least squares on its inliers. None with < 3 points.
    """
    pts = np.asarray(points, float)
    if len(pts) < 3:
        return None
    rng = rng or np.random.default_rng(0)
    idx = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    a = a[ok]
    if prior_up is not None and max_tilt_deg < 180:
        up = np.asarray(prior_up, float) / np.linalg.norm(prior_up)
        ok = np.abs(n @ up) >= np.cos(np.radians(max_tilt_deg))
        n, a = n[ok], a[ok]
    if len(n) == 0:
        return None
    d = (n * a).sum(1)
    sub = pts if len(pts) <= 5000 else pts[rng.choice(len(pts), 5000, replace=False)]
    counts = (np.abs(sub @ n.T - d) < threshold).sum(0)
    k = int(np.argmax(counts))
    inl = np.abs(pts @ n[k] - d[k]) < threshold
    q = pts[inl]
    centre = q.mean(0)
    _, vecs = np.linalg.eigh((q - centre).T @ (q - centre))
    normal = vecs[:, 0]
    if normal @ n[k] < 0:
        normal = -normal
    offset = float(normal @ centre)
    inl = np.abs(pts @ normal - offset) < threshold
    return normal, offset, inl


def fit_support_plane(points: np.ndarray, *, camera_centre=(0.0, 0.0, 0.0), prior_up=None,
                      threshold: float = 0.01, max_planes: int = 3, min_share: float = 0.3,
                      max_tilt_deg: float = 45.0, max_points: int = 30000, seed: int = 0) -> Plane:
    """The floor/support plane of the scene's points (input frame); see the module docstring.

    Raises ValueError when no plane with at least 50 inliers is found.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    rng = np.random.default_rng(seed)
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), max_points, replace=False)]
    cam = np.asarray(camera_centre, float)
    planes: list[Plane] = []
    rest = pts
    for _ in range(max_planes):
        if len(rest) < 50:
            break
        fit = ransac_plane(rest, threshold=threshold, rng=rng, prior_up=prior_up, max_tilt_deg=max_tilt_deg)
        if fit is None:
            break
        normal, offset, inl = fit
        if inl.sum() < 50:
            break
        if normal @ cam - offset < 0:         # turn the normal towards the camera
            normal, offset = -normal, -offset
        planes.append(Plane(normal, offset, int(inl.sum())))
        rest = rest[~inl]
    if not planes:
        raise ValueError("no support plane found in the depth points (fewer than 50 points on any plane)")
    best = max(p.inliers for p in planes)
    ref = planes[int(np.argmax([p.inliers for p in planes]))].normal
    cands = [p for p in planes if p.inliers >= min_share * best and abs(p.normal @ ref) > np.cos(np.radians(15))]
    # lowest along the common up: the plane whose offset along `ref` is smallest
    return min(cands, key=lambda p: p.offset * float(np.sign(p.normal @ ref)))


def gravity_transform(plane: Plane) -> np.ndarray:
    """T_scene_input: rotate the plane normal onto +z, then shift the plane to z = 0."""
    T = np.eye(4)
    T[:3, :3] = rotation_between(plane.normal, UP)
    T[2, 3] = -plane.offset
    return T


def estimate_gravity(points_hw: np.ndarray, pose: np.ndarray | None = None, *, use_pose_only: bool = False,
                     threshold: float = 0.01, seed: int = 0) -> tuple[np.ndarray, Plane]:
    """(T_scene_input, support plane) from the lifted depth points (H x W x 3 or N x 3).

    With a pose, the prior up is world +z and the camera centre is the pose's translation;
    `use_pose_only` then skips RANSAC's say on the direction (the plane is still fitted
    with its normal forced to +z, for its height). Without a pose the prior is camera -y.
    """
    pts = np.asarray(points_hw, float).reshape(-1, 3)
    if pose is not None:
        prior, cam = UP, np.asarray(pose, float)[:3, 3]
    else:
        prior, cam = np.array([0.0, -1.0, 0.0]), np.zeros(3)
    plane = fit_support_plane(pts, camera_centre=cam, prior_up=prior, threshold=threshold, seed=seed)
    if use_pose_only and pose is not None:
        pts_f = pts[np.isfinite(pts).all(1)]
        near = np.abs(pts_f @ plane.normal - plane.offset) < threshold
        plane = Plane(UP.copy(), float(np.median(pts_f[near, 2])), int(near.sum()))
    return gravity_transform(plane), plane


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return np.asarray(pts, float) @ T[:3, :3].T + T[:3, 3]


def object_up_rotation(vertices: np.ndarray, max_angle_deg: float = 45.0) -> np.ndarray:
    """4x4 rotation about the vertex centroid aligning the most vertical OBB axis with +z.

    Identity when that axis is already within 0.05° of +z, or further than
    `max_angle_deg` (then the box axes say nothing about up, e.g. a lying cylinder).
    """
    import trimesh

    v = np.asarray(vertices, float)
    to_origin, _ = trimesh.bounds.oriented_bounds(v)
    axes = to_origin[:3, :3]             # rows: the box axes in the input frame
    k = int(np.argmax(np.abs(axes @ UP)))
    a = axes[k] * np.sign(axes[k] @ UP)
    ang = np.degrees(np.arccos(np.clip(a @ UP, -1, 1)))
    T = np.eye(4)
    if ang < 0.05 or ang > max_angle_deg:
        return T
    R = rotation_between(a, UP)
    c = v.mean(0)
    T[:3, :3] = R
    T[:3, 3] = c - R @ c
    return T
