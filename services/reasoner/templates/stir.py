"""stir and grind: pick the tool, turn its end down, carry it above the container's opening,
lower it in and circle there (the tool stays in the container)."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


def circle_in(b: Builder, intent: Intent, kind: str) -> None:
    """The stir and grind templates: they differ in depth, radius, sweep and speed. The
    container stays on the table: its opening is taken at the height of its first grounding
    (`Builder._target_point`, resting), so the tool over it cannot lift the goal. The tool's end
    was grounded on the lying tool's top and is carried on its axis (`axis`, as the tube's
    bottom): turned down, a pestle's head point (grounded 1.7 cm over the head's centre) lay 2.5 cm
    to the side of the head (traced, tuning seeds 100 and 101), the head came down on the
    mortar's wall, and circled at 2.2-2.4 cm across, under the check's 2 cm half strokes."""
    p = b.p
    info = OBJECTS[intent.obj]
    name = intent.obj.replace("_", " ")
    grasp = intent.grasp or info.grasp
    dinfo = OBJECTS[intent.dst]
    grip = b.pick(intent.obj, grasp, lift=p.tool_lift_m, along=b.along_of(intent.obj, grasp))
    end = b.ref(intent.obj, info.tool_end or PartRef())
    center = b.ref(intent.dst, dinfo.opening or PartRef())
    dname = (dinfo.opening or PartRef()).describe(intent.dst)
    b.point_down(intent.obj, grip, end)
    b.carry(f"move the end of the {name} above {dname}", grip, end, center, p.circle_above_m, p.pos_tol_m,
            (p.circle_above_min_m, p.circle_above_max_m),
            keep_down=True, resting=True, axis=True)
    # how far the tool's end goes below the opening: a pestle's head point (its lying top
    # surface, now its side) is ~1.6 cm over its bottom; 2 cm below a mortar's rim keeps the head
    # off the floor, where pressing down jammed it against the wall (measured, seed 0)
    depth = p.stir_depth_m if kind == "stir" else p.grind_depth_m
    b.lower_into(f"lower the end of the {name} into the {intent.dst.replace('_', ' ')}", grip, end, center,
                 depth, keep_down=True, resting=True, axis=True)
    if kind == "stir":
        b.circle(f"stir the {intent.dst.replace('_', ' ')} with the {name}", grip, end, center, depth,
                 p.stir_radius_m, p.stir_deg, resting=True, axis=True)
    else:
        b.circle(f"grind in the {intent.dst.replace('_', ' ')} with the {name}", grip, end, center, depth,
                 p.grind_radius_m, p.grind_deg, p.grind_rad_s, resting=True, axis=True)
    # the tool stays in the container at the end: stirring or grinding leaves it there


@register("stir")
def stir(b: Builder, intent: Intent) -> None:
    circle_in(b, intent, "stir")
