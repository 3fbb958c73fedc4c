"""Part-level constraint extraction: filter, cluster, label and draw (reference-facts §1.a, §1.b).

Pipeline (`extract_parts`): masks from a segmenter → area filter → containment
filter → DBSCAN on integer-truncated mask centroids → union per cluster → label
positions → numbered visual prompt → optional 3-D lift of every label.

Choices where the spec leaves one (all are parameters of `ExtractionParams`):
- DBSCAN's eps is `cluster_eps` (20 px) at `reference_width` (640 px) and scales
  linearly with the image width: eps = 20·W/640 (16 px at 512 px, 20 px at 640 px).
- Labels are numbered from `first_label` (0, as the official code's keys are
  the clustered mask indices), in the order of the sorted cluster labels (which is
  what iterating `set(labels)` gives in the official code: DBSCAN numbers clusters
  in the order it meets their first mask).
- `cluster_solo_ratio` (None = off, the official behaviour): masks larger than this share
  of the image (a table top) are kept as their own cluster, so that a part whose centroid
  falls within eps of the background's centroid is not merged into the background.
- `cluster_require_overlap` (on by default; off = the official behaviour): two masks join a
  cluster only when their centroids are within eps *and* they share a pixel. The official
  clustering also merges disjoint masks whose centroids coincide: a small part and the
  ring of surface around it (a toaster's lever and the face it sits on), whose union's
  label then lies off the part. Duplicate masks of one part (what the clustering is for)
  overlap, so they still merge.
- `snap_labels` (off by default, as in the official code) moves a label whose
  plain mean lies outside its mask to the nearest mask pixel (Euclidean distance
  transform); `ExtractedLabel.snap_px` records how far it moved.
- The markers: a white square of half-side `inner_offset` (12) with a black border
  up to `outer_offset` (14), the number in red (255, 20, 20) centred 2 px above the
  centre. OpenCV's Hershey font is scaled so a digit is about 0.72·font_size (25) tall
  (PIL's digit height at that size), shrunk when a long number would leave the square.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import sparse
from sklearn.cluster import DBSCAN   # imported here, not on the first request (about 1 s)

from resem3d.vision.geometry import Intrinsics, backproject, lift, plane_normal


@dataclass(kw_only=True)
class ExtractionParams:
    min_ratio: float = 1e-4          # filter_scale[1]
    max_ratio: float = 0.9           # filter_scale[0]
    overlap_other: float = 0.9
    overlap_self: float = 0.01
    contained_num: int = 2           # the official value; the seed writes 3
    cluster_eps: float = 20.0        # pixels at reference_width
    reference_width: int = 640
    min_samples: int = 1
    cluster_solo_ratio: float | None = None   # masks larger than this share of the image skip clustering
    cluster_require_overlap: bool = True      # merge only masks that overlap (False = the official DBSCAN)
    snap_labels: bool = False
    first_label: int = 0
    inner_offset: int = 12
    outer_offset: int = 14
    font_size: int = 25


def _flat(masks: np.ndarray) -> np.ndarray:
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise ValueError(f"masks must be N x H x W, got shape {masks.shape}")
    return masks.reshape(len(masks), -1).astype(bool)


def area_filter(masks: np.ndarray, min_ratio: float = 1e-4, max_ratio: float = 0.9) -> np.ndarray:
    """Indices of masks with A·min_ratio ≤ |m| ≤ A·max_ratio (masks exactly at a bound kept)."""
    flat = _flat(masks)
    area_img = flat.shape[1]
    areas = flat.sum(1)
    keep = (areas >= area_img * min_ratio) & (areas <= area_img * max_ratio)
    return np.nonzero(keep)[0]


def overlap_counts(masks: np.ndarray) -> np.ndarray:
    """N x N matrix of |m_i ∧ m_j| (exact integer counts, via a sparse product: the work
    grows with the pixels that several masks share, not with N² full images)."""
    flat = _flat(masks)
    rows, cols = np.nonzero(flat)
    m = sparse.csr_matrix((np.ones(len(rows), np.int32), (rows, cols)), shape=flat.shape)
    return np.asarray((m @ m.T).toarray(), dtype=np.int64)


def containment_counts(masks: np.ndarray, overlap_other: float = 0.9, overlap_self: float = 0.01) -> np.ndarray:
    """N_sub(m_i) = #{j ≠ i : |m_i∧m_j|/|m_j| ≥ overlap_other and |m_i∧m_j|/|m_i| ≥ overlap_self}."""
    if len(masks) == 0:
        return np.zeros(0, dtype=int)
    inter = overlap_counts(masks)
    areas = np.diag(inter).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio_j = inter / areas[None, :]          # share of m_j inside m_i
        ratio_i = inter / areas[:, None]          # share of m_i covered by m_j
    pair = (ratio_j >= overlap_other) & (ratio_i >= overlap_self)
    pair &= (areas[:, None] > 0) & (areas[None, :] > 0)
    np.fill_diagonal(pair, False)
    return pair.sum(1)


def containment_filter(masks: np.ndarray, overlap_other: float = 0.9, overlap_self: float = 0.01,
                       contained_num: int = 2) -> np.ndarray:
    """Indices of masks that contain fewer than `contained_num` other masks.

    Counted over the whole given set (the area-filtered one), so the result does not
    depend on the order of the masks.
    """
    return np.nonzero(containment_counts(masks, overlap_other, overlap_self) < contained_num)[0]


def mask_centroids(masks: np.ndarray) -> np.ndarray:
    """(int(mean x), int(mean y)) of each mask's pixels, N x 2 int (−1 for an empty mask)."""
    masks = np.asarray(masks, dtype=bool)
    out = np.full((len(masks), 2), -1, dtype=np.int64)
    if len(masks) == 0:
        return out
    h, w = masks.shape[1:]
    area = masks.sum(axis=(1, 2))
    sx = masks.sum(axis=1) @ np.arange(w, dtype=np.float64)      # Σ x over each mask's pixels
    sy = masks.sum(axis=2) @ np.arange(h, dtype=np.float64)
    ok = area > 0
    # exact integer sums, then the truncated mean (int() of the float mean as in the official code)
    out[ok, 0] = [int(v) for v in sx[ok] / area[ok]]
    out[ok, 1] = [int(v) for v in sy[ok] / area[ok]]
    return out


def cluster_eps_px(width: int, eps: float = 20.0, reference_width: int = 640) -> float:
    return eps * width / reference_width


def _overlap_clusters(cent: np.ndarray, masks: np.ndarray, eps_px: float) -> np.ndarray:
    """Connected components of "centroid distance ≤ eps and at least one shared pixel",
    numbered in order of their first mask (as DBSCAN with min_samples = 1 numbers them)."""
    from scipy.sparse.csgraph import connected_components

    d = np.linalg.norm(cent[:, None, :] - cent[None, :, :], axis=2)
    adj = (d <= eps_px) & (overlap_counts(masks) > 0)
    _n, comp = connected_components(sparse.csr_matrix(adj), directed=False)
    order: dict[int, int] = {}
    return np.array([order.setdefault(int(c), len(order)) for c in comp])


def cluster_masks(masks: np.ndarray, eps_px: float = 20.0, min_samples: int = 1,
                  solo_ratio: float | None = None, require_overlap: bool = False):
    """DBSCAN on integer-truncated centroids; returns (merged masks K x H x W, members per cluster).

    With min_samples = 1 every mask is a core point, so clusters are the connected
    components of the graph "centroid distance ≤ eps" (scikit-learn's neighbourhood
    includes the boundary). With `require_overlap` (min_samples must be 1) an edge also
    needs the two masks to share a pixel.
    """
    masks = np.asarray(masks, dtype=bool)
    if len(masks) == 0:
        return masks.copy(), []
    cent = mask_centroids(masks).astype(np.float64)
    if require_overlap and min_samples != 1:
        raise ValueError("require_overlap needs min_samples = 1")
    fit = (lambda c, m: _overlap_clusters(c, m, eps_px)) if require_overlap else \
        (lambda c, m: DBSCAN(eps=eps_px, min_samples=min_samples).fit(c).labels_)
    labels = fit(cent, masks)
    if solo_ratio is not None:
        big = masks.reshape(len(masks), -1).sum(1) > solo_ratio * masks[0].size
        if big.any():
            small = ~big
            labels = np.full(len(masks), -2)
            if small.any():
                labels[small] = fit(cent[small], masks[small])
            nxt = max(int(labels.max()), -1) + 1
            for i in np.nonzero(big)[0]:
                labels[i] = nxt
                nxt += 1
            # renumber in order of first appearance, as DBSCAN would
            order = {}
            for lab in labels.tolist():
                if lab != -1 and lab not in order:
                    order[lab] = len(order)
            labels = np.array([order.get(l, -1) if l != -1 else -1 for l in labels.tolist()])
    merged, members = [], []
    for lab in sorted(set(labels.tolist())):
        idx = np.nonzero(labels == lab)[0]
        if lab == -1:       # noise (only when min_samples > 1): each mask on its own
            for i in idx:
                merged.append(masks[i])
                members.append([int(i)])
            continue
        merged.append(np.logical_or.reduce(masks[idx], axis=0))
        members.append([int(i) for i in idx])
    return np.array(merged, dtype=bool), members


def label_position(mask: np.ndarray, snap: bool = False) -> tuple[tuple[int, int], float]:
    """(cx, cy) = (int(mean x), int(mean y)) of the mask; with `snap`, the nearest mask
    pixel when that mean lies outside the mask. Returns the position and the snap distance."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        raise ValueError("empty mask has no label position")
    cx, cy = int(xs.mean()), int(ys.mean())
    if not snap or mask[cy, cx]:
        return (cx, cy), 0.0
    k = int(np.argmin((xs - cx) ** 2 + (ys - cy) ** 2))
    return (int(xs[k]), int(ys[k])), float(np.hypot(xs[k] - cx, ys[k] - cy))


def _text_scale(text: str, font_size: int, max_width: int, thickness: int) -> float:
    scale = font_size * 0.72 / 22.0
    (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    if tw > max_width:
        scale *= max_width / tw
    return scale


def _hits(cands: np.ndarray, boxes: np.ndarray, gap: int) -> np.ndarray:
    """(C,) how many of `boxes` (B, 4) each candidate box (C, 4) overlaps (x0, y0, x1, y1; `gap` px apart)."""
    if len(boxes) == 0:
        return np.zeros(len(cands), int)
    c, b = cands[:, None, :], boxes[None, :, :]
    hit = (c[..., 0] < b[..., 2] + gap) & (b[..., 0] < c[..., 2] + gap) & \
          (c[..., 1] < b[..., 3] + gap) & (b[..., 1] < c[..., 3] + gap)
    return hit.sum(1)


def layout_labels(positions, size: tuple[int, int], half: int, *, gap: int = 2, max_rings: int = 12
                  ) -> list[tuple[int, int]]:
    """Where to draw each label's square (centres), so that none overlaps another, covers another
    label's anchor or leaves the image (`size` = (width, height), squares of side 2·half+1).

    A label stays on its anchor when that is free (moved inside the image when it is at an edge);
    otherwise it goes to the nearest free spot on rings of growing radius around its anchor
    (16 directions per ring, the ring spacing one square), the first labels placed first. When
    no ring up to `max_rings` has room, the least-overlapping candidate is taken.
    """
    w, h = size
    side = 2 * half + 1
    anchors = np.array([(int(x), int(y)) for x, y in positions], dtype=float).reshape(-1, 2)
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    radii = np.arange(1, max_rings + 1) * (side + gap)
    offsets = np.vstack([[0.0, 0.0], np.stack([np.outer(radii, np.cos(angles)).ravel(),
                                                np.outer(radii, np.sin(angles)).ravel()], 1)])
    lo, hi_x, hi_y = half, max(w - 1 - half, half), max(h - 1 - half, half)
    anchor_boxes = np.hstack([anchors - 1, anchors + 1])
    placed = np.zeros((0, 4))
    out: list[tuple[int, int]] = []
    for i, a in enumerate(anchors):
        c = np.round(a + offsets)
        c[:, 0] = np.clip(c[:, 0], lo, hi_x)
        c[:, 1] = np.clip(c[:, 1], lo, hi_y)
        boxes = np.hstack([c - half, c + half])
        bad = _hits(boxes, placed, gap) + _hits(boxes, np.delete(anchor_boxes, i, 0), 0)
        free = np.flatnonzero(bad == 0)
        k = int(free[0]) if len(free) else int(np.argmin(_hits(boxes, placed, gap)))
        placed = np.vstack([placed, boxes[k]])
        out.append((int(c[k, 0]), int(c[k, 1])))
    return out


def draw_numbered_prompt(rgb: np.ndarray, positions, numbers, *, inner_offset: int = 12,
                         outer_offset: int = 14, font_size: int = 25, avoid_overlap: bool = True) -> np.ndarray:
    """The part-level visual prompt: a numbered marker at each position (RGB uint8 copy).

    With `avoid_overlap` (the default; not in the official code, whose markers overlap when parts
    are close and are clipped at the image's edge) the markers are placed by `layout_labels`: a
    marker that had to move is joined to its position by a leader line ending in a dot.
    """
    img = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    h, w = img.shape[:2]
    anchors = [(int(x), int(y)) for x, y in positions]
    places = layout_labels(anchors, (w, h), outer_offset) if avoid_overlap else anchors
    for (ax, ay), (cx, cy) in zip(anchors, places):
        if abs(cx - ax) + abs(cy - ay) > outer_offset // 2:    # moved: a leader line to its anchor
            cv2.line(img, (ax, ay), (cx, cy), (0, 0, 0), 3, cv2.LINE_AA)
            cv2.line(img, (ax, ay), (cx, cy), (255, 255, 255), 1, cv2.LINE_AA)
            cv2.circle(img, (ax, ay), 4, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(img, (ax, ay), 2, (255, 255, 255), -1, cv2.LINE_AA)
    for (cx, cy), num in zip(places, numbers):
        cx, cy = int(cx), int(cy)
        cv2.rectangle(img, (cx - outer_offset, cy - outer_offset), (cx + outer_offset, cy + outer_offset),
                      (0, 0, 0), thickness=-1)
        cv2.rectangle(img, (cx - inner_offset, cy - inner_offset), (cx + inner_offset, cy + inner_offset),
                      (255, 255, 255), thickness=-1)
        text = str(num)
        scale = _text_scale(text, font_size, 2 * inner_offset - 2, 2)
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
        org = (cx - tw // 2, cy - 2 + th // 2)
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 20, 20), 2, cv2.LINE_AA)
    return img


BOX_PERCENTILE = 5.0     # per side: a mask's border pixels that see past the object do not widen its box
BOX_MIN_POINTS = 20


def points_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The world box (lo, hi) of a mask's 3-D points, each side at the BOX_PERCENTILE-th percentile per
    axis: a mask's border pixels that see past the object (the table or a wall behind it) would
    otherwise stretch it along the view by the depth of the background. None with fewer than
    BOX_MIN_POINTS finite points. Used by the controller to leave the objects a motion touches out of
    its scene field (`CostSpec.scene_exempt_box`)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < BOX_MIN_POINTS:
        return None
    lo, hi = np.percentile(pts, [BOX_PERCENTILE, 100.0 - BOX_PERCENTILE], axis=0)
    return lo, hi


@dataclass
class ExtractedLabel:
    number: int
    u: int
    v: int
    mask: np.ndarray                 # the merged (clustered) mask, H x W bool
    members: list[int]               # indices into the filtered masks
    area_px: int
    inside_mask: bool                # whether the plain mean lies on the mask
    snap_px: float = 0.0
    position: np.ndarray | None = None   # world point (NaN when no depth), when lifted
    normal: np.ndarray | None = None     # unit normal of the plane fitted to the mask's 3-D points (geometry.plane_normal)
    box: tuple[np.ndarray, np.ndarray] | None = None   # (lo, hi) world box of those points (`points_box`)


@dataclass
class PartExtraction:
    labels: list[ExtractedLabel]
    prompt: np.ndarray               # RGB uint8, the numbered image given to the MLLM
    n_masks: int
    n_area: int
    n_contained: int
    stages_ms: dict[str, float] = field(default_factory=dict)
    filtered_masks: np.ndarray | None = None

    def by_number(self, number: int) -> ExtractedLabel:
        for lab in self.labels:
            if lab.number == number:
                return lab
        raise KeyError(f"no label {number}; labels are {[l.number for l in self.labels]}")


def extract_parts(rgb: np.ndarray, masks: np.ndarray, params: ExtractionParams | None = None, *,
                  depth: np.ndarray | None = None, intrinsics: Intrinsics | None = None,
                  T_world_cam: np.ndarray | None = None) -> PartExtraction:
    """Run filter → cluster → label → prompt (→ lift when depth and intrinsics are given)."""
    p = params or ExtractionParams()
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be H x W x 3, got shape {rgb.shape}")
    h, w = rgb.shape[:2]
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[1:] != (h, w):
        raise ValueError(f"masks must be N x {h} x {w}, got shape {masks.shape}")
    if len(masks) == 0:
        raise ValueError("the segmenter returned no masks")
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    keep_a = area_filter(masks, p.min_ratio, p.max_ratio)
    area_ok = masks[keep_a]
    keep_c = containment_filter(area_ok, p.overlap_other, p.overlap_self, p.contained_num)
    filtered = area_ok[keep_c]
    stages["filter"] = (time.perf_counter() - t0) * 1e3
    if len(filtered) == 0:
        raise ValueError(f"no mask survived the filters ({len(masks)} masks, {len(keep_a)} after the area filter)")
    t0 = time.perf_counter()
    merged, members = cluster_masks(filtered, cluster_eps_px(w, p.cluster_eps, p.reference_width), p.min_samples,
                                    p.cluster_solo_ratio, p.cluster_require_overlap and p.min_samples == 1)
    labels = []
    for k, (m, mem) in enumerate(zip(merged, members)):
        (cx, cy), snap = label_position(m, p.snap_labels)
        raw_cx, raw_cy = (int(v) for v in mask_centroids(m[None])[0])
        labels.append(ExtractedLabel(p.first_label + k, cx, cy, m, mem, int(m.sum()),
                                     bool(m[raw_cy, raw_cx]), snap))
    stages["cluster"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    prompt = draw_numbered_prompt(rgb, [(l.u, l.v) for l in labels], [l.number for l in labels],
                                  inner_offset=p.inner_offset, outer_offset=p.outer_offset,
                                  font_size=p.font_size)
    stages["prompt"] = (time.perf_counter() - t0) * 1e3
    if depth is not None and intrinsics is not None:
        t0 = time.perf_counter()
        pts = lift(np.array([(l.u, l.v) for l in labels], dtype=float), depth, intrinsics, T_world_cam)
        cloud = backproject(depth, intrinsics, T_world_cam)
        eye = np.zeros(3) if T_world_cam is None else np.asarray(T_world_cam, dtype=float)[:3, 3]
        for l, pt in zip(labels, pts):
            l.position = pt
            l.normal = plane_normal(cloud[l.mask], eye)
            l.box = points_box(cloud[l.mask])
        stages["lift"] = (time.perf_counter() - t0) * 1e3
    return PartExtraction(labels, prompt, len(masks), len(keep_a), len(filtered), stages, filtered)
