"""SAPIEN CPU settling, the energy's terms, and the executors (inline, process, ray, gpu's error)."""

import numpy as np
import pytest
import trimesh

from resem3d.reconstruction.energy import EnergyWeights, energy_terms, rotation_angle, total_energy
from resem3d.reconstruction.executors import SettleProblem, evaluate_chunk, make_executor
from resem3d.reconstruction.meshes import BackendUnavailable
from resem3d.reconstruction.physics import BatchScene, BodySpec, settle_separately

BOX = trimesh.creation.box((0.1, 0.1, 0.1)).vertices


def _T(x=0.0, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_a_box_falls_onto_the_ground_and_one_on_a_pinned_support_stays():
    bodies = [BodySpec("table", trimesh.creation.box((0.6, 0.6, 0.4)).vertices, dynamic=False), BodySpec("a", BOX)]
    scene = BatchScene(bodies, [_T(0, 0, 0.2)], copies=3)
    placed = np.array([[_T(0, 0, 0.455)], [_T(0, 0, 1.45)], [_T(1.0, 0, 0.3)]])   # on the table, 1 m above it, off it
    out = scene.settle(placed)
    z = out.settled[:, 0, 2, 3]
    assert z[0] == pytest.approx(0.452, abs=2e-3)        # table top 0.4 + 1 mm skin + half size
    assert z[1] == pytest.approx(0.452, abs=2e-3)        # fell 1 m onto it
    assert z[2] == pytest.approx(0.05, abs=2e-3)         # fell beside it onto the ground (rests exactly on z = 0)
    assert np.linalg.norm(out.velocity[1]) > 1.5         # still falling at step 15 (0.25 s; lands at 0.45 s)
    assert np.linalg.norm(out.velocity[0]) < 0.05
    # the same in one scene per candidate
    sep = settle_separately(bodies, [_T(0, 0, 0.2)], placed)
    assert np.allclose(sep.settled[:, 0, :3, 3], out.settled[:, 0, :3, 3], atol=2e-3)


def test_energy_terms_and_official_weights():
    placed = np.array([[_T(0, 0, 1.0), _T(1, 0, 0)]])
    settled = placed.copy()
    settled[0, 0, 2, 3] = 0.5                                           # drops 0.5 m
    settled[0, 1, :3, :3] = trimesh.transformations.rotation_matrix(0.3, [0, 1, 0])[:3, :3]
    ref = np.array([_T(0, 0, 0.4), _T(1, 0, 0)])
    vel = np.array([[[0, 0, -2.0], [0, 0, 0]]])
    t = energy_terms(placed, settled, vel, ref, [2], [1])[0]
    assert t == pytest.approx([0.5, 0.3, 0.1, 0.3, 2.0, 2, 1])
    assert total_energy(t[None])[0] == pytest.approx(0.5 + 0.3 + 6 * 0.1 + 0.3 + 2.0 + 0.5 * 2 + 0.5 * 1)
    assert EnergyWeights().vector().tolist() == [1, 1, 6, 1, 1, 0.5, 0.5]
    R = trimesh.transformations.rotation_matrix(1e-6, [1, 0, 0])[:3, :3]
    assert rotation_angle(np.eye(3), R) == pytest.approx(1e-6, rel=1e-6)


def _problem():
    bodies = [BodySpec("base", trimesh.creation.box((0.4, 0.4, 0.2)).vertices, dynamic=False), BodySpec("a", BOX),
              BodySpec("b", BOX)]
    ref = np.array([_T(-0.1, 0, 0.255), _T(0.1, 0, 0.255)])
    return SettleProblem(bodies, [_T(0, 0, 0.1)], ref, [(0, 1), (0, 2), (1, 2)])


def _candidates():
    ok = np.array([_T(-0.1, 0, 0.255), _T(0.1, 0, 0.255)])
    overlap = np.array([_T(-0.02, 0, 0.255), _T(0.02, 0, 0.255)])     # a and b interpenetrate
    high = np.array([_T(-0.1, 0, 0.4), _T(0.1, 0, 0.4)])
    return np.array([ok, overlap, high, ok])


def test_inline_scores_a_good_placement_lowest():
    ev = evaluate_chunk(_problem(), _candidates())
    assert ev.energy[0] < 0.05 and ev.energy[3] == pytest.approx(ev.energy[0], abs=0.02)
    assert ev.terms[1, 6] == 1 and ev.energy[1] > ev.energy[0] + 0.4       # one pair at placement
    assert ev.energy[2] > ev.energy[0] + 0.25 and ev.terms[2, 0] == pytest.approx(0.29, abs=0.01)   # falls 2 x 14.5 cm


def test_process_pool_matches_inline():
    ex = make_executor("process", workers=2, shared=False)
    try:
        a = ex.evaluate(_problem(), _candidates())
    finally:
        ex.close()
    b = evaluate_chunk(_problem(), _candidates())
    assert np.allclose(a.energy, b.energy, atol=0.02) and a.settled.shape == (4, 2, 4, 4)


def test_ray_executor_on_a_local_head():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        ex = make_executor("ray", workers=1, shared=False)
        a = ex.evaluate(_problem(), _candidates())
        ex.close()
    finally:
        ray.shutdown()
    b = evaluate_chunk(_problem(), _candidates())
    assert np.allclose(a.energy, b.energy, atol=0.02)


def test_gpu_executor_says_what_is_missing_without_cuda():
    import ctypes.util
    import os

    if ctypes.util.find_library("cuda") or os.path.exists("/usr/lib/x86_64-linux-gnu/libcuda.so.1"):
        pytest.skip("a CUDA driver is present")
    with pytest.raises(BackendUnavailable, match="CUDA"):
        make_executor("gpu", shared=False)
