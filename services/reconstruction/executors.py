"""Executors: evaluate a batch of candidate placements -> energies.

Interface: `executor.evaluate(problem, placed) -> Evaluation`, where `problem` is a
`SettleProblem` (the bodies, which are static and where, the reference poses, which
pairs count for penetration) and `placed` the (P, n_dyn, 4, 4) candidate poses of its
dynamic bodies. Every executor returns the same numbers for the same candidates up to
PhysX's floating-point order.

| name | where | population (CEM default) |
|---|---|---|
| `inline` | this process, one `BatchScene` per problem (cached) | 64 |
| `process` (CPU default) | a pool of `workers` spawned processes (concurrent.futures, multiprocessing "spawn"); the candidates are split in contiguous chunks, one per worker; each worker caches its scene per problem | 64 |
| `gpu` | SAPIEN GPU PhysX: one sub-scene per candidate in one `PhysxGpuSystem` (`set_scene_offset`), poses written to / read from its CUDA buffers through torch | 2048 (official) |
| `ray` | Ray actors (one per worker, each caching scenes) on the cluster at `ray_address` ("auto", "ray://host:port", or "local" for an in-process head); a running `ray.init` is reused | 64 |

`make_executor(name, workers=..., ray_address=...)` builds one; `default_population(name)`
gives the population above.
"""

from __future__ import annotations

import atexit
import os
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from resem3d import config as cfg
from resem3d.reconstruction.collision import pair_collisions
from resem3d.reconstruction.energy import EnergyWeights, energy_terms, total_energy
from resem3d.reconstruction.meshes import BackendUnavailable
from resem3d.reconstruction.physics import BatchScene, BodySpec, PhysicsParams

CPU_POPULATION = 64
GPU_POPULATION = 2048


@dataclass
class SettleProblem:
    """What one CEM stage evaluates.

    bodies: every loaded body (static ones: pinned group roots, fixed objects, movable
    ancestors on the support chain, at `static_poses` in their order of appearance);
    reference: (n_dyn, 4, 4) o_j / q_orig per dynamic body; pen_pairs: index pairs into
    `bodies` counted by the penetration terms; place_pen: count them at placement too.
    """

    bodies: list[BodySpec]
    static_poses: list[np.ndarray]
    reference: np.ndarray
    pen_pairs: list[tuple[int, int]]
    place_pen: bool = True
    params: PhysicsParams = field(default_factory=PhysicsParams)
    weights: EnergyWeights = field(default_factory=EnergyWeights)
    ground_z: float | None = 0.0
    key: str = field(default_factory=lambda: uuid.uuid4().hex)

    @property
    def dynamic_index(self) -> list[int]:
        return [i for i, b in enumerate(self.bodies) if b.dynamic]

    @property
    def static_index(self) -> list[int]:
        return [i for i, b in enumerate(self.bodies) if not b.dynamic]


@dataclass
class Evaluation:
    energy: np.ndarray            # (P,)
    terms: np.ndarray             # (P, 7), energy.TERM_NAMES
    settled: np.ndarray           # (P, n_dyn, 4, 4)

    @staticmethod
    def concat(parts: list["Evaluation"]) -> "Evaluation":
        return Evaluation(np.concatenate([p.energy for p in parts]), np.concatenate([p.terms for p in parts]),
                          np.concatenate([p.settled for p in parts]))


def all_poses(problem: SettleProblem, dyn_poses: np.ndarray) -> np.ndarray:
    """(P, n_bodies, 4, 4): the statics' fixed poses with the candidates' dynamic ones."""
    P = len(dyn_poses)
    out = np.empty((P, len(problem.bodies), 4, 4))
    for k, i in enumerate(problem.static_index):
        out[:, i] = problem.static_poses[k]
    out[:, problem.dynamic_index] = dyn_poses
    return out


def score(problem: SettleProblem, placed: np.ndarray, velocity: np.ndarray, settled: np.ndarray) -> Evaluation:
    """Energies from the settle results (collision counts by the hull GJK)."""
    hulls = [b.parts if b.parts else b.hull for b in problem.bodies]
    pen_s = pair_collisions(hulls, all_poses(problem, settled), problem.pen_pairs).sum(1)
    pen_p = (pair_collisions(hulls, all_poses(problem, placed), problem.pen_pairs).sum(1)
             if problem.place_pen else np.zeros(len(placed)))
    terms = energy_terms(placed, settled, velocity, problem.reference, pen_s, pen_p)
    return Evaluation(total_energy(terms, problem.weights), terms, settled)


_SCENES: "OrderedDict[tuple[str, int], BatchScene]" = OrderedDict()


def evaluate_chunk(problem: SettleProblem, placed: np.ndarray) -> Evaluation:
    """Settle and score candidates in this process, reusing a cached scene for the problem."""
    placed = np.asarray(placed, float)
    P = len(placed)
    key = (problem.key, P)
    scene = _SCENES.get(key)
    if scene is None:
        stale = [k for k in _SCENES if k[0] == problem.key and k[1] >= P]
        if stale:
            scene = _SCENES[stale[0]]
        else:
            scene = BatchScene(problem.bodies, problem.static_poses, P, problem.params, problem.ground_z)
            _SCENES[key] = scene
            while len(_SCENES) > 6:
                _SCENES.popitem(last=False)
    out = scene.settle(placed)
    return score(problem, placed, out.velocity, out.settled)


def _chunks(n: int, k: int) -> list[slice]:
    k = max(1, min(k, n))
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(edges[i], edges[i + 1]) for i in range(k) if edges[i + 1] > edges[i]]


class InlineExecutor:
    name = "inline"
    population = CPU_POPULATION

    def __init__(self, workers: int = 1, **_) -> None:
        self.workers = 1

    def evaluate(self, problem: SettleProblem, placed: np.ndarray) -> Evaluation:
        return evaluate_chunk(problem, placed)

    def close(self) -> None:
        pass


def _worker_init() -> None:
    from resem3d.jobs.worker import die_with_parent

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    die_with_parent()  # a pool worker never outlives the job (or script) that started it


class ProcessExecutor:
    """A spawned process pool; each worker settles a contiguous chunk of the candidates."""

    name = "process"
    population = CPU_POPULATION

    def __init__(self, workers: int = 2, **_) -> None:
        import concurrent.futures as cf
        import multiprocessing as mp

        self.workers = max(1, int(workers))
        self.pool = cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)

    def evaluate(self, problem: SettleProblem, placed: np.ndarray) -> Evaluation:
        placed = np.asarray(placed, float)
        futs = [self.pool.submit(evaluate_chunk, problem, placed[s]) for s in _chunks(len(placed), self.workers)]
        return Evaluation.concat([f.result() for f in futs])

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray actors, one per worker, each with its own scene cache."""

    name = "ray"
    population = CPU_POPULATION

    def __init__(self, workers: int = 2, ray_address: str = "", **_) -> None:
        try:
            import ray
        except ImportError:
            raise BackendUnavailable("executor 'ray' needs the optional 'ray' package (pip install ray==2.60.0)") from None
        self.ray = ray
        if not ray.is_initialized():
            if not ray_address:
                raise BackendUnavailable("executor 'ray' needs ray_address ('auto', 'ray://host:port' or 'local'), "
                                         "or ray.init() called before")
            if ray_address == "local":
                ray.init(num_cpus=max(1, int(workers)), include_dashboard=False)
            else:
                ray.init(address=ray_address)
        self.workers = max(1, int(workers))
        actor = ray.remote(num_cpus=1)(_RayWorker)
        self.actors = [actor.remote() for _ in range(self.workers)]

    def evaluate(self, problem: SettleProblem, placed: np.ndarray) -> Evaluation:
        placed = np.asarray(placed, float)
        ref = self.ray.put(problem)
        parts = [a.evaluate.remote(ref, placed[s]) for a, s in zip(self.actors, _chunks(len(placed), self.workers))]
        return Evaluation.concat(self.ray.get(parts))

    def close(self) -> None:
        for a in self.actors:
            self.ray.kill(a)
        self.actors = []


class _RayWorker:
    def evaluate(self, problem: SettleProblem, placed: np.ndarray) -> Evaluation:
        return evaluate_chunk(problem, placed)


class GpuExecutor:
    """SAPIEN GPU PhysX: one sub-scene per candidate, all stepped together on the GPU.

    Per problem: `PhysxGpuSystem("cuda")`, one `sapien.Scene([px])` per candidate with
    `px.set_scene_offset(scene, offset)` set before its bodies are added, then
    `px.gpu_init()`. Per evaluation: the candidates' poses (+ the scene offsets: the CUDA
    buffers hold PhysX's global frame) and zero velocities are written into
    `px.cuda_rigid_body_data` (rows [p(3), q wxyz(4), v(3), ω(3)] at each body's
    `gpu_pose_index`, as ManiSkill 3 does) and applied with `gpu_apply_rigid_dynamic_data()`;
    after 15 steps and after 60 the buffer is fetched (`gpu_fetch_rigid_dynamic_data()`).
    Not run here (no GPU on this machine): the code path follows SAPIEN 3.0.3's API. Needs a CUDA GPU,
    PhysX's GPU library (`sapien.physx.enable_gpu()`) and torch for the buffers.
    """

    name = "gpu"
    population = GPU_POPULATION

    def __init__(self, workers: int = 1, **_) -> None:
        import ctypes.util

        if ctypes.util.find_library("cuda") is None and not os.path.exists("/usr/lib/x86_64-linux-gnu/libcuda.so.1"):
            raise BackendUnavailable("executor 'gpu' needs a CUDA GPU and its driver (libcuda); none found here — "
                                     "use executor='process' on CPU")
        try:
            import torch
        except ImportError:
            raise BackendUnavailable("executor 'gpu' needs torch (CUDA build) to read SAPIEN's GPU buffers") from None
        if not torch.cuda.is_available():
            raise BackendUnavailable("executor 'gpu': torch sees no CUDA device")
        import sapien

        try:
            sapien.physx.enable_gpu()
        except Exception as exc:      # the GPU PhysX library is fetched on first use
            raise BackendUnavailable(f"executor 'gpu': SAPIEN could not enable GPU PhysX: {exc}") from None
        self.torch = torch
        self.sapien = sapien
        self.workers = 1
        self._cache: dict = {}

    def _build(self, problem: SettleProblem, P: int):
        from resem3d.reconstruction.physics import add_body, add_ground

        sapien, torch = self.sapien, self.torch
        p = problem.params
        before = sapien.physx.get_scene_config()
        sapien.physx.set_scene_config(gravity=np.array([0, 0, -9.81], np.float32), enable_tgs=True)
        try:
            px = sapien.physx.PhysxGpuSystem("cuda")
        finally:
            sapien.physx.set_scene_config(before)
        px.set_timestep(p.timestep / p.substeps)
        reach = max(float(np.linalg.norm(b.hull, axis=1).max()) for b in problem.bodies)
        spacing = max(5.0, 4 * reach + 2.0)
        cols = int(np.ceil(np.sqrt(P)))
        offsets = np.array([[(c % cols) * spacing, (c // cols) * spacing, 0.0] for c in range(P)], np.float32)
        scenes, comps = [], []
        stat = [b for b in problem.bodies if not b.dynamic]
        dyn = [b for b in problem.bodies if b.dynamic]
        for c in range(P):
            scene = sapien.Scene([px])
            px.set_scene_offset(scene, offsets[c])
            if problem.ground_z is not None:
                add_ground(scene, problem.ground_z, p)
            for b, T in zip(stat, problem.static_poses):
                add_body(scene, b, T, p)
            park = np.eye(4)
            row = []
            for k, b in enumerate(dyn):
                park[:3, 3] = (0, 0, 50.0 + 2 * reach * k)
                row.append(add_body(scene, b, park, p)[1])
            scenes.append(scene)
            comps.append(row)
        px.gpu_init()
        index = torch.tensor([[cp.gpu_pose_index for cp in row] for row in comps], dtype=torch.long, device="cuda")
        return px, scenes, index, torch.as_tensor(offsets, device="cuda")

    def evaluate(self, problem: SettleProblem, placed: np.ndarray) -> Evaluation:
        from resem3d import rotations

        torch = self.torch
        placed = np.asarray(placed, float)
        P, n = placed.shape[:2]
        key = (problem.key, P)
        if key not in self._cache:
            self._cache = {key: self._build(problem, P)}
        px, scenes, index, offsets = self._cache[key]
        p = problem.params
        data = px.cuda_rigid_body_data.torch()
        q = np.array([[rotations.matrix_to_quat(placed[c, k, :3, :3]) for k in range(n)] for c in range(P)])
        rows = torch.zeros((P, n, 13), dtype=torch.float32, device="cuda")
        rows[..., :3] = torch.as_tensor(placed[..., :3, 3], dtype=torch.float32, device="cuda") + offsets[:, None]
        rows[..., 3:7] = torch.as_tensor(q, dtype=torch.float32, device="cuda")
        data[index.reshape(-1)] = rows.reshape(-1, 13)
        px.gpu_apply_rigid_dynamic_data()
        vel = None
        for step in range(p.total_steps):
            for _ in range(p.substeps):
                px.step()
            if step + 1 == p.vel_steps:
                px.gpu_fetch_rigid_dynamic_data()
                vel = data[index.reshape(-1), 7:10].reshape(P, n, 3).cpu().numpy().astype(float)
        px.gpu_fetch_rigid_dynamic_data()
        fin = data[index.reshape(-1)].reshape(P, n, 13)
        pos = (fin[..., :3] - offsets[:, None]).cpu().numpy().astype(float)
        quat = fin[..., 3:7].cpu().numpy().astype(float)
        settled = np.tile(np.eye(4), (P, n, 1, 1))
        for c in range(P):
            for k in range(n):
                settled[c, k, :3, :3] = rotations.quat_to_matrix(quat[c, k])
        settled[..., :3, 3] = pos
        return score(problem, placed, vel if vel is not None else np.zeros((P, n, 3)), settled)

    def close(self) -> None:
        self._cache = {}


EXECUTORS = {"inline": InlineExecutor, "process": ProcessExecutor, "gpu": GpuExecutor, "ray": RayExecutor}
_OPEN: dict = {}


def default_population(name: str) -> int:
    return EXECUTORS[name].population


def make_executor(name: str = "process", *, workers: int = 2, ray_address: str = "", shared: bool = True):
    """The executor `name`; with `shared` one instance per (name, workers, address) is kept open and reused."""
    if name not in EXECUTORS:
        raise cfg.ConfigError(f"[reconstruction] executor = {name!r} is not valid: expected one of {sorted(EXECUTORS)}")
    if name == "process" and workers <= 1:
        name = "inline"      # a pool of one only adds the pickling
    key = (name, workers, ray_address)
    if shared and key in _OPEN:
        return _OPEN[key]
    ex = EXECUTORS[name](workers=workers, ray_address=ray_address)
    if shared:
        _OPEN[key] = ex
    return ex


def close_all() -> None:
    for ex in list(_OPEN.values()):
        try:
            ex.close()
        except Exception:
            pass
    _OPEN.clear()


atexit.register(close_all)
