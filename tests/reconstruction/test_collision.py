"""The batched GJK against hand-made cases (boxes touching / overlapping / apart, spheres)
and against a linear-programming intersection test on random hulls."""

import numpy as np
import trimesh
from scipy.optimize import linprog

from resem3d.reconstruction.collision import count_collisions, gjk_intersect, pair_collisions


def _T(x=0.0, y=0.0, z=0.0, yaw=0.0):
    T = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    T[:3, 3] = (x, y, z)
    return T


BOX = trimesh.creation.box((0.2, 0.2, 0.2)).vertices


def test_boxes_touching_overlapping_and_apart():
    hulls = [BOX, BOX]
    cases = {"touching": (0.2, True), "overlapping": (0.15, True), "apart 1 mm": (0.201, False), "far": (1.0, False)}
    poses = np.array([[_T(), _T(x=dx)] for dx, _ in cases.values()])
    got = pair_collisions(hulls, poses)[:, 0]
    assert got.tolist() == [want for _, want in cases.values()]
    # a box turned 45° reaches 0.1·√2 = 0.1414 from its centre
    rot = np.array([[_T(), _T(x=0.245, yaw=np.pi / 4)], [_T(), _T(x=0.235, yaw=np.pi / 4)]])
    assert pair_collisions(hulls, rot)[:, 0].tolist() == [False, True]


def test_sphere_pair():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.1).vertices
    r_in = 0.1 * np.cos(np.radians(180 / 40))      # the polyhedron lies between this and 0.1
    poses = np.array([[_T(), _T(x=2 * 0.1 + 0.002)], [_T(), _T(x=2 * r_in - 0.002)], [_T(), _T(0.1, 0.1, 0.05)]])
    assert pair_collisions([s, s], poses)[:, 0].tolist() == [False, True, True]


def test_count_collisions_sums_pairs_per_candidate():
    poses = np.array([[_T(), _T(x=0.1), _T(x=0.15)], [_T(), _T(x=1), _T(x=2)]])
    assert count_collisions([BOX] * 3, poses).tolist() == [3, 0]
    assert count_collisions([BOX] * 3, poses, [(0, 2)]).tolist() == [1, 0]


def _lp_intersect(A, B):
    na, nb = len(A), len(B)
    Aeq = np.zeros((5, na + nb))
    Aeq[:3, :na], Aeq[:3, na:] = A.T, -B.T
    Aeq[3, :na] = Aeq[4, na:] = 1
    r = linprog(np.zeros(na + nb), A_eq=Aeq, b_eq=[0, 0, 0, 1, 1], bounds=(0, None), method="highs")
    return r.status == 0


def test_gjk_agrees_with_linear_programming_on_random_hulls():
    rng = np.random.default_rng(3)
    A = [rng.normal(size=(10, 3)) * rng.uniform(0.05, 0.3) for _ in range(150)]
    B = [rng.normal(size=(10, 3)) * rng.uniform(0.05, 0.3) + rng.normal(size=3) * 0.3 for _ in range(150)]
    truth = np.array([_lp_intersect(a, b) for a, b in zip(A, B)])
    assert 0.2 < truth.mean() < 0.8
    assert (gjk_intersect(np.array(A), np.array(B)) == truth).all()
