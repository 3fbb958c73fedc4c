import math

import numpy as np
import pytest
import torch

from resem3d.controller.costs import SceneCollisionCost
from resem3d.controller.kinematics import ArmModel, TorchFK
from resem3d.controller.scene_field import SceneField, robot_point_mask
from resem3d.robots import get_robot

torch.set_num_threads(1)

BOX_LO = np.array([0.3, -0.1, 0.0])
BOX_HI = np.array([0.5, 0.1, 0.2])


def box_surface(lo, hi, step=0.005):
    """Points on the six faces of an axis-aligned box, `step` apart."""
    axes = [np.arange(lo[i], hi[i] + 1e-9, step) for i in range(3)]
    out = []
    for i in range(3):
        j, k = [a for a in range(3) if a != i]
        u, v = np.meshgrid(axes[j], axes[k], indexing="ij")
        for side in (lo[i], hi[i]):
            p = np.zeros((u.size, 3))
            p[:, i], p[:, j], p[:, k] = side, u.ravel(), v.ravel()
            out.append(p)
    return np.concatenate(out)


def box_distance(x, lo=BOX_LO, hi=BOX_HI):
    """Exact distance from points outside the box to it."""
    d = np.maximum(np.maximum(lo - x, 0), x - hi)
    return np.linalg.norm(np.maximum(d, 0), axis=-1)


@pytest.fixture(scope="module")
def panda():
    arm = ArmModel(get_robot("panda"))
    return arm, TorchFK(arm)


def test_box_field_distance_at_known_points():
    field = SceneField.from_points(box_surface(BOX_LO, BOX_HI), voxel=0.02, pad=0.3)
    probes = np.array([[0.6, 0.0, 0.1],      # 0.10 in front of the x = 0.5 face
                       [0.4, 0.0, 0.35],     # 0.15 above the top
                       [0.4, -0.25, 0.1],    # 0.15 beside the y = -0.1 face
                       [0.6, 0.2, 0.3],      # 0.1 * sqrt(3) from the corner
                       [0.2, 0.0, 0.1]])     # 0.10 behind the x = 0.3 face
    want = box_distance(probes)
    np.testing.assert_allclose(want, [0.1, 0.15, 0.15, 0.1 * math.sqrt(3), 0.1], atol=1e-9)
    got = field.distance(probes)
    # within a voxel of the truth, and never more than the truth by more than a voxel's half diagonal
    np.testing.assert_allclose(got, want, atol=0.02)
    assert np.all(got <= want + 0.5 * math.sqrt(3) * 0.02)
    # the torch lookup is the same trilinear value
    tf = field.to_torch()
    np.testing.assert_allclose(tf(torch.tensor(probes, dtype=torch.float32)).numpy(), got, atol=1e-5)
    # on the surface: zero; far outside the padded grid: clamped to the border, still > pad - a voxel
    assert field.distance(np.array([0.5, 0.0, 0.1])) < 0.011
    assert float(tf(torch.tensor([[3.0, 0.0, 0.1]]))[0]) > 0.3 - 0.03


def test_trilinear_value_on_a_hand_made_grid():
    # d(i, j, k) = 1 + 2i + 3j + 5k + 7ijk on a 3 x 3 x 3 grid of 0.1 m voxels
    i, j, k = np.meshgrid(np.arange(3), np.arange(3), np.arange(3), indexing="ij")
    dist = (1 + 2 * i + 3 * j + 5 * k + 7 * i * j * k).astype(np.float32)
    field = SceneField(dist=dist, lo=np.array([1.0, 2.0, 3.0]), voxel=0.1)
    x = np.array([[1.0 + 0.1 * 1.25, 2.0 + 0.1 * 0.5, 3.0 + 0.1 * 0.75],
                  [1.0, 2.0, 3.0], [1.2, 2.2, 3.2],
                  [0.0, 2.05, 3.05]])                       # outside: clamped to i = 0
    # trilinear interpolation of a multilinear function is exact
    f = np.array([[1.25, 0.5, 0.75], [0, 0, 0], [2, 2, 2], [0, 0.5, 0.5]])
    want = 1 + 2 * f[:, 0] + 3 * f[:, 1] + 5 * f[:, 2] + 7 * f.prod(1)
    np.testing.assert_allclose(want[0], 1 + 2.5 + 1.5 + 3.75 + 7 * 1.25 * 0.5 * 0.75)
    np.testing.assert_allclose(field.distance(x), want, rtol=1e-6)
    got = field.to_torch()(torch.tensor(x, dtype=torch.float32).view(2, 2, 3))
    assert got.shape == (2, 2)
    np.testing.assert_allclose(got.view(-1).numpy(), want, rtol=1e-5)


def test_robot_and_held_object_points_are_left_out(panda):
    arm, fk = panda
    q = torch.tensor(arm.spec.home_q, dtype=torch.float32).view(1, -1)
    res = fk.forward(q, spheres=True)
    centres, radii = res.spheres[0].double().numpy(), fk.sphere_radii.double().numpy()
    rng = np.random.default_rng(0)
    # points on the arm's sphere surfaces (what the camera sees of the robot)
    dirs = rng.normal(size=(len(centres), 40, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    robot_pts = (centres[:, None] + radii[:, None, None] * dirs).reshape(-1, 3)
    # a held object: a 3 cm ball 10 cm below the tool (the home pose points the tool down)
    tool = res.pos[0].double().numpy()
    held_c = tool + np.array([0, 0, -0.10])
    held_pts = held_c + 0.03 * dirs[0]
    box = box_surface(BOX_LO + [0.3, 0.3, 0], BOX_HI + [0.3, 0.3, 0], step=0.01)   # away from the arm
    assert not robot_point_mask(box, centres, radii, 0.02).any()
    assert robot_point_mask(robot_pts, centres, radii, 0.005).all()
    pts = np.concatenate([robot_pts, held_pts, box])
    field = SceneField.from_points(pts, robot_spheres=(centres, radii), robot_pad=0.02,
                                   held_centres=[held_c], held_radius=0.05)
    assert field.n_robot >= len(robot_pts) and field.n_held > 0
    assert field.n_robot + field.n_held == len(robot_pts) + len(held_pts) and field.n_points == len(box)
    only_box = SceneField.from_points(box)
    probes = np.concatenate([centres, [held_c]])
    np.testing.assert_allclose(field.distance(probes), only_box.distance(probes), atol=1e-6)
    # without the exclusion the arm's own points would put it in collision with itself
    raw = SceneField.from_points(pts)
    assert raw.distance(centres).min() < 0.02 < field.distance(centres).min()


def test_proto_round_trip_and_empty_field():
    field = SceneField.from_points(box_surface(BOX_LO, BOX_HI, 0.01))
    back = SceneField.from_proto(field.to_proto())
    assert back.dist.shape == field.dist.shape and back.voxel == field.voxel
    np.testing.assert_allclose(back.dist, field.dist, atol=2e-3)       # float16 on the wire
    np.testing.assert_allclose(back.lo, field.lo)
    empty = SceneField.from_points(np.zeros((0, 3)), pad=0.3)
    assert empty.n_points == 0 and np.allclose(empty.distance(np.array([[0.1, 0.2, 0.3]])), 0.3)
    msg = field.to_proto()
    msg.distance_f16 = msg.distance_f16[:-2]
    with pytest.raises(ValueError, match="bytes"):
        SceneField.from_proto(msg)


def test_collision_cost_hand_made_case():
    # d(x) = x (m): the distance to the plane x = 0, on a grid over [0, 1] x [0, 1] x [0, 1]
    n = 11
    i = np.arange(n, dtype=np.float32)[:, None, None] * np.ones((1, n, n), dtype=np.float32)
    field = SceneField(dist=0.1 * i, lo=np.zeros(3), voxel=0.1).to_torch()
    radii = torch.tensor([0.05, 0.10])
    cost = SceneCollisionCost(field, radii, weight=10.0, margin=0.02, exempt_radius=0.1)
    centres = torch.tensor([[[0.03, 0.5, 0.5], [0.50, 0.5, 0.5]],     # sphere 0 at 0.03: 0.05 + 0.02 - 0.03 = 0.04
                            [[0.50, 0.5, 0.5], [0.10, 0.5, 0.5]],     # sphere 1 at 0.10: 0.10 + 0.02 - 0.10 = 0.02
                            [[0.255, 0.5, 0.5], [0.9, 0.5, 0.5]]])    # no contact
    got = cost(centres)
    np.testing.assert_allclose(got.numpy(), [10 * 0.04, 10 * 0.02, 0.0], atol=1e-5)
    # the exemption ball around (0.05, 0.5, 0.5) removes sphere 0 of sample 0 only (sample 1's sphere is 0.05 away,
    # inside too): radius 0.1
    got = cost(centres, torch.tensor([0.05, 0.5, 0.5]))
    np.testing.assert_allclose(got.numpy(), [0.0, 0.0, 0.0], atol=1e-6)
    got = cost(centres, torch.tensor([0.03, 0.7, 0.5]))                  # 0.2 away: no exemption
    np.testing.assert_allclose(got.numpy(), [0.4, 0.2, 0.0], atol=1e-5)
    # a sphere is exempt when it reaches into the ball: |c - e| < 0.1 + r. Sample 1's sphere 1 (r 0.1) is 0.189
    # from (0, 0.5, 0.66): exempt; sample 0's sphere 0 (r 0.05) is 0.163 away: not
    got = cost(centres, torch.tensor([0.0, 0.5, 0.66]))
    np.testing.assert_allclose(got.numpy(), [0.4, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(cost.clearance(centres).numpy(), [-0.02, 0.0, 0.205], atol=1e-5)
    with pytest.raises(ValueError, match="margin"):
        SceneCollisionCost(field, radii, weight=1.0, margin=-1.0)


def test_collision_spheres_subset(panda):
    arm, fk = panda
    q = torch.tensor(np.random.default_rng(3).uniform(arm.spec.lower, arm.spec.upper, (20, 7)), dtype=torch.float32)
    res = fk.forward(q, spheres=True, collision=True)
    assert res.cspheres.shape == (20, len(fk.collision_radii), 3) and len(fk.collision_radii) == 19
    torch.testing.assert_close(res.cspheres, res.spheres[:, fk.collision_index])
    torch.testing.assert_close(fk.collision_radii, fk.sphere_radii[fk.collision_index])
    # the left-out spheres either never move or sit on a kept sphere's centre with no larger radius
    kept = set(fk.collision_index.tolist())
    for s in range(res.spheres.shape[1]):
        if s in kept:
            continue
        moves = float((res.spheres[:, s] - res.spheres[:1, s]).norm(dim=-1).max()) > 1e-5
        if moves:
            d = (res.spheres[:, [s]] - res.cspheres).norm(dim=-1).amax(0)
            k = int(d.argmin())
            assert float(d[k]) < 1e-5 and float(fk.collision_radii[k]) >= float(fk.sphere_radii[s])


def test_broad_phase_gives_the_brute_force_cost(panda):
    arm, fk = panda
    field = SceneField.from_points(box_surface(BOX_LO, BOX_HI, 0.01)).to_torch()
    cost = SceneCollisionCost(field, fk.collision_radii, weight=100.0, margin=0.03, exempt_radius=0.08)
    rng = np.random.default_rng(7)
    q = torch.tensor(rng.uniform(arm.spec.lower, arm.spec.upper, (400, 7)), dtype=torch.float32)
    c = fk.forward(q, collision=True).cspheres
    frames = fk.forward(q, frames=True).frames
    linked = SceneCollisionCost(field, fk.collision_radii, weight=100.0, margin=0.03, exempt_radius=0.08,
                                links=fk.collision_links)
    for exempt in (None, torch.tensor([0.45, 0.0, 0.25])):
        fast, ref = cost(c, exempt), cost.brute_force(c, exempt)
        assert (ref > 0).sum() >= 20                      # the random arms do touch the box
        torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-4)
        # from the joints' frames, with the group test first: the same cost
        torch.testing.assert_close(linked.of_frames(frames, exempt), ref, rtol=1e-5, atol=1e-4)
    # groups of one sphere, of two and of whole links give the same cost too
    for group in (1, 2, 8):
        again = SceneCollisionCost(field, fk.collision_radii, weight=100.0, margin=0.03, exempt_radius=0.08,
                                   links=fk.collision_links, group=group)
        torch.testing.assert_close(again.of_frames(frames), cost.brute_force(c), rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="links"):
        cost.of_frames(frames)
    empty = SceneCollisionCost(SceneField.from_points(np.zeros((0, 3))).to_torch(), fk.collision_radii, weight=1.0)
    assert float(empty(c).abs().max()) == 0.0


def test_a_voxel_needs_min_points_to_be_occupied():
    lone = np.array([[0.5, 0.0, 0.3]])                              # one noise point
    pair = np.array([[0.2, 0.0, 0.3], [0.201, 0.0, 0.3]])           # two in one voxel
    field = SceneField.from_points(np.concatenate([lone, pair]), voxel=0.03, pad=0.2, min_points=2)
    assert field.distance(pair[:1])[0] < 0.02                       # occupied
    assert field.distance(lone)[0] == pytest.approx(0.3 - 0.015, abs=0.02)   # only the pair is an obstacle
    assert SceneField.from_points(lone, voxel=0.03, min_points=2).n_points == 1   # nothing occupied, reported


def test_the_grid_is_not_clipped_to_the_workspace_box():
    # obstacle points right at the box's floor (the table-top cut): a query far below them reads the border,
    # at least pad from every point, not the obstacles' own layer
    pts = box_surface(np.array([0.4, -0.05, 0.02]), np.array([0.5, 0.05, 0.1]), 0.01)
    field = SceneField.from_points(pts, voxel=0.03, pad=0.15, lo=(-1, -1, 0.02), hi=(1, 1, 1.2))
    assert field.lo[2] < 0.02 - 0.14
    below = np.array([[0.45, 0.0, -0.3]])
    assert field.distance(below)[0] > 0.15 - 0.03
    cost = SceneCollisionCost(field.to_torch(), torch.tensor([0.05]), weight=1.0, margin=0.03)
    c = torch.tensor(below, dtype=torch.float32).view(1, 1, 3)
    assert float(cost.brute_force(c)[0]) == 0.0 == float(cost(c)[0])


def test_margin_tapers_near_the_goal(panda):
    arm, fk = panda
    field = SceneField.from_points(box_surface(BOX_LO, BOX_HI, 0.01)).to_torch()
    cost = SceneCollisionCost(field, fk.collision_radii, weight=100.0, margin=0.03, exempt_radius=0.08,
                              links=fk.collision_links, margin_taper=0.15)
    e = torch.tensor([0.45, 0.0, 0.25])
    tool = torch.tensor([[0.45, 0.0, 0.25], [0.45, 0.075, 0.25], [0.45, 0.3, 0.25]])
    np.testing.assert_allclose(cost.margins(tool, e).numpy(), [0.0, 0.015, 0.03], atol=1e-6)
    assert cost.margins(tool, None) is None
    q = torch.tensor(np.random.default_rng(11).uniform(arm.spec.lower, arm.spec.upper, (300, 7)), dtype=torch.float32)
    res = fk.forward(q, collision=True, frames=True)
    ref = cost.brute_force(res.cspheres, e, res.pos)
    torch.testing.assert_close(cost.of_frames(res.frames, e, res.pos), ref, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(cost(res.cspheres, e, res.pos), ref, rtol=1e-5, atol=1e-4)
    full = cost.brute_force(res.cspheres, e)
    assert bool((ref <= full + 1e-5).all()) and float((full - ref).max()) > 0    # a smaller buffer, never more
    with pytest.raises(ValueError, match="margin_taper"):
        SceneCollisionCost(field, fk.collision_radii, weight=1.0, margin_taper=-1.0)


def test_the_objects_a_motion_touches_are_left_out_of_the_field(panda):
    """set_objects: camera points within object_radius of a touched object's point leave the field; a
    neighbour 3 cm beside the object stays (the arm must keep off it)."""
    from resem3d.controller.costs import BaseFrame, quat_to_matrix
    from resem3d.controller.scene_field import SceneFieldBuilder

    arm, fk = panda
    # the base 1 m along x and turned by pi: world points are mapped before the test
    base = BaseFrame(np.array([1.0, 0.0, 0.0]), quat_to_matrix((0.0, 0.0, 0.0, 1.0)))
    mug = box_surface(np.array([0.465, -0.035, 0.02]), np.array([0.535, 0.035, 0.11]), step=0.01)   # base frame
    holder = box_surface(np.array([0.57, -0.03, 0.02]), np.array([0.63, 0.03, 0.14]), step=0.01)  # 3 cm beside it
    world = lambda p: p @ base.rotation.T + base.position                                          # noqa: E731
    b = SceneFieldBuilder(fk, base, voxel=0.02, lo=(-1.0, -1.0, 0.015), surface=None)
    far = np.array(arm.spec.home_q) * 0 + np.array([0.0, -1.5, 0.0, -2.9, 0.0, 1.5, 0.8])   # the arm folded away
    b.add_frame("front", world(np.concatenate([mug, holder])), far, False)
    before = b.build()
    b.set_objects(world(np.array([[0.5, 0.0, 0.065], [0.5, 0.04, 0.05], [np.nan, 0.0, 0.0]])))  # body, handle
    after = b.build()
    assert after.n_object >= len(mug) and after.n_points >= 0.75 * len(holder)     # a patch of its near face
    inside_mug = np.array([[0.5, 0.0, 0.07]])
    assert before.distance(inside_mug)[0] < 0.03 < after.distance(inside_mug)[0]
    beside = np.array([[0.6, 0.0, 0.08]])                     # in the holder: still an obstacle
    assert after.distance(beside)[0] < 0.035
    b.set_objects(())
    assert b.build().n_object == 0
    back = SceneField.from_proto(after.to_proto())
    assert back.n_object == after.n_object


def test_the_touched_objects_boxes_are_left_out_grown_by_their_pad(panda):
    """A box (world frame) leaves out the points inside it grown by object_pad: all of a toaster-sized
    box's surface (beyond any 8 cm ball about its centre), none of a neighbour 3 cm beside it."""
    from resem3d.controller.costs import BaseFrame, quat_to_matrix
    from resem3d.controller.scene_field import SceneFieldBuilder

    arm, fk = panda
    base = BaseFrame(np.array([1.0, 0.0, 0.0]), quat_to_matrix((0.0, 0.0, 0.0, 1.0)))   # turned by pi
    toaster = box_surface(np.array([0.40, -0.13, 0.02]), np.array([0.55, 0.13, 0.18]), step=0.01)   # base frame
    holder = box_surface(np.array([0.58, -0.03, 0.02]), np.array([0.64, 0.03, 0.14]), step=0.01)     # 3 cm beside
    world = lambda p: p @ base.rotation.T + base.position                                            # noqa: E731
    b = SceneFieldBuilder(fk, base, voxel=0.02, lo=(-1.0, -1.0, 0.015), surface=None)
    folded = np.array([0.0, -1.5, 0.0, -2.9, 0.0, 1.5, 0.8])
    b.add_frame("front", world(np.concatenate([toaster, holder])), folded, False)
    # perception's box of the toaster's points, 1 cm short on every side (its percentiles), in the world frame
    lo_w, hi_w = world(np.array([0.41, -0.12, 0.03])), world(np.array([0.54, 0.12, 0.17]))
    b.set_objects((), [(np.minimum(lo_w, hi_w), np.maximum(lo_w, hi_w)), (np.array([np.nan] * 3), np.ones(3))])
    field = b.build()
    assert field.n_object == len(toaster) and field.n_points == len(holder)
    assert field.distance(np.array([[0.47, 0.0, 0.19]]))[0] > 0.05      # over the toaster's top: free
    b.set_objects((), [(np.ones(3), np.zeros(3))])                      # lo > hi: no box
    assert b.build().n_object == 0


def test_the_step_reports_the_collision_terms_part_of_the_cost():
    from dataclasses import replace

    from resem3d.controller.core import ArmController
    from resem3d.controller.costs import default_reach_spec
    from resem3d.controller.service import ControllerConfig, core_config
    from resem3d.robots import get_robot

    spec = get_robot("panda")
    ctl = ArmController(spec, replace(core_config(ControllerConfig(samples=16, horizon=4)), scene_weight=30.0))
    q = spec.home_q.copy()
    elbow = ctl.fk.forward(torch.tensor(q, dtype=torch.float32).view(1, -1), frames=True).frames[3][1][0].numpy()
    ctl.set_spec(default_reach_spec((0.6, -0.3, 0.3)), 0.0)       # its goal is far from the elbow (no exemption)
    assert ctl.step(q, 0.0).scene_cost == 0.0                        # no field yet
    # a 6 cm box of points around the elbow: the arm stands in an obstacle
    ctl.set_scene_field(SceneField.from_points(box_surface(elbow - 0.03, elbow + 0.03, 0.01), voxel=0.02))
    r = ctl.step(q, 0.1)
    assert r.scene_cost > 0.1 and r.cost >= r.scene_cost
