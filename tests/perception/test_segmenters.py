"""Segmenters behind one interface: embedded (colour + geometry), FastSAM (optional), ground truth."""

import numpy as np
import pytest

from resem3d import config as cfg
from resem3d.perception import synthetic as S
from resem3d.vision.segmenters import (SegmenterUnavailable, geometric_edges, make_segmenter,
                                           masks_from_labels)


@pytest.fixture(scope="module")
def frame():
    intr, T = S.workcell_camera(640, 480)
    return S.demo_scene(0).render(intr, T)


def best_iou(masks, gt):
    return max((m & gt).sum() / (m | gt).sum() for m in masks)


def test_embedded_finds_objects_and_geometric_parts(frame):
    seg = make_segmenter("embedded")
    masks = seg.segment(frame.rgb, frame.depth, frame.intrinsics)
    assert masks.dtype == bool and masks.shape[1:] == frame.depth.shape
    for name in ("mug", "beaker", "tube", "box"):
        assert best_iou(masks, frame.object_mask(name)) > 0.8, name
    # single-coloured objects: the inside of the beaker is found from depth, not colour
    assert best_iou(masks, frame.part_mask("beaker/inner")) > 0.6
    colour_only = make_segmenter("embedded", {"use_geometry": False}).segment(frame.rgb)
    assert best_iou(colour_only, frame.part_mask("beaker/inner")) < best_iou(masks, frame.part_mask("beaker/inner"))


def test_geometric_edges_at_rims_and_silhouettes(frame):
    e = geometric_edges(frame.depth, frame.intrinsics)
    rim = frame.part_mask("beaker/rim")
    assert e[rim].mean() > 0.5                      # the rim is a crease between outer and inner walls
    table = frame.part_mask("table/top")
    assert e[table].mean() < 0.05


def test_ground_truth_segmenter(frame):
    seg = make_segmenter("ground_truth")
    with pytest.raises(SegmenterUnavailable, match="no ground-truth"):
        seg.segment(frame.rgb)
    seg.update_labels(frame.part_id)
    masks = seg.segment(frame.rgb)
    assert len(masks) == len(np.unique(frame.part_id)) - 1
    with pytest.raises(ValueError):
        seg.segment(np.zeros((10, 10, 3), np.uint8))
    assert masks_from_labels(np.array([[0, 3], [3, 5]])).sum(axis=(1, 2)).tolist() == [2, 1]


def test_fastsam_missing_weights_or_package_is_a_clear_error(tmp_path):
    with pytest.raises(SegmenterUnavailable, match="weights file"):
        make_segmenter("fastsam", {"weights": str(tmp_path / "FastSAM-x.pt")})
    fake = tmp_path / "FastSAM-s.pt"
    fake.write_bytes(b"not weights")
    try:
        import ultralytics  # noqa: F401
    except ImportError:
        with pytest.raises(SegmenterUnavailable, match="ultralytics"):
            make_segmenter("fastsam", {"weights": str(fake)})


def test_unknown_segmenter_and_options():
    with pytest.raises(cfg.ConfigError, match="segmenter"):
        make_segmenter("sam9")
    with pytest.raises(cfg.ConfigError, match="unknown"):
        make_segmenter("embedded", {"nope": 1})
    with pytest.raises(cfg.ConfigError, match="scale"):
        make_segmenter("embedded", {"scale": -1})


def test_brightness_parts_split_a_black_knob_off_a_grey_body_not_shading():
    from resem3d.vision.segmenters import brightness_parts

    h, w = 80, 80
    grey = np.full((h, w), 190, np.uint8)
    grey[:, 40:] = 150                                 # a shaded face of the same body
    grey[30:40, 10:25] = 45                            # a black knob
    body = np.ones((h, w), bool)
    parts = brightness_parts(body, grey, 0.5, 60)
    assert len(parts) == 1 and (parts[0] == (grey == 45)).all()
    assert brightness_parts(body, np.where(grey == 45, 190, grey).astype(np.uint8), 0.5, 60) == []
