"""Re-grounding a lost constraint point in a new frame (the paper's "self-correction").

When the tracker loses a point (occluded too long, or the object jumped), the point
is looked for again among the part-level labels of a fresh extraction: the label
most like the point's part, as it was last seen, wins, and the point is put at the
same place relative to that label's mask.

Similarity of a candidate mask to the reference (the part's mask and image when
the point was last tracked), a product of three terms, each in (0, 1]:
- colour: exp(−|c − c_ref|² / (2·colour_sigma²)), c = mean brightness-normalised RGB
  (shading-invariant, as the embedded segmenter's colour space) over the mask;
- size: exp(−(ln(area / area_ref))² / (2·size_sigma²));
- distance: exp(−d² / (2·(distance_sigma·W)²)), d = pixel distance between the mask's
  centroid and the reference centroid, W the image width (objects move, but not far).
Below `min_score` nothing is accepted. The point's new pixel keeps its bounding-box-
normalised position: u = left + (u_ref − left_ref)/width_ref · width (same for v),
snapped to the nearest mask pixel if that falls off the mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PartReference:
    mask: np.ndarray          # H x W bool
    uv: tuple[float, float]   # the point's pixel in that frame
    colour: np.ndarray        # (3,) chroma
    area: int
    centroid: np.ndarray      # (2,)
    bbox: tuple[int, int, int, int]   # left, top, width, height


def chroma(rgb: np.ndarray) -> np.ndarray:
    f = np.asarray(rgb, np.float32)
    return f / np.maximum(f.mean(-1, keepdims=True), 8.0)


def _bbox(mask) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def make_reference(rgb: np.ndarray, mask: np.ndarray, uv) -> PartReference:
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("reference mask is empty")
    ys, xs = np.nonzero(mask)
    return PartReference(mask, (float(uv[0]), float(uv[1])), chroma(rgb)[mask].mean(0), int(mask.sum()),
                         np.array([xs.mean(), ys.mean()]), _bbox(mask))


@dataclass
class Regrounding:
    uv: np.ndarray
    index: int                # index of the chosen candidate
    score: float
    scores: np.ndarray


def reground(ref: PartReference, rgb: np.ndarray, masks, *, colour_sigma: float = 0.12, size_sigma: float = 0.5,
             distance_sigma: float = 0.25, min_score: float = 0.2) -> Regrounding | None:
    """The candidate mask most like `ref` and the point's new pixel on it (None below min_score)."""
    if len(masks) == 0:
        return None
    h, w = np.shape(rgb)[:2]
    ch = chroma(rgb)
    scores = np.zeros(len(masks))
    for k, m in enumerate(masks):
        m = np.asarray(m, bool)
        area = int(m.sum())
        if area == 0:
            continue
        ys, xs = np.nonzero(m)
        dc = ch[m].mean(0) - ref.colour
        s_col = np.exp(-(dc @ dc) / (2 * colour_sigma ** 2))
        s_size = np.exp(-np.log(area / ref.area) ** 2 / (2 * size_sigma ** 2))
        d = np.hypot(xs.mean() - ref.centroid[0], ys.mean() - ref.centroid[1])
        s_dist = np.exp(-d ** 2 / (2 * (distance_sigma * w) ** 2))
        scores[k] = s_col * s_size * s_dist
    best = int(np.argmax(scores))
    if scores[best] < min_score:
        return None
    m = np.asarray(masks[best], bool)
    left, top, bw, bh = _bbox(m)
    rl, rt, rw, rh = ref.bbox
    u = left + (ref.uv[0] - rl) / rw * bw
    v = top + (ref.uv[1] - rt) / rh * bh
    ui, vi = int(round(min(max(u, 0), w - 1))), int(round(min(max(v, 0), h - 1)))
    if not m[vi, ui]:
        ys, xs = np.nonzero(m)
        k = int(np.argmin((xs - u) ** 2 + (ys - v) ** 2))
        u, v = float(xs[k]), float(ys[k])
    return Regrounding(np.array([u, v]), best, float(scores[best]), scores)
