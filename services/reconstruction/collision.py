"""Pairwise interpenetration by convex hulls: a batched boolean GJK in numpy (reference §2.4).

Each object's collision proxy is the single convex hull of its mesh vertices, moved by
its pose. For a batch of pairs (A, B), GJK walks the Minkowski difference A - B: the
initial direction is the difference of the vertex means, the support is the argmax dot
product over the hull vertices, at most `max_iter` = 32 iterations with eps = 1e-7. A pair
collides when the simplex encloses the origin or the search direction vanishes (the
origin lies on a simplex feature: touching counts), and a pair still unresolved after 32
iterations is counted as colliding, as in the official code. No distance threshold, no
penetration depth: a boolean per pair.

Vectorised over all pairs at once (every simplex size is handled for all pairs holding
it in one numpy step); an axis-aligned bounding-box test first drops pairs that cannot
touch. `count_collisions` sums over an object set per candidate (the energy's
penetration terms); `pair_collisions` gives the boolean matrix (the metrics).
"""

from __future__ import annotations

import numpy as np

MAX_ITER = 32
EPS = 1e-7


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _support(A: np.ndarray, B: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Support point of A - B in direction d (per row)."""
    dv = d[:, :, None]
    ia = np.matmul(A, dv)[..., 0].argmax(1)
    ib = np.matmul(B, dv)[..., 0].argmin(1)
    r = np.arange(len(d))
    return A[r, ia] - B[r, ib]


def _line(a, b):
    """Simplex [b, a] (a newest): (S (m,4,3), k, d)."""
    m = len(a)
    ab, ao = b - a, -a
    t = _dot(ab, ao) > 0
    S = np.zeros((m, 4, 3))
    S[:, 0] = np.where(t[:, None], b, a)
    S[:, 1] = a
    d = np.where(t[:, None], np.cross(np.cross(ab, ao), ab), ao)
    k = np.where(t, 2, 1)
    return S, k, d, np.zeros(m, bool)


def _triangle(a, b, c, eps):
    """Simplex [c, b, a] (a newest): (S, k, d, on) where on = the origin lies on the triangle."""
    m = len(a)
    ab, ac, ao = b - a, c - a, -a
    abc = np.cross(ab, ac)
    out_ac = _dot(np.cross(abc, ac), ao) > 0
    out_ab = _dot(np.cross(ab, abc), ao) > 0
    edge_ac = out_ac & (_dot(ac, ao) > 0)
    star = (out_ac & ~edge_ac) | (~out_ac & out_ab)
    face = ~out_ac & ~out_ab
    S = np.zeros((m, 4, 3))
    k = np.zeros(m, int)
    d = np.zeros((m, 3))
    on = np.zeros(m, bool)
    if edge_ac.any():
        i = edge_ac
        S[i, 0], S[i, 1] = c[i], a[i]
        d[i] = np.cross(np.cross(ac[i], ao[i]), ac[i])
        k[i] = 2
    if star.any():
        i = star
        S[i], k[i], d[i], _ = _line(a[i], b[i])
    if face.any():
        i = face
        s = _dot(abc[i], ao[i])
        S[i, 0], S[i, 1], S[i, 2] = c[i], b[i], a[i]
        d[i] = abc[i] * np.where(s >= 0, 1.0, -1.0)[:, None]
        k[i] = 3
        on[i] = np.abs(s) <= eps * np.maximum(np.linalg.norm(abc[i], axis=1), 1e-300)
    return S, k, d, on


def _tetra(a, b, c, dd, eps):
    """Simplex [dd, c, b, a] (a newest): (S, k, d, inside)."""
    m = len(a)
    ao = -a
    S = np.zeros((m, 4, 3))
    k = np.zeros(m, int)
    d = np.zeros((m, 3))
    inside = np.zeros(m, bool)
    vol = _dot(b - a, np.cross(c - a, dd - a))
    flat = np.abs(vol) < 1e-18
    todo = ~flat
    if flat.any():
        S[flat], k[flat], d[flat], inside[flat] = _triangle(a[flat], b[flat], c[flat], eps)
    for q, r, opp in ((b, c, dd), (c, dd, b), (dd, b, c)):
        n = np.cross(q - a, r - a)
        n = n * np.where(_dot(n, opp - a) > 0, -1.0, 1.0)[:, None]
        out = todo & (_dot(n, ao) > 0)
        if out.any():
            S[out], k[out], d[out], inside[out] = _triangle(a[out], q[out], r[out], eps)
        todo &= ~out
    inside |= todo
    return S, k, d, inside


def gjk_intersect(A: np.ndarray, B: np.ndarray, *, max_iter: int = MAX_ITER, eps: float = EPS) -> np.ndarray:
    """Boolean intersection of convex hulls A[i] (Na x 3) and B[i] (Nb x 3), per row i.

    A: (n, Na, 3), B: (n, Nb, 3) vertex arrays (pad shorter hulls by repeating a vertex).
    True where they intersect or touch, or where 32 iterations did not decide.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    n = len(A)
    hit = np.zeros(n, bool)
    if n == 0:
        return hit
    d = A.mean(1) - B.mean(1)
    small = np.linalg.norm(d, axis=1) < eps
    d[small] = (1.0, 0.0, 0.0)
    S = np.zeros((n, 4, 3))
    S[:, 0] = _support(A, B, d)
    k = np.ones(n, int)
    d = -S[:, 0].copy()
    hit |= np.linalg.norm(d, axis=1) < eps
    active = ~hit
    for _ in range(max_iter):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        a = _support(A[idx], B[idx], d[idx])
        sep = _dot(a, d[idx]) < 0
        active[idx[sep]] = False
        idx, a = idx[~sep], a[~sep]
        S[idx, k[idx]] = a
        k[idx] += 1
        for size in (2, 3, 4):
            sub = idx[k[idx] == size]
            if sub.size == 0:
                continue
            s = S[sub]
            if size == 2:
                S2, k2, d2, h2 = _line(s[:, 1], s[:, 0])
            elif size == 3:
                S2, k2, d2, h2 = _triangle(s[:, 2], s[:, 1], s[:, 0], eps)
            else:
                S2, k2, d2, h2 = _tetra(s[:, 3], s[:, 2], s[:, 1], s[:, 0], eps)
            S[sub], k[sub], d[sub] = S2, k2, d2
            h2 = h2 | (np.linalg.norm(d2, axis=1) < eps)
            hit[sub[h2]] = True
            active[sub[h2]] = False
    hit |= active          # unresolved after max_iter: counted as a collision
    return hit


def hull_vertices(vertices: np.ndarray) -> np.ndarray:
    """The convex hull's vertices of a point set (the collision proxy)."""
    import trimesh

    v = np.asarray(vertices, float)
    try:
        return np.asarray(trimesh.convex.convex_hull(v).vertices)
    except Exception:       # degenerate (flat) sets: the points themselves
        return v


def _pad(hulls: list[np.ndarray]) -> np.ndarray:
    m = max(len(h) for h in hulls)
    out = np.empty((len(hulls), m, 3))
    for i, h in enumerate(hulls):
        out[i, :len(h)] = h
        out[i, len(h):] = h[0]
    return out


def pair_collisions(hulls: list, poses: np.ndarray, pairs: list[tuple[int, int]] | None = None,
                    *, max_iter: int = MAX_ITER, eps: float = EPS) -> np.ndarray:
    """(P, n_pairs) booleans: do objects i and j intersect at each candidate's poses?

    hulls: per object its local hull vertex array, or a list of convex parts' vertex
    arrays (an open container: the object pair collides when any pair of parts does);
    poses: (P, n, 4, 4) (or (n, 4, 4) for one candidate); pairs: default all i < j.
    """
    poses = np.asarray(poses, float)
    if poses.ndim == 3:
        poses = poses[None]
    P, n = poses.shape[:2]
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    out = np.zeros((P, len(pairs)), bool)
    if not pairs or P == 0:
        return out
    if any(isinstance(h, (list, tuple)) for h in hulls):
        owner, parts = [], []
        for i, h in enumerate(hulls):
            for part in (h if isinstance(h, (list, tuple)) else [h]):
                owner.append(i)
                parts.append(np.asarray(part, float))
        owner = np.array(owner)
        sub_pairs, back = [], []
        for q, (i, j) in enumerate(pairs):
            for a in np.nonzero(owner == i)[0]:
                for b in np.nonzero(owner == j)[0]:
                    sub_pairs.append((int(a), int(b)))
                    back.append(q)
        hit = pair_collisions(parts, poses[:, owner], sub_pairs, max_iter=max_iter, eps=eps)
        cnt = np.zeros((len(pairs), P), int)
        np.add.at(cnt, np.array(back, int), hit.T.astype(int))
        return cnt.T > 0
    H = _pad([np.asarray(h, float) for h in hulls])                  # (n, V, 3)
    lo_l, hi_l = H.min(1), H.max(1)                                  # local boxes -> their 8 corners
    corners = np.stack([np.where(np.array(b)[None], hi_l, lo_l) for b in np.ndindex(2, 2, 2)], 1)   # (n, 8, 3)
    R, t = poses[..., :3, :3], poses[..., :3, 3]
    C = np.matmul(corners[None], np.swapaxes(R, -1, -2)) + t[:, :, None]   # (P, n, 8, 3)
    lo, hi = C.min(2), C.max(2)                                      # world boxes around the hulls
    I = np.array([p[0] for p in pairs])
    J = np.array([p[1] for p in pairs])
    near = ((lo[:, I] <= hi[:, J]) & (lo[:, J] <= hi[:, I])).all(-1)   # (P, n_pairs)
    pi, qi = np.nonzero(near)
    if pi.size:
        def world(obj):
            return np.matmul(H[obj], np.swapaxes(R[pi, obj], -1, -2)) + t[pi, obj][:, None]
        out[pi, qi] = gjk_intersect(world(I[qi]), world(J[qi]), max_iter=max_iter, eps=eps)
    return out


def count_collisions(hulls: list[np.ndarray], poses: np.ndarray, pairs: list[tuple[int, int]] | None = None) -> np.ndarray:
    """(P,) number of intersecting pairs per candidate."""
    return pair_collisions(hulls, poses, pairs).sum(1)
