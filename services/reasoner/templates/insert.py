"""insert: pick the object, turn a tool's working end down, carry it above the destination's
opening, lower it in, release and retreat."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


@register("insert")
def insert(b: Builder, intent: Intent) -> None:
    p = b.p
    info = OBJECTS[intent.obj]
    name = intent.obj.replace("_", " ")
    grasp = intent.grasp or info.grasp
    grip = b.pick(intent.obj, grasp, along=b.along_of(intent.obj, grasp))
    dinfo = OBJECTS[intent.dst]
    tref = intent.target_part or dinfo.opening
    target = b.ref(intent.dst, tref)
    end = b.ref(intent.obj, info.tool_end) if info.tool_end else (
        b.ref(intent.obj, PartRef()) if grasp != PartRef() else grip)
    if info.tool_end:
        b.point_down(intent.obj, grip, end)
    dname = tref.describe(intent.dst)
    b.carry(f"move the {name} above {dname}", grip, end, target, p.insert_above_m, p.pos_tol_m,
            (0.5 * p.insert_above_m, 1.8 * p.insert_above_m), keep_down=bool(info.tool_end), axis=True)
    b.lower_into(f"lower the {name} into {dname}", grip, end, target, p.insert_depth_m,
                 keep_down=bool(info.tool_end), axis=True)
    b.release_and_retreat(intent.obj)
    b.goal_standing_in(grip, target, end)
