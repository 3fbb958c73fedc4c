"""Prompts a vision model can read (issue #15): the grid over the part's RGB crop with the mask as
an outline, and numbered labels that neither overlap nor leave the image.

Set RESEM3D_PROMPT_PNG=DIR to keep the images for looking at them."""

import os
from pathlib import Path

import cv2
import numpy as np

from resem3d.perception import synthetic as S
from resem3d.perception.extraction import draw_numbered_prompt, extract_parts, layout_labels
from resem3d.perception.refinement import FOREGROUND, OUTLINE, crop_to_canvas, refine_geometric
from resem3d.vision.segmenters import make_segmenter


def keep(name: str, img: np.ndarray) -> None:
    folder = os.environ.get("RESEM3D_PROMPT_PNG")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(Path(folder) / name), np.ascontiguousarray(img[..., ::-1]))


def boxes_of(places, half):
    return [(x - half, y - half, x + half, y + half) for x, y in places]


def overlap(a, b) -> bool:
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def test_grid_prompt_shows_the_parts_image_under_the_grid():
    rng = np.random.default_rng(0)
    h, w = 240, 320
    rgb = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (5, 5), 0)   # texture
    mask = np.zeros((h, w), np.uint8)
    cv2.ellipse(mask, (150, 120), (50, 30), 20, 0, 360, 1, -1)
    mask = mask.astype(bool)
    g = refine_geometric(mask, (150, 120), rgb=rgb)
    plain = refine_geometric(mask, (150, 120))
    keep("grid_rgb_texture.png", g.prompt)
    keep("grid_mask_only.png", plain.prompt)
    assert g.prompt.shape == (640, 640, 3)
    # the same cells and maps as the mask-only grid: only the picture changed
    assert [(c.number, c.row, c.col) for c in g.cells] == [(c.number, c.row, c.col) for c in plain.cells]
    assert g.norm == plain.norm
    crop = crop_to_canvas(rgb, g.norm)
    inside = cv2.erode(g.canvas.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    lines = np.zeros_like(inside)
    lines[:, [160, 320, 480]] = True
    lines[[160, 320, 480], :] = True
    free = inside & ~lines
    for c in g.cells:   # the numbers' backing boxes
        cx, cy = c.col * 160 + 80, c.row * 160 + 80
        free[cy - 30:cy + 30, cx - 40:cx + 40] = False
    assert free.sum() > 5000
    # under the grid: the part's own pixels (its crop, resized as the mask is), not the flat mask colour
    assert np.abs(g.prompt[free].astype(int) - crop[free].astype(int)).max() == 0
    assert not (g.prompt[free] == FOREGROUND).all(axis=1).any()
    assert np.unique(g.prompt[free].reshape(-1, 3), axis=0).shape[0] > 1000
    # the crop is the part's region of the image: its centre pixel is the image's at the mask centre
    cu, cv_ = g.norm.forward(150, 120)
    assert np.abs(crop[int(cv_), int(cu)].astype(int) - rgb[120, 150].astype(int)).max() < 40
    # the mask's outline is drawn on its boundary
    edge = g.canvas & ~cv2.erode(g.canvas.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert (np.abs(g.prompt[edge].astype(int) - np.array(OUTLINE)).sum(1) < 60).mean() > 0.5
    # off the mask the image is dimmed, so the part stands out
    off = ~cv2.dilate(g.canvas.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool) & ~lines
    off &= crop.sum(2) > 30
    assert off.sum() > 1000 and g.prompt[off].astype(int).sum() < 0.6 * crop[off].astype(int).sum()


def test_grid_prompt_on_a_rendered_part():
    intr, T = S.workcell_camera(640, 480)
    r = S.demo_scene(0).render(intr, T)
    masks = make_segmenter("embedded", {}).segment(r.rgb, r.depth, intr)
    ex = extract_parts(r.rgb, masks)

    def compact(l):
        ys, xs = np.nonzero(l.mask)
        bw, bh = np.ptp(xs) + 1, np.ptp(ys) + 1
        return 500 < l.area_px < 0.1 * l.mask.size and min(bw, bh) >= 25 and l.area_px > 0.4 * bw * bh
    lab = max((l for l in ex.labels if compact(l)), key=lambda l: l.area_px)
    g = refine_geometric(lab.mask, (lab.u, lab.v), rgb=r.rgb)
    keep("grid_rgb_scene.png", g.prompt)
    inside = cv2.erode(g.canvas.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    inside[:, [160, 320, 480]] = False
    inside[[160, 320, 480], :] = False
    same = (g.prompt[inside] == crop_to_canvas(r.rgb, g.norm)[inside]).all(1).mean()
    assert same > 0.8          # the numbers' backings cover the rest


def test_labels_do_not_overlap_and_stay_inside_the_image():
    h, w, half = 200, 300, 14
    anchors = [(5, 5), (20, 12), (30, 20), (150, 100), (158, 104), (161, 98), (295, 195), (250, 100), (0, 150)]
    places = layout_labels(anchors, (w, h), half)
    boxes = boxes_of(places, half)
    for i, a in enumerate(boxes):
        assert a[0] >= 0 and a[1] >= 0 and a[2] <= w - 1 and a[3] <= h - 1, (i, a)
        for j, b in enumerate(boxes[:i]):
            assert not overlap(a, b), (i, j, a, b)
        for j, (x, y) in enumerate(anchors):   # no square hides another label's anchor
            if j != i:
                assert not (a[0] <= x <= a[2] and a[1] <= y <= a[3]), (i, j)
    # a free label stays where it is; moved ones stay close
    assert places[7] == (250, 100)
    assert max(np.hypot(px - ax, py - ay) for (px, py), (ax, ay) in zip(places, anchors)) < 120

    img = np.full((h, w, 3), 120, np.uint8)
    out = draw_numbered_prompt(img, anchors, list(range(1, len(anchors) + 1)))
    keep("labels_crowded.png", out)
    # a moved label gets a leader line: the anchor of label 2 is marked (a white dot in black)
    x, y = anchors[1]
    assert (out[y, x] == 255).all() and places[1] != anchors[1]
    # the official placement (off) overlaps and is clipped
    official = draw_numbered_prompt(img, anchors, list(range(1, len(anchors) + 1)), avoid_overlap=False)
    keep("labels_official.png", official)
    assert any(overlap(a, b) for i, a in enumerate(boxes_of(anchors, half)) for b in boxes_of(anchors, half)[:i])


def test_labels_on_a_rendered_scene_do_not_overlap():
    intr, T = S.workcell_camera(640, 480)
    r = S.demo_scene(0).render(intr, T)
    masks = make_segmenter("embedded", {}).segment(r.rgb, r.depth, intr)
    ex = extract_parts(r.rgb, masks)
    keep("labels_scene.png", ex.prompt)
    places = layout_labels([(l.u, l.v) for l in ex.labels], (640, 480), 14)
    boxes = boxes_of(places, 14)
    assert len(boxes) == len(ex.labels) >= 5
    assert all(not overlap(a, b) for i, a in enumerate(boxes) for b in boxes[:i])
    assert all(b[0] >= 0 and b[1] >= 0 and b[2] < 640 and b[3] < 480 for b in boxes)
