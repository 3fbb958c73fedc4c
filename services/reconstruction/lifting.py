"""Inputs and lifting: one RGB-D frame -> per-object point clouds.

`ReconInputs` is what the reconstruction takes: an RGB image, a z-depth map in metres
(0, NaN or negative = missing; None for RGB-only input, which then needs a monocular
depth backend, see `meshes.DEPTH_BACKENDS`), pinhole intrinsics, optionally the
camera-to-world pose (OpenCV camera frame, as `resem3d.vision.geometry`) and optionally
an instance-label image (the `ground_truth` segmenter's input: 0 = background).

Lifting: the masks of the project's segmenter (`resem3d.vision.segmenters`) are turned
into a set of non-overlapping instance masks (`instance_masks`), then every mask's pixels
are back-projected (`geometry.backproject`) into points in the input frame (world frame
when a pose is given, camera frame otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from resem3d.vision import geometry
from resem3d.vision.geometry import Intrinsics
from resem3d.vision.segmenters import make_segmenter, masks_from_labels


@dataclass
class ReconInputs:
    """One frame to reconstruct.

    rgb: H x W x 3 uint8. depth: H x W float32 z-depth in metres (0/NaN = missing) or None.
    intrinsics: (fx, fy, cx, cy) in pixels (a tuple, a dict with those keys, or an
    `Intrinsics`). pose: 4x4 camera-to-world (T_world_camera, OpenCV camera axes) or None.
    labels: H x W int instance ids (0 = background), used by the `ground_truth` segmenter.
    names: optional {label id: object name} for the `ground_truth` segmenter's objects.
    """

    rgb: np.ndarray
    depth: np.ndarray | None
    intrinsics: object
    pose: np.ndarray | None = None
    labels: np.ndarray | None = None
    names: dict[int, str] = field(default_factory=dict)

    def camera(self) -> Intrinsics:
        """The intrinsics as `geometry.Intrinsics` (width/height from the image)."""
        h, w = np.shape(self.rgb)[:2]
        k = self.intrinsics
        if isinstance(k, Intrinsics):
            return Intrinsics(float(k.fx), float(k.fy), float(k.cx), float(k.cy), w, h)
        if isinstance(k, dict):
            try:
                vals = [k["fx"], k["fy"], k["cx"], k["cy"]]
            except KeyError as exc:
                raise ValueError(f"intrinsics dict lacks {exc.args[0]!r}: expected keys fx, fy, cx, cy") from None
        else:
            vals = list(np.asarray(k, dtype=float).reshape(-1))
            if len(vals) != 4:
                raise ValueError(f"intrinsics must be (fx, fy, cx, cy), got {len(vals)} values")
        return Intrinsics(*(float(v) for v in vals), w, h)

    def validate(self) -> "ReconInputs":
        """Check shapes, types and values; raise ValueError saying what is wrong. Returns self."""
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be H x W x 3, got shape {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8, got {rgb.dtype}")
        h, w = rgb.shape[:2]
        if h < 2 or w < 2:
            raise ValueError(f"rgb is {h} x {w}: too small")
        try:
            cam = self.camera()
        except (TypeError, ValueError) as exc:
            raise ValueError(f"intrinsics {self.intrinsics!r} are not valid: {exc}") from None
        vals = (cam.fx, cam.fy, cam.cx, cam.cy)
        if not all(np.isfinite(vals)):
            raise ValueError(f"intrinsics (fx, fy, cx, cy) = {vals} must be finite")
        if cam.fx <= 0 or cam.fy <= 0:
            raise ValueError(f"focal lengths fx = {cam.fx}, fy = {cam.fy} must be > 0")
        if self.depth is not None:
            d = np.asarray(self.depth)
            if d.shape != (h, w):
                raise ValueError(f"depth shape {d.shape} differs from the RGB image's {(h, w)}")
            if not np.issubdtype(d.dtype, np.floating):
                raise ValueError(f"depth must be float metres, got {d.dtype}")
            if not geometry.valid_depth(d).any():
                raise ValueError("depth has no valid pixel (all 0, NaN or negative)")
            if np.isinf(d).any():
                raise ValueError("depth contains infinite values")
        if self.pose is not None:
            T = np.asarray(self.pose, dtype=float)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise ValueError(f"pose must be a finite 4x4 matrix, got shape {T.shape}")
            R = T[:3, :3]
            if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0.99:
                raise ValueError("pose's rotation part is not a rotation matrix")
        if self.labels is not None:
            lab = np.asarray(self.labels)
            if lab.shape != (h, w):
                raise ValueError(f"labels shape {lab.shape} differs from the RGB image's {(h, w)}")
            if not np.issubdtype(lab.dtype, np.integer):
                raise ValueError(f"labels must be integer instance ids, got {lab.dtype}")
        return self


@dataclass
class LiftedObject:
    """One object's visible part: its mask, its points (input frame) and a name."""

    name: str
    mask: np.ndarray
    points: np.ndarray            # N x 3
    label: int = 0


def segment(inputs: ReconInputs, segmenter: str = "embedded", options: dict | None = None) -> tuple[np.ndarray, list[str]]:
    """Masks (N x H x W bool) and names from the chosen segmenter.

    `ground_truth` takes its masks from `inputs.labels` (one per non-zero id, named from
    `inputs.names` or `obj_<id>`); `embedded` runs the project's offline segmenter.
    """
    if segmenter == "ground_truth":
        if inputs.labels is None:
            raise ValueError("segmenter 'ground_truth' needs inputs.labels (H x W instance ids)")
        seg = make_segmenter("ground_truth", options)
        seg.update_labels(np.asarray(inputs.labels))
        masks = seg.segment(inputs.rgb)
        ids = [int(i) for i in np.unique(inputs.labels) if i != 0]
        names = [inputs.names.get(i, f"obj_{i}") for i in ids]
        return masks, names
    seg = make_segmenter(segmenter, options)
    masks = seg.segment(inputs.rgb, inputs.depth, inputs.camera())
    return masks, [f"obj_{k}" for k in range(len(masks))]


def instance_masks(masks: np.ndarray, *, min_pixels: int = 80, max_fraction: float = 0.5,
                   max_overlap: float = 0.3) -> list[int]:
    """Indices of a set of non-overlapping instance masks among multi-granularity ones.

    Masks smaller than `min_pixels` or larger than `max_fraction` of the image (background,
    floor) are dropped; the rest are taken largest first, each kept only if at most
    `max_overlap` of its pixels are already covered by kept masks (so a whole object wins
    over its parts). Returns indices into `masks`, largest first.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.size == 0:
        return []
    n, h, w = masks.shape
    areas = masks.reshape(n, -1).sum(1)
    order = [i for i in np.argsort(-areas, kind="stable") if min_pixels <= areas[i] <= max_fraction * h * w]
    covered = np.zeros((h, w), bool)
    keep = []
    for i in order:
        if (masks[i] & covered).sum() <= max_overlap * areas[i]:
            keep.append(int(i))
            covered |= masks[i]
    return keep


def lift_points(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None = None) -> np.ndarray:
    """H x W x 3 points in the input frame (world with a pose, camera otherwise); NaN without depth."""
    return geometry.backproject(np.asarray(depth, dtype=np.float32), intr,
                                None if pose is None else np.asarray(pose, float))


def lift_objects(points_hw: np.ndarray, masks: np.ndarray, names: list[str], *, erode: int = 1,
                 min_points: int = 30) -> list[LiftedObject]:
    """Per-mask point clouds (masks eroded by `erode` px so edge pixels mixing foreground
    and background depth are left out); masks with fewer than `min_points` valid points dropped."""
    import cv2

    out = []
    kernel = np.ones((3, 3), np.uint8)
    for k, m in enumerate(np.asarray(masks, dtype=bool)):
        mm = m
        if erode > 0:
            e = cv2.erode(m.astype(np.uint8), kernel, iterations=erode).astype(bool)
            if e.sum() >= min_points:
                mm = e
        pts = points_hw[mm]
        pts = pts[np.isfinite(pts).all(1)]
        if len(pts) >= min_points:
            out.append(LiftedObject(names[k], m, pts, k + 1))
    return out
