"""Seeded distractor objects ("clutter") on the workcell table.

A realistic scene holds more than the two task objects (benchmarks.md's
realism rules; the realistic-conditions issue asks for 2-5 distractors per
scene, from the asset library, placed without collisions, some near the
targets). Choices made here, where the spec is silent:

- **Which objects.** Standing, non-articulated assets of the scene's kind:
  household ``mug``, ``plate``, ``pen_holder``, ``vase``; chemistry ``beaker``,
  ``erlenmeyer_flask``, ``test_tube_rack``, ``mortar``, ``magnetic_stirrer``.
  Long lying tools (pen, rod, pestle, dropper, tube) are left out: standing
  they fall over. An asset is **excluded when a task object's name is one of
  its ``_``-separated tokens** (or the whole name): a second mug in
  mug_to_plate, or a second rack in tube_into_rack, would make the
  instruction ambiguous, which a benchmark must not do silently.
- **How many.** ``n`` uniform in the configured inclusive range (default 2-5).
- **Where.** Footprints are each object's horizontal bounding rectangle in
  the world (from its collision geoms' boxes: conservative). A distractor keeps
  ``clearance`` (3 cm) between footprints, stays on the reachable table
  (x 0.25-0.80 m, |y| <= 0.45 m) and out of the robot base's 0.22 m circle.
  The first ``ceil(n / 2)`` are *near*: their gap to one of the task objects
  (chosen in turn) is 3-8 cm, so they matter for grounding and for motion;
  the rest, and a near one that finds no place there, lie anywhere. An
  object that finds no place in 200 draws is taken out again and another
  asset drawn, up to ``3 n`` tries; a crowded table may end below ``n``
  (logged), never with an overlap.
- **Seeds.** Its own random stream (``[seed, 4, crc32(task)]``), so adding clutter does not
  move the task objects of a seed.
- **Names.** ``clutter<i>_<asset>``: no vocabulary alias matches them, so the
  oracle and the template planner never confuse a distractor with a target.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .objects import BuiltObject, geom_bounds, quat_about, quat_to_matrix

log = logging.getLogger("resem3d.simulator.clutter")

POOLS: dict[str, tuple[str, ...]] = {
    "household": ("mug", "plate", "pen_holder", "vase"),
    "chemistry": ("beaker", "erlenmeyer_flask", "test_tube_rack", "mortar", "magnetic_stirrer"),
}

WORKSPACE_X = (0.25, 0.80)
WORKSPACE_Y = (-0.45, 0.45)
BASE_KEEP_OUT = 0.22
CLEARANCE = 0.03
NEAR_GAP = (0.03, 0.08)
TRIES = 200


@dataclass(frozen=True)
class Footprint:
    """An axis-aligned rectangle on the table: centre and half extents."""

    x: float
    y: float
    hx: float
    hy: float

    def gap(self, other: "Footprint") -> float:
        """Distance between the rectangles; negative (minus the smaller overlap) when they overlap."""
        dx = abs(self.x - other.x) - self.hx - other.hx
        dy = abs(self.y - other.y) - self.hy - other.hy
        if dx < 0 and dy < 0:
            return max(dx, dy)
        return math.hypot(max(dx, 0.0), max(dy, 0.0))

    def moved(self, x: float, y: float) -> "Footprint":
        return Footprint(x, y, self.hx, self.hy)


def allowed_assets(scene_kind: str, task_objects: list[str]) -> list[str]:
    """The pool of `scene_kind` without the assets that name a task object."""
    if scene_kind not in POOLS:
        raise ValueError(f"no clutter pool for scene kind {scene_kind!r}; known: {sorted(POOLS)}")
    names = set(task_objects)
    return [a for a in POOLS[scene_kind] if a not in names and not names.intersection(a.split("_"))]


def footprint(obj: BuiltObject) -> Footprint:
    """The object's horizontal bounding rectangle in the world, from its collision geoms at
    their links' poses."""
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for link in obj.spec.links:
        pose = obj.links[link.name].entity.pose
        R, p = quat_to_matrix(pose.q), np.asarray(pose.p, float)
        for g in link.geoms:
            if not g.collide:
                continue
            c, e = geom_bounds(g)
            wc, we = p + R @ c, np.abs(R) @ e
            lo = np.minimum(lo, wc[:2] - we[:2])
            hi = np.maximum(hi, wc[:2] + we[:2])
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    return Footprint(float(centre[0]), float(centre[1]), float(half[0]), float(half[1]))


def on_workspace(f: Footprint) -> bool:
    corner = math.hypot(abs(f.x) - f.hx if abs(f.x) > f.hx else 0.0, abs(f.y) - f.hy if abs(f.y) > f.hy else 0.0)
    return (WORKSPACE_X[0] + f.hx <= f.x <= WORKSPACE_X[1] - f.hx
            and WORKSPACE_Y[0] + f.hy <= f.y <= WORKSPACE_Y[1] - f.hy
            and corner >= BASE_KEEP_OUT)


def sample_place(rng: np.random.Generator, shape: Footprint, placed: list[Footprint],
                 near: Footprint | None = None) -> Footprint | None:
    """`shape` moved to a place clear of `placed` by CLEARANCE, on the workspace; with `near`,
    its gap to `near` in NEAR_GAP. None when TRIES draws fail."""
    for _ in range(TRIES):
        if near is None:
            x, y = rng.uniform(*WORKSPACE_X), rng.uniform(*WORKSPACE_Y)
        else:
            reach_x = near.hx + shape.hx + NEAR_GAP[1]
            reach_y = near.hy + shape.hy + NEAR_GAP[1]
            x, y = near.x + rng.uniform(-reach_x, reach_x), near.y + rng.uniform(-reach_y, reach_y)
        f = shape.moved(float(x), float(y))
        if not on_workspace(f) or any(f.gap(o) < CLEARANCE for o in placed):
            continue
        if near is not None and not (NEAR_GAP[0] <= f.gap(near) <= NEAR_GAP[1]):
            continue
        return f
    return None


def add_clutter(sim, rng: np.random.Generator, count_range: tuple[int, int]) -> list[str]:
    """Build and place the distractors of this episode in `sim` (a SimEngine whose task
    objects are placed); returns their names."""
    import sapien

    from .library import from_asset
    from .objects import build_object

    lo, hi = count_range
    if hi <= 0:
        return []
    pool = allowed_assets(sim.task.scene, list(sim.objects))
    if not pool:
        return []
    n = int(rng.integers(lo, hi + 1))
    task_prints = {name: footprint(o) for name, o in sim.objects.items()}
    placed = list(task_prints.values())
    anchors = [task_prints[sim.task.target]] + [f for k, f in task_prints.items() if k != sim.task.target]
    names: list[str] = []
    for _ in range(3 * n):
        if len(names) == n:
            break
        i = len(names)
        asset = pool[int(rng.integers(len(pool)))]
        yaw = float(rng.uniform(-math.pi, math.pi))
        spec = from_asset(asset, spec_name=f"clutter{i}_{asset}")
        obj = build_object(sim.scene, spec, visuals=sim.config.render)
        obj.set_pose(sapien.Pose([0, 0, 0], list(quat_about((0, 0, 1), yaw))))
        own = footprint(obj)                       # at the origin: its centre is the offset
        f = None
        if i < math.ceil(n / 2):
            f = sample_place(rng, own, placed, anchors[i % len(anchors)])
        if f is None:
            f = sample_place(rng, own, placed)
        if f is None:
            _remove(sim.scene, obj)
            continue
        obj.set_pose(sapien.Pose([f.x - own.x, f.y - own.y, 0.0], list(quat_about((0, 0, 1), yaw))))
        placed.append(f)
        sim.objects[spec.name] = obj
        names.append(spec.name)
    if len(names) < n:
        log.info("clutter: %d of %d distractors found a free place", len(names), n)
    return names


def _remove(scene, obj: BuiltObject) -> None:
    if obj.articulation is not None:
        scene.remove_articulation(obj.articulation)
    else:
        scene.remove_entity(obj.root)
    for ent, _link, _part in obj.visuals:
        scene.remove_entity(ent)
