"""The reconstruction's entry point: one RGB-D frame -> a physically stable 3-D scene.

    result = reconstruct(inputs, ReconOptions(method="full"), Path("out"), progress=print_progress)

Stages and their progress names, in order: "segment" (masks), "lift" (points), "gravity"
(the scene frame: RANSAC support plane -> z up, floor at z = 0), "tree" (the scene tree,
inferred from the visible points' robust heights and footprints, or by the VLM backend),
"mesh" (amodal meshes completed down to the support the tree gives: a parent's top, a
container's inner floor, or the floor; then, unless raw, each object's most vertical
axis onto z, and each solid support's top cut flat at its top face's height), "canonicalise" (supports, unless raw), "optimise_local" / "optimise_joint" (CEM, full
only), "metrics", "export". `progress(stage, fraction, **data)` is called at every
stage's start and end (fraction 0 and 1) and after every CEM iteration with `iteration`
and `energy` (the best energy so far); an exception raised by the callback propagates
(the job layer cancels that way).

Methods: "raw" = the lifted meshes (amodal hulls in the scene frame) as they are, with
no per-object alignment, canonicalisation or optimisation; "canonicalized" = + per-object
gravity alignment + flat support tops (`flat_tops`) + support canonicalisation; "full" = + the two CEM stages.

Every method's poses are in the same scene frame (z up, support plane at z = 0; with a
camera pose and a level floor at world z = 0 this is the world frame): the transform
from the input frame is `ReconResult.T_scene_input` (also in scene.json).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np
import trimesh

from resem3d import config as cfg
from resem3d.reconstruction import canonical, gravity, lifting
from resem3d.reconstruction.cem import CEMConfig, SceneState, optimise_scene
from resem3d.reconstruction.collision import hull_vertices
from resem3d.reconstruction.executors import EXECUTORS, default_population, make_executor
from resem3d.reconstruction.export import export_scene
from resem3d.reconstruction.lifting import ReconInputs
from resem3d.reconstruction.meshes import (DEPTH_BACKENDS, MESH_BACKENDS, flatten_top, make_depth_backend,
                                          make_mesh_backend, top_plane_height)
from resem3d.reconstruction.metrics import physical_metrics
from resem3d.reconstruction.physics import PhysicsParams
from resem3d.reconstruction.scene_tree import TREE_BACKENDS, SceneTree, infer_tree, make_tree_backend

METHODS = ("raw", "canonicalized", "full")
SECTION = "reconstruction"


@dataclass(kw_only=True)
class ReconOptions:
    """Options of one reconstruction (all keyword-only, validated).

    population: CEM samples per iteration; None = the executor's default (64 on the CPU
    executors, chosen so a 10-object scene takes about a minute on 2 cores; 2048, the
    official, on "gpu"). episodes / iterations / elite_frac: the official 2 / 15 / 0.025.
    min_elites: at least this many elites (our CPU-population choice, see cem.py).
    patience: stop a CEM stage once its best energy gained < 0.002 over this many
    iterations; None = 5 on the CPU executors (the time budget: a 10-object scene within
    a minute on 2 cores), 0 (the official: all iterations unless E < 0.01) on "gpu".
    verify_pool / final_settle: re-settle each CEM stage's best samples for 2 s and choose
    the one that stays put, and return the joint stage's choice re-settled (cem.py,
    "Verification"; default 0 = off / off). joint_steps: > 0 = the joint stage's energy
    settles this many steps instead of the official 60 (cem.py, "Joint settle"; default
    120, chosen by measurement on tuning seeds; 0 = the official 60).
    flat_tops (default on; canonicalized and full): every solid object that something stands
    on gets a flat top at its top face's height (`meshes.top_plane_height`: the densest
    height of its upper visible points) instead of its hull's noisy, domed top
    (`meshes.flatten_top`), before canonicalisation puts its children on it.
    executor: "process" (CPU default, `workers` processes), "inline", "gpu", "ray"
    (`ray_address`). segmenter: "embedded" or "ground_truth" (inputs.labels).
    tree_backend: "geometric" | "vlm"; mesh_backend: "embedded" | "image_to_3d";
    depth_backend: "sensor" | "monocular_depth"; *_options: their settings.
    gravity: "ransac" (default: the support plane's normal is up) or "pose" (the camera
    pose's world +z is up; RANSAC still gives the floor height). max_objects: the largest
    objects kept. min_pixels: smallest instance mask. gap: the canonical 5 mm.
    metrics: compute the physical metrics (a 2 s settle). export: write the folder.
    """

    method: str = "full"
    segmenter: str = "embedded"
    segmenter_options: dict = field(default_factory=dict)
    tree_backend: str = "geometric"
    tree_options: dict = field(default_factory=dict)
    mesh_backend: str = "embedded"
    mesh_options: dict = field(default_factory=dict)
    depth_backend: str = "sensor"
    depth_options: dict = field(default_factory=dict)
    executor: str = "process"
    workers: int = 2
    ray_address: str = ""
    population: int | None = None
    episodes: int = 2
    iterations: int = 15
    elite_frac: float = 0.025
    min_elites: int = 4
    patience: int | None = None
    verify_pool: int = 0
    final_settle: bool = False
    joint_steps: int = 120
    flat_tops: bool = True
    seed: int = 0
    gravity: str = "ransac"
    max_objects: int = 30
    min_pixels: int = 80
    gap: float = 0.005
    metrics: bool = True
    export: bool = True

    def __post_init__(self) -> None:
        s, c = SECTION, cfg.check
        c(self.method in METHODS, s, "method", self.method, f"one of {list(METHODS)}")
        c(self.segmenter in ("embedded", "ground_truth", "fastsam"), s, "segmenter", self.segmenter,
          "one of ['embedded', 'fastsam', 'ground_truth']")
        c(self.tree_backend in TREE_BACKENDS, s, "tree_backend", self.tree_backend, f"one of {sorted(TREE_BACKENDS)}")
        c(self.mesh_backend in MESH_BACKENDS, s, "mesh_backend", self.mesh_backend, f"one of {sorted(MESH_BACKENDS)}")
        c(self.depth_backend in DEPTH_BACKENDS, s, "depth_backend", self.depth_backend, f"one of {sorted(DEPTH_BACKENDS)}")
        c(self.executor in EXECUTORS, s, "executor", self.executor, f"one of {sorted(EXECUTORS)}")
        for name in ("segmenter_options", "tree_options", "mesh_options", "depth_options"):
            c(isinstance(getattr(self, name), dict), s, name, getattr(self, name), "a table (dict)")
        c(isinstance(self.workers, int) and 1 <= self.workers <= 256, s, "workers", self.workers, "an integer in 1..256")
        c(self.population is None or (isinstance(self.population, int) and self.population >= 2), s, "population",
          self.population, "an integer >= 2 or None (the executor's default)")
        c(isinstance(self.episodes, int) and self.episodes >= 1, s, "episodes", self.episodes, "an integer >= 1")
        c(isinstance(self.iterations, int) and self.iterations >= 1, s, "iterations", self.iterations, "an integer >= 1")
        c(0 < self.elite_frac <= 1, s, "elite_frac", self.elite_frac, "a fraction in (0, 1]")
        c(isinstance(self.min_elites, int) and self.min_elites >= 1, s, "min_elites", self.min_elites, "an integer >= 1")
        c(self.patience is None or (isinstance(self.patience, int) and self.patience >= 0), s, "patience",
          self.patience, "an integer >= 0 (0 = off) or None (the executor's default)")
        c(isinstance(self.verify_pool, int) and self.verify_pool >= 0, s, "verify_pool", self.verify_pool,
          "an integer >= 0 (0 = off)")
        c(isinstance(self.joint_steps, int) and self.joint_steps >= 0, s, "joint_steps", self.joint_steps,
          "an integer >= 0 (0 = the official 60-step settle)")
        c(isinstance(self.final_settle, bool), s, "final_settle", self.final_settle, "true or false")
        c(isinstance(self.flat_tops, bool), s, "flat_tops", self.flat_tops, "true or false")
        c(self.population is None or self.min_elites <= self.population, s, "min_elites", self.min_elites,
          "at most population")
        c(self.gravity in ("ransac", "pose"), s, "gravity", self.gravity, "'ransac' or 'pose'")
        c(isinstance(self.max_objects, int) and self.max_objects >= 1, s, "max_objects", self.max_objects, "an integer >= 1")
        c(isinstance(self.min_pixels, int) and self.min_pixels >= 1, s, "min_pixels", self.min_pixels, "an integer >= 1")
        c(0 <= self.gap < 0.1, s, "gap", self.gap, "metres in [0, 0.1)")

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "ReconOptions":
        """Build from a mapping; unknown keys raise ConfigError naming them and the known ones."""
        return cfg.build(ReconOptions, SECTION, dict(d or {}))

    def to_dict(self) -> dict:
        return asdict(self)

    def cem_config(self) -> CEMConfig:
        pop = self.population or default_population(self.executor if self.executor != "process" or self.workers > 1 else "inline")
        patience = self.patience if self.patience is not None else (0 if self.executor == "gpu" else 5)
        return CEMConfig(population=pop, iterations=self.iterations, episodes=self.episodes,
                         elite_frac=self.elite_frac, min_elites=min(self.min_elites, pop), seed=self.seed,
                         patience=patience, verify_pool=self.verify_pool, final_settle=self.final_settle,
                         joint_steps=self.joint_steps)


KNOWN_OPTIONS = tuple(f.name for f in fields(ReconOptions))


@dataclass
class ReconObject:
    name: str
    mesh: trimesh.Trimesh            # in the object's frame (origin = its canonical AABB centre)
    pose: np.ndarray                 # 4x4 in the scene frame
    parts: list[np.ndarray] = field(default_factory=list)   # convex collision parts (open containers), object frame

    def world_mesh(self) -> trimesh.Trimesh:
        return self.mesh.copy().apply_transform(self.pose)


@dataclass
class ReconResult:
    objects: list[ReconObject]
    tree: SceneTree
    metrics: dict
    before: dict[str, np.ndarray]    # canonicalised poses (pre-CEM; raw: the lifted ones)
    after: dict[str, np.ndarray]     # final poses
    artifacts: dict[str, Path]
    T_scene_input: np.ndarray
    fixed: set[str] = field(default_factory=set)
    info: dict = field(default_factory=dict)   # timings, CEM histories, energy per iteration

    @property
    def energy_history(self) -> list[dict]:
        return self.info.get("energy_history", [])


def _call(progress, stage: str, fraction: float, **data) -> None:
    if progress is not None:
        progress(stage, float(min(1.0, max(0.0, fraction))), **data)


def _centred(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, np.ndarray]:
    lo, hi = mesh.bounds
    c = (lo + hi) / 2
    m = mesh.copy()
    m.apply_translation(-c)
    T = np.eye(4)
    T[:3, 3] = c
    return m, T


def reconstruct(inputs: ReconInputs, options: ReconOptions, out_dir: Path,
                progress: Callable[..., None] | None = None) -> ReconResult:
    """Reconstruct `inputs` with `options`, writing the artifacts to `out_dir` (see the module docstring)."""
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    inputs.validate()
    o = options
    intr = inputs.camera()

    def stage(name: str):
        timings[name] = time.perf_counter()

    def done(name: str):
        timings[name] = time.perf_counter() - timings[name]

    # -- segment
    stage("segment")
    _call(progress, "segment", 0.0)
    depth = make_depth_backend(o.depth_backend, o.depth_options).depth(inputs.rgb, intr, inputs.depth)
    masks, names = lifting.segment(inputs, o.segmenter, o.segmenter_options)
    if o.segmenter == "ground_truth":
        keep = [k for k in range(len(masks)) if masks[k].sum() >= o.min_pixels]
    else:
        keep = lifting.instance_masks(masks, min_pixels=o.min_pixels)
    masks, names = masks[keep], [names[k] for k in keep]
    if o.segmenter != "ground_truth":
        names = [f"obj_{k}" for k in range(len(masks))]
    _call(progress, "segment", 1.0, masks=len(masks))
    done("segment")
    # -- lift
    stage("lift")
    _call(progress, "lift", 0.0)
    pts_hw = lifting.lift_points(depth, intr, inputs.pose)
    _call(progress, "lift", 1.0)
    done("lift")
    # -- gravity: the scene frame
    stage("gravity")
    _call(progress, "gravity", 0.0)
    T_si, plane = gravity.estimate_gravity(pts_hw, inputs.pose, use_pose_only=(o.gravity == "pose"), seed=o.seed)
    pts_scene = gravity.transform_points(T_si, pts_hw.reshape(-1, 3)).reshape(pts_hw.shape)
    lifted = lifting.lift_objects(pts_scene, masks, names)
    objs = []
    for ob in lifted:
        p = ob.points[ob.points[:, 2] > 0.004]        # floor pixels at the mask's edge
        if len(p) < 30:
            continue
        flat = np.percentile(p[:, 2], 98) < 0.015      # the support plane itself (a table top's mask)
        if flat:
            continue
        ob.points = p
        objs.append(ob)
    objs = sorted(objs, key=lambda b: -len(b.points))[:o.max_objects]
    if not objs:
        raise ValueError("no object found above the support plane (segmentation gave no usable mask)")
    _call(progress, "gravity", 1.0, objects=len(objs))
    done("gravity")
    # -- meshes (amodal: extruded to the support under each object)
    # the scene tree from the visible points (robust heights); the meshes are completed along it
    stage("tree")
    _call(progress, "tree", 0.0)
    tree_backend = make_tree_backend(o.tree_backend, o.tree_options)
    if o.tree_backend == "geometric":
        vis_tree = infer_tree({b.name: b.points for b in objs}, tree_backend.config, robust=True)
    else:
        vis_tree = tree_backend.tree({b.name: b.points for b in objs}, rgb=inputs.rgb, masks=masks)
    tree = vis_tree
    fixed = {n for n in tree.nodes if tree.is_fixed(n)}
    _call(progress, "tree", 1.0, tree=tree.to_json())
    done("tree")
    stage("mesh")
    _call(progress, "mesh", 0.0)
    tops = {b.name: float(np.percentile(b.points[:, 2], 95)) for b in objs}
    bottoms = {b.name: float(np.percentile(b.points[:, 2], 5)) for b in objs}
    backend = make_mesh_backend(o.mesh_backend, o.mesh_options)
    containers = {e.parent for e in vis_tree.edges if e.relation == "inside"} if hasattr(backend, "container") else set()
    world_meshes: dict[str, trimesh.Trimesh] = {}
    world_parts: dict[str, list[np.ndarray]] = {}
    inner_floor: dict[str, float] = {}
    by_name = {b.name: b for b in objs}
    for name in vis_tree.bfs():                      # parents first: contents sit on a container's inner floor
        b = by_name[name]
        e = vis_tree.edge_of(name)
        par = e.parent if e else "floor"
        if par in vis_tree.roots:
            support = 0.0
        elif e.relation == "inside":         # the container's inner floor + the canonical gap
            support = inner_floor[par] + o.gap if par in inner_floor else max(0.0, bottoms[par])
        else:
            support = min(tops[par], bottoms[name])
            if par in world_meshes:                   # the completed parent's top, not only its visible one
                support = min(float(world_meshes[par].bounds[1, 2]), bottoms[name])
        if name in containers:
            mesh, parts, inner_floor[name] = backend.container(b.points, support)
            world_meshes[name], world_parts[name] = mesh, parts
        else:
            world_meshes[name] = backend.mesh(b.points, support, rgb=inputs.rgb, mask=b.mask)
    if o.method != "raw":        # fine gravity alignment: each object's most vertical axis onto z
        up_T: dict[str, np.ndarray] = {}
        for n, m in world_meshes.items():
            if n in world_parts:     # containers are built upright
                continue
            up_T[n] = gravity.object_up_rotation(m.vertices)
            m.apply_transform(up_T[n])
        if o.flat_tops:              # a support's top is a plane at its top face's height, not the noise's peak
            supports = {e.parent for e in tree.edges if e.relation in ("on", "on-attach")} - set(world_parts)
            for n in sorted(supports & set(world_meshes)):
                z = gravity.transform_points(up_T.get(n, np.eye(4)), by_name[n].points)[:, 2]
                world_meshes[n] = flatten_top(world_meshes[n], top_plane_height(z))
    _call(progress, "mesh", 1.0)
    done("mesh")
    # -- objects in their own frames
    objects, poses, parts = [], {}, {}
    for n in tree.nodes:
        local, T = _centred(world_meshes[n])
        objects.append(ReconObject(n, local, T, [p - T[:3, 3] for p in world_parts.get(n, [])]))
        poses[n] = T
        if n in world_parts:
            parts[n] = objects[-1].parts
    # -- canonicalise
    if o.method != "raw":
        stage("canonicalise")
        _call(progress, "canonicalise", 0.0)
        off = canonical.canonical_offsets({n: m.vertices for n, m in world_meshes.items()}, tree, gap=o.gap)
        for n in poses:
            poses[n] = poses[n].copy()
            poses[n][2, 3] += off[n]
        _call(progress, "canonicalise", 1.0)
        done("canonicalise")
    before = {n: T.copy() for n, T in poses.items()}
    hulls = {ob.name: hull_vertices(ob.mesh.vertices) for ob in objects}
    energy_history: list[dict] = []
    cem_info = None
    if o.method == "full":
        stage("optimise")
        executor = make_executor(o.executor, workers=o.workers, ray_address=o.ray_address)
        state = SceneState(hulls, before, tree, fixed, parts)

        def prog(stage_name, fraction, **data):
            energy_history.append({"stage": stage_name, **{k: v for k, v in data.items() if k in ("iteration", "energy", "group")}})
            _call(progress, stage_name, fraction, **data)

        _call(progress, "optimise_local", 0.0)
        poses, cem_info = optimise_scene(state, executor, o.cem_config(), params=PhysicsParams(), progress=prog)
        _call(progress, "optimise_joint", 1.0)
        done("optimise")
    after = {n: np.asarray(T, float).copy() for n, T in poses.items()}
    for ob in objects:
        ob.pose = after[ob.name]
    metrics: dict = {}
    if o.metrics:
        stage("metrics")
        _call(progress, "metrics", 0.0)
        metrics = physical_metrics(hulls, after, fixed, parts=parts)
        _call(progress, "metrics", 1.0, **{k: v for k, v in metrics.items() if isinstance(v, float)})
        done("metrics")
    timings["total_before_export"] = time.perf_counter() - t0
    artifacts: dict[str, Path] = {}
    if o.export:
        stage("export")
        _call(progress, "export", 0.0)
        artifacts = export_scene(Path(out_dir), objects, tree.to_json(), metrics, o.to_dict(), fixed=fixed,
                                 T_scene_input=T_si)
        _call(progress, "export", 1.0)
        done("export")
    timings["total"] = time.perf_counter() - t0
    info = {"timings": timings, "cem": cem_info, "energy_history": energy_history,
            "plane": {"normal": plane.normal.tolist(), "offset": plane.offset, "inliers": plane.inliers},
            "population": o.cem_config().population if o.method == "full" else None}
    return ReconResult(objects, tree, metrics, before, after, artifacts, T_si, fixed, info)
