"""pour: hold a container around its rim, carry its lip over the target's opening and tilt it."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder, SubtaskSpec, _v
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS, PartRef


@register("pour")
def pour(b: Builder, intent: Intent) -> None:
    p = b.p
    info = OBJECTS[intent.obj]
    name = intent.obj.replace("_", " ")
    # Held from above around its rim (the rim's centre is the container's axis), the fingers
    # closing along the tilt axis; carried so that its lip (the rim point towards the target) is
    # over the target's opening; tilted towards the target while the lip comes down to it, as a
    # person pours (the scripted expert's schedule: the lip 11 cm over the opening upright, 1.2 cm
    # at 90 deg and beyond). The container's radius is the horizontal distance from its rim's
    # centre to its visible side (the body label's point).
    dinfo = OBJECTS[intent.dst]
    mouth_ref = info.opening or PartRef()
    target_ref = intent.target_part or dinfo.opening or PartRef()
    mouth = b.ref(intent.obj, mouth_ref)
    side = b.ref(intent.obj, PartRef())
    target = b.ref(intent.dst, target_ref)
    towards = (f"d = get_constraint_init('{target}') - get_constraint_init('{mouth}')\n"
               "d = np.array([d[0], d[1], 0.0])\nd = d / np.linalg.norm(d)\n")
    radius = (f"r = horizontal_distance(get_constraint_init('{mouth}'), get_constraint_init('{side}'))\n"
              f"r = min(max(r, {_v(p.container_radius_min_m)}), {_v(p.container_radius_max_m)})\n")
    grip = b.pick(intent.obj, mouth_ref, across=towards + "a = d\n", also=(target,),
                  below=p.rim_grasp_m)
    dname = target_ref.describe(intent.dst)
    z = "np.array([0.0, 0.0, 1.0])"
    b.add(SubtaskSpec(
        f"move the {name} above {dname}", "move", f"ret_val = {b._held(grip)}",
        f"{towards}{radius}lip = get_constraint('{mouth}') + r * d\nt = get_constraint('{target}')\n"
        f"ret_val = horizontal_distance(lip, t) < {_v(1.5 * p.pos_tol_m)} and {_v(p.pour_lip_min_m)} < lip[2] - t[2] < {_v(p.pour_lip_max_m)}",
        # over the target from above: carried diagonally, the beaker's bottom (5.5 cm under the hand)
        # swept the flask's neck and the hand pushed the flask 10 cm (tuning seeds 100, 103)
        cost=f"{towards}{radius}goal = get_constraint('{target}') + {_v(p.pour_lip_m)} * {z} - (r + {_v(p.pour_short_m)}) * d\n"
             f"ee_goal = goal + (get_ee_pos() - get_constraint('{mouth}'))\n"
             f"if horizontal_distance(get_constraint('{mouth}') + r * d, goal) > {_v(p.pour_over_m)}:\n"
             f"    ee_goal = np.array([ee_goal[0], ee_goal[1], max(ee_goal[2] + {_v(p.pour_transit_m)}, get_ee_pos()[2])])\n"
             f"ret_val = {_v(p.reach_w)} * reach_cost(ee_goal) + {_v(p.quat_w)} * orientation_cost(grasp_ee_quat())",
        timeout_s=p.move_timeout_s, constraints=[grip, side, target]))
    up = "up = vector_in_ee_frame([0.0, 0.0, 1.0], grasp_ee_quat())\n"
    b.add(SubtaskSpec(
        f"tilt the {name} to pour into the {intent.dst.replace('_', ' ')}", "move",
        f"ret_val = {b._held(grip)}",
        f"{up}cur = vector_angle(ee_vector_in_world(up), [0.0, 0.0, 1.0])\n"
        f"ret_val = holds_for('tilted', cur > {_v(p.tilt_deg - p.tilt_done_margin_deg)}) > {_v(p.pour_s)}",
        # the tilt goes on only while the lip is where the current tilt wants it (a lagging
        # arm spilled a time-driven pour beside the flask: 0-10 of 30 particles in, measured)
        cost=f"{towards}{radius}{up}"
             f"now = np.radians(max({_v(p.tilt_min_deg)}, vector_angle(ee_vector_in_world(up), {z})))\n"
             f"lip = get_constraint('{mouth}') + r * (np.cos(now) * d - np.sin(now) * {z})\n"
             f"h = max({_v(p.pour_lip_low_m)}, {_v(p.pour_lip_m)} - {_v(p.pour_lip_drop_m)} * now / np.radians(90.0))\n"
             f"on_track = np.linalg.norm(lip - (get_constraint('{target}') - {_v(p.pour_short_m)} * d + h * {z})) < "
             f"{_v(p.pour_track_m)}\n"
             f"th = min(np.radians({_v(p.tilt_deg)}), now + np.radians({_v(p.tilt_step_deg)} if on_track else "
             f"{_v(p.tilt_creep_deg)}))\n"
             f"axis = np.cos(th) * {z} + np.sin(th) * d\n"
             f"lipdir = np.cos(th) * d - np.sin(th) * {z}\n"
             f"h = max({_v(p.pour_lip_low_m)}, {_v(p.pour_lip_m)} - {_v(p.pour_lip_drop_m)} * th / np.radians(90.0))\n"
             f"lip_goal = get_constraint('{target}') - {_v(p.pour_short_m)} * d + h * {z}\n"
             f"ee_goal = lip_goal - r * lipdir + (get_ee_pos() - get_constraint('{mouth}'))\n"
             f"ret_val = {_v(p.pour_reach_w)} * reach_cost(ee_goal) + {_v(p.tilt_w)} * axis_cost(up, axis)",
        timeout_s=p.move_timeout_s + p.pour_s, constraints=[grip, side, target]))
    b.add(SubtaskSpec(
        f"turn the {name} upright again", "move", f"ret_val = {b._held(grip)}",
        f"ret_val = compute_orientation_diff(get_ee_quat(), grasp_ee_quat(), {_v(p.upright_tol_rad)})",
        cost=f"ret_val = {_v(p.reach_w)} * reach_cost(start_ee_pos() + np.array([0.0, 0.0, {_v(p.upright_lift_m)}])) + "
             f"{_v(p.quat_w)} * orientation_cost(grasp_ee_quat())",
        timeout_s=p.move_timeout_s, constraints=[grip]))
