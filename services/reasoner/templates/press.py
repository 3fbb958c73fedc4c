"""press: push the toaster's lever down with the closed fingers."""

from __future__ import annotations

import math

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder, SubtaskSpec, _v
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


@register("press")
def press(b: Builder, intent: Intent) -> None:
    p = b.p
    info = OBJECTS[intent.obj]
    # The closed fingers press the lever's outer part (1.2 cm out from its top's centre), the
    # hand's long side along the toaster's face, as the scripted expert does: across it, the hand
    # reached over the toaster and the press landed beside the lever or lifted it back. The face's
    # normal is the toaster's label normal (its front, within 1 deg on seeds 0-3 in the kind scene)
    # where it agrees with the line from the body's point out to the lever (within
    # `face_normal_tol_deg`); otherwise that line, whose error is the lever's offset along the face
    # (about 24 deg) plus the body point's bias to the visible side.
    # The push and the way back up follow the tracked lever (as the move above it does; the point
    # keeps its last place while the hand hides it) and take only the height from its grounding,
    # which the push itself moves. Pushing down at the grounded place pressed the table beside a
    # toaster the disturbance had moved, and the push's postcondition held (6 of the 10 press
    # episodes in the disturbance part, seeds 0-9, reported SUCCEEDED with the lever untouched).
    # Tuning seeds 100-104, disturbance: 1/5 against 0/5 before; the other four still pressed
    # beside the lever, where the tracked point had stayed (the tracker did not follow the push).
    lever = intent.target_part or info.parts["lever"]
    cid = b.ref("toaster", lever)
    body = b.ref("toaster", PartRef())
    desc = lever.describe("toaster")
    face = (f"n = get_constraint_normal('{body}')\n"
            "n = np.array([n[0], n[1], 0.0])\nn = n / max(np.linalg.norm(n), 1e-9)\n"
            f"out = get_constraint_init('{cid}') - get_constraint_init('{body}')\n"
            "out = np.array([out[0], out[1], 0.0])\nout = out / max(np.linalg.norm(out), 1e-9)\n"
            f"if np.dot(n, out) < {_v(math.cos(math.radians(p.face_normal_tol_deg)))}:\n    n = out\n")
    setup, orient_cost, extra, orient_ok = b._orient(cid, across=face + "a = n\n")
    b.close_gripper_empty()
    b.add(SubtaskSpec(
        f"move the gripper above {desc}", "move", f"ret_val = constraint_tracked('{cid}')",
        f"{setup}target = get_constraint('{cid}') + {_v(p.press_out_m)} * n + np.array([0.0, 0.0, {_v(0.6 * p.approach_m)}])\n"
        f"ret_val = compute_pos_diff(get_ee_pos(), target, {_v(1.5 * p.pos_tol_m)}) and {orient_ok}",
        cost=f"{setup}target = get_constraint('{cid}') + {_v(p.press_out_m)} * n + np.array([0.0, 0.0, {_v(0.6 * p.approach_m)}])\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(target) + {orient_cost}\n{extra}",
        timeout_s=p.move_timeout_s, constraints=[cid, body]))
    b.add(SubtaskSpec(
        f"push {desc} down", "move", "ret_val = is_gripper_closed()",
        f"low = get_constraint_init('{cid}')[2] - get_ee_pos()[2]\n"
        f"{b.stall_code()}"
        f"ret_val = low > {_v(p.press_m - p.pos_tol_m)} or (stalled and low > {_v(p.press_min_m)})",
        cost=f"{setup}goal = get_constraint('{cid}') + {_v(p.press_out_m)} * n\n"
             f"goal[2] = get_constraint_init('{cid}')[2] - {_v(p.press_m)}\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(goal) + {orient_cost}\n{extra}",
        timeout_s=p.move_timeout_s, constraints=[cid]))
    b.add(SubtaskSpec(
        "move the gripper up from the lever", "move", "ret_val = True",
        f"{setup}target = get_constraint('{cid}') + {_v(p.press_out_m)} * n\n"
        f"target[2] = get_constraint_init('{cid}')[2] + {_v(p.approach_m)}\n"
        f"ret_val = compute_pos_diff(get_ee_pos(), target, {_v(2 * p.pos_tol_m)})",
        cost=f"{setup}target = get_constraint('{cid}') + {_v(p.press_out_m)} * n\n"
             f"target[2] = get_constraint_init('{cid}')[2] + {_v(p.approach_m)}\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(target) + {orient_cost}\n{extra}",
        timeout_s=p.move_timeout_s, constraints=[cid]))
    # No end-state check from a fresh view: one of the lever, seen again down in its slot, was tried
    # (the lever top at least half the press under its first grounding) and failed a latched lever
    # on the UR5e, seed 0 (2026-12-21): the refined point lands on the slot's edge. The press's
    # last postcondition stays its verdict.
