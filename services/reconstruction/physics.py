"""Settling candidates in SAPIEN's CPU PhysX (a physics-only scene: no renderer, no Vulkan).

Settings (reference §2.0/§2.1, z up): dt = 1/60 s, gravity (0, 0, -9.81), linear and
angular damping 0.3, friction 1.0 (static = dynamic), restitution 0, TGS solver with 6
position / 1 velocity iterations, contact offset 0.01 m. One convex collision shape per
object by default: its convex hull, which is also the energy's penetration proxy; CoACD
parts may be passed instead (`BodySpec.parts`). Density 500 kg/m³ (the mass does not
change where a rigid body rests). Choices of ours: Isaac Gym's 2 substeps are not
repeated (`substeps` = 1 by default: one PhysX step of dt per step); object shapes get a
rest offset of 1 mm, so resting objects keep a 2 mm skin between them (the ground
plane's rest offset is -1 mm, so objects rest exactly on z = ground_z) and a settled stack is not counted as interpenetrating by the exact hull test.

Batching (`BatchScene`): the candidates of one evaluation are copies of the same bodies
in ONE PhysX scene, each copy shifted on a horizontal grid (`spacing`, at least 5 m and
twice the scene's extent plus 2 m) with its own static supports; one shared ground plane
at z = ground_z serves them all. The scene is built once and reused: each evaluation
sets the dynamic bodies' poses, zeroes their velocities and wakes them. Measured here
(`bench_batching`, 2 shared cores, 64 candidates x 10 boxes, 60 steps): 0.25 s per
evaluation in the reused grid scene (1.3 s for its first build, sapien's import included)
against 1.07 s with one fresh scene per candidate; 3 boxes: 0.045 s against 0.49 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from resem3d import rotations


@dataclass(frozen=True, kw_only=True)
class PhysicsParams:
    timestep: float = 1.0 / 60.0
    substeps: int = 1
    vel_steps: int = 15              # read the linear velocity after these steps ...
    total_steps: int = 60            # ... and the settled pose after these
    linear_damping: float = 0.3
    angular_damping: float = 0.3
    friction: float = 1.0
    restitution: float = 0.0
    density: float = 500.0
    rest_offset: float = 0.001
    contact_offset: float = 0.01
    position_iterations: int = 6
    velocity_iterations: int = 1


@dataclass
class BodySpec:
    """One rigid body: its convex hull in its own frame (its origin = its AABB centre)."""

    name: str
    hull: np.ndarray                 # V x 3, local frame
    dynamic: bool = True
    parts: list[np.ndarray] | None = None   # convex parts (CoACD); None: the hull alone

    def shapes(self) -> list[np.ndarray]:
        return self.parts if self.parts else [self.hull]


def _sapien():
    import sapien

    return sapien


def make_scene(params: PhysicsParams):
    """A physics-only SAPIEN scene on CPU PhysX with the given step settings.

    SAPIEN's scene settings are process-wide defaults read when a system is made: they are
    set for this system and restored right after, so other code in the process (the
    synthetic scenes, the simulator) keeps its own. Solver iterations and shape offsets
    are set per body and per shape (`add_body`)."""
    sapien = _sapien()
    before = sapien.physx.get_scene_config()
    sapien.physx.set_scene_config(gravity=np.array([0, 0, -9.81], np.float32), enable_tgs=True)
    try:
        px = sapien.physx.PhysxCpuSystem()
    finally:
        sapien.physx.set_scene_config(before)
    px.set_timestep(params.timestep / params.substeps)
    return sapien.Scene([px]), px


def add_ground(scene, z: float, params: PhysicsParams):
    sapien = _sapien()
    mat = sapien.physx.PhysxMaterial(params.friction, params.friction, params.restitution)
    e = sapien.Entity()
    e.name = "ground"
    comp = sapien.physx.PhysxRigidStaticComponent()
    plane = sapien.physx.PhysxCollisionShapePlane(mat)
    plane.set_local_pose(sapien.Pose(p=[0, 0, z], q=[0.7071068, 0, -0.7071068, 0]))   # normal +x -> +z
    plane.set_rest_offset(-params.rest_offset)     # objects rest exactly on z (their skin sinks into the plane)
    plane.set_contact_offset(params.contact_offset)
    comp.attach(plane)
    e.add_component(comp)
    scene.add_entity(e)
    return e


def add_body(scene, body: BodySpec, pose: np.ndarray, params: PhysicsParams, *, dynamic: bool | None = None):
    """Add one body at a 4x4 pose; returns (entity, component)."""
    sapien = _sapien()
    dynamic = body.dynamic if dynamic is None else dynamic
    mat = sapien.physx.PhysxMaterial(params.friction, params.friction, params.restitution)
    comp = sapien.physx.PhysxRigidDynamicComponent() if dynamic else sapien.physx.PhysxRigidStaticComponent()
    for part in body.shapes():
        sh = sapien.physx.PhysxCollisionShapeConvexMesh(np.asarray(part, np.float32), [1.0, 1.0, 1.0], mat)
        sh.set_rest_offset(params.rest_offset)
        sh.set_contact_offset(params.contact_offset)
        if dynamic:
            sh.set_density(params.density)
        comp.attach(sh)
    if dynamic:
        comp.set_linear_damping(params.linear_damping)
        comp.set_angular_damping(params.angular_damping)
        comp.set_solver_position_iterations(params.position_iterations)
        comp.set_solver_velocity_iterations(params.velocity_iterations)
    e = sapien.Entity()
    e.name = body.name
    e.add_component(comp)
    e.set_pose(to_pose(pose))
    scene.add_entity(e)
    return e, comp


def to_pose(T: np.ndarray):
    sapien = _sapien()
    T = np.asarray(T, float)
    return sapien.Pose(p=T[:3, 3].astype(np.float32), q=rotations.matrix_to_quat(T[:3, :3]).astype(np.float32))


def matrices_to_quats(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz of rotation matrices (..., 3, 3), vectorised (Shepperd)."""
    R = np.asarray(R, float)
    shp = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cand = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], 1)
    k = cand.argmax(1)
    q = np.empty((len(R), 4))
    for case in range(4):
        i = k == case
        if not i.any():
            continue
        r = R[i]
        if case == 0:
            s = np.sqrt(tr[i] + 1.0) * 2
            q[i] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s], 1)
        elif case == 1:
            s = np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2]) * 2
            q[i] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s], 1)
        elif case == 2:
            s = np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2]) * 2
            q[i] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s], 1)
        else:
            s = np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1]) * 2
            q[i] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s, (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(shp + (4,))


def quats_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) wxyz (normalised first)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def from_pose(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotations.quat_to_matrix(np.asarray(p.q, float))
    T[:3, 3] = np.asarray(p.p, float)
    return T


@dataclass
class SettleOutput:
    velocity: np.ndarray             # (P, n_dyn, 3) linear velocity after vel_steps
    angular_velocity: np.ndarray     # (P, n_dyn, 3)
    settled: np.ndarray              # (P, n_dyn, 4, 4) after total_steps


@dataclass
class BatchScene:
    """`copies` copies of the bodies in one CPU PhysX scene (see the module docstring).

    bodies: all bodies; the static ones sit at `static_poses` (same order as they appear
    among the bodies); the dynamic ones are placed per candidate by `settle`.
    """

    bodies: list[BodySpec]
    static_poses: list[np.ndarray]
    copies: int
    params: PhysicsParams = field(default_factory=PhysicsParams)
    ground_z: float | None = 0.0
    spacing: float | None = None

    def __post_init__(self) -> None:
        p = self.params
        self.scene, self.px = make_scene(p)
        dyn = [b for b in self.bodies if b.dynamic]
        stat = [b for b in self.bodies if not b.dynamic]
        if len(stat) != len(self.static_poses):
            raise ValueError(f"{len(stat)} static bodies but {len(self.static_poses)} static poses")
        reach = max([float(np.linalg.norm(b.hull, axis=1).max()) for b in self.bodies] + [0.1])
        centres = [np.asarray(T)[:3, 3] for T in self.static_poses] or [np.zeros(3)]
        extent = float(np.ptp(np.array(centres)[:, :2], axis=0).max()) + 2 * reach
        self.spacing = float(self.spacing or max(5.0, 2 * extent + 2.0))
        cols = int(np.ceil(np.sqrt(self.copies)))
        self.offsets = np.array([[(c % cols) * self.spacing, (c // cols) * self.spacing, 0.0] for c in range(self.copies)])
        if self.ground_z is not None:
            add_ground(self.scene, self.ground_z, p)
        self.dynamic: list[list] = []
        park = np.eye(4)
        for c in range(self.copies):
            for b, T in zip(stat, self.static_poses):
                T = np.array(T, float)
                T[:3, 3] += self.offsets[c]
                add_body(self.scene, b, T, p)
            row = []
            for k, b in enumerate(dyn):
                park[:3, 3] = self.offsets[c] + (0, 0, 50.0 + 2 * reach * k)
                row.append(add_body(self.scene, b, park, p)[1])
            self.dynamic.append(row)
        self.n_dyn = len(dyn)

    def settle(self, poses: np.ndarray) -> SettleOutput:
        """Settle P <= copies candidates (P, n_dyn, 4, 4); unused copies are parked high, asleep."""
        p = self.params
        poses = np.asarray(poses, float)
        P = len(poses)
        if P > self.copies:
            raise ValueError(f"{P} candidates for a scene of {self.copies} copies")
        sapien = _sapien()
        quats = matrices_to_quats(poses[..., :3, :3]).astype(np.float32)
        pos = (poses[..., :3, 3] + self.offsets[:P, None]).astype(np.float32)
        zero = np.zeros(3, np.float32)
        for c in range(self.copies):
            for k, comp in enumerate(self.dynamic[c]):
                if c < P:
                    comp.entity.set_pose(sapien.Pose(pos[c, k], quats[c, k]))
                    comp.set_linear_velocity(zero)
                    comp.set_angular_velocity(zero)
                    comp.wake_up()
                else:
                    comp.put_to_sleep()
        vel = np.zeros((P, self.n_dyn, 3))
        ang = np.zeros((P, self.n_dyn, 3))
        out = np.zeros((P, self.n_dyn, 4, 4))
        for step in range(p.total_steps):
            for _ in range(p.substeps):
                self.scene.step()
            if step + 1 == p.vel_steps:
                for c in range(P):
                    for k, comp in enumerate(self.dynamic[c]):
                        vel[c, k] = comp.linear_velocity
                        ang[c, k] = comp.angular_velocity
        ps = np.zeros((P, self.n_dyn, 3))
        qs = np.zeros((P, self.n_dyn, 4))
        for c in range(P):
            for k, comp in enumerate(self.dynamic[c]):
                pose = comp.entity.pose
                ps[c, k] = pose.p
                qs[c, k] = pose.q
        out[:] = np.eye(4)
        if P:
            out[..., :3, :3] = quats_to_matrices(qs)
            out[..., :3, 3] = ps - self.offsets[:P, None]
        return SettleOutput(vel, ang, out)


def settle_separately(bodies: list[BodySpec], static_poses: list[np.ndarray], poses: np.ndarray,
                      params: PhysicsParams = PhysicsParams(), ground_z: float | None = 0.0) -> SettleOutput:
    """The same as `BatchScene(...).settle(poses)` but one fresh scene per candidate (for comparison)."""
    outs = [BatchScene(bodies, static_poses, 1, params, ground_z).settle(poses[c:c + 1]) for c in range(len(poses))]
    return SettleOutput(np.concatenate([o.velocity for o in outs]), np.concatenate([o.angular_velocity for o in outs]),
                        np.concatenate([o.settled for o in outs]))


def bench_batching(n_objects: int = 10, candidates: int = 64, repeats: int = 3) -> dict:
    """Seconds to settle `candidates` placements of `n_objects` boxes (a row, each on the
    ground): one grid scene built once and reused, its first build, and one fresh scene
    per candidate. Medians over `repeats`."""
    import time

    import trimesh

    box = trimesh.creation.box((0.1, 0.1, 0.1)).vertices
    bodies = [BodySpec(f"b{i}", box) for i in range(n_objects)]
    poses = np.tile(np.eye(4), (candidates, n_objects, 1, 1))
    poses[..., 0, 3] = np.arange(n_objects) * 0.2
    poses[..., 2, 3] = 0.055
    t = time.perf_counter()
    grid = BatchScene(bodies, [], candidates)
    build = time.perf_counter() - t
    reuse, separate = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        grid.settle(poses)
        reuse.append(time.perf_counter() - t)
        t = time.perf_counter()
        settle_separately(bodies, [], poses)
        separate.append(time.perf_counter() - t)
    return {"grid_build_s": build, "grid_settle_s": float(np.median(reuse)),
            "separate_scenes_s": float(np.median(separate)), "objects": n_objects, "candidates": candidates}
