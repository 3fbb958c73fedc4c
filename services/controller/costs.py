"""Cost specifications (what the reasoner asks for) and their compiled, batched form.

A `CostSpec` is a list of `CostTerm`s, each a kind with a weight and the
parameters that kind needs. Kinds (per rollout step, summed with their weights):

| kind | step cost | parameters |
|---|---|---|
| position | ‖p_tool − p*‖ (m) | `target` (x, y, z) or `constraint_id` (+ `offset`) |
| orientation | quaternion angle 2·acos|q_tool·q*| (rad), computed as acos((tr(R*ᵀR) − 1)/2) | `target` (w, x, y, z) |
| axis_alignment | |∠(R_tool·a, b) − angle| (rad) | `axis` a (tool frame), `world_axis` b, `angle` (rad) |
| axis | the same in degrees (the reference's world-vector cost) | as above, `angle` in degrees |
| joint_position | ‖q − q*‖ (rad) | `target` (one value per arm joint) |
| joint_limits | Σ_j relu(lo_j + m − q_j) + relu(q_j − hi_j + m) (rad) | `margin` m |
| velocity | Σ_j u_j² | |
| smoothness | Σ_j (u_t,j − u_t−1,j)² (u_−1 = last command) | |
| collision | Σ_s relu(r_s + m − d(c_s)) (m), d = distance to the obstacle points | `points` (M, 3), `margin` m |
| plane | Σ_s relu(r_s + m − (c_s − p)·n) (m): keep the arm on the normal's side of a plane (a table); spheres on the first joint are left out (they only turn about the base) | `target` p (a point on it), `world_axis` n, `margin` m |

Targets and points are in the world frame; `compile_cost` maps them into the
robot's base frame with the controller's base pose. The official cost (reach +
orientation, weights [10, 2]) is `default_reach_spec`.

Collision is kept cheap: the obstacle points are voxelised (2 cm by default),
a Euclidean distance transform of the grid (SciPy) is computed once per spec
or obstacle update, and each sphere centre reads the distance of its voxel (nearest-voxel
lookup: within about two voxels of the true distance, unbiased on average); outside the padded grid the
distance is taken as large (no cost).

Scene collision (`SceneCollisionCost`, not a spec term: the controller adds it
to every goal while it has a scene distance field, see `core`):
w·Σ_s relu(r_s + m − d(c_s)) over the reduced sphere set of `TorchFK`
(`cspheres`), d the trilinear lookup of the field (`scene_field`), all K×H×S
centres in one batched call (torch grid_sample); spheres that reach into the
ball of `exempt_radius` about the exemption centre (the goal's position
target: the object being grasped), |c − e| < exempt_radius + r, do not count,
so the gripper may touch what it is meant to touch (with the centre alone
inside the ball, the Panda hand's side spheres, 9.6 cm from the TCP, kept the
gripper off a pen it was sent to grasp in a task run).

`validate_spec` rejects unknown kinds, missing or non-finite parameters and
negative weights with a `CostSpecError` that names the term and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np
import torch

from resem3d.rotations import matrix_to_quat, quat_to_matrix  # noqa: F401 (re-exported)

KINDS = ("position", "orientation", "axis_alignment", "axis", "joint_position", "joint_limits", "velocity",
         "smoothness", "collision", "plane")
ALIASES = {"quaternion": "orientation"}   # the reasoner's name for the quaternion term
MAX_POINTS = 200_000


class CostSpecError(ValueError):
    """A cost specification is not valid; the message says which term and why."""


@dataclass(frozen=True, kw_only=True)
class CostTerm:
    kind: str
    weight: float
    target: tuple[float, ...] = ()
    constraint_id: str = ""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, ...] = ()
    world_axis: tuple[float, ...] = ()
    angle: float = 0.0
    margin: float = 0.0
    points: np.ndarray | None = field(default=None, compare=False)


@dataclass(frozen=True, kw_only=True)
class CostSpec:
    terms: tuple[CostTerm, ...]
    id: str = ""
    position_tolerance: float = 0.01      # m, "converged" when the position error is below
    orientation_tolerance: float = 0.05   # rad, and the orientation error (if any) below
    joint_tolerance: float = 0.02         # rad, and the joint error (if any) below
    timeout_s: float = 30.0
    no_progress_s: float = 5.0
    # world points of the objects the motion is meant to touch: the scene worker leaves them out of the field
    scene_exempt: tuple[tuple[float, float, float], ...] = ()


MAX_EXEMPT = 64


def default_reach_spec(target_xyz, target_wxyz=None, *, w_pos: float = 10.0, w_rot: float = 2.0, **kw) -> CostSpec:
    """The official cost: w_pos·‖p − p*‖ (+ w_rot·quaternion angle when an orientation is given)."""
    terms = [CostTerm(kind="position", weight=w_pos, target=tuple(map(float, target_xyz)))]
    if target_wxyz is not None:
        terms.append(CostTerm(kind="orientation", weight=w_rot, target=tuple(map(float, target_wxyz))))
    return CostSpec(terms=tuple(terms), **kw)


def _finite_vec(term_i: int, kind: str, name: str, value, n: int) -> None:
    if len(value) != n:
        raise CostSpecError(f"term {term_i} ({kind}): {name} needs {n} numbers, got {len(value)}")
    if not all(math.isfinite(float(v)) for v in value):
        raise CostSpecError(f"term {term_i} ({kind}): {name} = {tuple(value)} is not finite")


def validate_spec(spec: CostSpec) -> CostSpec:
    """Return `spec` if it is valid; raise CostSpecError naming the bad term and field otherwise."""
    for name in ("position_tolerance", "orientation_tolerance", "joint_tolerance", "timeout_s", "no_progress_s"):
        v = getattr(spec, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise CostSpecError(f"{name} = {v!r} must be a finite number > 0")
    if len(spec.scene_exempt) > MAX_EXEMPT:
        raise CostSpecError(f"scene_exempt: {len(spec.scene_exempt)} points, at most {MAX_EXEMPT}")
    for k, pt in enumerate(spec.scene_exempt):
        if len(pt) != 3 or not all(math.isfinite(float(v)) for v in pt):
            raise CostSpecError(f"scene_exempt point {k} = {tuple(pt)} is not 3 finite numbers")
    if not spec.terms:
        raise CostSpecError("a cost specification needs at least one term")
    for i, t in enumerate(spec.terms):
        if t.kind not in KINDS:
            raise CostSpecError(f"term {i}: unknown kind {t.kind!r}; known kinds: {list(KINDS)}")
        if not (isinstance(t.weight, (int, float)) and math.isfinite(t.weight) and t.weight >= 0):
            raise CostSpecError(f"term {i} ({t.kind}): weight = {t.weight!r} must be a finite number >= 0")
        if not math.isfinite(t.margin) or t.margin < 0:
            raise CostSpecError(f"term {i} ({t.kind}): margin = {t.margin!r} must be finite and >= 0")
        if t.kind == "position":
            if t.constraint_id:
                _finite_vec(i, t.kind, "offset", t.offset, 3)
                if t.target:
                    raise CostSpecError(f"term {i} (position): give a target or a constraint_id, not both")
            else:
                if not t.target:
                    raise CostSpecError(f"term {i} (position): needs a target (x, y, z) or a constraint_id")
                _finite_vec(i, t.kind, "target", t.target, 3)
        elif t.kind == "orientation":
            _finite_vec(i, t.kind, "target", t.target, 4)
            if np.linalg.norm(t.target) < 1e-6:
                raise CostSpecError(f"term {i} (orientation): target quaternion (w, x, y, z) has zero norm")
        elif t.kind in ("axis_alignment", "axis"):
            _finite_vec(i, t.kind, "axis", t.axis, 3)
            _finite_vec(i, t.kind, "world_axis", t.world_axis, 3)
            if np.linalg.norm(t.axis) < 1e-6 or np.linalg.norm(t.world_axis) < 1e-6:
                raise CostSpecError(f"term {i} ({t.kind}): axis and world_axis must be non-zero")
            top = math.pi if t.kind == "axis_alignment" else 180.0
            if not (math.isfinite(t.angle) and 0 <= t.angle <= top):
                raise CostSpecError(f"term {i} ({t.kind}): angle = {t.angle!r} must be in [0, {top:g}]"
                                    + (" rad" if t.kind == "axis_alignment" else " degrees"))
        elif t.kind == "joint_position":
            if not t.target:
                raise CostSpecError(f"term {i} (joint_position): needs a target (one value per arm joint)")
            _finite_vec(i, t.kind, "target", t.target, len(t.target))
        elif t.kind == "plane":
            _finite_vec(i, t.kind, "target", t.target, 3)
            _finite_vec(i, t.kind, "world_axis", t.world_axis, 3)
            if np.linalg.norm(t.world_axis) < 1e-6:
                raise CostSpecError(f"term {i} (plane): world_axis (the plane's normal) must be non-zero")
        elif t.kind == "collision":
            pts = t.points
            if pts is None:
                raise CostSpecError(f"term {i} (collision): needs obstacle points (M, 3)")
            pts = np.asarray(pts)
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise CostSpecError(f"term {i} (collision): points must have shape (M, 3), got {pts.shape}")
            if pts.shape[0] > MAX_POINTS:
                raise CostSpecError(f"term {i} (collision): {pts.shape[0]} points, at most {MAX_POINTS}")
            if not np.isfinite(pts).all():
                raise CostSpecError(f"term {i} (collision): points contain non-finite values")
    return spec


def spec_from_dicts(terms, **spec_fields) -> CostSpec:
    """A validated CostSpec from term dicts in the reasoner's `CostTerm.to_dict()` form.

    {"kind": "position", "weight": w, "target": [x, y, z]},
    {"kind": "quaternion", "weight": w, "target": [w, x, y, z]},
    {"kind": "axis", "weight": w, "target": world_axis, "ee_vector": [..], "degree": deg};
    any other dict is taken as this module's CostTerm fields.
    """
    out = []
    for i, d in enumerate(terms):
        d = dict(d)
        kind = ALIASES.get(d.get("kind", ""), d.get("kind", ""))
        try:
            if kind == "axis" and "ee_vector" in d:
                out.append(CostTerm(kind="axis", weight=float(d["weight"]), axis=tuple(map(float, d["ee_vector"])),
                                    world_axis=tuple(map(float, d["target"])), angle=float(d.get("degree", 0.0))))
            else:
                d["kind"] = kind
                for key in ("target", "offset", "axis", "world_axis"):
                    if key in d:
                        d[key] = tuple(map(float, d[key]))
                out.append(CostTerm(**d))
        except (TypeError, ValueError, KeyError) as exc:
            raise CostSpecError(f"term {i}: {exc}") from None
    return validate_spec(CostSpec(terms=tuple(out), **spec_fields))


# -- conversion from and to the bus message ------------------------------------
def spec_from_proto(msg) -> CostSpec:
    """A validated CostSpec from a `resem3d.proto.controller_pb2.CostSpec` message."""
    terms = []
    for t in msg.terms:
        kw = dict(kind=ALIASES.get(t.kind, t.kind), weight=t.weight, margin=t.margin, angle=t.angle,
                  constraint_id=t.constraint_id)
        if t.joint_target:
            kw["target"] = tuple(t.joint_target)
        if t.HasField("target_position"):
            kw["target"] = (t.target_position.x, t.target_position.y, t.target_position.z)
        if t.HasField("target_orientation"):
            o = t.target_orientation
            kw["target"] = (o.w, o.x, o.y, o.z)
        if t.HasField("offset"):
            kw["offset"] = (t.offset.x, t.offset.y, t.offset.z)
        if t.HasField("tool_axis"):
            kw["axis"] = (t.tool_axis.x, t.tool_axis.y, t.tool_axis.z)
        if t.HasField("world_axis"):
            kw["world_axis"] = (t.world_axis.x, t.world_axis.y, t.world_axis.z)
        if t.points_xyz_f32:
            if len(t.points_xyz_f32) % 12:
                raise CostSpecError(f"term {len(terms)} ({t.kind}): points_xyz_f32 is not a whole number of float32 xyz triples")
            kw["points"] = np.frombuffer(t.points_xyz_f32, dtype="<f4").reshape(-1, 3)
        terms.append(CostTerm(**kw))
    defaults = CostSpec(terms=())
    spec = CostSpec(
        terms=tuple(terms), id=msg.id,
        position_tolerance=msg.position_tolerance or defaults.position_tolerance,
        orientation_tolerance=msg.orientation_tolerance or defaults.orientation_tolerance,
        joint_tolerance=msg.joint_tolerance or defaults.joint_tolerance,
        timeout_s=msg.timeout_s or defaults.timeout_s,
        no_progress_s=msg.no_progress_s or defaults.no_progress_s,
        scene_exempt=tuple((p.x, p.y, p.z) for p in msg.scene_exempt))
    return validate_spec(spec)


def spec_to_proto(spec: CostSpec):
    from resem3d.proto import common_pb2, controller_pb2

    msg = controller_pb2.CostSpec(id=spec.id, position_tolerance=spec.position_tolerance,
                                  orientation_tolerance=spec.orientation_tolerance,
                                  joint_tolerance=spec.joint_tolerance, timeout_s=spec.timeout_s,
                                  no_progress_s=spec.no_progress_s)
    for x, y, z in spec.scene_exempt:
        msg.scene_exempt.add(x=x, y=y, z=z)
    for t in spec.terms:
        m = msg.terms.add(kind=t.kind, weight=t.weight, margin=t.margin, angle=t.angle, constraint_id=t.constraint_id)
        if t.kind == "joint_position":
            m.joint_target.extend(t.target)
        elif t.kind == "orientation" and t.target:
            m.target_orientation.CopyFrom(common_pb2.Quaternion(w=t.target[0], x=t.target[1], y=t.target[2], z=t.target[3]))
        elif t.target:
            m.target_position.CopyFrom(common_pb2.Vec3(x=t.target[0], y=t.target[1], z=t.target[2]))
        if t.constraint_id:
            m.offset.CopyFrom(common_pb2.Vec3(x=t.offset[0], y=t.offset[1], z=t.offset[2]))
        if t.axis:
            m.tool_axis.CopyFrom(common_pb2.Vec3(x=t.axis[0], y=t.axis[1], z=t.axis[2]))
        if t.world_axis:
            m.world_axis.CopyFrom(common_pb2.Vec3(x=t.world_axis[0], y=t.world_axis[1], z=t.world_axis[2]))
        if t.points is not None:
            m.points_xyz_f32 = np.ascontiguousarray(t.points, dtype="<f4").tobytes()
    return msg


# -- geometry helpers --------------------------------------------------------
@dataclass(frozen=True)
class BaseFrame:
    """T_world_base of the robot: world vectors -> base frame with `to_base`."""
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def point_to_base(self, p) -> np.ndarray:
        return (np.asarray(p, dtype=float) - self.position) @ self.rotation

    def vector_to_base(self, v) -> np.ndarray:
        return np.asarray(v, dtype=float) @ self.rotation

    def rotation_to_base(self, R) -> np.ndarray:
        return self.rotation.T @ np.asarray(R, dtype=float)


class DistanceGrid:
    """Distance to the nearest obstacle point, on a voxel grid (base frame)."""

    def __init__(self, points: np.ndarray, voxel: float = 0.02, pad: float = 0.3, max_cells: int = 4_000_000,
                 dtype=torch.float32) -> None:
        from scipy.ndimage import distance_transform_edt

        points = np.asarray(points, dtype=float).reshape(-1, 3)
        self.far = float(pad)
        if len(points) == 0:
            self.grid = None
            return
        lo = points.min(0) - pad
        hi = points.max(0) + pad
        while np.prod(np.ceil((hi - lo) / voxel) + 1) > max_cells:
            voxel *= 1.25
        shape = (np.ceil((hi - lo) / voxel).astype(int) + 1)
        occ = np.zeros(shape, dtype=bool)
        idx = np.floor((points - lo) / voxel).astype(int)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        dist = distance_transform_edt(~occ) * voxel
        # distance from a voxel's centre to a point inside an occupied voxel: be conservative by half a voxel
        dist = np.maximum(dist - 0.5 * voxel, 0.0)
        self.voxel = voxel
        self.lo = torch.tensor(lo, dtype=dtype)
        self.inv_voxel = 1.0 / voxel
        self.max_index = torch.tensor(shape - 1, dtype=dtype)
        self.strides = torch.tensor([shape[1] * shape[2], shape[2], 1], dtype=dtype)
        self.grid = torch.tensor(dist.ravel(), dtype=dtype)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Distances (...,) at points x (..., 3).

        Points outside the grid read its nearest border voxel, which lies at
        least `pad` from every obstacle point less a voxel: far enough for no cost.
        """
        if self.grid is None:
            return torch.full(x.shape[:-1], self.far, dtype=x.dtype)
        ijk = torch.minimum(((x - self.lo) * self.inv_voxel).clamp_(min=0.0), self.max_index).floor_()
        return self.grid[(ijk @ self.strides).long()]


def _frame_map(offsets: torch.Tensor) -> torch.Tensor:
    """W (12, 3n) with [R.flatten(), p] @ W = the points p + R·o_s (s = 1..n) of offsets (3, n), flattened."""
    n = offsets.shape[1]
    W = offsets.new_zeros(12, n, 3)
    for i in range(3):
        W[3 * i:3 * i + 3, :, i] = offsets           # (R o)_i = Σ_k R[i, k] o_k
        W[9 + i, :, i] = 1.0
    return W.reshape(12, 3 * n)


class SceneCollisionCost:
    """w·Σ_s relu(r_s + m − d(c_s)) per configuration, d a `TorchSceneField`, with an exemption ball.

    `__call__(centres (N, S, 3), exempt (3,) or None, tool)` -> (N,) costs, base frame;
    `of_frames(frames, exempt, tool)` -> the same from the joints' frames (needs `links`).
    `exempt`: the goal's position target: a sphere that reaches within `exempt_radius` of it costs
    nothing, and the margin tapers to 0 near it (`margins`). The objects a motion touches are not
    exempted here: the scene worker leaves them out of the field (`scene_field.SceneFieldBuilder`).

    Broad phase (exact): the trilinear value at x is a convex combination of
    the grid at the corners of x's cell, each within √3 voxels of x, and the
    grid holds the distance to the nearest occupied voxel centre less half a
    voxel; so d(x) ≥ dist(x, B) − (√3 + ½)·voxel, B the box of the occupied
    voxel centres. A sphere whose centre is farther than r_s + m + (√3 + ½)·voxel
    from B has no cost and is not looked up.
    """

    SLACK_VOXELS = math.sqrt(3.0) + 0.5
    # spheres per group of the broad phase of `of_frames`: whole links of the Panda (at most 8 spheres). Smaller
    # groups place fewer centres but cost more small products: on the MPPI bench's collision problems (1 thread,
    # load < 1, before the groups' centres shared one product) of_frames took 3.6 ms with 8, 3.65 with 4, 4.3 with
    # 3 and 4.2 with 2, the batched FK 2.1 ms.
    GROUP = 8

    def __init__(self, field, radii: torch.Tensor, *, weight: float, margin: float = 0.02,
                 exempt_radius: float = 0.0, links: list[tuple[int, torch.Tensor]] | None = None,
                 group: int | None = None, margin_taper: float = 0.0) -> None:
        group = self.GROUP if group is None else int(group)
        if group < 1:
            raise ValueError(f"scene collision: group = {group} must be >= 1")
        for name, v in (("weight", weight), ("margin", margin), ("exempt_radius", exempt_radius),
                        ("margin_taper", margin_taper)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"scene collision: {name} = {v!r} must be finite and >= 0")
        dtype = field.dtype
        radii = radii.to(dtype)
        self.field = field
        self.weight = float(weight)
        self.margin = float(margin)
        self.exempt_radius = float(exempt_radius)
        self.margin_taper = float(margin_taper)
        self.radii = radii
        self.reach = radii + self.margin                                   # (S,)
        # a sphere is exempt when it reaches into the exemption ball: |c - e| < exempt_radius + r
        self.exempt_sq = (self.exempt_radius + radii) ** 2
        self.empty = not bool(np.all(field.occupied_lo <= field.occupied_hi))
        self.occ_lo = torch.tensor(field.occupied_lo if not self.empty else np.zeros(3), dtype=dtype)
        self.occ_hi = torch.tensor(field.occupied_hi if not self.empty else np.zeros(3), dtype=dtype)
        slack = self.SLACK_VOXELS * field.voxel
        self.pass_sq = (self.reach + slack) ** 2                           # (S,): beyond, no cost
        # groups of at most GROUP consecutive spheres of one link (the spheres hanging on one joint): per group,
        # the map from the joint's frame [R (row-major), p] (12,) to its sphere centres (3·n,) and to its bounding
        # centre m (3,), and the squared distance from B beyond which none of its spheres passes (see of_frames)
        self.groups = []
        first = 0
        bound_sq = []
        for joint, offs in links or []:
            offs = offs.to(dtype)
            for a in range(0, offs.shape[1], group):
                o = offs[:, a:a + group]
                n = o.shape[1]
                centre = o.mean(1)
                rho = float(((o - centre[:, None]).norm(dim=0) + radii[first:first + n]).max())
                bound_sq.append((rho + self.margin + slack) ** 2)
                self.groups.append((joint, _frame_map(o), _frame_map(centre[:, None]), self.reach[first:first + n],
                                    self.exempt_sq[first:first + n], first, n))
                first += n
        if links is not None and first != radii.numel():
            raise ValueError(f"scene collision: the links hold {first} spheres, the radii {radii.numel()}")
        self.group_bound_sq = torch.tensor(bound_sq, dtype=dtype)
        # every group's centre from every joint's [R | p] in one product: a block map (12·J, 3·G)
        self.group_joints = sorted({g[0] for g in self.groups})
        centre_map = torch.zeros(12 * len(self.group_joints), 3 * len(self.groups), dtype=dtype)
        for k, g in enumerate(self.groups):
            j = self.group_joints.index(g[0])
            centre_map[12 * j:12 * j + 12, 3 * k:3 * k + 3] = g[2]
        self.centre_map = centre_map

    def _gap_sq(self, x: torch.Tensor) -> torch.Tensor:
        """Squared distance (...,) from x (..., 3) to the box of the occupied voxel centres."""
        g = x - torch.clamp(x, min=self.occ_lo, max=self.occ_hi)
        return torch.linalg.vecdot(g, g)

    def margins(self, tool: torch.Tensor | None, exempt: torch.Tensor | None) -> torch.Tensor | None:
        """The margin (N,) of each configuration, tapered near the goal; None: the full margin everywhere.

        With `margin_taper` t > 0: m·min(1, |p_tool − e| / t), e the goal's
        position target. Near contact the hand must pass
        close to what stands beside its target (the Panda's hand is 20 cm wide;
        distractors stand 3 cm from task objects): with the full 3 cm margin the
        hand's side spheres held a pen grasp 6.8 cm short of its target, 14 cm
        from a mug (pen_into_holder, seed 100). The spheres themselves are
        kept to the end: only the buffer around them shrinks.
        """
        if self.margin_taper <= 0 or tool is None or exempt is None:
            return None
        return self.margin * ((tool - exempt).norm(dim=-1) / self.margin_taper).clamp(max=1.0)

    def _penalty(self, centres: torch.Tensor, sphere: torch.Tensor, exempt: torch.Tensor | None,
                 margin: torch.Tensor | None = None) -> torch.Tensor:
        """relu(r_s + m − d(c)) (M,) at centres (M, 3) of spheres `sphere` (M,), zero where exempt;
        `margin` (M,): each point's m (default the full margin)."""
        reach = self.reach[sphere] if margin is None else self.radii[sphere] + margin
        p = torch.relu(reach - self.field(centres))                       # one batched trilinear lookup
        if exempt is not None and self.exempt_radius > 0:
            pos = p.nonzero().squeeze(1)                                   # few: test only those
            if pos.numel():
                d = centres.index_select(0, pos) - exempt
                p.index_fill_(0, pos[(d * d).sum(-1) < self.exempt_sq[sphere.index_select(0, pos)]], 0.0)
        return p

    def __call__(self, centres: torch.Tensor, exempt: torch.Tensor | None = None,
                 tool: torch.Tensor | None = None) -> torch.Tensor:
        """(N,) costs of centres (N, S, 3); `tool` (N, 3): the tool positions, for the margin's taper."""
        N, S, _ = centres.shape
        pen = centres.new_zeros(N * S)
        if self.empty or N * S == 0:
            return pen.view(N, S).sum(-1)
        flat = centres.reshape(-1, 3)
        hit = (self._gap_sq(centres) < self.pass_sq).view(-1).nonzero().squeeze(1)
        if hit.numel():
            m = self.margins(tool, exempt)
            pen.index_copy_(0, hit, self._penalty(flat.index_select(0, hit), hit % S, exempt,
                                                  None if m is None else m[hit // S]))
        return self.weight * pen.view(N, S).sum(-1)

    def of_frames(self, frames, exempt: torch.Tensor | None = None, tool: torch.Tensor | None = None) -> torch.Tensor:
        """The same cost from the joints' frames (`TorchFK.forward(..., frames=True).frames`) -> (N,).

        Spheres are tested in groups of up to `GROUP` consecutive spheres of
        one link (offsets o_s in its joint's frame): a group's bounding centre
        c = p_j + R_j·m, with ρ = max_s |o_s − m| + r_s; when
        dist(c, B) ≥ ρ + m + (√3 + ½)·voxel no sphere of it passes the sphere
        test (exact), so its centres are not even placed. The centres of the
        groups that pass are placed for those samples only (one small matrix
        product per group: [R | p] times a constant map) and all looked up in one
        batched call. Where the arm is far from everything (most of a task) the
        term costs the group test: a few passes over (N, 3) per group.
        """
        if not self.groups:
            raise ValueError("scene collision: of_frames needs the links (SceneCollisionCost(..., links=...))")
        N = frames[0][1].shape[0]
        pen = frames[0][1].new_zeros(N)
        if self.empty:
            return pen
        G = len(self.groups)
        poses = torch.cat([t for j in self.group_joints for t in (frames[j][0].reshape(N, 9), frames[j][1])], 1)
        pose = {j: poses[:, 12 * k:12 * k + 12] for k, j in enumerate(self.group_joints)}   # [R | p] (N, 12)
        centres = (poses @ self.centre_map).view(N, G, 3)
        hit = (self._gap_sq(centres) < self.group_bound_sq).T.nonzero()            # (P, 2): group, sample
        if hit.numel() == 0:
            return pen
        counts = torch.bincount(hit[:, 0], minlength=G).tolist()
        rows = hit[:, 1].split(counts)
        placed, sizes, used = [], [], []
        for g, (joint, smap, _, reach, esq, first, n) in enumerate(self.groups):
            if counts[g]:
                placed.append((pose[joint].index_select(0, rows[g]) @ smap).view(-1, 3))
                sizes.append(counts[g] * n)
                used.append(g)
        # the penalty per group, not `_penalty` on every placed centre with repeated sphere and row indices:
        # that reads more simply but measured ~20 % slower here (of_frames 8.2 vs 6.7 ms, p50 of 3 alternated runs)
        flat = torch.cat(placed)
        d = self.field(flat).split(sizes)                                         # one batched trilinear lookup
        out_rows, out_cost = [], []
        margins = self.margins(tool, exempt)
        for k, g in enumerate(used):
            _, _, _, reach, esq, first, n = self.groups[g]
            if margins is None:
                pg = torch.relu(reach - d[k].view(-1, n))                         # (h, n)
            else:
                pg = torch.relu(self.radii[first:first + n] + margins.index_select(0, rows[g]).unsqueeze(1)
                                - d[k].view(-1, n))
            if exempt is not None and self.exempt_radius > 0:
                pos = pg.nonzero()
                if pos.numel():
                    c = placed[k].view(-1, n, 3)[pos[:, 0], pos[:, 1]] - exempt
                    inside = (c * c).sum(-1) < esq[pos[:, 1]]
                    pg[pos[inside, 0], pos[inside, 1]] = 0.0
            out_rows.append(rows[g])
            out_cost.append(pg.sum(-1))
        pen.index_add_(0, torch.cat(out_rows), torch.cat(out_cost))
        return self.weight * pen

    def brute_force(self, centres: torch.Tensor, exempt: torch.Tensor | None = None,
                    tool: torch.Tensor | None = None) -> torch.Tensor:
        """The same cost with every centre looked up (no broad phase): the reference of `__call__`."""
        N, S, _ = centres.shape
        sphere = torch.arange(S).repeat(N)
        m = self.margins(tool, exempt)
        m = None if m is None else m.repeat_interleave(S)
        return self.weight * self._penalty(centres.reshape(-1, 3), sphere, exempt, m).view(N, S).sum(-1)

    def clearance(self, centres: torch.Tensor) -> torch.Tensor:
        """min_s d(c_s) − r_s per configuration (N,): the field's clearance of the arm (m)."""
        return (self.field(centres) - (self.reach - self.margin)).amin(-1)


@dataclass
class _Compiled:
    kind: str
    weight: float
    data: dict


class CostFunction:
    """The batched step cost of a validated `CostSpec` for one robot.

    `__call__(q, u, u_prev, fk)` -> (K, H) step costs, where q, u are (K, H, n),
    u_prev (n,) the last applied command and fk the forward kinematics of q
    flattened to (K·H) (with spheres when `needs_spheres`).
    """

    def __init__(self, spec: CostSpec, *, lower, upper, base: BaseFrame | None = None,
                 constraints: Mapping[str, np.ndarray] | None = None, sphere_radii: torch.Tensor | None = None,
                 sphere_joint: torch.Tensor | None = None,
                 voxel: float = 0.02, dtype=torch.float32) -> None:
        self.spec = validate_spec(spec)
        self.base = base or BaseFrame()
        self.dtype = dtype
        self.lower = torch.tensor(np.array(lower, dtype=float), dtype=dtype)
        self.upper = torch.tensor(np.array(upper, dtype=float), dtype=dtype)
        self.sphere_radii = sphere_radii
        self.sphere_joint = sphere_joint
        self.has_point_obstacles = any(t.kind == "collision" and t.weight > 0 for t in spec.terms)
        self.voxel = voxel
        self.terms: list[_Compiled] = []
        self.needs_spheres = False
        self.missing_constraints: list[str] = []
        for t in spec.terms:
            if t.weight == 0:
                continue
            self.terms.append(_Compiled(t.kind, float(t.weight), self._compile(t)))
        self.update_constraints(constraints or {})

    def _compile(self, t: CostTerm) -> dict:
        tt = lambda a: torch.tensor(np.asarray(a, dtype=float), dtype=self.dtype)  # noqa: E731
        if t.kind == "position":
            d = {"constraint_id": t.constraint_id, "offset": np.asarray(t.offset, dtype=float)}
            d["target"] = tt(self.base.point_to_base(t.target)) if t.target else None
            return d
        if t.kind == "orientation":
            return {"R": tt(self.base.rotation_to_base(quat_to_matrix(t.target)))}
        if t.kind in ("axis_alignment", "axis"):
            a = np.asarray(t.axis, dtype=float)
            b = self.base.vector_to_base(t.world_axis)
            scale = 1.0 if t.kind == "axis_alignment" else 180.0 / math.pi
            return {"axis": tt(a / np.linalg.norm(a)), "world": tt(b / np.linalg.norm(b)),
                    "angle": float(t.angle) / scale, "scale": scale}
        if t.kind == "joint_position":
            if len(t.target) != len(self.lower):
                raise CostSpecError(f"joint_position term: target has {len(t.target)} values, "
                                    f"the arm has {len(self.lower)} joints")
            return {"q": tt(t.target)}
        if t.kind == "joint_limits":
            return {"margin": float(t.margin)}
        if t.kind == "plane":
            if self.sphere_radii is None or self.sphere_radii.numel() == 0:
                raise CostSpecError("plane term: this robot has no collision sphere model")
            self.needs_spheres = True
            n = self.base.vector_to_base(t.world_axis)
            n = n / np.linalg.norm(n)
            radii = self.sphere_radii.clone()
            if self.sphere_joint is not None:
                # spheres on the first joint only turn about the base's axis: they cannot be moved off a plane
                radii[self.sphere_joint == 0] = -1e9
            return {"normal": tt(n), "offset": float(n @ self.base.point_to_base(t.target)),
                    "margin": float(t.margin), "radii": radii}
        if t.kind == "collision":
            if self.sphere_radii is None or self.sphere_radii.numel() == 0:
                raise CostSpecError("collision term: this robot has no collision sphere model")
            self.needs_spheres = True
            pts = self.base.point_to_base(np.asarray(t.points, dtype=float))
            return {"grid": DistanceGrid(pts, voxel=self.voxel, dtype=self.dtype), "margin": float(t.margin)}
        return {}

    def update_constraints(self, constraints: Mapping[str, np.ndarray]) -> None:
        """Move the position targets that follow tracked constraint points (world frame)."""
        missing = []
        for c in self.terms:
            cid = c.data.get("constraint_id")
            if not cid:
                continue
            if cid in constraints:
                p = np.asarray(constraints[cid], dtype=float) + c.data["offset"]
                c.data["target"] = torch.tensor(self.base.point_to_base(p), dtype=self.dtype)
            elif c.data.get("target") is None:
                missing.append(cid)
        self.missing_constraints = missing

    @property
    def ready(self) -> bool:
        return not self.missing_constraints

    def __call__(self, q: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor, fk) -> torch.Tensor:
        K, H, n = q.shape
        total = q.new_zeros((K, H))
        pos = fk.pos.view(K, H, 3)
        for c in self.terms:
            d = c.data
            if c.kind == "position":
                cost = torch.linalg.vector_norm(pos - d["target"], dim=-1)
            elif c.kind == "orientation":
                cos = ((fk.rot * d["R"]).sum((-1, -2)) - 1.0) * 0.5
                cost = torch.acos(cos.clamp(-1.0, 1.0)).view(K, H)
            elif c.kind in ("axis_alignment", "axis"):
                v = fk.rot @ d["axis"]
                cos = (v @ d["world"]).clamp(-1.0, 1.0)
                cost = (torch.acos(cos) - d["angle"]).abs().view(K, H) * d["scale"]
            elif c.kind == "joint_position":
                cost = torch.linalg.vector_norm(q - d["q"], dim=-1)
            elif c.kind == "joint_limits":
                m = d["margin"]
                cost = (torch.relu(self.lower + m - q) + torch.relu(q - self.upper + m)).sum(-1)
            elif c.kind == "velocity":
                cost = (u * u).sum(-1)
            elif c.kind == "smoothness":
                du = torch.diff(u, dim=1, prepend=u_prev.expand(K, 1, n))
                cost = (du * du).sum(-1)
            elif c.kind == "collision":
                dist = d["grid"](fk.spheres)                               # (K*H, S)
                cost = torch.relu(self.sphere_radii + d["margin"] - dist).sum(-1).view(K, H)
            elif c.kind == "plane":
                dist = fk.spheres @ d["normal"] - d["offset"]              # signed, (K*H, S)
                cost = torch.relu(d["radii"] + d["margin"] - dist).sum(-1).view(K, H)
            else:  # validated above
                raise AssertionError(c.kind)
            total = total + c.weight * cost
        return total

    def errors(self, pos: np.ndarray, rot: np.ndarray, q=None) -> tuple[float, float, float]:
        """(position m, orientation rad, joint rad) errors of one state (base frame), NaN where no such term."""
        pe, re, je = math.nan, math.nan, math.nan
        for c in self.terms:
            if c.kind == "joint_position" and q is not None:
                je = float(np.linalg.norm(np.asarray(q) - c.data["q"].double().numpy()))
            if c.kind == "position" and c.data.get("target") is not None:
                pe = float(np.linalg.norm(pos - c.data["target"].double().numpy()))
            elif c.kind == "orientation":
                cos = (np.sum(rot * c.data["R"].double().numpy()) - 1.0) * 0.5
                re = float(math.acos(min(1.0, max(-1.0, cos))))
            elif c.kind in ("axis_alignment", "axis"):
                v = rot @ c.data["axis"].double().numpy()
                ang = math.acos(min(1.0, max(-1.0, float(v @ c.data["world"].double().numpy()))))
                re = abs(ang - c.data["angle"]) if math.isnan(re) else max(re, abs(ang - c.data["angle"]))
        return pe, re, je

    def position_target(self) -> np.ndarray | None:
        for c in self.terms:
            if c.kind == "position" and c.data.get("target") is not None:
                return c.data["target"].double().numpy()
        return None

    def axis_targets(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """(tool axis, base-frame direction, angle rad) of every axis term, for IK."""
        return [(c.data["axis"].double().numpy(), c.data["world"].double().numpy(), c.data["angle"])
                for c in self.terms if c.kind in ("axis_alignment", "axis")]

    def orientation_target(self) -> np.ndarray | None:
        for c in self.terms:
            if c.kind == "orientation":
                return c.data["R"].double().numpy()
        return None


__all__ = ["KINDS", "CostSpecError", "CostTerm", "CostSpec", "default_reach_spec", "validate_spec",
           "spec_from_proto", "spec_to_proto", "spec_from_dicts", "CostFunction", "BaseFrame", "DistanceGrid",
           "SceneCollisionCost",
           "quat_to_matrix", "matrix_to_quat", "replace"]
