"""Part-level extraction: filters, clustering, label positions, prompt (reference-facts §1.a, §1.b)."""

import numpy as np
import pytest

from resem3d.perception.extraction import (ExtractionParams, area_filter, cluster_eps_px, cluster_masks,
                                           containment_counts, containment_filter, draw_numbered_prompt,
                                           extract_parts, label_position, mask_centroids)


def rect(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def n_pixels(h, w, n):
    m = np.zeros(h * w, bool)
    m[:n] = True
    return m.reshape(h, w)


def test_area_filter_bounds_are_inclusive():
    # 100 x 100 image: bounds are exactly 1 px (1e-4) and 9000 px (0.9)
    masks = np.array([n_pixels(100, 100, k) for k in (0, 1, 2, 8999, 9000, 9001)])
    assert area_filter(masks).tolist() == [1, 2, 3, 4]


def test_area_filter_fractional_bound():
    # 640 x 480: min bound 30.72 px -> 30 dropped, 31 kept
    masks = np.array([n_pixels(480, 640, k) for k in (30, 31)])
    assert area_filter(masks).tolist() == [1]


def test_containment_removes_masks_that_contain_two_parts():
    h = w = 50
    whole = rect(h, w, 10, 40, 10, 40)      # 900 px
    part_a = rect(h, w, 10, 20, 10, 40)     # inside whole
    part_b = rect(h, w, 30, 40, 10, 40)     # inside whole
    half = rect(h, w, 10, 25, 10, 40)       # contains part_a only
    masks = np.array([whole, part_a, part_b, half])
    counts = containment_counts(masks)
    assert counts.tolist() == [3, 0, 0, 1]
    assert containment_filter(masks).tolist() == [1, 2, 3]
    assert containment_filter(masks, contained_num=4).tolist() == [0, 1, 2, 3]
    # order independent: the same masks kept under any order
    perm = [3, 1, 0, 2]
    kept = {perm[i] for i in containment_filter(masks[perm])}
    assert kept == {1, 2, 3}


def test_containment_thresholds():
    h = w = 200
    big = rect(h, w, 0, 100, 0, 100)          # 10000 px
    tiny1 = rect(h, w, 0, 9, 0, 11)           # 99 px: 0.99 % of big -> not counted (< 1 %)
    tiny2 = rect(h, w, 50, 60, 0, 10)         # 100 px: exactly 1 % of big -> counted (>=)
    straddle = rect(h, w, 80, 90, 82, 102)    # 18 of 20 columns inside: ratio_j = 0.9 -> counted
    straddle2 = rect(h, w, 60, 70, 83, 103)   # 17 of 20: 0.85 -> not counted
    masks = np.array([big, tiny1, tiny2, straddle, straddle2])
    assert containment_counts(masks).tolist() == [2, 0, 0, 0, 0]
    assert 0 not in containment_filter(masks).tolist()
    assert 0 in containment_filter(masks[[0, 1, 2, 4]]).tolist()


def test_centroids_are_truncated():
    m = np.zeros((10, 10), bool)
    m[2, 3] = m[2, 4] = m[3, 4] = True       # mean x 3.67, mean y 2.33
    assert mask_centroids(m[None]).tolist() == [[3, 2]]


def test_dbscan_merges_within_eps_inclusive_and_chains():
    h, w = 100, 640
    def dot(x, y):
        m = np.zeros((h, w), bool)
        m[y, x] = True
        return m
    masks = np.array([dot(100, 50), dot(120, 50), dot(140, 50), dot(300, 50), dot(321, 50)])
    merged, members = cluster_masks(masks, 20.0)
    assert members == [[0, 1, 2], [3], [4]]          # 20 px apart merges (chain), 21 does not
    assert merged[0].sum() == 3 and merged[0][50, 100] and merged[0][50, 140]


def test_eps_scales_with_width():
    assert cluster_eps_px(640) == 20.0
    assert cluster_eps_px(320) == 10.0
    assert cluster_eps_px(1280) == 40.0


def test_label_position_plain_mean_and_snap():
    # a C shape whose mean lies in its hole
    m = rect(60, 60, 10, 50, 10, 50) & ~rect(60, 60, 20, 40, 20, 60)
    (cx, cy), d = label_position(m)
    assert not m[cy, cx] and d == 0.0
    (sx, sy), d = label_position(m, snap=True)
    assert m[sy, sx] and d > 0
    ys, xs = np.nonzero(m)
    assert np.isclose(d, np.sqrt(((xs - cx) ** 2 + (ys - cy) ** 2).min()))


def test_prompt_marker_geometry():
    img = np.full((100, 100, 3), 100, np.uint8)
    out = draw_numbered_prompt(img, [(50, 50)], [7])
    assert (out[38, 38] == 255).all()              # inside the white square (±12)
    assert (out[37, 37] == 0).all() and (out[36, 36] == 0).all()   # the 2-px black border (±14)
    assert (out[35, 35] == 100).all()              # outside
    sq = out[38:63, 38:63].reshape(-1, 3)
    assert ((sq[:, 0] > 200) & (sq[:, 1] < 100)).any()   # red digits
    assert (img == 100).all()                      # input untouched


def test_extract_parts_end_to_end():
    h, w = 120, 640                              # eps = 20 px at this width
    rgb = np.zeros((h, w, 3), np.uint8)
    obj = rect(h, w, 20, 80, 20, 80)
    part1 = rect(h, w, 20, 50, 20, 80)
    part2 = rect(h, w, 50, 80, 20, 80)
    sliver = rect(h, w, 60, 62, 22, 80)      # centroid (50, 60): 4 px from part2's (49, 64), 26 from part1's
    other = rect(h, w, 30, 60, 110, 140)
    huge = np.ones((h, w), bool)
    ex = extract_parts(rgb, np.array([obj, part1, part2, sliver, other, huge]))
    assert (ex.n_masks, ex.n_area, ex.n_contained) == (6, 5, 4)
    assert [lab.number for lab in ex.labels] == [0, 1, 2]
    assert [lab.members for lab in ex.labels] == [[0], [1, 2], [3]]   # indices into the filtered masks
    assert (ex.labels[0].u, ex.labels[0].v) == (49, 34)
    areas = sorted(lab.area_px for lab in ex.labels)
    assert areas == sorted([part1.sum(), (part2 | sliver).sum(), other.sum()])
    assert set(ex.stages_ms) >= {"filter", "cluster", "prompt"}
    with pytest.raises(ValueError, match="no masks"):
        extract_parts(rgb, np.zeros((0, h, w), bool))
    with pytest.raises(ValueError, match="masks must be"):
        extract_parts(rgb, np.zeros((1, h + 1, w), bool))
    with pytest.raises(ValueError, match="survived"):
        extract_parts(rgb, np.array([huge]))
    ex3 = extract_parts(rgb, np.array([obj, part1, part2]), ExtractionParams(contained_num=3))
    assert ex3.n_contained == 3


def test_overlap_clustering_keeps_a_part_apart_from_the_ring_around_it():
    h, w = 100, 100
    lever = rect(h, w, 45, 55, 40, 60)
    ring = rect(h, w, 35, 65, 25, 75) & ~rect(h, w, 44, 56, 39, 61)   # same centroid, disjoint
    dup = rect(h, w, 45, 56, 40, 61)                                  # a duplicate of the lever
    masks = np.array([lever, ring, dup])
    _, official = cluster_masks(masks, 20.0)
    assert official == [[0, 1, 2]]                    # the official DBSCAN merges all three
    _, members = cluster_masks(masks, 20.0, require_overlap=True)
    assert members == [[0, 2], [1]]                   # duplicates still merge; the ring stays apart
    far = rect(h, w, 0, 10, 90, 100) | rect(h, w, 45, 55, 40, 41)     # overlaps the lever, centroid far
    _, members = cluster_masks(np.array([lever, far]), 20.0, require_overlap=True)
    assert members == [[0], [1]]


def test_a_labels_box_leaves_out_the_background_its_border_sees():
    from resem3d.perception.extraction import points_box

    rng = np.random.default_rng(0)
    mug = rng.uniform([0.46, -0.04, 0.0], [0.54, 0.04, 0.09], (950, 3))
    behind = rng.uniform([0.8, -0.04, 0.0], [1.2, 0.04, 0.01], (40, 3))     # border pixels that see the table
    lo, hi = points_box(np.concatenate([mug, behind, [[np.nan, 0.0, 0.0]]]))
    assert hi[0] < 0.6 and lo[0] > 0.45 and hi[2] > 0.08                   # 4 % past the mug: not in the box
    assert points_box(mug[:19]) is None and points_box(np.full((50, 3), np.nan)) is None
