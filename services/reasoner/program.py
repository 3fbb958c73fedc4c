"""The task program: plan, ground, then run the subtasks with backtracking.

Loop (resem3d.md "Task program", reference-facts 1.e):

    i = 0
    while i < n:
        if execute(subtask_i): i += 1
        else on a failed precondition: i = max(0, i - 1)

with what the reference lacks:

* a retry budget: at most `max_attempts_per_subtask` tries of one subtask and
  `max_total_attempts` (default 4 n) in all; exhaustion fails the task with
  cause RETRY_BUDGET and names the last failure's cause;
* self-correction: when a postcondition fails (a gripper command did not
  grasp), a subtask times out, errs, or the tracker reports one of its
  constraints LOST, every constraint of the objects involved (the lost ones',
  else the subtask's) is grounded again on a new frame (at most `max_regrounds` times per task); a motion subtask is
  then retried, a gripper subtask goes back one step (after a failed close the
  gripper is opened first, and the step back goes on over the moves just before it whose
  postconditions already hold: a re-approach, see `_back_from_failed_close`).

A subtask of action ``move`` runs the closed loop of `_Runner.motion`: every
`control_period_s` of simulated time, lost constraints (TRACKING), precondition
(false for `precondition_patience_s`: hold, open the gripper as the reference
does, FAIL; one bad tracker frame must not drop the object), postcondition
(true: hold, success), cost program -> `CostSpec` -> controller, timeout
(CONTROLLER). Gripper subtasks: precondition, command, then the postcondition
polled until the gripper timeout.

Carried points: when the gripper closes, the constraints of the object nearest
the tool are attached to it; while the gripper does not report an empty grasp
they are predicted by their rigid motion with the tool, and the tracker's
estimate is used only while it is within a gate of that prediction (near the
fingers it is often occluded or jumps); their loss does not trigger re-grounding.
When the tracker sees the grip point still where the fingers closed while the hand
has moved on, the object is not in the hand and is no longer carried
(`Primitives._left_behind`).

Ablations (benchmarks.md): ``refine=False`` grounds part-level points only
(CoPa-like); ``closed_loop=False`` freezes constraints at extraction, moves
carried points with the tool, never tracks and never grounds again (ReKep-like
without re-perception).

Verification: when every subtask has succeeded and the plan has a goal (the end state the
instruction asks for, from PostconditionsBuilding), the program moves the arm home (out of the
cameras' view; `verify_home_timeout_s`, unless an object is still in the hand), grounds the
constraints of the objects the task moved again on a fresh frame (those the gripper closed on,
those whose points the goal compares with their first grounding, and those whose tracked points
lie more than `verify_drift_m` from their last grounding; not the one still in the hand: its
carried points stand), and checks the goal on those fresh positions with the rest at
their last grounding. The rest are neither grounded again nor tracked: a support under the
placed object is partly hidden by it, which moves its part's centroid (a plate's by 4 cm, seed
100) and pulls the tracker's feature onto the object, while its last grounding saw it in full
view. A point the fresh view cannot ground keeps its last grounding (said in the message). When
the goal is not reached that way, the rest are grounded afresh too and the goal checked once more
(a second look, said in the message): the support or container may have moved unseen (a pen holder
pushed 17 cm with the pen standing in it, its tracker silent; tuning seed 102); a placed object
that is not on its support is not on it from a fresh view of the support either. Still false:
FAILED with cause END_STATE. Open loop
(`closed_loop=False`) grounds nothing again: the goal is checked on its frozen beliefs. The
simulator's own check stays separate and final; the program never reads it.

Progress goes to `on_event(Event)`; `status` is a snapshot in the shape of
`TaskStatus` (proto/tasks.proto), with the enum names as strings.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from resem3d.reasoner import sandbox
from resem3d.reasoner.costs import CostSpec
from resem3d.reasoner.grounding import Grounder, GroundingError
from resem3d.reasoner.interfaces import ControllerClient, GroundedConstraint, PerceptionClient, WorldView
from resem3d.reasoner.mllm.base import MLLM
from resem3d.reasoner.modules import (ModuleError, SubtaskPlan, TaskModules, TaskPlan, constraint_refs,
                                      first_grounding_refs)
from resem3d.reasoner.primitives import ConstraintStore, Primitives

log = logging.getLogger("resem3d.reasoner.program")

CAUSE_OF_OUTCOME = {"precondition": "PRECONDITION", "timeout": "CONTROLLER", "lost": "TRACKING",
                    "error": "OTHER", "postcondition": "OTHER", "cancelled": "OTHER"}


@dataclass(kw_only=True)
class ProgramConfig:
    max_attempts_per_subtask: int = 4
    max_total_attempts: int = 0          # 0: 4 x number of subtasks
    max_regrounds: int = 3
    grounding_attempts: int = 2
    control_period_s: float = 0.1
    wall_timeout_factor: float = 5.0     # a subtask also stops after factor x its timeout of wall time
    occlusion_radius_m: float = 0.06     # a point this close to the tool is hidden by the gripper, not lost:
                                         # its last position is used instead of re-grounding
    # m: a re-grounded point of an object the gripper never closed on, near the tool and this much
    # higher than its last grounding, is the tool seen on top of it, not the object: the last grounding
    # stands (the mortar's bowl re-grounded 7 cm up on the pestle grinding in it, seed 102). An object
    # on the table that really moved (a push) does not rise.
    reground_rise_m: float = 0.03
    # m: a carried point that the tracker sees within left_behind_m of where it was when the gripper
    # closed, while the hand has carried its prediction left_behind_moved_m away, was not picked up
    # (the fingers hold something else): it is no longer carried, and the 'held' checks fail
    left_behind_m: float = 0.02
    left_behind_moved_m: float = 0.06
    # a point hidden by the tool is taken at the per-axis median of its last this many distinct
    # observations (Primitives.get_constraint): one frame's depth noise put a beaker's rim 9 mm off
    hidden_median_n: int = 5
    hidden_jump_m: float = 0.03          # m: ... a view this far from that median starts it again (a push)
    # m: a view of a point of an object the gripper never closed on, this far above its first
    # grounding, is of something else (what is never grasped is pushed along the table, not lifted)
    unheld_rise_m: float = 0.03
    # m: once per grasp, a held object lifted this far above where the gripper closed is grounded
    # again and carried from there (0, the default: never); a fresh point farther than look_max_m
    # from its prediction is not taken (see `TaskProgram._look_at_the_lifted`). Off: on tuning seed
    # 100 (lockstep) the view of the held beaker moved its opening 9.7 cm, after which the 'held'
    # check failed and the beaker was let go, and the view of the held pestle's head lay 11 cm off
    look_lift_m: float = 0.0
    look_max_m: float = 0.1
    # m: the verification grounds again an object whose tracked point lies this far from its last
    # grounding (it was pushed); nearer, its last grounding stands (a plate's tracked feature slides
    # onto the mug placed on it by a few cm)
    verify_drift_m: float = 0.08
    open_on_precondition_failure: bool = True
    precondition_patience_s: float = 0.3  # a precondition fails once false this long (sim time): one bad
                                          # tracker frame must not drop the object
    gripper_timeout_s: float = 3.0
    refine: bool = True                  # False: the no-refine ablation (part-level points only, CoPa-like)
    closed_loop: bool = True             # False: the open-loop ablation (constraints frozen at extraction,
                                         # carried points moved with the tool, no tracking, no re-grounding)
    condition_max_steps: int = 200_000
    condition_timeout_s: float = 0.5
    verify_home_timeout_s: float = 10.0  # the verification moves the arm home first, out of the cameras'
                                         # view (0: it stays where the last subtask left it)

    def __post_init__(self) -> None:
        from resem3d.config import check

        check(self.max_attempts_per_subtask >= 1, "reasoner", "max_attempts_per_subtask",
              self.max_attempts_per_subtask, "an integer >= 1")
        check(self.max_total_attempts >= 0, "reasoner", "max_total_attempts", self.max_total_attempts,
              "an integer >= 0 (0: 4 per subtask)")
        check(self.max_regrounds >= 0, "reasoner", "max_regrounds", self.max_regrounds, "an integer >= 0")
        check(self.reground_rise_m > 0, "reasoner", "reground_rise_m", self.reground_rise_m, "metres > 0")
        check(self.verify_drift_m > 0, "reasoner", "verify_drift_m", self.verify_drift_m, "metres > 0")
        check(self.left_behind_m > 0, "reasoner", "left_behind_m", self.left_behind_m, "metres > 0")
        check(self.hidden_median_n >= 1, "reasoner", "hidden_median_n", self.hidden_median_n, "an integer >= 1")
        check(self.hidden_jump_m > 0, "reasoner", "hidden_jump_m", self.hidden_jump_m, "metres > 0")
        check(self.unheld_rise_m > 0, "reasoner", "unheld_rise_m", self.unheld_rise_m, "metres > 0")
        check(self.look_lift_m >= 0, "reasoner", "look_lift_m", self.look_lift_m, "metres >= 0 (0: never)")
        check(self.look_max_m > 0, "reasoner", "look_max_m", self.look_max_m, "metres > 0")
        check(self.left_behind_moved_m > self.left_behind_m, "reasoner", "left_behind_moved_m",
              self.left_behind_moved_m, "metres > left_behind_m")
        check(self.grounding_attempts >= 1, "reasoner", "grounding_attempts", self.grounding_attempts,
              "an integer >= 1")
        check(self.control_period_s > 0, "reasoner", "control_period_s", self.control_period_s, "seconds > 0")
        check(self.verify_home_timeout_s >= 0, "reasoner", "verify_home_timeout_s", self.verify_home_timeout_s,
              "seconds >= 0")


@dataclass
class Event:
    kind: str                     # task, stage, subtask, constraints, failure, note
    state: str = ""               # PENDING, RUNNING, SUCCEEDED, FAILED, CANCELLED
    stage: str = ""
    index: int = -1
    description: str = ""
    attempts: int = 0
    cause: str = ""               # a FailureCause name
    message: str = ""
    constraints: list[GroundedConstraint] = field(default_factory=list)


@dataclass
class SubtaskState:
    index: int
    description: str
    state: str = "PENDING"
    stage: str = ""
    attempts: int = 0
    failure: str = ""
    message: str = ""
    started_sim_time: float = 0.0
    ended_sim_time: float = 0.0


@dataclass
class Status:
    task_id: str
    instruction: str
    state: str = "PENDING"
    stage: str = ""
    subtasks: list[SubtaskState] = field(default_factory=list)
    failure: str = ""
    message: str = ""


@dataclass
class Outcome:
    ok: bool
    kind: str = "success"         # success, precondition, postcondition, timeout, lost, error, cancelled
    message: str = ""
    lost: list[str] = field(default_factory=list)


def _truthy(value: Any) -> bool:
    try:
        return bool(value)
    except ValueError:   # an array
        raise sandbox.SandboxRuntimeError(f"condition must be a truth value, got {type(value).__name__}",
                                          construct="ret_val")


class TaskProgram:
    def __init__(self, modules: TaskModules, perception: PerceptionClient, controller: ControllerClient,
                 world: WorldView, *, vision: MLLM | None = None, config: ProgramConfig | None = None,
                 on_event: Callable[[Event], None] | None = None, task_id: str = "task") -> None:
        self.modules = modules
        self.perception = perception
        self.controller = controller
        self.world = world
        self.config = config or ProgramConfig()
        self.grounder = Grounder(perception, vision or modules.backend)
        self.store = ConstraintStore()
        self.prims = Primitives(world, self.store, closed_loop=self.config.closed_loop,
                                occlusion_radius_m=self.config.occlusion_radius_m,
                                left_behind_m=self.config.left_behind_m,
                                left_behind_moved_m=self.config.left_behind_moved_m,
                                hidden_median_n=self.config.hidden_median_n,
                                hidden_jump_m=self.config.hidden_jump_m,
                                unheld_rise_m=self.config.unheld_rise_m)
        self.on_event = on_event or (lambda e: None)
        self.task_id = task_id
        self.plan: TaskPlan | None = None
        self.status = Status(task_id, "")
        self._cancel = threading.Event()
        self.regrounds = 0
        self._programs: list[dict[str, sandbox.Program]] = []
        self._goal: sandbox.Program | None = None

    # -- events ---------------------------------------------------------------
    def _emit(self, event: Event) -> None:
        try:
            self.on_event(event)
        except Exception:  # a broken listener must not stop the robot program
            log.exception("status callback failed")

    def _stage(self, stage: str) -> None:
        self.status.stage = stage
        self._emit(Event("stage", state=self.status.state, stage=stage))

    def _finish(self, state: str, cause: str = "", message: str = "") -> Status:
        self.status.state, self.status.failure, self.status.message = state, cause, message
        self._emit(Event("task", state=state, stage=self.status.stage, cause=cause, message=message))
        if cause:
            self._emit(Event("failure", state=state, stage=self.status.stage, cause=cause, message=message))
        return self.status

    def cancel(self) -> None:
        self._cancel.set()

    # -- the program ------------------------------------------------------------
    def run(self, instruction: str) -> Status:
        self.status = Status(self.task_id, instruction, state="RUNNING")
        self._emit(Event("task", state="RUNNING", message=instruction))
        self._stage("planning")
        try:
            plan = self.modules.plan(instruction)
            self._compile(plan)
        except (ModuleError, sandbox.SandboxError) as exc:
            return self._finish("FAILED", "OTHER", f"planning failed: {exc}")
        if not self.config.refine:
            for c in plan.constraints:
                c.mode = "none"
        self.plan = plan
        self.status.subtasks = [SubtaskState(s.index, s.description) for s in plan.subtasks]
        self._stage("grounding")
        error = self._ground([c.id for c in plan.constraints], self.config.grounding_attempts)
        if error is not None:
            return self._finish("FAILED", error.cause, f"grounding failed: {error}")
        self._stage("execution")
        return self._loop(plan)

    def _compile(self, plan: TaskPlan) -> None:
        cfg = self.config
        limits = dict(max_steps=cfg.condition_max_steps, timeout_s=cfg.condition_timeout_s)
        cond, cost, action = (self.prims.api("condition"), self.prims.api("cost"), self.prims.api("action"))
        self._programs = []
        for s in plan.subtasks:
            progs = {"pre": sandbox.Program(s.precondition, cond, **limits),
                     "post": sandbox.Program(s.postcondition, cond, **limits),
                     # actions block in trusted code: a small step budget, a wall limit of an hour
                     "exec": sandbox.Program(s.execution, action, max_steps=10_000, timeout_s=3600.0)}
            if s.action == "move":
                progs["cost"] = sandbox.Program(s.cost, cost, **limits)
            self._programs.append(progs)
        # the end-state check is compiled with the rest: a goal that does not compile fails the planning,
        # not the verification after the whole task has run
        self._goal = sandbox.Program(plan.goal, cond, **limits) if plan.goal else None

    def _ground(self, ids: list[str], attempts: int) -> GroundingError | None:
        assert self.plan is not None
        queries = [c for c in self.plan.constraints if c.id in ids]
        error: GroundingError | None = None
        for _ in range(attempts):
            try:
                grounded = self.grounder.ground(self.status.instruction, queries)
            except GroundingError as exc:
                error = exc
                self._emit(Event("failure", state="RUNNING", stage="grounding", cause=exc.cause, message=str(exc)))
                continue
            kept = [g.id for g in grounded if self._on_the_tool(g)]
            grounded = [g for g in grounded if g.id not in kept]
            for g in grounded:
                self.store.put(g)
                self.prims.forget(g.id)
            if kept:
                log.info("kept the last grounding of %s: the fresh one lies on the tool above it", kept)
                self._emit(Event("note", state="RUNNING", stage=self.status.stage,
                                 message=f"kept the last grounding of {', '.join(kept)}: the fresh view put "
                                         "it on the tool above it"))
            if self.config.closed_loop:
                self.perception.track(self.store.all())
            self._emit(Event("constraints", state="RUNNING", stage=self.status.stage, constraints=grounded,
                             message=f"grounded {', '.join(g.id for g in grounded)}"))
            return None
        return error

    def _drifted(self, cid: str) -> bool:
        """The tracker sees `cid` (tracked) more than `verify_drift_m` from its last grounding."""
        obs = self.world.constraint(cid)
        if obs is None or obs.state != "tracked":
            return False
        last = np.asarray(self.store.get(cid).position, dtype=float)
        return float(np.linalg.norm(np.asarray(obs.position, dtype=float) - last)) > self.config.verify_drift_m

    def _on_the_tool(self, g: GroundedConstraint) -> bool:
        """A re-grounding that saw the tool instead of the object (see `reground_rise_m`)."""
        if g.id not in self.store or g.object in self.prims.handled:
            return False
        old = np.asarray(self.store.get(g.id).position, dtype=float)
        new = np.asarray(g.position, dtype=float)
        return bool(new[2] - old[2] > self.config.reground_rise_m and self.prims.hidden_by_tool(new))

    def _look_at_the_lifted(self, sub: SubtaskState) -> None:
        """Once per grasp, when a move has lifted the held object `look_lift_m` above where the
        gripper closed: ground its points again and carry them from there.

        Its carried points are rigid offsets taken from the tracker just before the fingers
        closed, when the hand hid the part and had often nudged the object: in the task suite
        (seeds 0-9, both settings, 035b49b) the carried opening of a beaker held to the end lay
        more than 2 cm from the true one in 12 of 17 pours (median 4.2 cm), and the lip was led
        over the flask in belief only. Lifted, the object stands clear of its support and of the
        clutter. Only the refined points are carried from the new view (an opening's centre, a
        tool's end: features of the object's shape); a part's point is the centroid of what the
        view shows of it, which the hand now covers in part. A fresh point farther than
        `look_max_m` from its prediction is taken for a view the hand spoiled, and the prediction
        stands."""
        p = self.prims
        if (not self.config.closed_loop or self.config.look_lift_m <= 0 or p.looked or not p.attached
                or not self.world.grasped()):
            return
        if self.world.ee_pose().position[2] - p.grasp_ee_pos()[2] < self.config.look_lift_m:
            return
        p.looked = True
        assert self.plan is not None
        held = {c.object for c in self.plan.constraints if c.id in p.attached}
        queries = [c for c in self.plan.constraints if c.object in held]
        self.controller.hold()
        try:
            grounded = self.grounder.ground(self.status.instruction, queries)
        except GroundingError as exc:
            note = f"could not look again at the lifted {', '.join(sorted(held))}: {exc}"
            sub.message = f"{sub.message}; {note}" if sub.message else note
            self._emit(Event("note", state="RUNNING", stage=self.status.stage, message=note))
            return
        moved, seen = [], {}
        for g in grounded:
            if g.id not in p.attached or g.kind != "region":
                continue
            shift = float(np.linalg.norm(np.asarray(g.position, dtype=float) - p.get_constraint(g.id)))
            if shift > self.config.look_max_m:
                moved.append(f"{g.id} kept (the view put it {100 * shift:.0f} cm off)")
                continue
            p.reattach(g.id, g.position)
            seen[g.id] = g
            moved.append(f"{g.id} by {100 * shift:.1f} cm")
        # the store keeps the groundings at rest (the templates read an object's height above its
        # support from them); the tracker starts again on what this view saw
        self.perception.track([seen.get(c.id, c) for c in self.store.all()])
        note = f"looked again at the lifted {', '.join(sorted(held))}: {'; '.join(moved) or 'no refined point'}"
        sub.message = f"{sub.message}; {note}" if sub.message else note      # said in the task status
        self._emit(Event("note", state="RUNNING", stage=self.status.stage, message=note))

    def _loop(self, plan: TaskPlan) -> Status:
        cfg = self.config
        n = len(plan.subtasks)
        budget_total = cfg.max_total_attempts or 4 * n
        total = 0
        i = 0
        last: tuple[int, Outcome] | None = None
        while i < n:
            if self._cancel.is_set():
                self.controller.hold()
                return self._finish("CANCELLED", "", "cancelled")
            sub = self.status.subtasks[i]
            if sub.attempts >= cfg.max_attempts_per_subtask or total >= budget_total:
                which = (f"subtask {i} ({sub.description!r}) was tried {sub.attempts} times"
                         if sub.attempts >= cfg.max_attempts_per_subtask else f"{total} subtask attempts in all")
                lc = f"; last failure: subtask {last[0]}: {CAUSE_OF_OUTCOME[last[1].kind]}: {last[1].message}" if last else ""
                self.controller.hold()
                return self._finish("FAILED", "RETRY_BUDGET", f"retry budget exhausted: {which}{lc}")
            sub.attempts += 1
            total += 1
            sub.state, sub.stage, sub.failure, sub.message = "RUNNING", "execution", "", ""
            sub.started_sim_time = self.world.time()
            self._emit(Event("subtask", state="RUNNING", stage="execution", index=i, description=sub.description,
                             attempts=sub.attempts))
            outcome = self._execute(plan.subtasks[i])
            sub.ended_sim_time = self.world.time()
            if outcome.ok:
                sub.state, sub.message = "SUCCEEDED", outcome.message
                self._emit(Event("subtask", state="SUCCEEDED", stage="execution", index=i,
                                 description=sub.description, attempts=sub.attempts))
                if plan.subtasks[i].action == "move":
                    self._look_at_the_lifted(sub)
                i += 1
                continue
            if outcome.kind == "cancelled":
                continue
            cause = CAUSE_OF_OUTCOME[outcome.kind]
            sub.state, sub.failure, sub.message = "FAILED", cause, outcome.message
            last = (i, outcome)
            self._emit(Event("subtask", state="FAILED", stage="execution", index=i, description=sub.description,
                             attempts=sub.attempts, cause=cause, message=outcome.message))
            step = plan.subtasks[i]
            if outcome.kind == "precondition":
                i = max(0, i - 1)
                continue
            self._self_correct(step, outcome)
            if step.action != "move":
                if step.action == "close_gripper":
                    self.gripper("open")
                    i = self._back_from_failed_close(plan, i)
                else:
                    i = max(0, i - 1)
        self.controller.hold()
        return self._verify(plan)

    def _back_from_failed_close(self, plan: TaskPlan, i: int) -> int:
        """Where a failed close resumes: one step back, and further back over the moves just before
        it whose postconditions already hold (checked now, as at a subtask's start), to the first of
        them that would move the arm. Going back only to a descent that is already done closes
        again on the very spot that failed: on demo seed 0 a close 8 mm over the mug's handle was
        retried there until the budget ran out. From the approach pose the descent starts afresh
        and the arm is out of the view for the tracker."""
        j = max(0, i - 1)
        while j > 0 and plan.subtasks[j].action == "move" and plan.subtasks[j - 1].action == "move" \
                and self._postcondition_holds(plan.subtasks[j]):
            j -= 1
        if j < i - 1:
            self._emit(Event("note", state="RUNNING", stage=self.status.stage, index=j,
                             message=f"the close failed where subtask {i - 1} is done: re-approaching from "
                                     f"subtask {j}"))
        return j

    def _postcondition_holds(self, step: SubtaskPlan) -> bool:
        self.prims.begin_subtask()
        self.prims.observe()
        try:
            return _truthy(self._programs[step.index]["post"].run().value)
        except sandbox.SandboxError:
            return False

    def _verify(self, plan: TaskPlan) -> Status:
        """Check the plan's goal on a fresh grounding (see the module's docstring)."""
        if not plan.goal:
            return self._finish("SUCCEEDED", "", "every subtask succeeded (no end state to check from a view)")
        self._stage("verification")
        note = ""
        fresh: list[str] = []
        if self.config.closed_loop:
            held = ({c.object for c in plan.constraints if c.id in self.prims.attached}
                    if self.world.grasped() else set())
            # what the task moved: the objects the gripper closed on, and those whose points the goal
            # compares with their first grounding (a pressed lever, a pulled drawer)
            compared = {c.object for c in plan.constraints if c.id in first_grounding_refs(plan.goal)}
            # and those the tracker saw move away from their last grounding (a pen holder that the
            # pen pushed 17 cm across the table, seed 102, was judged where it had stood)
            drifted = {c.object for c in plan.constraints if self._drifted(c.id)}
            moved = (self.prims.handled | compared | drifted) - held
            fresh = [c.id for c in plan.constraints if c.object in moved]
            if fresh and not held and self.config.verify_home_timeout_s > 0:
                # out of the view first: a hand just above the placed object hides it and its depth
                # lifts the part's points onto the gripper (a flask's body 4 cm high, seed 101)
                if not self.controller.home(self.config.verify_home_timeout_s):
                    note = "; home not reached before the fresh view"
            error = self._ground(fresh, self.config.grounding_attempts) if fresh else None
            if error is not None:
                fresh, note = [], note + f"; the fresh view could not ground the objects ({error}): checked on their last grounding"
        # the rest at their last grounding, not tracked: the placed object covers its support's point,
        # and the tracker's feature there moves onto the object (the stirrer's, demo seed 0)
        self.prims.grounded_view = ({c.id for c in plan.constraints if c.id not in self.prims.attached}
                                    if self.config.closed_loop else set())
        try:
            if self._goal is None:          # a plan that did not pass _compile (a test's)
                self._goal = sandbox.Program(plan.goal, self.prims.api("condition"),
                                             max_steps=self.config.condition_max_steps,
                                             timeout_s=self.config.condition_timeout_s)
            ok = _truthy(self._goal.run().value)
            rest = [c.id for c in plan.constraints if c.id not in fresh and c.id not in self.prims.attached]
            if not ok and fresh and rest:
                # a second look before failing: the target may have moved unseen (a pen holder that the
                # pen pushed 17 cm with the pen standing in it, tuning seed 102, the tracker silent)
                if self._ground(rest, self.config.grounding_attempts) is None:
                    ok = _truthy(self._goal.run().value)
                    note += f"; checked again with {', '.join(rest)} seen afresh"
        except sandbox.SandboxError as exc:
            return self._finish("FAILED", "OTHER", f"verification: the end-state check failed to run: {exc}")
        finally:
            self.prims.grounded_view = set()
        seen = ("from a fresh view" if fresh else "on the last groundings") if self.config.closed_loop else \
            "on the open loop's beliefs"
        if ok:
            return self._finish("SUCCEEDED", "", f"verified {seen}: the end state is reached{note}")
        return self._finish("FAILED", "END_STATE", f"verification {seen}: every subtask succeeded but the end "
                                                   f"state the instruction asks for is not reached{note}")

    def _self_correct(self, step: SubtaskPlan, outcome: Outcome) -> None:
        ids = outcome.lost or step.constraints
        if not ids or self.regrounds >= self.config.max_regrounds or not self.config.closed_loop:
            return
        # an object that moved moved all its points: ground every constraint of the objects involved,
        # except the one in the hand (its carried points are better than a view the gripper hides)
        assert self.plan is not None
        objects = {c.object for c in self.plan.constraints if c.id in ids}
        if self.world.grasped():
            held = {c.object for c in self.plan.constraints if c.id in self.prims.attached}
            objects -= held
        ids = [c.id for c in self.plan.constraints if c.object in objects]
        if not ids:
            return
        self.regrounds += 1
        sub = self.status.subtasks[step.index]
        sub.stage = "regrounding"
        self._stage("regrounding")
        self.controller.hold()
        error = self._ground(list(ids), 1)
        if error is not None:
            sub.message += f"; re-grounding failed: {error}"
        self._stage("execution")

    def gripper(self, action: str) -> bool:
        if action == "close":
            self.prims.before_close()
        ok = self.controller.gripper(action, self.config.gripper_timeout_s)  # type: ignore[arg-type]
        if action == "close":
            self.prims.note_gripper_closed()
        else:
            self.prims.note_gripper_opened()
        return ok

    # -- one subtask ------------------------------------------------------------------
    def _execute(self, step: SubtaskPlan) -> Outcome:
        progs = self._programs[step.index]
        self.prims.begin_subtask()
        result: dict[str, Outcome] = {}
        runner = _Runner(self, step, progs, result)
        self.prims.actions = {"execute_motion": runner.motion, "open_gripper": lambda: runner.gripper("open"),
                              "close_gripper": lambda: runner.gripper("close"), "go_home": runner.home}
        try:
            progs["exec"].run()
        except sandbox.SandboxError as exc:
            if "outcome" not in result:
                return Outcome(False, "error", f"execution code: {exc}")
        finally:
            self.prims.actions = {}
        return result.get("outcome") or Outcome(False, "error", "the execution code ran no action")


class _Runner:
    """The actions bound to one subtask's programs."""

    def __init__(self, program: TaskProgram, step: SubtaskPlan, progs: dict[str, sandbox.Program],
                 result: dict[str, Outcome]) -> None:
        self.p = program
        self.step = step
        self.progs = progs
        self.result = result
        # the constraints whose loss stops the subtask: those its conditions read (a point only the
        # cost reads, e.g. the one that sets the finger direction, keeps its last position)
        self.hard = [c for c in step.constraints
                     if c in constraint_refs(step.precondition) or c in constraint_refs(step.postcondition)]

    def _done(self, outcome: Outcome) -> bool:
        self.result["outcome"] = outcome
        return outcome.ok

    def _cond(self, name: str) -> bool:
        return _truthy(self.progs[name].run().value)

    def _lost(self) -> bool:
        """The tracker lost a constraint this subtask depends on (checked before the precondition,
        which would otherwise fail on it and backtrack instead of re-grounding)."""
        world = self.p.world
        if not self.p.config.closed_loop:
            return False
        lost = [c for c in self.hard if (o := world.constraint(c)) is not None and o.state == "lost"
                and c not in self.p.prims.attached and not self.p.prims.hidden_by_tool(o.position)]
        if not lost:
            return False
        self.p.controller.hold()
        self._done(Outcome(False, "lost", f"tracker lost {', '.join(lost)}", lost=lost))
        return True

    def _precondition_failed(self) -> bool:
        p = self.p
        p.controller.hold()
        if p.config.open_on_precondition_failure and p.world.gripper_closed():
            p.gripper("open")
        why = "".join(f"; {n}" for n in p.prims.left_behind)
        p.prims.left_behind.clear()
        return self._done(Outcome(False, "precondition", f"precondition is false{why}"))

    def _exemption(self) -> tuple[list[np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
        """(points, boxes) of the objects this subtask names (the object it grasps or pushes, the one it
        puts something on or in), which the controller leaves out of its scene field, since the motion
        is meant to touch them: for each of their constraint points, the box of its labels at its
        grounding (perception's box of the mask's 3-D points), moved by as much as the point has moved
        since (a carried object's box goes with it; its turning is not followed, which the box's pad
        covers for small turns), or, without a box, its current position (the controller leaves out a
        ball around it). A point not known yet is left out.

        One box per object: the box around its parts' boxes. A part's box holds only what its own mask
        saw, and what lies between an object's parts is the object too: the toaster's lever box (1 cm
        tall) and its body's (the side the camera sees, 15 cm behind the lever) left the face under the
        lever in the field, and the hand stalled 8 cm above the press on seed 100 with the term on."""
        p = self.p
        objects = {c.object for c in p.plan.constraints if c.id in self.step.constraints}
        points, per_object = [], {}
        for c in p.plan.constraints:
            if c.object not in objects:
                continue
            try:
                now = np.asarray(p.prims.get_constraint(c.id), dtype=float)
                grounded = p.store.get(c.id)
            except Exception:           # not grounded (yet): nothing to leave out there
                continue
            if grounded.box is None:
                points.append(now)
                continue
            shift = now - np.asarray(grounded.position, dtype=float)
            lo, hi = grounded.box[0] + shift, grounded.box[1] + shift
            if c.object in per_object:
                olo, ohi = per_object[c.object]
                lo, hi = np.minimum(lo, olo), np.maximum(hi, ohi)
            per_object[c.object] = (lo, hi)
        return points, list(per_object.values())

    def motion(self) -> bool:
        p, cfg, step = self.p, self.p.config, self.step
        if "outcome" in self.result:
            raise RuntimeError("one action per subtask")
        world = p.world
        start, wall_start = world.time(), time.monotonic()
        false_since: float | None = None
        last_target: np.ndarray | None = None
        moved_at = start
        try:
            while True:
                if p._cancel.is_set():
                    p.controller.hold()
                    return self._done(Outcome(False, "cancelled", "cancelled"))
                p.prims.observe()
                if self._lost():
                    return False
                if not self._cond("pre"):
                    now = world.time()
                    false_since = now if false_since is None else false_since
                    if now - false_since >= cfg.precondition_patience_s:
                        return self._precondition_failed()
                    p.controller.hold()
                    world.wait(cfg.control_period_s)
                    continue
                false_since = None
                if self._cond("post"):
                    p.controller.hold()
                    return self._done(Outcome(True, "success", f"done in {world.time() - start:.2f} s"))
                spec = self.progs["cost"].run().value
                if not isinstance(spec, CostSpec) or not spec.terms:
                    return self._done(Outcome(False, "error", f"cost program returned {type(spec).__name__}, "
                                                              "not a cost (reach_cost, ...)"))
                points, boxes = self._exemption()
                p.controller.track(spec, exempt=points, boxes=boxes)
                target = spec.goal_signature()
                now = world.time()
                if target.size and (last_target is None or last_target.shape != target.shape
                                    or np.linalg.norm(target - last_target) > 0.002):
                    moved_at = now          # a moving or turning goal (a circle, a pour) is not a stall
                    last_target = target
                stalled = getattr(p.controller, "stalled", None)
                if callable(stalled) and now - moved_at > 2.0 and stalled():
                    p.controller.hold()
                    return self._done(Outcome(False, "timeout", "the controller reports no progress towards "
                                                                "the goal"))
                if (world.time() - start > step.timeout_s
                        or time.monotonic() - wall_start > cfg.wall_timeout_factor * step.timeout_s):
                    p.controller.hold()
                    return self._done(Outcome(False, "timeout", f"postcondition not reached in {step.timeout_s:g} s"))
                world.wait(cfg.control_period_s)
        except sandbox.SandboxError as exc:
            p.controller.hold()
            return self._done(Outcome(False, "error", str(exc)))

    def gripper(self, action: str) -> bool:
        p, cfg, step = self.p, self.p.config, self.step
        if "outcome" in self.result:
            raise RuntimeError("one action per subtask")
        try:
            if self._lost():
                return False
            if not self._cond("pre"):
                return self._precondition_failed()
            ok = p.gripper(action)
            deadline = p.world.time() + min(step.timeout_s, cfg.gripper_timeout_s)
            while True:
                if self._cond("post"):
                    return self._done(Outcome(True, "success", f"gripper {action}"))
                if p.world.time() >= deadline:
                    why = "" if ok else " (the gripper did not finish)"
                    return self._done(Outcome(False, "postcondition", f"after {action} the postcondition is false{why}"))
                p.world.wait(cfg.control_period_s)
        except sandbox.SandboxError as exc:
            return self._done(Outcome(False, "error", str(exc)))

    def home(self) -> bool:
        p = self.p
        ok = p.controller.home(self.step.timeout_s)
        return self._done(Outcome(ok, "success" if ok else "timeout", "home" if ok else "home not reached"))
