import math

import numpy as np
import pytest
import torch

from resem3d.controller.costs import (BaseFrame, CostFunction, CostSpec, CostSpecError, CostTerm, DistanceGrid,
                                      default_reach_spec, matrix_to_quat, quat_to_matrix, spec_from_proto,
                                      spec_to_proto, validate_spec)
from resem3d.controller.kinematics import ArmModel, TorchFK
from resem3d.proto import controller_pb2
from resem3d.robots import get_robot


@pytest.fixture(scope="module")
def panda():
    arm = ArmModel(get_robot("panda"))
    return arm, TorchFK(arm)


@pytest.mark.parametrize("term,match", [
    (CostTerm(kind="reach", weight=1.0, target=(0, 0, 0)), "unknown kind 'reach'"),
    (CostTerm(kind="position", weight=1.0, target=(0, math.nan, 0)), "target .* is not finite"),
    (CostTerm(kind="position", weight=math.inf, target=(0, 0, 0)), "weight"),
    (CostTerm(kind="position", weight=-1.0, target=(0, 0, 0)), "weight"),
    (CostTerm(kind="position", weight=1.0), "needs a target"),
    (CostTerm(kind="position", weight=1.0, target=(0, 0)), "needs 3 numbers"),
    (CostTerm(kind="orientation", weight=1.0, target=(0, 0, 0, 0)), "zero norm"),
    (CostTerm(kind="axis_alignment", weight=1.0, axis=(0, 0, 1), world_axis=(0, 0, 0)), "non-zero"),
    (CostTerm(kind="collision", weight=1.0), "needs obstacle points"),
    (CostTerm(kind="collision", weight=1.0, points=np.zeros((4, 2))), "shape"),
    (CostTerm(kind="collision", weight=1.0, points=np.full((4, 3), np.nan)), "non-finite"),
])
def test_bad_terms_are_rejected(term, match):
    with pytest.raises(CostSpecError, match=match):
        validate_spec(CostSpec(terms=(term,)))


def test_bad_spec_fields_are_rejected():
    with pytest.raises(CostSpecError, match="at least one term"):
        validate_spec(CostSpec(terms=()))
    with pytest.raises(CostSpecError, match="timeout_s"):
        validate_spec(default_reach_spec((0.4, 0, 0.4), timeout_s=math.nan))


def test_proto_round_trip_and_bad_messages():
    pts = np.random.default_rng(0).normal(size=(10, 3)).astype(np.float32)
    spec = CostSpec(id="g1", terms=(
        CostTerm(kind="position", weight=10, constraint_id="mug/handle", offset=(0, 0, 0.05)),
        CostTerm(kind="orientation", weight=2, target=(0, 1, 0, 0)),
        CostTerm(kind="axis", weight=0.05, axis=(1, 0, 0), world_axis=(0, 0, 1), angle=135),
        CostTerm(kind="joint_position", weight=1, target=tuple(range(7))),
        CostTerm(kind="collision", weight=100, points=pts, margin=0.02)))
    back = spec_from_proto(spec_to_proto(spec))
    assert back.id == "g1" and [t.kind for t in back.terms] == [t.kind for t in spec.terms]
    assert back.terms[0].constraint_id == "mug/handle" and back.terms[0].offset == (0, 0, 0.05)
    assert back.terms[2].angle == 135 and back.terms[3].target == tuple(float(i) for i in range(7))
    np.testing.assert_array_equal(back.terms[4].points, pts)
    # the reasoner's name for the quaternion term is accepted
    msg = controller_pb2.CostSpec(terms=[controller_pb2.CostTerm(kind="quaternion", weight=2)])
    msg.terms[0].target_orientation.w = 1.0
    assert spec_from_proto(msg).terms[0].kind == "orientation"
    bad = spec_to_proto(spec)
    bad.terms[4].points_xyz_f32 = b"\x00" * 13
    with pytest.raises(CostSpecError, match="float32"):
        spec_from_proto(bad)
    bad = spec_to_proto(spec)
    bad.terms[1].kind = "teleport"
    with pytest.raises(CostSpecError, match="unknown kind 'teleport'"):
        spec_from_proto(bad)
    bad = spec_to_proto(spec)
    bad.terms[1].target_orientation.x = math.nan
    with pytest.raises(CostSpecError, match="not finite"):
        spec_from_proto(bad)


def test_reasoner_term_dicts():
    from resem3d.controller.costs import spec_from_dicts

    spec = spec_from_dicts([{"kind": "position", "weight": 10, "target": [0.4, 0, 0.3]},
                            {"kind": "quaternion", "weight": 2, "target": [1, 0, 0, 0]},
                            {"kind": "axis", "weight": 0.05, "target": [0, 0, 1], "ee_vector": [1, 0, 0],
                             "degree": 135}], id="x")
    assert [t.kind for t in spec.terms] == ["position", "orientation", "axis"]
    assert spec.terms[2].axis == (1, 0, 0) and spec.terms[2].world_axis == (0, 0, 1) and spec.terms[2].angle == 135
    with pytest.raises(CostSpecError, match="term 0"):
        spec_from_dicts([{"kind": "position", "weight": 1, "target": [0, 0, 0], "colour": "red"}])
    with pytest.raises(CostSpecError, match="not finite"):
        spec_from_dicts([{"kind": "position", "weight": 1, "target": [0, float("nan"), 0]}])


def test_axis_term_in_degrees(panda):
    arm, _ = panda
    q = arm.spec.home_q
    _, R = arm.tool_pose(q)
    z = R[:, 2]                                   # tool z in the base frame
    spec = CostSpec(terms=(CostTerm(kind="axis", weight=1.0, axis=(0, 0, 1), world_axis=tuple(z), angle=30.0),))
    _, c = _eval(panda, spec, [q])
    assert c[0] == pytest.approx(30.0, abs=0.05)   # aligned (0 deg) vs wanted 30 deg (float32 acos near 1)


def _eval(panda, spec, q, base=None, constraints=None):
    arm, fk = panda
    cost = CostFunction(spec, lower=arm.spec.lower, upper=arm.spec.upper, base=base, constraints=constraints,
                        sphere_radii=fk.sphere_radii)
    qt = torch.tensor(np.asarray(q), dtype=torch.float32).view(1, -1, arm.nq)
    res = fk.forward(qt.view(-1, arm.nq), spheres=cost.needs_spheres)
    return cost, cost(qt, torch.zeros_like(qt), torch.zeros(arm.nq), res)[0].double().numpy()


def test_reach_and_orientation_values(panda):
    arm, _ = panda
    q = arm.spec.home_q
    p, R = arm.tool_pose(q)
    target = p + np.array([0.1, -0.2, 0.05])
    rng = np.random.default_rng(3)
    qt = rng.normal(size=4)
    qt /= np.linalg.norm(qt)
    spec = default_reach_spec(target, qt)
    _, c = _eval(panda, spec, [q])
    q_ee = matrix_to_quat(R)
    expected = 10 * np.linalg.norm(p - target) + 2 * 2 * math.acos(min(1.0, abs(q_ee @ qt)))
    assert c[0] == pytest.approx(expected, rel=1e-4)


def test_world_frame_targets_through_the_base_pose(panda):
    arm, _ = panda
    q = arm.spec.home_q
    p, _ = arm.tool_pose(q)
    base = BaseFrame(np.array([-0.25, 1.25, 0.907]), quat_to_matrix([math.cos(0.3), 0, 0, math.sin(0.3)]))
    world_p = base.rotation @ p + base.position
    cost, c = _eval(panda, default_reach_spec(world_p), [q], base=base)
    assert c[0] == pytest.approx(0.0, abs=1e-5)


def test_constraint_targets_follow_points(panda):
    arm, _ = panda
    q = arm.spec.home_q
    p, _ = arm.tool_pose(q)
    spec = CostSpec(terms=(CostTerm(kind="position", weight=1.0, constraint_id="cup", offset=(0, 0, 0.1)),))
    cost = CostFunction(spec, lower=arm.spec.lower, upper=arm.spec.upper)
    assert not cost.ready and cost.missing_constraints == ["cup"]
    cost.update_constraints({"cup": p - np.array([0, 0, 0.1])})
    assert cost.ready
    np.testing.assert_allclose(cost.position_target(), p, atol=1e-6)


def test_joint_limit_and_collision_terms(panda):
    arm, fk = panda
    q_in = arm.spec.home_q
    q_out = q_in.copy()
    q_out[3] = arm.spec.upper[3] + 0.1
    spec = CostSpec(terms=(CostTerm(kind="joint_limits", weight=1.0, margin=0.05),))
    _, c = _eval(panda, spec, [q_in, q_out])
    assert c[0] == 0 and c[1] == pytest.approx(0.15, abs=1e-5)
    p, _ = arm.tool_pose(q_in)
    near = p + np.random.default_rng(0).normal(scale=0.01, size=(50, 3))
    far = near + np.array([0, 0, -5.0])
    _, c_near = _eval(panda, CostSpec(terms=(CostTerm(kind="collision", weight=1.0, points=near),)), [q_in])
    _, c_far = _eval(panda, CostSpec(terms=(CostTerm(kind="collision", weight=1.0, points=far),)), [q_in])
    assert c_near[0] > 0.05 and c_far[0] == 0


def test_distance_grid_accuracy():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (300, 3))
    grid = DistanceGrid(pts, voxel=0.02)
    x = rng.uniform(-0.6, 0.6, (500, 3))
    true = np.linalg.norm(x[:, None] - pts[None], axis=-1).min(1)
    est = grid(torch.tensor(x, dtype=torch.float32)).numpy()
    # nearest-voxel lookup: within (sqrt(3) + 1/2) voxels of the truth, and unbiased on average
    assert np.abs(est - true).max() < (math.sqrt(3) + 0.5) * 0.02
    assert abs(np.mean(est - true)) < 0.01


def test_scene_exempt_points_round_trip_and_are_validated():
    spec = default_reach_spec((0.5, 0.0, 0.2), id="g2", scene_exempt=((0.5, 0.1, 0.1), (0.6, -0.1, 0.05)))
    back = spec_from_proto(spec_to_proto(spec))
    assert back.scene_exempt == ((0.5, 0.1, 0.1), (0.6, -0.1, 0.05))
    assert spec_from_proto(spec_to_proto(default_reach_spec((0.5, 0.0, 0.2)))).scene_exempt == ()
    bad = spec_to_proto(spec)
    bad.scene_exempt[1].y = math.inf
    with pytest.raises(CostSpecError, match="scene_exempt point 1"):
        spec_from_proto(bad)
    with pytest.raises(CostSpecError, match="at most 64"):
        validate_spec(default_reach_spec((0.5, 0.0, 0.2), scene_exempt=((0.1, 0.1, 0.1),) * 65))
