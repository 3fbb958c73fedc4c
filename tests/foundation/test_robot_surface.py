"""The arm's own points by its URDF geometry (resem3d/robots/surface.py)."""

import numpy as np
import pytest

from resem3d.controller.kinematics import ArmModel
from resem3d.robots.surface import RobotSurface, _origin
from resem3d.robots import get_robot


@pytest.fixture(scope="module", params=["panda", "ur5e"])
def surface(request):
    arm = ArmModel(get_robot(request.param))
    return arm, RobotSurface(arm)


def test_urdf_origin_is_fixed_axis_roll_pitch_yaw():
    class El:
        def get(self, key, default):
            return {"xyz": "1 2 3", "rpy": "0 0 1.5707963267948966"}[key]
    T = _origin(El())
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)    # yaw 90 degrees: x -> y
    np.testing.assert_allclose(_origin(None), np.eye(4))


def test_the_arms_points_are_masked_and_the_scene_is_not(surface):
    arm, surf = surface
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = rng.uniform(arm.spec.lower, arm.spec.upper)
        own = surf.points(q)
        own = own[rng.choice(len(own), 400, replace=False)] + rng.normal(scale=0.004, size=(400, 3))
        # scene points: a table plane and a box, kept where they are 6 cm or more from the arm's surface
        scene = np.concatenate([np.c_[rng.uniform(-0.8, 0.8, (800, 2)), np.zeros(800)],
                                rng.uniform([0.4, -0.1, 0.0], [0.6, 0.1, 0.2], (400, 3))])
        d = np.min(np.linalg.norm(scene[:, None] - surf.points(q)[None], axis=-1), axis=1)
        scene = scene[d > 0.06]
        m = surf.mask(np.concatenate([own, scene]), q, pad=0.03)
        assert m[:len(own)].mean() == 1.0
        assert not m[len(own):].any()


def test_fingers_are_masked_at_any_opening():
    arm = ArmModel(get_robot("panda"))
    surf = RobotSurface(arm)
    q = arm.spec.home_q
    closed, opened = RobotSurface(arm, finger_steps=1), surf
    # the open fingers' samples lie where a single closed placement does not reach
    far_from_closed = closed.mask(opened.points(q), q, pad=0.02)
    assert not far_from_closed.all()
    assert opened.mask(opened.points(q), q, pad=0.02).all()
    assert opened.n_samples > closed.n_samples
