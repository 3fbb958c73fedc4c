"""A seeded synthetic referring-expression set written in the ScanRefer format.

`ensure_synthetic(params, cache_root)` writes, under ``cache_root/synthetic_<hash>/``
(hash = sha256 of the parameters, so a set is regenerated only when a parameter
changes; a ``DONE`` marker guards against half-written sets):

- ``ScanRefer_filtered.json``: the ScanRefer list of {scene_id, object_id, object_name,
  ann_id, description, token}, and ``ScanRefer_filtered_{train,val,test}.json`` (split by scene);
- ``scannet_data/<scene>_vert.npy`` (N, 6) float32 xyz + rgb in 0-255, ``_ins_label.npy`` (N,)
  int (ScanNet/VoteNet convention: objectId + 1, 0 = floor / no object), ``_sem_label.npy`` (N,)
  int (class index, 0 = floor) and ``_bbox.npy`` (K, 8) [cx, cy, cz, dx, dy, dz, sem, objectId];
- ``params.json`` (the parameters) and ``classes.json`` (class index -> name).

Rooms: a floor of 4-6.5 m a side (z up, floor at z = 0) holding 6-10 furniture-like objects
built from primitives (box, cylinder, sphere surfaces sampled by area): chair, table, cabinet,
bed, lamp, box, shelf, sofa, trash_can, stool, desk, monitor. 2-4 classes share a room with
1-4 instances each, so most targets are "multiple"; boxes, lamps and monitors may stand on a
cabinet, table, desk or shelf. Each object gets a named colour (10 colours, per-point noise) and a
random size scale in [0.7, 1.35].

Expressions come from templates with attributes, spatial relations and comparatives ("the red
chair", "the largest box", "the chair left of the table", "the lamp on the cabinet", "the box
closest to the bed", "the leftmost stool", ...). Each candidate expression is a predicate over
the room's objects, evaluated in the generator; it is kept only when exactly one object satisfies
it (with margins: sizes differ by ≥ 15 %, positions by ≥ 0.25 m, nearest ≤ 0.7 × second nearest),
so the language decides the answer. "left"/"right" are along −x/+x and "in front of"/"behind"
along −y/+y of the room (a viewer looking along +y), which the training augmentation keeps by
rotating at most a few tens of degrees.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from resem3d.config import build, check

COLORS = {
    "red": (200, 30, 30), "green": (40, 160, 50), "blue": (40, 70, 200), "yellow": (230, 210, 40),
    "white": (235, 235, 235), "black": (25, 25, 25), "brown": (120, 75, 35), "grey": (128, 128, 128),
    "orange": (240, 130, 20), "purple": (130, 40, 160),
}
CLASSES = ["chair", "table", "cabinet", "bed", "lamp", "box", "shelf", "sofa", "trash_can", "stool",
           "desk", "monitor"]
CLASS_ID = {c: i + 1 for i, c in enumerate(CLASSES)}  # 0 = floor
SUPPORTED = {"box", "lamp", "monitor"}                # may stand on a support
SUPPORTS = {"cabinet", "table", "desk", "shelf"}
FLOOR_RGB = (160, 150, 135)


@dataclass(kw_only=True, frozen=True)
class SyntheticParams:
    """Parameters of the synthetic set; every one enters the cache hash."""

    seed: int = 0
    num_scenes: int = 1000
    max_expressions_per_scene: int = 20
    max_per_object: int = 3
    point_density: float = 220.0      # surface points per m²
    min_object_points: int = 120
    max_object_points: int = 700
    floor_points: int = 900
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    version: int = 1                  # bump when the generator's output changes

    def __post_init__(self) -> None:
        s = "synthetic"
        check(self.num_scenes >= 3, s, "num_scenes", self.num_scenes, ">= 3")
        check(self.max_expressions_per_scene >= 1, s, "max_expressions_per_scene",
              self.max_expressions_per_scene, ">= 1")
        check(self.max_per_object >= 1, s, "max_per_object", self.max_per_object, ">= 1")
        check(self.point_density > 0, s, "point_density", self.point_density, "> 0")
        check(0 < self.min_object_points <= self.max_object_points, s, "min_object_points",
              self.min_object_points, "0 < min_object_points <= max_object_points")
        check(self.floor_points >= 0, s, "floor_points", self.floor_points, ">= 0")
        check(len(self.split) == 3 and all(f > 0 for f in self.split) and abs(sum(self.split) - 1) < 1e-6,
              s, "split", self.split, "three positive fractions summing to 1")

    @classmethod
    def from_dict(cls, d: dict) -> "SyntheticParams":
        return build(cls, "synthetic", d)

    def digest(self) -> str:
        text = json.dumps(dataclasses.asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- geometry

def _box_surface(rng, center, size, n):
    """n points on the surface of an axis-aligned box, by face area."""
    sx, sy, sz = size
    areas = np.array([sy * sz, sy * sz, sx * sz, sx * sz, sx * sy, sx * sy])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    u = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.asarray(size)
    axis = face // 2
    sign = np.where(face % 2 == 0, -0.5, 0.5)
    u[np.arange(n), axis] = sign * np.asarray(size)[axis]
    return u + np.asarray(center)


def _cylinder_surface(rng, center, radius, height, n):
    side = 2 * np.pi * radius * height
    cap = np.pi * radius ** 2
    kind = rng.choice(3, size=n, p=np.array([side, cap, cap]) / (side + 2 * cap))
    th = rng.uniform(0, 2 * np.pi, n)
    r = np.where(kind == 0, radius, radius * np.sqrt(rng.uniform(0, 1, n)))
    z = np.where(kind == 0, rng.uniform(-height / 2, height / 2, n), np.where(kind == 1, -height / 2, height / 2))
    return np.stack([r * np.cos(th), r * np.sin(th), z], 1) + np.asarray(center)


def _sphere_surface(rng, center, radius, n):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * radius + np.asarray(center)


def _parts(cls: str, s: float, rng) -> tuple[list, float, float, float]:
    """Primitive parts (in object coordinates, base centred at the origin, z up) and the footprint/height."""
    P = []
    if cls == "chair":
        w, d, h = 0.45 * s, 0.45 * s, 0.45 * s
        P.append(("box", (0, 0, h), (w, d, 0.05 * s)))
        for dx in (-1, 1):
            for dy in (-1, 1):
                P.append(("box", (dx * w * 0.42, dy * d * 0.42, h / 2), (0.04 * s, 0.04 * s, h)))
        P.append(("box", (0, d * 0.45, h + 0.22 * s), (w, 0.05 * s, 0.44 * s)))
        return P, w, d, h + 0.44 * s
    if cls == "stool":
        r, h = 0.18 * s, 0.5 * s
        P.append(("cyl", (0, 0, h), r, 0.05 * s))
        P.append(("cyl", (0, 0, h / 2), 0.04 * s, h))
        return P, 2 * r, 2 * r, h + 0.025 * s
    if cls in ("table", "desk"):
        w, d, h = (1.2 * s, 0.8 * s, 0.74 * s) if cls == "table" else (1.1 * s, 0.55 * s, 0.75 * s)
        P.append(("box", (0, 0, h), (w, d, 0.05 * s)))
        if cls == "table":
            for dx in (-1, 1):
                for dy in (-1, 1):
                    P.append(("box", (dx * w * 0.44, dy * d * 0.42, h / 2), (0.06 * s, 0.06 * s, h)))
        else:
            P.append(("box", (-w * 0.35, 0, h / 2), (0.3 * s, d * 0.95, h)))
            P.append(("box", (w * 0.46, 0, h / 2), (0.04 * s, d * 0.9, h)))
        return P, w, d, h + 0.025 * s
    if cls == "cabinet":
        w, d, h = 0.8 * s, 0.5 * s, 0.9 * s
        P.append(("box", (0, 0, h / 2), (w, d, h)))
        P.append(("box", (0, -d / 2 - 0.01, h * 0.75), (0.3 * s, 0.02, 0.03)))
        return P, w, d, h
    if cls == "shelf":
        w, d, h = 0.9 * s, 0.35 * s, 1.1 * s
        for dx in (-1, 1):
            P.append(("box", (dx * w / 2, 0, h / 2), (0.03, d, h)))
        for k in range(4):
            P.append(("box", (0, 0, 0.05 + k * (h - 0.05) / 3), (w, d, 0.03)))
        return P, w, d, h
    if cls == "bed":
        w, d, h = 1.5 * s, 2.0 * s, 0.45 * s
        P.append(("box", (0, 0, h / 2), (w, d, h)))
        P.append(("box", (0, d / 2 - 0.03, h + 0.3 * s), (w, 0.06, 0.6 * s)))
        P.append(("box", (0, d * 0.35, h + 0.06), (w * 0.6, 0.3 * s, 0.12)))
        return P, w, d, h + 0.6 * s
    if cls == "sofa":
        w, d, h = 1.8 * s, 0.85 * s, 0.42 * s
        P.append(("box", (0, 0, h / 2), (w, d, h)))
        P.append(("box", (0, d / 2 - 0.1, h + 0.22 * s), (w, 0.2, 0.44 * s)))
        for dx in (-1, 1):
            P.append(("box", (dx * (w / 2 - 0.1), 0, h + 0.12 * s), (0.2, d, 0.24 * s)))
        return P, w, d, h + 0.44 * s
    if cls == "lamp":
        h = 1.4 * s if rng.uniform() < 0.6 else 0.5 * s
        P.append(("cyl", (0, 0, 0.02), 0.15 * s, 0.04))
        P.append(("cyl", (0, 0, h / 2), 0.02, h))
        P.append(("cyl", (0, 0, h), 0.18 * s, 0.22 * s))
        return P, 0.36 * s, 0.36 * s, h + 0.11 * s
    if cls == "box":
        a = rng.uniform(0.25, 0.5) * s
        b = rng.uniform(0.25, 0.5) * s
        c = rng.uniform(0.2, 0.45) * s
        P.append(("box", (0, 0, c / 2), (a, b, c)))
        return P, a, b, c
    if cls == "trash_can":
        r, h = 0.16 * s, 0.42 * s
        P.append(("cyl", (0, 0, h / 2), r, h))
        return P, 2 * r, 2 * r, h
    if cls == "monitor":
        w, h = 0.55 * s, 0.35 * s
        P.append(("box", (0, 0, 0.01), (0.2 * s, 0.15 * s, 0.02)))
        P.append(("box", (0, 0.02, 0.1), (0.04, 0.03, 0.2)))
        P.append(("box", (0, 0.02, 0.2 + h / 2), (w, 0.04, h)))
        return P, w, 0.15 * s, 0.2 + h
    raise ValueError(f"unknown class {cls!r}")


def _part_area(p) -> float:
    if p[0] == "box":
        x, y, z = p[2]
        return 2 * (x * y + y * z + x * z)
    if p[0] == "cyl":
        r, h = p[2], p[3]
        return 2 * np.pi * r * h + 2 * np.pi * r * r
    return 4 * np.pi * p[2] ** 2


def _sample_object(rng, parts, n):
    areas = np.array([_part_area(p) for p in parts])
    counts = rng.multinomial(n, areas / areas.sum())
    pts = []
    for p, k in zip(parts, counts):
        if k == 0:
            continue
        if p[0] == "box":
            pts.append(_box_surface(rng, p[1], p[2], k))
        elif p[0] == "cyl":
            pts.append(_cylinder_surface(rng, p[1], p[2], p[3], k))
        else:
            pts.append(_sphere_surface(rng, p[1], p[2], k))
    return np.concatenate(pts, 0)


# ---------------------------------------------------------------- rooms

@dataclass
class _Obj:
    oid: int
    cls: str
    color: str
    center: np.ndarray      # bbox centre
    size: np.ndarray        # bbox extent
    support: int | None     # object id it stands on
    points: np.ndarray | None = None

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    @property
    def top(self) -> float:
        return float(self.center[2] + self.size[2] / 2)


def _make_room(rng, p: SyntheticParams):
    W, D = rng.uniform(4.0, 6.5, size=2)
    n_cls = int(rng.integers(2, 5))
    classes = list(rng.choice(CLASSES, size=n_cls, replace=False))
    plan = []
    for c in classes:
        plan += [c] * int(rng.integers(1, 5))
    if len(plan) < 6:
        plan += list(rng.choice(classes, size=6 - len(plan)))
    plan = plan[:10]
    rng.shuffle(plan)
    objs: list[_Obj] = []
    footprints = []  # (xmin, xmax, ymin, ymax)
    pending_supported = []
    for cls in plan:
        if cls in SUPPORTED and rng.uniform() < 0.45:
            pending_supported.append(cls)
            continue
        _place_floor(rng, cls, objs, footprints, W, D, p)
    for cls in pending_supported:
        supports = [o for o in objs if o.cls in SUPPORTS and o.support is None]
        if supports and rng.uniform() < 0.9:
            sup = supports[int(rng.integers(len(supports)))]
            _place_on(rng, cls, sup, objs, p)
        else:
            _place_floor(rng, cls, objs, footprints, W, D, p)
    return objs, (W, D)


def _new_obj(rng, cls):
    s = float(rng.uniform(0.7, 1.35))
    parts, w, d, h = _parts(cls, s, rng)
    color = str(rng.choice(list(COLORS)))
    return parts, w, d, h, color


def _place_floor(rng, cls, objs, footprints, W, D, p: SyntheticParams):
    parts, w, d, h, color = _new_obj(rng, cls)
    for _ in range(60):
        x = rng.uniform(-W / 2 + w / 2, W / 2 - w / 2)
        y = rng.uniform(-D / 2 + d / 2, D / 2 - d / 2)
        fp = (x - w / 2 - 0.1, x + w / 2 + 0.1, y - d / 2 - 0.1, y + d / 2 + 0.1)
        if all(fp[1] < f[0] or fp[0] > f[1] or fp[3] < f[2] or fp[2] > f[3] for f in footprints):
            footprints.append(fp)
            pts = _sample_parts(rng, parts, (x, y, 0.0), p)
            objs.append(_Obj(len(objs), cls, color, np.array([x, y, h / 2]), np.array([w, d, h]), None, pts))
            return True
    return False


def _place_on(rng, cls, sup: _Obj, objs, p: SyntheticParams):
    parts, w, d, h, color = _new_obj(rng, cls)
    sx, sy = sup.size[:2]
    if w > sx or d > sy:
        s = 0.9 * min(sx / w, sy / d)
        parts, w, d, h = _parts(cls, s, rng)
        if w > sx or d > sy:
            return False
    others = [o for o in objs if o.support == sup.oid]
    for _ in range(20):
        x = sup.center[0] + rng.uniform(-(sx - w) / 2, (sx - w) / 2)
        y = sup.center[1] + rng.uniform(-(sy - d) / 2, (sy - d) / 2)
        if all(abs(x - o.center[0]) > (w + o.size[0]) / 2 or abs(y - o.center[1]) > (d + o.size[1]) / 2
               for o in others):
            z0 = sup.top
            pts = _sample_parts(rng, parts, (x, y, z0), p)
            objs.append(_Obj(len(objs), cls, color, np.array([x, y, z0 + h / 2]), np.array([w, d, h]), sup.oid, pts))
            return True
    return False


def _sample_parts(rng, parts, offset, p: SyntheticParams):
    """Surface points of an object: point_density per m², clipped to [min, max]_object_points."""
    area = sum(_part_area(q) for q in parts)
    n = int(np.clip(area * p.point_density, p.min_object_points, p.max_object_points))
    return _sample_object(rng, parts, n) + np.asarray(offset)


# ---------------------------------------------------------------- expressions

def _name(cls: str) -> str:
    return cls.replace("_", " ")


def _unique_anchor(objs, a: _Obj) -> str | None:
    """A phrase naming anchor `a` unambiguously ('the table', 'the red table'), or None."""
    same = [o for o in objs if o.cls == a.cls]
    if len(same) == 1:
        return f"the {_name(a.cls)}"
    if sum(o.color == a.color for o in same) == 1:
        return f"the {a.color} {_name(a.cls)}"
    return None


def _candidates(objs, t: _Obj, rng):
    """(description, predicate) pairs that may identify `t`; the caller checks uniqueness."""
    n = _name(t.cls)
    same = [o for o in objs if o.cls == t.cls]
    out = []
    if len(same) == 1:
        out.append((rng.choice([f"the {n}", f"there is a {n} in the room", f"the only {n} in the room"]),
                    lambda o: o.cls == t.cls))
    out.append((rng.choice([f"the {t.color} {n}", f"a {t.color} {n}", f"the {n} that is {t.color}"]),
                lambda o: o.cls == t.cls and o.color == t.color))
    if len(same) >= 2:
        vols = sorted((o.volume for o in same), reverse=True)
        if t.volume == vols[0] and vols[0] > 1.15 * vols[1]:
            out.append((rng.choice([f"the largest {n}", f"the biggest {n}", f"the {n} that is the largest"]),
                        lambda o: o.cls == t.cls and o.volume > 1.15 * max(v.volume for v in same if v is not o)))
        if t.volume == vols[-1] and vols[-1] * 1.15 < vols[-2]:
            out.append((rng.choice([f"the smallest {n}", f"the {n} that is the smallest"]),
                        lambda o: o.cls == t.cls and o.volume * 1.15 < min(v.volume for v in same if v is not o)))
        tops = sorted((o.top for o in same), reverse=True)
        if t.top == tops[0] and tops[0] > 1.15 * tops[1]:
            out.append((rng.choice([f"the tallest {n}", f"the highest {n}"]),
                        lambda o: o.cls == t.cls and o.top > 1.15 * max(v.top for v in same if v is not o)))
        xs = sorted(o.center[0] for o in same)
        if t.center[0] == xs[0] and xs[1] - xs[0] > 0.25:
            out.append((rng.choice([f"the leftmost {n}", f"the {n} on the far left"]),
                        lambda o: o.cls == t.cls and all(o.center[0] < v.center[0] - 0.25 for v in same if v is not o)))
        if t.center[0] == xs[-1] and xs[-1] - xs[-2] > 0.25:
            out.append((rng.choice([f"the rightmost {n}", f"the {n} on the far right"]),
                        lambda o: o.cls == t.cls and all(o.center[0] > v.center[0] + 0.25 for v in same if v is not o)))
    for a in objs:
        if a is t or a.cls == t.cls:
            continue
        phrase = _unique_anchor(objs, a)
        if phrase is None:
            continue
        if t.support == a.oid:
            out.append((rng.choice([f"the {n} on {phrase}", f"the {n} standing on {phrase}",
                                    f"the {n} on top of {phrase}"]),
                        lambda o, a=a: o.cls == t.cls and o.support == a.oid))
            out.append((f"the {t.color} {n} on {phrase}",
                        lambda o, a=a: o.cls == t.cls and o.color == t.color and o.support == a.oid))
        dx = t.center[0] - a.center[0]
        dy = t.center[1] - a.center[1]
        m = 0.25
        if abs(dx) > m and abs(dx) > abs(dy):
            word = "left of" if dx < 0 else "right of"
            sgn = -1 if dx < 0 else 1
            out.append((rng.choice([f"the {n} {word} {phrase}", f"the {n} to the {word} {phrase}",
                                    f"the {t.color} {n} {word} {phrase}"]),
                        lambda o, a=a, sgn=sgn: o.cls == t.cls and sgn * (o.center[0] - a.center[0]) > m))
        if abs(dy) > m and abs(dy) > abs(dx):
            word = "in front of" if dy < 0 else "behind"
            sgn = -1 if dy < 0 else 1
            out.append((f"the {n} {word} {phrase}",
                        lambda o, a=a, sgn=sgn: o.cls == t.cls and sgn * (o.center[1] - a.center[1]) > m))
        if len(same) >= 2 and t.support is None:
            d = sorted(float(np.linalg.norm(o.center[:2] - a.center[:2])) for o in same)
            dt = float(np.linalg.norm(t.center[:2] - a.center[:2]))
            if dt == d[0] and d[0] < 0.7 * d[1]:
                out.append((rng.choice([f"the {n} closest to {phrase}", f"the {n} next to {phrase}",
                                        f"the {n} nearest to {phrase}"]),
                            lambda o, a=a: o.cls == t.cls and
                            np.linalg.norm(o.center[:2] - a.center[:2]) <
                            0.7 * min(np.linalg.norm(v.center[:2] - a.center[:2]) for v in same if v is not o)))
    return out


def _fix_article(text: str) -> str:
    """'a orange' -> 'an orange'."""
    return " ".join(("an" if w == "a" and i + 1 < len(ws) and ws[i + 1][0] in "aeiou" else w)
                    for i, w, ws in ((i, w, text.split()) for i, w in enumerate(text.split())))


def tokenize(text: str) -> list[str]:
    """ScanRefer-style tokens: lower case words and punctuation."""
    import re

    return re.findall(r"[a-z0-9_]+|[^\sa-z0-9_]", text.lower())


def make_expressions(objs, rng, max_total: int, max_per_object: int):
    """[(object, description)] with every description identifying exactly one object of the room."""
    order = list(range(len(objs)))
    rng.shuffle(order)
    per = {o.oid: [] for o in objs}
    for i in order:
        t = objs[i]
        cands = _candidates(objs, t, rng)
        rng.shuffle(cands)
        for text, pred in cands:
            hits = [o for o in objs if pred(o)]
            if len(hits) == 1 and hits[0] is t:
                text = _fix_article(text)
                if text not in per[t.oid]:
                    per[t.oid].append(text)
            if len(per[t.oid]) >= max_per_object:
                break
    out = []
    round_ = 0
    while len(out) < max_total and any(len(v) > round_ for v in per.values()):
        for i in order:
            if len(per[objs[i].oid]) > round_ and len(out) < max_total:
                out.append((objs[i], per[objs[i].oid][round_]))
        round_ += 1
    return out


# ---------------------------------------------------------------- writing

def generate(params: SyntheticParams, root: Path) -> None:
    """Write the whole set under `root` (overwriting)."""
    rng = np.random.default_rng(params.seed)
    data_dir = root / "scannet_data"
    data_dir.mkdir(parents=True, exist_ok=True)
    entries = []
    scene_ids = [f"scene{i:04d}_00" for i in range(params.num_scenes)]
    for sid in scene_ids:
        objs, (W, D) = _make_room(rng, params)
        floor = np.stack([rng.uniform(-W / 2, W / 2, params.floor_points),
                          rng.uniform(-D / 2, D / 2, params.floor_points),
                          np.zeros(params.floor_points)], 1)
        xyz = [floor]
        rgb = [np.tile(FLOOR_RGB, (len(floor), 1)) + rng.normal(0, 8, (len(floor), 3))]
        ins = [np.zeros(len(floor), int)]
        sem = [np.zeros(len(floor), int)]
        boxes = []
        for o in objs:
            pts = o.points + rng.normal(0, 0.005, o.points.shape)
            xyz.append(pts)
            base = np.array(COLORS[o.color], float)
            shade = rng.uniform(0.85, 1.1)
            rgb.append(base * shade + rng.normal(0, 10, (len(pts), 3)))
            ins.append(np.full(len(pts), o.oid + 1))
            sem.append(np.full(len(pts), CLASS_ID[o.cls]))
            lo, hi = pts.min(0), pts.max(0)
            boxes.append([*((lo + hi) / 2), *(hi - lo), CLASS_ID[o.cls], o.oid])
        vert = np.concatenate([np.concatenate(xyz), np.clip(np.concatenate(rgb), 0, 255)], 1).astype(np.float32)
        np.save(data_dir / f"{sid}_vert.npy", vert)
        np.save(data_dir / f"{sid}_ins_label.npy", np.concatenate(ins).astype(np.int32))
        np.save(data_dir / f"{sid}_sem_label.npy", np.concatenate(sem).astype(np.int32))
        np.save(data_dir / f"{sid}_bbox.npy", np.asarray(boxes, np.float32).reshape(-1, 8))
        anns: dict[int, int] = {}
        for o, text in make_expressions(objs, rng, params.max_expressions_per_scene, params.max_per_object):
            ann = anns.get(o.oid, 0)
            anns[o.oid] = ann + 1
            entries.append({"scene_id": sid, "object_id": str(o.oid), "object_name": o.cls,
                            "ann_id": str(ann), "description": text, "token": tokenize(text)})
    n = len(scene_ids)  # at least one scene in each split
    n_va = min(max(1, int(round(params.split[1] * n))), n - 2)
    n_tr = min(max(1, int(round(params.split[0] * n))), n - n_va - 1)
    perm = np.random.default_rng(params.seed + 1).permutation(len(scene_ids))
    split_of = {}
    for rank, i in enumerate(perm):
        split_of[scene_ids[i]] = "train" if rank < n_tr else ("val" if rank < n_tr + n_va else "test")
    (root / "ScanRefer_filtered.json").write_text(json.dumps(entries))
    for split in ("train", "val", "test"):
        sel = [e for e in entries if split_of[e["scene_id"]] == split]
        (root / f"ScanRefer_filtered_{split}.json").write_text(json.dumps(sel))
    (root / "classes.json").write_text(json.dumps({"0": "floor", **{str(v): k for k, v in CLASS_ID.items()}}))
    (root / "params.json").write_text(json.dumps(dataclasses.asdict(params), indent=1))


def ensure_synthetic(params: SyntheticParams | None = None, cache_root: str | os.PathLike | None = None) -> Path:
    """The set's folder, generated only when no complete set with these parameters exists."""
    params = params or SyntheticParams()
    cache_root = Path(cache_root) if cache_root else default_cache_root()
    root = cache_root / f"synthetic_{params.digest()}"
    if (root / "DONE").is_file():
        return root
    tmp = cache_root / f".tmp_synthetic_{params.digest()}_{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    generate(params, tmp)
    (tmp / "DONE").write_text(params.digest() + "\n")
    try:
        os.replace(tmp, root)
    except OSError:  # another process finished first
        shutil.rmtree(tmp, ignore_errors=True)
    return root


def default_cache_root() -> Path:
    return Path(os.environ.get("RESEM3D_TRAINER_CACHE", Path.home() / ".cache" / "resem3d" / "trainer"))
