"""The CEM update on a known function, the groups of the local stage, and both stages
repairing a hand-made scene (an object floating, one interpenetrating its neighbour)."""

import numpy as np
import pytest
import trimesh

from resem3d.reconstruction.cem import (CEMConfig, SceneState, axis_angle_matrix, cem, local_groups,
                                        optimise_scene, perturb)
from resem3d.reconstruction.collision import pair_collisions
from resem3d.reconstruction.executors import Evaluation, make_executor
from resem3d.reconstruction.scene_tree import Edge, SceneTree


def _quadratic(target):
    def ev(X):
        E = ((X - target) ** 2).sum(1)
        return Evaluation(E, np.zeros((len(X), 7)), np.zeros((len(X), 1, 4, 4)))
    return ev


def test_cem_converges_keeps_the_best_ever_and_reports_each_iteration():
    target = np.array([0.03, -0.02, 0.0, 0.0, 0.0, 0.04])
    seen = []
    res = cem(_quadratic(target), 1, CEMConfig(population=64, iterations=15, episodes=2, threshold=1e-6),
              progress=lambda it, e: seen.append((it, e)))
    assert np.abs(res.best_x - target).max() < 0.01
    assert [s[0] for s in seen] == list(range(1, len(seen) + 1)) and len(seen) == res.iterations
    assert all(a >= b for a, b in zip(res.history, res.history[1:]))           # best-ever never worsens
    # early stop: the mean (0) is sampled first and is already below the threshold
    res0 = cem(_quadratic(np.zeros(6)), 1, CEMConfig(population=8, iterations=15))
    assert res0.iterations == 1 and res0.best_energy == 0.0
    assert CEMConfig(population=2048).n_elite == 51 and CEMConfig(population=64).n_elite == 4


def test_perturbation_frames():
    ref = np.eye(4)[None].repeat(2, 0)
    ref[1, :3, :3] = axis_angle_matrix(np.array([0, 0, np.pi / 2]))
    X = np.array([[0.1, 0, 0, 0, 0, 0.2, 0, 0, 0, 0.3, 0, 0]])
    P = perturb(ref, X, body_frame=True)
    assert np.allclose(P[0, 0, :3, 3], [0.1, 0, 0])
    assert np.allclose(P[0, 1, :3, :3], ref[1, :3, :3] @ axis_angle_matrix(np.array([0.3, 0, 0])))
    assert np.allclose(perturb(ref, X, body_frame=False)[0, 1, :3, :3], axis_angle_matrix(np.array([0.3, 0, 0])) @ ref[1, :3, :3])
    assert np.allclose(axis_angle_matrix(np.zeros(3)), np.eye(3))


def test_local_groups_are_parents_with_movable_children_deepest_first():
    t = SceneTree(["table", "tray", "cup", "book", "lamp", "bulb"],
                  [Edge("table", "floor"), Edge("tray", "table"), Edge("cup", "tray"), Edge("book", "table"),
                   Edge("lamp", "ceiling", "hang", "fixed"), Edge("bulb", "lamp", "hang", "fixed")])
    fixed = {n for n in t.nodes if t.is_fixed(n)}
    groups = local_groups(t, lambda n: n not in fixed and n not in t.roots)
    assert groups == [["tray", "cup"], ["table", "tray", "book"]]


def _T(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_both_stages_fix_a_floating_and_an_interpenetrating_object():
    box = lambda *e: trimesh.creation.box(e).vertices  # noqa: E731
    hulls = {"table": box(0.6, 0.4, 0.3), "a": box(0.1, 0.1, 0.1), "b": box(0.1, 0.1, 0.1), "c": box(0.2, 0.2, 0.2),
             "d": box(0.2, 0.2, 0.2)}
    ref = {"table": _T(0, 0, 0.15), "a": _T(0.0, 0, 0.355), "b": _T(0.06, 0, 0.355),    # a and b overlap by 4 cm
           "c": _T(1.0, 0, 0.1), "d": _T(1.0, 0.19, 0.1)}                               # c and d overlap by 1 cm
    tree = SceneTree(list(hulls), [Edge("table", "floor"), Edge("a", "table"), Edge("b", "table"), Edge("c", "floor"),
                                   Edge("d", "floor")])
    names = list(hulls)
    H = [hulls[n] for n in names]
    assert pair_collisions(H, np.array([ref[n] for n in names])).sum() == 2
    steps = []
    poses, info = optimise_scene(SceneState(hulls, ref, tree, set()), make_executor("inline"),
                                 CEMConfig(population=32, iterations=8, episodes=1, seed=1),
                                 progress=lambda stage, f, **d: steps.append((stage, d["energy"])))
    assert pair_collisions(H, np.array([poses[n] for n in names])).sum() == 0
    assert {s for s, _ in steps} == {"optimise_local", "optimise_joint"}
    assert info["local"][0]["root"] == "table" and info["joint"]["entities"] == ["table", "c", "d"]
    for n in names:      # everything stays near its reconstructed place, on its support
        assert np.linalg.norm(poses[n][:3, 3] - ref[n][:3, 3]) < 0.08
    assert poses["a"][2, 3] == pytest.approx(0.352, abs=4e-3) and poses["c"][2, 3] == pytest.approx(0.1, abs=3e-3)


def test_patience_stops_a_stage_on_a_plateau():
    flat = lambda X: Evaluation(np.full(len(X), 1.0), np.zeros((len(X), 7)), np.zeros((len(X), 1, 4, 4)))  # noqa: E731
    res = cem(flat, 2, CEMConfig(population=8, iterations=15, episodes=2, patience=3))
    assert res.iterations == 4
    assert cem(flat, 2, CEMConfig(population=8, iterations=15, episodes=2)).iterations == 30     # official: all


class _SlideExecutor:
    """A fake settle: a candidate whose x > 0.05 slides 5 cm along x over a re-settle."""

    def evaluate(self, problem, placed):
        out = np.array(placed, float)
        out[..., 0, 3] += np.where(out[..., 0, 3] > 0.05, 0.05, 0.0)
        return Evaluation(np.zeros(len(out)), np.zeros((len(out), 7)), out)


def test_verify_prefers_no_settled_collision_then_fewest_unsettled_then_energy():
    from resem3d.reconstruction.cem import CEMResult, verify
    from resem3d.reconstruction.executors import SettleProblem
    from resem3d.reconstruction.physics import BodySpec

    problem = SettleProblem([BodySpec("a", trimesh.creation.box((0.1, 0.1, 0.1)).vertices)], [], np.eye(4)[None], [])
    settled = np.tile(np.eye(4), (4, 1, 1, 1))
    settled[:, 0, 0, 3] = [0.1, 0.0, 0.0, 0.2]          # the best-energy candidate (0) slides in the longer settle
    terms = np.zeros((4, 7))
    terms[1, 5] = 1                                     # candidate 1 stays put but collides when settled
    res = CEMResult(np.zeros(6), 0.1, terms[0], settled[0], pool_x=np.arange(4)[:, None] * np.ones(6),
                    pool_energy=np.array([0.1, 0.2, 0.3, 0.4]), pool_terms=terms, pool_settled=settled)
    out = verify(_SlideExecutor(), problem, res, CEMConfig(verify_pool=4))
    assert out["unsettled"] == [1, 0, 0, 1] and out["best_unsettled_before"] == 1
    assert out["index"] == 2 and res.best_energy == 0.3 and np.allclose(res.best_x, 2.0)
    assert np.allclose(res.best_settled, settled[2]) and np.allclose(out["resettled"], settled[2])


def test_cem_pool_keeps_the_lowest_energies_seen():
    target = np.array([0.03, -0.02, 0.0, 0.0, 0.0, 0.04])
    res = cem(_quadratic(target), 1, CEMConfig(population=16, iterations=5, episodes=1, threshold=0, verify_pool=6))
    assert len(res.pool_x) == 6 and np.all(np.diff(res.pool_energy) >= 0)
    assert res.pool_energy[0] == res.best_energy and np.allclose(res.pool_x[0], res.best_x)


class _RecordingExecutor:
    """Settles nothing (every candidate rests where placed, energy 0) and records the problems."""

    def __init__(self):
        self.problems = []

    def evaluate(self, problem, placed):
        self.problems.append(problem)
        P = len(placed)
        return Evaluation(np.zeros(P), np.zeros((P, 7)), np.array(placed, float))


def test_joint_steps_lengthen_only_the_joint_settle_and_verification_settles_120_steps():
    box = trimesh.creation.box((0.1, 0.1, 0.1)).vertices
    hulls = {"a": box, "b": box}
    tree = SceneTree(["a", "b"], [Edge("a", "floor"), Edge("b", "a")])
    ex = _RecordingExecutor()
    optimise_scene(SceneState(hulls, {"a": _T(0, 0, 0.05), "b": _T(0, 0, 0.155)}, tree, set()), ex,
                   CEMConfig(population=8, iterations=2, episodes=1, joint_steps=120, verify_pool=4))
    steps = [(p.key.endswith("/verify"), p.params.total_steps, len(p.reference)) for p in ex.problems]
    assert steps == [(False, 60, 1), (True, 120, 1), (False, 120, 2), (True, 120, 2)]
