"""hold: carry a tool's working end just above a target and keep it there."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import DOWN, Builder, SubtaskSpec, _v
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


@register("hold")
def hold(b: Builder, intent: Intent) -> None:
    p = b.p
    info = OBJECTS[intent.obj]
    name = intent.obj.replace("_", " ")
    grasp = intent.grasp or info.grasp
    dinfo = OBJECTS[intent.dst]
    grip = b.pick(intent.obj, grasp, along=b.along_of(intent.obj, grasp))
    end = b.ref(intent.obj, info.tool_end or PartRef())
    tref = intent.target_part or dinfo.opening or PartRef()
    target = b.ref(intent.dst, tref)
    dname = tref.describe(intent.dst)
    b.point_down(intent.obj, grip, end)
    b.carry(f"move the {name} above {dname}", grip, end, target, p.hold_above_m, 2 * p.pos_tol_m,
            (p.hold_above_min_m, p.hold_above_max_m),
            keep_down=True)
    b.add(SubtaskSpec(
        f"hold {info.tool_end.describe(intent.obj) if info.tool_end else 'it'} just above {dname}", "move",
        f"ret_val = {b._held(grip)}",
        f"q = get_constraint('{end}')\nt = get_constraint('{target}')\n"
        f"ok = horizontal_distance(q, t) < {_v(p.pos_tol_m)} and {_v(p.hover_min_m)} < q[2] - t[2] < {_v(p.hover_max_m)}\n"
        f"ret_val = holds_for('over', ok) > {_v(p.hover_s)}",
        cost=f"goal = get_constraint('{target}') + np.array([0.0, 0.0, {_v(p.hover_m)}])\n"
             f"ee_goal = goal + (get_ee_pos() - get_constraint('{end}'))\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal)\n"
             f"u = point_in_ee_frame(get_constraint('{end}'))\n"
             f"if np.linalg.norm(u) > {_v(p.tool_end_min_m)}:\n"
             f"    ret_val = ret_val + {_v(p.axis_w)} * axis_cost(u, {DOWN})",
        timeout_s=p.move_timeout_s + p.hover_s, constraints=[grip, end, target]))
