"""Seeded distractors (clutter.py): the exclusion rule, the placement rule, and scenes built with them."""

import math

import numpy as np
import pytest

from resem3d.simulator.clutter import (CLEARANCE, NEAR_GAP, Footprint, allowed_assets, footprint, on_workspace,
                                       sample_place)
from resem3d.simulator.engine import EngineConfig, SimEngine
from resem3d.simulator.objects import quat_to_matrix
from resem3d.config import ConfigError


def test_an_asset_that_names_a_task_object_is_excluded():
    assert allowed_assets("household", ["mug", "plate"]) == ["pen_holder", "vase"]
    assert "pen_holder" not in allowed_assets("household", ["pen", "holder"])       # token 'pen' / 'holder'
    chem = allowed_assets("chemistry", ["tube", "rack"])
    assert "test_tube_rack" not in chem and "beaker" in chem
    assert "erlenmeyer_flask" not in allowed_assets("chemistry", ["flask", "stirrer"])
    assert "magnetic_stirrer" not in allowed_assets("chemistry", ["flask", "stirrer"])
    with pytest.raises(ValueError, match="scene kind"):
        allowed_assets("garage", [])


def test_a_place_keeps_the_clearance_the_workspace_and_the_near_gap():
    rng = np.random.default_rng(0)
    anchor = Footprint(0.5, 0.0, 0.06, 0.04)
    placed = [anchor, Footprint(0.5, 0.2, 0.08, 0.08)]
    shape = Footprint(0.0, 0.0, 0.04, 0.03)
    for _ in range(200):
        f = sample_place(rng, shape, placed, near=anchor)
        assert f is not None and on_workspace(f)
        assert all(f.gap(o) >= CLEARANCE - 1e-12 for o in placed)
        assert NEAR_GAP[0] - 1e-12 <= f.gap(anchor) <= NEAR_GAP[1] + 1e-12
        assert (f.hx, f.hy) == (0.04, 0.03)
    # a full table gives no place rather than an overlap
    wall = [Footprint(x, y, 0.05, 0.05) for x in np.arange(0.2, 0.9, 0.1) for y in np.arange(-0.5, 0.55, 0.1)]
    assert sample_place(np.random.default_rng(2), shape, wall) is None


def test_rectangle_gaps_hand_computed():
    a = Footprint(0.0, 0.0, 0.1, 0.1)
    assert Footprint(0.3, 0.0, 0.1, 0.1).gap(a) == pytest.approx(0.1)          # side by side
    assert Footprint(0.3, 0.4, 0.1, 0.1).gap(a) == pytest.approx(math.hypot(0.1, 0.2))   # corner to corner
    assert Footprint(0.15, 0.05, 0.1, 0.1).gap(a) == pytest.approx(-0.05)      # overlap: minus the smaller
    assert not on_workspace(Footprint(0.1, 0.0, 0.05, 0.05))                   # on the robot's base
    assert on_workspace(Footprint(0.5, 0.0, 0.05, 0.05))


def test_the_distractor_setting_is_checked():
    assert EngineConfig(render=False).distractors == [2, 5]
    assert EngineConfig(render=False).depth_noise and EngineConfig(render=False).robot_visuals == "full"
    for bad in ([3, 2], [-1, 2], [0, 9], [1]):
        with pytest.raises(ConfigError, match="distractors"):
            EngineConfig(render=False, distractors=bad)


@pytest.fixture(scope="module")
def sim():
    return SimEngine(EngineConfig(render=False))


@pytest.mark.parametrize("task", ["mug_to_plate", "tube_into_rack", "open_drawer"])
def test_scenes_hold_two_to_five_distractors_at_rest_without_overlaps(sim, task):
    counts = set()
    for seed in (100, 101, 102, 103):
        sim.reset(task, seed)
        counts.add(len(sim.clutter))
        assert 2 <= len(sim.clutter) <= 5
        prints = {n: footprint(o) for n, o in sim.objects.items()}
        names = sorted(prints)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                if a in sim.clutter or b in sim.clutter:
                    assert prints[a].gap(prints[b]) >= CLEARANCE - 0.005, (seed, a, b)   # 5 mm: settling
        for n in sim.clutter:
            o = sim.objects[n]
            assert abs(float(o.pose.p[2])) < 0.01 and quat_to_matrix(o.pose.q)[2, 2] > math.cos(math.radians(5))
        target = prints[sim.task.target]
        assert min(prints[n].gap(target) for n in sim.clutter) <= NEAR_GAP[1] + 0.005   # one is near the target
        assert not sim.evaluate()[0]
    assert len(counts) > 1                              # the count follows the seed


def test_clutter_is_seeded_and_leaves_the_task_layout_alone(sim):
    sim.reset("mug_to_plate", 104)
    first = {n: np.asarray(o.pose.p, float).copy() for n, o in sim.objects.items()}
    sim.reset("mug_to_plate", 104)
    again = {n: np.asarray(o.pose.p, float).copy() for n, o in sim.objects.items()}
    assert first.keys() == again.keys() and all(np.allclose(first[n], again[n], atol=1e-4) for n in first)
    kind = SimEngine(EngineConfig(render=False, distractors=[0, 0]))
    kind.reset("mug_to_plate", 104)
    assert kind.clutter == [] and set(kind.objects) == {"mug", "plate"}
    for n in ("mug", "plate"):
        assert np.allclose(np.asarray(kind.objects[n].pose.p)[:2], first[n][:2], atol=2e-3)


def test_arm_distractor_contacts_are_counted(sim):
    import sapien

    sim.reset("mug_to_plate", 100)
    name = sim.clutter[0]
    obj = sim.objects[name]
    for _ in range(3):                             # resting on the table, away from the arm
        sim.step()
    assert sim.clutter_contacts == {}
    hand = np.asarray(sim.robot.hand.entity.pose.p, float)
    obj.set_pose(sapien.Pose(list(hand - np.array([0.0, 0.0, 0.05])), [1, 0, 0, 0]))   # into the hand
    for _ in range(3):
        sim.step()
    touches = sim.clutter_contacts.get(name, 0)
    assert touches >= 1 and set(sim.clutter_contacts) == {name}
    obj.set_pose(sapien.Pose([0.7, 0.4, 0.0], [1, 0, 0, 0]))
    for _ in range(5):                             # away again: no new touch
        sim.step()
    assert sim.clutter_contacts.get(name) == touches
