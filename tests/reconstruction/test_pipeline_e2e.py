"""The whole reconstruction on a synthetic RGB-D frame (boxes on a floor, one stacked),
ray-cast analytically, so the core is tested without the simulator's renderer."""

import json

import numpy as np
import pytest
import rerun as rr

from resem3d.config import ConfigError
from resem3d.perception import synthetic as syn
from resem3d.reconstruction.export import load_scene_in_sapien
from resem3d.reconstruction.lifting import ReconInputs
from resem3d.reconstruction.meshes import BackendUnavailable
from resem3d.reconstruction.pipeline import ReconOptions, reconstruct
from resem3d.reconstruction.viz import log_scene
from resem3d.vision.geometry import Intrinsics, look_at

FAST = dict(executor="inline", population=16, iterations=4, episodes=1)


def _frame():
    objs = [syn.box("big", 0.0, 0.0, (0.3, 0.25, 0.12), color=(180, 60, 60)),
            syn.box("top", 0.02, 0.01, (0.1, 0.08, 0.06), z=0.12, color=(60, 60, 200)),
            syn.box("side", 0.35, 0.1, (0.12, 0.12, 0.1), yaw=0.4, color=(60, 180, 60)),
            syn.box("small", -0.3, 0.15, (0.08, 0.08, 0.08), color=(200, 200, 40))]
    scene = syn.Scene(objs, table_extent=1.5, table_color=(120, 120, 120))
    intr = Intrinsics.from_fov(320, 240, 55)
    T = look_at((0.1, -1.0, 0.9), (0, 0.05, 0.05))
    r = scene.render(intr, T)
    labels = np.where(r.object_id == len(objs) + 1, 0, r.object_id)
    return ReconInputs(r.rgb, np.nan_to_num(r.depth, nan=0.0).astype(np.float32), (intr.fx, intr.fy, intr.cx, intr.cy),
                       T, labels, {k + 1: o.name for k, o in enumerate(objs)})


@pytest.fixture(scope="module")
def frame():
    return _frame()


def test_full_reconstruction_is_stable_exported_and_loads_in_sapien(frame, tmp_path):
    stages = []
    res = reconstruct(frame, ReconOptions(method="full", segmenter="ground_truth", **FAST), tmp_path,
                      progress=lambda s, f, **d: stages.append((s, f, d)))
    names = {o.name for o in res.objects}
    assert names == {"big", "top", "side", "small"}
    assert res.tree.parent_of("top") == "big" and res.tree.parent_of("big") == "floor"
    assert res.metrics["collision"] == 0.0 and res.metrics["stability_rate"] == 1.0
    # the frame: camera pose given, floor at world z = 0 -> the scene frame is the world frame
    assert np.allclose(res.T_scene_input, np.eye(4), atol=1e-3)
    assert res.after["big"][:3, 3] == pytest.approx([0, 0, 0.06], abs=0.015)
    assert res.after["top"][2, 3] == pytest.approx(0.15, abs=0.01)
    seen = [s for s, _, _ in stages]
    for s in ("segment", "lift", "gravity", "mesh", "tree", "canonicalise", "optimise_local", "optimise_joint", "export"):
        assert s in seen
    assert any("energy" in d and "iteration" in d for _, _, d in stages)
    doc = json.loads((tmp_path / "scene.json").read_text())
    assert {o["name"] for o in doc["objects"]} == names and doc["tree"] == res.tree.to_json()
    for o in doc["objects"]:
        assert (tmp_path / o["mesh"]).is_file() and (tmp_path / o["urdf"]).is_file() and len(o["quaternion_wxyz"]) == 4
    assert (tmp_path / "scene.glb").stat().st_size > 1000 and doc["metrics"]["collision"] == 0.0
    import sapien

    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.physx_system.set_timestep(1 / 60)
    ents = load_scene_in_sapien(tmp_path / "scene.json", scene)
    start = {n: np.array(e.pose.p) for n, e in ents.items()}
    for _ in range(120):
        scene.step()
    assert max(np.linalg.norm(np.array(e.pose.p) - start[n]) for n, e in ents.items()) < 0.01
    path = tmp_path / "log.rrd"
    stream = rr.RecordingStream("resem3d-test")
    stream.save(str(path))
    log_scene(stream, res)
    stream.flush()
    assert path.stat().st_size > 1000
    log_scene(None, res)           # no global recording: nothing happens, nothing fails


def test_raw_touches_canonicalized_separates(frame, tmp_path):
    raw = reconstruct(frame, ReconOptions(method="raw", segmenter="ground_truth", export=False), tmp_path)
    can = reconstruct(frame, ReconOptions(method="canonicalized", segmenter="ground_truth", export=False), tmp_path)
    def gap(res):
        meshes = {o.name: o.world_mesh() for o in res.objects}
        return meshes["top"].bounds[0, 2] - meshes["big"].bounds[1, 2]
    assert abs(gap(raw)) < 0.002             # lifted: the top box extruded down to big's visible top
    assert gap(can) == pytest.approx(0.005, abs=1e-6)     # canonical: on its support + 5 mm
    assert can.metrics["collision"] == 0.0
    assert raw.info["cem"] is None and can.info["cem"] is None
    assert all(np.allclose(can.before[n], can.after[n]) for n in can.after)


def test_embedded_segmenter_finds_the_four_boxes(frame, tmp_path):
    res = reconstruct(frame, ReconOptions(method="canonicalized", export=False), tmp_path)
    assert len(res.objects) == 4
    stacked = [e for e in res.tree.edges if e.parent != "floor"]
    assert len(stacked) == 1


def test_options_and_failures(frame, tmp_path):
    with pytest.raises(ConfigError, match=r"unknown setting\(s\) \['populaton'\]; known: .*population"):
        ReconOptions.from_dict({"populaton": 3})
    assert ReconOptions.from_dict({"population": "32", "method": "raw"}).population == 32
    with pytest.raises(ConfigError, match="method"):
        ReconOptions(method="best")
    with pytest.raises(ConfigError, match="executor"):
        ReconOptions(executor="cluster")

    def cancel(stage, fraction, **data):
        if stage == "tree":
            raise KeyboardInterrupt("cancelled")
    with pytest.raises(KeyboardInterrupt):
        reconstruct(frame, ReconOptions(method="raw", segmenter="ground_truth"), tmp_path, progress=cancel)
    rgb_only = ReconInputs(frame.rgb, None, frame.intrinsics, frame.pose)
    with pytest.raises(BackendUnavailable, match="RGB-only"):
        reconstruct(rgb_only, ReconOptions(), tmp_path)
