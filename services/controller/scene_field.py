"""The scene distance field: an ESDF on a voxel grid, built from depth point clouds.

`SceneField.from_points(points, ...)` takes the camera points (already in the
robot's base frame), drops those that belong to the robot itself (inside one
of the arm's collision spheres at the frame's joint state, inflated by
`robot_pad`), those of the held object (within `held_radius` of the given
centres) and those outside the workspace box, marks the remaining points'
voxels occupied and computes, for every voxel centre, the Euclidean distance
to the nearest occupied voxel centre, less half a voxel (a point anywhere in
an occupied voxel is then never farther than the field says, up to the
voxel's half diagonal).

Library: the distance transform is `scipy.ndimage.distance_transform_edt`, an
exact Euclidean distance transform (Maurer's linear-time algorithm, in C) from a
well-kept library that is already a dependency of the project; it is exact
rather than a chamfer approximation, and on the grids used here (about 10^5
voxels) it takes a few milliseconds, inside a camera frame. TSDF/ESDF
libraries built for mapping (nvblox, voxblox, Open3D's VoxelBlockGrid)
integrate over time or need a GPU and build steps this project does not have;
a fresh field per frame from the current points is what a scene with moving
distractors needs here.

The grid is the bounding box of the kept points padded by `pad` on every
side (points outside the workspace box `lo`, `hi` are dropped first; the grid
itself is not clipped to that box). A query outside the grid is clamped to
it and reads a border voxel, whose centre is at least `pad` from every point:
so with `pad` above the largest sphere radius + margin, nothing outside the
grid costs anything, as the cost's broad phase assumes. (Clipped to the box,
the grid's floor was the table-top cut `scene_min_z` itself, right at the
obstacles standing on it: every rollout state below it read the distance of
the cut's layer above it, a phantom penalty that the broad phase, working on
true positions, did not see, and that held a grasp 3 cm above a pen.)

Lookups (`TorchSceneField`) are trilinear and batched: one call of torch's
2-D `grid_sample` for any number of query points (the sphere centres of MPPI),
two bilinear reads per point of the grid's z-slices stacked into one image
(see the class). Measured on this machine (2 shared cores, load 5), for 155k
points, before that layout: the 3-D grid_sample ~14 ms, an explicit 8-corner
gather with torch ops ~35-58 ms, SciPy's map_coordinates ~29 ms; at load < 1
the 3-D call took 3.6 ms where the 2-D one takes 0.8 ms for twice the reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch


def robot_point_mask(points: np.ndarray, centres: np.ndarray, radii: np.ndarray, pad: float) -> np.ndarray:
    """True for points within r_s + pad of any sphere centre (the robot's own points)."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    centres = np.asarray(centres, dtype=np.float32).reshape(-1, 3)
    radii = np.asarray(radii, dtype=np.float32).reshape(-1)
    mask = np.zeros(len(points), dtype=bool)
    if len(centres) == 0 or len(points) == 0:
        return mask
    # coarse cull: only points inside the spheres' bounding box can be the robot's
    reach = float(radii.max()) + pad
    box_lo = centres.min(0) - reach
    box_hi = centres.max(0) + reach
    cand = np.nonzero(((points >= box_lo) & (points <= box_hi)).all(1))[0]
    if len(cand) == 0:
        return mask
    p = points[cand]
    limit = (radii + pad) ** 2
    inside = np.zeros(len(cand), dtype=bool)
    for c, l2 in zip(centres, limit):
        d = p - c
        inside |= np.einsum("ij,ij->i", d, d) <= l2
    mask[cand] = inside
    return mask


@dataclass
class SceneField:
    """Distance (m) to the nearest obstacle point at the voxel centres lo + voxel * (i, j, k)."""

    dist: np.ndarray            # (X, Y, Z) float32
    lo: np.ndarray              # (3,) base-frame position of voxel (0, 0, 0)'s centre
    voxel: float
    n_points: int = 0           # obstacle points kept
    n_robot: int = 0            # points removed as the robot's
    n_held: int = 0             # points removed as the held object's
    n_object: int = 0           # points removed as the touched objects' (see SceneFieldBuilder)
    far: float = 1.0            # the value of a field with no obstacle

    @classmethod
    def from_points(cls, points, *, voxel: float = 0.02, pad: float = 0.3,
                    lo=(-1.0, -1.0, -0.3), hi=(1.0, 1.0, 1.4),
                    robot_spheres: tuple[np.ndarray, np.ndarray] | None = None, robot_pad: float = 0.03,
                    held_centres=None, held_radius: float = 0.0, min_points: int = 1) -> "SceneField":
        """The field of `points` (N, 3), base frame, with the robot's and the held object's points left out.

        `robot_spheres`: (centres (S, 3), radii (S,)) of the arm at the frame's
        joint state; `held_centres` (M, 3): points within `held_radius` of one
        of them are the held object's. A voxel is occupied when at least
        `min_points` points fall in it (2 for a noisy camera: see `SceneFieldBuilder`).
        """
        if not (voxel > 0 and math.isfinite(voxel)):
            raise ValueError(f"voxel = {voxel!r} must be a length > 0")
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(1)]
        lo = np.asarray(lo, dtype=np.float32)
        hi = np.asarray(hi, dtype=np.float32)
        pts = pts[((pts >= lo) & (pts <= hi)).all(1)]
        n_robot = n_held = 0
        if robot_spheres is not None and len(pts):
            m = robot_point_mask(pts, robot_spheres[0], robot_spheres[1], robot_pad)
            n_robot = int(m.sum())
            pts = pts[~m]
        if held_centres is not None and held_radius > 0 and len(pts):
            hc = np.asarray(held_centres, dtype=np.float32).reshape(-1, 3)
            m = robot_point_mask(pts, hc, np.zeros(len(hc)), held_radius)
            n_held = int(m.sum())
            pts = pts[~m]
        if len(pts) == 0:
            return cls(dist=np.full((2, 2, 2), pad, dtype=np.float32), lo=lo.astype(float), voxel=float(voxel),
                       n_robot=n_robot, n_held=n_held, far=float(pad))
        from scipy.ndimage import distance_transform_edt

        # not clipped to (lo, hi): a query outside the grid reads its border, at least `pad` from every point
        g_lo = pts.min(0) - pad
        g_hi = pts.max(0) + pad
        shape = np.maximum(np.ceil((g_hi - g_lo) / voxel).astype(int) + 1, 2)
        idx = np.clip(np.rint((pts - g_lo) / voxel).astype(int), 0, shape - 1)
        flat = np.ravel_multi_index((idx[:, 0], idx[:, 1], idx[:, 2]), tuple(shape))
        occ = (np.bincount(flat, minlength=int(np.prod(shape))) >= max(1, int(min_points))).reshape(tuple(shape))
        if not occ.any():
            return cls(dist=np.full((2, 2, 2), pad, dtype=np.float32), lo=lo.astype(float), voxel=float(voxel),
                       n_points=len(pts), n_robot=n_robot, n_held=n_held, far=float(pad))
        dist = distance_transform_edt(~occ, sampling=voxel).astype(np.float32)
        dist = np.maximum(dist - 0.5 * voxel, 0.0)
        return cls(dist=dist, lo=g_lo.astype(float), voxel=float(voxel), n_points=len(pts), n_robot=n_robot,
                   n_held=n_held, far=float(pad))

    def distance(self, x) -> np.ndarray:
        """Trilinear distances at points x (..., 3) (numpy reference of `TorchSceneField`)."""
        x = np.asarray(x, dtype=float)
        shape = np.array(self.dist.shape)
        f = np.clip((x - self.lo) / self.voxel, 0.0, shape - 1.0)
        i = np.minimum(np.floor(f).astype(int), shape - 2)
        t = f - i
        out = np.zeros(x.shape[:-1])
        for a in (0, 1):
            for b in (0, 1):
                for c in (0, 1):
                    w = (t[..., 0] if a else 1 - t[..., 0]) * (t[..., 1] if b else 1 - t[..., 1]) * \
                        (t[..., 2] if c else 1 - t[..., 2])
                    out += w * self.dist[i[..., 0] + a, i[..., 1] + b, i[..., 2] + c]
        return out

    def to_torch(self, dtype=torch.float32, device="cpu") -> "TorchSceneField":
        return TorchSceneField(self, dtype=dtype, device=device)

    # -- the bus message ---------------------------------------------------------
    def to_proto(self, header=None):
        from resem3d.proto import scene_field_pb2

        msg = scene_field_pb2.SceneField(
            voxel=self.voxel, origin_x=float(self.lo[0]), origin_y=float(self.lo[1]), origin_z=float(self.lo[2]),
            size_x=int(self.dist.shape[0]), size_y=int(self.dist.shape[1]), size_z=int(self.dist.shape[2]),
            distance_f16=np.ascontiguousarray(self.dist, dtype="<f2").tobytes(), n_points=self.n_points,
            n_robot_points=self.n_robot, n_held_points=self.n_held, far=self.far, n_object_points=self.n_object)
        if header is not None:
            msg.header.CopyFrom(header)
        return msg

    @classmethod
    def from_proto(cls, msg) -> "SceneField":
        shape = (msg.size_x, msg.size_y, msg.size_z)
        if min(shape) < 2 or not (msg.voxel > 0):
            raise ValueError(f"scene field of shape {shape} and voxel {msg.voxel}")
        n = shape[0] * shape[1] * shape[2]
        if len(msg.distance_f16) != 2 * n:
            raise ValueError(f"scene field: {len(msg.distance_f16)} bytes for {n} float16 voxels")
        dist = np.frombuffer(msg.distance_f16, dtype="<f2").astype(np.float32).reshape(shape)
        return cls(dist=dist, lo=np.array([msg.origin_x, msg.origin_y, msg.origin_z]), voxel=float(msg.voxel),
                   n_points=msg.n_points, n_robot=msg.n_robot_points, n_held=msg.n_held_points, far=msg.far,
                   n_object=msg.n_object_points)


def depth_points(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float, T_world_cam: np.ndarray,
                 stride: int = 4, max_depth: float = 3.0) -> np.ndarray:
    """World points (M, 3) of every `stride`-th pixel of a depth image (m, NaN or <= 0 = none), OpenCV camera."""
    d = np.asarray(depth_m, dtype=np.float32)[::stride, ::stride]
    h, w = d.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32) * stride
    ok = np.isfinite(d) & (d > 0) & (d < max_depth)
    z = d[ok]
    pc = np.stack([(u[ok] - cx) / fx * z, (v[ok] - cy) / fy * z, z], -1)
    T = np.asarray(T_world_cam, dtype=np.float32)
    return pc @ T[:3, :3].T + T[:3, 3]


class SceneFieldBuilder:
    """The field of the latest frame of each camera, each with the robot's state at that frame.

    `add_frame(camera, points_world, q, holding)` keeps the camera's newest
    points (mapped into the base frame) with the arm's state q; `build()`
    leaves out, per frame, the arm's own points (within `robot_pad` of its URDF
    surface at q when a `surface` (`resem3d.robots.surface.RobotSurface`) is given, else
    within its collision spheres + `robot_pad`) and, when `holding`, those
    within `held_radius` of the tool (the held object), and those of the
    objects the current motion touches (`set_objects`, from its CostSpec):
    inside one of their boxes grown by `object_pad` (perception's box of each
    grounded part's mask points, moved with the part), or within
    `object_radius` of one of their points that has no box; then builds one
    `SceneField` from what is left of all cameras.

    Why the touched objects leave the field rather than exempting the arm's
    spheres near them: a sphere of the hand reaches 11 cm, so a sphere
    exemption around the mug also exempted the pen holder standing 3-8 cm
    beside it (5 touches in one mug_to_plate episode, seed 100). A ball of
    8 cm around its part centroids covers a mug (a cylinder of radius 4 cm,
    9 cm tall: its rim is 6 cm from the body's centre, and a centroid seen from
    one side sits 1-3 cm off) and takes a patch out of the near face of a
    neighbour 3 cm beside it; it does not cover a toaster's top, which then held
    the hand off its lever. A box of the part's own points, grown by 2 cm, does
    both.

    Defaults for a live camera (a table fills the view): 3 cm voxels, 15 cm of
    padding (the cost needs distances up to the largest r + m, 11 cm for the
    Panda) and nothing below z = -5 cm in the base frame (the table top is at
    0 in the simulator's workcell, the floor under it is left out): a table-wide
    field is then ~40k voxels and builds in ~50 ms at load 19 here, against
    ~0.4 s for 2 cm voxels over the default box of `SceneField.from_points`.
    """

    def __init__(self, fk, base, *, voxel: float = 0.03, pad: float = 0.15, lo=(-1.0, -1.0, -0.05),
                 hi=(1.0, 1.0, 1.2), robot_pad: float = 0.03, held_radius: float = 0.08, min_points: int = 1,
                 surface=None, object_radius: float = 0.08, object_pad: float = 0.02) -> None:
        self.fk, self.base = fk, base
        self.voxel, self.pad, self.lo, self.hi = voxel, pad, lo, hi
        self.min_points = min_points
        self.surface = surface          # a resem3d.robots.surface.RobotSurface: the arm's points by its URDF geometry
        self.robot_pad, self.held_radius = robot_pad, held_radius
        self.object_radius, self.object_pad = object_radius, object_pad
        self.object_points = np.zeros((0, 3))
        self.object_boxes = np.zeros((0, 2, 3))
        self.frames: dict[str, tuple] = {}
        self.radii = fk.sphere_radii.double().numpy()

    def add_frame(self, camera: str, points_world: np.ndarray, q, holding: bool = False) -> None:
        pts = self.base.point_to_base(np.asarray(points_world, dtype=float).reshape(-1, 3)).astype(np.float32)
        # the spheres only when they are the self-filter (no URDF surface given)
        res = self.fk.forward(torch.tensor(np.asarray(q), dtype=self.fk.dtype).view(1, -1),
                              spheres=self.surface is None)
        centres = res.spheres[0].double().numpy() if self.surface is None else None
        tool = res.pos[0].double().numpy() if holding else None
        self.frames[camera] = (pts, centres, tool, np.asarray(q, dtype=float).copy())

    def set_objects(self, points_world, boxes_world=()) -> None:
        """The points and (lo, hi) boxes (world frame) of the objects the current motion touches; () = none.
        A box is kept in the base frame as the box of its corners (the same box when the base is only
        turned about z by a multiple of pi/2, as the workcell mounts both robots)."""
        pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
        self.object_points = self.base.point_to_base(pts[np.isfinite(pts).all(1)]) if len(pts) else np.zeros((0, 3))
        out = []
        for lo, hi in boxes_world:
            lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
            if np.isfinite(lo).all() and np.isfinite(hi).all() and (hi >= lo).all():
                corners = np.array([[(hi if i & (1 << k) else lo)[k] for k in range(3)] for i in range(8)])
                c = self.base.point_to_base(corners)
                out.append((c.min(0), c.max(0)))
        self.object_boxes = np.array(out, dtype=float).reshape(-1, 2, 3)

    def build(self) -> SceneField | None:
        if not self.frames:
            return None
        kept, n_robot, n_held, n_object = [], 0, 0, 0
        objects, boxes = self.object_points, self.object_boxes
        for pts, centres, tool, q in self.frames.values():
            if self.surface is not None:
                m = self.surface.mask(pts, q, self.robot_pad)
            else:
                m = robot_point_mask(pts, centres, self.radii, self.robot_pad)
            n_robot += int(m.sum())
            pts = pts[~m]
            if tool is not None and self.held_radius > 0:
                h = robot_point_mask(pts, tool[None], np.zeros(1), self.held_radius)
                n_held += int(h.sum())
                pts = pts[~h]
            o = np.zeros(len(pts), dtype=bool)
            if len(objects) and self.object_radius > 0:
                o |= robot_point_mask(pts, objects, np.zeros(len(objects)), self.object_radius)
            for lo, hi in boxes:
                o |= ((pts >= lo - self.object_pad) & (pts <= hi + self.object_pad)).all(1)
            n_object += int(o.sum())
            pts = pts[~o]
            kept.append(pts)
        field = SceneField.from_points(np.concatenate(kept), voxel=self.voxel, pad=self.pad, lo=self.lo, hi=self.hi,
                                       min_points=self.min_points)
        field.n_robot, field.n_held, field.n_object = n_robot, n_held, n_object
        return field


class TorchSceneField:
    """Batched trilinear lookups of a `SceneField` in torch.

    Trilinear = two bilinear lookups and a lerp along z: the grid's z-slices are
    stacked into one (Z·Y, X) image, and a query at voxel coordinates (u, v, w)
    reads that image at (u, v + k·Y) and (u, v + (k+1)·Y), k = ⌊w⌋, in one call
    of torch's 2-D `grid_sample`. The value is exactly the trilinear one (v is
    clamped to [0, Y−1], so the bilinear rows never mix two slices). Why not the
    3-D `grid_sample`: its CPU kernel is a scalar loop, the 2-D one is
    vectorised; measured here (1 thread, load < 1): 155k trilinear lookups 3.6 ms
    with the 3-D call, 311k bilinear ones 0.8 ms with the 2-D call. The same
    call runs on CUDA.
    """

    def __init__(self, field: SceneField, dtype=torch.float32, device="cpu") -> None:
        d = np.asarray(field.dist, dtype=np.float32)
        X, Y, Z = d.shape
        self.lo = torch.tensor(field.lo, dtype=dtype, device=device)
        self.field = field
        self.dtype = dtype
        # rows k·Y + j, columns i: slice k of the grid is the k-th band of Y rows
        self.image = torch.tensor(np.ascontiguousarray(d.transpose(2, 1, 0)).reshape(Z * Y, X), dtype=dtype,
                                  device=device).view(1, 1, Z * Y, X)
        self.inv_voxel = 1.0 / field.voxel
        self.u_max = torch.tensor([X - 1, Y - 1, Z - 1], dtype=dtype, device=device)
        self.u_min = torch.zeros(3, dtype=dtype, device=device)
        # voxel coordinates -> grid_sample's [-1, 1] (align_corners=True)
        self.gx = 2.0 / (X - 1)
        self.gy = 2.0 / (Z * Y - 1)
        self.Y = Y
        self.z_top = Z - 2                  # the lower slice of a query is at most Z - 2
        # bounding box of the occupied voxels' centres (distance 0); empty (lo > hi) when there is none
        occ = np.argwhere(d <= 0.0)
        if len(occ):
            self.occupied_lo = np.asarray(field.lo) + occ.min(0) * field.voxel
            self.occupied_hi = np.asarray(field.lo) + occ.max(0) * field.voxel
        else:
            self.occupied_lo, self.occupied_hi = np.full(3, np.inf), np.full(3, -np.inf)
        self.voxel = field.voxel

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Trilinear distances (...,) at points x (..., 3).

        Queries outside the grid read the nearest point of its border (the
        clamped lookup described in the module's docstring).
        """
        shape = x.shape[:-1]
        u = torch.clamp((x.reshape(-1, 3) - self.lo) * self.inv_voxel, min=self.u_min, max=self.u_max)
        k = u[:, 2].floor().clamp_(max=self.z_top)
        t = u[:, 2] - k
        row = u[:, 1] + k * self.Y
        g = torch.empty((1, u.shape[0], 2, 2), dtype=x.dtype, device=x.device)
        g[0, :, :, 0] = (u[:, 0] * self.gx - 1.0).unsqueeze(1)
        g[0, :, 0, 1] = row * self.gy - 1.0
        g[0, :, 1, 1] = (row + self.Y) * self.gy - 1.0
        ab = torch.nn.functional.grid_sample(self.image, g, mode="bilinear", padding_mode="border",
                                             align_corners=True)[0, 0]          # (M, 2): slices k and k + 1
        return torch.lerp(ab[:, 0], ab[:, 1], t).view(shape)


__all__ = ["SceneField", "SceneFieldBuilder", "TorchSceneField", "depth_points", "robot_point_mask"]
