"""The task program on kinematic fakes: the ten benchmark tasks, backtracking,
self-correction, budgets and failure causes."""

import math

import numpy as np
import pytest

from resem3d.reasoner import sandbox
from resem3d.reasoner.interfaces import GroundedConstraint
from resem3d.reasoner.modules import TaskModules
from resem3d.reasoner.planner import TemplateBackend, TemplateParams, build
from resem3d.reasoner.primitives import ConstraintStore, Primitives
from resem3d.reasoner.program import ProgramConfig, TaskProgram


def run(env, config=None, params=None, instruction=None):
    events = []
    planner = TemplateBackend(params) if params else env.vision.planner
    env.vision.planner = planner
    prog = TaskProgram(TaskModules(env.vision), env.perception, env.controller, env.scene, vision=env.vision,
                       config=config, on_event=events.append, task_id="t1")
    status = prog.run(instruction or env.instruction)
    return prog, status, events


def horiz(a, b):
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


def sweep(trace, point, center, below_z):
    total, last = 0.0, None
    for _, _, pts in trace:
        p, c = pts[point], pts[center]
        if p[2] >= below_z:
            last = None
            continue
        a = math.atan2(p[1] - c[1], p[0] - c[0])
        if last is not None:
            total += (a - last + math.pi) % (2 * math.pi) - math.pi
        last = a
    return abs(math.degrees(total))


@pytest.mark.parametrize("task", ["mug_to_plate", "open_drawer", "pen_into_holder", "press_toaster_lever",
                                  "pour_beaker_into_flask", "tube_into_rack", "stir_beaker", "grind_in_mortar",
                                  "flask_onto_stirrer", "dropper_over_tube"])
def test_benchmark_tasks_succeed_on_the_fake(fakes, task):
    env = fakes.make(task)
    start = {k: v.copy() for k, v in env.scene.points.items()}
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED", (status.failure, status.message,
                                         [(s.description, s.state, s.message) for s in status.subtasks])
    assert all(s.state == "SUCCEEDED" for s in status.subtasks)
    pts, trace = env.scene.points, env.scene.trace
    if task == "mug_to_plate":
        assert horiz(pts["mug/body"], pts["plate/body"]) < 0.015 and not env.scene.closed
        assert pts["mug/body"][2] - pts["plate/body"][2] < start["mug/body"][2] + 0.02
    elif task == "open_drawer":
        assert start["drawer/handle"][0] - pts["drawer/handle"][0] > 0.17
    elif task == "pen_into_holder":
        assert horiz(pts["pen/end"], pts["pen_holder/opening"]) < 0.012
        assert pts["pen/end"][2] < pts["pen_holder/opening"][2] - 0.01        # in, then let go
    elif task == "press_toaster_lever":
        assert min(ee[2] for _, ee, _ in trace) < start["toaster/lever_top"][2] - 0.045
    elif task == "pour_beaker_into_flask":
        tilts = [math.degrees(math.acos(np.clip((p["beaker/opening"] - p["beaker/body"])[2]
                                                / np.linalg.norm(p["beaker/opening"] - p["beaker/body"]), -1, 1)))
                 for _, _, p in trace if horiz(p["beaker/opening"], p["flask/opening"]) < 0.08]
        assert max(tilts) > 100
    elif task == "tube_into_rack":
        assert horiz(pts["test_tube/bottom"], pts["rack/hole"]) < 0.012      # bottom first, upright
        assert pts["test_tube/bottom"][2] < pts["rack/hole"][2] < pts["test_tube/body"][2]
    elif task == "stir_beaker":
        assert sweep(trace, "glass_rod/end", "beaker/opening", start["beaker/opening"][2]) >= 720
    elif task == "grind_in_mortar":
        assert sweep(trace, "pestle/head", "mortar/bowl", start["mortar/bowl"][2]) >= 1080
    elif task == "flask_onto_stirrer":
        assert horiz(pts["erlenmeyer_flask/body"], pts["magnetic_stirrer/top_plate"]) < 0.015
        assert not env.scene.closed
    elif task == "dropper_over_tube":
        ok = [t for t, _, p in trace if horiz(p["dropper/tip"], p["test_tube/opening"]) < 0.015
              and 0.01 < p["dropper/tip"][2] - p["test_tube/opening"][2] < 0.05]
        assert ok and ok[-1] - ok[0] >= 1.0
    kinds = {e.kind for e in events}
    assert {"task", "stage", "subtask", "constraints"} <= kinds
    assert events[-1].kind == "task" and events[-1].state == "SUCCEEDED"


def test_refined_points_are_used_and_handed_to_the_tracker(fakes):
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env)
    first = {c.id: c for c in next(e for e in events if e.kind == "constraints").constraints}
    handle, body = first["mug/handle"], first["mug/body"]
    assert handle.kind == "region" and handle.grid_labels == (1,)
    assert np.allclose(handle.position, fakes.SCENES["mug_to_plate"][1]["mug/handle"])      # refined
    assert np.allclose(body.position - fakes.SCENES["mug_to_plate"][1]["mug/body"], fakes.PART_OFFSET)  # part level
    assert sorted(env.perception.track_calls[0]) == ["mug/body", "mug/handle", "plate/body"]
    kinds = [r.kind for r in env.vision.requests]
    assert kinds.count("extract") == 2 and kinds.count("refine") == 2      # the task's, the verification's
    for m in ("task_planner", "constraint_extraction", "constraint_refinement", "preconditions_building",
              "cost_function_building", "subtask_execution", "postconditions_building"):
        assert m in kinds


def test_backtracks_when_the_object_slips(fakes):
    env = fakes.make("mug_to_plate")
    env.scene.slip_at = 1.6          # while carrying the mug
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    pre = [e for e in events if e.kind == "subtask" and e.state == "FAILED" and e.cause == "PRECONDITION"]
    assert pre, "a precondition failure was expected"
    assert "open" in env.controller.gripper_calls[env.controller.gripper_calls.index("close") + 1:]
    assert max(s.attempts for s in status.subtasks) >= 2
    assert horiz(env.scene.points["mug/body"], env.scene.points["plate/body"]) < 0.015


def test_a_failed_grasp_re_grounds_and_goes_back(fakes):
    env = fakes.make("pen_into_holder")
    env.scene.fail_grasps = 1
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    assert env.perception.extractions == 3                    # the task's, the re-grounding's, the verification's
    failed = [e for e in events if e.kind == "subtask" and e.state == "FAILED"]
    assert failed[0].description.startswith("close the gripper") and failed[0].cause == "OTHER"
    assert any(e.kind == "stage" and e.stage == "regrounding" for e in events)


def test_a_failed_close_re_approaches_instead_of_closing_on_the_same_spot(fakes):
    """The descent before the failed close is done (the tool is at the grasp point), so the step
    back goes on to the approach: the arm rises and comes down again."""
    env = fakes.make("mug_to_plate")
    env.scene.fail_grasps = 1
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    approach = next(s for s in status.subtasks if s.description.startswith("move the gripper to the approach pose"))
    descent = status.subtasks[approach.index + 1]
    assert descent.description.startswith("move the gripper to the handle")
    assert approach.attempts == 2 and descent.attempts == 2
    notes = [e for e in events if e.kind == "note" and "re-approaching" in e.message]
    assert len(notes) == 1 and notes[0].index == approach.index


def test_a_lost_constraint_is_re_grounded(fakes):
    env = fakes.make("mug_to_plate")
    env.scene.lose_at = (0.3, "mug/handle")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    assert env.perception.extractions == 3                    # the task's, the re-grounding's, the verification's
    lost = [e for e in events if e.kind == "subtask" and e.cause == "TRACKING"]
    assert lost and "mug/handle" in lost[0].message
    regrounded = [e for e in events if e.kind == "constraints" and e.stage == "regrounding"]
    assert sorted(g.id for g in regrounded[0].constraints) == ["mug/body", "mug/handle"]   # the whole mug


@pytest.mark.parametrize("normal, out", [((-1.0, 0.0, 0.0), (-1.0, 0.0)),    # the label normal: the face's
                                          ((0.0, 1.0, 0.0), (-1.0, 0.0))])    # 90 deg off: the lever's line
def test_the_press_lands_out_from_the_lever_along_the_face_normal(fakes, normal, out):
    env = fakes.make("press_toaster_lever")
    env.scene.normals["toaster/body"] = np.array(normal)
    lever = env.scene.points["toaster/lever_top"].copy()     # the body lies +x of it: out is -x
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED", status.message
    low = min(env.scene.trace, key=lambda t: t[1][2])[1]       # the hand at the bottom of the press
    expected = lever[:2] + TemplateParams().press_out_m * np.array(out)
    assert np.hypot(*(low[:2] - expected)) < 0.004, (low, expected)


def test_the_press_follows_a_toaster_pushed_while_the_hand_comes(fakes):
    """The toaster is pushed 6 cm as the hand comes near: the push goes down at the tracked lever,
    not where it was grounded (the table beside the toaster)."""
    env = fakes.make("press_toaster_lever")
    env.scene.disturb = ("toaster", 0.15, (0.0, 0.06, 0.0))
    lever = env.scene.points["toaster/lever_top"].copy()
    prog, status, events = run(env)
    assert env.scene.disturb is None, "the disturbance should have happened"
    assert status.state == "SUCCEEDED", status.message
    low = min(env.scene.trace, key=lambda t: t[1][2])[1]
    expected = lever[:2] + np.array([0.0, 0.06]) + TemplateParams().press_out_m * np.array([-1.0, 0.0])
    assert np.hypot(*(low[:2] - expected)) < 0.004, (low, expected)
    assert low[2] < lever[2] - 0.045


def test_the_drawer_is_pulled_from_where_its_handle_was_grasped(fakes):
    """The cabinet is pushed 7 cm out along the front's normal as the hand comes: the pull is
    counted from the handle's place at the grasp, not from its grounding (which would stop it
    7 cm short and still report the drawer open)."""
    env = fakes.make("open_drawer")
    push = np.array([-0.07, 0.0, 0.0])
    env.scene.disturb = ("drawer", 0.15, push)
    closed = env.scene.points["drawer/handle"] + push
    prog, status, events = run(env)
    assert env.scene.disturb is None, "the disturbance should have happened"
    assert status.state == "SUCCEEDED", status.message
    pulled = closed[0] - env.scene.points["drawer/handle"][0]
    assert pulled > 0.8 * TemplateParams().pull_m, pulled


def test_a_drawer_re_grasped_after_a_slip_is_pulled_to_the_same_end(fakes):
    """The handle slips out mid-pull; after the re-grasp the pull still ends 0.8 pull_m from where
    the drawer was first grasped (its closed place), not that far again from the slip."""
    env = fakes.make("open_drawer")
    closed = env.scene.points["drawer/handle"].copy()
    env.scene.slip_at = 0.0
    slipped = {}

    def on_event(e):
        # arm the slip once the pull has begun
        if e.kind == "subtask" and e.state == "RUNNING" and "pull" in e.description and not slipped:
            slipped["t"] = env.scene.t
            env.scene.slip_at = env.scene.t + 0.25

    env.scene.slip_at = None
    prog = TaskProgram(TaskModules(env.vision), env.perception, env.controller, env.scene, vision=env.vision,
                       on_event=on_event, task_id="t1")
    status = prog.run(env.instruction)
    assert slipped, "the pull should have started"
    assert status.state == "SUCCEEDED", status.message
    assert sum(s.attempts for s in status.subtasks if "pull" in s.description) >= 2
    pulled = closed[0] - env.scene.points["drawer/handle"][0]
    assert 0.8 * TemplateParams().pull_m < pulled < TemplateParams().pull_m + 0.02, pulled


def test_an_object_left_behind_by_the_lift_is_grasped_again(fakes):
    """The first close catches something beside the mug (the gripper reports a grasp) and the mug
    stays put in the tracker's view while the hand lifts: the lift's 'held' check fails, saying
    why, and the mug is grasped again and placed; it is not carried in belief only."""
    env = fakes.make("mug_to_plate")
    env.scene.tracked = set(env.scene.points)
    env.scene.grasp_other = 1
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED", status.message
    said = [e.message for e in events if e.kind == "subtask" and e.state == "FAILED"]
    assert any("mug's points stayed where the gripper closed" in m and "not in the hand" in m for m in said), said
    assert env.controller.gripper_calls.count("close") >= 2
    assert horiz(env.scene.points["mug/body"], env.scene.points["plate/body"]) < 0.015


def test_a_tool_pivoting_in_the_grasp_is_not_taken_for_left_behind(fakes):
    """The pestle's head stays on the table while the hand lifts its handle: the handle, which the
    fingers closed on, goes with the hand, so the pestle is still held."""
    env = fakes.make("grind_in_mortar")
    env.scene.tracked = set(env.scene.points)
    env.scene.stays = {"pestle/head"}
    prog, status, events = run(env)
    lift = next(s for s in status.subtasks if s.description.startswith("lift the pestle"))
    assert lift.attempts == 1 and "not in the hand" not in lift.message, lift.message
    assert not prog.prims.left_behind


def test_a_thin_lying_object_is_not_taken_for_left_behind(fakes):
    """Under a pen lying on the table (1 cm high) the table is as near as the pen: its point seen
    where it was says nothing, so no 'not in the hand' (even when the fingers hold something else)."""
    env = fakes.make("pen_lying")
    env.scene.tracked = set(env.scene.points)
    env.scene.grasp_other = 1
    prog, status, events = run(env)
    assert not [e for e in events if e.kind == "subtask" and "not in the hand" in (e.message or "")]


def test_a_carried_object_the_tracker_sees_with_the_hand_stays_carried(fakes):
    """Tracked throughout and really lifted, the mug is never taken for left behind."""
    env = fakes.make("mug_to_plate")
    env.scene.tracked = set(env.scene.points)
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED", status.message
    assert all(s.attempts == 1 for s in status.subtasks)
    assert not prog.prims.left_behind


def test_a_lifted_object_is_looked_at_again_and_carried_from_there(fakes):
    """The tracker reports the pen's end 3 cm off when the fingers close, so its carried point is
    off too; with the look on (look_lift_m, off by default), once lifted the pen is grounded again
    and put in by its true end."""
    def scene():
        env = fakes.make("pen_into_holder")
        env.scene.tracked = set(env.scene.points)
        env.scene.bias = {"pen/end": np.array([0.03, 0.0, 0.0])}
        return env

    env = scene()
    prog, status, events = run(env, config=ProgramConfig(look_lift_m=0.05))
    assert status.state == "SUCCEEDED", status.message
    looks = [e.message for e in events if e.kind == "note" and "looked again" in e.message]
    assert len(looks) == 1 and "pen/end by 3.0 cm" in looks[0], looks
    lift = next(s for s in status.subtasks if s.description.startswith("lift the pen"))
    assert "looked again at the lifted pen" in lift.message, lift.message      # said in the task status
    assert horiz(env.scene.points["pen/end"], env.scene.points["pen_holder/opening"]) < 0.01
    env = scene()                                   # without the look (the default): put in by the biased point
    run(env)
    assert horiz(env.scene.points["pen/end"], env.scene.points["pen_holder/opening"]) > 0.02


def test_no_second_look_without_a_lift_or_in_open_loop(fakes):
    """A drawer pulled out is never lifted: no look. The open loop never grounds again."""
    env = fakes.make("open_drawer")
    prog, status, events = run(env, config=ProgramConfig(look_lift_m=0.05))
    assert status.state == "SUCCEEDED", status.message
    assert not [e for e in events if e.kind == "note" and "looked again" in e.message]
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env, config=ProgramConfig(closed_loop=False, look_lift_m=0.05))
    assert not [e for e in events if e.kind == "note" and "looked again" in e.message]


def test_retry_budget_exhaustion_names_the_cause(fakes):
    env = fakes.make("press_toaster_lever")
    env.scene.moving = False
    cfg = ProgramConfig(max_attempts_per_subtask=2, max_regrounds=1)
    prog, status, events = run(env, config=cfg, params=TemplateParams(move_timeout_s=1.0))
    assert status.state == "FAILED" and status.failure == "RETRY_BUDGET"
    assert "CONTROLLER" in status.message and "tried 2 times" in status.message
    assert events[-1].kind == "failure" and events[-1].cause == "RETRY_BUDGET"


def test_total_budget_bounds_endless_backtracking(fakes):
    env = fakes.make("mug_to_plate")
    env.scene.fail_grasps = 10 ** 6       # never holds anything
    cfg = ProgramConfig(max_attempts_per_subtask=100, max_total_attempts=25)
    prog, status, events = run(env, config=cfg)
    assert status.state == "FAILED" and status.failure == "RETRY_BUDGET"
    assert "25 subtask attempts" in status.message
    assert sum(s.attempts for s in status.subtasks) == 25


def test_segmentation_failure_is_reported(fakes):
    env = fakes.make("mug_to_plate")
    env.vision.missing = {"mug/handle"}
    prog, status, events = run(env)
    assert status.state == "FAILED" and status.failure == "SEGMENTATION"
    assert "mug/handle" in status.message
    assert env.perception.extractions == 2        # grounding_attempts


def test_unknown_instruction_fails_in_planning(fakes):
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env, instruction="Sing a song about robots.")
    assert status.state == "FAILED" and status.failure == "OTHER"
    assert "planning failed" in status.message and "cannot understand" in status.message


def test_cancel_stops_the_program(fakes):
    env = fakes.make("stir_beaker")
    holder = {}

    def on_event(e):
        if e.kind == "subtask" and e.index == 3 and e.state == "RUNNING":
            holder["prog"].cancel()

    prog = TaskProgram(TaskModules(env.vision.planner), env.perception, env.controller, env.scene,
                       vision=env.vision, on_event=on_event)
    holder["prog"] = prog
    status = prog.run(env.instruction)
    assert status.state == "CANCELLED"


def test_disturbance_is_followed_in_closed_loop(fakes):
    env = fakes.make("mug_to_plate")
    env.scene.disturb = ("mug", 0.15, (0.05, 0.05, 0.0))
    prog, status, events = run(env)
    assert env.scene.disturb is None, "the disturbance should have happened"
    assert status.state == "SUCCEEDED"
    assert horiz(env.scene.points["mug/body"], env.scene.points["plate/body"]) < 0.015


def test_open_loop_ablation_misses_a_moved_object(fakes):
    env = fakes.make("mug_to_plate")
    env.scene.disturb = ("mug", 0.15, (0.05, 0.05, 0.0))
    prog, status, events = run(env, config=ProgramConfig(closed_loop=False, max_total_attempts=20))
    assert status.state == "FAILED" and status.failure == "RETRY_BUDGET"
    assert env.perception.track_calls == [] and env.perception.extractions == 1


def test_open_loop_ablation_succeeds_on_a_static_scene(fakes):
    env = fakes.make("pen_into_holder")
    prog, status, events = run(env, config=ProgramConfig(closed_loop=False))
    assert status.state == "SUCCEEDED"
    assert horiz(env.scene.points["pen/end"], env.scene.points["pen_holder/opening"]) < 0.012


def test_no_refine_ablation_uses_part_level_points(fakes):
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env, config=ProgramConfig(refine=False))
    handle = next(c for c in next(e for e in events if e.kind == "constraints").constraints if c.id == "mug/handle")
    assert handle.kind == "part"
    assert np.allclose(handle.position - fakes.SCENES["mug_to_plate"][1]["mug/handle"], fakes.PART_OFFSET)
    assert not [r for r in env.vision.requests if r.kind == "refine"]


def test_carried_points_hidden_by_the_gripper_move_with_the_tool(fakes):
    env = fakes.make("pen_into_holder")
    env.scene.hidden_while_held = True
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    assert not [e for e in events if e.cause == "TRACKING"]
    assert horiz(env.scene.points["pen/end"], env.scene.points["pen_holder/opening"]) < 0.012


def test_a_lying_tool_is_grasped_across_and_turned_end_down(fakes):
    env = fakes.make("pen_lying")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    from resem3d.reasoner.geometry import quat_rotate

    # the fingers (tool y) closed across the pen's axis (world y): tool y along world x
    fingers = quat_rotate(prog.prims.grasp_ee_quat(), [0, 1, 0])
    assert abs(fingers[1]) < 0.25
    p = env.scene.points
    assert horiz(p["pen/end"], p["pen_holder/opening"]) < 0.012 and p["pen/end"][2] < p["pen_holder/opening"][2]
    assert p["pen/body"][2] - p["pen/end"][2] > 0.06       # standing end down


def test_a_low_part_is_grasped_at_half_its_height(fakes):
    env = fakes.make("pen_lying")
    env.scene.points["pen/body"] = np.array([0.4, 0.2, 0.03])      # top surface 3 cm over the table
    env.scene.points["pen/end"] = np.array([0.4, 0.27, 0.03])
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    assert abs(prog.prims.grasp_pose[0][2] - 0.015) < 0.009, prog.prims.grasp_pose   # not at the top, 0.03


def test_a_handle_is_grasped_under_its_grounded_top(fakes):
    """The handle's point is on its bar's top: the tool centre goes handle_grasp_m under it, so the
    fingertips (9 mm under the tool centre on the Panda) cover the bar."""
    from resem3d.reasoner.templates.params import TemplateParams

    env = fakes.make("mug_to_plate")
    env.scene.points["mug/handle"] = np.array([0.45, 0.1, 0.079])
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    depth = TemplateParams().handle_grasp_m
    assert depth > 0
    assert abs(prog.prims.grasp_pose[0][2] - (0.079 - depth)) < 0.004, prog.prims.grasp_pose


def test_a_stalled_controller_ends_the_subtask_early(fakes):
    env = fakes.make("press_toaster_lever")
    env.scene.moving = False
    env.controller.stalled = lambda: env.scene.t > 1.0
    cfg = ProgramConfig(max_attempts_per_subtask=1, max_regrounds=0)
    prog, status, events = run(env, config=cfg)
    assert status.state == "FAILED" and "CONTROLLER" in status.message
    assert "no progress" in status.message and env.scene.t < 5.0


def test_a_point_hidden_by_the_arriving_gripper_is_not_re_grounded(fakes):
    env = fakes.make("mug_to_plate")
    handle = env.scene.points["mug/handle"]
    orig = env.scene.constraint

    def constraint(cid):
        obs = orig(cid)
        near = np.linalg.norm(env.scene.ee - handle) < 0.05 and not env.scene.closed
        if obs is not None and cid == "mug/handle" and near:
            return type(obs)(cid, obs.position, "lost")
        return obs

    env.scene.constraint = constraint
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    assert env.perception.extractions == 2                    # the task's and the verification's
    assert not [e for e in events if e.cause == "TRACKING"]


def test_a_refinement_perception_refuses_is_a_grounding_failure_that_is_retried(fakes):
    env = fakes.make("pen_into_holder")
    real, calls = env.perception.positional_point, []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("perception refine: label 3: no opening found (too few edge points with depth)")
        return real(*args, **kwargs)

    env.perception.positional_point = flaky
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    failures = [e for e in events if e.kind == "failure" and e.stage == "grounding"]
    assert failures and failures[0].cause == "REFINEMENT" and "no opening found" in failures[0].message


def test_a_failure_while_carrying_re_grounds_the_target_not_the_object_in_the_hand(fakes):
    env = fakes.make("pen_into_holder")
    real_step, stuck = env.scene._step, []

    def step(dt):            # the arm is stuck for a while once the pen is in the hand and lifted
        carrying = env.scene.attached == "pen" and env.scene.points["pen/body"][2] > 0.2
        if carrying and not stuck:
            stuck.append(env.scene.t)
        if stuck and env.scene.t - stuck[0] < 4.0:
            return
        real_step(dt)

    env.scene._step = step
    prog, status, events = run(env, params=TemplateParams(move_timeout_s=3.0))
    assert stuck and status.state == "SUCCEEDED", status.message
    later = [e for e in events if e.kind == "constraints" and e.stage != "verification"][1:]
    assert later, "the failure re-grounded nothing"
    assert all(not c.id.startswith("pen/") for e in later for c in e.constraints), \
        [[c.id for c in e.constraints] for e in later]


# -- verification: the end state from a fresh view -------------------------------------------------
def test_a_task_is_verified_from_a_fresh_view(fakes):
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED" and "verified from a fresh view" in status.message
    fresh = [e for e in events if e.kind == "constraints" and e.stage == "verification"]
    # the mug, which the gripper handled, is seen again; the plate keeps its tracked point
    assert len(fresh) == 1 and sorted(c.id for c in fresh[0].constraints) == ["mug/body", "mug/handle"]


def _after_the_subtasks(change):
    """Run `change(scene)` when every subtask has succeeded, before the verification."""
    orig = TaskProgram._verify

    def verify(self, plan):
        change(self.world)
        return orig(self, plan)
    return orig, verify


@pytest.mark.parametrize("case", ["slid_off", "fell_over", "leans_out"])
def test_an_end_state_not_reached_fails_the_task(fakes, case):
    """Every subtask succeeds, then the object slides off its support (the mug, 10 cm) or falls
    on its side (the flask: its neck comes level with its body), or an inserted pen leans on the
    holder's rim (38 deg: its end 5.3 cm under its grip point and 4.1 cm to the side, as on tuning
    seed 101): the fresh view sees it and the task ends FAILED, END_STATE. Unchanged, the same
    episode is verified (the test just above, and the next ones)."""
    if case == "leans_out":
        env = fakes.make("pen_into_holder")

        def change(scene):  # the fake grounds the body at its point + PART_OFFSET (1.5, -1, 0 cm)
            body = scene.points["pen/body"] + np.array([0.015, -0.01, 0.0])
            scene.points["pen/end"] = body + np.array([0.026, -0.032, -0.053])
    elif case == "slid_off":
        env = fakes.make("mug_to_plate")

        def change(scene):
            for cid in ("mug/handle", "mug/body"):
                scene.points[cid] = scene.points[cid] + np.array([0.10, 0.0, 0.0])
    elif case == "fell_over":
        env = fakes.make("flask_onto_stirrer")

        def change(scene):
            body = scene.points["erlenmeyer_flask/body"]
            scene.points["erlenmeyer_flask/neck"] = body + np.array([0.08, 0.0, 0.005])
    orig, verify = _after_the_subtasks(change)
    TaskProgram._verify = verify
    try:
        prog, status, events = run(env)
    finally:
        TaskProgram._verify = orig
    assert all(s.state == "SUCCEEDED" for s in status.subtasks)
    assert status.state == "FAILED" and status.failure == "END_STATE", status.message
    assert "not reached" in status.message


@pytest.mark.parametrize("end_offset", [None, (0.0, 0.0, 0.003), (0.004, 0.0, -0.010), (0.01, 0.0, -0.05)])
def test_a_standing_pen_is_verified(fakes, end_offset):
    """The fake's pen as inserted, and as the fresh views of standing pens put its points (tuning
    seeds 100 and 102: the end 3 mm over the grip point, or 1 cm under it and 4 mm aside), and
    upright with its end seen 5 cm under the grip point: each verified."""
    env = fakes.make("pen_into_holder")
    orig = TaskProgram._verify
    if end_offset is not None:
        orig, verify = _after_the_subtasks(lambda scene: scene.points.__setitem__(
            "pen/end", scene.points["pen/body"] + np.array([0.015, -0.01, 0.0]) + np.array(end_offset)))
        TaskProgram._verify = verify
    try:
        prog, status, events = run(env)
    finally:
        TaskProgram._verify = orig
    assert status.state == "SUCCEEDED" and "verified from a fresh view" in status.message, status.message


def test_a_placed_flask_is_verified(fakes):
    env = fakes.make("flask_onto_stirrer")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED" and "verified from a fresh view" in status.message, status.message


def test_open_loop_checks_the_end_state_on_its_beliefs(fakes):
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env, config=ProgramConfig(closed_loop=False))
    assert status.state == "SUCCEEDED" and "on the open loop's beliefs" in status.message
    assert not [e for e in events if e.kind == "constraints" and e.stage == "verification"]


def test_a_plan_without_an_end_state_is_not_verified(fakes):
    env = fakes.make("stir_beaker")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED" and "no end state" in status.message
    assert not [e for e in events if e.stage == "verification"]


def test_the_support_is_checked_at_its_last_grounding_not_its_tracked_point(fakes):
    """The placed mug covers the plate's tracked point and the tracker's feature moves onto the mug
    (10 cm up): the verification takes the plate where it was last grounded, and passes."""
    env = fakes.make("mug_to_plate")
    orig = env.scene.constraint

    def constraint(cid):
        obs = orig(cid)
        if obs is not None and cid == "plate/body" and env.scene.attached is None and env.scene.t > 3.0:
            return type(obs)(cid, np.asarray(obs.position) + np.array([0.0, 0.0, 0.10]), obs.state)
        return obs

    env.scene.constraint = constraint
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED" and "verified from a fresh view" in status.message, status.message


def test_a_goal_that_does_not_compile_fails_the_planning(fakes, monkeypatch):
    """The end-state check is compiled with the subtasks' programs: a broken one fails the task at
    planning, before the arm moves, not at the verification after the whole task has run."""
    env = fakes.make("mug_to_plate")
    orig = TaskModules.plan

    def plan(self, instruction):
        p = orig(self, instruction)
        p.goal = "ret_val = ((("
        return p

    monkeypatch.setattr(TaskModules, "plan", plan)
    prog, status, events = run(env)
    assert status.state == "FAILED" and status.message.startswith("planning failed"), status.message
    assert not env.scene.trace and not [e for e in events if e.stage == "execution"]


def test_each_motion_tells_the_controller_the_objects_it_touches(fakes):
    """The scene field leaves out the objects a motion touches: the mug's box while it goes for the
    handle, the mug's and the plate's while it places, never a bystander's; an object's box is the box
    around its parts' label boxes (the fake's: a 6 cm cube about each label's point), moved with its
    points. A point without a box is sent as a point."""
    env = fakes.make("mug_to_plate")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    specs, exempt, boxes = env.controller.specs, env.controller.exempt, env.controller.boxes
    assert len(specs) == len(exempt) == len(boxes) and any(len(b) for b in boxes)
    assert not any(exempt)                              # every point has its box here
    plate = np.asarray(fakes.SCENES["mug_to_plate"][1]["plate/body"], dtype=float) + fakes.PART_OFFSET
    centres = [[(lo + hi) / 2 for lo, hi in bs] for bs in boxes]
    with_plate = [c for c in centres if any(np.linalg.norm(x - plate) < 0.03 for x in c)]
    mug_only = [c for c in centres if c and not any(np.linalg.norm(x - plate) < 0.03 for x in c)]
    assert with_plate and mug_only          # the placing motions name the plate; the grasp, the mug alone
    assert all(len(c) in (1, 2) for c in centres if c)  # the mug (+ the plate): one box per object
    handle, body = (np.asarray(fakes.SCENES["mug_to_plate"][1][k], dtype=float) for k in ("mug/handle", "mug/body"))
    lo, hi = boxes[0][0]                                 # the first motion: the mug where it stands
    for x in (handle, body):                             # one box around both parts' boxes
        assert np.all(lo + 0.03 - 0.016 <= x) and np.all(x <= hi - 0.03 + 0.016), (lo, hi, x)
    assert hi[0] - lo[0] > 0.06 + 0.04                   # both cubes: the parts stand 5 cm apart in x
    for bs in boxes:
        for lo, hi in bs:
            assert np.all(hi - lo >= 0.06 - 1e-9)
    # the mug's first box went with the mug to the plate
    firsts = [c[0] for c in centres if c]
    assert np.linalg.norm(firsts[-1][:2] - firsts[0][:2]) > 0.05
    assert np.linalg.norm(firsts[-1][:2] - plate[:2]) < np.linalg.norm(firsts[0][:2] - plate[:2])


def test_a_re_grounding_that_sees_the_tool_on_top_of_the_object_keeps_the_last_grounding(fakes):
    env = fakes.make("grind_in_mortar")
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED"
    bowl = prog.store.get("mortar/bowl").position.copy()
    env.scene.ee = bowl + np.array([0.0, 0.0, 0.05])                # the hand (and the pestle) over the bowl
    seen = {"p": None}
    env.perception.positional_point = lambda frame_id, label, more=(), method="": seen["p"].copy()
    seen["p"] = env.scene.ee - np.array([0.0, 0.0, 0.015])          # the view's "rim": on the tool
    assert prog._ground(["mortar/bowl"], 1) is None
    assert np.allclose(prog.store.get("mortar/bowl").position, bowl)
    assert any(e.kind == "note" and "mortar/bowl" in e.message for e in events)
    seen["p"] = bowl + np.array([0.02, 0.0, 0.0])                   # pushed along the table: taken
    assert prog._ground(["mortar/bowl"], 1) is None
    assert np.allclose(prog.store.get("mortar/bowl").position, bowl + [0.02, 0.0, 0.0])


@pytest.mark.parametrize("drift_m, second_look", [(0.08, False), (1.0, True)])
def test_the_verification_grounds_again_an_object_the_tracker_saw_move(fakes, drift_m, second_look):
    """The pen pushes its holder 15 cm as it comes near; the program follows the tracked opening.
    The verification grounds the holder again (it drifted from its last grounding) and finds the
    pen in it. With a drift threshold too large (the tracker silent, tuning seed 102) the first
    check judges the pen where the holder had stood and fails; the second look grounds the holder
    afresh and finds the pen in it."""
    env = fakes.make("pen_into_holder")
    env.scene.disturb = ("pen_holder", 0.12, (0.0, 0.15, 0.0))
    prog, status, events = run(env, config=ProgramConfig(verify_drift_m=drift_m))
    assert status.state == "SUCCEEDED", status.message
    assert ("pen_holder/opening seen afresh" in status.message) == second_look, status.message


@pytest.mark.parametrize("task, tool, container", [("grind_in_mortar", "pestle/head", "mortar/bowl"),
                                                    ("stir_beaker", "glass_rod/end", "beaker/opening")])
def test_a_container_s_tracked_point_lifted_by_the_tool_does_not_lift_the_circle(fakes, task, tool, container):
    """Once the tool is held, the tracker reports the container's point 8 cm up (its features on the
    tool, as the tracked mortar bowl rose with the pestle): the tool still goes in and circles
    below the container's first-grounded height, as the task needs."""
    env = fakes.make(task)
    start = {k: v.copy() for k, v in env.scene.points.items()}
    orig = env.scene.constraint

    def constraint(cid):
        obs = orig(cid)
        if obs is not None and cid == container and env.scene.attached == tool.split("/")[0]:
            return type(obs)(cid, np.asarray(obs.position) + np.array([0.0, 0.0, 0.08]), obs.state)
        return obs

    env.scene.constraint = constraint
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED", status.message
    assert sweep(env.scene.trace, tool, container, start[container][2]) >= 720


@pytest.mark.parametrize("end_xy", [(0.33, 0.165), (0.47, 0.235)])   # towards the base, out from it
def test_a_tool_s_end_is_turned_out_from_the_base_before_it_is_turned_down(fakes, end_xy):
    """The pen lies along the line from the base; its end towards the base first turns out (in
    place about the vertical), so that bringing it down pitches the hand back, where the Panda's
    wrist has room. An end already out goes down on the outer side too."""
    env = fakes.make("pen_lying")
    env.scene.points["pen/end"] = np.array([*end_xy, 0.01])
    prog, status, events = run(env)
    assert status.state == "SUCCEEDED", status.message
    base = prog.prims.robot_base()
    grasp = prog.prims.grasp_ee_pos()
    turning = [(ee, pts) for _, ee, pts in env.scene.trace          # lifted, 30+ deg down, not yet carried off
               if pts["pen/body"][2] > grasp[2] + 0.05 and horiz(ee, grasp) < 0.03
               and pts["pen/end"][2] < ee[2] - 0.5 * np.linalg.norm(pts["pen/end"] - ee)]
    assert turning
    for ee, pts in turning:                                          # the end went down on the outer side
        assert np.dot((pts["pen/end"] - ee)[:2], (ee - base)[:2]) > 0.0
    turns = [s for s in status.subtasks if "points away from the robot" in s.description]
    assert len(turns) == 1 and turns[0].state == "SUCCEEDED"
    assert any(s.description.startswith("turn the pen so that its end points down") for s in status.subtasks)


def _primitives(fakes, task, *cids, **kw):
    """Primitives over a fake scene in which `cids` are grounded (exactly) and tracked."""
    env = fakes.make(task)
    store = ConstraintStore()
    for n, cid in enumerate(cids):
        store.put(GroundedConstraint(cid, cid.split("/")[0], "body", "", "region", n + 1, "f0",
                                     env.scene.points[cid].copy()))
        env.scene.tracked.add(cid)
    return env, Primitives(env.scene, store, **kw)


def test_a_point_hidden_by_the_tool_is_taken_at_the_median_of_its_last_views(fakes):
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening", hidden_median_n=5)
    true = env.scene.points["beaker/opening"].copy()
    env.scene.ee = true + [0.0, 0.0, 0.3]                         # far: seen
    noise = [0.004, -0.009, 0.002, 0.007, -0.003, -0.009]           # x of six frames' views
    for dx in noise:
        env.scene.bias["beaker/opening"] = np.array([dx, 0.0, 0.0])
        assert prims.get_constraint("beaker/opening")[0] == pytest.approx(true[0] + dx)
        prims.get_constraint("beaker/opening")                    # the same frame read again counts once
    env.scene.ee = true + [0.0, 0.0, 0.03]                        # the gripper over it: hidden
    env.scene.bias["beaker/opening"] = np.array([0.0, 0.03, 0.0])   # the tracker slides onto the gripper
    held = prims.get_constraint("beaker/opening")
    # the median of the last five (-0.009, 0.002, 0.007, -0.003, -0.009), not the last frame's -0.009
    assert held == pytest.approx(true + [-0.003, 0.0, 0.0])
    # seen again: the raw view
    env.scene.ee = true + [0.0, 0.0, 0.3]
    env.scene.bias["beaker/opening"] = np.array([0.001, 0.0, 0.0])
    assert prims.get_constraint("beaker/opening") == pytest.approx(true + [0.001, 0.0, 0.0])


def test_with_one_view_a_hidden_point_keeps_its_last_position(fakes):
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening", hidden_median_n=1)
    true = env.scene.points["beaker/opening"].copy()
    env.scene.ee = true + [0.0, 0.0, 0.3]
    for dx in (0.004, -0.009):
        env.scene.bias["beaker/opening"] = np.array([dx, 0.0, 0.0])
        prims.get_constraint("beaker/opening")
    env.scene.ee = true + [0.0, 0.0, 0.03]
    env.scene.bias["beaker/opening"] = np.array([0.0, 0.03, 0.0])
    assert prims.get_constraint("beaker/opening") == pytest.approx(true + [-0.009, 0.0, 0.0])


def test_a_point_seen_pushed_just_before_the_tool_hides_it_is_taken_where_it_was_pushed(fakes):
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening")
    true = env.scene.points["beaker/opening"].copy()
    env.scene.ee = true + [0.0, 0.0, 0.3]
    for dx in (0.004, -0.002, 0.001, 0.003, 0.06):              # four views, then one 6 cm on: a push
        env.scene.bias["beaker/opening"] = np.array([dx, 0.0, 0.0])
        prims.get_constraint("beaker/opening")
    env.scene.ee = true + [0.06, 0.0, 0.03]
    env.scene.bias["beaker/opening"] = np.array([0.06, 0.03, 0.0])
    assert prims.get_constraint("beaker/opening") == pytest.approx(true + [0.06, 0.0, 0.0])


def test_a_view_that_jumps_away_while_the_hand_is_over_the_point_is_not_taken(fakes):
    """Fingers round a beaker: the tracker's rim jumps 7 cm off, beyond the tool's reach, while the
    kept position lies under the hand: the kept position stands."""
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening")
    true = env.scene.points["beaker/opening"].copy()
    env.scene.ee = true + [0.0, 0.0, 0.3]
    prims.get_constraint("beaker/opening")
    env.scene.ee = true + [0.0, 0.0, 0.04]
    env.scene.bias["beaker/opening"] = np.array([0.07, 0.0, 0.06])
    assert prims.get_constraint("beaker/opening") == pytest.approx(true)


@pytest.mark.parametrize("lateral, descends", [(0.0, 0.03), (0.005, 0.015), (0.01, 0.0), (0.02, 0.0)])
def test_straddling_fingers_come_down_only_as_they_centre_over_the_grasp_point(fakes, lateral, descends):
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening", "beaker/body", "flask/opening")
    descent = next(s for s in build(env.instruction).subtasks
                   if s.description == "move the gripper to the opening of the beaker")
    rim = env.scene.points["beaker/opening"]
    env.scene.ee = rim + [lateral, 0.0, 0.06]
    target = sandbox.Program(descent.cost, prims.api("cost")).run().value.position_target()
    assert target[:2] == pytest.approx(rim[:2])                   # the goal is over the grasp point ...
    assert env.scene.ee[2] - target[2] == pytest.approx(descends, abs=1e-9)   # ... and this far below the tool


@pytest.mark.parametrize("far", [True, False])
def test_the_pour_carries_the_container_over_its_target_from_above(fakes, far):
    """Far from its goal (horizontally), the hand's goal is pour_transit_m higher than the pour
    height and never below the hand; near it, the goal is the pour height itself."""
    p = TemplateParams()
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening", "beaker/body", "flask/opening")
    move = next(s for s in build(env.instruction).subtasks if s.description.startswith("move the beaker above"))
    mouth, side, flask = (env.scene.points[k].copy() for k in ("beaker/opening", "beaker/body", "flask/opening"))
    d = np.array([*(flask - mouth)[:2], 0.0])
    d /= np.linalg.norm(d)
    r = min(max(np.hypot(*(mouth - side)[:2]), p.container_radius_min_m), p.container_radius_max_m)
    goal = flask + [0.0, 0.0, p.pour_lip_m] - (r + p.pour_short_m) * d      # where the lip goes
    # the beaker held 3.5 cm under its rim; it stands where the scene put it (far) or its lip is at the goal
    lip_now = mouth + r * d if far else goal.copy()
    shift = lip_now - (mouth + r * d)
    env.scene.attached, env.scene.closed = "beaker", True
    for k in ("beaker/opening", "beaker/body"):
        env.scene.points[k] = env.scene.points[k] + shift
    env.scene.ee = env.scene.points["beaker/opening"] - [0.0, 0.0, p.rim_grasp_m]
    for k in ("beaker/opening", "beaker/body"):
        prims.reattach(k, env.scene.points[k])                    # carried with the tool
    ee_goal = goal + (env.scene.ee - env.scene.points["beaker/opening"])
    target = sandbox.Program(move.cost, prims.api("cost")).run().value.position_target()
    assert target[:2] == pytest.approx(ee_goal[:2], abs=1e-6)
    expected = max(ee_goal[2] + p.pour_transit_m, env.scene.ee[2]) if far else ee_goal[2]
    assert target[2] == pytest.approx(expected, abs=1e-6)


def test_an_occluded_or_lost_report_does_not_move_a_kept_point(fakes):
    """The tracker holds a point the arm hides at its last place (perception.robot_mask): a drawer's
    handle, hidden by the fingers through the pull, is reported where the pull began. That report is
    no view: the position the program keeps (here: where the carried handle was let go) stands."""
    env, prims = _primitives(fakes, "pour_beaker_into_flask", "beaker/opening")
    true = env.scene.points["beaker/opening"].copy()
    env.scene.ee = true + [0.0, 0.0, 0.3]
    assert prims.get_constraint("beaker/opening") == pytest.approx(true)
    env.scene.lost.add("beaker/opening")                      # reported lost, 8 cm off
    env.scene.bias["beaker/opening"] = np.array([0.08, 0.0, 0.0])
    assert prims.get_constraint("beaker/opening") == pytest.approx(true)
    env.scene.lost.clear()                                     # tracked again: its view counts
    assert prims.get_constraint("beaker/opening") == pytest.approx(true + [0.08, 0.0, 0.0])


def test_swept_angle_of_a_point_carried_with_a_constraint(fakes):
    """swept_angle counts the turns round a centre of the constraint itself, or of a given position
    that moves with it (a lying tool's end carried on its axis, Builder.circle(axis=True)): a circle
    of 1.2 cm about the centre, the constraint's own point 1.7 cm to one side of it, sweeps no
    turn for the point itself and the full turns for the position given."""
    env, prims = _primitives(fakes, "grind_in_mortar", "pestle/head")
    centre = np.array([0.5, 0.1, 0.05])
    side = np.array([0.017, 0.0, 0.0])
    own = on_axis = 0.0
    for a in np.linspace(0.0, 4 * np.pi, 81):
        axis_point = centre + 0.012 * np.array([np.cos(a), np.sin(a), 0.0])
        env.scene.points["pestle/head"] = axis_point + side
        own = prims.swept_angle("pestle/head", centre)
        on_axis = prims.swept_angle("pestle/body", centre, axis_point)
    assert own < 120.0
    assert on_axis == pytest.approx(720.0, abs=1.0)


def test_a_view_that_rises_off_an_object_never_grasped_is_not_taken(fakes):
    """The tracked centre of a mortar's bowl rode up on the pestle grinding in it: a view of a point
    of an object the gripper never closed on, more than unheld_rise_m over its first grounding, is
    of something else. Along the table (a push) it is taken; once the object was grasped, too."""
    env, prims = _primitives(fakes, "grind_in_mortar", "mortar/bowl", unheld_rise_m=0.03)
    true = env.scene.points["mortar/bowl"].copy()
    env.scene.ee = true + [0.0, 0.0, 0.3]
    assert prims.get_constraint("mortar/bowl") == pytest.approx(true)
    env.scene.bias["mortar/bowl"] = np.array([0.06, 0.0, 0.057])
    assert prims.get_constraint("mortar/bowl") == pytest.approx(true)
    env.scene.bias["mortar/bowl"] = np.array([0.06, 0.0, 0.005])          # pushed 6 cm along the table
    assert prims.get_constraint("mortar/bowl") == pytest.approx(true + [0.06, 0.0, 0.005])
    prims.handled.add("mortar")                                             # grasped: it may be lifted
    env.scene.bias["mortar/bowl"] = np.array([0.06, 0.0, 0.057])
    assert prims.get_constraint("mortar/bowl") == pytest.approx(true + [0.06, 0.0, 0.057])
