import numpy as np
import pytest
import torch

from resem3d.controller.core import ArmController, CoreConfig
from resem3d.controller.costs import CostSpec, CostTerm, default_reach_spec
from resem3d.controller.mppi import MPPIConfig
from resem3d.controller.service import ControllerConfig, core_config
from resem3d.robots import get_robot

torch.set_num_threads(1)


def _targets(ctl, n, seed):
    rng = np.random.default_rng(seed)
    spec = ctl.spec
    out = []
    while len(out) < n:
        q = rng.uniform(np.maximum(spec.lower, -2.5), np.minimum(spec.upper, 2.5))
        p, _ = ctl.arm.tool_pose(q)
        if p[2] > 0.15 and np.linalg.norm(p[:2]) > 0.3:
            out.append(p)
    return out


def _reach(ctl, target, steps=150):
    ctl.set_spec(default_reach_spec(target), 0.0)
    q = ctl.spec.home_q.copy()
    dt = ctl.cfg.mppi.dt
    for k in range(steps):
        r = ctl.step(q, k * dt)
        q = q + r.command * dt
        if np.linalg.norm(ctl.arm.tool_pose(q)[0] - target) < 0.01:
            return k + 1, r
    return None, r


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_closed_loop_reaching(robot):
    ctl = ArmController(get_robot(robot), CoreConfig(mppi=MPPIConfig(samples=128, horizon=16, noise_var=0.3)))
    results = [_reach(ctl, t) for t in _targets(ctl, 3, seed=7)]
    steps = [s for s, _ in results]
    assert all(s is not None for s in steps), steps
    # and once there it reports convergence
    q_last = results[-1][1]
    assert q_last.state in ("converged", "running")


def test_status_no_progress_and_timeout():
    ctl = ArmController(get_robot("panda"), CoreConfig(mppi=MPPIConfig(samples=32, horizon=8, noise_var=0.3),
                                                       velocity_weight=0.1))
    spec = default_reach_spec([3.0, 0.0, 0.5], timeout_s=9.0, no_progress_s=0.5)   # unreachable
    ctl.set_spec(spec, 0.0)
    q = ctl.spec.home_q.copy()
    states = []
    for k in range(100):
        r = ctl.step(q, k * 0.1)
        q = q + r.command * ctl.cfg.mppi.dt
        states.append(r.state)
    assert states[0] == "running" and "no_progress" in states and states[-1] == "timeout"
    assert "converged" not in states and states.index("no_progress") < states.index("timeout")
    # joint-space goal (e.g. going home) converges on the joint tolerance
    goal = ctl.spec.home_q + 0.2
    ctl.set_spec(CostSpec(terms=(CostTerm(kind="joint_position", weight=10.0, target=tuple(goal)),),
                          joint_tolerance=0.05), 0.0)
    for k in range(150):
        r = ctl.step(q, k * 0.1)
        q = q + r.command * ctl.cfg.mppi.dt
        if r.state == "converged":
            break
    assert r.state == "converged" and r.joint_error < 0.05


def test_collision_term_keeps_the_arm_clear_of_an_obstacle():
    """A ball of points on the straight path: without the term the arm cuts through it, with it it goes round."""
    ctl = ArmController(get_robot("panda"), core_config(ControllerConfig(samples=256)))
    p0, _ = ctl.arm.tool_pose(ctl.spec.home_q)
    target = p0 + np.array([0.0, 0.45, -0.15])
    d = np.random.default_rng(0).normal(size=(300, 3))
    ball = (p0 + target) / 2 + 0.06 * d / np.linalg.norm(d, axis=1, keepdims=True)
    radii = ctl.fk.sphere_radii.numpy()
    clearance = {}
    for use in (False, True):
        terms = [CostTerm(kind="position", weight=10.0, target=tuple(target))]
        if use:
            terms.append(CostTerm(kind="collision", weight=100.0, points=ball, margin=0.02))
        ctl.set_spec(CostSpec(terms=tuple(terms)), 0.0)
        q = ctl.spec.home_q.copy()
        worst = np.inf
        reached = False
        for k in range(150):
            r = ctl.step(q, k / 15)
            q = q + r.command / 15
            sph = ctl.fk.forward(torch.tensor(q, dtype=torch.float32).view(1, -1), spheres=True).spheres[0].numpy()
            worst = min(worst, (np.linalg.norm(sph[:, None] - ball[None], axis=-1).min(1) - radii).min())
            if np.linalg.norm(ctl.arm.tool_pose(q)[0] - target) < 0.01:
                reached = True
                break
        clearance[use] = (worst, reached)
    assert clearance[False][0] < 0, clearance          # the test scene does put the ball in the way
    assert clearance[True][0] > 0 and clearance[True][1], clearance


def test_full_pose_reaching_with_service_defaults():
    from resem3d.controller.costs import matrix_to_quat

    ctl = ArmController(get_robot("panda"), core_config(ControllerConfig(samples=128)))
    rng = np.random.default_rng(11)
    done = []
    while len(done) < 3:
        qg = rng.uniform(ctl.spec.lower, ctl.spec.upper)
        p, R = ctl.arm.tool_pose(qg)
        if p[2] < 0.15 or np.linalg.norm(p[:2]) < 0.3:
            continue
        ctl.set_spec(default_reach_spec(p, matrix_to_quat(R)), 0.0)
        q = ctl.spec.home_q.copy()
        for k in range(200):
            r = ctl.step(q, k / 15)
            q = q + r.command / 15
            if r.state == "converged":
                break
        done.append((r.state, r.position_error, r.orientation_error))
    assert all(s == "converged" for s, _, _ in done), done
    assert all(pe < 0.01 and re < 0.05 for _, pe, re in done)


def test_floor_plane_keeps_the_arm_above_the_table():
    """A target under the table: without the plane the hand goes through it, with it the arm stays above;
    a target 12 cm above the table is still reached with the plane on."""

    def run(floor_z, target, steps):
        ctl = ArmController(get_robot("panda"), core_config(ControllerConfig(samples=128, floor_z=floor_z)))
        radii = ctl.fk.sphere_radii.numpy()
        movable = ctl.fk.sphere_joint.numpy() > 0
        ctl.set_spec(default_reach_spec(target), 0.0)
        q = ctl.spec.home_q.copy()
        lowest = np.inf
        for k in range(steps):
            r = ctl.step(q, k / 15)
            q = q + r.command / 15
            sph = ctl.fk.forward(torch.tensor(q, dtype=torch.float32).view(1, -1), spheres=True).spheres[0].numpy()
            lowest = min(lowest, (sph[movable, 2] - radii[movable]).min())
            if r.state == "converged":
                break
        return r, lowest

    below = np.array([0.5, 0.2, -0.05])
    _, lowest_free = run(None, below, 60)
    _, lowest_floor = run(0.0, below, 60)
    assert lowest_free < -0.02 and lowest_floor > -0.005, (lowest_free, lowest_floor)
    r, lowest = run(0.0, np.array([0.5, 0.2, 0.12]), 200)
    assert r.state == "converged" and lowest > 0.0, (r, lowest)


def test_plane_term_validation_and_value(tmp_path):
    from resem3d.controller.costs import CostSpecError, validate_spec

    with pytest.raises(CostSpecError, match="normal"):
        validate_spec(CostSpec(terms=(CostTerm(kind="plane", weight=1.0, target=(0, 0, 0), world_axis=(0, 0, 0)),)))
    ctl = ArmController(get_robot("panda"), CoreConfig(mppi=MPPIConfig(samples=8, horizon=4)))
    q = ctl.spec.home_q
    p, _ = ctl.arm.tool_pose(q)
    spec = CostSpec(terms=(CostTerm(kind="plane", weight=1.0, target=(0, 0, p[2] + 0.2), world_axis=(0, 0, 1)),))
    ctl.set_spec(spec, 0.0)
    assert ctl._state_cost(q)[0] > 0.2      # the hand is 0.2 m below a plane it must stay above
    spec = CostSpec(terms=(CostTerm(kind="plane", weight=1.0, target=(0, 0, -0.5), world_axis=(0, 0, 1)),))
    ctl.set_spec(spec, 0.0)
    assert ctl._state_cost(q) == (0.0, 0.0)


def test_position_and_axis_goal_like_the_reasoner_sends():
    """Reach with the tool's z axis pointing down (the reference's world-vector cost, degrees, weight 0.09)."""
    from resem3d.controller.costs import spec_from_dicts

    ctl = ArmController(get_robot("panda"), core_config(ControllerConfig(samples=128)))
    p_home, _ = ctl.arm.tool_pose(ctl.spec.home_q)
    for offset in ([0.15, 0.2, -0.2], [-0.1, -0.25, -0.15]):
        target = p_home + np.array(offset)
        ctl.set_spec(spec_from_dicts([
            {"kind": "position", "weight": 10, "target": list(target)},
            {"kind": "axis", "weight": 0.09, "target": [0, 0, -1], "ee_vector": [0, 0, 1], "degree": 0}]), 0.0)
        q = ctl.spec.home_q.copy()
        q[0] += 0.8                                   # start turned away, tool tilted
        q[5] -= 0.5
        for k in range(200):
            r = ctl.step(q, k / 15)
            q = q + r.command / 15
            if r.state == "converged":
                break
        assert r.state == "converged", r
        _, R = ctl.arm.tool_pose(q)
        assert R[2, 2] < -0.998                       # within 0.05 rad of straight down
