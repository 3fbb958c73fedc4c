"""Household objects: mug, plate, pen, pen holder, cabinet with drawer, toaster, vase.

All generators build the object at real size (scale 1); the registry scales
the result. Sizes are those of common real objects (given per function).
"""

from __future__ import annotations

import numpy as np

from . import geometry as g
from .common import lying_pose, make_part
from .model import Asset, Cavity, JointSpec, Region


def mug() -> Asset:
    """Ceramic mug with a D-shaped handle on +x: outer diameter 82 mm,
    height 95 mm, 4 mm wall, 7 mm bottom (about 330 ml, ~0.33 kg)."""
    R, h, t, tb = 0.041, 0.095, 0.004, 0.007
    outer_v = [(0, 0), (R - 0.003, 0), (R, 0.003), (R, h)]
    inner = [(0, tb), (R - t, tb), (R - t, h)]
    body_vis = g.revolved_shell(outer_v, inner, 72)
    body_col = g.revolved_pieces([(0, 0), (R, 0), (R, h)], inner, 24)
    cx, cz, ax, az = R - 0.002, 0.05, 0.032, 0.028
    path = g.arc((cx, 0, cz), ax, az, np.pi / 2, -np.pi / 2, 13)
    handle_vis, handle_col = g.sweep(path, half_n=0.0045, half_b=0.007, sides=16)
    parts = [make_part("body", body_vis, body_col, "ceramic_mug"),
             make_part("handle", handle_vis, handle_col, "ceramic_mug")]
    regions = [
        Region("mug_handle", "box", (cx + ax, 0, cz), extents=(0.0045, 0.007, 0.016), part="handle"),
        Region("mug_opening", "disc", (0, 0, h), radius=R - t, part="body"),
        Region("mug_body", "box", (0, 0, h / 2), extents=(R, R, h / 2), part="body"),
        Region("mug_bottom", "disc", (0, 0, 0), radius=R - 0.003, axes=np.diag([1.0, -1.0, -1.0]),
               part="body"),
    ]
    return Asset("mug", parts, regions=regions, cavities=[Cavity("mug", inner)],
                 category="household", description="ceramic mug, 82 mm x 95 mm, handle on +x")


def plate() -> Asset:
    """Porcelain plate, 200 mm diameter, 6 mm thick centre, rim up to 21 mm."""
    outer = [(0, 0), (0.072, 0), (0.100, 0.018)]
    inner = [(0, 0.006), (0.070, 0.006), (0.0985, 0.021)]
    vis = g.revolved_shell(outer, inner, 96)
    col = g.revolved_pieces(outer, inner, 32)
    parts = [make_part("plate", vis, col, "ceramic_plate")]
    regions = [
        Region("plate_top", "disc", (0, 0, 0.006), radius=0.068, part="plate"),
        Region("plate_rim", "box", (0, 0, 0.0135), extents=(0.1, 0.1, 0.0075), part="plate"),
    ]
    return Asset("plate", parts, regions=regions, category="household",
                 description="porcelain plate, 200 mm diameter")


def pen() -> Asset:
    """Ballpoint pen, 142 mm long, hexagonal 7.3 mm barrel (does not roll),
    tip at z = 0 (upright frame), back end at z = 0.142."""
    rc = 0.0042  # hexagon circumradius
    hexa = g.ngon(rc, 6, phase=np.pi / 6)
    z_tip, z_top, L = 0.016, 0.136, 0.142
    barrel_col = [g.prism(hexa, z_tip, z_top), g.cylinder_piece(0.0028, z_top - 0.001, L, 12)]
    barrel_vis = g.union([g.prism(hexa, z_tip, z_top),
                          g.revolve_solid([(0, z_top - 0.001), (0.0028, z_top - 0.001),
                                           (0.0028, L - 0.001), (0.0018, L), (0, L)], 24)])
    tip_prof = [(0, 0), (0.0007, 0), (0.0034, z_tip + 0.001), (0, z_tip + 0.001)]
    tip_vis = g.revolve_solid(tip_prof, 24)
    tip_col = g.solid_revolved_pieces(tip_prof, 12)
    parts = [make_part("barrel", barrel_vis, barrel_col, "pen_plastic"),
             make_part("tip", tip_vis, tip_col, "pen_tip")]
    regions = [
        Region("pen_tip", "point", (0, 0, 0), part="tip"),
        Region("pen_end", "box", (0, 0, 0.0085), extents=(0.0034, 0.0034, 0.0085), part="tip"),
        Region("pen_back_end", "box", (0, 0, L - 0.01), extents=(0.0036, 0.0036, 0.01), part="barrel"),
        Region("pen_body", "box", (0, 0, L / 2), extents=(rc, rc, L / 2), part="barrel"),
    ]
    a = Asset("pen", parts, regions=regions, category="household",
              description="ballpoint pen, 142 mm, hex barrel; 'pen_end' is the writing end (z=0)")
    a.rest_poses["lying"] = lying_pose(parts)
    return a


def pen_holder() -> Asset:
    """Plastic pen holder cup, 74 mm diameter, 100 mm tall, 3 mm wall."""
    R, h, t, tb = 0.037, 0.100, 0.003, 0.006
    inner = [(0, tb), (R - t, tb), (R - t, h)]
    vis = g.revolved_shell([(0, 0), (R, 0), (R, h)], inner, 72)
    col = g.revolved_pieces([(0, 0), (R, 0), (R, h)], inner, 24)
    parts = [make_part("holder", vis, col, "holder_plastic")]
    regions = [
        Region("holder_opening", "disc", (0, 0, h), radius=R - t, part="holder"),
        Region("holder_body", "box", (0, 0, h / 2), extents=(R, R, h / 2), part="holder"),
    ]
    return Asset("pen_holder", parts, regions=regions, cavities=[Cavity("holder", inner)],
                 category="household", description="pen holder cup, 74 x 100 mm")


def cabinet() -> Asset:
    """Small wooden cabinet, 340 (x, depth) x 400 (y) x 300 (z) mm, one
    drawer in the upper half opening towards +x on a prismatic joint
    (``drawer_joint``, 0 = closed, travel 0.24 m) with a steel bar handle."""
    D, W, H, t = 0.34, 0.40, 0.30, 0.015
    z_div, gap = 0.15, 0.002
    x_front, x_back = D / 2, -D / 2
    # body: lower closed block, top slab, two sides, back
    bay_lo = np.array([x_back + t, -W / 2 + t, z_div])
    bay_hi = np.array([x_front + 0.01, W / 2 - t, H - t])
    body_vis = g.difference(g.box_between([x_back, -W / 2, 0], [x_front, W / 2, H]),
                            [g.box_between(bay_lo, bay_hi)])
    body_col = [
        g.box_between([x_back, -W / 2, 0], [x_front, W / 2, z_div]),
        g.box_between([x_back, -W / 2, H - t], [x_front, W / 2, H]),
        g.box_between([x_back, -W / 2, z_div], [x_front, -W / 2 + t, H - t]),
        g.box_between([x_back, W / 2 - t, z_div], [x_front, W / 2, H - t]),
        g.box_between([x_back, -W / 2 + t, z_div], [x_back + t, W / 2 - t, H - t]),
    ]
    # drawer: front panel flush with the body, box behind it (open on top)
    tf, ts, tbot = 0.018, 0.010, 0.008
    y0, y1 = -W / 2 + t + gap, W / 2 - t - gap
    z0, z1 = z_div + gap, H - t - gap
    xb = x_back + t + gap
    dz1 = z1 - 0.02
    drawer_boxes = [
        g.box_between([x_front - tf, y0, z0], [x_front, y1, z1]),            # front
        g.box_between([xb, y0, z0], [x_front - tf, y1, z0 + tbot]),          # bottom
        g.box_between([xb, y0, z0 + tbot], [x_front - tf, y0 + ts, dz1]),    # side -y
        g.box_between([xb, y1 - ts, z0 + tbot], [x_front - tf, y1, dz1]),    # side +y
        g.box_between([xb, y0 + ts, z0 + tbot], [xb + ts, y1 - ts, dz1]),    # back
    ]
    drawer_vis = g.union([b.copy() for b in drawer_boxes])
    zc = (z0 + z1) / 2
    bar_r, bar_x, bar_half = 0.006, x_front + 0.03, 0.065
    Ry = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])  # z -> y
    bar = g.cylinder_piece(bar_r, -bar_half, bar_half, 16)
    bar.apply_transform(Ry)
    bar.apply_translation([bar_x, 0, zc])
    posts = [g.box_between([x_front - 0.002, y - 0.005, zc - 0.005], [bar_x, y + 0.005, zc + 0.005])
             for y in (-0.05, 0.05)]
    handle_vis = g.union([bar.copy(), *[p.copy() for p in posts]])
    handle_col = [bar, *[g.box_between([x_front + 0.0005, y - 0.005, zc - 0.005],
                                       [bar_x, y + 0.005, zc + 0.005]) for y in (-0.05, 0.05)]]
    travel = 0.24
    parts = [make_part("body", body_vis, body_col, "wood", mass=9.0),
             make_part("drawer", drawer_vis, drawer_boxes, "wood"),
             make_part("drawer_handle", handle_vis, handle_col, "brushed_steel", link="drawer")]
    parts[1].link = "drawer"
    joints = [JointSpec("drawer_joint", "prismatic", "base", "drawer", (1, 0, 0), (0, 0, 0),
                        (0.0, travel), friction=0.5, damping=2.0)]
    inner_lo = np.array([xb + ts, y0 + ts, z0 + tbot])
    inner_hi = np.array([x_front - tf, y1 - ts, dz1])
    regions = [
        Region("drawer_handle", "box", (bar_x, 0, zc), link="drawer",
               extents=(bar_r, 0.04, bar_r), part="drawer_handle"),
        Region("drawer_front", "box", (x_front - tf / 2, 0, zc), link="drawer",
               extents=(tf / 2, (y1 - y0) / 2, (z1 - z0) / 2), part="drawer"),
        Region("drawer_interior", "box", (inner_lo + inner_hi) / 2, link="drawer",
               extents=(inner_hi - inner_lo) / 2, part="drawer"),
        Region("cabinet_top", "box", (0, 0, H), extents=(D / 2, W / 2, 0.0), part="body"),
    ]
    return Asset("cabinet", parts, joints=joints, regions=regions, category="household",
                 fixed_base=True,
                 description="wooden cabinet 340x400x300 mm, drawer opens along +x (0.24 m)")


def toaster() -> Asset:
    """Two-slot toaster, 160 (x) x 270 (y) x 190 (z) mm, steel shell (1.8 kg),
    black lever on the +x face sliding down on a prismatic joint
    (``lever_joint``, axis -z, 0 = up, travel 0.07 m)."""
    D, W, H = 0.16, 0.27, 0.19
    slot_w, slot_l, slot_d = 0.034, 0.14, 0.13
    slot_xc = (-0.03, 0.03)
    xs = [(c - slot_w / 2, c + slot_w / 2) for c in slot_xc]
    ys = (-slot_l / 2, slot_l / 2)
    zb = H - slot_d
    shell = g.box_between([-D / 2, -W / 2, 0], [D / 2, W / 2, H])
    slots = [g.box_between([x0, ys[0], zb], [x1, ys[1], H + 0.01]) for x0, x1 in xs]
    # vertical groove for the lever stem on the +x face
    lever_y = 0.0
    groove = g.box_between([D / 2 - 0.006, lever_y - 0.004, 0.05], [D / 2 + 0.01, lever_y + 0.004, H - 0.02])
    body_vis = g.difference(shell, [*slots, groove])
    body_col = [
        g.box_between([-D / 2, -W / 2, 0], [D / 2, W / 2, zb]),                       # lower block
        g.box_between([-D / 2, -W / 2, zb], [xs[0][0], W / 2, H]),                   # back wall
        g.box_between([xs[0][1], -W / 2, zb], [xs[1][0], W / 2, H]),                 # middle
        g.box_between([xs[1][1], -W / 2, zb], [D / 2, W / 2, H]),                    # front wall
        g.box_between([xs[0][0], -W / 2, zb], [xs[0][1], ys[0], H]),                 # slot ends
        g.box_between([xs[0][0], ys[1], zb], [xs[0][1], W / 2, H]),
        g.box_between([xs[1][0], -W / 2, zb], [xs[1][1], ys[0], H]),
        g.box_between([xs[1][0], ys[1], zb], [xs[1][1], W / 2, H]),
    ]
    # lever: paddle + stem (the stem's collision stops 1 mm off the face)
    z_top = H - 0.03
    px0, px1 = D / 2 + 0.012, D / 2 + 0.032
    paddle = g.box_between([px0, lever_y - 0.022, z_top - 0.012], [px1, lever_y + 0.022, z_top])
    stem_vis = g.box_between([D / 2 - 0.005, lever_y - 0.003, z_top - 0.010], [px0 + 0.001, lever_y + 0.003, z_top - 0.002])
    stem_col = g.box_between([D / 2 + 0.001, lever_y - 0.003, z_top - 0.010], [px0, lever_y + 0.003, z_top - 0.002])
    lever_vis = g.union([paddle.copy(), stem_vis])
    knob_z = 0.04
    knob = g.cylinder_piece(0.012, 0, 0.014, 20)
    Rx = np.array([[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1.0]])  # z -> x
    knob.apply_transform(Rx)
    knob.apply_translation([D / 2, 0.07, knob_z])
    parts = [make_part("body", body_vis, body_col, "toaster_steel", mass=1.8),
             make_part("lever", lever_vis, [paddle, stem_col], "black_plastic", link="lever"),
             make_part("knob", knob.copy(), [knob], "black_plastic")]
    travel = 0.07
    joints = [JointSpec("lever_joint", "prismatic", "base", "lever", (0, 0, -1), (0, 0, 0),
                        (0.0, travel), friction=0.2, damping=1.0)]
    pxc = (px0 + px1) / 2
    regions = [
        Region("lever_top", "box", (pxc, lever_y, z_top - 0.003), link="lever",
               extents=((px1 - px0) / 2, 0.022, 0.003), part="lever"),
        Region("lever", "box", (pxc, lever_y, z_top - 0.006), link="lever",
               extents=((px1 - px0) / 2, 0.022, 0.006), part="lever"),
        *[Region(f"toaster_slot_{i}", "box", ((x0 + x1) / 2, 0, H - slot_d / 2), part="body",
                 extents=(slot_w / 2, slot_l / 2, slot_d / 2)) for i, (x0, x1) in enumerate(xs)],
    ]
    return Asset("toaster", parts, joints=joints, regions=regions, category="household",
                 description="two-slot toaster 160x270x190 mm, lever on +x, pushes down 70 mm")


def _vase_outer(n: int) -> np.ndarray:
    ctrl = [(0.036, 0.0), (0.050, 0.03), (0.056, 0.07), (0.044, 0.12), (0.024, 0.160),
            (0.021, 0.180), (0.029, 0.205)]
    return g.smooth_profile(ctrl, n)


def vase() -> Asset:
    """Glazed ceramic vase, 205 mm tall, belly 112 mm, neck 42 mm at z~0.175,
    lip 58 mm; 5 mm wall, 8 mm bottom."""
    t, tb = 0.005, 0.008

    def profiles(n):
        side = _vase_outer(n)
        outer = np.vstack([[0, 0], side])
        inner_side = side.copy()
        inner_side[:, 0] -= t
        inner_side[:, 1] = np.maximum(inner_side[:, 1], tb)
        inner = np.vstack([[0, tb], inner_side])
        return outer, inner

    ov, iv = profiles(40)
    vis = g.revolved_shell(ov, iv, 72)
    oc, ic = profiles(7)
    col = g.revolved_pieces(oc, ic, 16)
    prof = _vase_outer(200)
    neck_i = 100 + int(np.argmin(prof[100:, 0]))
    z_neck, r_neck = prof[neck_i, 1], prof[neck_i, 0]
    parts = [make_part("vase", vis, col, "ceramic_vase")]
    regions = [
        Region("vase_neck", "box", (0, 0, z_neck), extents=(r_neck, r_neck, 0.015), part="vase"),
        Region("vase_opening", "disc", (0, 0, prof[-1, 1]), radius=prof[-1, 0] - t, part="vase"),
        Region("vase_body", "box", (0, 0, 0.07), extents=(0.056, 0.056, 0.05), part="vase"),
    ]
    return Asset("vase", parts, regions=regions, cavities=[Cavity("vase", ic)],
                 category="household", description="ceramic vase 205 mm, narrow neck at ~175 mm")
