"""The reasoner service: a thin bus adapter over the task program.

| key (resem3d.proto.keys) | message | direction |
|---|---|---|
| REASONER_TASK | TaskRequest -> TaskStatus | queryable: start a task (answers at once; one task at a time); options: setting, object_scale, refine, closed_loop, cancel (only cancels) |
| task_status(<robot>) | TaskStatus | out: every change of the task's state, stage or subtasks |
| joint_state(<robot>) | JointState | in: tool pose, gripper, sim time |
| SIM_CLOCK | Header | in: sim time, the only source of it (SimClock) |
| SIM_EPISODE | Episode | in: a reset someone else asked for restarts the clock |
| HEALTH_ALL | liveliness | in: a watched service (watch_services) that disappears fails the running task |
| constraints(<robot>, <task>) | ConstraintSet | in: tracked constraint points |
| controller_cost(<robot>) | CostSpec (controller.proto) | out: the goal of the current motion subtask |
| cmd_gripper(<robot>) | GripperCommand | out |
| perception("extract" / "refine" / "track") | perception.proto | requests |
| sim("reset" / "evaluate" / "ground_truth") | sim.proto | requests (env tasks; oracle backend) |

Backends (`planner`, `vision`): ``template`` (offline planner; planning only),
``oracle`` (vision from the simulator's ground truth, planning from the
templates), ``openai`` (an OpenAI-compatible endpoint: `openai_base_url`,
`openai_model`, key in `$OPENAI_API_KEY`); with `replay_dir` set, every
backend is wrapped in a `ReplayBackend` in `replay_mode`.

Reliability: a request is checked before anything starts (`check_request`: not empty,
an instruction of at most `max_instruction_chars`, a task id and env that fit a key);
refusals are FAILED statuses with ``"<kind>: <why>"`` messages (resem3d.replies). When
the controller, perception or simulator disappears (its liveliness token is gone, e.g.
after kill -9), the running task fails at once with ``SERVICE_LOST: <name>``, and new
tasks are refused until it is back.

Grasp state: the simulator's JointState says whether the last gripper command
was close and the finger opening; closed with the fingers apart by more than
`empty_grasp_opening_m` counts as holding something (no privileged state).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

import numpy as np

from resem3d import config as cfg
from resem3d import viz
from resem3d.replies import BadRequest, error_text, require
from resem3d.proto import common_pb2, constraints_pb2, control_pb2, controller_pb2, episode_pb2, keys
from resem3d.proto import perception_pb2
from resem3d.proto import sensors_pb2, sim_pb2, tasks_pb2
from resem3d.reasoner.costs import CostSpec
from resem3d.reasoner.geometry import quat_to_matrix
from resem3d.reasoner.interfaces import (ConstraintObservation, GridAffine, GridLabels, GroundedConstraint,
                                         PartLabel, PartLabels, Pose)
from resem3d.reasoner.mllm import MLLM, OpenAIBackend, OpenAIConfig, OracleBackend, ReplayBackend
from resem3d.reasoner.modules import TaskModules
from resem3d.reasoner.planner import TemplateBackend
from resem3d.reasoner.program import Event, ProgramConfig, Status, TaskProgram
from resem3d.reasoner.vocabulary import canonical
from resem3d.runtime import Service
from resem3d.reasoner.viz import ReasonerViz

log = logging.getLogger("resem3d.reasoner")
KEY_PART = re.compile(r"^[A-Za-z0-9_\-.]+$")      # what a task id or env name must be (it goes into keys)

TRACK_STATES = {constraints_pb2.TRACKED: "tracked", constraints_pb2.OCCLUDED: "occluded",
                constraints_pb2.LOST: "lost", constraints_pb2.STATIC: "static"}


@dataclass(kw_only=True)
class ReasonerConfig:
    robot: str = "panda"
    camera: str = "front"
    planner: Literal["template", "openai"] = "template"
    vision: Literal["oracle", "openai"] = "oracle"
    openai_base_url: str = ""
    openai_model: str = "gpt-4o"
    openai_timeout_s: float = 60.0
    replay_dir: str = ""
    replay_mode: Literal["record", "replay", "auto"] = "auto"
    request_timeout_s: float = 20.0          # bus requests to perception and the simulator
    control_period_s: float = 0.1
    max_attempts_per_subtask: int = 4
    max_regrounds: int = 3
    verify_home_timeout_s: float = 10.0      # the verification's move home, out of the cameras' view (0: stay)
    gripper_timeout_s: float = 3.0
    empty_grasp_opening_m: float = 0.003
    no_progress_s: float = 6.0               # the controller says NO_PROGRESS after this long: the subtask ends
    base_position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    table_height: float = float("nan")       # NaN: unknown (the lowest grounded point is used)
    home_joints: list[float] = field(default_factory=list)   # [] = the robot's home (its SRDF "default")
    evaluate: bool = True                    # ask the simulator for its verdict after an env task
    settle_s: float = 1.5                    # sim seconds to let objects come to rest before the verdict
    # Positional refinement asked of perception. "circle" by default: the official ("faithful") rim height
    # is the KDE mode of the mask's edge heights, which for tall containers lands on the body silhouette
    # (measured on the simulator's front camera: pen holder rim 0.100 m found at 0.007-0.012 m, test tube
    # rim 0.140 m at 0.044-0.075 m, seeds 0-2; the circle fit found both within 4 mm). "faithful" is the
    # reference behaviour, kept selectable.
    positional_method: Literal["faithful", "circle"] = "circle"
    # The clock (SimClock): the largest forward step of the simulator's clock taken at once, and how
    # many consistent samples an unsynced clock (at start, after a reset) needs before it takes one.
    clock_max_jump_s: float = 0.5
    clock_sync_count: int = 3
    # Services whose liveliness token (resem3d/health/<name>) the running task needs: when one that was
    # seen disappears, the task fails at once with SERVICE_LOST ("SERVICE_LOST: <name>").
    watch_services: list[str] = field(default_factory=lambda: ["controller", "perception", "simulator"])
    max_instruction_chars: int = 2000

    def __post_init__(self) -> None:
        cfg.check(self.planner in ("template", "openai"), "reasoner", "planner", self.planner, "template or openai")
        cfg.check(self.vision in ("oracle", "openai"), "reasoner", "vision", self.vision, "oracle or openai")
        cfg.check(self.replay_mode in ("record", "replay", "auto"), "reasoner", "replay_mode", self.replay_mode,
                  "record, replay or auto")
        cfg.check(len(self.base_position) == 3, "reasoner", "base_position", self.base_position, "3 numbers")
        cfg.check(self.positional_method in ("faithful", "circle"), "reasoner", "positional_method",
                  self.positional_method, "faithful or circle")
        cfg.check(self.request_timeout_s > 0, "reasoner", "request_timeout_s", self.request_timeout_s, "seconds > 0")
        cfg.check(self.control_period_s > 0, "reasoner", "control_period_s", self.control_period_s, "seconds > 0")
        cfg.check(math.isfinite(self.clock_max_jump_s) and 0 < self.clock_max_jump_s <= 10, "reasoner",
                  "clock_max_jump_s", self.clock_max_jump_s, "0 < seconds <= 10")
        cfg.check(1 <= self.clock_sync_count <= 100, "reasoner", "clock_sync_count", self.clock_sync_count,
                  "1..100 samples")
        cfg.check(all(KEY_PART.match(n) for n in self.watch_services), "reasoner", "watch_services",
                  self.watch_services, "service names (letters, digits, '_', '-', '.')")
        cfg.check(1 <= self.max_instruction_chars <= 100_000, "reasoner", "max_instruction_chars",
                  self.max_instruction_chars, "1..100000")
        cfg.check((self.planner != "openai" and self.vision != "openai") or bool(self.openai_base_url) or
                  bool(self.replay_dir and self.replay_mode == "replay"), "reasoner", "openai_base_url",
                  self.openai_base_url, "an endpoint URL when planner or vision is openai")


# ---------------------------------------------------------------------------
# Messages <-> core types (pure)
# ---------------------------------------------------------------------------
def _vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


MAX_SCENE_EXEMPT = 64      # the controller's limit (resem3d.controller.costs.MAX_EXEMPT)


def cost_spec_to_proto(spec: CostSpec, spec_id: str, no_progress_s: float = 600.0,
                       exempt: Sequence[np.ndarray] = (),
                       boxes: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> controller_pb2.CostSpec:
    msg = controller_pb2.CostSpec(id=spec_id, timeout_s=600.0, no_progress_s=no_progress_s)
    msg.header.wall_time_ns = time.time_ns()
    for p in list(exempt)[:MAX_SCENE_EXEMPT]:
        if np.isfinite(p).all():
            msg.scene_exempt.add(x=float(p[0]), y=float(p[1]), z=float(p[2]))
    for lo, hi in list(boxes)[:MAX_SCENE_EXEMPT]:
        if np.isfinite(lo).all() and np.isfinite(hi).all():
            b = msg.scene_exempt_box.add()
            b.lo.x, b.lo.y, b.lo.z = (float(v) for v in lo)
            b.hi.x, b.hi.y, b.hi.z = (float(v) for v in hi)
    for t in spec.terms:
        term = msg.terms.add(weight=t.weight)
        if t.kind == "position":
            term.kind = "position"
            term.target_position.x, term.target_position.y, term.target_position.z = t.target
        elif t.kind == "quaternion":
            term.kind = "orientation"
            o = term.target_orientation
            o.w, o.x, o.y, o.z = t.target
        else:
            term.kind = "axis"
            term.tool_axis.x, term.tool_axis.y, term.tool_axis.z = t.ee_vector
            term.world_axis.x, term.world_axis.y, term.world_axis.z = t.target
            term.angle = t.degree
    return msg


def status_to_proto(status: Status, sim_time: float = 0.0, success_check: bool = False) -> tasks_pb2.TaskStatus:
    msg = tasks_pb2.TaskStatus(task_id=status.task_id, instruction=status.instruction,
                               state=tasks_pb2.RunState.Value(status.state), stage=status.stage,
                               message=status.message, success_check=success_check)
    msg.header.wall_time_ns = time.time_ns()
    msg.header.sim_time = sim_time
    if status.failure:
        msg.failure = tasks_pb2.FailureCause.Value(status.failure)
    for s in status.subtasks:
        sub = msg.subtasks.add(index=s.index, description=s.description, state=tasks_pb2.RunState.Value(s.state),
                               stage=s.stage, attempts=s.attempts, message=s.message,
                               started_sim_time=s.started_sim_time, ended_sim_time=s.ended_sim_time)
        if s.failure:
            sub.failure = tasks_pb2.FailureCause.Value(s.failure)
    return msg


GRID_AXIS_MIN_SPAN_PX = 80.0   # canvas px: half a 160 px cell, so two rows (or columns) of cells


def fit_affine(cells: Sequence[perception_pb2.GridLabel]) -> GridAffine | None:
    """The canvas -> image map of a label grid, fitted per axis from the grid labels' canvas and
    image centroids.

    An axis whose canvas centroids span less than `GRID_AXIS_MIN_SPAN_PX` (one row or one column of
    cells: a thin lever seen along its length) cannot be fitted alone; it takes the other axis's
    scale, because the canvas keeps the mask's aspect ratio (perception's `normalize_mask`: the two
    scales agree to within one canvas pixel in the new size), and its offset from the centroids'
    means. When neither axis spans that far, one scale is fitted over both axes at once. None with
    fewer than 2 labels or all at one canvas point. (The per-axis fit alone gave None for a single
    row, and the refinement failed with "the grid's affine map" missing.) Perception's replies carry
    the exact map (`RefineReply.grid_map`, `grid_affine`); this fit serves replies without it."""
    if len(cells) < 2:
        return None
    canvas = np.array([[c.canvas_x, c.canvas_y] for c in cells], dtype=float)
    image = np.array([[c.u, c.v] for c in cells], dtype=float)
    scale: list[float | None] = [None, None]
    for k in (0, 1):
        if np.ptp(canvas[:, k]) >= GRID_AXIS_MIN_SPAN_PX:
            scale[k] = float(np.polyfit(canvas[:, k], image[:, k], 1)[0])
    if scale[0] is None and scale[1] is None:
        d, e = canvas - canvas.mean(0), image - image.mean(0)
        den = float((d * d).sum())
        if den < 1e-6:
            return None
        scale = [float((d * e).sum()) / den] * 2
    sx = scale[0] if scale[0] is not None else scale[1]
    sy = scale[1] if scale[1] is not None else scale[0]
    left, top = image.mean(0) - np.array([sx, sy]) * canvas.mean(0)
    return GridAffine(left=float(left), top=float(top), scale_x=float(sx), scale_y=float(sy),
                      offset_x=0.0, offset_y=0.0)


def grid_affine(reply: perception_pb2.RefineReply) -> GridAffine | None:
    """The reply's exact grid map when it has one, else the map fitted from its labels."""
    if reply.HasField("grid_map"):
        m = reply.grid_map
        return GridAffine(left=m.left, top=m.top, scale_x=m.scale_x, scale_y=m.scale_y, offset_x=m.offset_x,
                          offset_y=m.offset_y)
    return fit_affine(reply.grid_labels)


def _decode_mask(img: common_pb2.Image) -> np.ndarray | None:
    if not img.data:
        return None
    import cv2

    arr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    return None if arr is None else arr > 127


def task_options(options) -> dict[str, Any]:
    """TaskRequest.options: ``setting`` (static / disturbance) and ``object_scale`` for the
    simulator reset; ``refine`` and ``closed_loop`` (true / false) for the ablations."""
    def flag(name: str) -> bool:
        v = options.get(name, "true").strip().lower()
        if v not in ("true", "false", "1", "0", "yes", "no"):
            raise ValueError(f"{name} = {v!r}: expected true or false")
        return v in ("true", "1", "yes")

    setting = options.get("setting", "static")
    if setting not in ("static", "disturbance"):
        raise ValueError(f"setting = {setting!r}: expected static or disturbance")
    try:
        scale = float(options.get("object_scale", "1.0"))
    except ValueError:
        raise ValueError(f"object_scale = {options.get('object_scale')!r}: expected a number") from None
    known = {"setting", "object_scale", "refine", "closed_loop", "cancel"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"unknown option(s) {unknown}; known: {sorted(known)}")
    return {"setting": setting, "object_scale": scale, "refine": flag("refine"), "closed_loop": flag("closed_loop")}


def check_request(req: tasks_pb2.TaskRequest, max_instruction_chars: int = 2000) -> dict[str, Any]:
    """Refuse (BadRequest) what no task can be made of; else the parsed options (task_options).
    A cancel request is not checked here: it only ever cancels."""
    require(bool(req.instruction.strip() or req.env), "an empty request: give an instruction or an env")
    require(len(req.instruction) <= max_instruction_chars,
            f"the instruction has {len(req.instruction)} characters: at most {max_instruction_chars}")
    require(not req.task_id or (len(req.task_id) <= 100 and bool(KEY_PART.match(req.task_id))),
            f"task_id {req.task_id[:100]!r} is not valid: up to 100 letters, digits, '_', '-', '.'")
    require(not req.env or (len(req.env) <= 100 and bool(KEY_PART.match(req.env))),
            f"env {req.env[:100]!r} is not valid: a simulator task name")
    require(req.seed < 2 ** 32, f"seed {req.seed} is not valid: expected 0..{2 ** 32 - 1}")
    opts = {k: v for k, v in req.options.items() if not (k == "cancel" and v == "false")}
    require("cancel" not in opts, "cancel must be 'true' (a cancel request), or left out")
    try:
        return task_options(opts)
    except ValueError as exc:
        raise BadRequest(f"bad option: {exc}") from None


# ---------------------------------------------------------------------------
# The clock (pure)
# ---------------------------------------------------------------------------
class SimClock:
    """The reasoner's simulated time, driven only by the simulator's clock stream
    (``SIM_CLOCK``; pure, no bus).

    A time is taken when it is finite and moves forward by at most `max_jump_s`
    (0 < t - now <= max_jump_s; a repeat of `now` is a no-op). Anything else is
    refused and counted by reason (``nonfinite``, ``backwards``, ``jump``): the
    simulator's own stream advances by one control period per message and
    restarts only at a reset. At a reset the clock restarts (`restart`): either
    at a known time (the reasoner's own reset reply) or unsynced (an Episode
    message with a new episode number); an unsynced clock takes a time only after
    `sync_count` consecutive samples that move forward consistently, so one
    forged sample cannot capture it. A forged sample within `max_jump_s` of the
    truth can move the clock ahead by at most that much; the real stream then
    reads as "backwards" until it catches up (so at most `max_jump_s` of stall).
    """

    REASONS = ("nonfinite", "backwards", "jump")

    def __init__(self, max_jump_s: float = 0.5, sync_count: int = 3) -> None:
        self.max_jump_s = float(max_jump_s)
        self.sync_count = int(sync_count)
        self.now = 0.0
        self.synced = False
        self._candidates: list[float] = []
        self.rejected = {r: 0 for r in self.REASONS}
        self.resyncs = 0

    def restart(self, sim_time: float | None = None) -> None:
        """A simulator reset: restart at `sim_time` (synced), or unsynced when it is None."""
        self._candidates = []
        if sim_time is not None and math.isfinite(sim_time) and sim_time >= 0:
            self.now, self.synced = float(sim_time), True
        else:
            self.synced = False
        self.resyncs += 1

    def offer(self, t: float) -> str:
        """Offer one sample: '' when taken (or a repeat), else the reason it was refused."""
        if not math.isfinite(t) or t < 0:
            return self._refuse("nonfinite")
        if not self.synced:
            c = self._candidates
            if c and not (0.0 < t - c[-1] <= self.max_jump_s):
                c.clear()
            c.append(float(t))
            if len(c) >= self.sync_count:
                self.now, self.synced = c[-1], True
                c.clear()
            return ""
        dt = t - self.now
        if dt < 0:
            return self._refuse("backwards")
        if dt > self.max_jump_s:
            return self._refuse("jump")
        self.now = float(t)
        return ""

    def _refuse(self, reason: str) -> str:
        self.rejected[reason] += 1
        return reason


# ---------------------------------------------------------------------------
# Clients over the bus
# ---------------------------------------------------------------------------
class BusWorld:
    """WorldView from JointState, the sim clock and the task's ConstraintSet stream.

    Time comes from ``SIM_CLOCK`` alone, through a `SimClock` (refused samples are
    counted in `clock_rejected` and logged at most once a second); a JointState's
    header does not move it. An Episode with a new episode number (a reset that
    someone else asked for) restarts the clock unsynced."""

    def __init__(self, bus, config: ReasonerConfig) -> None:
        self.bus = bus
        self.config = config
        self._cv = threading.Condition()
        self._state: sensors_pb2.JointState | None = None
        self.clock = SimClock(config.clock_max_jump_s, config.clock_sync_count)
        self._episode_key: tuple[int, int] | None = None   # (episode, start_wall_ns) of the known episode
        self.episodes_refused = 0
        self._clock_logged = 0.0
        self._constraints: dict[str, ConstraintObservation] = {}
        self._task_sub = None
        # after a simulator reset: messages stamped (simulator's wall clock) before this are stale
        self.not_before_ns = 0
        self.on_tracked = None           # callback({id: (position, state)}, sim_time, wall_ns), for rerun
        bus.subscribe(keys.joint_state(config.robot), sensors_pb2.JointState, self._on_state)
        bus.subscribe(keys.SIM_CLOCK, common_pb2.Header, self._on_clock)
        bus.subscribe(keys.SIM_EPISODE, episode_pb2.Episode, self._on_episode)

    @property
    def _time(self) -> float:
        return self.clock.now

    def follow_task(self, task_id: str) -> None:
        with self._cv:
            self._constraints = {}
        if self._task_sub is not None:
            try:
                self._task_sub.undeclare()
            except Exception:
                pass
        self._task_sub = self.bus.subscribe(keys.constraints(self.config.robot, task_id),
                                            constraints_pb2.ConstraintSet, self._on_constraints)

    def reset_clock(self, sim_time: float, not_before_ns: int, episode: int | None = None) -> None:
        """The simulator was reset: its clock restarts at `sim_time`; joint states, clock ticks and
        constraint points stamped before `not_before_ns` belong to the previous episode."""
        with self._cv:
            self.clock.restart(float(sim_time))
            if episode is not None:
                self._episode_key = (int(episode), int(not_before_ns))
            self.not_before_ns = int(not_before_ns)
            self._state = None
            self._constraints = {}
            self._cv.notify_all()

    def _stale(self, header) -> bool:
        return bool(self.not_before_ns and header.wall_time_ns and header.wall_time_ns < self.not_before_ns)

    def _on_state(self, msg: sensors_pb2.JointState) -> None:
        with self._cv:
            if self._stale(msg.header):
                return
            self._state = msg
            self._cv.notify_all()

    def _on_clock(self, msg: common_pb2.Header) -> None:
        with self._cv:
            if self._stale(msg):
                return
            before = self.clock.now
            why = self.clock.offer(msg.sim_time)
            if self.clock.now != before:
                self._cv.notify_all()
        if why:
            now = time.monotonic()
            if now - self._clock_logged >= 1.0:
                self._clock_logged = now
                log.warning("refused a sim clock sample %r (%s; clock at %.3f s; refused so far: %s)",
                            msg.sim_time, why, before, self.clock.rejected)

    def _on_episode(self, msg: episode_pb2.Episode) -> None:
        """A reset this reasoner did not ask for: the clock restarts (unsynced) in the new episode.
        An episode is new when it started after the one known (``start_wall_ns``), and not in the
        future; the first one seen is the episode running when we joined (no restart)."""
        start = int(msg.start_wall_ns)
        with self._cv:
            key = (int(msg.episode), start)
            if key == self._episode_key:
                return
            if self._episode_key is None:
                self._episode_key = key
                return
            if start <= self._episode_key[1] or start > time.time_ns():
                self.episodes_refused += 1
                return
            self._episode_key = key
            self.not_before_ns = max(self.not_before_ns, start)
            self.clock.restart(None)
            self._state = None
            self._cv.notify_all()

    def clock_counters(self) -> dict[str, float]:
        with self._cv:
            out = {f"clock_rejected_{k}": float(v) for k, v in self.clock.rejected.items()}
            out["clock_restarts"] = float(self.clock.resyncs)
            out["episodes_refused"] = float(self.episodes_refused)
            out["clock_sim_time"] = float(self.clock.now)
            return out

    def _on_constraints(self, msg: constraints_pb2.ConstraintSet) -> None:
        with self._cv:
            if self._stale(msg.header):
                return
            for p in msg.points:
                self._constraints[p.id] = ConstraintObservation(p.id, _vec(p.position),
                                                                TRACK_STATES.get(p.track_state, "tracked"))
            seen = {cid: (c.position, c.state) for cid, c in self._constraints.items()}
        if self.on_tracked is not None:
            self.on_tracked(seen, msg.header.sim_time, msg.header.wall_time_ns)

    def wait_ready(self, timeout_s: float) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: self._state is not None, timeout_s)

    # WorldView
    def time(self) -> float:
        with self._cv:
            return self._time

    def wait(self, seconds: float) -> None:
        with self._cv:
            target = self._time + seconds
            self._cv.wait_for(lambda: self._time >= target, timeout=max(0.5, 4 * seconds))

    def _joint_state(self) -> sensors_pb2.JointState:
        with self._cv:
            if self._state is None:
                raise RuntimeError(f"no JointState on {keys.joint_state(self.config.robot)} yet")
            return self._state

    def ee_pose(self) -> Pose:
        s = self._joint_state().ee_pose
        o = s.orientation
        return Pose(_vec(s.position), np.array([o.w, o.x, o.y, o.z]) if (o.w, o.x, o.y, o.z) != (0, 0, 0, 0)
                    else np.array([1.0, 0.0, 0.0, 0.0]))

    def gripper_closed(self) -> bool:
        return bool(self._joint_state().gripper_closed)

    def grasped(self) -> bool | None:
        s = self._joint_state()
        if not s.gripper_closed:
            return None
        return bool(s.gripper_opening > self.config.empty_grasp_opening_m)

    def base_position(self) -> np.ndarray:
        return np.asarray(self.config.base_position, dtype=float)

    def table_height(self) -> float | None:
        h = self.config.table_height
        return None if math.isnan(h) else float(h)

    def constraint(self, cid: str) -> ConstraintObservation | None:
        with self._cv:
            return self._constraints.get(cid)

    def gripper_opening(self) -> float:
        return float(self._joint_state().gripper_opening)


class BusController:
    """ControllerClient: CostSpec on controller_cost(robot), GripperCommand on cmd_gripper(robot)."""

    def __init__(self, bus, config: ReasonerConfig, world: BusWorld) -> None:
        self.config = config
        self.world = world
        self.cost_pub = bus.publisher(keys.controller_cost(config.robot), controller_pb2.CostSpec)
        self.grip_pub = bus.publisher(keys.cmd_gripper(config.robot), control_pb2.GripperCommand)
        self._status: controller_pb2.ControllerStatus | None = None
        self._cv = threading.Condition()
        self._n = 0
        self._spec_id = ""
        bus.subscribe(keys.controller_status(config.robot), controller_pb2.ControllerStatus, self._on_status)

    def _on_status(self, msg: controller_pb2.ControllerStatus) -> None:
        with self._cv:
            self._status = msg
            self._cv.notify_all()

    def track(self, spec: CostSpec, exempt: Sequence[np.ndarray] = (),
              boxes: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> None:
        if not self._spec_id:
            self._n += 1
            self._spec_id = f"reasoner-{self._n}"
        self.cost_pub.put(cost_spec_to_proto(spec, self._spec_id, self.config.no_progress_s, exempt, boxes))

    def stalled(self) -> bool:
        """The controller reports NO_PROGRESS (or TIMEOUT) for the goal being tracked."""
        with self._cv:
            s = self._status
            return bool(self._spec_id and s is not None and s.spec_id == self._spec_id and s.state in (
                controller_pb2.CONTROLLER_NO_PROGRESS, controller_pb2.CONTROLLER_TIMEOUT))

    def hold(self) -> None:
        self._spec_id = ""
        msg = controller_pb2.CostSpec(id="")
        msg.header.wall_time_ns = time.time_ns()
        self.cost_pub.put(msg)

    def gripper(self, action: str, timeout_s: float) -> bool:
        msg = control_pb2.GripperCommand(robot=self.config.robot, action=control_pb2.GRIPPER_CLOSE
                                         if action == "close" else control_pb2.GRIPPER_OPEN)
        msg.header.wall_time_ns = time.time_ns()
        self.grip_pub.put(msg)
        want_closed = action == "close"
        start = self.world.time()
        last, still = None, 0
        while self.world.time() - start < timeout_s:
            self.world.wait(self.config.control_period_s)
            try:
                closed, opening = self.world.gripper_closed(), self.world.gripper_opening()
            except RuntimeError:
                continue
            if closed == want_closed:
                still = still + 1 if last is not None and abs(opening - last) < 1e-4 else 0
                if still >= 2:
                    return True
            last = opening
        return False

    def home(self, timeout_s: float) -> bool:
        self._n += 1
        spec_id = f"reasoner-home-{self._n}"
        msg = controller_pb2.CostSpec(id=spec_id, timeout_s=timeout_s)
        home = list(self.config.home_joints)
        if not home:
            from resem3d.robots import get_robot

            home = [float(v) for v in get_robot(self.config.robot).home_q]
        msg.terms.add(kind="joint_position", weight=1.0, joint_target=home)
        self.cost_pub.put(msg)
        deadline = time.monotonic() + timeout_s
        with self._cv:
            ok = self._cv.wait_for(lambda: self._status is not None and self._status.spec_id == spec_id
                                   and self._status.state == controller_pb2.CONTROLLER_CONVERGED,
                                   timeout=max(0.0, deadline - time.monotonic()))
        self.hold()
        return bool(ok)


class BusPerception:
    """PerceptionClient over perception("extract" / "refine" / "track")."""

    def __init__(self, bus, config: ReasonerConfig, *, include_masks: bool) -> None:
        self.bus = bus
        self.config = config
        self.include_masks = include_masks
        self.task_id = "task"
        self.last_prompt: bytes = b""
        self.not_before_ns = 0           # set at a reset: extract only from frames stamped after it

    def _req(self, verb: str, msg, reply_type):
        reply = self.bus.request(keys.perception(verb), msg, reply_type, timeout_s=self.config.request_timeout_s)
        if not reply.ok:
            raise RuntimeError(f"perception {verb}: {reply.error}")
        return reply

    def extract_labels(self) -> PartLabels:
        req = perception_pb2.ExtractRequest(include_masks=self.include_masks)
        req.header.wall_time_ns = self.not_before_ns   # perception waits for a frame stamped after it
        reply = self._req("extract", req, perception_pb2.ExtractReply)
        if self.not_before_ns and reply.header.wall_time_ns < self.not_before_ns:
            raise RuntimeError(f"perception extract: frame {reply.header.seq} is from before the reset")
        labels, masks = {}, {}
        for lab in reply.labels:
            labels[lab.number] = PartLabel(lab.number, (lab.u, lab.v),
                                           _vec(lab.position) if lab.has_position else None, lab.area_px,
                                           _vec(lab.normal) if lab.has_normal else None,
                                           (_vec(lab.box_lo), _vec(lab.box_hi)) if lab.has_box else None)
            m = _decode_mask(lab.mask) if self.include_masks else None
            if m is not None:
                masks[lab.number] = m
        self.last_prompt = bytes(reply.prompt.data)
        return PartLabels(str(reply.extraction_id), labels, image=self.last_prompt or None, masks=masks or None,
                          image_size=(reply.prompt.width, reply.prompt.height))

    def _refine(self, frame_id: str, label: int, mode, cells: Sequence[int] = (),
                more: Sequence[int] = (), method: str = "") -> perception_pb2.RefineReply:
        method = (method or self.config.positional_method) if mode == perception_pb2.POSITIONAL else ""
        return self._req("refine", perception_pb2.RefineRequest(extraction_id=int(frame_id), label=label, mode=mode,
                                                                grid_labels=list(cells), method=method,
                                                                more_labels=list(more)),
                         perception_pb2.RefineReply)

    def geometric_grid(self, frame_id: str, label: int, more: Sequence[int] = ()) -> GridLabels:
        reply = self._refine(frame_id, label, perception_pb2.GEOMETRIC, more=more)
        cells = {g.number: (g.canvas_x, g.canvas_y) for g in reply.grid_labels}
        images = [self.last_prompt] if self.last_prompt else []
        return GridLabels(frame_id, label, cells, reply.extracted_grid_label or None, grid_affine(reply),
                          image=bytes(reply.grid_prompt.data) or None, images=images)

    def grid_point(self, frame_id: str, label: int, cells: Sequence[int], more: Sequence[int] = ()) -> np.ndarray | None:
        reply = self._refine(frame_id, label, perception_pb2.GEOMETRIC, cells, more=more)
        pts = [_vec(p.position) for p in reply.points]
        return np.mean(pts, axis=0) if pts else None

    def positional_point(self, frame_id: str, label: int, more: Sequence[int] = (),
                         method: str = "") -> np.ndarray | None:
        reply = self._refine(frame_id, label, perception_pb2.POSITIONAL, more=more, method=method)
        return _vec(reply.points[0].position) if reply.points else None

    def track(self, constraints: Sequence[GroundedConstraint]) -> None:
        req = perception_pb2.TrackRequest(task_id=self.task_id)
        for c in constraints:
            p = req.points.add(id=c.id, object=c.object, source_label=c.label, confidence=1.0,
                               kind=constraints_pb2.REGION if c.kind == "region" else constraints_pb2.PART,
                               camera=self.config.camera)
            p.position.x, p.position.y, p.position.z = (float(v) for v in c.position)
            # pixel 0, 0: perception places the point by projecting its position (they may come from
            # different extractions)
        self._req("track", req, perception_pb2.TrackReply)


class SimGroundTruth:
    """The oracle's ground truth from sim("ground_truth"): part masks from the
    segmentation image, region masks from the region boxes projected into the
    camera and intersected with the pixels of the region's part (the object's
    when the segmentation has no such part)."""

    def __init__(self, bus, config: ReasonerConfig) -> None:
        self.bus = bus
        self.config = config
        self._cache: tuple[float, sim_pb2.GroundTruth, np.ndarray] | None = None

    def _gt(self) -> tuple[sim_pb2.GroundTruth, np.ndarray]:
        now = time.monotonic()
        if self._cache is None or now - self._cache[0] > 0.5:
            gt = self.bus.request(keys.sim("ground_truth"),
                                  sim_pb2.GroundTruthRequest(camera=self.config.camera, segmentation=True),
                                  sim_pb2.GroundTruth, timeout_s=self.config.request_timeout_s)
            if gt.error:
                raise RuntimeError(f"simulator ground_truth: {gt.error}")
            img = gt.segmentation
            seg = np.frombuffer(img.data, dtype="<u4")
            seg = seg.reshape(img.height, img.step // 4)[:, :img.width] if img.step else seg.reshape(img.height, img.width)
            self._cache = (now, gt, seg)
        return self._cache[1], self._cache[2]

    @staticmethod
    def _match(name: str, candidates: Sequence[str]) -> str | None:
        """The simulator object for a reasoner name: the exact (canonical) name, else the
        candidate sharing the longest part of it (``pen_holder`` is the ``holder``, not the
        ``pen``; ``glass_rod`` the ``rod``)."""
        want = canonical(name)
        canon = {c: canonical(c) for c in candidates}
        for c, k in canon.items():
            if k == want:
                return c
        fuzzy = [(min(len(k), len(want)), c) for c, k in canon.items()
                 if k.startswith(want) or want.startswith(k) or want in k or k in want]
        return max(fuzzy)[1] if fuzzy else None

    def mask(self, frame_id: str, object: str, part: str = "", region: str = "") -> np.ndarray | None:
        gt, seg = self._gt()
        objs = {o.name: o for o in gt.scene.objects}
        alias = {"drawer": "cabinet", "flask": "erlenmeyer_flask"}
        name = self._match(object, list(objs)) or self._match(alias.get(object, object), list(objs))
        if name is None:
            return None
        ids_obj = [l.id for l in gt.scene.labels if l.object == name]
        obj_mask = np.isin(seg, ids_obj)
        if region:
            regs = {r.name: r for r in objs[name].regions}
            wanted = [f"{part}_{region}" if part else "", region, f"{object}_{region}", f"{name}_{region}"]
            hit = next((regs[w] for w in wanted if w in regs), None)
            if hit is None:
                ends = sorted((r for r in regs if r.endswith(f"_{region}")), key=len)
                hit = regs[ends[0]] if ends else None
            if hit is None:
                return None
            # the region's own part's pixels when the segmentation has them (the handle, not the body behind it)
            part_ids = [l.id for l in gt.scene.labels if l.object == name and hit.part and l.part == hit.part]
            base = np.isin(seg, part_ids) if part_ids else obj_mask
            if not base.any():
                base = obj_mask
            return self._project(gt, hit, seg.shape) & base
        if part:
            ids = [l.id for l in gt.scene.labels if l.object == name and canonical(l.part) == canonical(part)]
            if ids:
                return np.isin(seg, ids)
            regs = {r.name: r for r in objs[name].regions}
            hit = next((r for n, r in regs.items() if n.endswith(f"_{part}") or n == part), None)
            return None if hit is None else self._project(gt, hit, seg.shape) & obj_mask
        return obj_mask

    @staticmethod
    def _project(gt: sim_pb2.GroundTruth, region: sim_pb2.SimRegion, shape: tuple[int, int]) -> np.ndarray:
        import cv2

        k = gt.intrinsics
        cam = gt.camera_pose
        r_wc = quat_to_matrix([cam.orientation.w, cam.orientation.x, cam.orientation.y, cam.orientation.z])
        t_wc = _vec(cam.position)
        rq = region.pose.orientation
        r_reg = quat_to_matrix([rq.w, rq.x, rq.y, rq.z]) if (rq.w, rq.x, rq.y, rq.z) != (0, 0, 0, 0) else np.eye(3)
        c = _vec(region.pose.position)
        h = np.maximum(_vec(region.half_extents), 0.002)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        world = c + corners @ r_reg.T
        camera = (world - t_wc) @ r_wc
        camera = camera[camera[:, 2] > 1e-3]
        out = np.zeros(shape, np.uint8)
        if len(camera) >= 3:
            uv = np.stack([k.fx * camera[:, 0] / camera[:, 2] + k.cx, k.fy * camera[:, 1] / camera[:, 2] + k.cy], 1)
            hull = cv2.convexHull(np.round(uv).astype(np.int32))
            cv2.fillConvexPoly(out, hull, 1)
        return out.astype(bool)


def make_backends(config: ReasonerConfig, bus=None) -> tuple[MLLM, MLLM]:
    """(planning backend, vision backend) for the configuration."""
    def wrap(b: MLLM, ns: str) -> MLLM:
        if config.replay_dir:
            return ReplayBackend(config.replay_dir, None if config.replay_mode == "replay" else b,
                                 mode=config.replay_mode, namespace=ns)
        return b

    def openai() -> MLLM:
        return OpenAIBackend(OpenAIConfig(base_url=config.openai_base_url, model=config.openai_model,
                                          timeout_s=config.openai_timeout_s))

    live = not (config.replay_dir and config.replay_mode == "replay")
    template = TemplateBackend()
    planner = template if config.planner == "template" else wrap(openai() if live else template,
                                                                  f"openai:{config.openai_model}")
    if config.vision == "oracle":
        if bus is None:
            raise cfg.ConfigError("[reasoner] vision = 'oracle' needs the simulator's ground truth on the bus")
        vision: MLLM = OracleBackend(SimGroundTruth(bus, config), planner=planner)
    else:
        vision = wrap(openai() if live else template, f"openai:{config.openai_model}")
    return planner, vision


# ---------------------------------------------------------------------------
# The service
# ---------------------------------------------------------------------------
class ReasonerService(Service):
    name = "reasoner"
    Config = ReasonerConfig

    def start(self) -> None:
        c = self.config
        self.world = BusWorld(self.bus, c)
        self.controller = BusController(self.bus, c, self.world)
        self.perception = BusPerception(self.bus, c, include_masks=c.vision == "oracle")
        self.planner, self.vision = make_backends(c, self.bus)
        self.viz = ReasonerViz(viz.stream())
        self.world.on_tracked = self.viz.tracked
        self.status_pub = self.bus.publisher(keys.task_status(c.robot), tasks_pb2.TaskStatus)
        self.bus.queryable(keys.REASONER_TASK, tasks_pb2.TaskRequest, tasks_pb2.TaskStatus, self.on_task,
                           on_error=lambda text: self._refusal(tasks_pb2.TaskRequest(), "bad_request", text))
        self._lock = threading.RLock()
        self._program: TaskProgram | None = None
        self._thread: threading.Thread | None = None
        self._last = tasks_pb2.TaskStatus()
        self._seen: set[str] = set()          # watched services seen alive, and those alive now
        self._alive: set[str] = set()
        self._lost: dict[str, str] = {}       # task id -> the name of the service it lost
        self.refused = 0
        self.bus.watch(keys.HEALTH_ALL, self._on_liveliness)

    def stop(self) -> None:
        if self._program is not None:
            self._program.cancel()

    def counters(self) -> dict[str, float]:
        out = super().counters()
        out.update(self.world.clock_counters())
        out["tasks_lost_service"] = float(len(self._lost))
        out["requests_refused"] = float(self.refused)
        return out

    # -- peers ------------------------------------------------------------------------
    def _on_liveliness(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if name not in self.config.watch_services:
            return
        with self._lock:
            if alive:
                self._seen.add(name)
                self._alive.add(name)
                return
            if name not in self._alive:
                return
            self._alive.discard(name)
            self.log.warning("service %s is gone (its liveliness token disappeared)", name)
            program = self._program
            if program is None or self._thread is None or not self._thread.is_alive():
                return
            if program.task_id in self._lost or program.status.state in ("SUCCEEDED", "FAILED", "CANCELLED"):
                return
            self._lost[program.task_id] = name
            program.cancel()
            self._publish_lost(program)

    def _lost_status(self, program: TaskProgram) -> tasks_pb2.TaskStatus:
        name = self._lost[program.task_id]
        msg = status_to_proto(program.status, self.world.time())
        msg.state, msg.failure = tasks_pb2.FAILED, tasks_pb2.SERVICE_LOST
        msg.message = f"SERVICE_LOST: {name}"
        msg.episode = viz.EPISODES.current.episode
        return msg

    def _publish_lost(self, program: TaskProgram) -> None:
        msg = self._lost_status(program)
        self._last = msg
        self.status_pub.put(msg)
        self.viz.text(f"task {program.task_id} failed: {msg.message}", "ERROR", self.world.time())

    def _missing(self) -> list[str]:
        """Watched services seen before and not alive now."""
        return sorted(self._seen - self._alive)

    @staticmethod
    def _refusal(req: tasks_pb2.TaskRequest, kind: str, text: str, failure=tasks_pb2.OTHER) -> tasks_pb2.TaskStatus:
        msg = tasks_pb2.TaskStatus(task_id=req.task_id[:100], state=tasks_pb2.FAILED, failure=failure,
                                   message=error_text(kind, text))
        msg.header.wall_time_ns = time.time_ns()
        return msg

    def _publish(self, status: Status, success_check: bool = False) -> tasks_pb2.TaskStatus | None:
        with self._lock:
            if status.task_id in self._lost:
                return None                   # failed with SERVICE_LOST already
        msg = status_to_proto(status, self.world.time(), success_check)
        msg.episode = viz.EPISODES.current.episode
        self._last = msg
        self.status_pub.put(msg)
        return msg

    def on_task(self, req: tasks_pb2.TaskRequest) -> tasks_pb2.TaskStatus:
        """Start a task (answers at once), or cancel the running one (``options: cancel=true``:
        it never starts anything). Refusals are FAILED statuses whose message is
        ``"<kind>: <why>"`` (resem3d.replies): bad_request, busy, service_lost."""
        with self._lock:
            running = self._thread is not None and self._thread.is_alive() and self._program is not None
            current = self._program.task_id if self._program is not None else ""
            if "cancel" in req.options and req.options["cancel"] != "false":
                if req.options["cancel"] != "true":
                    self.refused += 1
                    return self._refusal(req, "bad_request", "cancel must be 'true' or 'false'")
                if running and current not in self._lost:
                    self._program.cancel()
                    return self._last
                idle = tasks_pb2.TaskStatus()
                idle.CopyFrom(self._last)
                idle.message = "nothing to cancel: no task is running"
                return idle
            if running and req.task_id and req.task_id == current:
                # the same request again (a retry after a lost reply): where that task is, not a new one
                if self._last.task_id == current:
                    return self._last
                return tasks_pb2.TaskStatus(task_id=current, instruction=self._program.status.instruction,
                                            state=tasks_pb2.PENDING)
            if running and current not in self._lost:
                self.refused += 1
                return self._refusal(req, "busy", f"busy with task {current!r}")
            try:
                opts = check_request(req, self.config.max_instruction_chars)
            except BadRequest as exc:
                self.refused += 1
                return self._refusal(req, "bad_request", str(exc))
            missing = self._missing()
            if missing:
                self.refused += 1
                return self._refusal(req, "service_lost", f"SERVICE_LOST: {', '.join(missing)}",
                                     tasks_pb2.SERVICE_LOST)
            # a reasoner just (re)started may not have the simulator's first joint state yet: wait a
            # moment for it rather than refuse (the program reads the tool's pose as it is built)
            if not self.world.wait_ready(min(3.0, self.config.request_timeout_s)):
                self.refused += 1
                return self._refusal(req, "failed", f"no JointState on {keys.joint_state(self.config.robot)} "
                                                       "yet: is the simulator running?")
            task_id = req.task_id or f"task-{int(time.time())}"
            pc = ProgramConfig(max_attempts_per_subtask=self.config.max_attempts_per_subtask,
                               max_regrounds=self.config.max_regrounds, control_period_s=self.config.control_period_s,
                               gripper_timeout_s=self.config.gripper_timeout_s, refine=opts["refine"],
                               closed_loop=opts["closed_loop"],
                               verify_home_timeout_s=self.config.verify_home_timeout_s)
            holder: dict[str, TaskProgram] = {}

            evaluating = bool(req.env and self.config.evaluate)

            def on_event(e: Event) -> None:
                if "p" not in holder or holder["p"].task_id in self._lost:
                    return                    # a lost task's final status has gone out
                st = holder["p"].status
                self.viz.status(holder["p"], self.world.time())
                if e.kind == "constraints":
                    self.viz.grounded(e.constraints, self.world.time())
                if evaluating and st.state in ("SUCCEEDED", "FAILED", "CANCELLED"):
                    # the final state goes out once, with the simulator's verdict (after settling)
                    msg = status_to_proto(st, self.world.time())
                    msg.state, msg.stage = tasks_pb2.RUNNING, "evaluation"
                    msg.episode = viz.EPISODES.current.episode
                    self._last = msg
                    self.status_pub.put(msg)
                    return
                self._publish(st)

            program = TaskProgram(TaskModules(self.planner), self.perception, self.controller, self.world,
                                  vision=self.vision, config=pc, on_event=on_event, task_id=task_id)
            holder["p"] = program
            self._program = program
            self._thread = threading.Thread(target=self._run, args=(program, req, task_id), daemon=True,
                                            name=f"task-{task_id}")
            self._thread.start()
            return tasks_pb2.TaskStatus(task_id=task_id, instruction=req.instruction, state=tasks_pb2.PENDING)

    def _after_reset(self, reset: sim_pb2.ResetReply) -> None:
        """The simulator restarted its clock: so do the world view, the perception client (frames
        from before the reset are refused) and the oracle's ground-truth cache."""
        start_ns = reset.start_wall_ns or reset.scene.header.wall_time_ns
        # the simulator's Episode message (with the run time offset) may come before or after this
        viz.EPISODES.update(viz.EpisodeInfo(int(reset.episode), int(start_ns),
                                            viz.EPISODES.current.run_time_offset, reset.scene.task),
                            replace=False)
        self.world.reset_clock(reset.scene.header.sim_time, start_ns, int(reset.episode))
        self.perception.not_before_ns = start_ns
        gt = getattr(self.vision, "gt", None)
        if isinstance(gt, SimGroundTruth):
            gt._cache = None
        self.viz.text(f"simulator reset: episode {reset.episode}, {reset.scene.task} seed {reset.scene.seed}",
                      "INFO", reset.scene.header.sim_time)

    def _run(self, program: TaskProgram, req: tasks_pb2.TaskRequest, task_id: str) -> None:
        instruction = req.instruction
        try:
            if req.env:
                opts = task_options(req.options)
                reset = self.bus.request(keys.sim("reset"), sim_pb2.ResetRequest(
                    task=req.env, seed=req.seed, setting=opts["setting"], object_scale=opts["object_scale"]),
                    sim_pb2.ResetReply, timeout_s=self.config.request_timeout_s * 3)
                if not reset.ok:
                    raise RuntimeError(f"simulator reset failed: {reset.error}")
                instruction = instruction or reset.scene.instruction
                self._after_reset(reset)
            if not self.world.wait_ready(self.config.request_timeout_s):
                raise RuntimeError(f"no JointState on {keys.joint_state(self.config.robot)}")
            self.perception.task_id = task_id
            self.world.follow_task(task_id)
            status = program.run(instruction)
            verdict = False
            if req.env and self.config.evaluate:
                end = self.world.time() + self.config.settle_s
                while self.world.time() < end and not program._cancel.is_set():
                    self.world.wait(0.1)
                ev = self.bus.request(keys.sim("evaluate"), sim_pb2.EvaluateRequest(), sim_pb2.EvaluateReply,
                                      timeout_s=self.config.request_timeout_s)
                verdict = bool(ev.ok and ev.success)
                details = ", ".join(f"{k}={v:g}" for k, v in sorted(ev.metrics.items()))
                verdict_text = (f"simulator: {'success' if verdict else 'failure'} ({details})" if ev.ok
                                else f"simulator evaluate failed: {ev.error}")
                status.message = f"{status.message}; {verdict_text}" if status.message else verdict_text
            self._publish(status, verdict)
            self.viz.status(program, self.world.time())
        except Exception as exc:  # report, never die silently
            self.log.exception("task %s failed", task_id)
            program.status.state, program.status.failure = "FAILED", "OTHER"
            program.status.message = f"{type(exc).__name__}: {exc}"
            program.status.instruction = instruction
            self._publish(program.status)
        finally:
            with self._lock:
                if task_id in self._lost:     # the final word, once more, for late listeners
                    self.status_pub.put(self._lost_status(program))
            try:
                self.perception.bus.request(keys.perception("track"), perception_pb2.TrackRequest(task_id=task_id,
                                            stop=True), perception_pb2.TrackReply, timeout_s=2.0)
            except Exception:
                pass
