"""Arm kinematics: a reduced Pinocchio model of the arm and a batched torch FK.

`ArmModel(spec)` loads the robot's URDF into Pinocchio and locks every non-arm
joint (the fingers, at their SRDF home value) with ``buildReducedModel``, so
``model.nq`` equals the arm's degrees of freedom in the order of
`RobotSpec.arm_joint_names`.

`TorchFK` evaluates forward kinematics for a batch of configurations from the
reduced model's joint placements: T_i = T_{i-1} · M_i · R_axis(q_i) along the
serial chain, then the tool frame's fixed placement. Revolute joints about the
local z (every Panda and UR5e arm joint) take a cheap column update; other
revolute axes go through Rodrigues' formula. It can also place the coarse
collision spheres of the arm (`RobotSpec.link_radii`, `tool_spheres`): spheres
spaced along the segment from each joint to the next, attached to that joint.

The collision cost against a scene field uses a reduced set of those spheres
(`forward(..., collision=True)` -> `FKResult.cspheres`, radii
`collision_radii`): spheres whose centre does not move with q (on the base's
axis) are left out, since their cost is the same for every MPPI sample and so
cannot change the weighted mean; spheres at the same centre (the end of one
link and the start of the next) are kept once, with the larger radius. For the
Panda this is 19 of 26 spheres (found numerically at start-up from 256 random
configurations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import torch

from resem3d.robots import RobotSpec


class ArmModel:
    """The robot's reduced (arm-only) Pinocchio model and its tool frame."""

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        full = pin.buildModelFromUrdf(str(spec.urdf_path))
        home = spec.home_full()
        q_lock = pin.neutral(full)
        lock_ids = []
        for jid in range(1, full.njoints):
            name = full.names[jid]
            if name in spec.arm_joint_names:
                continue
            if full.joints[jid].nq != 1:
                raise ValueError(f"{spec.name}: cannot lock joint {name!r} with nq={full.joints[jid].nq}")
            if name in home:
                q_lock[full.joints[jid].idx_q] = home[name]
            lock_ids.append(jid)
        self.model = pin.buildReducedModel(full, lock_ids, q_lock)
        self.data = self.model.createData()
        names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if tuple(names) != spec.arm_joint_names:
            raise ValueError(f"{spec.name}: reduced model joints {names} differ from the arm {spec.arm_joint_names}")
        if not self.model.existFrame(spec.tool_frame):
            raise ValueError(f"{spec.name}: no frame {spec.tool_frame!r} in {spec.urdf_path}")
        self.tool_id = self.model.getFrameId(spec.tool_frame)
        self.nq = self.model.nq

    def tool_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), rotation (3, 3)) of the tool frame in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        M = self.data.oMf[self.tool_id]
        return M.translation.copy(), M.rotation.copy()

    def tool_jacobian(self, q) -> np.ndarray:
        """6 x nq frame Jacobian (linear; angular) in the base-aligned tool frame."""
        q = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self.tool_id, pin.LOCAL_WORLD_ALIGNED)


@dataclass
class FKResult:
    pos: torch.Tensor                  # (N, 3) tool position
    rot: torch.Tensor                  # (N, 3, 3) tool rotation
    spheres: torch.Tensor | None       # (N, S, 3) collision sphere centres
    cspheres: torch.Tensor | None = None  # (N, C, 3) the reduced set for the scene collision cost
    frames: tuple | None = None        # ((R_j (N, 3, 3), p_j (N, 3)) per arm joint): where spheres hang


class TorchFK:
    """Batched forward kinematics of an `ArmModel` in torch (float32 by default)."""

    def __init__(self, arm: ArmModel, dtype: torch.dtype = torch.float32) -> None:
        model = arm.model
        self.nj = model.njoints - 1
        for i in range(1, model.njoints):
            if model.parents[i] != i - 1:
                raise ValueError("TorchFK handles serial chains only (joint i's parent is joint i-1)")
        self.dtype = dtype
        rots, trans, axes = [], [], []
        self.z_axis = []
        for i in range(1, model.njoints):
            M = model.jointPlacements[i]
            rots.append(M.rotation)
            trans.append(M.translation)
            short = model.joints[i].shortname()
            if short == "JointModelRZ":
                axis = np.array([0.0, 0.0, 1.0])
            elif short == "JointModelRX":
                axis = np.array([1.0, 0.0, 0.0])
            elif short == "JointModelRY":
                axis = np.array([0.0, 1.0, 0.0])
            elif short == "JointModelRevoluteUnaligned":
                axis = np.asarray(model.joints[i].extract().axis, dtype=float)
            else:
                raise ValueError(f"TorchFK: joint {model.names[i]!r} is {short}, only revolute joints are supported")
            axes.append(axis)
            self.z_axis.append(bool(np.allclose(axis, [0, 0, 1])))
        self.M_rot = torch.tensor(np.array(rots), dtype=dtype)        # (nj, 3, 3)
        self.M_trans = torch.tensor(np.array(trans), dtype=dtype)     # (nj, 3)
        self.axes = torch.tensor(np.array(axes), dtype=dtype)
        tool = model.frames[arm.tool_id]
        if tool.parentJoint != self.nj:
            raise ValueError("TorchFK: the tool frame must hang on the last arm joint")
        self.tool_rot = torch.tensor(tool.placement.rotation, dtype=dtype)
        self.tool_trans = torch.tensor(tool.placement.translation, dtype=dtype)
        self._spheres = self._sphere_model(arm)
        self._cspheres = self._collision_subset(arm)

    # -- collision spheres -----------------------------------------------------
    def _sphere_model(self, arm: ArmModel):
        spec = arm.spec
        if not spec.link_radii:
            return None
        if len(spec.link_radii) != self.nj:
            raise ValueError(f"{spec.name}: link_radii needs {self.nj} entries")
        idx, offs, radii = [], [], []
        for j in range(self.nj):
            # segment from joint j's origin to the next joint's (or the tool's) origin, in joint j's frame
            end = (self.M_trans[j + 1] if j + 1 < self.nj else self.tool_trans).double().numpy()
            r = spec.link_radii[j]
            length = float(np.linalg.norm(end))
            n = max(1, int(math.ceil(length / (1.5 * r))) + 1) if length > 1e-6 else 1
            for s in np.linspace(0.0, 1.0, n):
                idx.append(j)
                offs.append(end * s)
                radii.append(r)
        tool_r = self.tool_rot.double().numpy()
        tool_t = self.tool_trans.double().numpy()
        for x, y, z, r in spec.tool_spheres:  # tool frame -> last joint frame
            idx.append(self.nj - 1)
            offs.append(tool_t + tool_r @ np.array([x, y, z]))
            radii.append(r)
        idx = np.array(idx)
        offs = np.array(offs)
        radii = np.array(radii)
        order = np.argsort(idx, kind="stable")    # grouped by joint, as forward() emits them
        per_joint = [torch.tensor(offs[idx == j].T.copy(), dtype=self.dtype) for j in range(self.nj)]
        return per_joint, torch.tensor(radii[order], dtype=self.dtype), torch.tensor(idx[order])

    def _collision_subset(self, arm: ArmModel):
        if self._spheres is None:
            return None
        rng = np.random.default_rng(0)
        q = torch.tensor(rng.uniform(arm.spec.lower, arm.spec.upper, (256, self.nj)), dtype=self.dtype)
        c = self.forward(q, spheres=True).spheres.double()                   # (256, S, 3)
        radii = self._spheres[1].double().numpy()
        joint = self._spheres[2].numpy()
        moving = (c - c[:1]).norm(dim=-1).amax(0).numpy() > 1e-5
        keep: list[int] = []
        for s in np.nonzero(moving)[0]:
            same = [k for k in keep if float((c[:, k] - c[:, s]).norm(dim=-1).max()) < 1e-5]
            if same:
                if radii[s] > radii[same[0]]:
                    keep[keep.index(same[0])] = s
            else:
                keep.append(int(s))
        keep = sorted(keep)
        # offsets of the kept spheres, per joint (as forward() emits them: grouped by joint)
        flat_off, flat_joint = [], []
        for j in range(self.nj):
            offs = self._spheres[0][j]
            first = int(np.nonzero(joint == j)[0][0]) if (joint == j).any() else 0
            for s in keep:
                if joint[s] == j:
                    flat_off.append(offs[:, s - first])
                    flat_joint.append(j)
        flat_joint = np.array(flat_joint)
        per_joint = [torch.stack([o for o, jj in zip(flat_off, flat_joint) if jj == j], 1)
                     if (flat_joint == j).any() else torch.zeros((3, 0), dtype=self.dtype) for j in range(self.nj)]
        return per_joint, torch.tensor(radii[keep], dtype=self.dtype), torch.tensor(keep)

    @property
    def collision_links(self) -> list[tuple[int, torch.Tensor]]:
        """(joint j, offsets (3, S_j) in joint j's frame) of the reduced set, in its order (`cspheres`)."""
        if self._cspheres is None:
            return []
        return [(j, o) for j, o in enumerate(self._cspheres[0]) if o.shape[1]]

    @property
    def collision_radii(self) -> torch.Tensor:
        """Radii of the reduced sphere set (`FKResult.cspheres`)."""
        if self._cspheres is None:
            return torch.zeros(0, dtype=self.dtype)
        return self._cspheres[1]

    @property
    def collision_index(self) -> torch.Tensor:
        """Index into the full sphere set of each sphere of the reduced set."""
        if self._cspheres is None:
            return torch.zeros(0, dtype=torch.long)
        return self._cspheres[2]

    @property
    def sphere_radii(self) -> torch.Tensor:
        if self._spheres is None:
            return torch.zeros(0, dtype=self.dtype)
        return self._spheres[1]

    @property
    def sphere_joint(self) -> torch.Tensor:
        """Index (0-based) of the arm joint each sphere hangs on."""
        if self._spheres is None:
            return torch.zeros(0, dtype=torch.long)
        return self._spheres[2]

    # -- forward kinematics ----------------------------------------------------
    def forward(self, q: torch.Tensor, spheres: bool = False, collision: bool = False,
                frames: bool = False) -> FKResult:
        """FK of q (N, nj) -> tool pose; the sphere centres too when `spheres`, the reduced set when `collision`,
        every joint's frame when `frames` (for `SceneCollisionCost.of_frames`, which places only the spheres
        that can touch something)."""
        N = q.shape[0]
        c, s = torch.cos(q), torch.sin(q)
        R = None
        p = None
        centres = []
        ccentres = []
        joint_frames = []
        collision = collision and getattr(self, "_cspheres", None) is not None
        for j in range(self.nj):
            if R is None:
                Rm = self.M_rot[j].expand(N, 3, 3)
                p = self.M_trans[j].expand(N, 3)
            else:
                Rm = R @ self.M_rot[j]
                p = p + R @ self.M_trans[j]
            cj, sj = c[:, j:j + 1], s[:, j:j + 1]
            if self.z_axis[j]:
                x, y = Rm[:, :, 0], Rm[:, :, 1]
                R = torch.stack((cj * x + sj * y, cj * y - sj * x, Rm[:, :, 2]), dim=2)
            else:
                R = Rm @ _rodrigues(self.axes[j], cj, sj)
            if frames:
                joint_frames.append((R, p))
            if spheres and self._spheres is not None:
                offs_t = self._spheres[0][j]          # (3, S_j)
                if offs_t.shape[1]:
                    centres.append((R @ offs_t).transpose(1, 2) + p.unsqueeze(1))
            if collision:
                offs_c = self._cspheres[0][j]
                if offs_c.shape[1]:
                    ccentres.append((R @ offs_c).transpose(1, 2) + p.unsqueeze(1))
        pos = p + R @ self.tool_trans
        rot = R @ self.tool_rot
        sph = None
        if spheres:
            sph = torch.cat(centres, 1) if centres else q.new_zeros((N, 0, 3))
        csph = None
        if collision:
            csph = torch.cat(ccentres, 1) if ccentres else q.new_zeros((N, 0, 3))
        return FKResult(pos, rot, sph, csph, tuple(joint_frames) if frames else None)


def _rodrigues(axis: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) rotations about a fixed unit axis with cos c and sin s of shape (N, 1)."""
    x, y, z = axis
    K = torch.tensor([[0, -z, y], [z, 0, -x], [-y, x, 0]], dtype=axis.dtype)
    eye = torch.eye(3, dtype=axis.dtype)
    outer = torch.outer(axis, axis)
    c = c.unsqueeze(-1)
    s = s.unsqueeze(-1)
    return c * eye + s * K + (1 - c) * outer
