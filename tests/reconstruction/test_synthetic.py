"""Synthetic scenes: settled, seen, consistent ground truth (small images, rendered on CPU)."""

import numpy as np
import pytest
import trimesh

from resem3d.simulator import vulkan

pytestmark = pytest.mark.skipif(vulkan.find_icd() is None and "VK_ICD_FILENAMES" not in __import__("os").environ,
                                reason="no software Vulkan (scripts/setup_vulkan.sh)")

W, H = 160, 120


@pytest.fixture(scope="module")
def scene5():
    from resem3d.reconstruction.synthetic import make_scene

    return make_scene(5, 0, noise=False, width=W, height=H)


def test_scene_has_stacks_containers_and_visible_objects(scene5):
    from resem3d.reconstruction.synthetic import min_visible_pixels

    s = scene5
    assert len(s.objects) == 5 and s.rgb.shape == (H, W, 3) and s.depth.shape == (H, W)
    rel = {(o.relation, o.parent != "floor") for o in s.objects}
    assert ("inside", True) in rel and ("on", True) in rel and ("on", False) in rel
    assert s.objects[0].kind in ("tray", "bowl") and s.objects[1].parent == s.objects[0].name
    counts = np.bincount(s.labels.ravel(), minlength=6)[1:]
    assert counts.min() >= min_visible_pixels(W, H)
    assert [o.visible_pixels for o in s.objects] == counts.tolist()
    # collision pieces: a tray = floor + 4 walls, a bowl = disc + 14 wall boxes, solids one piece,
    # all inside the object's mesh bounds
    for o in s.objects:
        assert len(o.parts) == {"tray": 5, "bowl": 15}.get(o.kind, len(o.parts)) >= 1
        lo, hi = o.mesh.bounds
        allv = np.concatenate(o.parts)
        assert (allv >= lo - 0.003).all() and (allv <= hi + 0.003).all(), o.name
    names = {o.name for o in s.objects}
    assert all(e["parent"] in names | {"floor"} for e in s.tree["edges"])
    # children rest on their parents at the settled poses
    for o in s.objects:
        lo = o.world_mesh().vertices[:, 2].min()
        if o.parent == "floor":
            assert abs(lo) < 0.01
        elif o.relation == "on":
            assert abs(lo - s.object(o.parent).world_mesh().vertices[:, 2].max()) < 0.01


def test_depth_and_labels_agree_with_the_gt_meshes(scene5):
    from scipy.spatial import cKDTree

    from resem3d.vision.geometry import Intrinsics, backproject

    s = scene5
    k = s.intrinsics
    pts = backproject(s.depth, Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"], W, H), s.camera_pose)
    for o in s.objects:
        m = (s.labels == o.label) & (s.depth > 0)
        surf = trimesh.sample.sample_surface(o.world_mesh(), 4000, seed=0)[0]
        d = cKDTree(surf).query(pts[m])[0]
        assert np.median(d) < 0.006, (o.name, np.median(d))
    bg = (s.labels == 0) & (s.depth > 0)
    assert np.median(np.abs(pts[bg][:, 2])) < 0.0015   # background: mostly the table top at z = 0


def test_seeded_noise_and_files(scene5, tmp_path):
    from resem3d.reconstruction.synthetic import load, make_scene, save

    from resem3d.reconstruction.physics import PhysicsParams
    from resem3d.reconstruction.physics import make_scene as physics_scene

    physics_scene(PhysicsParams())        # the reconstruction's physics changes SAPIEN's process-wide config
    again = make_scene(5, 0, noise=False, width=W, height=H)
    assert np.allclose([o.pose for o in again.objects], [o.pose for o in scene5.objects], atol=1e-6)
    noisy = make_scene(5, 0, width=W, height=H)
    assert noisy.noise and np.allclose([o.pose for o in noisy.objects], [o.pose for o in scene5.objects], atol=1e-6)
    both = (noisy.depth > 0) & (scene5.depth > 0)
    diff = np.abs(noisy.depth - scene5.depth)[both]
    assert 0.001 < diff.mean() < 0.03 and (noisy.depth == 0).sum() > (scene5.depth == 0).sum()
    other = make_scene(5, 1, floor=True, noise=False, width=W, height=H)
    assert not np.allclose(other.objects[0].pose, scene5.objects[0].pose)
    folder = save(noisy, tmp_path / "s")
    for f in ("rgb.png", "depth.png", "labels.png", "intrinsics.json", "gt.json"):
        assert (folder / f).is_file()
    back = load(folder)
    assert np.array_equal(back.labels, noisy.labels) and np.array_equal(back.rgb, noisy.rgb)
    assert np.abs(back.depth - noisy.depth).max() <= 0.0005 + 1e-6
    assert np.allclose(back.camera_pose, noisy.camera_pose) and back.tree == noisy.tree
    assert np.allclose(back.objects[2].world_mesh().bounds, noisy.objects[2].world_mesh().bounds, atol=1e-6)
    assert np.allclose(back.objects[0].parts[1], noisy.objects[0].parts[1], atol=1e-6)
    with pytest.raises(ValueError):
        make_scene(0, 0)
