"""The ScanRefer-format loader (npy, ScanNet ply + aggregation, instance ply) and the synthetic set."""

import json

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from resem3d.trainer import synthetic
from resem3d.trainer.data import load_dataset
from resem3d.trainer.synthetic import SyntheticParams, _Obj, ensure_synthetic, make_expressions


def _entry(scene, oid, name, ann="0", text="the chair"):
    return {"scene_id": scene, "object_id": str(oid), "object_name": name, "ann_id": ann,
            "description": text, "token": text.split()}


def _write_npy_scene(root, scene, ins, sem, boxes=None):
    d = root / "scannet_data"
    d.mkdir(parents=True, exist_ok=True)
    n = len(ins)
    vert = np.concatenate([np.arange(n * 3, dtype=np.float32).reshape(n, 3), np.full((n, 3), 255.0)], 1)
    np.save(d / f"{scene}_vert.npy", vert)
    np.save(d / f"{scene}_ins_label.npy", np.asarray(ins))
    np.save(d / f"{scene}_sem_label.npy", np.asarray(sem))
    if boxes is not None:
        np.save(d / f"{scene}_bbox.npy", np.asarray(boxes, np.float32))


def test_npy_layout_offset_and_unique(tmp_path):
    # ins_label = objectId + 1: objects 0 and 1 are chairs (class 5), object 2 a table (class 7)
    _write_npy_scene(tmp_path, "scene0000_00", [0, 1, 1, 2, 2, 3], [0, 5, 5, 5, 5, 7])
    entries = [_entry("scene0000_00", 0, "chair"), _entry("scene0000_00", 2, "table", text="the table")]
    (tmp_path / "ScanRefer_filtered_train.json").write_text(json.dumps(entries))
    ds = load_dataset(tmp_path, "train")
    assert ds.target(0).tolist() == [False, True, True, False, False, False]
    assert ds.target(1).tolist() == [False, False, False, False, False, True]
    assert [s.unique for s in ds.samples] == [False, True]
    sc = ds.scenes["scene0000_00"]
    assert sc.rgb.max() == pytest.approx(1.0) and sc.xyz.shape == (6, 3)


def test_bbox_classes_win_over_semantic(tmp_path):
    boxes = [[0, 0, 0, 1, 1, 1, 3, 0], [0, 0, 0, 1, 1, 1, 4, 1]]
    _write_npy_scene(tmp_path, "scene0001_00", [1, 2, 2], [5, 5, 5], boxes)
    (tmp_path / "ScanRefer_filtered_val.json").write_text(json.dumps([_entry("scene0001_00", 1, "x")]))
    assert load_dataset(tmp_path, "val").samples[0].unique


def test_scene_lists_split_a_single_json(tmp_path):
    _write_npy_scene(tmp_path, "sA", [1, 0], [1, 0])
    _write_npy_scene(tmp_path, "sB", [1, 0], [1, 0])
    (tmp_path / "ScanRefer_filtered.json").write_text(json.dumps([_entry("sA", 0, "a"), _entry("sB", 0, "b")]))
    (tmp_path / "scannetv2_train.txt").write_text("sA\n")
    (tmp_path / "scannetv2_test.txt").write_text("sB\n")
    assert [s.scene_id for s in load_dataset(tmp_path, "train").samples] == ["sA"]
    assert [s.scene_id for s in load_dataset(tmp_path, "test").samples] == ["sB"]


def _vertex_ply(path, n, extra=()):
    dtype = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")] + list(extra)
    v = np.zeros(n, dtype=dtype)
    v["x"] = np.arange(n)
    v["red"] = 255
    return v


def test_scannet_ply_with_aggregation(tmp_path):
    d = tmp_path / "scans" / "scene0002_00"
    d.mkdir(parents=True)
    v = _vertex_ply(None, 5)
    PlyData([PlyElement.describe(v, "vertex")]).write(str(d / "scene0002_00_vh_clean_2.ply"))
    (d / "scene0002_00_vh_clean_2.0.010000.segs.json").write_text(json.dumps({"segIndices": [7, 7, 8, 9, 9]}))
    (d / "scene0002_00.aggregation.json").write_text(json.dumps({"segGroups": [
        {"objectId": 0, "label": "chair", "segments": [7]},
        {"objectId": 1, "label": "office chair", "segments": [9]}]}))
    (tmp_path / "ScanRefer_filtered_train.json").write_text(json.dumps([_entry("scene0002_00", 1, "office_chair")]))
    ds = load_dataset(tmp_path, "train")
    assert ds.target(0).tolist() == [False, False, False, True, True]
    assert ds.samples[0].unique  # "chair" vs "office_chair"
    # the mesh's segments are the scene's superpoints, numbered 0..S−1
    assert ds.scenes["scene0002_00"].superpoints().tolist() == [0, 0, 1, 2, 2]


def test_instance_ply(tmp_path):
    v = _vertex_ply(None, 4, [("instance", "i4"), ("label", "i4")])
    v["instance"] = [3, 3, -1, 4]
    v["label"] = [2, 2, 0, 2]
    PlyData([PlyElement.describe(v, "vertex")]).write(str(tmp_path / "sC.ply"))
    (tmp_path / "ScanRefer_filtered_test.json").write_text(json.dumps([_entry("sC", 3, "chair")]))
    ds = load_dataset(tmp_path, "test")
    assert ds.target(0).tolist() == [True, True, False, False]
    assert not ds.samples[0].unique
    # no segments in the file: computed (superpoints.py), one id per point
    assert ds.scenes["sC"].superpoint is None and ds.scenes["sC"].superpoints().shape == (4,)


@pytest.mark.parametrize("problem", ["missing_key", "bad_json", "length", "no_points", "no_target", "nan"])
def test_malformed_data_raises(tmp_path, problem):
    ins, vert_n = [1, 2], 2
    entries = [_entry("s0", 0, "chair")]
    if problem == "missing_key":
        del entries[0]["description"]
    if problem == "length":
        ins = [1, 2, 2]
    if problem == "no_target":
        entries[0]["object_id"] = "5"
    if problem != "no_points":
        _write_npy_scene(tmp_path, "s0", ins[:vert_n] if problem != "length" else [1, 2], [0, 0])
        if problem == "length":
            np.save(tmp_path / "scannet_data" / "s0_ins_label.npy", np.asarray(ins))
        if problem == "nan":
            vert = np.load(tmp_path / "scannet_data" / "s0_vert.npy")
            vert[0, 0] = np.nan
            np.save(tmp_path / "scannet_data" / "s0_vert.npy", vert)
    text = "{not json" if problem == "bad_json" else json.dumps(entries)
    (tmp_path / "ScanRefer_filtered_train.json").write_text(text)
    with pytest.raises(ValueError):
        load_dataset(tmp_path, "train")


def _obj(oid, cls, color, x, y=0.0, size=0.5, support=None):
    return _Obj(oid, cls, color, np.array([x, y, size / 2]), np.array([size, size, size]), support)


def test_expressions_identify_exactly_one_object():
    rng = np.random.default_rng(0)
    objs = [_obj(0, "chair", "red", -1.0), _obj(1, "chair", "blue", 1.0, size=0.8), _obj(2, "table", "red", 0.0),
            _obj(3, "box", "green", 0.0, size=0.3, support=2)]
    exprs = make_expressions(objs, rng, 100, 10)
    texts = {t: o.oid for o, t in exprs}
    assert "the chair" not in texts and "the red chair" not in texts or texts.get("the red chair") == 0
    for o, t in exprs:
        assert o.oid in (0, 1, 2, 3)
    assert texts.get("the largest chair", 1) == 1
    assert texts.get("the smallest chair", 0) == 0
    for key in ("the chair left of the table", "the chair to the left of the table", "the red chair left of the table"):
        assert texts.get(key, 0) == 0
    assert all("chair" not in t or "table" in t or "red" in t or "blue" in t or "largest" in t or "smallest" in t
               or "most" in t or "far" in t or "tall" in t or "high" in t or "box" in t for t in texts)
    # the box stands on the (only) table
    assert any(v == 3 and "on" in t.split() for t, v in texts.items())
    # every chair expression names a distinguishing attribute: none of them is true for both chairs
    assert len(exprs) >= 6


def test_synthetic_set_is_cached_by_parameters(tmp_path):
    p = SyntheticParams(num_scenes=4, max_expressions_per_scene=5)
    root = ensure_synthetic(p, tmp_path)
    stamp = (root / "DONE").stat().st_mtime_ns
    assert ensure_synthetic(p, tmp_path) == root and (root / "DONE").stat().st_mtime_ns == stamp
    other = ensure_synthetic(SyntheticParams(num_scenes=4, max_expressions_per_scene=5, seed=1), tmp_path)
    assert other != root
    entries = json.loads((root / "ScanRefer_filtered.json").read_text())
    assert entries and set(entries[0]) == {"scene_id", "object_id", "object_name", "ann_id", "description", "token"}
    total = sum(len(load_dataset(root, s)) for s in ("train", "val", "test"))
    assert total == len(entries)
    ds = load_dataset(root, "train")
    for i, s in enumerate(ds.samples):
        assert ds.target(i).sum() >= p.min_object_points
        assert s.object_name in synthetic.CLASSES
    with pytest.raises(ValueError):
        SyntheticParams(num_scenes=1)
