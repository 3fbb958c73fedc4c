"""Lifting 2-D -> 3-D: pinhole, OpenCV camera convention, robust bilinear depth."""

import numpy as np

from resem3d.vision.geometry import (Intrinsics, backproject, lift, look_at, matrix_to_quat, pose_matrix,
                                         project, quat_to_matrix, sample_depth, surface_depth)

K = Intrinsics(500.0, 400.0, 320.0, 240.0, 640, 480)


def test_lift_hand_computed():
    depth = np.full((480, 640), 2.0, np.float32)
    p = lift([(420.0, 140.0)], depth, K)[0]
    assert np.allclose(p, [(420 - 320) / 500 * 2, (140 - 240) / 400 * 2, 2.0])   # x right, y down, z forward
    # a camera 1 m above the origin looking straight down (x_cam = world x, y_cam = -world y)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (0, 0, 1.0)
    q = lift([(420.0, 140.0)], depth, K, T)[0]
    assert np.allclose(q, [0.4, 0.5, -1.0])
    uv, z = project(q[None], K, T)
    assert np.allclose(uv, [[420, 140]]) and np.isclose(z[0], 2.0)


def test_bilinear_depth_and_holes():
    d = np.array([[1.0, 2.0], [3.0, 4.0]]) * 0.001 + 1.0   # 1.001 .. 1.004 (no depth edge)
    assert np.isclose(sample_depth(d, [(0.5, 0.5)])[0], 1.0025)
    assert np.isclose(sample_depth(d, [(0.25, 0.0)])[0], 1.00125)
    d2 = d.copy()
    d2[0, 1] = np.nan                               # a hole: the rest renormalised
    assert np.isclose(sample_depth(d2, [(0.5, 0.5)])[0], (1.001 + 1.003 + 1.004) / 3)
    d3 = d.copy()
    d3[1, 1] = 0.0                                  # 0 = no depth as well
    assert np.isclose(sample_depth(d3, [(0.5, 0.0)])[0], 1.0015)


def test_depth_edge_takes_the_nearest_neighbour():
    d = np.array([[1.0, 2.0], [1.0, 2.0]], np.float32)   # 1 m foreground, 2 m background
    assert np.isclose(sample_depth(d, [(0.3, 0.5)])[0], 1.0)
    assert np.isclose(sample_depth(d, [(0.7, 0.5)])[0], 2.0)


def test_hole_window_fallback_and_all_nan():
    d = np.full((20, 20), 1.5, np.float32)
    d[8:12, 8:12] = np.nan
    assert np.isclose(sample_depth(d, [(9.5, 9.5)])[0], 1.5)
    assert np.isnan(sample_depth(np.full((20, 20), np.nan), [(9.5, 9.5)])[0])
    assert np.isnan(lift([(5, 5)], np.full((20, 20), np.nan), Intrinsics(10, 10, 10, 10, 20, 20))).all()
    assert np.isnan(sample_depth(d, [(-3.0, 4.0)])[0])          # outside the image


def test_backproject_matches_lift_and_pose_roundtrip():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 1.0, (480, 640)).astype(np.float32)
    T = look_at((0.3, -0.5, 0.6), (0, 0, 0))
    P = backproject(depth, K, T)
    assert np.allclose(P[100, 200], lift([(200, 100)], depth, K, T)[0])
    q = matrix_to_quat(T[:3, :3])
    assert np.allclose(pose_matrix(T[:3, 3], q), T)
    assert np.allclose(quat_to_matrix(*q) @ quat_to_matrix(*q).T, np.eye(3))
    # look_at is an OpenCV camera: z towards the target, y pointing down in the world
    assert np.allclose(T[:3, 2], -np.array([0.3, -0.5, 0.6]) / np.linalg.norm([0.3, -0.5, 0.6]))
    assert T[2, 1] < 0


def test_plane_normal_hand_computed():
    from resem3d.vision.geometry import plane_normal

    xs, ys = np.meshgrid(np.linspace(-0.1, 0.1, 11), np.linspace(-0.1, 0.1, 11))
    pts = np.stack([xs.ravel(), ys.ravel(), 0.5 * xs.ravel()], 1)         # the plane z = x / 2
    pts[::7, 2] += 0.001                                                  # a little noise
    pts[3] = np.nan                                                       # a hole is skipped
    n = plane_normal(pts, towards=(0.0, 0.0, 10.0))
    assert np.allclose(n, [-1 / np.sqrt(5), 0.0, 2 / np.sqrt(5)], atol=0.01)
    assert np.allclose(plane_normal(pts, towards=(0.0, 0.0, -10.0)), -n)  # turned towards the viewer
    assert plane_normal(pts[:10]) is None                                 # too few points


def test_surface_depth_is_the_window_median_on_the_same_surface():
    plane = np.tile(np.linspace(0.70, 0.76, 640, dtype=np.float32), (480, 1))   # a slope across the image
    uv = np.array([[100.3, 50.0], [320.0, 240.0], [600.0, 400.0]])
    truth = sample_depth(plane, uv)
    one, surf = [], []
    for seed in range(20):       # the simulator's noise at 0.75 m: σ = 0.01·z² ≈ 5.6 mm a pixel
        noisy = plane + np.random.default_rng(seed).normal(0.0, 0.0056, plane.shape).astype(np.float32)
        one += list(np.abs(sample_depth(noisy, uv) - truth))
        surf += list(np.abs(surface_depth(noisy, uv) - truth))
    assert np.median(surf) < 0.0015 and np.percentile(surf, 90) < 0.5 * np.percentile(one, 90)
    # a thin bar (5 px) in front of a wall: the wall behind stays out of the bar's median
    bar = np.full((480, 640), 1.2, np.float32)
    bar[:, 318:323] = 0.7
    assert surface_depth(bar, [(320.0, 240.0)])[0] == np.float32(0.7)
    assert surface_depth(bar, [(200.0, 240.0)])[0] == np.float32(1.2)
    # too few pixels on the surface (holes round it): the bilinear depth
    holes = np.zeros((480, 640), np.float32)
    holes[240, 320] = 0.9
    assert surface_depth(holes, [(320.0, 240.0)])[0] == np.float32(0.9)
    assert np.isnan(surface_depth(np.zeros((480, 640), np.float32), [(320.0, 240.0)])[0])
    assert np.allclose(lift([(320.0, 240.0)], bar, K, interpolation="surface")[0], [0.0, 0.0, 0.7], atol=1e-6)
