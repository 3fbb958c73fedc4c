"""Ground-truth metrics, checked against hand-computed values."""

import numpy as np
import pytest
import trimesh

from resem3d.reconstruction import evaluation as ev


def cube(center=(0, 0, 0), size=1.0):
    m = trimesh.creation.box(extents=(size, size, size))
    m.apply_translation(center)
    return m


def test_aabb_iou_hand_values():
    a = ev.aabb(cube())
    assert ev.aabb_iou(a, ev.aabb(cube((0.5, 0, 0)))) == pytest.approx(1 / 3)   # overlap 0.5, union 1.5
    assert ev.aabb_iou(a, a) == pytest.approx(1.0)
    assert ev.aabb_iou(a, ev.aabb(cube((2, 0, 0)))) == 0.0
    assert ev.aabb_iou(a, ev.aabb(cube((0.25, 0.25, 0.25), 0.5))) == pytest.approx(1 / 8)
    assert ev.aabb_iou(a, ev.aabb(cube((0.5, 0.5, 0)))) == pytest.approx(0.25 / 1.75)


def test_chamfer_fscore_hand_values():
    r = ev.chamfer_fscore(np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0], [3.0, 0, 0]]), threshold=1.5)
    assert r["chamfer_m"] == pytest.approx((1 + (1 + 3) / 2) / 2)
    assert r["precision"] == 1.0 and r["recall"] == 0.5
    assert r["fscore"] == pytest.approx(2 * 0.5 / 1.5)
    assert ev.chamfer_fscore(np.zeros((0, 3)), np.ones((2, 3)))["fscore"] == 0.0


def test_sampling_is_on_the_surface_and_uniform():
    pts = ev.sample_surface([cube()], 6000, seed=1)
    assert np.allclose(np.abs(pts).max(1), 0.5)
    top = np.isclose(pts[:, 2], 0.5).mean()
    assert top == pytest.approx(1 / 6, abs=0.02)
    # a box twice as large gets four times the samples
    pts = ev.sample_surface([cube((0, 0, 0), 1.0), cube((5, 0, 0), 2.0)], 10000, seed=2)
    assert (pts[:, 0] > 2).mean() == pytest.approx(0.8, abs=0.02)


def test_scene_metrics_of_shifted_plates():
    plate = trimesh.creation.box(extents=(1.0, 1.0, 1e-4))
    same = ev.evaluate([plate], [plate.copy()], n_points=5000)
    assert same["chamfer_m"] < 0.01 and same["fscore"] == 1.0 and same["b_iou"] == pytest.approx(1.0)
    up = plate.copy()
    up.apply_translation((0, 0, 0.03))
    r = ev.evaluate([up], [plate], n_points=5000)
    assert r["chamfer_m"] == pytest.approx(0.03, abs=0.005)
    assert r["fscore"] == 1.0
    up.apply_translation((0, 0, 0.04))
    assert ev.evaluate([up], [plate], n_points=5000)["fscore"] == 0.0


def test_matching_and_b_iou():
    gt = [cube((0, 0, 0)), cube((3, 0, 0))]
    pred = [cube((3.1, 0, 0)), cube((0, 0, 0))]            # reversed order
    r = ev.b_iou(pred, gt, max_distance=0.5)
    assert sorted(r["matches"]) == [(0, 1), (1, 0)]
    assert r["b_iou"] == pytest.approx((1.0 + 0.9 / 1.1) / 2)
    # one missing object counts 0
    assert ev.b_iou([cube((0, 0, 0))], gt)["b_iou"] == pytest.approx(0.5)
    # a spurious far object is unmatched and counts 0 too
    assert ev.b_iou([cube((0, 0, 0)), cube((10, 0, 0))], [cube()])["b_iou"] == pytest.approx(0.5)
    # mask overlap decides when given, even against centre distance
    ov = np.array([[0, 40], [30, 0]])
    assert sorted(ev.match_objects([ev.aabb(m) for m in gt], [ev.aabb(m) for m in gt], overlap=ov)) == [(0, 1), (1, 0)]


def test_mask_overlap_and_tree_accuracy():
    labels = np.array([[0, 1, 1], [2, 2, 0]])
    masks = [labels == 2, np.array([[0, 1, 0], [0, 0, 0]], bool)]
    assert ev.mask_overlap(masks, labels, [1, 2]).tolist() == [[0, 2], [1, 0]]
    gt = {"edges": [{"child": "a", "parent": "floor", "relation": "on"},
                    {"child": "b", "parent": "a", "relation": "inside"}]}
    pred = {"edges": [{"child": "x", "parent": "floor", "relation": "on"},
                      {"child": "y", "parent": "x", "relation": "on"}]}
    r = ev.tree_accuracy(pred, gt, {"x": "a", "y": "b"})
    assert r == {"tree_accuracy": 0.5, "parent_accuracy": 1.0}
