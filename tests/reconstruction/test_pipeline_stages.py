"""The pure stages one by one, each on a hand-made case: inputs, RANSAC gravity, per-object
alignment, amodal hulls, backends' errors, the scene tree and support canonicalisation."""

import numpy as np
import pytest
import trimesh

from resem3d.config import ConfigError
from resem3d.reconstruction import canonical, gravity, lifting, meshes, scene_tree
from resem3d.reconstruction.lifting import ReconInputs
from resem3d.reconstruction.meshes import BackendUnavailable
from resem3d.reconstruction.scene_tree import Edge, SceneTree


def _inputs(**kw):
    h, w = 12, 16
    base = dict(rgb=np.zeros((h, w, 3), np.uint8), depth=np.ones((h, w), np.float32), intrinsics=(20.0, 20.0, 7.5, 5.5))
    base.update(kw)
    return ReconInputs(**base)


def test_inputs_validate_accepts_a_good_frame_and_names_each_fault():
    assert _inputs().validate().camera().width == 16
    with pytest.raises(ValueError, match="depth shape"):
        _inputs(depth=np.ones((5, 5), np.float32)).validate()
    with pytest.raises(ValueError, match="finite"):
        _inputs(intrinsics=(np.nan, 20.0, 7.5, 5.5)).validate()
    with pytest.raises(ValueError, match="> 0"):
        _inputs(intrinsics=(-1.0, 20.0, 7.5, 5.5)).validate()
    with pytest.raises(ValueError, match="uint8"):
        _inputs(rgb=np.zeros((12, 16, 3), np.float32)).validate()
    with pytest.raises(ValueError, match="no valid pixel"):
        _inputs(depth=np.zeros((12, 16), np.float32)).validate()
    with pytest.raises(ValueError, match="rotation"):
        _inputs(pose=np.diag([2.0, 1, 1, 1])).validate()
    with pytest.raises(ValueError, match="labels shape"):
        _inputs(labels=np.zeros((3, 3), int)).validate()
    with pytest.raises(ValueError, match="fx, fy, cx, cy"):
        _inputs(intrinsics={"fx": 1.0}).validate()


def test_instance_masks_keep_whole_objects_over_their_parts():
    m = np.zeros((4, 20, 20), bool)
    m[0, 2:12, 2:12] = True           # an object (100 px)
    m[1, 2:7, 2:12] = True            # its upper half (a part)
    m[2, 14:19, 14:19] = True         # another object (25 px)
    m[3] = True                       # the background (whole image)
    assert lifting.instance_masks(m, min_pixels=20) == [0, 2]


def test_ransac_finds_the_floor_not_the_larger_box_top_and_levels_it():
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-1, 1, (800, 2)), np.zeros(800)]
    top = np.c_[rng.uniform(-0.5, 0.5, (1200, 2)), np.full(1200, 0.3)]      # more points, higher
    ang = np.radians(10)
    R = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    pts = np.vstack([floor, top]) @ R.T + [0, 0, 0.7]
    pose = np.eye(4)
    pose[:3, 3] = (0, 0, 3.0)
    T, plane = gravity.estimate_gravity(pts, pose)
    assert abs(plane.normal @ (R @ [0, 0, 1.0])) > 0.9999
    q = gravity.transform_points(T, pts)
    assert np.abs(q[:800, 2]).max() < 1e-6 and np.allclose(q[800:, 2], 0.3, atol=1e-6)


def test_object_up_rotation_levels_a_tilted_box_about_its_centroid():
    box = trimesh.creation.box((0.2, 0.1, 0.3))
    tilt = trimesh.transformations.rotation_matrix(np.radians(12), [1, 0, 0])
    v = trimesh.transform_points(box.vertices, tilt) + [0.5, 0, 0.2]
    T = gravity.object_up_rotation(v)
    w = trimesh.transform_points(v, T)
    assert np.allclose(w.mean(0), v.mean(0))
    assert np.allclose(np.ptp(w, axis=0), [0.2, 0.1, 0.3], atol=1e-6)
    assert np.allclose(gravity.object_up_rotation(box.vertices), np.eye(4))


def test_amodal_hull_extrudes_the_visible_top_down_to_the_support():
    rng = np.random.default_rng(1)
    top = np.c_[rng.uniform(-0.05, 0.05, (400, 2)), np.full(400, 0.25)]      # only the top face seen
    side = np.c_[rng.uniform(-0.05, 0.05, 100), np.full(100, -0.05), rng.uniform(0.2, 0.25, 100)]
    hull = meshes.amodal_hull(np.vstack([top, side]), support_z=0.15, trim=0)
    lo, hi = hull.bounds
    assert hull.is_volume and lo[2] == pytest.approx(0.15) and hi[2] == pytest.approx(0.25)
    assert hull.volume == pytest.approx(0.1 * 0.1 * 0.1, rel=0.1)


def test_backends_that_cannot_run_say_what_is_missing(tmp_path):
    with pytest.raises(BackendUnavailable, match="model_path"):
        meshes.make_mesh_backend("image_to_3d")
    with pytest.raises(BackendUnavailable, match="does not exist"):
        meshes.make_mesh_backend("image_to_3d", {"model_path": str(tmp_path / "none.pt")})
    with pytest.raises(BackendUnavailable, match="model_path"):
        meshes.make_depth_backend("monocular_depth")
    with pytest.raises(BackendUnavailable, match="RGB-only"):
        meshes.make_depth_backend("sensor").depth(np.zeros((4, 4, 3), np.uint8), None, None)
    with pytest.raises(BackendUnavailable, match="endpoint"):
        scene_tree.make_tree_backend("vlm")
    with pytest.raises(ConfigError, match="unknown"):
        meshes.make_mesh_backend("embedded", {"bogus": 1})
    with pytest.raises(ConfigError, match="expected one of"):
        meshes.make_mesh_backend("nerf")


def _box(centre, size):
    return trimesh.creation.box(size).vertices + np.asarray(centre)


def test_geometric_tree_on_inside_and_floor():
    geoms = {
        "table": _box((0, 0, 0.35), (1.0, 0.6, 0.7)),
        "book": _box((0.1, 0, 0.72), (0.2, 0.15, 0.04)),          # on the table (2 cm above it)
        "mug": _box((0.1, 0.02, 0.76), (0.06, 0.06, 0.04)),       # on the book
        "bin": _box((1.5, 0, 0.2), (0.3, 0.3, 0.4)),
        "ball": _box((1.5, 0, 0.15), (0.1, 0.1, 0.1)),            # inside the bin (bottom under its rim)
        "chair": _box((-1.5, 0, 0.4), (0.4, 0.4, 0.8)),
    }
    tree = scene_tree.infer_tree(geoms, hollow={"bin"})
    assert scene_tree.infer_tree(geoms).parent_of("ball") == "floor"     # a solid bin holds nothing
    got = {e.child: (e.parent, e.relation, e.type) for e in tree.edges}
    assert got == {"table": ("floor", "on", "movable"), "book": ("table", "on", "movable"),
                   "mug": ("book", "on", "movable"), "bin": ("floor", "on", "movable"),
                   "ball": ("bin", "inside", "movable"), "chair": ("floor", "on", "movable")}
    js = tree.to_json()
    assert set(js) == {"roots", "nodes", "edges"} and js["roots"] == ["floor", "wall", "ceiling", "floor-wall"]
    assert set(js["edges"][0]) == {"child", "parent", "relation", "type"}
    assert SceneTree.from_json(js).to_json() == js


def test_fixed_set_rule_and_tree_checks():
    t = SceneTree(["lamp", "frame", "shelf", "vase", "box"],
                  [Edge("lamp", "ceiling", "hang", "fixed"), Edge("frame", "wall", "attach", "fixed"),
                   Edge("shelf", "floor", "on", "fixed"), Edge("vase", "shelf", "on"), Edge("box", "lamp", "hang")])
    assert {n for n in t.nodes if t.is_fixed(n)} == {"lamp", "frame", "box"}
    assert t.is_fixed("shelf", use_fixed_type=True) and t.is_fixed("floor")
    with pytest.raises(ValueError, match="cycle"):
        SceneTree(["a", "b"], [Edge("a", "b"), Edge("b", "a")])
    with pytest.raises(ValueError, match="relation"):
        Edge("a", "floor", "under")


def test_canonical_offsets_follow_the_official_rules():
    v = {"table": _box((0, 0, 0.40), (1.0, 0.6, 0.7)),     # floats 5 cm above the floor
         "book": _box((0, 0, 0.70), (0.2, 0.2, 0.04)),     # sunk into the table top
         "apple": _box((0, 0, 0.75), (0.05, 0.05, 0.05)),  # inside the book (moves with it)
         "pan": _box((0.3, 0, 0.5), (0.1, 0.1, 0.1)),      # hangs from the table: tops aligned + 5 mm
         "cup": _box((2, 0, -0.02), (0.1, 0.1, 0.1))}      # under the floor
    t = SceneTree(list(v), [Edge("table", "floor"), Edge("book", "table"), Edge("apple", "book", "inside"),
                            Edge("pan", "table", "hang", "fixed"), Edge("cup", "floor")])
    off = canonical.canonical_offsets(v, t)
    assert off["table"] == pytest.approx(-0.05)
    assert 0.70 - 0.02 + off["book"] == pytest.approx(0.75 + off["table"] + 0.005)     # book min z = table top + 5 mm
    assert off["apple"] == pytest.approx(off["book"])
    assert 0.55 + off["pan"] == pytest.approx(0.75 + off["table"] + 0.005)
    assert -0.07 + off["cup"] == pytest.approx(0.0)


def test_container_shell_is_open_and_the_collision_test_sees_its_inside():
    from resem3d.reconstruction.collision import pair_collisions

    rng = np.random.default_rng(2)
    # a tray 20 x 14 cm, walls 3 cm, floor at 8 mm, seen obliquely: its floor and its walls' faces
    xy = np.c_[rng.uniform(-0.1, 0.1, 1000), rng.uniform(-0.07, 0.07, 1000)]
    edge = (np.abs(xy[:, 0]) > 0.094) | (np.abs(xy[:, 1]) > 0.064)
    side = rng.integers(0, 4, 1500)
    t = rng.uniform(-1, 1, 1500)
    wall_xy = np.where((side < 2)[:, None], np.c_[np.where(side == 0, -0.1, 0.1), 0.07 * t],
                       np.c_[0.1 * t, np.where(side == 2, -0.07, 0.07)])
    pts = np.vstack([np.c_[xy[~edge], np.full((~edge).sum(), 0.008)], np.c_[xy[edge], np.full(edge.sum(), 0.03)],
                     np.c_[wall_xy, rng.uniform(0.008, 0.03, 1500)]])
    mesh, parts, floor = meshes.container_shell(pts, 0.0, trim=0)
    assert floor == pytest.approx(0.008, abs=1e-3) and mesh.bounds[1, 2] == pytest.approx(0.03, abs=1e-3)
    box = trimesh.creation.box((0.06, 0.06, 0.04)).vertices
    inside = np.eye(4)
    inside[:3, 3] = (0, 0, 0.008 + 0.005 + 0.02)          # on the inner floor + 5 mm
    through = inside.copy()
    through[0, 3] = 0.09                                   # through the wall
    hit = pair_collisions([parts, box], np.array([[np.eye(4), inside], [np.eye(4), through]]))[:, 0]
    assert hit.tolist() == [False, True]
    assert pair_collisions([mesh.convex_hull.vertices, box], np.array([np.eye(4), inside]))[0, 0]   # a hull would fill it
    proxy = scene_tree.Proxy.of("tray", pts, robust=True)
    solid = scene_tree.Proxy.of("box", np.vstack([np.c_[xy, np.full(1000, 0.03)], np.c_[wall_xy, rng.uniform(0, 0.03, 1500)]]),
                                robust=True)
    assert proxy.hollow and not solid.hollow


def _noisy_box_points(rng, top=0.10, half=0.04, sigma=0.007):
    """Visible points of a box standing on z = 0 seen from above and one side, with vertical noise."""
    t = np.c_[rng.uniform(-half, half, (600, 2)), np.full(600, top)]
    s = np.c_[rng.uniform(-half, half, 400), np.full(400, -half), rng.uniform(0, top, 400)]
    p = np.vstack([t, s])
    p[:, 2] += rng.normal(0, sigma, len(p))
    return p


def test_top_plane_height_finds_the_top_face_not_the_noise_peak():
    rng = np.random.default_rng(3)
    p = _noisy_box_points(rng)
    h = meshes.top_plane_height(p[:, 2])
    assert abs(h - 0.10) < 0.003
    assert np.percentile(p[:, 2], 98.5) > 0.11          # where a hull of the trimmed points reaches
    assert meshes.top_plane_height(np.full(30, 0.2)) == pytest.approx(0.2)
    short = np.r_[np.linspace(0.0, 0.05, 100), np.full(300, 0.047)]     # upper heights span fewer bins than the kernel
    assert meshes.top_plane_height(short) == pytest.approx(0.047, abs=0.001)


def test_flatten_top_gives_a_support_a_flat_top_at_that_height():
    rng = np.random.default_rng(3)
    p = _noisy_box_points(rng)
    dome = meshes.amodal_hull(p, 0.0, trim=1.5)
    top_faces = lambda m: sum(a for a, nz, cz in zip(m.area_faces, m.face_normals[:, 2], m.triangles_center[:, 2])
                              if nz > 0.999 and cz > m.bounds[1, 2] - 1e-6)
    assert top_faces(dome) < 0.1 * 0.08 * 0.08           # the noisy hull has (almost) no flat top
    flat = meshes.flatten_top(dome, 0.10)
    assert flat.is_volume and flat.bounds[1, 2] == pytest.approx(0.10)
    assert top_faces(flat) > 0.6 * 0.08 * 0.08            # a top face about the box's size
    assert flat.bounds[0, 2] == pytest.approx(dome.bounds[0, 2])
    assert meshes.flatten_top(flat, 0.2) is flat          # never raised
    assert meshes.flatten_top(flat, -1.0).bounds[1, 2] == pytest.approx(flat.bounds[0, 2] + 0.005)
