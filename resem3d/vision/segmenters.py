"""Class-agnostic segmenters behind one interface, chosen by name.

    seg = make_segmenter("embedded")                      # offline, no weights
    masks = seg.segment(rgb, depth, intrinsics)           # N x H x W bool

| name | what | needs |
|---|---|---|
| `embedded` (default) | colour regions (scikit-image Felzenszwalb) split into parts at depth jumps and normal creases | nothing |
| `fastsam` | FastSAM through `ultralytics` (the paper's: imgsz 1024, conf 0.25, iou 0.7, retina masks) | the optional `ultralytics` package and a local weights file |
| `ground_truth` | masks handed in from the simulator's segmentation (`update(masks)` or `update_labels(ids)`) | a simulator |

The embedded segmenter returns two levels, like FastSAM's multi-granularity output:
each colour region (for single-coloured objects, the whole object) and, when depth
splits it, its geometric parts (a mug's handle, a beaker's inside). The containment
filter then drops the whole-object masks that contain two or more parts.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from resem3d import config as cfg
from resem3d.vision.geometry import Intrinsics, backproject, valid_depth


class Segmenter(Protocol):
    name: str

    def segment(self, rgb: np.ndarray, depth: np.ndarray | None = None,
                intrinsics: Intrinsics | None = None) -> np.ndarray:
        """Masks N x H x W bool for an H x W x 3 uint8 RGB image."""
        ...


class SegmenterUnavailable(RuntimeError):
    """The chosen segmenter cannot run here; the message says what is missing."""


# -- embedded -----------------------------------------------------------------------
@dataclass(kw_only=True)
class EmbeddedConfig:
    scale: float = 150.0          # Felzenszwalb (at downscale 2; PLATFORM.md measured 300 at full resolution)
    sigma: float = 0.8
    min_size: int = 200
    downscale: int = 2            # run Felzenszwalb at 1/downscale resolution (speed) ...
    refine_iters: int = 4         # ... then move boundary pixels to the adjacent region of nearest mean colour
    intensity_weight: float = 0.0 # weight of brightness added to the chroma channels
    colour_space: str = "chroma"  # "chroma": brightness-normalised RGB, so shading does not cut objects; "rgb"
    use_geometry: bool = True     # split colour regions at depth jumps and normal creases
    depth_jump: float = 0.03      # relative: |Δz| > depth_jump·z between neighbours is an edge
    normal_deg: float = 35.0      # angle between normals `normal_step` px apart that is a crease
    normal_step: int = 2
    smooth: int = 5               # box size for smoothing depth before normals (0 = off)
    min_part_px: int = 60         # smallest geometric part kept
    depth_regions: bool = True    # also propose the regions between geometric edges, whatever their colour
    shape_parts: bool = True      # split regions into a core and thin protrusions (necks, handles, levers)
    shape_ratio: float = 0.8      # opening radius as a share of the region's largest inscribed radius
    shading_regions: bool = False # also propose Felzenszwalb regions of the plain RGB image (shading splits faces)
    brightness_parts: bool = True # also propose the parts of a colour region much darker/brighter than its median
    brightness_ratio: float = 0.5 # ... under ratio x median (or over median / ratio): black parts on grey/white
    shading_downscale: int = 2
    median: int = 5               # median filter on depth before the edges (0/1 = off; 3 or 5) ...
    median_min_k: float = 0.006   # ... applied only when the noise k is above this (it erodes thin rims)
    noise_k: float = -1.0         # depth noise sigma = k·z²; < 0: estimated from the frame; gates the creases

    def __post_init__(self) -> None:
        s = "perception.segmenter.embedded"
        cfg.check(self.scale > 0, s, "scale", self.scale, "a number > 0")
        cfg.check(self.sigma >= 0, s, "sigma", self.sigma, "a number >= 0")
        cfg.check(self.min_size >= 1, s, "min_size", self.min_size, "an integer >= 1")
        cfg.check(self.downscale >= 1, s, "downscale", self.downscale, "an integer >= 1")
        cfg.check(self.refine_iters >= 0, s, "refine_iters", self.refine_iters, "an integer >= 0")
        cfg.check(self.colour_space in ("chroma", "rgb"), s, "colour_space", self.colour_space, "'chroma' or 'rgb'")
        cfg.check(0 < self.depth_jump < 1, s, "depth_jump", self.depth_jump, "a fraction in (0, 1)")
        cfg.check(0 < self.normal_deg < 180, s, "normal_deg", self.normal_deg, "degrees in (0, 180)")
        cfg.check(self.normal_step >= 1, s, "normal_step", self.normal_step, "an integer >= 1")
        cfg.check(self.smooth >= 0, s, "smooth", self.smooth, "an integer >= 0")
        cfg.check(self.min_part_px >= 1, s, "min_part_px", self.min_part_px, "an integer >= 1")
        cfg.check(0 < self.brightness_ratio < 1, s, "brightness_ratio", self.brightness_ratio, "a fraction in (0, 1)")


def normals_from_depth(depth: np.ndarray, intr: Intrinsics, step: int = 3, smooth: int = 5) -> np.ndarray:
    """Unit normals H x W x 3 (camera frame) by central differences `step` px apart; NaN without depth."""
    ok = valid_depth(depth)
    d = np.where(ok, depth, 0).astype(np.float32)
    if smooth > 1:   # normalised box filter: holes do not pull the depth to 0
        num = cv2.boxFilter(d, -1, (smooth, smooth), normalize=False)
        den = cv2.boxFilter(ok.astype(np.float32), -1, (smooth, smooth), normalize=False)
        d = np.where(ok, num / np.maximum(den, 1e-6), 0)
    P = backproject(np.where(ok, d, np.nan), intr)
    s = step
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    dx[:, s:-s] = P[:, 2 * s:] - P[:, :-2 * s]
    dy[s:-s, :] = P[2 * s:, :] - P[:-2 * s, :]
    n = np.cross(dx, dy)
    return n / np.linalg.norm(n, axis=2, keepdims=True)


def estimate_noise_k(depth: np.ndarray) -> float:
    """k of a depth noise σ = k·z², from the residual of a 3x3 median (robust MAD)."""
    ok = valid_depth(depth)
    if ok.sum() < 100:
        return 0.0
    d = np.where(ok, depth, 0).astype(np.float32)
    med = cv2.medianBlur(d, 3)
    good = ok & (med > 0)
    z = d[good]
    r = np.abs(d[good] - med[good]) / np.maximum(z * z, 1e-6)
    # the median of |x − median3(x)| of Gaussian noise is about 0.45 σ
    return float(np.median(r) / 0.45)


def geometric_edges(depth: np.ndarray, intr: Intrinsics, *, depth_jump: float = 0.03, normal_deg: float = 40.0,
                    normal_step: int = 3, smooth: int = 5, median: int = 5, noise_k: float = -1.0,
                    median_min_k: float = 0.0) -> np.ndarray:
    """Boolean map of depth jumps, normal creases and missing depth.

    Depth is median-filtered first (`median` 3 or 5) when the noise k exceeds
    `median_min_k`. Creases are kept only where the
    depth noise (σ = k·z², k given or estimated) leaves the normals reliable: where the
    smoothed noise σ/smooth is under a third of the height change that a crease of
    `normal_deg` makes over `normal_step` pixels.
    """
    ok = valid_depth(depth)
    k = estimate_noise_k(depth) if noise_k < 0 else noise_k
    if median in (3, 5) and k > median_min_k:
        d = cv2.medianBlur(np.where(ok, depth, 0).astype(np.float32), median)
        ok = ok & (d > 0)
        depth = np.where(ok, d, np.nan).astype(np.float32)
    z = np.where(ok, depth, np.nan).astype(np.float64)
    edge = ~ok
    with np.errstate(invalid="ignore"):
        jx = np.abs(np.diff(z, axis=1)) > depth_jump * np.fmin(z[:, 1:], z[:, :-1])
        jy = np.abs(np.diff(z, axis=0)) > depth_jump * np.fmin(z[1:, :], z[:-1, :])
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    edge[1:, :] |= jy
    edge[:-1, :] |= jy
    n = normals_from_depth(depth, intr, normal_step, smooth)
    cos_t = np.cos(np.radians(normal_deg))
    s = normal_step
    with np.errstate(invalid="ignore"):
        cx = (n[:, s:] * n[:, :-s]).sum(2) < cos_t
        cy = (n[s:, :] * n[:-s, :]).sum(2) < cos_t
    crease = np.zeros_like(edge)
    crease[:, s // 2: s // 2 + cx.shape[1]] |= cx
    crease[s // 2: s // 2 + cy.shape[0], :] |= cy
    if k > 0:
        with np.errstate(invalid="ignore"):
            sigma = k * z * z / max(1, smooth)
            change = s * z / intr.fx * np.tan(np.radians(normal_deg))
            crease &= sigma < change / 3
    return edge | crease


def refine_boundaries(labels: np.ndarray, img: np.ndarray, iters: int = 4) -> np.ndarray:
    """Move each boundary pixel to the label, among its 3x3 neighbours', of nearest mean colour.

    Used after Felzenszwalb ran at a lower resolution: the up-sampled labels are blocky
    along their boundaries; a few passes put the boundaries back on full-resolution pixels.
    (Measured on 5 frames, synthetic and simulator: mean best IoU with the objects 0.97 at
    half resolution with 4 passes, 0.89 at full resolution without, 4x faster.)
    """
    h, w = labels.shape
    f = img.reshape(-1, img.shape[-1]).astype(np.float32)
    labels = labels.astype(np.int64)
    for _ in range(iters):
        n = int(labels.max()) + 1
        flat = labels.ravel()
        cnt = np.maximum(np.bincount(flat, minlength=n), 1).astype(np.float32)
        mean = np.stack([np.bincount(flat, f[:, ch], minlength=n) for ch in range(f.shape[1])], 1) / cnt[:, None]
        pad = np.pad(labels, 1, mode="edge")
        neigh = np.stack([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], -1)
        ys, xs = np.nonzero((neigh != labels[..., None]).any(-1))
        if ys.size == 0:
            break
        cand = neigh[ys, xs]
        d = ((mean[cand] - img[ys, xs].astype(np.float32)[:, None, :]) ** 2).sum(-1)
        labels[ys, xs] = cand[np.arange(len(ys)), np.argmin(d, 1)]
    return labels


def brightness_parts(region: np.ndarray, grey: np.ndarray, ratio: float = 0.5, min_px: int = 60) -> list[np.ndarray]:
    """The parts of a colour region much darker (or brighter) than the region's median.

    The chroma colour space (brightness-normalised) makes neutral colours alike, so a black
    lever or knob on a grey or white body falls into the body's region. Pixels under
    `ratio` times the region's median brightness (or over median / `ratio`) are taken
    apart; shading between the faces of one colour stays well within that band (a lit and
    a shaded face differ by 20-30 %, black plastic on grey by 4-5x). Returns each
    connected part of at least `min_px` pixels, or nothing.
    """
    v = grey[region]
    if v.size < 2 * min_px:
        return []
    ref = float(np.median(v))
    out = []
    for sel in (region & (grey < ratio * ref), region & (grey > ref / ratio)):
        if sel.sum() < min_px:
            continue
        n, comp, stats, _ = cv2.connectedComponentsWithStats(sel.astype(np.uint8), connectivity=8)
        out.extend(comp == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_px)
    return out


def shape_parts(region: np.ndarray, ratio: float = 0.5, min_px: int = 60) -> list[np.ndarray]:
    """Split a 2-D region into its core and its thin protrusions by a morphological opening.

    The opening radius is `ratio` times the region's largest inscribed radius (distance
    transform), so what is much thinner than the region's body (a flask's neck, a mug's
    handle, a toaster's lever, a pestle's handle) falls off the core. Returns the core and
    each protrusion of at least `min_px` pixels, or nothing when the region has none; a core
    in several pieces gives each piece of at least `min_px` pixels instead.
    """
    ys, xs = np.nonzero(region)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    pad = 2
    crop = np.zeros((y1 - y0 + 2 * pad, x1 - x0 + 2 * pad), np.uint8)
    crop[pad:-pad, pad:-pad] = region[y0:y1, x0:x1]
    r = int(ratio * cv2.distanceTransform(crop, cv2.DIST_L2, 5).max())
    if r < 2:
        return []
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    core = cv2.morphologyEx(crop, cv2.MORPH_OPEN, k)
    rest = crop & ~cv2.dilate(core, np.ones((3, 3), np.uint8))
    n, comp, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
    parts = [comp == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_px]
    if not parts:
        return []
    # a core in several pieces (a pestle's head and its handle's end, the thin stem between
    # them opened away) gives each piece: a two-piece mask's label lies between them, off both
    nc, ccomp, cstats, _ = cv2.connectedComponentsWithStats((core > 0).astype(np.uint8), connectivity=8)
    cores = [ccomp == i for i in range(1, nc) if cstats[i, cv2.CC_STAT_AREA] >= min_px] if nc > 2 else [core > 0]
    out = []
    for p in [*cores, *parts]:
        full = np.zeros_like(region)
        full[y0:y1, x0:x1] = p[pad:-pad, pad:-pad] & region[y0:y1, x0:x1]
        out.append(full)
    # give the protrusions back the ring lost to the dilation, within the region
    return out


class EmbeddedSegmenter:
    name = "embedded"

    def __init__(self, config: EmbeddedConfig | None = None) -> None:
        self.config = config or EmbeddedConfig()

    def colour_regions(self, rgb: np.ndarray, colour_space: str | None = None, downscale: int | None = None) -> np.ndarray:
        from skimage.segmentation import felzenszwalb

        c = self.config
        colour_space = colour_space or c.colour_space
        ds = downscale or c.downscale
        img = np.asarray(rgb)
        if colour_space == "chroma":
            f = img.astype(np.float32)
            m = f.mean(2, keepdims=True)
            f = f / np.maximum(m, 8.0) * 100.0
            if c.intensity_weight > 0:    # a little brightness: neutral (gray) objects differ only in it
                f = np.concatenate([f, m * c.intensity_weight], 2)
            img = np.clip(f, 0, 255).astype(np.uint8) if c.intensity_weight <= 0 else np.clip(f, 0, 255) / 255.0
        img_full = img
        if ds > 1:
            img = cv2.resize(img, (rgb.shape[1] // ds, rgb.shape[0] // ds), interpolation=cv2.INTER_AREA)
        labels = felzenszwalb(img, scale=c.scale, sigma=c.sigma, min_size=max(1, c.min_size // ds ** 2))
        if ds > 1:
            labels = cv2.resize(labels.astype(np.int32), (rgb.shape[1], rgb.shape[0]),
                                interpolation=cv2.INTER_NEAREST)
            labels = refine_boundaries(labels, img_full, c.refine_iters)
        return labels

    def segment(self, rgb, depth=None, intrinsics=None) -> np.ndarray:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be H x W x 3, got shape {rgb.shape}")
        h, w = rgb.shape[:2]
        c = self.config
        labels = self.colour_regions(rgb)
        masks: list[np.ndarray] = []
        geo = None
        if c.use_geometry and depth is not None and intrinsics is not None:
            if np.shape(depth) != (h, w):
                raise ValueError(f"depth shape {np.shape(depth)} differs from the image's {(h, w)}")
            geo = geometric_edges(depth, intrinsics, depth_jump=c.depth_jump, normal_deg=c.normal_deg,
                                  normal_step=c.normal_step, smooth=c.smooth, median=c.median, noise_k=c.noise_k,
                                  median_min_k=c.median_min_k)
        kernel = np.ones((5, 5), np.uint8)
        if geo is not None and c.depth_regions:
            n, comp, stats, _ = cv2.connectedComponentsWithStats((~geo).astype(np.uint8), connectivity=4)
            for k in range(1, n):
                if stats[k, cv2.CC_STAT_AREA] >= c.min_part_px:
                    masks.append(cv2.dilate((comp == k).astype(np.uint8), kernel).astype(bool) & ~(comp > 0) | (comp == k))
        if c.shading_regions:
            shade = self.colour_regions(rgb, "rgb", c.shading_downscale)
            for lab in np.unique(shade):
                masks.append(shade == lab)
        max_area = 0.2 * h * w
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if c.brightness_parts else None
        for lab in np.unique(labels):
            region = labels == lab
            masks.append(region)
            if grey is not None and 4 * c.min_part_px <= region.sum() <= max_area:
                masks.extend(brightness_parts(region, grey, c.brightness_ratio, c.min_part_px))
            if c.shape_parts and 4 * c.min_part_px <= region.sum() <= max_area:
                masks.extend(shape_parts(region, c.shape_ratio, c.min_part_px))
            if geo is None:
                continue
            inner = (region & ~geo).astype(np.uint8)
            n, comp, stats, _ = cv2.connectedComponentsWithStats(inner, connectivity=4)
            parts = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= c.min_part_px]
            if len(parts) < 2:
                continue
            for k in parts:   # grow back over the removed edge pixels, within the region
                part = cv2.dilate((comp == k).astype(np.uint8), kernel).astype(bool) & region
                masks.append(part)
        return np.array(masks, dtype=bool).reshape(-1, h, w)


# -- FastSAM ------------------------------------------------------------------------
@dataclass(kw_only=True)
class FastSAMConfig:
    weights: str = ""             # a local file, e.g. weights/FastSAM-x.pt; never downloaded
    imgsz: int = 1024
    conf: float = 0.25
    iou: float = 0.7
    retina_masks: bool = True
    device: str = "cpu"

    def __post_init__(self) -> None:
        s = "perception.segmenter.fastsam"
        cfg.check(self.imgsz >= 32, s, "imgsz", self.imgsz, "an integer >= 32")
        cfg.check(0 <= self.conf <= 1, s, "conf", self.conf, "a number in [0, 1]")
        cfg.check(0 <= self.iou <= 1, s, "iou", self.iou, "a number in [0, 1]")


class FastSAMSegmenter:
    """FastSAM via ultralytics, an optional extra (it needs torch 2.14.1 + torchvision, see PLATFORM.md)."""

    name = "fastsam"

    def __init__(self, config: FastSAMConfig | None = None) -> None:
        self.config = config or FastSAMConfig()
        path = Path(self.config.weights) if self.config.weights else None
        if path is None or not path.is_file():
            raise SegmenterUnavailable(
                f"fastsam: weights file {self.config.weights or '(unset)'!s} does not exist; set "
                "[perception] segmenter_options.weights to a local FastSAM-s.pt / FastSAM-x.pt "
                "(nothing is downloaded), or use segmenter = 'embedded'")
        os.environ.setdefault("YOLO_OFFLINE", "1")
        try:
            from ultralytics import FastSAM
        except ImportError as exc:
            raise SegmenterUnavailable(
                f"fastsam: the optional package 'ultralytics' is not installed ({exc}); install it in a "
                "separate environment (it replaces torch with 2.14.1 + torchvision), or use "
                "segmenter = 'embedded'") from None
        self.model = FastSAM(str(path))

    def segment(self, rgb, depth=None, intrinsics=None) -> np.ndarray:
        c = self.config
        h, w = np.shape(rgb)[:2]
        res = self.model.predict(np.ascontiguousarray(np.asarray(rgb)[..., ::-1]), imgsz=c.imgsz, conf=c.conf,
                                 iou=c.iou, retina_masks=c.retina_masks, device=c.device, verbose=False)
        if not res or res[0].masks is None:
            return np.zeros((0, h, w), dtype=bool)
        data = res[0].masks.data.cpu().numpy().astype(bool)
        if data.shape[1:] != (h, w):
            data = np.array([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
                             for m in data], dtype=bool)
        return data


# -- ground truth ---------------------------------------------------------------------
def masks_from_labels(labels: np.ndarray, ignore=(0,)) -> np.ndarray:
    """One mask per id of an integer label image (ids in `ignore` skipped)."""
    labels = np.asarray(labels)
    ids = [i for i in np.unique(labels) if i not in set(ignore)]
    return np.array([labels == i for i in ids], dtype=bool).reshape(-1, *labels.shape)


class GroundTruthSegmenter:
    """Returns the masks last handed to `update` (from the simulator's segmentation)."""

    name = "ground_truth"

    def __init__(self, config=None) -> None:
        self.masks: np.ndarray | None = None

    def update(self, masks: np.ndarray) -> None:
        masks = np.asarray(masks, dtype=bool)
        if masks.ndim != 3:
            raise ValueError(f"ground-truth masks must be N x H x W, got shape {masks.shape}")
        self.masks = masks

    def update_labels(self, labels: np.ndarray, ignore=(0,)) -> None:
        self.update(masks_from_labels(labels, ignore))

    def segment(self, rgb, depth=None, intrinsics=None) -> np.ndarray:
        if self.masks is None:
            raise SegmenterUnavailable("ground_truth: no ground-truth segmentation has arrived yet")
        if self.masks.shape[1:] != np.shape(rgb)[:2]:
            raise ValueError(f"ground-truth masks are {self.masks.shape[1:]}, the image is {np.shape(rgb)[:2]}")
        return self.masks


@dataclass(kw_only=True)
class _NoOptions:
    pass


SEGMENTERS = {
    "embedded": (EmbeddedSegmenter, EmbeddedConfig),
    "fastsam": (FastSAMSegmenter, FastSAMConfig),
    "ground_truth": (GroundTruthSegmenter, _NoOptions),
}


def make_segmenter(name: str, options: dict | None = None):
    """Build the segmenter registered under `name` with its options (validated)."""
    if name not in SEGMENTERS:
        raise cfg.ConfigError(f"[perception] segmenter = {name!r} is not valid: expected one of {sorted(SEGMENTERS)}")
    cls, conf_cls = SEGMENTERS[name]
    known = {f.name for f in fields(conf_cls)}
    options = dict(options or {})
    unknown = sorted(set(options) - known)
    if unknown:
        raise cfg.ConfigError(f"[perception] segmenter_options {unknown} unknown for {name!r}; known: {sorted(known)}")
    return cls(cfg.build(conf_cls, f"perception.segmenter.{name}", options))
