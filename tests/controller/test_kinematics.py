import numpy as np
import pinocchio as pin
import pytest
import torch

from resem3d.controller.kinematics import ArmModel, TorchFK
from resem3d.robots import get_robot

torch.set_num_threads(1)


@pytest.fixture(scope="module", params=["panda", "ur5e"])
def arm(request):
    return ArmModel(get_robot(request.param))


def _random_q(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.maximum(arm.spec.lower, -np.pi)
    hi = np.minimum(arm.spec.upper, np.pi)
    return rng.uniform(lo, hi, (n, arm.nq))


def test_reduced_model_is_the_arm(arm):
    assert arm.nq == arm.spec.dof
    assert tuple(arm.model.names[1:]) == arm.spec.arm_joint_names


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-5)])
def test_torch_fk_matches_pinocchio(arm, dtype, tol):
    q = _random_q(arm, 64)
    out = TorchFK(arm, dtype).forward(torch.tensor(q, dtype=dtype))
    for i in range(len(q)):
        p, R = arm.tool_pose(q[i])
        np.testing.assert_allclose(out.pos[i].double().numpy(), p, atol=tol)
        np.testing.assert_allclose(out.rot[i].double().numpy(), R, atol=tol)


def test_collision_spheres_follow_the_joints(arm):
    fk = TorchFK(arm, torch.float64)
    q = _random_q(arm, 4, seed=1)
    out = fk.forward(torch.tensor(q), spheres=True)
    assert out.spheres.shape == (4, fk.sphere_radii.numel(), 3)
    for i in range(len(q)):
        pin.forwardKinematics(arm.model, arm.data, q[i])
        origins = np.array([arm.data.oMi[j].translation for j in range(1, arm.model.njoints)])
        # the first sphere of every link segment sits on its joint's origin
        d = np.linalg.norm(out.spheres[i].numpy()[:, None] - origins[None], axis=-1)
        assert (d.min(0) < 1e-9).all()
        # and the last joint's segment ends at the tool frame
        p, _ = arm.tool_pose(q[i])
        assert np.linalg.norm(out.spheres[i].numpy() - p, axis=1).min() < 1e-9
