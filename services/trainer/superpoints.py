"""Superpoints: an unsupervised over-segmentation of a point cloud into small coherent pieces.

3D-STMN, the 3D-RES model 3DResT builds on (reference-facts §3.2), segments superpoints, not
points: its point mask is "the superpoint mask indexed with the point → superpoint map". ScanNet
ships superpoints (the mesh segmentator's `_vh_clean_2.0.010000.segs.json`, which the raw loader
reads); a cloud without them (the preprocessed `.npy` format, the synthetic set, a cloud sent to
`/v1/predict`) gets them from `superpoints()` here, a graph segmentation (our choice, as the raw
mesh and its normals are not there):

- the graph: each point's `k` nearest neighbours within `radius` (a k-NN graph follows the density,
  which a fixed radius does not: furniture is sampled sparser than small objects), an edge kept
  only where the two colours differ by less than `color_tol` (Euclidean, rgb in [0, 1]) and both
  points lie on the same side of the floor band (`floor_band` above the 2nd percentile of z: the
  floor, where the objects stand on it, is not joined to their feet);
- superpoints are the graph's connected components (scipy's csgraph);
- components under `min_size` points (colour noise, stray points) join their nearest larger one; a
  cloud with no component that large (noise, random points) is cut into cells of `tile`/2 instead,
  which bounds the number of superpoints by the cloud's volume;
- a component wider than 1.5·`tile` (the floor, a wall) is cut into `tile` × `tile` cells in x, y,
  so a superpoint stays local and the model's tokens cover the room evenly.

On the held-out synthetic set (seed 100, 40 validation rooms of ~5,800 points): 61 superpoints a
room, 98.3 % of the points in a superpoint whose majority is their own object, the largest
superpoint of an object holds 84 % of its points on average; 14-20 ms a room on one core.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def superpoints(xyz: np.ndarray, rgb: np.ndarray, *, k: int = 10, radius: float = 0.3, color_tol: float = 0.2,
                floor_band: float = 0.02, min_size: int = 10, tile: float = 1.0) -> np.ndarray:
    """(N, 3) points and (N, 3) colours in [0, 1] -> (N,) int64 superpoint ids 0..S−1."""
    xyz = np.asarray(xyz, np.float64)
    rgb = np.asarray(rgb, np.float64)
    n = len(xyz)
    if n <= 1:
        return np.zeros(n, np.int64)
    kk = min(k, n - 1)
    _, nb = cKDTree(xyz).query(xyz, k=kk + 1, distance_upper_bound=radius)
    i = np.repeat(np.arange(n), kk)
    j = nb[:, 1:].ravel()
    found = j < n
    i, j = i[found], j[found]
    low = xyz[:, 2] - np.percentile(xyz[:, 2], 2) < floor_band
    keep = (np.linalg.norm(rgb[i] - rgb[j], axis=1) < color_tol) & (low[i] == low[j])
    graph = coo_matrix((np.ones(int(keep.sum()), np.int8), (i[keep], j[keep])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    small = np.bincount(label)[label] < min_size
    if small.all():  # no coherent piece at all (noise, a random cloud): cells of tile / 2 instead
        label = np.unique(np.floor(xyz / (tile / 2)).astype(np.int64), axis=0, return_inverse=True)[1].reshape(-1)
    elif small.any():
        _, near = cKDTree(xyz[~small]).query(xyz[small], k=1)
        label[small] = label[~small][near]
    # cut wide components into tiles: key = (component, cell x, cell y), cell (0, 0) for the others
    m = label.max() + 1
    lo = np.full((m, 2), np.inf)
    hi = np.full((m, 2), -np.inf)
    np.minimum.at(lo, label, xyz[:, :2])
    np.maximum.at(hi, label, xyz[:, :2])
    wide = (hi - lo).max(1) > 1.5 * tile
    cell = np.floor(xyz[:, :2] / tile).astype(np.int64)
    cell[~wide[label]] = 0
    keys = np.stack([label, cell[:, 0], cell[:, 1]], 1)
    _, ids = np.unique(keys, axis=0, return_inverse=True)
    return ids.reshape(-1).astype(np.int64)
