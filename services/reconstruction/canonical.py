"""Support canonicalisation: vertical offsets that set every object onto its support.

The official `place_to_ground` (reference §2.6) with z up, walked breadth-first from the
roots so a parent is placed before its children:
- children of "floor" / "floor-wall": the lowest vertex goes to the floor plane z = `floor_z`;
- "on" (and "on-attach", and "attach" to an object): the child's min z = its parent's
  max z (after the parent's own offset) + `gap` (5 mm);
- "inside": the child takes its parent's offset (it moves with its container);
- "hang": the child's max z = its parent's max z + `gap`;
- children of "wall" / "ceiling": shifted by the reference offset = the median of the
  floor children's offsets that are > 0.05 m (else the median of all of them, else 0),
  clamped so that their min z stays >= the floor; the ceiling height is
  max(scene max z, 1.8 m) and ceiling children above it are pushed down under it.
Only z changes; x, y and orientation are untouched.
"""

from __future__ import annotations

import numpy as np

from resem3d.reconstruction.scene_tree import SceneTree

CEILING_MIN = 1.8


def canonical_offsets(vertices: dict[str, np.ndarray], tree: SceneTree, *, gap: float = 0.005,
                      floor_z: float = 0.0) -> dict[str, float]:
    """{name: dz} for every node of `tree` (world vertices per name, z up)."""
    zmin = {n: float(np.min(np.asarray(v)[:, 2])) for n, v in vertices.items()}
    zmax = {n: float(np.max(np.asarray(v)[:, 2])) for n, v in vertices.items()}
    missing = sorted(set(tree.nodes) - set(vertices))
    if missing:
        raise ValueError(f"canonical_offsets: no vertices for nodes {missing}")
    off: dict[str, float] = {}
    deferred: list[str] = []
    for n in tree.bfs():
        e = tree.edge_of(n)
        parent = e.parent if e else "floor"
        rel = e.relation if e else "on"
        if parent in ("floor", "floor-wall"):
            off[n] = floor_z - zmin[n]
        elif parent in ("wall", "ceiling"):
            deferred.append(n)
            continue
        elif parent not in off:      # under a deferred wall/ceiling child: placed with it below
            deferred.append(n)
            continue
        elif rel == "inside":
            off[n] = off[parent]
        elif rel == "hang":
            off[n] = zmax[parent] + off[parent] + gap - zmax[n]
        else:                        # on, on-attach, attach to an object
            off[n] = zmax[parent] + off[parent] + gap - zmin[n]
    if deferred:
        floor_kids = [off[c] for c in tree.nodes if c in off and (tree.parent_of(c) or "floor") in ("floor", "floor-wall")]
        big = [o for o in floor_kids if o > 0.05]
        ref = float(np.median(big)) if big else (float(np.median(floor_kids)) if floor_kids else 0.0)
        top = max([zmax[n] + off.get(n, 0.0) for n in tree.nodes] + [CEILING_MIN])
        for n in deferred:
            parent = tree.parent_of(n)
            if parent in ("wall", "ceiling"):
                o = max(ref, floor_z - zmin[n])
                if parent == "ceiling" and zmax[n] + o > top:
                    o = top - zmax[n]
                off[n] = o
            elif parent in off:
                off[n] = off[parent] if tree.edge_of(n).relation == "inside" else zmax[parent] + off[parent] + gap - zmin[n]
            else:
                off[n] = 0.0
    return off
