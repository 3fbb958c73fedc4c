"""An oracle that answers the two vision questions from simulator ground truth.

It answers only what an MLLM is asked (benchmarks.md): *which numbered label*
covers the named part, and *which grid label(s)* cover the named region. It
never gives a 3-D position, a mask or a pose: the reasoner still lifts the
chosen labels through perception.

Ground truth is a `GroundTruth` source of boolean image masks for
(object, part, region) on a frame. Part ``""`` is the whole object.

* extraction: an MLLM sees where each number is drawn, so the candidates are
  the labels drawn on the part (position inside the ground-truth part mask,
  dilated by `position_slack_px`); among them the one whose merged mask has the
  highest IoU with the part. If no number is drawn on the part, the label of
  highest IoU, if that IoU is at least `min_iou` (a mask that covers the part
  but is drawn just off it). Otherwise ``[]``: the program reports a
  segmentation failure (no candidate mask covers the part). Without label
  masks: the label drawn on the part nearest its centroid. For an opening
  (a positional query) the other labels that lie mostly on the part follow
  the best one, so the rim is found on the whole object; so they do for a geometric
  query (a tool's end), so that the end is found on the whole tool.
* refinement: the refined point is the centroid of the chosen cell's part
  pixels, so the cells whose centroid (mapped back through the request's
  affine map) lies on the ground-truth region come first; among them, and
  otherwise, the cell whose square overlaps the region most (ties: the centroid
  nearest the region's centroid). No overlap: the cell whose image-space centroid is nearest the
  region (the best guess an MLLM would make), unless even that lies more than `max_region_gap_px`
  from the region: then no label (the part's mask missed the region, say a dropper's glass tip
  that the segmenter merged into the table; seed 101 grounded the tip on the bulb, 9 cm off, and
  the program went on to "succeed"), and the grounding fails as a refinement.

Planning questions (the seven modules) go to `planner` (the template planner
by default), because the oracle knows the scene, not the plan.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np

from resem3d.reasoner.mllm.base import MLLM, MLLMError, Request, check_answer


class GroundTruth(Protocol):
    def mask(self, frame_id: str, object: str, part: str = "", region: str = "") -> np.ndarray | None:
        """Boolean (H, W) image mask of the object / part / region, or None if unknown."""


class MaskGroundTruth:
    """Ground truth from a dict {(object, part, region): mask} (all frames alike),
    with an optional name map (e.g. the vocabulary's aliases)."""

    def __init__(self, masks: dict[tuple[str, str, str], np.ndarray],
                 alias: Callable[[str], str] | None = None) -> None:
        self.alias = alias or (lambda s: s)
        self.masks = {tuple(self.alias(x) for x in k): np.asarray(v, dtype=bool) for k, v in masks.items()}

    def mask(self, frame_id: str, object: str, part: str = "", region: str = "") -> np.ndarray | None:
        key = (self.alias(object), self.alias(part), self.alias(region))
        return self.masks.get(key)


def _lookup(gt: GroundTruth, frame_id: str, obj: str, part: str, region: str) -> np.ndarray | None:
    """Most specific mask first: region of part, region of object, part, object."""
    candidates = []
    if region:
        candidates += [(part, region), ("", region)]
    candidates += [(part, ""), ("", "")] if part else [("", "")]
    for p, r in candidates:
        m = gt.mask(frame_id, obj, p, r)
        if m is not None and np.any(m):
            return np.asarray(m, dtype=bool)
    return None


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Binary dilation by a (2r+1)^2 square (numpy only)."""
    if r <= 0:
        return mask
    out = mask.copy()
    h, w = mask.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
            xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
            out[yd, xd] |= mask[ys, xs]
    return out


class OracleBackend:
    name = "oracle"

    def __init__(self, ground_truth: GroundTruth, planner: MLLM | None = None, *,
                 position_slack_px: int = 3, min_iou: float = 0.2, more_inside: float = 0.6,
                 max_region_gap_px: float = 24.0) -> None:
        self.gt = ground_truth
        self.max_region_gap_px = max_region_gap_px
        self.position_slack_px = position_slack_px
        self.min_iou = min_iou
        self.more_inside = more_inside
        if planner is None:
            from resem3d.reasoner.planner import TemplateBackend

            planner = TemplateBackend()
        self.planner = planner
        self.answers = 0

    def ask(self, request: Request) -> dict[str, Any]:
        if request.kind == "extract":
            answer = self._extract(request)
        elif request.kind == "refine":
            answer = self._refine(request)
        else:
            return self.planner.ask(request)
        self.answers += 1
        return check_answer(request, answer)

    # -- extraction -------------------------------------------------------------
    def _extract(self, request: Request) -> dict[str, Any]:
        inputs = request.inputs
        frame = str(inputs.get("frame_id", ""))
        labels = {int(k): v for k, v in inputs.get("labels", {}).items()}
        masks = {int(k.split("/", 1)[1]): v for k, v in request.attachments.items() if k.startswith("label_mask/")}
        out: dict[str, list[int]] = {}
        for q in inputs.get("queries", []):
            gt = _lookup(self.gt, frame, q["object"], q.get("part", ""), "")
            out[q["id"]] = [] if gt is None else self._best_label(gt, labels, masks)
            if gt is not None and out[q["id"]] and q.get("mode") in ("positional", "geometric") and masks:
                out[q["id"]] += self._more_labels(gt, labels, masks, out[q["id"]][0])
        return out

    def _more_labels(self, gt: np.ndarray, labels: dict[int, Any], masks: dict[int, np.ndarray],
                     best: int) -> list[int]:
        """For a region (positional or geometric): the other labels whose masks lie mostly
        (>= `more_inside`) on the part, so the region is refined on the whole object when the
        segmenter split it. Measured: the best-IoU piece alone put a test tube's opening 7 cm low
        (its glass body and its rim), and a pestle's head 4.5 cm off (1.4 cm over both of its pieces,
        seed 101)."""
        near = _dilate(gt, self.position_slack_px)
        out = []
        for n, m in sorted(masks.items()):
            m = np.asarray(m, dtype=bool)
            if n == best or n not in labels or not m.any():
                continue
            # where its number is drawn does not matter here: a plate's number can fall in a hole
            if np.count_nonzero(m & near) >= self.more_inside * np.count_nonzero(m):
                out.append(n)
        return out

    def _best_label(self, gt: np.ndarray, labels: dict[int, Any], masks: dict[int, np.ndarray]) -> list[int]:
        h, w = gt.shape
        near = _dilate(gt, self.position_slack_px)

        def drawn_on(n: int) -> bool:
            if n not in labels:
                return False
            u, v = labels[n]
            iu, iv = int(u), int(v)
            return 0 <= iu < w and 0 <= iv < h and bool(near[iv, iu])

        if masks:
            scored = []
            for n, m in sorted(masks.items()):
                m = np.asarray(m, dtype=bool)
                if m.shape != gt.shape:
                    raise MLLMError(f"oracle: label mask {n} has shape {m.shape}, ground truth {gt.shape}")
                inter = int(np.count_nonzero(m & gt))
                if inter:
                    scored.append((inter / float(np.count_nonzero(m | gt)), n))
            on_part = [x for x in scored if drawn_on(x[1])]
            if on_part:
                return [max(on_part)[1]]
            best = max(scored, default=None)
            return [best[1]] if best is not None and best[0] >= self.min_iou else []
        ys, xs = np.nonzero(gt)
        cx, cy = xs.mean(), ys.mean()
        inside = [((u - cx) ** 2 + (v - cy) ** 2, n) for n, (u, v) in labels.items() if drawn_on(n)]
        return [min(inside)[1]] if inside else []

    # -- refinement -------------------------------------------------------------
    def _refine(self, request: Request) -> dict[str, Any]:
        inputs = request.inputs
        frame = str(inputs.get("frame_id", ""))
        region = _lookup(self.gt, frame, inputs["object"], inputs.get("part", ""), inputs.get("region", ""))
        cells = {int(k): v for k, v in inputs.get("cells", {}).items()}
        if region is None or not cells:
            return {"label": [], "explanation": "the named region is not visible"}
        aff = inputs.get("affine")
        if not aff:
            raise MLLMError("oracle: refinement request lacks the grid's affine map")
        size = float(inputs.get("cell_size", 160))
        h, w = region.shape
        ys, xs = np.nonzero(region)
        rcx, rcy = xs.mean(), ys.mean()
        near = _dilate(region, self.position_slack_px)

        def to_image(xs_: float, ys_: float) -> tuple[float, float]:
            return ((xs_ - aff["offset_x"]) * aff["scale_x"] + aff["left"],
                    (ys_ - aff["offset_y"]) * aff["scale_y"] + aff["top"])

        scored = []
        for n, (cxs, cys) in sorted(cells.items()):
            col, row = int(cxs // size), int(cys // size)
            x0, y0 = to_image(col * size, row * size)
            x1, y1 = to_image((col + 1) * size, (row + 1) * size)
            xa, xb = max(0, int(np.floor(x0))), min(w, int(np.ceil(x1)))
            ya, yb = max(0, int(np.floor(y0))), min(h, int(np.ceil(y1)))
            overlap = int(np.count_nonzero(region[ya:yb, xa:xb])) if xb > xa and yb > ya else 0
            u, v = to_image(cxs, cys)
            dist = float(np.hypot(u - rcx, v - rcy))
            iu, iv = int(u), int(v)
            on = bool(0 <= iu < w and 0 <= iv < h and near[iv, iu])
            scored.append((not on, -overlap, dist, n))
        scored.sort()
        best = scored[0]
        what = inputs.get("region") or inputs.get("part")
        if not best[0]:
            why = f"grid label {best[3]} lies on the {what} ({-best[1]} px of the region in its cell)"
        elif best[1] < 0:
            why = f"grid label {best[3]} covers the {what} ({-best[1]} px of the region)"
        else:
            cx, cy = cells[best[3]]
            u, v = to_image(cx, cy)
            gap = float(np.min(np.hypot(xs - u, ys - v)))
            if gap > self.max_region_gap_px:
                # the part's mask misses the region (a dropper's glass tip merged into the table): no
                # cell of this grid is the region, as a model that sees the grid over the mask would say
                return {"label": [], "explanation": f"the {what} lies off this mask: {gap:.0f} px from its "
                                                    f"nearest grid label {best[3]}"}
            why = f"no grid label covers the region; {best[3]} is the nearest ({gap:.0f} px off)"
        return {"label": [best[3]], "explanation": why}

