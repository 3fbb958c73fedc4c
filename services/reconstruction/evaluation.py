"""Ground-truth metrics of a reconstruction: Chamfer distance, F-score, B-IoU, tree accuracy.

The same definitions for every method (`raw`, `canonicalized`, `full`); both scenes are
given as lists of meshes already posed in one frame, the ground truth's world frame (z up,
gravity-aligned), so the reconstruction's scene frame must be mapped back first (its
``T_scene_input`` inverted; with a camera pose the input frame is the world).

- Surface samples: `n_points` points drawn uniformly by area over the union of a scene's
  object surfaces (every face of every mesh; the support surface is not part of either
  scene), seeded.
- Chamfer distance (metres): the symmetric mean of nearest-neighbour distances,
  CD = ( mean_{p in P} min_{g in G} |p - g| + mean_{g in G} min_{p in P} |g - p| ) / 2,
  with P the reconstruction's samples and G the ground truth's.
- F-score at threshold tau (default 5 cm): precision = fraction of P within tau of G,
  recall = fraction of G within tau of P, F = 2 P R / (P + R) (0 when both are 0).
- B-IoU: objects are matched one to one, by maximum mask overlap when an overlap matrix
  (reconstructed x GT pixel counts, e.g. from a shared instance-label image) is given,
  else by the Hungarian assignment on AABB-centre distances (scipy's
  linear_sum_assignment) with pairs farther than `max_match_distance` (0.15 m) left
  unmatched; a matched pair scores the IoU of the two axis-aligned boxes in the
  gravity-aligned (world, z-up) frame; B-IoU = sum of matched IoUs / max(#GT, #rec), so a
  missed or a spurious object counts 0.
- Tree accuracy: the fraction of GT edges (child -> parent, relation) that the
  reconstruction's tree holds for the matched objects ("floor" matches "floor");
  `parent_accuracy` ignores the relation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh

FSCORE_THRESHOLD = 0.05
N_POINTS = 20000
MAX_MATCH_DISTANCE = 0.15


def sample_surface(meshes: Sequence[trimesh.Trimesh], n: int = N_POINTS, seed: int = 0) -> np.ndarray:
    """`n` points uniform by area over the union of the meshes' faces (n x 3)."""
    meshes = [m for m in meshes if len(m.faces)]
    if not meshes:
        return np.zeros((0, 3))
    tris = np.concatenate([m.triangles for m in meshes])
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if area.sum() <= 0:
        return np.concatenate([m.vertices for m in meshes])[:n].astype(float)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(tris), size=n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[idx] + u[:, None] * (b[idx] - a[idx]) + v[:, None] * (c[idx] - a[idx])


def chamfer_fscore(pred: np.ndarray, gt: np.ndarray, threshold: float = FSCORE_THRESHOLD) -> dict:
    """Chamfer distance, F-score, precision and recall between two point sets (module docstring)."""
    from scipy.spatial import cKDTree

    pred, gt = np.asarray(pred, float), np.asarray(gt, float)
    if len(pred) == 0 or len(gt) == 0:
        return {"chamfer_m": float("inf"), "fscore": 0.0, "precision": 0.0, "recall": 0.0}
    d_pg = cKDTree(gt).query(pred)[0]
    d_gp = cKDTree(pred).query(gt)[0]
    precision = float((d_pg < threshold).mean())
    recall = float((d_gp < threshold).mean())
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"chamfer_m": float((d_pg.mean() + d_gp.mean()) / 2), "fscore": float(f),
            "precision": precision, "recall": recall}


def aabb(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(mesh.vertices, float)
    return v.min(0), v.max(0)


def aabb_iou(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    """IoU of two axis-aligned boxes given as (lo, hi)."""
    alo, ahi = np.asarray(a[0], float), np.asarray(a[1], float)
    blo, bhi = np.asarray(b[0], float), np.asarray(b[1], float)
    inter = np.prod(np.clip(np.minimum(ahi, bhi) - np.maximum(alo, blo), 0, None))
    union = np.prod(ahi - alo) + np.prod(bhi - blo) - inter
    return float(inter / union) if union > 0 else 0.0


def match_objects(pred_boxes: Sequence[tuple], gt_boxes: Sequence[tuple], overlap: np.ndarray | None = None,
                  max_distance: float = MAX_MATCH_DISTANCE) -> list[tuple[int, int]]:
    """One-to-one (pred index, gt index) pairs: by maximum overlap when `overlap` (P x G) is
    given (pairs with no overlap are left out), else Hungarian on box-centre distances
    (pairs farther than `max_distance` left out)."""
    from scipy.optimize import linear_sum_assignment

    P, G = len(pred_boxes), len(gt_boxes)
    if P == 0 or G == 0:
        return []
    if overlap is not None:
        ov = np.asarray(overlap, float)
        if ov.shape != (P, G):
            raise ValueError(f"overlap is {ov.shape}, expected ({P}, {G})")
        rows, cols = linear_sum_assignment(-ov)
        return [(int(r), int(c)) for r, c in zip(rows, cols) if ov[r, c] > 0]
    pc = np.array([(np.asarray(lo) + np.asarray(hi)) / 2 for lo, hi in pred_boxes])
    gc = np.array([(np.asarray(lo) + np.asarray(hi)) / 2 for lo, hi in gt_boxes])
    cost = np.linalg.norm(pc[:, None] - gc[None], axis=2)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if cost[r, c] <= max_distance]


def mask_overlap(pred_masks: Sequence[np.ndarray], gt_labels: np.ndarray, gt_ids: Sequence[int]) -> np.ndarray:
    """P x G pixel counts of each predicted mask on each GT label id."""
    out = np.zeros((len(pred_masks), len(gt_ids)))
    for i, m in enumerate(pred_masks):
        vals = gt_labels[np.asarray(m, bool)]
        for j, gid in enumerate(gt_ids):
            out[i, j] = np.count_nonzero(vals == gid)
    return out


def b_iou(pred_meshes: Sequence[trimesh.Trimesh], gt_meshes: Sequence[trimesh.Trimesh],
          overlap: np.ndarray | None = None, matches: list[tuple[int, int]] | None = None,
          max_distance: float = MAX_MATCH_DISTANCE) -> dict:
    """Mean matched AABB IoU over max(#GT, #rec) (module docstring) and the matches used."""
    pb = [aabb(m) for m in pred_meshes]
    gb = [aabb(m) for m in gt_meshes]
    if matches is None:
        matches = match_objects(pb, gb, overlap, max_distance)
    ious = [aabb_iou(pb[i], gb[j]) for i, j in matches]
    denom = max(len(pb), len(gb))
    return {"b_iou": float(sum(ious) / denom) if denom else 1.0, "matches": matches,
            "matched_iou": [float(v) for v in ious], "n_rec": len(pb), "n_gt": len(gb)}


def tree_accuracy(pred_tree: dict, gt_tree: dict, name_map: dict[str, str] | None = None) -> dict:
    """Fraction of GT edges reproduced (module docstring); name_map: reconstructed name -> GT name."""
    name_map = dict(name_map or {})
    pred = {}
    for e in pred_tree.get("edges", []):
        child = name_map.get(e["child"], e["child"])
        parent = e["parent"] if e["parent"] in ("floor", "wall", "ceiling", "floor-wall") else \
            name_map.get(e["parent"], e["parent"])
        pred[child] = (parent, e["relation"])
    edges = gt_tree.get("edges", [])
    if not edges:
        return {"tree_accuracy": 1.0, "parent_accuracy": 1.0}
    full = sum(pred.get(e["child"]) == (e["parent"], e["relation"]) for e in edges)
    parent = sum(pred.get(e["child"], (None,))[0] == e["parent"] for e in edges)
    return {"tree_accuracy": full / len(edges), "parent_accuracy": parent / len(edges)}


def evaluate(pred_meshes: Sequence[trimesh.Trimesh], gt_meshes: Sequence[trimesh.Trimesh], *,
             overlap: np.ndarray | None = None, matches: list[tuple[int, int]] | None = None,
             threshold: float = FSCORE_THRESHOLD, n_points: int = N_POINTS, seed: int = 0) -> dict:
    """Chamfer, F-score (with precision, recall) and B-IoU of posed meshes in one frame."""
    out = chamfer_fscore(sample_surface(pred_meshes, n_points, seed), sample_surface(gt_meshes, n_points, seed + 1),
                         threshold)
    out.update(b_iou(pred_meshes, gt_meshes, overlap, matches))
    return out
