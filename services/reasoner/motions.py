"""Motion helpers of the template planner: the plan's pieces (`ConstraintSpec`, `SubtaskSpec`,
`TaskTemplate`) and `Builder`, whose motion templates the intent templates
(`resem3d.reasoner.templates`) put together: approach (top-down), descend, close, lift, turn a
tool's end down, carry a point above a target, lower, release, retreat, circle (stir, grind).

Programs use only the primitive API and pass the sandbox; every number comes from the
`TemplateParams` the builder is given.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.vocabulary import OBJECTS, PartRef, constraint_id

if TYPE_CHECKING:
    from resem3d.reasoner.templates.params import TemplateParams

Action = Literal["move", "open_gripper", "close_gripper", "home"]


@dataclass
class ConstraintSpec:
    id: str
    object: str
    part: str
    region: str
    mode: str
    description: str
    subtasks: list[int] = field(default_factory=list)


@dataclass
class SubtaskSpec:
    description: str
    action: Action
    precondition: str
    postcondition: str
    cost: str = ""
    execution: str = ""
    timeout_s: float = 20.0
    constraints: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.execution:
            self.execution = {"move": "ret_val = execute_motion()", "open_gripper": "ret_val = open_gripper()",
                              "close_gripper": "ret_val = close_gripper()", "home": "ret_val = go_home()"}[self.action]


@dataclass
class TaskTemplate:
    instruction: str
    intent: Intent
    constraints: list[ConstraintSpec]
    subtasks: list[SubtaskSpec]
    goal: str = ""            # the end state, checked on a fresh grounding after the last subtask

    def to_dict(self) -> dict[str, Any]:
        return {"instruction": self.instruction, "intent": self.intent.kind,
                "constraints": [asdict(c) for c in self.constraints],
                "subtasks": [asdict(s) for s in self.subtasks], "goal": self.goal}


def _v(x: float) -> str:
    return repr(round(float(x), 5))


DOWN = "[0.0, 0.0, -1.0]"


class Builder:
    """Collects a plan's constraints and subtasks; its methods are the motion templates."""

    def __init__(self, p: TemplateParams) -> None:
        self.p = p
        self.goal = ""
        self.subtasks: list[SubtaskSpec] = []
        self.constraints: dict[str, ConstraintSpec] = {}
        self.below: dict[str, float] = {}    # grip constraint -> how far under it the tool holds it

    def ref(self, obj: str, ref: PartRef) -> str:
        cid = constraint_id(obj, ref)
        if cid not in self.constraints:
            self.constraints[cid] = ConstraintSpec(cid, obj, ref.part, ref.region, ref.mode, ref.describe(obj))
        return cid

    def along_of(self, obj: str, ref: PartRef) -> str | None:
        """A second point of the object that fixes the finger direction of a top grasp."""
        oinfo = OBJECTS[obj]
        if ref != PartRef():
            return self.ref(obj, PartRef())
        return self.ref(obj, oinfo.tool_end) if oinfo.tool_end else None

    def stall_code(self) -> str:
        """Code setting `stalled`: the arm has been still for a while (pressed against something)."""
        p = self.p
        return (f"stalled = elapsed() > {_v(p.stall_after_s)} and holds_for('stall', ee_speed() < "
                f"{_v(p.stall_speed_m_s)}) > {_v(p.stall_hold_s)}\n")

    def add(self, s: SubtaskSpec) -> None:
        for cid in s.constraints:
            self.constraints[cid].subtasks.append(len(self.subtasks))
        self.subtasks.append(s)

    # orientation pieces ---------------------------------------------------------
    def _orient(self, cid: str, along: str | None = None,
                across: str | None = None) -> tuple[str, str, str, str]:
        """(setup code, cost term, extra cost lines, check) for a grasp from above: tool z down;
        with `along` (a second point of the object: the mug's body for its handle, a tool's end
        for its body) the fingers close across the horizontal line through the two points (tool y
        perpendicular to it), as for a handle or a lying pen; `across` instead gives that line as
        code setting `a` (a drawer's front normal)."""
        p = self.p
        if along is None and across is None:
            return ("", f"{_v(p.axis_w)} * axis_cost('z', {DOWN})", "",
                    f"compute_vector_diff(get_ee_axis('z'), {DOWN}, {_v(p.axis_tol_deg)})")
        # `across`: code setting `a`, the horizontal line to close the fingers across
        setup = across if across is not None else (f"a = get_constraint('{cid}') - get_constraint('{along}')\n"
                                                   "a = np.array([a[0], a[1], 0.0])\n")
        extra = f"if np.linalg.norm(a) > {_v(p.finger_line_min_m)}:\n    ret_val = ret_val + {_v(p.axis_w)} * axis_cost('y', a, 90)\n"
        check = (f"compute_vector_diff(get_ee_axis('z'), {DOWN}, {_v(p.axis_tol_deg)}) and "
                 f"(np.linalg.norm(a) <= {_v(p.finger_line_min_m)} or compute_vector_diff(get_ee_axis('y'), a, {_v(1.5 * p.axis_tol_deg)}, 90))")
        return (setup, f"{_v(p.axis_w)} * axis_cost('z', {DOWN})", extra, check)

    # motion templates -----------------------------------------------------------
    def open_gripper(self, why: str = "") -> None:
        self.add(SubtaskSpec(f"open the gripper{why}", "open_gripper", "ret_val = True",
                             "ret_val = not is_gripper_closed()", timeout_s=self.p.gripper_timeout_s))

    def close_gripper_empty(self) -> None:
        self.add(SubtaskSpec("close the gripper", "close_gripper", "ret_val = True",
                             "ret_val = is_gripper_closed()", timeout_s=self.p.gripper_timeout_s))

    def _grasp_point(self, cid: str, below: float = 0.0, handle: bool = False) -> str:
        """Code that sets `g`, where the tool centre goes to grasp `cid` from above.

        `below` > 0: that far under the point. Otherwise a low part (within `low_part_m` of the
        table: a tool lying on it) is grasped at the middle of its height, no lower than
        `min_grasp_height_m` over the table: the grounded point is on the part's top surface, and
        fingers closing on a lying cylinder's upper half squeeze it out (measured: the pestle
        slipped out on every lift). Higher parts are grasped at the point, and a `handle`
        `handle_grasp_m` under it: the point is on the bar's top, and the Panda's fingertips reach
        only 9 mm below the tool centre, so a tool centre on the mug handle's top (a 10 mm bar) held
        it by 3-6 mm of pad, and one that stopped 8 mm high (inside the descent's tolerance) closed
        over it, and so did the retry from the same spot (demo seed 0)."""
        p = self.p
        code = f"g = get_constraint('{cid}')\n"
        if below:
            return code + f"g = g - np.array([0.0, 0.0, {_v(below)}])\n"
        code += (f"h = g[2] - table_height()\n"
                 f"if h < {_v(p.low_part_m)}:\n"
                 f"    g = g - np.array([0.0, 0.0, max(0.0, min(0.5 * h, h - {_v(p.min_grasp_height_m)}))])\n")
        if handle:
            code += f"else:\n    g = g - np.array([0.0, 0.0, {_v(p.handle_grasp_m)}])\n"
        return code

    def pick(self, obj: str, grasp: PartRef, lift: float | None = None, along: str | None = None,
             across: str | None = None, also: tuple[str, ...] = (), below: float = 0.0) -> str:
        """Open, approach, descend, close, lift, from above; `along`/`across` fix the finger
        direction (see _orient); `also`: further constraints the approach reads; `below`: grasp that far
        under the point (a container held from above around its rim)."""
        p = self.p
        cid = self.ref(obj, grasp)
        desc = grasp.describe(obj)
        setup, orient_cost, extra, orient_ok = self._orient(cid, along, across)
        extra_ids = ([along] if along else []) + list(also)
        gp = self._grasp_point(cid, below, handle="handle" in (grasp.part, grasp.region))
        if below:
            self.below[cid] = below
        # the descent comes straight down: the goal is a point a little below the tool on the vertical
        # line through the grasp point (aimed at the point itself, the sampled path bent 2 cm sideways
        # at a beaker's rim and a finger tipped it, measured)
        step = _v(p.descent_step_m)
        if below:
            # fingers that straddle the object come down only as they centre over it: with the goal
            # 3 cm under the tool the error is mostly vertical and the arm kept its hover's lateral
            # 0.8-1.4 cm all the way down; a finger landed on a beaker's rim and pushed it 5 cm
            # (pour, tuning seed 100)
            step = (f"{step} * max(0.0, 1.0 - horizontal_distance(get_ee_pos(), g) / "
                    f"{_v(p.straddle_centre_m)})")
        carrot = f"g = np.array([g[0], g[1], max(g[2], get_ee_pos()[2] - {step})])\n"
        off = f"np.array([0.0, 0.0, {_v(p.approach_m)}])"
        self.open_gripper()
        self.add(SubtaskSpec(
            f"move the gripper to the approach pose of {desc}", "move",
            f"ret_val = constraint_tracked('{cid}')",
            f"{setup}{gp}target = g + {off}\n"
            f"ret_val = compute_pos_diff(get_ee_pos(), target, {_v(1.5 * p.pos_tol_m)}) and {orient_ok}",
            cost=f"{setup}{gp}target = g + {off}\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(target) + {orient_cost}\n{extra}",
            timeout_s=p.move_timeout_s, constraints=[cid] + extra_ids))
        self.add(SubtaskSpec(
            f"move the gripper to {desc}", "move",
            f"ret_val = constraint_tracked('{cid}') and not is_gripper_closed()",
            f"{gp}d_grasp = np.linalg.norm(get_ee_pos() - g)\n"
            f"{self.stall_code()}"
            f"ret_val = d_grasp < {_v(0.8 * p.pos_tol_m)} or (stalled and d_grasp < {_v(0.9 * p.grasp_tol_m)})",
            cost=f"{setup}{gp}{carrot}ret_val = {_v(p.reach_w)} * reach_cost(g) + {orient_cost}\n{extra}",
            timeout_s=p.move_timeout_s, constraints=[cid] + extra_ids))
        self.add(SubtaskSpec(
            f"close the gripper to grasp {desc}", "close_gripper",
            f"{gp}ret_val = compute_pos_diff(get_ee_pos(), g, {_v(p.grasp_tol_m)})",
            f"{gp}ret_val = is_object_grasped(g, {_v(1.5 * p.grasp_tol_m)})",
            timeout_s=p.gripper_timeout_s, constraints=[cid]))
        up = p.lift_m if lift is None else lift
        self.add(SubtaskSpec(
            f"lift the {obj.replace('_', ' ')}", "move",
            f"ret_val = {self._held(cid)}",
            f"target = start_ee_pos() + np.array([0.0, 0.0, {_v(up)}])\n"
            f"ret_val = compute_pos_diff(get_ee_pos(), target, {_v(2 * p.pos_tol_m)})",
            cost=f"target = start_ee_pos() + np.array([0.0, 0.0, {_v(up)}])\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(target) + {_v(p.quat_w)} * orientation_cost(start_ee_quat())",
            timeout_s=p.move_timeout_s, constraints=[cid]))
        return cid

    def _held(self, grip: str) -> str:
        # the grip point may be held some way off the tool (a rim grasped under it)
        return f"is_object_grasped(get_constraint('{grip}'), {_v(2.5 * self.p.grasp_tol_m + self.below.get(grip, 0.0))})"

    def point_down(self, obj: str, grip: str, end: str) -> None:
        """Turn a held tool's `end` down, after turning it (about the vertical, in place) to point
        out from the robot's base.

        Why the first turn: with the end towards the base, bringing it down pitches the hand
        forward, and the Panda's wrist (joint 6) reached its upper limit with the end 45 deg
        from down (grind, tuning seed 102: joint 6 at 3.72 of 3.75 rad; the controller reported
        no progress four times). In the stir and grind records (seeds 0-9 and 100-105, commits
        035b49b and c927635), 9 of the 10 turns with the end out from the base succeeded at the
        first try (the tenth was undone by a failed re-grasp); of the 12 with it towards the base
        (within 60 deg), 9 needed 2-4 tries or failed. Turned out, the hand pitches back, where
        the wrist has room. The first turn's postcondition holds at once when the end is already
        within `end_away_deg` of out, or already within 30 deg of down. Measured in lockstep on
        tuning seeds (grind and stir 100-103, pen, tube and dropper 100-101; 14 episodes a side):
        turns down that failed, 0 against 4 before; successes 3 against 1."""
        p = self.p
        name = obj.replace('_', ' ')
        step = p.end_turn_step_deg
        out = ("out = get_ee_pos() - robot_base()\nout = np.array([out[0], out[1], 0.0])\n"
               "out = out / max(np.linalg.norm(out), 1e-9)\n")
        self.add(SubtaskSpec(
            f"turn the {name} so that its end points away from the robot", "move",
            f"ret_val = {self._held(grip)}",
            f"v = get_constraint('{end}') - get_ee_pos()\n{out}"
            "h = np.array([v[0], v[1], 0.0])\n"
            f"ret_val = (np.linalg.norm(v) < {_v(p.tool_end_min_m)} or np.linalg.norm(h) < 0.5 * np.linalg.norm(v) "
            f"or np.dot(h, out) > {_v(math.cos(math.radians(p.end_away_deg)))} * np.linalg.norm(h))",
            # the goal direction: the end's own, turned about the vertical by at most
            # `end_turn_step_deg` towards `out`, its tilt kept (a goal farther round draws the
            # shortest rotation, which tips the end down on the base's side on the way)
            cost=f"u = point_in_ee_frame(get_constraint('{end}'))\nv = ee_vector_in_world(u)\n{out}"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(start_ee_pos())\n"
                 f"if np.linalg.norm(u) > {_v(p.tool_end_min_m)}:\n"
                 "    a = np.arctan2(v[0] * out[1] - v[1] * out[0], v[0] * out[0] + v[1] * out[1])\n"
                 f"    s = float(np.clip(a, -np.radians({_v(step)}), np.radians({_v(step)})))\n"
                 "    goal = np.array([np.cos(s) * v[0] - np.sin(s) * v[1], "
                 "np.sin(s) * v[0] + np.cos(s) * v[1], v[2]])\n"
                 f"    ret_val = ret_val + {_v(p.axis_w)} * axis_cost(u, goal)",
            timeout_s=p.move_timeout_s, constraints=[grip, end]))
        self.add(SubtaskSpec(
            f"turn the {name} so that its end points down", "move",
            f"ret_val = {self._held(grip)}",
            f"v = get_constraint('{end}') - get_ee_pos()\n"
            f"ret_val = np.linalg.norm(v) < {_v(p.tool_end_min_m)} or compute_vector_diff(v, {DOWN}, {_v(1.5 * p.axis_tol_deg)})",
            cost=f"u = point_in_ee_frame(get_constraint('{end}'))\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(start_ee_pos())\n"
                 f"if np.linalg.norm(u) > {_v(p.tool_end_min_m)}:\n"
                 f"    ret_val = ret_val + {_v(p.axis_w)} * axis_cost(u, {DOWN})",
            timeout_s=p.move_timeout_s, constraints=[grip, end]))

    def _keep_orientation(self, point: str, keep_down: bool) -> str:
        """Cost lines that keep a carried tool's `point` below the gripper, or the grasp orientation."""
        p = self.p
        if keep_down:
            return (f"u = point_in_ee_frame(get_constraint('{point}'))\n"
                    f"if np.linalg.norm(u) > {_v(p.tool_end_min_m)}:\n"
                    f"    ret_val = ret_val + {_v(p.axis_w)} * axis_cost(u, {DOWN})\n")
        return f"ret_val = ret_val + {_v(p.quat_w)} * orientation_cost(grasp_ee_quat())\n"

    def _carried_point(self, point: str, axis: bool) -> str:
        """Code setting `q`, the carried `point`; with `axis`, moved onto a lying tool's axis.

        A point grounded on a tool lying on the table is on its top surface, half the tool's
        height above its axis; carried upright, that offset is sideways and puts a test tube's
        bottom 8 mm off a hole that leaves it 4 mm (measured, seed 0). The offset is the world's
        down at the grasp, carried with the tool, times half the point's height over the table
        (only for points under `lying_axis_max_m`: a lying tool)."""
        code = f"q = get_constraint('{point}')\n"
        if not axis:
            return code
        return code + (f"r = 0.5 * (get_constraint_init('{point}')[2] - table_height())\n"
                       f"if 0.0 < r < {_v(self.p.lying_axis_max_m)}:\n"
                       "    q = q + r * ee_vector_in_world(vector_in_ee_frame([0.0, 0.0, -1.0], grasp_ee_quat()))\n")

    @staticmethod
    def _target_point(target: str, var: str, resting: bool) -> str:
        """Code setting `var` to the `target` point; with `resting`, at the height of its first
        grounding (only its place on the table from tracking and re-groundings).

        For a container that stays on the table (a mortar, a beaker being stirred): the tool
        brought over it lifts both its tracked point and a re-grounding's point onto the tool, and
        a goal below that point then lies above the rim (grind, tuning seed 103: a re-grounding
        2.3 cm up, the head circled over the rim while the postcondition held; measuring seed 1:
        the tracked bowl rose to 32 cm with the pestle). Nothing in the tasks lifts such a target
        (a disturbance pushes it along the table), and the first grounding saw it unoccluded."""
        code = f"{var} = get_constraint('{target}')\n"
        if resting:
            code += f"{var}[2] = get_constraint_first('{target}')[2]\n"
        return code

    def carry(self, what: str, grip: str, point: str, target: str, dz: float, tol: float, zband: tuple[float, float],
              keep_down: bool, timeout: float | None = None, axis: bool = False, resting: bool = False) -> None:
        """Move the carried `point` to `target` + dz (compensating the point's offset from the tool);
        `resting`: see `_target_point`."""
        p = self.p
        keep = self._keep_orientation(point, keep_down)
        qc = self._carried_point(point, axis)
        t = self._target_point(target, "t", resting)
        self.add(SubtaskSpec(
            what, "move", f"ret_val = {self._held(grip)}",
            f"{qc}{t}"
            f"ret_val = horizontal_distance(q, t) < {_v(tol)} and {_v(zband[0])} < q[2] - t[2] < {_v(zband[1])}",
            cost=f"{qc}{t}goal = t + np.array([0.0, 0.0, {_v(dz)}])\n"
                 f"ee_goal = goal + (get_ee_pos() - q)\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal)\n" + keep,
            timeout_s=timeout or p.move_timeout_s, constraints=[grip, point, target]))

    def lower_into(self, what: str, grip: str, point: str, target: str, depth: float, keep_down: bool,
                   axis: bool = False, resting: bool = False) -> None:
        """Lower the carried `point` `depth` under `target`; `resting`: see `_target_point`."""
        p = self.p
        keep = self._keep_orientation(point, keep_down)
        qc = self._carried_point(point, axis)
        t = self._target_point(target, "t", resting)
        self.add(SubtaskSpec(
            what, "move", f"ret_val = {self._held(grip)}",
            f"{qc}{t}"
            f"deep = q[2] < t[2] - {_v(0.6 * depth)}\n"
            f"{self.stall_code()}"
            f"ret_val = horizontal_distance(q, t) < {_v(1.5 * p.pos_tol_m)} and (deep or stalled)",
            cost=f"{qc}{t}goal = t - np.array([0.0, 0.0, {_v(depth)}])\n"
                 f"ee_goal = goal + (get_ee_pos() - q)\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal)\n" + keep,
            timeout_s=p.move_timeout_s, constraints=[grip, point, target]))

    # end states (the task's goal, checked on a fresh grounding) ---------------------------------
    def stands_on(self, points: list[str], target: str) -> str:
        """Condition code: the object stands on the target: each of its points that stood at least
        `goal_upright_m` over the table at the first grounding stands over the target's point by
        at least half that height (a flask on its side brings its neck down to the support). Pass
        refined points: part centroids move with the view by 3-4 cm (a flask's body centroid on the
        stirrer rose 4 cm more than its neck on seed 101 and sank 2 cm on seed 0), and even for
        those only half the height is trusted."""
        terms = []
        for a in dict.fromkeys(points):
            first = f"(get_constraint_first('{a}')[2] - table_height())"
            terms.append(f"({first} < {_v(self.p.goal_upright_m)} or "
                         f"get_constraint('{a}')[2] - get_constraint('{target}')[2] > 0.5 * {first})")
        return " and ".join(terms) or "True"

    def goal_on(self, obj_points: list[str], anchor: str, target: str) -> None:
        """The object stands on the target: its anchor over the target's point (within `goal_xy_m`
        horizontally, and above it) and upright (stands_on). A resting object is not told from a
        hovering one: a part's centroid moves with the view by more than that, and the gripper has
        let go and gone home by then."""
        p = self.p
        self.goal = (f"q = get_constraint('{anchor}')\nt = get_constraint('{target}')\n"
                     f"ret_val = horizontal_distance(q, t) < {_v(p.goal_xy_m)} and q[2] > t[2] and "
                     f"{self.stands_on(obj_points, target)}")

    def goal_standing_in(self, grip: str, target: str, end: str | None = None) -> None:
        """The object stands in the target's opening: its (visible) grip point within `goal_xy_m` of
        the opening horizontally and above it. Its end, inside, is hidden from every view, so the
        grip point is what a fresh view can check; a tube or pen that fell over lies off the opening.

        With its `end` point as well: the object does not lean out of the opening. Standing, only its
        top shows above the rim, so the fresh end and grip points lie within a few cm of height of
        each other. Leaning against the rim, its side shows below the rim, and the two points span
        more height: then the grip point may lie no further from the end horizontally than
        tan(`goal_tilt_deg`) times the height it rises over it (only judged from `goal_tilt_rise_m`
        of rise: two centroids 1-2 cm apart give no angle). Tuning seeds of pen_into_holder: seed
        101's pen leant on the rim at 38 deg (the simulator failed it) with the fresh end 5.3 cm
        under the grip point and 4.1 cm to its side; standing pens (15 and 21 deg, seeds 100 and
        102) had them 1.0 cm apart in height or the end on top."""
        p = self.p
        code = (f"q = get_constraint('{grip}')\nt = get_constraint('{target}')\n"
                f"ret_val = horizontal_distance(q, t) < {_v(p.goal_xy_m)} and q[2] > t[2]")
        if end is not None and end != grip:
            code += (f"\ne = get_constraint('{end}')\nrise = q[2] - e[2]\n"
                     f"ret_val = ret_val and (rise < {_v(p.goal_tilt_rise_m)} or "
                     f"horizontal_distance(q, e) <= {_v(math.tan(math.radians(p.goal_tilt_deg)))} * rise)")
        self.goal = code

    def release_and_retreat(self, obj: str, up: float | None = None) -> None:
        p = self.p
        up = p.retreat_m if up is None else up
        self.open_gripper(f" to release the {obj.replace('_', ' ')}")
        self.add(SubtaskSpec(
            "move the gripper up and away", "move", "ret_val = True",
            f"target = start_ee_pos() + np.array([0.0, 0.0, {_v(up)}])\n"
            f"ret_val = compute_pos_diff(get_ee_pos(), target, {_v(2 * p.pos_tol_m)})",
            cost=f"target = start_ee_pos() + np.array([0.0, 0.0, {_v(up)}])\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(target) + {_v(p.quat_w)} * orientation_cost(start_ee_quat())",
            timeout_s=p.move_timeout_s))

    def circle(self, what: str, grip: str, point: str, center: str, depth: float, radius: float,
               degrees: float, rad_s: float | None = None, resting: bool = False, axis: bool = False) -> None:
        """Circle the carried `point` `depth` under `center`; `resting`: see `_target_point`; `axis`: the
        point moved onto a lying tool's axis (`_carried_point`), which is also what sweeps round the centre."""
        p = self.p
        rad_s = p.circle_rad_s if rad_s is None else rad_s
        c = self._target_point(center, "c", resting)
        qc = self._carried_point(point, axis)
        self.add(SubtaskSpec(
            what, "move", f"ret_val = {self._held(grip)}",
            f"{c}{qc}"
            f"ret_val = q[2] < c[2] and swept_angle('{point}', c, q) >= {_v(degrees)}",
            cost=f"{c}{qc}a = elapsed() * {_v(rad_s)}\n"
                 f"goal = c + np.array([{_v(radius)} * np.cos(a), {_v(radius)} * np.sin(a), -{_v(depth)}])\n"
                 f"ee_goal = goal + (get_ee_pos() - q)\n"
                 f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal)\n"
                 f"u = point_in_ee_frame(get_constraint('{point}'))\n"
                 f"if np.linalg.norm(u) > {_v(p.tool_end_min_m)}:\n"
                 f"    ret_val = ret_val + {_v(p.axis_w)} * axis_cost(u, {DOWN})",
            timeout_s=p.circle_timeout_s, constraints=[grip, point, center]))


