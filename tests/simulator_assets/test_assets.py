"""Procedural assets: geometry, regions, hollowness, masses, determinism."""

import numpy as np
import pytest
import trimesh

from resem3d.simulator.assets import (Cavity, JointSpec, Region, get_asset, list_assets)
from resem3d.simulator.assets import household, lab
from resem3d.simulator.assets.registry import _GENERATORS

SCALES = (0.5, 1.0, 1.5)
ALL = list_assets()


def inside_convex(mesh, points, eps=0.0):
    """True where points lie inside a convex mesh (all face planes)."""
    p = np.atleast_2d(points)
    n = mesh.face_normals
    d = np.einsum("fk,fk->f", n, mesh.triangles[:, 0])
    return np.all(p @ n.T - d <= eps, axis=1)


def inside_any_piece(asset, points, eps=0.0):
    p = np.atleast_2d(points)
    hit = np.zeros(len(p), bool)
    for part in asset.parts:
        for c in part.collision:
            hit |= inside_convex(c, p, eps)
    return hit


def test_registry_lists_the_suite_objects():
    expected = {"mug", "plate", "pen", "pen_holder", "cabinet", "toaster", "vase", "beaker",
                "erlenmeyer_flask", "test_tube", "test_tube_rack", "glass_rod", "mortar", "pestle",
                "magnetic_stirrer", "dropper"}
    assert set(ALL) == expected
    with pytest.raises(KeyError):
        get_asset("teapot")
    with pytest.raises(ValueError):
        get_asset("mug", scale=0)
    assert get_asset("mug", np.float32(0.5)).scale == 0.5


@pytest.mark.parametrize("name", ALL)
def test_builds_at_all_scales(name):
    ref = get_asset(name)
    assert ref.scale == 1.0
    for s in SCALES:
        a = get_asset(name, s)
        assert a.scale == s
        assert a.parts and all(p.collision for p in a.parts)
        for p in a.parts:
            assert p.visual.is_watertight, (name, p.name)
            assert p.visual.volume > 0, (name, p.name)
            for c in p.collision:
                assert c.is_convex and c.volume > 0, (name, p.name)
                assert len(c.vertices) <= 255, "PhysX convex meshes take at most 255 vertices"
            # collision approximates the visual solid closely
            assert 0.85 < p.volume / p.visual.volume < 1.1, (name, p.name, p.volume / p.visual.volume)
            assert len(p.color) == 4 and all(0 <= x <= 1 for x in p.color)
        b = a.bounds
        assert abs(b[0, 2]) < 1e-9, f"{name} must rest on z=0"
        np.testing.assert_allclose(b, ref.bounds * s, atol=1e-9)
        np.testing.assert_allclose(a.mass, ref.mass * s**3, rtol=1e-9)
        for r, r1 in zip(a.regions, ref.regions):
            np.testing.assert_allclose(r.center, r1.center * s, atol=1e-12)
        # every region lies on (or within 1 mm of) its asset, on a known part and link
        for r in a.regions:
            assert np.all(r.center >= b[0] - 1e-3) and np.all(r.center <= b[1] + 1e-3), (name, r.name)
            if r.part is not None:
                assert a.part(r.part).link == r.link, (name, r.name)


# Real objects' masses (kg) at scale 1.
MASS_RANGES = {
    "mug": (0.25, 0.45), "plate": (0.3, 0.6), "pen": (0.004, 0.012), "pen_holder": (0.05, 0.3),
    "cabinet": (5, 20), "toaster": (1.2, 2.5), "vase": (0.4, 1.2), "beaker": (0.07, 0.15),
    "erlenmeyer_flask": (0.08, 0.18), "test_tube": (0.008, 0.03), "test_tube_rack": (0.05, 0.3),
    "glass_rod": (0.005, 0.02), "mortar": (0.3, 1.0), "pestle": (0.05, 0.2),
    "magnetic_stirrer": (1.5, 3.5), "dropper": (0.005, 0.03),
}


@pytest.mark.parametrize("name", ALL)
def test_masses_are_plausible(name):
    lo, hi = MASS_RANGES[name]
    assert lo <= get_asset(name).mass <= hi


def test_sizes_are_real():
    mug = get_asset("mug").bounds
    assert 0.08 <= mug[1, 2] <= 0.10
    assert 0.24e-3 <= get_asset("beaker").cavity().volume <= 0.34e-3  # 250 ml beaker, brimful ~320
    assert 0.25e-3 <= get_asset("erlenmeyer_flask").cavity().volume <= 0.34e-3
    assert 0.015e-3 <= get_asset("test_tube").cavity().volume <= 0.03e-3


@pytest.mark.parametrize("name", [n for n in ALL if get_asset(n).cavities])
@pytest.mark.parametrize("scale", SCALES)
def test_containers_are_hollow(name, scale):
    a = get_asset(name, scale)
    for cav in a.cavities:
        zmid = (cav.bottom_z + cav.rim_z) / 2
        centre = np.array([*cav.axis_xy, zmid])
        assert cav.contains(centre)
        assert not inside_any_piece(a, centre)[0], f"{name}: cavity centre is inside a collision piece"
        # a grid filling the cavity (1 mm inside its walls) touches no collision piece
        rim = cav.rim_z
        zs = np.linspace(cav.bottom_z, rim, 25)
        rmax = cav.profile[:, 0].max()
        xs = np.linspace(-rmax, rmax, 15)
        P = np.array([[x + cav.axis_xy[0], y + cav.axis_xy[1], z] for x in xs for y in xs for z in zs])
        P = P[cav.contains(P, margin=0.001 * scale)]
        assert len(P) > 100
        assert not inside_any_piece(a, P).any(), f"{name}: collision fills part of the cavity"
        # and the wall is there: a ring of points in the middle of the wall at mid height
        # is inside the collision
        r_cav = float(cav.radius_at(zmid))
        seg = np.vstack([trimesh.intersections.mesh_plane(p.visual, [0, 0, 1], [0, 0, zmid]).reshape(-1, 3)
                         for p in a.parts])
        rr = np.linalg.norm(seg[:, :2] - cav.axis_xy, axis=1)
        r_out = rr[rr < r_cav + 0.015 * scale].max()  # the wall's outside (not a handle)
        r_mid = (r_cav + r_out) / 2
        ang = np.linspace(0, 2 * np.pi, 36, endpoint=False)
        t = 0.0008 * scale
        ring = np.c_[cav.axis_xy[0] + r_mid * np.cos(ang), cav.axis_xy[1] + r_mid * np.sin(ang),
                     np.full(36, zmid)]
        assert inside_any_piece(a, ring, eps=1e-6).all(), f"{name}: wall missing in the collision"
        # the bottom too
        bottom = np.array([[*cav.axis_xy, cav.bottom_z - t]])
        assert inside_any_piece(a, bottom, eps=1e-6).all(), f"{name}: bottom missing"


def _opening_checks(a, region_name, part_name):
    r = a.region(region_name)
    part = a.part(part_name)
    rim = part.visual.bounds[1, 2]
    assert r.kind == "disc"
    assert abs(r.center[2] - rim) < 1e-3, (region_name, r.center[2], rim)
    cav = a.cavities[0]
    np.testing.assert_allclose(r.center[:2], cav.axis_xy, atol=1e-9)
    assert abs(r.radius - cav.opening_radius) < 1e-6
    np.testing.assert_allclose(r.normal, [0, 0, 1])


@pytest.mark.parametrize("scale", SCALES)
def test_openings_at_rim_height_and_centre(scale):
    for asset, region, part in [("mug", "mug_opening", "body"), ("pen_holder", "holder_opening", "holder"),
                                ("beaker", "beaker_opening", "beaker"),
                                ("erlenmeyer_flask", "flask_opening", "flask"),
                                ("test_tube", "tube_opening", "tube")]:
        _opening_checks(get_asset(asset, scale), region, part)


def section_radius(mesh, z):
    """Largest distance from the z axis of the mesh's cross-section at height z."""
    seg = trimesh.intersections.mesh_plane(mesh, [0, 0, 1], [0, 0, z]).reshape(-1, 3)
    return float(np.linalg.norm(seg[:, :2], axis=1).max())


def box_within(region, bounds, tol=1e-6):
    lo = region.center - region.extents
    hi = region.center + region.extents
    return np.all(lo >= bounds[0] - tol) and np.all(hi <= bounds[1] + tol)


@pytest.mark.parametrize("scale", SCALES)
def test_part_regions(scale):
    mug = get_asset("mug", scale)
    h = mug.region("mug_handle")
    assert box_within(h, mug.part("handle").visual.bounds)
    assert h.center[0] > mug.part("body").visual.bounds[1, 0]  # outside the body, on +x
    # the handle region's centre is inside the handle's collision (you can grasp it)
    assert inside_any_piece(mug, h.center, eps=1e-9)[0]

    pen = get_asset("pen", scale)
    assert pen.region("pen_tip").center[2] == pytest.approx(0.0)
    assert box_within(pen.region("pen_end"), pen.part("tip").visual.bounds)
    assert pen.region("pen_back_end").center[2] > 0.12 * scale

    toaster = get_asset("toaster", scale)
    lt = toaster.region("lever_top")
    lb = toaster.part("lever").visual.bounds
    assert box_within(lt, lb)
    assert lt.center[2] + lt.extents[2] == pytest.approx(lb[1, 2])  # top face of the paddle

    cab = get_asset("cabinet", scale)
    assert box_within(cab.region("drawer_handle"), cab.part("drawer_handle").visual.bounds)
    assert cab.region("drawer_handle").link == "drawer"

    vase = get_asset("vase", scale)
    neck = vase.region("vase_neck")
    v = vase.part("vase").visual
    r_neck = section_radius(v, neck.center[2])
    assert r_neck < 0.5 * section_radius(v, 0.07 * scale)
    assert neck.extents[0] == pytest.approx(r_neck, rel=0.05)
    # the neck is the narrowest place above the belly
    zs = np.linspace(0.09, 0.2, 23) * scale
    assert min(section_radius(v, z) for z in zs) >= r_neck * 0.98

    pestle = get_asset("pestle", scale)
    head = pestle.region("pestle_head")
    pb = pestle.part("pestle").visual.bounds
    assert box_within(head, pb, tol=1e-4)
    assert head.center[2] < 0.2 * pb[1, 2]

    flask = get_asset("erlenmeyer_flask", scale)
    neck = flask.region("flask_neck")
    fv = flask.part("flask").visual
    assert section_radius(fv, neck.center[2]) == pytest.approx(neck.extents[0], rel=0.02)

    mortar = get_asset("mortar", scale)
    bowl = mortar.region("mortar_bowl")
    corners = bowl.center + np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * bowl.extents
    assert mortar.cavity().contains(corners).all()

    stirrer = get_asset("magnetic_stirrer", scale)
    tp = stirrer.region("stirrer_top_plate")
    assert tp.center[2] == pytest.approx(stirrer.part("top_plate").visual.bounds[1, 2])
    flask_base = get_asset("erlenmeyer_flask", scale).region("flask_bottom").radius
    assert tp.radius > flask_base  # the flask fits on the plate

    dropper = get_asset("dropper", scale)
    assert dropper.region("dropper_tip").center[2] == pytest.approx(0.0)
    assert box_within(dropper.region("dropper_bulb"), dropper.part("bulb").visual.bounds, tol=1e-4)

    plate = get_asset("plate", scale)
    pt = plate.region("plate_top")
    top_z = pt.center[2]
    # the top surface is solid below and free above
    assert inside_any_piece(plate, [0, 0, top_z - 0.001 * scale])[0]
    assert not inside_any_piece(plate, [0, 0, top_z + 0.001 * scale])[0]


@pytest.mark.parametrize("scale", SCALES)
def test_rack_holes_are_open_and_fit_a_tube(scale):
    rack = get_asset("test_tube_rack", scale)
    tube_r = get_asset("test_tube", scale).part("tube").visual.bounds[1, 0]
    holes = [r for r in rack.regions if r.name.startswith("rack_hole_")]
    assert len(holes) == lab.RACK_HOLES
    for hreg in holes:
        assert hreg.radius > tube_r
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        for z in np.linspace(hreg.center[2], 0.01 * scale, 12):  # down the hole to the bottom plate
            ring = np.c_[hreg.center[0] + tube_r * np.cos(ang), hreg.center[1] + tube_r * np.sin(ang),
                         np.full(24, z)]
            assert not inside_any_piece(rack, ring).any(), (hreg.name, z)
        # plate material around the hole
        out = np.c_[hreg.center[0] + (hreg.radius + 0.002 * scale) * np.cos(ang),
                    hreg.center[1] + (hreg.radius + 0.002 * scale) * np.sin(ang),
                    np.full(24, hreg.center[2] - 0.002 * scale)]
        assert inside_any_piece(rack, out, eps=1e-7).all()
        # bottom plate under it
        assert inside_any_piece(rack, [hreg.center[0], hreg.center[1], 0.002 * scale])[0]


def test_one_colour_per_material():
    for name in ALL:
        a = get_asset(name)
        by_mat = {}
        for p in a.parts:
            by_mat.setdefault(p.material, set()).add(tuple(p.color))
        assert all(len(c) == 1 for c in by_mat.values()), name
    mug = get_asset("mug")
    assert mug.part("body").color == mug.part("handle").color
    for glass in ("beaker", "erlenmeyer_flask", "test_tube", "glass_rod"):
        c = get_asset(glass).parts[0].color
        assert c[3] < 0.6 and min(c[:3]) > 0.7  # pale, translucent


def test_generation_is_deterministic():
    for name, gen in _GENERATORS.items():
        a, b = gen(), gen()
        for pa, pb in zip(a.parts, b.parts):
            np.testing.assert_array_equal(pa.visual.vertices, pb.visual.vertices)
            np.testing.assert_array_equal(pa.visual.faces, pb.visual.faces)
            assert len(pa.collision) == len(pb.collision)
            for ca, cb in zip(pa.collision, pb.collision):
                np.testing.assert_array_equal(ca.vertices, cb.vertices)
        for ra, rb in zip(a.regions, b.regions):
            np.testing.assert_array_equal(ra.center, rb.center)
    # the registry returns independent copies
    m1 = get_asset("mug")
    m1.parts[0].visual.apply_translation([1, 0, 0])
    assert get_asset("mug").bounds[0, 0] == pytest.approx(-0.041)


def test_articulations():
    cab = get_asset("cabinet")
    j = cab.joint("drawer_joint")
    assert cab.links == ["base", "drawer"] and cab.fixed_base
    assert j.type == "prismatic" and j.parent == "base" and j.child == "drawer"
    np.testing.assert_allclose(j.axis, [1, 0, 0])
    assert 0.15 < j.travel < 0.3
    # the drawer, slid by its full travel, stays clear of the body (no collision overlap)
    body = [c for p in cab.parts if p.link == "base" for c in p.collision]
    drawer = [c for p in cab.parts if p.link == "drawer" for c in p.collision]
    for q in (0.0, j.limits[1]):
        for d in drawer:
            pts = d.vertices + q * j.axis
            shrink = pts + (pts.mean(0) - pts) * 1e-3
            for b in body:
                assert not inside_convex(b, shrink, eps=-1e-5).any()
    t = get_asset("toaster")
    lj = t.joint("lever_joint")
    np.testing.assert_allclose(lj.axis, [0, 0, -1])
    lever_low = t.part("lever").visual.bounds[0, 2] - lj.limits[1]
    assert lever_low > 0.02  # the pressed lever stays above the table
    assert t.region("lever_top").link == "lever"
    # the scaled joint travels scale with the object
    assert get_asset("toaster", 1.5).joint("lever_joint").limits[1] == pytest.approx(1.5 * lj.limits[1])
    # frame quaternion maps x onto the axis
    for jj in (j, lj):
        w, x, y, z = jj.frame_quat_wxyz()
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R @ [1, 0, 0], jj.axis, atol=1e-12)


@pytest.mark.parametrize("name", [n for n in ALL if "lying" in get_asset(n).rest_poses])
def test_lying_poses(name):
    a = get_asset(name)
    T = a.rest_poses["lying"]
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    pts = np.vstack([c.vertices for p in a.parts for c in p.collision])
    w = pts @ T[:3, :3].T + T[:3, 3]
    assert abs(w[:, 2].min()) < 1e-9
    assert abs((T[:3, :3] @ [0, 0, 1])[2]) < 0.1  # axis nearly horizontal
    assert w[:, 2].max() < 0.03  # lies flat
    T15 = get_asset(name, 1.5).rest_poses["lying"]
    np.testing.assert_allclose(T15[:3, 3], 1.5 * T[:3, 3], atol=1e-12)


def test_region_geometry():
    pt = Region("p", "point", (0, 0, 1))
    assert pt.distance([0, 0, 1.5]) == pytest.approx(0.5)
    bx = Region("b", "box", (0, 0, 0), extents=(1, 2, 3))
    assert bx.contains([0.9, -1.9, 2.9]) and not bx.contains([1.1, 0, 0])
    assert bx.distance([2, 0, 0]) == pytest.approx(1.0)
    assert bx.contains([1.005, 0, 0], tol=0.01)
    dc = Region("d", "disc", (0, 0, 1), radius=0.5)
    assert dc.distance([0.3, 0, 1]) == pytest.approx(0.0)
    assert dc.distance([0.3, 0, 1.2]) == pytest.approx(0.2)
    assert dc.distance([0.8, 0, 1.4]) == pytest.approx(0.5)
    np.testing.assert_allclose(dc.distance(np.array([[0, 0, 1], [0, 0, 2]])), [0, 1])
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [1, 0, 0]
    moved = bx.transformed(T)
    assert moved.contains([1 - 1.9, 0.9, 0]) and not moved.contains([1 + 2.5, 0, 0])
    assert moved.contains([1 + 1.5, 0, 0]) and not moved.contains([1, 1.5, 0])
    np.testing.assert_allclose(dc.half_extents, [0.5, 0.5, 0])
    np.testing.assert_allclose(pt.half_extents, 0)
    from scipy.spatial.transform import Rotation

    for R in (T[:3, :3], np.diag([1.0, -1.0, -1.0]), Rotation.from_euler("xyz", [0.3, -1.2, 2.5]).as_matrix()):
        w, x, y, z = Region("r", "point", (0, 0, 0), axes=R).quat_wxyz
        np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), R, atol=1e-12)
    with pytest.raises(ValueError):
        Region("x", "sphere", (0, 0, 0))
    with pytest.raises(ValueError):
        JointSpec("j", "ball", "base", "c", (1, 0, 0), (0, 0, 0), (0, 1))


def test_region_in_link_frame():
    cab = get_asset("cabinet")
    r = cab.region_in_link("drawer_handle")
    np.testing.assert_allclose(r.center, cab.region("drawer_handle").center - cab.link_origin("drawer"))


def test_cavity_profile():
    c = Cavity("c", [(0, 0.01), (0.05, 0.01), (0.05, 0.1)])
    assert c.volume == pytest.approx(np.pi * 0.05**2 * 0.09, rel=1e-3)
    assert c.contains([0.04, 0, 0.05]) and not c.contains([0.06, 0, 0.05])
    assert not c.contains([0, 0, 0.005]) and not c.contains([0, 0, 0.11])
    assert not c.contains([0.045, 0, 0.05], margin=0.01)
    m = c.mesh()
    assert m.is_watertight and m.volume == pytest.approx(c.volume, rel=0.01)
    with pytest.raises(ValueError):
        Cavity("bad", [(0, 0.1), (0.05, 0.05)])


def test_generators_are_the_registry_ones():
    assert _GENERATORS["mug"] is household.mug and _GENERATORS["beaker"] is lab.beaker


def test_task_and_scale_study_targets_exist():
    from resem3d.simulator.assets import SCALE_STUDY_SCALES, SCALE_STUDY_TARGETS, TASK_TARGETS

    assert len(TASK_TARGETS) == 10
    for task, targets in TASK_TARGETS.items():
        for asset, region in targets:
            a = get_asset(asset)
            if region.endswith("*"):
                assert any(r.name.startswith(region[:-1]) for r in a.regions), (task, asset, region)
            else:
                a.region(region)
    for asset, region in SCALE_STUDY_TARGETS.items():
        for s in SCALE_STUDY_SCALES:
            get_asset(asset, s).region(region)
