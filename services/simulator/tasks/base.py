"""Task base class, registry and the scene description shared with the service.

A task is a class registered by name with fixed hooks (as ManiSkill's are):

- ``build()``: the objects of the task (ObjectSpec list), in their rest frames;
- ``randomize(rng)``: the initial layout from the seeded generator;
- ``evaluate()``: (success, details), from simulator state only;
- ``on_step()``: accumulates what a success check needs over time (swept
  angle, strokes, hold time);
- ``disturb_point()``: where the disturbance setting measures the end
  effector's distance to the current target (None: never disturb);
- ``demo(expert)``: a scripted solution from ground truth (tests, demos).

Every task's docstring has the same three sections: Task Description,
Randomizations, Success Conditions.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..objects import ObjectSpec, quat_about, quat_mul, quat_to_matrix

TASKS: dict[str, type["Task"]] = {}


def register(cls: type["Task"]) -> type["Task"]:
    if cls.name in TASKS:
        raise ValueError(f"task {cls.name!r} registered twice")
    TASKS[cls.name] = cls
    return cls


def make_task(name: str, sim, options: dict) -> "Task":
    from . import load_all

    load_all()
    if name not in TASKS:
        raise KeyError(f"unknown task {name!r}; known: {sorted(TASKS)}")
    return TASKS[name](sim, options)


class Task(abc.ABC):
    name: ClassVar[str]
    scene: ClassVar[str]              # household | chemistry
    instruction: ClassVar[str]
    target: ClassVar[str]             # the object the disturbance moves
    fixtures: ClassVar[tuple[str, ...]] = ()   # objects not scaled by object_scale
    clutter: ClassVar[bool] = True             # distractors may be added (clutter.py)

    def __init__(self, sim, options: dict) -> None:
        self.sim = sim
        self.options = dict(options)

    # hooks ---------------------------------------------------------------
    @abc.abstractmethod
    def build(self) -> list[ObjectSpec]:
        """The task's objects, in their rest frames."""

    @abc.abstractmethod
    def randomize(self, rng: np.random.Generator) -> None:
        """The initial layout, from the seeded generator."""

    def after_settle(self) -> None:
        """Called once the layout has settled (start of the episode)."""

    def on_step(self) -> None:
        """Called after every control period."""

    @abc.abstractmethod
    def evaluate(self) -> tuple[bool, dict]:
        """(success, details), from simulator state only."""

    disturb_region: ClassVar[str] = "body"

    def disturb_point(self) -> np.ndarray | None:
        """The target object's `disturb_region` centre (its origin when it has none)."""
        try:
            return self.region(self.target, self.disturb_region)[0]
        except KeyError:
            return self.position(self.target)

    @abc.abstractmethod
    def demo(self, expert) -> None:
        """A scripted solution from ground truth."""

    def scalable(self, obj: str) -> bool:
        return obj not in self.fixtures

    # helpers ---------------------------------------------------------------
    def obj(self, name: str):
        return self.sim.objects[name]

    def position(self, name: str) -> np.ndarray:
        return np.asarray(self.obj(name).pose.p, float)

    def rotation(self, name: str) -> np.ndarray:
        return quat_to_matrix(self.obj(name).pose.q)

    def tilt_deg(self, name: str) -> float:
        """Angle between the object's z axis and the world's vertical."""
        z = self.rotation(name)[:, 2]
        return math.degrees(math.acos(max(-1.0, min(1.0, float(z[2])))))

    def speed(self, name: str) -> float:
        comp = self.obj(name).links[self.obj(name).spec.links[0].name]
        try:
            return float(np.linalg.norm(comp.linear_velocity))
        except AttributeError:
            return 0.0

    def place(self, name: str, x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> None:
        import sapien

        self.obj(name).set_pose(sapien.Pose([x, y, z], list(quat_about((0, 0, 1), yaw))))

    def place_lying(self, name: str, x: float, y: float, yaw: float, height: float, length: float = 0.0) -> None:
        """Lay a long object (length along its local z) on the table, its middle
        (origin + length/2 along its axis) at (x, y)."""
        import sapien

        q = quat_mul(quat_about((0, 0, 1), yaw), quat_about((0, 1, 0), math.pi / 2))
        half = 0.5 * length * self.sim.object_scale
        self.obj(name).set_pose(sapien.Pose([x - half * math.cos(yaw), y - half * math.sin(yaw), height], list(q)))

    def axis(self, name: str) -> np.ndarray:
        return self.rotation(name)[:, 2]

    def point(self, name: str, local) -> np.ndarray:
        """A point given in the object's frame, in the world."""
        return self.position(name) + self.rotation(name) @ np.asarray(local, float)

    def region(self, name: str, region: str):
        return self.obj(name).region_world(region)

    def in_region(self, point, name: str, region: str, margin: float = 0.0) -> bool:
        c, R, h = self.region(name, region)
        local = R.T @ (np.asarray(point, float) - c)
        return bool(np.all(np.abs(local) <= np.asarray(h) + margin))

    def ee_distance(self, point) -> float:
        return float(np.linalg.norm(self.sim.tcp_position() - np.asarray(point, float)))


def sample_layout(rng: np.random.Generator, items: dict[str, tuple[tuple[float, float], tuple[float, float], float]],
                  tries: int = 200) -> dict[str, tuple[float, float]]:
    """Positions for items {name: ((xmin, xmax), (ymin, ymax), radius)} without overlaps."""
    for _ in range(tries):
        out: dict[str, tuple[float, float]] = {}
        ok = True
        for name, ((x0, x1), (y0, y1), r) in items.items():
            p = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
            for other, q in out.items():
                if math.dist(p, q) < r + items[other][2]:
                    ok = False
                    break
            if not ok:
                break
            out[name] = p
        if ok:
            return out
    raise RuntimeError("could not sample a layout without overlaps")


# -- scene description -------------------------------------------------------

@dataclass
class RegionInfo:
    name: str
    part: str
    center: list[float]
    quat: list[float]
    half_extents: list[float]


@dataclass
class ObjectInfo:
    name: str
    position: list[float]
    quat: list[float]
    parts: list[str]
    regions: list[RegionInfo]
    joints: dict[str, tuple[float, float, float]]   # name -> (position, lower, upper)
    material: str
    kind: str


@dataclass
class SceneInfo:
    task: str
    seed: int
    instruction: str
    scene: str
    setting: str
    object_scale: float
    target: str
    sim_time: float
    objects: list[ObjectInfo] = field(default_factory=list)
    labels: dict[int, tuple[str, str]] = field(default_factory=dict)

    @classmethod
    def of(cls, sim) -> "SceneInfo":
        from scipy.spatial.transform import Rotation

        task = sim.task
        objects = []
        for name, obj in sim.objects.items():
            regions = []
            for r in obj.spec.regions:
                c, R, h = obj.region_world(r.name)
                q = Rotation.from_matrix(R).as_quat()  # x y z w
                regions.append(RegionInfo(r.name, r.part, c.tolist(), [q[3], q[0], q[1], q[2]], list(h)))
            joints = {}
            if obj.articulation is not None:
                for j, qv in zip(obj.articulation.active_joints, obj.articulation.qpos):
                    lo, hi = j.limits[0]
                    joints[j.name] = (float(qv), float(lo), float(hi))
            pose = obj.pose
            objects.append(ObjectInfo(name, list(map(float, pose.p)), list(map(float, pose.q)), obj.spec.parts,
                                      regions, joints, obj.spec.material, obj.spec.kind))
        return cls(task.name, sim.seed, task.instruction, task.scene, sim.setting, sim.object_scale, task.target,
                   sim.sim_time, objects, dict(sim.label_parts()))
