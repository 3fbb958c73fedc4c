"""The simulator core in-process: tasks solvable by the scripted expert, not by
doing nothing; deterministic resets; command safety."""

import numpy as np
import pytest

pytest.importorskip("sapien")

from resem3d.simulator.engine import EngineConfig, SimEngine  # noqa: E402
from resem3d.simulator.scripted import Expert  # noqa: E402
from resem3d.simulator.tasks import task_names  # noqa: E402

IMPLEMENTED = task_names()


@pytest.fixture(scope="module")
def sim():
    # no distractors here: the scripted experts check the tasks' success conditions from ground
    # truth and do not steer around clutter (test_clutter.py covers scenes with distractors)
    return SimEngine(EngineConfig(render=False, distractors=[0, 0]))


@pytest.mark.parametrize("task", IMPLEMENTED)
def test_expert_succeeds_and_idle_fails(sim, task):
    sim.reset(task, seed=0)
    for _ in range(int(3.0 / sim.control_dt)):
        sim.step(None)
    ok, details = sim.evaluate()
    assert not ok, f"{task}: doing nothing succeeded: {details}"
    sim.reset(task, seed=0)
    sim.task.demo(Expert(sim))
    ok, details = sim.evaluate()
    assert ok, f"{task}: scripted expert failed: {details}"


def test_reset_is_deterministic_per_seed(sim):
    def layout(seed):
        info = sim.reset("mug_to_plate", seed=seed)
        for _ in range(5):
            sim.step(np.full(7, 0.1))
        return np.array([o.position + o.quat for o in info.objects]), sim.robot.q.copy()

    a, qa = layout(3)
    b, qb = layout(3)
    c, _ = layout(4)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(qa, qb)
    assert not np.allclose(a, c)


def test_command_safety(sim):
    sim.reset("flask_onto_stirrer", seed=0)
    with pytest.raises(ValueError, match="NaN"):
        sim.step(np.array([0, 0, np.nan, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="expected 7"):
        sim.step(np.zeros(6))
    assert sim.robot.stats.rejected == 2
    q0 = sim.robot.q.copy()
    sim.step(np.array([100.0, 0, 0, 0, 0, 0, 0]))
    assert sim.robot.stats.clamped == 1
    moved = sim.robot.q[0] - q0[0]
    limit = sim.robot.vmax[0] * sim.control_dt
    assert 0.5 * limit < moved < 1.1 * limit


def test_zero_command_holds_still(sim):
    sim.reset("mug_to_plate", seed=1)
    q0 = sim.robot.q.copy()
    for _ in range(40):
        sim.step(None)
    assert np.max(np.abs(sim.robot.q - q0)) < 2e-3


def test_disturbance_moves_target_once(sim):
    sim.reset("mug_to_plate", seed=2, setting="disturbance")
    start = sim.task.position("mug")
    x = Expert(sim)
    c, _, _ = sim.task.region("mug", "handle")
    x.goto(c + [0, 0, 0.25], strict=False, max_s=4.0)
    assert not sim.disturbed
    x.goto(c + [0, 0, 0.10], strict=False, max_s=4.0)
    assert sim.disturbed
    moved = np.linalg.norm((sim.task.position("mug") - start)[:2])
    assert 0.045 <= moved <= 0.105


def test_assisted_grasp_attaches_only_while_the_fingers_close(sim, monkeypatch):
    """A gripper closed on nothing that later presses both fingers on a part does not grasp it
    (a toaster's lever was lifted back out of its latch that way); a fresh close does."""
    sim.reset("press_toaster_lever", seed=0)
    sim.set_gripper(True)
    for _ in range(int(1.0 / sim.control_dt)):      # closes fully in the air
        sim.step(None)
    assert sim.attachment is None
    lever = ("toaster", "lever")
    # now both fingers touch the lever, spread a little by its edge
    monkeypatch.setattr(sim, "touching", lambda: {"left": {lever}, "right": {lever}})
    monkeypatch.setattr(type(sim.robot), "gripper_opening", property(lambda self: 0.01))
    sim.step(None)
    assert sim.attachment is None
    sim.set_gripper(False)
    sim.step(None)
    sim.set_gripper(True)                             # closing on it: grasped
    sim.step(None)
    assert sim.attachment is not None and (sim.attachment.obj, sim.attachment.link) == lever


def test_an_attached_object_holds_the_fingers_at_its_width(sim):
    """The assisted grasp's drive holds the object; the fingers stop where they were when it attached
    (else they close through it and the gripper reads as empty while it holds the object)."""
    sim.reset("mug_to_plate", seed=0)
    for _ in range(int(0.5 / sim.control_dt)):
        sim.step(None)
    sim.set_gripper(True)
    width = sim.robot.gripper_opening
    assert width > 0.03
    mug = sim.objects["mug"]
    sim._attach("mug", "body", mug.links["body"])
    for k in range(int(1.0 / sim.control_dt)):
        if k % 5 == 0:
            sim.set_gripper(True)                     # the controller repeats its close command
        sim.step(None)
    assert sim.attachment is not None
    assert abs(sim.robot.gripper_opening - width) < 0.004, (sim.robot.gripper_opening, width)
    sim.set_gripper(False)
    for _ in range(int(0.5 / sim.control_dt)):
        sim.step(None)
    assert sim.attachment is None and sim.robot.gripper_opening > width - 0.004
