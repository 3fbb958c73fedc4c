"""place: pick the object, carry its anchor above the destination's support, lower it onto it,
release and retreat."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder, SubtaskSpec, _v
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


@register("place")
def place(b: Builder, intent: Intent) -> None:
    p = b.p
    info = OBJECTS[intent.obj]
    name = intent.obj.replace("_", " ")
    grasp = intent.grasp or info.grasp
    grip = b.pick(intent.obj, grasp, along=b.along_of(intent.obj, grasp))
    dinfo = OBJECTS[intent.dst]
    tref = intent.target_part or dinfo.support or dinfo.opening or PartRef()
    target = b.ref(intent.dst, tref)
    anchor = b.ref(intent.obj, PartRef()) if grasp != PartRef() else grip
    dname = tref.describe(intent.dst)
    # nominal height of the anchor above the target: its height above the table when it rested there
    b.add(SubtaskSpec(
        f"move the {name} above {dname}", "move", f"ret_val = {b._held(grip)}",
        f"q = get_constraint('{anchor}')\nt = get_constraint('{target}')\n"
        f"h = get_constraint_init('{anchor}')[2] - table_height() + {_v(p.place_clearance_m)}\n"
        f"ret_val = horizontal_distance(q, t) < {_v(1.5 * p.pos_tol_m)} and q[2] - t[2] > h + {_v(0.5 * p.approach_m)}",
        cost=f"h = get_constraint_init('{anchor}')[2] - table_height() + {_v(p.place_clearance_m)}\n"
             f"goal = get_constraint('{target}') + np.array([0.0, 0.0, h + {_v(p.approach_m)}])\n"
             f"ee_goal = goal + (get_ee_pos() - get_constraint('{anchor}'))\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal) + {_v(p.quat_w)} * orientation_cost(grasp_ee_quat())",
        timeout_s=p.move_timeout_s, constraints=[grip, anchor, target]))
    b.add(SubtaskSpec(
        f"lower the {name} onto {dname}", "move", f"ret_val = {b._held(grip)}",
        f"q = get_constraint('{anchor}')\nt = get_constraint('{target}')\n"
        f"h = get_constraint_init('{anchor}')[2] - table_height() + {_v(p.place_clearance_m)}\n"
        f"{b.stall_code()}"
        f"ret_val = horizontal_distance(q, t) < {_v(2 * p.pos_tol_m)} and (q[2] - t[2] < h or stalled)",
        cost=f"h = get_constraint_init('{anchor}')[2] - table_height() + {_v(p.place_clearance_m)}\n"
             f"goal = get_constraint('{target}') + np.array([0.0, 0.0, h - {_v(p.place_press_m)}])\n"
             f"ee_goal = goal + (get_ee_pos() - get_constraint('{anchor}'))\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal) + {_v(p.quat_w)} * orientation_cost(grasp_ee_quat())",
        timeout_s=p.move_timeout_s, constraints=[grip, anchor, target]))
    b.release_and_retreat(intent.obj)
    # upright from the grip point: refined, it holds still; a part centroid moved 3-4 cm with the view
    b.goal_on([grip], anchor, target)
