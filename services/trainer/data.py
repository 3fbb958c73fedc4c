"""Loading a referring-expression set in the ScanRefer format.

Accepted layout under a dataset root:

- Expressions: ``ScanRefer_filtered_{split}.json`` when present, else ``ScanRefer_filtered.json``
  (or ``ScanRefer.json``) split by scene: with ``scannetv2_{split}.txt`` scene lists when present,
  else a deterministic split of the sorted scene ids (80/10/10 by a sha1 of the scene id).
  Each entry needs scene_id, object_id, object_name, ann_id and description (token is optional).
- Point clouds, first match per scene:
  1. ``scannet_data/<scene>_vert.npy`` (N, 6 xyz rgb, rgb in 0-255 as ScanRefer preprocesses it) with
     ``<scene>_ins_label.npy`` (N,) and optionally ``_sem_label.npy`` (N,) and ``_bbox.npy`` (K, 8 with
     the class in column 6 and the objectId in column 7). Instance ids follow ScanRefer/VoteNet's
     ``load_scannet_data.py``: ins_label = objectId + 1 (0 = none), so the target is
     ins_label == object_id + 1.
  2. ``scans/<scene>/<scene>_vh_clean_2.ply`` (vertex x, y, z, red, green, blue) with
     ``<scene>_vh_clean_2.0.010000.segs.json`` (segIndices) and ``<scene>.aggregation.json`` or
     ``<scene>_vh_clean.aggregation.json`` (segGroups with objectId, label, segments): the target is
     the vertices whose segment belongs to the group with objectId == object_id.
  3. ``<scene>.ply`` or ``scans/<scene>.ply`` with vertex x, y, z, red, green, blue and an integer
     ``instance`` (or ``instance_id``/``objectId``) property, optionally ``label``/``semantic``/``sem``:
     the target is instance == object_id.
  Colours become floats in [0, 1].
- Object classes (for the unique/multiple split, ScanRefer's `_get_unique_multiple_lookup`):
  the bbox class column when present, else the aggregation's label, else the most common semantic
  label of the object's points, else the expressions' object_name. An expression is `unique` iff
  its target's class occurs exactly once among the scene's objects.

Malformed data (missing files or fields, shapes that disagree, targets with no point) raise
ValueError naming the file and what is wrong.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SPLITS = ("train", "val", "test")
REQUIRED_KEYS = ("scene_id", "object_id", "object_name", "ann_id", "description")


@dataclass
class Scene:
    scene_id: str
    xyz: np.ndarray          # (N, 3) float32
    rgb: np.ndarray          # (N, 3) float32 in [0, 1]
    instance: np.ndarray     # (N,) int64, already in the JSON's object_id numbering (-1 = none)
    object_class: dict[int, str] = field(default_factory=dict)
    superpoint: np.ndarray | None = None   # (N,) int64 0..S−1: ScanNet's segments, else computed on first use

    def mask(self, object_id: int) -> np.ndarray:
        return self.instance == object_id

    def superpoints(self) -> np.ndarray:
        """The point → superpoint map (superpoints.py), computed once when the files had none."""
        if self.superpoint is None:
            from resem3d.trainer.superpoints import superpoints

            self.superpoint = superpoints(self.xyz, self.rgb)
        return self.superpoint


@dataclass(frozen=True)
class Sample:
    scene_id: str
    object_id: int
    object_name: str
    ann_id: str
    description: str
    unique: bool


@dataclass
class RefDataset:
    root: Path
    split: str
    samples: list[Sample]
    scenes: dict[str, Scene]

    def __len__(self) -> int:
        return len(self.samples)

    def target(self, i: int) -> np.ndarray:
        s = self.samples[i]
        return self.scenes[s.scene_id].mask(s.object_id)


def _read_json_list(path: Path) -> list[dict]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of ScanRefer entries, got {type(data).__name__}")
    for k, e in enumerate(data):
        if not isinstance(e, dict):
            raise ValueError(f"{path}: entry {k} is not an object")
        missing = [key for key in REQUIRED_KEYS if key not in e]
        if missing:
            raise ValueError(f"{path}: entry {k} lacks {missing}")
        if not isinstance(e["description"], str) or not e["description"].strip():
            raise ValueError(f"{path}: entry {k} has an empty description")
        try:
            int(e["object_id"])
        except (TypeError, ValueError):
            raise ValueError(f"{path}: entry {k} has a non-integer object_id {e['object_id']!r}") from None
    return data


def _hash_split(scene_id: str) -> str:
    h = int(hashlib.sha1(scene_id.encode()).hexdigest()[:8], 16) % 10
    return "train" if h < 8 else ("val" if h == 8 else "test")


def load_entries(root: Path, split: str) -> list[dict]:
    if split not in SPLITS:
        raise ValueError(f"split {split!r} is not one of {SPLITS}")
    per_split = root / f"ScanRefer_filtered_{split}.json"
    if per_split.is_file():
        return _read_json_list(per_split)
    for name in ("ScanRefer_filtered.json", "ScanRefer.json"):
        full = root / name
        if full.is_file():
            entries = _read_json_list(full)
            lst = root / f"scannetv2_{split}.txt"
            if lst.is_file():
                keep = {line.strip() for line in lst.read_text().splitlines() if line.strip()}
                return [e for e in entries if e["scene_id"] in keep]
            return [e for e in entries if _hash_split(e["scene_id"]) == split]
    raise ValueError(f"{root}: no ScanRefer_filtered_{split}.json nor ScanRefer_filtered.json")


def _mode(values: np.ndarray) -> int:
    vals, counts = np.unique(values, return_counts=True)
    return int(vals[np.argmax(counts)])


def _load_npy(root: Path, scene_id: str) -> Scene | None:
    d = root / "scannet_data"
    vert_p = d / f"{scene_id}_vert.npy"
    if not vert_p.is_file():
        return None
    ins_p = d / f"{scene_id}_ins_label.npy"
    if not ins_p.is_file():
        raise ValueError(f"{ins_p}: missing (needed beside {vert_p.name})")
    vert = np.load(vert_p)
    if vert.ndim != 2 or vert.shape[1] < 6 or vert.shape[0] == 0:
        raise ValueError(f"{vert_p}: expected an (N, 6) array of xyz rgb, got {vert.shape}")
    ins = np.load(ins_p).astype(np.int64).ravel()
    if ins.shape[0] != vert.shape[0]:
        raise ValueError(f"{ins_p}: {ins.shape[0]} labels for {vert.shape[0]} points")
    instance = ins - 1  # ins_label = objectId + 1
    classes: dict[int, str] = {}
    bbox_p = d / f"{scene_id}_bbox.npy"
    sem_p = d / f"{scene_id}_sem_label.npy"
    if bbox_p.is_file():
        bbox = np.load(bbox_p)
        if bbox.ndim != 2 or bbox.shape[1] < 8:
            raise ValueError(f"{bbox_p}: expected (K, 8) boxes, got {bbox.shape}")
        classes = {int(b[7]): str(int(b[6])) for b in bbox}
    elif sem_p.is_file():
        sem = np.load(sem_p).ravel()
        if sem.shape[0] != vert.shape[0]:
            raise ValueError(f"{sem_p}: {sem.shape[0]} labels for {vert.shape[0]} points")
        classes = {int(i): str(_mode(sem[instance == i])) for i in np.unique(instance) if i >= 0}
    return _scene(scene_id, vert[:, :3], vert[:, 3:6], instance, classes, vert_p)


def _scene(scene_id, xyz, rgb, instance, classes, src) -> Scene:
    xyz = np.asarray(xyz, np.float32)
    rgb = np.asarray(rgb, np.float32)
    if not (np.isfinite(xyz).all() and np.isfinite(rgb).all()):
        raise ValueError(f"{src}: NaN or infinite coordinates or colours")
    if rgb.max(initial=0) > 1.0:
        rgb = rgb / 255.0
    return Scene(scene_id, xyz, np.clip(rgb, 0, 1), np.asarray(instance, np.int64), classes)


def _ply_vertices(path: Path):
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
    except Exception as exc:  # plyfile raises several kinds for broken files
        raise ValueError(f"{path}: not a readable PLY file ({exc})") from None
    if "vertex" not in ply:
        raise ValueError(f"{path}: no vertex element")
    v = ply["vertex"].data
    names = v.dtype.names
    for key in ("x", "y", "z", "red", "green", "blue"):
        if key not in names:
            raise ValueError(f"{path}: vertex lacks property {key!r} (has {list(names)})")
    xyz = np.stack([v["x"], v["y"], v["z"]], 1)
    rgb = np.stack([v["red"], v["green"], v["blue"]], 1).astype(np.float32)
    return xyz, rgb, v, names


def _load_scannet_raw(root: Path, scene_id: str) -> Scene | None:
    d = root / "scans" / scene_id
    ply_p = d / f"{scene_id}_vh_clean_2.ply"
    if not ply_p.is_file():
        return None
    segs_p = d / f"{scene_id}_vh_clean_2.0.010000.segs.json"
    agg_p = next((p for p in (d / f"{scene_id}.aggregation.json", d / f"{scene_id}_vh_clean.aggregation.json")
                  if p.is_file()), None)
    if not segs_p.is_file() or agg_p is None:
        raise ValueError(f"{d}: {ply_p.name} needs {segs_p.name} and {scene_id}.aggregation.json")
    xyz, rgb, _, _ = _ply_vertices(ply_p)
    seg = np.asarray(json.loads(segs_p.read_text()).get("segIndices", []), np.int64)
    if seg.shape[0] != xyz.shape[0]:
        raise ValueError(f"{segs_p}: {seg.shape[0]} segment indices for {xyz.shape[0]} vertices")
    groups = json.loads(agg_p.read_text()).get("segGroups")
    if not isinstance(groups, list):
        raise ValueError(f"{agg_p}: no segGroups list")
    instance = np.full(xyz.shape[0], -1, np.int64)
    classes = {}
    for g in groups:
        try:
            oid, label, segments = int(g["objectId"]), str(g["label"]), list(g["segments"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{agg_p}: a segGroup lacks objectId, label or segments") from None
        instance[np.isin(seg, segments)] = oid
        classes[oid] = label.strip().lower().replace(" ", "_")
    scene = _scene(scene_id, xyz, rgb, instance, classes, ply_p)
    scene.superpoint = np.unique(seg, return_inverse=True)[1].reshape(-1).astype(np.int64)  # the mesh's segments
    return scene


def _load_instance_ply(root: Path, scene_id: str) -> Scene | None:
    ply_p = next((p for p in (root / f"{scene_id}.ply", root / "scans" / f"{scene_id}.ply") if p.is_file()), None)
    if ply_p is None:
        return None
    xyz, rgb, v, names = _ply_vertices(ply_p)
    key = next((k for k in ("instance", "instance_id", "objectId") if k in names), None)
    if key is None:
        raise ValueError(f"{ply_p}: vertex lacks an instance property (instance, instance_id or objectId)")
    instance = np.asarray(v[key], np.int64)
    sem_key = next((k for k in ("label", "semantic", "sem") if k in names), None)
    classes = {}
    if sem_key is not None:
        sem = np.asarray(v[sem_key])
        classes = {int(i): str(_mode(sem[instance == i])) for i in np.unique(instance) if i >= 0}
    return _scene(scene_id, xyz, rgb, instance, classes, ply_p)


def load_scene(root: Path, scene_id: str) -> Scene:
    for loader in (_load_npy, _load_scannet_raw, _load_instance_ply):
        scene = loader(root, scene_id)
        if scene is not None:
            return scene
    raise ValueError(f"{root}: no point cloud for {scene_id} (looked for scannet_data/{scene_id}_vert.npy, "
                     f"scans/{scene_id}/{scene_id}_vh_clean_2.ply, {scene_id}.ply)")


def load_dataset(root: str | Path, split: str, max_expressions: int | None = None) -> RefDataset:
    """Expressions of `split` with their scenes; `max_expressions` keeps the first ones (scene order)."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"dataset folder {root} does not exist")
    entries = load_entries(root, split)
    if not entries:
        raise ValueError(f"{root}: split {split!r} has no expression")
    if max_expressions is not None:
        entries = entries[:max_expressions]
    scenes: dict[str, Scene] = {}
    for sid in sorted({e["scene_id"] for e in entries}):
        scenes[sid] = load_scene(root, sid)
    # Fill classes the scene files did not give from the expressions' object_name.
    for e in entries:
        sc = scenes[e["scene_id"]]
        sc.object_class.setdefault(int(e["object_id"]), str(e["object_name"]))
    samples = []
    for e in entries:
        sc = scenes[e["scene_id"]]
        oid = int(e["object_id"])
        if not sc.mask(oid).any():
            raise ValueError(f"{root}: {e['scene_id']} object {oid} (ann {e['ann_id']}) has no point")
        counts = Counter(sc.object_class.values())
        unique = counts[sc.object_class[oid]] == 1
        samples.append(Sample(e["scene_id"], oid, str(e["object_name"]), str(e["ann_id"]),
                              e["description"].strip(), unique))
    return RefDataset(root, split, samples, scenes)
