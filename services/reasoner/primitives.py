"""The primitive API generated programs may call (reference-facts 1.e),
bound to a `WorldView` and the store of grounded constraints.

Three program kinds see three sets of names (`api_names(kind)`):

* ``condition`` (pre- and postconditions): the queries below; the program
  sets ``ret_val`` to a truth value.
* ``cost``: the queries plus `reach_cost`, `orientation_cost`, `axis_cost`
  (see `costs.py`); ``ret_val`` is a `CostSpec`. It is re-run at every control
  iteration, so the targets follow the tracked constraints (the reference's
  ``# Target`` section).
* ``action`` (SubtaskExecution): the queries plus `execute_motion`,
  `open_gripper`, `close_gripper`, `go_home`; ``ret_val`` is a bool.

Queries (positions in metres, world frame; quaternions w, x, y, z):

| name | meaning |
|---|---|
| get_ee_pose() | [x, y, z, qw, qx, qy, qz] |
| get_ee_pos(), get_ee_quat() | tool position (3), orientation (4) |
| get_ee_axis(axis) | tool-frame axis "x"/"y"/"z" in the world |
| start_ee_pos(), start_ee_quat() | the tool pose when this subtask started |
| vector_in_ee_frame(v, quat=None) | R(quat)^T v (quat defaults to the current tool orientation) |
| ee_vector_in_world(v) | R_ee v: a tool-frame vector in the world |
| point_in_ee_frame(p) | p in the current tool frame (the reference's get_constr_to_ee) |
| get_constraint(cid) | tracked position of constraint "object/name" (grounded position when not tracked) |
| get_constraint_init(cid) | its position when it was grounded |
| get_constraint_first(cid) | its position when the task first grounded it (before any re-grounding) |
| get_constraint_grasped(cid) | its position just before the gripper first closed on its object (its current position until then) |
| get_constraint_normal(cid) | unit normal of its part's surface when grounded (plane fit, towards the camera) |
| constraint_tracked(cid) | the tracker has not lost it (a point within occlusion_radius_m of the tool or of a carried point, or carried, counts as tracked: the gripper or the tool hides it) |
| is_gripper_closed() | the last gripper command was close |
| is_object_grasped(pos, th=0.02) | gripper closed and the tool within th of pos (reference: distance only) |
| compute_pos_diff(p1, p2, th) | ‖p1 − p2‖ < th (numbers: |p1 − p2| < th) |
| compute_orientation_diff(q1, q2, th) | 2·acos|q1·q2| < th (radians) |
| compute_vector_diff(v, axis, th, degree=0, direction=1) | |angle(v, direction·axis) − degree| < th (degrees) |
| horizontal_distance(p1, p2) | distance in the x-y plane |
| vector_angle(v1, v2) | degrees |
| quat_angle(q1, q2) | radians |
| quat_from_euler(rx, ry, rz) | extrinsic xyz, degrees → wxyz |
| rotate_quat(q, axis, degrees, frame="world") | q rotated about a world (or "object": q's own) axis (transform_orientation) |
| robot_base() | the robot base position |
| elapsed() | simulated seconds since this subtask started |
| ee_speed() | tool speed (m/s) over the last 0.25 s of observations (stall detection) |
| grasp_ee_pos(), grasp_ee_quat() | the tool pose when the gripper last closed (start pose before any close) |
| table_height() | the support surface height: the world's if it knows it, else the lowest grounded constraint |
| swept_angle(cid, center, position=None) | degrees the constraint (or `position`, a point carried with it) has swept around the vertical axis through center since this subtask started (stateful, per cid) |
| holds_for(key, condition) | seconds `condition` has been continuously true (stateful, per key) |
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np

from resem3d.reasoner import costs, geometry
from resem3d.reasoner.interfaces import GroundedConstraint, WorldView

ProgramKind = Literal["condition", "cost", "action"]

QUERY_NAMES = (
    "get_ee_pose", "get_ee_pos", "get_ee_quat", "get_ee_axis", "start_ee_pos", "start_ee_quat",
    "vector_in_ee_frame", "ee_vector_in_world", "point_in_ee_frame", "get_constraint", "get_constraint_init",
    "get_constraint_first", "get_constraint_grasped", "constraint_tracked", "is_gripper_closed",
    "is_object_grasped", "compute_pos_diff", "compute_orientation_diff", "compute_vector_diff",
    "horizontal_distance", "vector_angle", "quat_angle", "quat_from_euler", "rotate_quat", "robot_base", "elapsed", "swept_angle", "holds_for",
    "ee_speed", "grasp_ee_pos", "grasp_ee_quat", "table_height", "get_constraint_normal",
)
COST_NAMES = ("reach_cost", "orientation_cost", "axis_cost")
ACTION_NAMES = ("execute_motion", "open_gripper", "close_gripper", "go_home")
GRASP_DISTANCE_M = 0.02


def api_names(kind: ProgramKind) -> frozenset[str]:
    if kind == "condition":
        return frozenset(QUERY_NAMES)
    if kind == "cost":
        return frozenset(QUERY_NAMES + COST_NAMES)
    if kind == "action":
        return frozenset(QUERY_NAMES + ACTION_NAMES)
    raise ValueError(f"unknown program kind {kind!r}: expected condition, cost or action")


class UnknownConstraint(KeyError):
    def __str__(self) -> str:
        return f"unknown constraint {self.args[0]!r}"


class ConstraintStore:
    """The constraints grounded so far, by id; `replace` on re-grounding."""

    def __init__(self) -> None:
        self.items: dict[str, GroundedConstraint] = {}
        self.first: dict[str, np.ndarray] = {}     # cid -> position at its first grounding

    def put(self, constraint: GroundedConstraint) -> None:
        self.items[constraint.id] = constraint
        self.first.setdefault(constraint.id, np.asarray(constraint.position, dtype=float).copy())

    def get(self, cid: str) -> GroundedConstraint:
        try:
            return self.items[cid]
        except KeyError:
            raise UnknownConstraint(cid) from None

    def __contains__(self, cid: str) -> bool:
        return cid in self.items

    def all(self) -> list[GroundedConstraint]:
        return list(self.items.values())


def _v3(x: Any, what: str = "vector") -> np.ndarray:
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"{what} must have 3 numbers, got shape {arr.shape}")
    return arr


@dataclass
class _SubtaskState:
    start_time: float = 0.0
    start_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    sweep: dict[str, tuple[float, float]] = field(default_factory=dict)   # cid -> (last angle, total)
    holds: dict[str, float] = field(default_factory=dict)                 # key -> since


class Primitives:
    """The primitive functions, bound to one world and one constraint store."""

    def __init__(self, world: WorldView, store: ConstraintStore, *,
                 grasp_distance_m: float = GRASP_DISTANCE_M, closed_loop: bool = True,
                 attach_distance_m: float = 0.05, fusion_gate_m: float = 0.015,
                 occlusion_radius_m: float = 0.06, left_behind_m: float = 0.02,
                 left_behind_moved_m: float = 0.06, hidden_median_n: int = 5,
                 hidden_jump_m: float = 0.03, unheld_rise_m: float = 0.03) -> None:
        self.world = world
        self.store = store
        self.grasp_distance_m = grasp_distance_m
        self.closed_loop = closed_loop
        self.attach_distance_m = attach_distance_m
        self.fusion_gate_m = fusion_gate_m
        self.grounded_view: set[str] = set()       # ids read at their (fresh) grounded position
        self.handled: set[str] = set()             # objects the gripper closed on during the task
        self.first_grasped: dict[str, np.ndarray] = {}   # cid -> position before its object's first grasp
        self.at_grasp: dict[str, np.ndarray] = {}        # cid -> position before the last close (attached ids)
        self.left_behind: list[str] = []                  # what `get_constraint` found not in the hand (said once)
        self.looked = False                                # the held object was looked at again since the close
        self.grip: str | None = None                       # the constraint the fingers closed on (nearest the tool)
        self.occlusion_radius_m = occlusion_radius_m
        self.left_behind_m = left_behind_m
        self.left_behind_moved_m = left_behind_moved_m
        self.attached: dict[str, np.ndarray] = {}    # cid -> point in the tool frame at the grasp
        self.released: dict[str, np.ndarray] = {}    # cid -> where a carried point was let go (open loop)
        self.trusted: dict[str, np.ndarray] = {}     # cid -> where a point hidden by the tool is taken to be
        self.hidden_median_n = hidden_median_n
        self.hidden_jump_m = hidden_jump_m
        self.unheld_rise_m = unheld_rise_m
        self.seen: dict[str, deque[np.ndarray]] = {}  # cid -> its last distinct observations not hidden
        self.state = _SubtaskState()
        self.actions: dict[str, Callable[[], bool]] = {}
        self.history: list[tuple[float, np.ndarray]] = []
        pose = world.ee_pose()
        self.grasp_pose = (pose.position.copy(), pose.quat.copy())
        self.begin_subtask()

    def observe(self) -> None:
        """Record the tool position now (the executor calls this every control iteration)."""
        t = self.world.time()
        if self.history and t <= self.history[-1][0]:
            return
        self.history.append((t, self.world.ee_pose().position.copy()))
        while len(self.history) > 2 and self.history[1][0] < t - 1.0:
            self.history.pop(0)

    def before_close(self) -> None:
        """Snapshot the constraint positions before the fingers close (they may then hide them)."""
        self.attached = {}
        self._pre_grasp = {c.id: self.get_constraint(c.id) for c in self.store.all()}

    def note_gripper_closed(self) -> None:
        """Remember the grasp pose, and which object's constraints now move with the tool
        (the object of the grounded constraint nearest the tool, within attach_distance_m,
        at positions taken by `before_close`)."""
        pose = self.world.ee_pose()
        self.grasp_pose = (pose.position.copy(), pose.quat.copy())
        self.looked = False
        r = geometry.quat_to_matrix(pose.quat)
        snap = getattr(self, "_pre_grasp", None) or {c.id: self.get_constraint(c.id) for c in self.store.all()}
        self._pre_grasp = {}
        best, best_d = None, self.attach_distance_m
        for c in self.store.all():
            d = float(np.linalg.norm(snap[c.id] - pose.position)) if c.id in snap else math.inf
            if d < best_d:
                best, best_d = c, d
        self.attached = {}
        self.grip = best.id if best is not None else None
        if best is not None:
            self.handled.add(best.object)
            for c in self.store.all():
                if c.object == best.object and c.id in snap:
                    self.attached[c.id] = r.T @ (snap[c.id] - pose.position)
                    self.at_grasp[c.id] = snap[c.id].copy()
                    self.first_grasped.setdefault(c.id, snap[c.id].copy())

    def reattach(self, cid: str, position: Any) -> None:
        """Carry `cid` from `position` (seen now, the gripper closed) instead of its offset at the close."""
        pose = self.world.ee_pose()
        self.attached[cid] = geometry.quat_to_matrix(pose.quat).T @ (_v3(position, "position") - pose.position)
        self.trusted.pop(cid, None)
        self.seen.pop(cid, None)

    def note_gripper_opened(self) -> None:
        pose = self.world.ee_pose()
        r = geometry.quat_to_matrix(pose.quat)
        for cid, local in self.attached.items():
            self.released[cid] = pose.position + r @ local
            self._trust(cid, self.released[cid])
        self.attached = {}

    def forget(self, cid: str) -> None:
        """A constraint was grounded again: drop what was propagated for it."""
        self.released.pop(cid, None)
        self.attached.pop(cid, None)
        self.trusted.pop(cid, None)
        self.seen.pop(cid, None)

    def hidden_by_tool(self, position: Any, carried: bool = True) -> bool:
        """`position` is within `occlusion_radius_m` of the tool or (`carried`) of a carried point
        (a pestle grinding over a mortar's centre hides it from the camera)."""
        p = _v3(position, "position")
        near = [self.world.ee_pose().position] + ([self._carried(c) for c in self.attached] if carried else [])
        return any(float(np.linalg.norm(p - q)) <= self.occlusion_radius_m for q in near)

    def _carried(self, cid: str) -> np.ndarray:
        pose = self.world.ee_pose()
        return pose.position + geometry.quat_to_matrix(pose.quat) @ self.attached[cid]

    def begin_subtask(self) -> None:
        pose = self.world.ee_pose()
        self.state = _SubtaskState(start_time=self.world.time(), start_pos=pose.position.copy(),
                                   start_quat=pose.quat.copy())
        self.history = []

    # -- poses ----------------------------------------------------------------
    def get_ee_pose(self) -> np.ndarray:
        p = self.world.ee_pose()
        return np.concatenate([p.position, p.quat])

    def get_ee_pos(self) -> np.ndarray:
        return self.world.ee_pose().position.copy()

    def get_ee_quat(self) -> np.ndarray:
        return self.world.ee_pose().quat.copy()

    def get_ee_axis(self, axis: str) -> np.ndarray:
        if axis not in costs.AXES:
            raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
        return geometry.quat_rotate(self.world.ee_pose().quat, costs.AXES[axis])

    def start_ee_pos(self) -> np.ndarray:
        return self.state.start_pos.copy()

    def start_ee_quat(self) -> np.ndarray:
        return self.state.start_quat.copy()

    def vector_in_ee_frame(self, v: Any, quat: Any = None) -> np.ndarray:
        q = self.world.ee_pose().quat if quat is None else geometry.quat_normalize(quat)
        return geometry.quat_to_matrix(q).T @ _v3(v)

    def ee_vector_in_world(self, v: Any) -> np.ndarray:
        return geometry.quat_to_matrix(self.world.ee_pose().quat) @ _v3(v)

    def point_in_ee_frame(self, p: Any) -> np.ndarray:
        pose = self.world.ee_pose()
        return geometry.quat_to_matrix(pose.quat).T @ (_v3(p, "point") - pose.position)

    def robot_base(self) -> np.ndarray:
        return _v3(self.world.base_position(), "base position")

    # -- constraints ----------------------------------------------------------
    def get_constraint(self, cid: str) -> np.ndarray:
        """Closed loop: the tracker's position. A carried point (its object was nearest the
        tool when the gripper closed, and the gripper does not report an empty grasp) is
        predicted by its rigid motion with the tool; the tracker's estimate is used only
        while it is tracked and within `fusion_gate_m` of that prediction (near the fingers
        the tracker is often occluded or jumps to the gripper). Any other point reported
        within `occlusion_radius_m` of the tool or of a carried point keeps its position from
        before (the tracker's features jump onto the tool passing over it: a mortar's centre
        followed the grinding pestle by 3 cm, measured): the per-axis median of its last
        `hidden_median_n` distinct observations, not the last one alone (a beaker's rim, seen with
        depth noise, came at 0.41-0.43 m in x from frame to frame, and the one frame taken as the
        descent began was 9 mm off; tuning seed 100). A view farther than `hidden_jump_m` from that
        median (beyond the noise: the object was pushed) starts the window again. The point counts
        as hidden when its view is near the tool or a carried point, or its kept position near the
        tool itself: with the fingers round a beaker the tracker's rim jumped 7 cm off, out of the
        tool's reach, and the descent followed it into the beaker's side (tuning seed 100). (Not
        near a carried point: a pen's tip over its holder hides the old place of a holder pushed
        away, and the push must still be seen.) A point the tracker reports OCCLUDED or LOST (its
        last place, held: the arm in front of it, perception.robot_mask) keeps that kept position
        too: a drawer's handle hidden by the fingers through the pull is reported where the grasp
        began, while its carried place was let go at the open drawer. A view of a point of an object
        the gripper never closed on that lies more than `unheld_rise_m` above its first grounding is
        not taken either: nothing lifts what is not grasped (a push moves it along the table, a fall
        brings it down), and the tracked centre of a mortar's bowl rode up on the pestle grinding in
        it, 6 cm, and the circle's centre went with it 13 cm off the mortar (grind, tuning seed 100).
        Open loop: the grounded position, moved rigidly with the tool while carried."""
        grounded = self.store.get(cid)
        if cid in self.grounded_view:                # the program's verification: the fresh grounding
            return np.asarray(grounded.position, dtype=float).copy()
        if not self.closed_loop:
            if cid in self.attached:
                return self._carried(cid)
            return np.asarray(self.released.get(cid, grounded.position), dtype=float).copy()
        obs = self.world.constraint(cid)
        if cid in self.attached and self.world.grasped() is not False:
            predicted = self._carried(cid)
            if obs is not None and obs.state == "tracked":
                seen = np.asarray(obs.position, dtype=float)
                if float(np.linalg.norm(seen - predicted)) < self.fusion_gate_m:
                    return seen.copy()
                if self._left_behind(cid, seen, predicted):
                    self._drop(grounded.object, float(np.linalg.norm(predicted - self.at_grasp[cid])))
                    self._trust(cid, seen)
                    return seen.copy()
            return predicted
        if obs is None:
            return np.asarray(grounded.position, dtype=float).copy()
        kept = self.trusted.get(cid)
        if obs.state in ("occluded", "lost") and kept is not None:
            return kept.copy()                     # an occluded or lost point's report is its old place
        if (grounded.object not in self.handled
                and float(obs.position[2]) - float(self.store.first[cid][2]) > self.unheld_rise_m):
            # rode up on the tool or the carried object: not a view of this point
            return (kept if kept is not None else np.asarray(grounded.position, dtype=float)).copy()
        if kept is not None and (self.hidden_by_tool(obs.position) or self.hidden_by_tool(kept, carried=False)):
            return kept.copy()
        position = np.asarray(obs.position, dtype=float).copy()
        window = self.seen.get(cid)
        if window is None or float(np.linalg.norm(position - kept)) > self.hidden_jump_m:
            self._trust(cid, position)             # first seen, or moved (pushed): start again from here
        elif not np.array_equal(window[-1], position):
            window.append(position)
            self.trusted[cid] = np.median(np.stack(window), axis=0)
        return position

    def _trust(self, cid: str, position: np.ndarray) -> None:
        """From now on `cid` is taken to be at `position` (until it is seen again)."""
        self.trusted[cid] = np.asarray(position, dtype=float).copy()
        self.seen[cid] = deque([self.trusted[cid].copy()], maxlen=self.hidden_median_n)

    def _left_behind(self, cid: str, seen: np.ndarray, predicted: np.ndarray) -> bool:
        """The tracker sees the carried point still where it was when the gripper closed (within
        `left_behind_m`) while its prediction has gone `left_behind_moved_m` with the hand: what the
        fingers hold is not this object. The fingers had closed on a test-tube rack beside a beaker
        knocked over by the approach; its carried points followed the hand, so every 'held' check
        passed and the rack was poured (pour, tuning seed 100). An object really lifted leaves no
        surface at its old depth for the tracker to stay on: the table behind lies deeper.

        Only the point the fingers closed on counts: a held tool may pivot in the grasp, its far
        end left on the table while the hand lifts its handle (a pestle's head, seen 6 cm behind
        its prediction, was taken for not held, tuning seed 100). And only a point grounded at
        least 2·`left_behind_m` above the table: under a thin lying object the table is as near
        as its own surface (a pestle's handle 1.2 cm high, lifted, was taken for left behind,
        tuning seed 100)."""
        start = self.at_grasp.get(cid)
        if cid != self.grip or start is None:
            return False
        try:
            height = float(self.store.get(cid).position[2]) - self.table_height()
        except RuntimeError:
            return False
        return (height >= 2 * self.left_behind_m
                and float(np.linalg.norm(seen - start)) < self.left_behind_m
                and float(np.linalg.norm(predicted - start)) > self.left_behind_moved_m)

    def _drop(self, obj: str, moved: float) -> None:
        """Stop carrying `obj`'s points: the tracker reads them again, so the 'held' checks fail."""
        for c in self.store.all():
            if c.object == obj and c.id in self.attached:
                del self.attached[c.id]
        self.left_behind.append(f"{obj}'s points stayed where the gripper closed while the hand moved "
                                f"{100 * moved:.0f} cm: it is not in the hand")

    def get_constraint_init(self, cid: str) -> np.ndarray:
        return np.asarray(self.store.get(cid).position, dtype=float).copy()

    def get_constraint_first(self, cid: str) -> np.ndarray:
        self.store.get(cid)
        return self.store.first[cid].copy()

    def get_constraint_grasped(self, cid: str) -> np.ndarray:
        """Where the point was when its object was first grasped: a drawer's closed place even when
        the cabinet was pushed between grounding and grasp (6-7 cm out along the front's normal,
        so that a pull counted from the grounding stopped at 56-58 % of the travel, disturbance
        seeds 6 and 8), and after a slip and re-grasp mid-pull."""
        if cid in self.first_grasped:
            self.store.get(cid)
            return self.first_grasped[cid].copy()
        return self.get_constraint(cid)

    def get_constraint_normal(self, cid: str) -> np.ndarray:
        c = self.store.get(cid)
        if c.normal is None:
            raise RuntimeError(f"get_constraint_normal({cid!r}): its part has no surface normal (no depth)")
        return np.asarray(c.normal, dtype=float).copy()

    def constraint_tracked(self, cid: str) -> bool:
        self.store.get(cid)
        if not self.closed_loop:
            return True
        obs = self.world.constraint(cid)
        if obs is not None and obs.state == "lost":
            # hidden by the arriving gripper or the carried tool, or carried: not lost for the program
            return cid in self.attached or self.hidden_by_tool(obs.position)
        return obs is None or obs.state != "lost"

    # -- gripper --------------------------------------------------------------
    def is_gripper_closed(self) -> bool:
        return bool(self.world.gripper_closed())

    def is_object_grasped(self, pos: Any, th: float = -1.0) -> bool:
        """Closed gripper, the tool within `th` (default 0.02 m) of `pos`, and the
        gripper not reporting an empty grasp."""
        th = self.grasp_distance_m if th is None or th < 0 else float(th)
        if not self.world.gripper_closed():
            return False
        if self.world.grasped() is False:
            return False
        return float(np.linalg.norm(self.world.ee_pose().position - _v3(pos, "position"))) < th

    # -- comparisons ----------------------------------------------------------
    @staticmethod
    def compute_pos_diff(p1: Any, p2: Any, th: float) -> bool:
        a, b = np.asarray(p1, dtype=float), np.asarray(p2, dtype=float)
        if a.ndim == 0 and b.ndim == 0:
            return bool(abs(float(a) - float(b)) < th)
        return bool(np.linalg.norm(a - b) < th)

    @staticmethod
    def compute_orientation_diff(q1: Any, q2: Any, th: float) -> bool:
        return bool(geometry.quat_angle(q1, q2) < th)

    @staticmethod
    def compute_vector_diff(v: Any, axis: Any, th: float, degree: float = 0.0, direction: float = 1.0) -> bool:
        a = _v3(axis, "axis") * (1.0 if direction >= 0 else -1.0)
        return bool(abs(geometry.vector_angle_deg(_v3(v), a) - degree) < th)

    @staticmethod
    def horizontal_distance(p1: Any, p2: Any) -> float:
        d = _v3(p1) - _v3(p2)
        return float(math.hypot(d[0], d[1]))

    @staticmethod
    def vector_angle(v1: Any, v2: Any) -> float:
        return geometry.vector_angle_deg(_v3(v1), _v3(v2))

    @staticmethod
    def quat_angle(q1: Any, q2: Any) -> float:
        return geometry.quat_angle(q1, q2)

    @staticmethod
    def quat_from_euler(rx: float, ry: float, rz: float) -> np.ndarray:
        return geometry.quat_from_euler_xyz(*(math.radians(float(a)) for a in (rx, ry, rz)))

    @staticmethod
    def rotate_quat(q: Any, axis: Any, degrees: float, frame: str = "world") -> np.ndarray:
        r = geometry.quat_from_axis_angle(_v3(axis, "axis"), math.radians(float(degrees)))
        q = geometry.quat_normalize(q)
        if frame == "world":
            return geometry.quat_mul(r, q)
        if frame == "object":
            return geometry.quat_mul(q, r)
        raise ValueError(f"frame must be 'world' or 'object', got {frame!r}")

    # -- time and progress ----------------------------------------------------
    def elapsed(self) -> float:
        return float(self.world.time() - self.state.start_time)

    def ee_speed(self, window_s: float = 0.25) -> float:
        self.observe()
        if len(self.history) < 2:
            return float("inf")
        t1, p1 = self.history[-1]
        older = [h for h in self.history if h[0] <= t1 - window_s]
        t0, p0 = older[-1] if older else self.history[0]
        if t1 - t0 < 0.5 * window_s:
            return float("inf")
        return float(np.linalg.norm(p1 - p0) / (t1 - t0))

    def grasp_ee_pos(self) -> np.ndarray:
        return self.grasp_pose[0].copy()

    def grasp_ee_quat(self) -> np.ndarray:
        return self.grasp_pose[1].copy()

    def table_height(self) -> float:
        known = getattr(self.world, "table_height", None)
        value = known() if callable(known) else None
        if value is not None:
            return float(value)
        zs = [float(c.position[2]) for c in self.store.all()]
        if not zs:
            raise RuntimeError("table_height(): the world does not know it and nothing is grounded")
        return min(zs)

    def swept_angle(self, cid: str, center: Any, position: Any = None) -> float:
        p = self.get_constraint(cid) if position is None else _v3(position, "position")
        c = _v3(center, "center")
        angle = math.atan2(p[1] - c[1], p[0] - c[0])
        last, total = self.state.sweep.get(cid, (angle, 0.0))
        delta = (angle - last + math.pi) % (2 * math.pi) - math.pi
        total += delta
        self.state.sweep[cid] = (angle, total)
        return abs(math.degrees(total))

    def holds_for(self, key: str, condition: Any) -> float:
        now = self.world.time()
        if bool(condition):
            since = self.state.holds.setdefault(str(key), now)
            return float(now - since)
        self.state.holds.pop(str(key), None)
        return 0.0

    # -- actions (bound by the executor) -------------------------------------
    def _action(self, name: str) -> Callable[[], bool]:
        def call() -> bool:
            fn = self.actions.get(name)
            if fn is None:
                raise RuntimeError(f"{name}() is not available here")
            return bool(fn())
        call.__name__ = name
        return call

    def api(self, kind: ProgramKind) -> dict[str, Any]:
        names = api_names(kind)
        out: dict[str, Any] = {}
        for name in names:
            if name in COST_NAMES:
                out[name] = getattr(costs, name)
            elif name in ACTION_NAMES:
                out[name] = self._action(name)
            else:
                out[name] = getattr(self, name)
        return out


def describe_api(kind: ProgramKind) -> str:
    """The names of `kind`, for prompts."""
    return ", ".join(sorted(api_names(kind)))
