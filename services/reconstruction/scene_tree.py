"""The scene tree: which object rests on, in, or hangs from which.

JSON (reference §2.5, exactly): {"roots": ["floor", "wall", "ceiling", "floor-wall"],
"nodes": [object ids], "edges": [{"child", "parent", "relation", "type"}]}, relation in
{on, inside, attach, hang, on-attach}, type in {fixed, movable}.

Fixed set (§2.5's default rule, based on the parent): the roots, plus every child whose
relation is "hang" or whose parent is "wall" or "ceiling"; everything else is movable.
With `use_fixed_type` an edge whose type is "fixed" also makes its child fixed.

Backends (`TREE_BACKENDS`):
- `geometric` (default, `infer_tree`): every object is reduced to a footprint (the 2-D
  convex hull of its vertices in x, y), a bottom and a top (min / max z; for visible
  points, `robust`, the 5th / 95th height percentiles), in the z-up scene frame with the
  floor at z = 0; the pipeline runs it on the visible points, before completing meshes.
  For a child A, "on" a solid object beats "inside", which beats "on" a container's rim:
  * inside: a hollow container B (`Proxy.of`) whose footprint holds at least
    `inside_overlap` of A's and is more than 1.5 times as large, whose bottom is below
    A's bottom (+ `gap_below`), and whose rim (top) is above A's bottom - `gap_above` (A
    within the opening cannot rest on the rim: it is inside);
  * on: the object B whose top is the highest one at most `gap_above` above A's bottom
    (and at most `max_gap` below it), whose bottom is below A's bottom, and whose
    footprint overlaps at least `min_overlap` of A's; the one "just below" the child;
    a solid B wins over a container (an object standing on another one inside a bowl
    is on that one), a container's rim comes after its inside;
  * else A stands on the floor. Walls and ceilings are not fitted by the embedded
    backend (no wall points are objects), so attach/hang edges come only from a VLM.
  Types follow the fixed-set rule (hang or a wall/ceiling parent -> fixed, else movable).
- `vlm`: a vision-language model asked for the tree as JSON through an
  OpenAI-compatible chat endpoint (`endpoint`, `model`); without an endpoint it raises
  `BackendUnavailable` (no VLM runs offline here).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from resem3d import config as cfg
from resem3d.reconstruction.meshes import BackendUnavailable

ROOTS = ("floor", "wall", "ceiling", "floor-wall")
RELATIONS = ("on", "inside", "attach", "hang", "on-attach")
TYPES = ("fixed", "movable")


@dataclass
class Edge:
    child: str
    parent: str
    relation: str = "on"
    type: str = "movable"

    def __post_init__(self) -> None:
        if self.relation not in RELATIONS:
            raise ValueError(f"edge {self.child}->{self.parent}: relation {self.relation!r} not in {RELATIONS}")
        if self.type not in TYPES:
            raise ValueError(f"edge {self.child}->{self.parent}: type {self.type!r} not in {TYPES}")


@dataclass
class SceneTree:
    nodes: list[str]
    edges: list[Edge] = field(default_factory=list)
    roots: tuple[str, ...] = ROOTS

    def __post_init__(self) -> None:
        known = set(self.nodes) | set(self.roots)
        seen = set()
        for e in self.edges:
            if e.child not in self.nodes:
                raise ValueError(f"edge child {e.child!r} is not a node")
            if e.parent not in known:
                raise ValueError(f"edge parent {e.parent!r} is neither a node nor a root")
            if e.child in seen:
                raise ValueError(f"node {e.child!r} has two parents")
            seen.add(e.child)
        for n in self.nodes:       # no cycles
            chain, cur = {n}, self.parent_of(n)
            while cur is not None and cur not in self.roots:
                if cur in chain:
                    raise ValueError(f"the scene tree has a cycle through {cur!r}")
                chain.add(cur)
                cur = self.parent_of(cur)

    def edge_of(self, child: str) -> Edge | None:
        for e in self.edges:
            if e.child == child:
                return e
        return None

    def parent_of(self, child: str) -> str | None:
        e = self.edge_of(child)
        return e.parent if e else None

    def children_of(self, parent: str) -> list[str]:
        return [e.child for e in self.edges if e.parent == parent]

    def is_fixed(self, name: str, use_fixed_type: bool = False) -> bool:
        """§2.5's fixed set: roots, "hang" children, children of wall/ceiling (+ type "fixed" if asked)."""
        if name in self.roots:
            return True
        e = self.edge_of(name)
        if e is None:
            return False
        return e.relation == "hang" or e.parent in ("wall", "ceiling") or (use_fixed_type and e.type == "fixed")

    def bfs(self) -> list[str]:
        """Nodes top-down: children after their parents (roots' children first)."""
        out: list[str] = []
        frontier = [c for r in self.roots for c in self.children_of(r)]
        frontier += [n for n in self.nodes if self.edge_of(n) is None]
        while frontier:
            out.extend(frontier)
            frontier = [c for p in frontier for c in self.children_of(p)]
        return out

    def to_json(self) -> dict:
        return {"roots": list(self.roots), "nodes": list(self.nodes),
                "edges": [{"child": e.child, "parent": e.parent, "relation": e.relation, "type": e.type}
                          for e in self.edges]}

    @staticmethod
    def from_json(d: dict) -> "SceneTree":
        for key in ("nodes", "edges"):
            if key not in d:
                raise ValueError(f"scene tree JSON lacks {key!r}: expected keys roots, nodes, edges")
        edges = [Edge(str(e["child"]), str(e["parent"]), str(e.get("relation", "on")), str(e.get("type", "movable")))
                 for e in d["edges"]]
        return SceneTree([str(n) for n in d["nodes"]], edges, tuple(d.get("roots", ROOTS)))


# -- geometry of footprints ----------------------------------------------------------------
def footprint(vertices: np.ndarray) -> np.ndarray:
    """Counter-clockwise 2-D convex hull (K x 2) of the vertices' x, y."""
    from scipy.spatial import ConvexHull, QhullError

    xy = np.asarray(vertices, float)[:, :2]
    try:
        h = ConvexHull(xy)
        return xy[h.vertices]
    except (QhullError, ValueError):
        lo, hi = xy.min(0) - 1e-4, xy.max(0) + 1e-4
        return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def polygon_area(p: np.ndarray) -> float:
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection of two counter-clockwise convex polygons (Sutherland-Hodgman)."""
    out = [tuple(p) for p in subject]
    m = len(clip)
    for i in range(m):
        a, b = clip[i], clip[(i + 1) % m]
        inp, out = out, []
        if not inp:
            break
        def inside(p):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0
        s = inp[-1]
        for e in inp:
            if inside(e):
                if not inside(s):
                    out.append(_cross_point(s, e, a, b))
                out.append(e)
            elif inside(s):
                out.append(_cross_point(s, e, a, b))
            s = e
    return np.array(out, float).reshape(-1, 2)


def _cross_point(s, e, a, b):
    dc = (a[0] - b[0], a[1] - b[1])
    dp = (s[0] - e[0], s[1] - e[1])
    n1 = a[0] * b[1] - a[1] * b[0]
    n2 = s[0] * e[1] - s[1] * e[0]
    den = dc[0] * dp[1] - dc[1] * dp[0]
    if abs(den) < 1e-15:
        return tuple(e)
    return ((n1 * dp[0] - n2 * dc[0]) / den, (n1 * dp[1] - n2 * dc[1]) / den)


def overlap_fraction(a: np.ndarray, b: np.ndarray) -> float:
    """Area(a ∩ b) / area(a) for convex footprints."""
    area = polygon_area(a)
    if area <= 0:
        return 0.0
    return polygon_area(clip_convex(a, b)) / area


@dataclass
class Proxy:
    name: str
    footprint: np.ndarray
    bottom: float
    top: float
    hollow: bool = False         # may hold objects inside

    @staticmethod
    def of(name: str, vertices: np.ndarray, *, robust: bool = False, depth: float = 0.0075) -> "Proxy":
        """Footprint, bottom and top of a vertex/point set. Hollow: the median height of its
        points over the central 70 % of its footprint is more than `depth` below that of the
        points over the rest (a tray's floor seen inside its walls; a box's top is its highest
        part); with fewer than 5 points in either (a few mesh vertices) it is not known and
        counts as solid (pass `hollow` to `infer_tree` to say which are containers). On the
        synthetic D435-like frames (σ ≈ 1 cm) trays and bowls gave 8-29 mm, solid boxes and
        cylinders -16..7 mm."""
        v = np.asarray(vertices, float)
        if robust and len(v) >= 50:   # visible, noisy points (a D435's σ is ~1 cm at 1 m): 5th / 95th percentiles
            bottom, top = np.percentile(v[:, 2], [5, 95])
        else:
            bottom, top = v[:, 2].min(), v[:, 2].max()
        fp = footprint(v)
        c = fp.mean(0)
        inner = c + (fp - c) * 0.7
        a, b = inner, np.roll(inner, -1, axis=0)
        xy = v[:, :2]
        cross = (b[None, :, 0] - a[None, :, 0]) * (xy[:, None, 1] - a[None, :, 1]) - \
                (b[None, :, 1] - a[None, :, 1]) * (xy[:, None, 0] - a[None, :, 0])
        ins = (cross >= 0).all(1)
        hollow = False
        if ins.sum() >= 5 and (~ins).sum() >= 5:
            hollow = bool(np.median(v[ins, 2]) < np.median(v[~ins, 2]) - depth)
        return Proxy(name, fp, float(bottom), float(top), hollow)


@dataclass(kw_only=True)
class GeometricTreeConfig:
    gap_above: float = 0.01       # a support's top may be this far above the child's bottom (penetration, noise)
    max_gap: float = 1.0          # ... and this far below it at most
    min_overlap: float = 0.2      # share of the child's footprint over its support
    inside_overlap: float = 0.6     # noisy visible footprints spill over a container's rim
    gap_below: float = 0.01

    def __post_init__(self) -> None:
        s = "reconstruction.tree.geometric"
        cfg.check(0 <= self.gap_above < 0.5, s, "gap_above", self.gap_above, "metres in [0, 0.5)")
        cfg.check(self.max_gap > 0, s, "max_gap", self.max_gap, "metres > 0")
        cfg.check(0 < self.min_overlap <= 1, s, "min_overlap", self.min_overlap, "a fraction in (0, 1]")
        cfg.check(0 < self.inside_overlap <= 1, s, "inside_overlap", self.inside_overlap, "a fraction in (0, 1]")


def _on_support(child: Proxy, others: list[Proxy], c: GeometricTreeConfig) -> Proxy | None:
    best = None
    for b in others:
        if b.name == child.name:
            continue
        if not (child.bottom - c.max_gap <= b.top <= child.bottom + c.gap_above):
            continue
        if b.bottom >= child.bottom - 1e-3:
            continue
        if overlap_fraction(child.footprint, b.footprint) < c.min_overlap:
            continue
        if best is None or b.top > best.top:
            best = b
    return best


def support_of(child: Proxy, others: list[Proxy], c: GeometricTreeConfig) -> tuple[str, str]:
    """(parent, relation) of one child among the other proxies (see the module docstring).

    Precedence: "on" a solid object just below; else "inside" a container; else "on" any
    object just below (a container's rim); else the floor."""
    solid = _on_support(child, [b for b in others if not b.hollow], c)
    area_c = polygon_area(child.footprint)
    inside = None
    for b in sorted(others, key=lambda p: p.top):
        if b.name == child.name:
            continue
        if not (b.hollow and b.bottom < child.bottom + c.gap_below and polygon_area(b.footprint) > 1.5 * area_c
                and overlap_fraction(child.footprint, b.footprint) >= c.inside_overlap):
            continue
        # within the opening and not above the rim: it cannot rest on the rim, it is inside
        if b.top > child.bottom - c.gap_above:
            inside = b
            break
    if solid is not None and (inside is None or solid.top > inside.bottom + c.gap_above):
        return solid.name, "on"      # on an object (that may itself stand in the container)
    if inside is not None:
        return inside.name, "inside"
    anyb = _on_support(child, others, c)
    return (anyb.name, "on") if anyb is not None else ("floor", "on")


def infer_tree(geoms: dict[str, np.ndarray], config: GeometricTreeConfig | None = None, *,
               robust: bool = False, hollow: set[str] | None = None) -> SceneTree:
    """The geometric scene tree of objects given by their vertices (scene frame, z up).

    `robust`: the vertices are visible points (5th/95th height percentiles). `hollow`:
    the names that may contain others (default: judged from the points, `Proxy.of`)."""
    c = config or GeometricTreeConfig()
    proxies = [Proxy.of(n, v, robust=robust) for n, v in geoms.items()]
    if hollow is not None:
        for p in proxies:
            p.hollow = p.name in hollow
    names = [p.name for p in proxies]
    parent: dict[str, tuple[str, str]] = {p.name: support_of(p, proxies, c) for p in proxies}
    # break any cycle (two objects claiming each other): the lower one goes to the floor
    bottoms = {p.name: p.bottom for p in proxies}
    for n in names:
        chain, cur = [n], parent[n][0]
        while cur not in ROOTS:
            if cur in chain:
                low = min(chain[chain.index(cur):], key=lambda k: bottoms[k])
                parent[low] = ("floor", "on")
                break
            chain.append(cur)
            cur = parent[cur][0]
    edges = []
    for n in names:
        par, rel = parent[n]
        typ = "fixed" if (rel == "hang" or par in ("wall", "ceiling")) else "movable"
        edges.append(Edge(n, par, rel, typ))
    return SceneTree(names, edges)


# -- backends ---------------------------------------------------------------------------------
class GeometricTreeBackend:
    name = "geometric"

    def __init__(self, config: GeometricTreeConfig | None = None) -> None:
        self.config = config or GeometricTreeConfig()

    def tree(self, geoms: dict[str, np.ndarray], *, rgb=None, masks=None, hollow: set[str] | None = None) -> SceneTree:
        return infer_tree(geoms, self.config, hollow=hollow)


@dataclass(kw_only=True)
class VLMTreeConfig:
    endpoint: str = ""            # an OpenAI-compatible base URL, e.g. http://host:8000/v1
    model: str = ""
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 60.0


VLM_PROMPT = (
    "You see an indoor scene. The objects are numbered in the image by these ids: {ids}. "
    "Return only JSON {{\"roots\": [\"floor\", \"wall\", \"ceiling\", \"floor-wall\"], \"nodes\": [ids], "
    "\"edges\": [{{\"child\": id, \"parent\": id or root, \"relation\": one of on|inside|attach|hang|on-attach, "
    "\"type\": fixed|movable}}]}} with one edge per object saying what supports it.")


class VLMTreeBackend:
    name = "vlm"

    def __init__(self, config: VLMTreeConfig | None = None) -> None:
        self.config = config or VLMTreeConfig()
        if not self.config.endpoint:
            raise BackendUnavailable("tree backend 'vlm' needs a vision-language model endpoint: set "
                                     "tree_options.endpoint (an OpenAI-compatible /v1 URL) and tree_options.model; "
                                     "no VLM runs offline here, use tree_backend='geometric'")

    def tree(self, geoms: dict[str, np.ndarray], *, rgb=None, masks=None, hollow: set[str] | None = None) -> SceneTree:
        import base64
        import os
        import urllib.request

        import cv2

        c = self.config
        if rgb is None:
            raise ValueError("tree backend 'vlm' needs the RGB image")
        ok, png = cv2.imencode(".png", cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2BGR))
        ids = list(geoms)
        body = {"model": c.model, "messages": [{"role": "user", "content": [
            {"type": "text", "text": VLM_PROMPT.format(ids=", ".join(ids))},
            {"type": "image_url", "image_url": {"url": "data:image/png;base64," + base64.b64encode(png.tobytes()).decode()}}]}],
            "temperature": 0}
        headers = {"Content-Type": "application/json"}
        if os.environ.get(c.api_key_env):
            headers["Authorization"] = f"Bearer {os.environ[c.api_key_env]}"
        req = urllib.request.Request(c.endpoint.rstrip("/") + "/chat/completions", json.dumps(body).encode(), headers)
        try:
            with urllib.request.urlopen(req, timeout=c.timeout_s) as r:
                reply = json.loads(r.read())
        except OSError as exc:
            raise BackendUnavailable(f"tree backend 'vlm': endpoint {c.endpoint} did not answer: {exc}") from None
        text = reply["choices"][0]["message"]["content"]
        start, end = text.find("{"), text.rfind("}")
        tree = SceneTree.from_json(json.loads(text[start:end + 1]))
        missing = sorted(set(ids) - set(tree.nodes))
        if missing:
            raise ValueError(f"the VLM's scene tree lacks nodes {missing}")
        return tree


TREE_BACKENDS = {"geometric": (GeometricTreeBackend, GeometricTreeConfig), "vlm": (VLMTreeBackend, VLMTreeConfig)}


def make_tree_backend(name: str = "geometric", options: dict | None = None):
    if name not in TREE_BACKENDS:
        raise cfg.ConfigError(f"[reconstruction] tree_backend = {name!r} is not valid: expected one of {sorted(TREE_BACKENDS)}")
    cls, conf = TREE_BACKENDS[name]
    return cls(cfg.build(conf, f"reconstruction.tree.{name}", dict(options or {})))
