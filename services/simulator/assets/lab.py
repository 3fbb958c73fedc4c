"""Chemistry-lab objects: beaker, Erlenmeyer flask, test tube, tube rack,
glass rod, mortar, pestle, magnetic stirrer, dropper.

Built at real size (scale 1); sizes follow common lab ware (given per function).
Glass walls keep their real thickness (1.2-2 mm) in the collision pieces too.
"""

from __future__ import annotations

import numpy as np
import trimesh

from . import geometry as g
from .common import lying_pose, make_part
from .model import Asset, Cavity, Region


SPOUT_DEPTH = 0.004  # how far the rim dips at the spout (m)
SPOUT_HALF_ANGLE_DEG = 15.0


def beaker() -> Asset:
    """250 ml Griffin low-form beaker: 70 mm outer diameter, 95 mm tall,
    2 mm glass wall, 2.5 mm bottom, a pouring spout on +x (the rim dips
    4 mm over +-15 deg and a gutter leads 7 mm out; region ``beaker_spout``)."""
    R, h, t, tb = 0.035, 0.095, 0.002, 0.0025
    segs, half_ang, d, reach = 24, np.deg2rad(SPOUT_HALF_ANGLE_DEG), SPOUT_DEPTH, 0.007
    inner = [(0, tb), (R - t, tb), (R - t, h)]
    shell = g.revolved_shell([(0, 0), (R - 0.002, 0), (R, 0.002), (R, h)], inner, 72)
    col = g.revolved_pieces([(0, 0), (R, 0), (R, h)], inner, segs)
    # the two wall sectors either side of +x end 4 mm lower (the notch)
    for k in (1, segs):  # pieces: [bottom, sector 0 (0..15 deg), ..., sector 23 (345..360 deg)]
        v = col[k].vertices.copy()
        v[:, 2] = np.minimum(v[:, 2], h - d)
        col[k] = g.hull(v)
    yw = R * np.sin(half_ang)  # notch half width at the wall
    x0, x1, y1 = R - t, R + reach, 0.004
    floor = g.prism([(x0, -yw), (x1, -y1), (x1, y1), (x0, yw)], h - d - t, h - d)
    sides = []
    for sgn in (-1, 1):
        sides.append(g.prism([(x0, sgn * yw), (x1, sgn * y1), (x1, sgn * (y1 - t)), (x0, sgn * (yw - t))],
                             h - d - t, h - 0.001))
    notch = g.box_between([(R - t) * np.cos(half_ang) - 0.0005, -yw, h - d], [R + 0.001, yw, h + 0.001])
    vis = g.union([g.difference(shell, [notch]), floor.copy(), *[p.copy() for p in sides]])
    col += [floor, *sides]
    parts = [make_part("beaker", vis, col, "glass")]
    regions = [
        Region("beaker_opening", "disc", (0, 0, h), radius=R - t, part="beaker"),
        Region("beaker_body", "box", (0, 0, h / 2), extents=(R, R, h / 2), part="beaker"),
        Region("beaker_rim", "box", (0, 0, h - 0.005), extents=(R, R, 0.005), part="beaker"),
        Region("beaker_spout", "box", ((x0 + x1) / 2, 0, h - d), extents=((x1 - x0) / 2, 0.004, 0.002),
               part="beaker"),
    ]
    return Asset("beaker", parts, regions=regions, cavities=[Cavity("beaker", inner)],
                 category="lab", description="250 ml glass beaker, 70 x 95 mm, spout on +x")


def erlenmeyer_flask() -> Asset:
    """250 ml Erlenmeyer flask: base 85 mm, height 145 mm, narrow neck 34 mm
    outer diameter from z = 0.106 to the rim; 1.8 mm glass."""
    t = 0.0018
    outer_v = np.array([(0, 0), (0.038, 0), (0.0415, 0.002), (0.0425, 0.006), (0.0425, 0.012),
                        (0.0195, 0.097), (0.0178, 0.102), (0.017, 0.107), (0.017, 0.145)])
    inner_v = g.offset_inward(outer_v, t)
    vis = g.revolved_shell(outer_v, inner_v, 72)
    outer_c = np.array([(0, 0), (0.0425, 0), (0.0425, 0.012), (0.0195, 0.097), (0.017, 0.107),
                        (0.017, 0.145)])
    inner_c = g.offset_inward(outer_c, t)
    col = g.revolved_pieces(outer_c, inner_c, 20)
    r_in = 0.017 - t
    parts = [make_part("flask", vis, col, "glass")]
    regions = [
        Region("flask_opening", "disc", (0, 0, 0.145), radius=r_in, part="flask"),
        Region("flask_neck", "box", (0, 0, 0.126), extents=(0.017, 0.017, 0.019), part="flask"),
        Region("flask_body", "box", (0, 0, 0.05), extents=(0.0425, 0.0425, 0.05), part="flask"),
        Region("flask_bottom", "disc", (0, 0, 0), radius=0.038, axes=np.diag([1.0, -1.0, -1.0]),
               part="flask"),
    ]
    return Asset("erlenmeyer_flask", parts, regions=regions,
                 cavities=[Cavity("flask", inner_c)], category="lab",
                 description="250 ml Erlenmeyer flask, 85 x 145 mm, 34 mm neck")


def test_tube() -> Asset:
    """16 x 150 mm round-bottom test tube, 1.2 mm glass; bottom at z = 0
    (upright it needs support; ``rest_poses['lying']`` lays it down)."""
    R, L, t = 0.008, 0.150, 0.0012

    def outer(n_arc):
        phi = np.linspace(0, np.pi / 2, n_arc)
        arc = np.c_[R * np.sin(phi), R - R * np.cos(phi)]
        return np.vstack([arc, [[R, L]]])

    ov = outer(10)
    iv = g.offset_inward(ov, t)
    vis = g.revolved_shell(ov, iv, 48)
    oc = outer(4)
    ic = g.offset_inward(oc, t)
    col = g.revolved_pieces(oc, ic, 12)
    parts = [make_part("tube", vis, col, "glass")]
    regions = [
        Region("tube_opening", "disc", (0, 0, L), radius=R - t, part="tube"),
        Region("tube_bottom", "point", (0, 0, 0), part="tube"),
        Region("tube_body", "box", (0, 0, L / 2), extents=(R, R, L / 2), part="tube"),
    ]
    a = Asset("test_tube", parts, regions=regions, cavities=[Cavity("tube", ic)], category="lab",
              description="16 x 150 mm glass test tube")
    a.rest_poses["lying"] = lying_pose(parts)
    return a


RACK_HOLES = 6


def test_tube_rack() -> Asset:
    """Polypropylene rack for 16 mm tubes: 6 holes of 21 mm in a row along y
    (30 mm pitch) in a 4 mm top plate at 80 mm, solid bottom plate, two end
    walls; 44 (x) x 196 (y) x 80 (z) mm."""
    n, pitch, hole_r = RACK_HOLES, 0.030, 0.0105
    X, wall = 0.022, 0.008
    yh = pitch * n / 2
    Y = yh + wall
    zt0, zt1, tb = 0.076, 0.080, 0.004
    ys = [-yh + pitch * (i + 0.5) for i in range(n)]
    top = g.box_between([-X, -yh, zt0], [X, yh, zt1])
    holes = [trimesh.creation.cylinder(hole_r, 0.02, sections=48,
                                       transform=trimesh.transformations.translation_matrix([0, y, (zt0 + zt1) / 2]))
             for y in ys]
    top_vis = g.difference(top, holes)
    walls = [g.box_between([-X, -Y, 0], [X, -yh, zt1]), g.box_between([-X, yh, 0], [X, Y, zt1])]
    bottom = g.box_between([-X, -yh, 0], [X, yh, tb])
    vis = g.union([top_vis, *[w.copy() for w in walls], bottom.copy()])
    col = [bottom, *walls]
    for y in ys:
        col += g.plate_with_hole(-X, X, y - pitch / 2, y + pitch / 2, zt0, zt1, (0, y), hole_r, n=8)
    parts = [make_part("rack", vis, col, "rack_plastic")]
    regions = [Region(f"rack_hole_{i}", "disc", (0, y, zt1), radius=hole_r, part="rack")
               for i, y in enumerate(ys)]
    regions.append(Region("rack_top", "box", (0, 0, (zt0 + zt1) / 2), extents=(X, yh, (zt1 - zt0) / 2),
                          part="rack"))
    return Asset("test_tube_rack", parts, regions=regions, category="lab",
                 description="6-hole test tube rack, 21 mm holes at 30 mm pitch, 80 mm tall")


def glass_rod() -> Asset:
    """Glass stirring rod, 200 mm x 6 mm, fire-polished ends; upright frame
    with the stirring end at z = 0. Collision: an octagonal prism (rolls
    less than a cylinder)."""
    L, r = 0.200, 0.003
    prof = [(0, 0), (0.0022, 0.0003), (0.0029, 0.0012), (r, 0.002), (r, L - 0.002),
            (0.0029, L - 0.0012), (0.0022, L - 0.0003), (0, L)]
    vis = g.revolve_solid(prof, 24)
    col = [g.prism(g.ngon(r, 8, phase=np.pi / 8), 0, L)]
    parts = [make_part("rod", vis, col, "glass")]
    regions = [
        Region("rod_end", "box", (0, 0, 0.0075), extents=(r, r, 0.0075), part="rod"),
        Region("rod_tip", "point", (0, 0, 0), part="rod"),
        Region("rod_top_end", "box", (0, 0, L - 0.0075), extents=(r, r, 0.0075), part="rod"),
    ]
    a = Asset("glass_rod", parts, regions=regions, category="lab",
              description="glass stirring rod 200 x 6 mm; 'rod_end' is the z=0 end")
    a.rest_poses["lying"] = lying_pose(parts)
    return a


def mortar() -> Asset:
    """Porcelain mortar: 106 mm outer diameter, 60 mm tall, hemispherical
    bowl of 44 mm radius (88 mm opening, 44 mm deep)."""
    zr, rb = 0.060, 0.044
    zb = zr - rb
    foot = [(0, 0), (0.036, 0)]
    side = np.array([(0.036, 0), (0.040, 0.005), (0.050, 0.030), (0.053, 0.052), (0.053, zr)])

    def inner_pts(phis):
        phis = np.asarray(phis)
        return np.c_[rb * np.sin(phis), zr - rb * np.cos(phis)]

    inner_v = inner_pts(np.linspace(0, np.pi / 2, 24))
    vis = g.revolved_shell(np.vstack([foot[:1], side]), inner_v, 72)
    phis = np.deg2rad([0, 20, 38, 54, 68, 80, 90])
    outer_c = np.vstack([foot, g.resample(side, 6)[1:]])
    col = g.revolved_pieces(outer_c, inner_pts(phis), 16)
    parts = [make_part("mortar", vis, col, "porcelain")]
    regions = [
        # a box inscribed in the lower bowl, where the pestle head grinds
        Region("mortar_bowl", "box", (0, 0, zb + 0.019), extents=(0.016, 0.016, 0.011), part="mortar"),
        Region("mortar_opening", "disc", (0, 0, zr), radius=rb, part="mortar"),
        Region("mortar_bowl_bottom", "point", (0, 0, zb), part="mortar"),
    ]
    return Asset("mortar", parts, regions=regions, cavities=[Cavity("mortar_bowl", inner_pts(phis))],
                 category="lab", description="porcelain mortar 106 x 60 mm, 88 mm bowl")


def pestle() -> Asset:
    """Porcelain pestle, 115 mm long, 27 mm round head at z = 0 (upright
    frame), 17-21 mm handle."""
    Rh = 0.0135
    phi = np.linspace(0, np.deg2rad(100), 10)
    head = np.c_[Rh * np.sin(phi), Rh - Rh * np.cos(phi)]
    rest = [(0.0085, 0.045), (0.0095, 0.08), (0.0105, 0.104), (0.0095, 0.111), (0.006, 0.1145), (0, 0.115)]
    prof = np.vstack([head, rest])
    vis = g.revolve_solid(prof, 48)
    prof_c = [(0, 0), (0.0095, 0.004), (0.0135, 0.0135), (0.0125, 0.02), (0.0085, 0.045),
              (0.0105, 0.104), (0.0075, 0.1135), (0, 0.115)]
    col = g.solid_revolved_pieces(prof_c, 16)
    parts = [make_part("pestle", vis, col, "porcelain")]
    regions = [
        Region("pestle_head", "box", (0, 0, Rh), extents=(Rh, Rh, Rh), part="pestle"),
        Region("pestle_handle", "box", (0, 0, 0.08), extents=(0.0105, 0.0105, 0.035), part="pestle"),
        Region("pestle_tip", "point", (0, 0, 0), part="pestle"),
    ]
    a = Asset("pestle", parts, regions=regions, category="lab",
              description="porcelain pestle 115 mm, head 27 mm at z=0")
    a.rest_poses["lying"] = lying_pose(parts)
    return a


def magnetic_stirrer() -> Asset:
    """Magnetic stirrer: white housing 170 (x) x 160 (y) x 65 (z) mm, round
    aluminium top plate (130 mm, 6 mm) slightly to the back, two black knobs
    on the +x face; 2.2 kg."""
    D, W, H = 0.170, 0.160, 0.065
    housing = g.box_between([-D / 2, -W / 2, 0], [D / 2, W / 2, H])
    pc, pr, pt = (-0.01, 0.0), 0.065, 0.006
    plate_col = g.cylinder_piece(pr, H - 0.001, H + pt, 32, center=pc)
    plate_vis = g.revolve_solid([(0, H - 0.001), (pr, H - 0.001), (pr, H + pt - 0.001),
                                 (pr - 0.001, H + pt), (0, H + pt)], 96)
    plate_vis.apply_translation([*pc, 0])
    Rx = np.array([[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1.0]])  # z -> x
    knobs = []
    for y in (-0.045, 0.045):
        k = g.cylinder_piece(0.011, 0, 0.016, 20)
        k.apply_transform(Rx)
        k.apply_translation([D / 2 - 0.001, y, 0.032])
        knobs.append(k)
    parts = [make_part("housing", housing.copy(), [housing], "stirrer_housing", mass=2.0),
             make_part("top_plate", plate_vis, [plate_col], "stirrer_plate"),
             make_part("knobs", g.union([k.copy() for k in knobs]), knobs, "black_plastic")]
    regions = [
        Region("stirrer_top_plate", "disc", (*pc, H + pt), radius=pr, part="top_plate"),
        Region("stirrer_knobs", "box", (D / 2 + 0.008, 0, 0.032), extents=(0.008, 0.056, 0.011),
               part="knobs"),
    ]
    return Asset("magnetic_stirrer", parts, regions=regions, category="lab",
                 description="magnetic stirrer 170x160x65 mm, 130 mm top plate")


def dropper() -> Asset:
    """Glass dropper (Pasteur type) with a red rubber bulb: 138 mm long, 7 mm
    glass tube tapering to a 1.6 mm tip at z = 0; the glass is modelled
    solid (its 1 mm bore holds no simulated liquid)."""
    glass_prof = [(0, 0), (0.0008, 0), (0.0035, 0.030), (0.0035, 0.100), (0, 0.100)]
    bulb_prof = [(0, 0.094), (0.0048, 0.094), (0.0048, 0.104), (0.0075, 0.110), (0.0082, 0.120),
                 (0.0075, 0.130), (0.0040, 0.1365), (0, 0.138)]
    parts = [make_part("glass", g.revolve_solid(glass_prof, 24), g.solid_revolved_pieces(glass_prof, 12),
                       "glass"),
             make_part("bulb", g.revolve_solid(bulb_prof, 32), g.solid_revolved_pieces(bulb_prof, 12),
                       "rubber_red")]
    regions = [
        Region("dropper_tip", "point", (0, 0, 0), part="glass"),
        Region("dropper_tip_end", "box", (0, 0, 0.0075), extents=(0.0015, 0.0015, 0.0075), part="glass"),
        Region("dropper_bulb", "box", (0, 0, 0.116), extents=(0.0082, 0.0082, 0.022), part="bulb"),
    ]
    a = Asset("dropper", parts, regions=regions, category="lab",
              description="glass dropper 138 mm with rubber bulb, tip at z=0")
    a.rest_poses["lying"] = lying_pose(parts)
    return a
