"""The robot's own points in a depth cloud: its URDF geometry placed at the frame's joint state.

`RobotSurface(arm)` reads every link's collision geometry from the robot's URDF
(meshes through trimesh; boxes, cylinders and spheres built with trimesh) and
samples its surface about every `spacing` metres, once, in the link's frame.
`mask(points, q, pad)` places the samples with Pinocchio's frame placements at
q and marks the points within `pad` of one (a SciPy cKDTree of the samples,
queried with `distance_upper_bound`). The camera sees surfaces, so surface
samples are what a point of the arm lies near; `pad` covers the samples'
spacing, the depth noise and the visual meshes' small excess over the
collision ones.

Why the URDF rather than the cost's collision spheres: the spheres sit on the
segments between joint origins, and the Panda's links bulge off those (the
elbow and wrist housings) by more than the spheres' 3 cm pad. Those points
stayed in the scene field as obstacles where the arm itself was: in the
approach poses of a task (pen_into_holder, seed 100, noise-free depth, the
arm's full meshes drawn) 3-17 occupied 3 cm voxels above 18 cm, where the
scene has nothing, with a 5 cm pad still 2-14; the controller then pushed the
arm off its own ghost and the approach never converged.

Collision rather than visual geometry: the Panda's visuals are COLLADA
(.dae), which trimesh reads only with pycollada; its collision meshes (.stl)
enclose the visuals. The fingers are placed at several openings (see the
class): with them at one opening, the open fingers' tips stayed in the field
beside the tool and the grasp stalled 3 cm short of the pen.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin


def _origin(el) -> np.ndarray:
    """4x4 transform of a URDF <origin> (xyz, rpy: fixed-axis roll-pitch-yaw), identity if absent."""
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    r, p, y = (float(v) for v in el.get("rpy", "0 0 0").split())
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    T[:3, :3] = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                          [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                          [-sp, cp * sr, cp * cr]])
    T[:3, 3] = xyz
    return T


def _resolve(uri: str, urdf: Path, package_dirs) -> Path:
    if uri.startswith("package://"):
        rel = uri[len("package://"):]
        for root in package_dirs:
            cand = Path(root) / rel
            if cand.exists():
                return cand
        raise FileNotFoundError(f"{uri}: not under any of {list(map(str, package_dirs))}")
    path = Path(uri.removeprefix("file://"))
    return path if path.is_absolute() else urdf.parent / path


def _geometry_mesh(geom, urdf: Path, package_dirs):
    import trimesh

    if (m := geom.find("mesh")) is not None:
        mesh = trimesh.load(_resolve(m.get("filename"), urdf, package_dirs), force="mesh")
        scale = [float(v) for v in m.get("scale", "1 1 1").split()]
        mesh.apply_scale(scale)
        return mesh
    if (b := geom.find("box")) is not None:
        return trimesh.creation.box(extents=[float(v) for v in b.get("size").split()])
    if (c := geom.find("cylinder")) is not None:
        return trimesh.creation.cylinder(radius=float(c.get("radius")), height=float(c.get("length")), sections=24)
    if (s := geom.find("sphere")) is not None:
        return trimesh.creation.icosphere(subdivisions=2, radius=float(s.get("radius")))
    return None


def link_surface_samples(urdf: Path, package_dirs=(), spacing: float = 0.01) -> dict[str, np.ndarray]:
    """{link: (n, 3) points on its collision surfaces, in the link's frame}, about `spacing` apart."""
    import trimesh

    root = ET.parse(urdf).getroot()
    out: dict[str, np.ndarray] = {}
    rng = np.random.default_rng(0)
    for link in root.findall("link"):
        pts = []
        for col in link.findall("collision"):
            geom = col.find("geometry")
            mesh = None if geom is None else _geometry_mesh(geom, urdf, package_dirs)
            if mesh is None or mesh.area <= 0:
                continue
            mesh.apply_transform(_origin(col.find("origin")))
            n = max(20, int(math.ceil(mesh.area / (spacing * spacing))))
            p, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 31)))
            pts.append(np.asarray(p, dtype=float))
        if pts:
            out[link.get("name")] = np.concatenate(pts)
    return out


class RobotSurface:
    """Surface samples of the arm's links, placed at a joint state; `mask` marks the arm's own points.

    The links are placed with the robot's full Pinocchio model (the gripper's
    joints too): the controller knows the arm's joints only, so the fingers'
    samples are placed at `finger_steps` openings from closed to open, and a
    finger's points are masked at whatever opening it has.
    """

    def __init__(self, arm, spacing: float = 0.01, finger_steps: int = 3) -> None:
        spec = getattr(arm, "spec", arm)            # an ArmModel or a RobotSpec
        self.model = pin.buildModelFromUrdf(str(spec.urdf_path))
        self.data = self.model.createData()
        self.arm_q = [self.model.joints[self.model.getJointId(n)].idx_q for n in spec.arm_joint_names]
        fingers = [self.model.getJointId(n) for n in spec.gripper_joint_names if self.model.existJointName(n)]
        self.q_open = []
        for opening in np.linspace(spec.gripper_closed, spec.gripper_open, max(1, finger_steps)):
            q = pin.neutral(self.model)
            for jid in fingers:
                q[self.model.joints[jid].idx_q] = opening
            self.q_open.append(q)
        finger_bodies = set()
        for jid in fingers:                              # every link below a finger joint moves with it
            for fid, frame in enumerate(self.model.frames):
                if frame.type == pin.FrameType.BODY and self._below(frame.parentJoint, jid):
                    finger_bodies.add(fid)
        samples = link_surface_samples(Path(spec.urdf_path), spec.package_dirs, spacing)
        self.links: list[tuple[int, np.ndarray, bool]] = []
        for name, pts in samples.items():
            if self.model.existBodyName(name):
                fid = self.model.getBodyId(name)
                self.links.append((fid, pts, fid in finger_bodies))
        if not self.links:
            raise ValueError(f"{spec.name}: no link of {spec.urdf_path} has collision geometry")
        self.n_samples = sum(len(p) * (len(self.q_open) if moving else 1) for _, p, moving in self.links)

    def _below(self, joint: int, ancestor: int) -> bool:
        while joint > 0:
            if joint == ancestor:
                return True
            joint = self.model.parents[joint]
        return False

    def points(self, q) -> np.ndarray:
        """The samples (N, 3) in the base frame at arm joint state q (the fingers at every opening)."""
        out = []
        for k, q_full in enumerate(self.q_open):
            q_full = q_full.copy()
            q_full[self.arm_q] = np.asarray(q, dtype=float)
            pin.framesForwardKinematics(self.model, self.data, q_full)
            for fid, pts, moving in self.links:
                if k == 0 or moving:
                    M = self.data.oMf[fid]
                    out.append(pts @ M.rotation.T + M.translation)
        return np.concatenate(out)

    def mask(self, points: np.ndarray, q, pad: float) -> np.ndarray:
        """True for the points (M, 3), base frame, within `pad` of the arm's surface at q."""
        from scipy.spatial import cKDTree

        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        surface = self.points(q)
        # only points inside the arm's bounding box (grown by pad) can be the arm's
        lo, hi = surface.min(0) - pad, surface.max(0) + pad
        cand = np.nonzero(((points >= lo) & (points <= hi)).all(1))[0]
        mask = np.zeros(len(points), dtype=bool)
        if len(cand):
            d, _ = cKDTree(surface).query(points[cand], k=1, distance_upper_bound=pad)
            mask[cand] = np.isfinite(d)
        return mask


__all__ = ["RobotSurface", "link_surface_samples"]
