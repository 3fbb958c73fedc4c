"""Region-level refinement: grid normalisation and maps (§1.c), positional refinement (§1.d)."""

import numpy as np
import pytest

from resem3d.perception import synthetic as S
from resem3d.perception.refinement import (cell_label_of, edge_pixels, grid_cells, kde_peak_height,
                                           most_symmetric_pair, normalize_mask, refine_geometric,
                                           refine_positional)


def test_normalisation_hand_computed():
    m = np.zeros((200, 300), bool)
    m[40:90, 100:200] = True                    # 100 wide, 50 high: aspect 2
    canvas, n = normalize_mask(m)
    # new_h = 610, new_w = int(1220) > 600 -> new_w = 600, new_h = int(600 / 2) = 300
    assert (n.left, n.top, n.width, n.height, n.new_w, n.new_h) == (100, 40, 100, 50, 600, 300)
    assert (n.top_left_x, n.top_left_y) == (20, 170)
    assert np.isclose(n.scale_x, 100 / 600) and np.isclose(n.scale_y, 50 / 300)
    assert canvas.sum() == 600 * 300 and canvas[170, 20] and canvas[469, 619] and not canvas[470, 20]
    cells = grid_cells(canvas)
    assert [(c.row, c.col) for c in cells] == [(1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1), (2, 2), (2, 3)]
    assert [c.number for c in cells] == list(range(1, 9))
    # cell (1, 0): x 20..159, y 170..319 (the grid lines are at 160, 320, 480)
    assert cells[0].fg_px == 140 * 150
    assert np.isclose(cells[0].canvas_x, (20 + 159) / 2) and np.isclose(cells[0].canvas_y, (170 + 319) / 2)
    # cell (1, 1): x 161..319 (x = 160 is a grid line)
    assert cells[1].fg_px == 159 * 150


def test_forward_inverse_are_exact_inverses():
    m = np.zeros((480, 640), bool)
    m[100:173, 250:420] = True
    _, n = normalize_mask(m)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(250, 420, 50), rng.uniform(100, 173, 50)
    xs, ys = n.forward(x, y)
    xb, yb = n.inverse(xs, ys)
    assert np.allclose(xb, x, atol=1e-9) and np.allclose(yb, y, atol=1e-9)
    # corners of the bounding box land on the resized block's corners
    assert np.allclose(n.forward(250, 100), (n.top_left_x, n.top_left_y))


def test_density_threshold_is_strict():
    canvas = np.zeros((640, 640), bool)
    canvas[0:16, 0:160] = True                  # 2560 px = exactly 10 % of a cell: not labelled
    canvas[0:16, 161:321] = True                # cell (0, 1): x 161..319 -> 159 * 16 = 2544, x 320 is a line
    canvas[200:217, 0:160] = True               # 2720 px: labelled
    cells = grid_cells(canvas)
    assert [(c.row, c.col) for c in cells] == [(1, 0)] and cells[0].number == 1
    canvas[16, 0] = True                        # 2561 px
    assert [(c.row, c.col) for c in grid_cells(canvas)] == [(0, 0), (1, 0)]


def test_extracted_point_maps_to_its_cell_label():
    m = np.zeros((200, 300), bool)
    m[40:90, 100:200] = True
    g = refine_geometric(m, (101, 89))          # bottom-left of the box -> cell (2, 0) = label 5
    assert g.extracted_label == 5
    assert cell_label_of(g.norm, g.cells, 199, 41) == 4
    assert refine_geometric(m, (150, 41)).extracted_label in (2, 3)
    c = g.cell(5)
    assert m[int(round(c.v)), int(round(c.u))]   # the label maps back onto the mask
    assert g.prompt.shape == (640, 640, 3)
    with pytest.raises(ValueError):
        refine_geometric(np.zeros((10, 10), bool))


def test_edge_pixels_4_connectivity():
    m = np.zeros((5, 5), bool)
    m[1:4, 1:4] = True
    e = {tuple(p) for p in edge_pixels(m)}
    assert len(e) == 8 and (2, 2) not in e
    full = np.ones((3, 3), bool)                 # image border pixels are not edges by themselves
    assert len(edge_pixels(full)) == 0


def test_symmetric_pair_and_ties():
    px = np.array([[0, 0], [10, 0], [0, 10], [10, 10]])
    assert most_symmetric_pair(px, (5, 5)) == (0, 3)   # (0,3) and (1,2) tie: the first is kept
    assert most_symmetric_pair(px[:1], (0, 0)) is None


def test_kde_peak():
    z = np.concatenate([np.full(50, 0.1), np.linspace(0.0, 0.3, 40)])
    z = z + np.random.default_rng(0).normal(0, 1e-4, z.size)
    assert abs(kde_peak_height(z) - 0.1) < 0.003


CASES = [(0.0, 0.0, 0.04, 0.10), (0.10, 0.05, 0.03, 0.12), (-0.10, 0.08, 0.05, 0.08)]


@pytest.mark.parametrize("x,y,r,h", CASES)
@pytest.mark.parametrize("noise", [0.0, 0.004])
def test_positional_on_open_cylinders_from_a_tilted_camera(x, y, r, h, noise):
    """The opening's centre at rim height, from a camera 45° above the table (D435i-like noise or none)."""
    intr, T = S.workcell_camera(640, 480, eye=(0.0, -0.5, 0.5))
    rd = S.Scene([S.beaker("b", x, y, radius=r, height=h)]).render(intr, T, depth_noise=noise,
                                                                      rng=np.random.default_rng(3))
    centre = np.array([x, y, h])
    opening = rd.part_mask("b/rim", "b/inner")      # what is seen of the opening, rim included
    faithful = refine_positional(opening, rd.depth, intr, T)
    assert np.linalg.norm(faithful.point - centre) < 0.01
    inside = rd.part_mask("b/inner")                # inside only: the faithful variant sits low
    low = refine_positional(inside, rd.depth, intr, T)
    assert low.point[2] < h - 0.0005
    if noise == 0.0:
        assert np.linalg.norm(low.point - centre) < 0.01
    for mask in (opening, inside, rd.object_mask("b")):
        circle = refine_positional(mask, rd.depth, intr, T, method="circle")
        assert np.linalg.norm(circle.point - centre) < 0.006


def test_positional_bad_inputs():
    intr, T = S.workcell_camera(64, 48)
    assert refine_positional(np.zeros((48, 64), bool), np.ones((48, 64)), intr, T).point is None
    m = np.zeros((48, 64), bool)
    m[10:20, 10:20] = True
    assert refine_positional(m, np.full((48, 64), np.nan), intr, T).point is None
    with pytest.raises(ValueError):
        refine_positional(m, np.ones((10, 10)), intr, T)
    with pytest.raises(ValueError):
        refine_positional(m, np.ones((48, 64)), intr, T, method="nope")


def _plate_with_holes(eye, hole_centres, half=0.012, plate_z=0.07, base_z=0.01):
    """Depth of a 6 x 14 cm plate at plate_z over a table at base_z, with square holes, seen by a
    camera at `eye` looking at the plate (ray casting, exact); the mask is the plate's outline."""
    from resem3d.vision.geometry import Intrinsics, look_at

    intr = Intrinsics(500.0, 500.0, 160.0, 120.0, 320, 240)
    T = look_at(eye, (0.0, 0.0, plate_z))
    v, u = np.mgrid[:240, :320].astype(float)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1) @ T[:3, :3].T
    o = T[:3, 3]
    depth = np.full(u.shape, np.nan)
    s = (plate_z - o[2]) / rays[..., 2]
    p = o + rays * s[..., None]
    on_plate = (np.abs(p[..., 0]) <= 0.03) & (np.abs(p[..., 1]) <= 0.07)
    in_hole = np.zeros_like(on_plate)
    for cx, cy in hole_centres:
        in_hole |= (np.abs(p[..., 0] - cx) <= half) & (np.abs(p[..., 1] - cy) <= half)
    plate = on_plate & ~in_hole
    depth[plate] = s[plate]                              # camera z = ray scale (rays have unit camera z)
    s_base = (base_z - o[2]) / rays[..., 2]
    pb = o + rays * s_base[..., None]
    table = ~plate & (np.abs(pb[..., 0]) <= 0.3) & (np.abs(pb[..., 1]) <= 0.3)
    depth[table] = s_base[table]
    return depth.astype(np.float32), intr, T, on_plate


def test_hole_refinement_finds_the_middle_hole():
    from resem3d.perception.refinement import refine_hole

    holes = [(0.0, -0.04), (0.0, 0.0), (0.0, 0.04)]
    depth, intr, T, mask = _plate_with_holes((0.35, 0.05, 0.45), holes)
    res = refine_hole(mask, depth, intr, T)
    assert res.point is not None
    assert np.hypot(res.point[0], res.point[1]) < 0.003, res.point          # the middle one, within 3 mm
    assert abs(res.point[2] - 0.07) < 0.002
    # a plate without holes has none
    depth, intr, T, mask = _plate_with_holes((0.35, 0.05, 0.45), [])
    assert refine_hole(mask, depth, intr, T).point is None
