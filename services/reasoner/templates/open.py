"""open: grasp the drawer's handle from above and pull it along the front's normal."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder, SubtaskSpec, _v
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


@register("open")
def open_drawer(b: Builder, intent: Intent) -> None:
    p = b.p
    info = OBJECTS[intent.obj]
    # The drawer opens along its front's normal (a plane fitted to the front's depth points,
    # horizontal part; measured within 2 deg on the simulator's cabinet, seeds 0-4), wherever
    # the cabinet faces. The handle is grasped from above, the fingers closing parallel to the
    # front (the hand's long side along it, clear of the cabinet's top), and pulled along it,
    # counted from where the handle was when grasped (a cabinet pushed before the grasp moved it
    # from its grounding).
    handle = intent.grasp or info.grasp
    front = b.ref("drawer", PartRef("front"))
    setup = (f"d = get_constraint_normal('{front}')\n"
             "d = np.array([d[0], d[1], 0.0])\nd = d / np.linalg.norm(d)\n")
    cid = b.pick("drawer", handle, lift=0.0, across=setup + "a = d\n", also=(front,))
    b.subtasks.pop()          # no lift: pull instead
    for c in b.constraints.values():
        c.subtasks = [i for i in c.subtasks if i < len(b.subtasks)]
    b.add(SubtaskSpec(
        "pull the drawer open", "move", f"ret_val = {b._held(cid)}",
        f"{setup}pulled = np.dot(get_constraint('{cid}') - get_constraint_grasped('{cid}'), d)\n"
        f"{b.stall_code()}"
        f"ret_val = pulled > {_v(0.8 * p.pull_m)} or (stalled and pulled > {_v(0.7 * p.pull_m)})",
        cost=f"{setup}goal = get_constraint_grasped('{cid}') + {_v(p.pull_m)} * d\n"
             f"ee_goal = goal + (get_ee_pos() - get_constraint('{cid}'))\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal) + {_v(p.quat_w)} * orientation_cost(grasp_ee_quat())",
        timeout_s=p.move_timeout_s, constraints=[cid, front]))
    b.open_gripper(" to release the handle")
    # up, off the top of the bar (the far end of the pull is near the arm's reach: not outwards)
    b.add(SubtaskSpec(
        "move the gripper up off the handle", "move", "ret_val = True",
        f"ret_val = compute_pos_diff(get_ee_pos(), start_ee_pos() + np.array([0.0, 0.0, {_v(p.approach_m)}]), "
        f"{_v(2 * p.pos_tol_m)})",
        cost=f"ret_val = {_v(p.reach_w)} * reach_cost(start_ee_pos() + np.array([0.0, 0.0, {_v(p.approach_m)}])) + "
             f"{_v(p.quat_w)} * orientation_cost(start_ee_quat())",
        timeout_s=p.move_timeout_s))
    # the end state: the handle, seen again, lies out along the front's normal from where it was grasped
    b.goal = (f"{setup}pulled = np.dot(get_constraint('{cid}') - get_constraint_grasped('{cid}'), d)\n"
              f"ret_val = pulled > {_v(p.goal_open_fraction * p.pull_m)}")
