"""Robots in the simulator: description, loading, joint-velocity control, gripper.

Control model (what a real arm's velocity interface does, e.g. UR's speedj):
each commanded joint velocity is clamped to the joint's velocity limit,
integrated into a position target that is clamped to the joint's position
limits, and both the target position and the velocity are given to PhysX's
joint drives (stiffness 1000, damping 100 on the Panda). Gravity and Coriolis
forces are compensated every physics step with the articulation's passive
forces, so a zero command holds the arm still.

The gripper is a pair of prismatic fingers driven to open or closed with a
limited force. Grasping has two modes (EngineConfig.grasp):
``physical`` relies on finger friction only; ``assisted`` (default) also
attaches the object to the hand with a locked joint once the closing fingers
both touch the same object (as OmniGibson's assisted grasping does), and
detaches it when the gripper opens.

Descriptions come from ``resem3d.robots`` when it provides one (the robots
package is written in parallel); until then the Panda is loaded from
example-robot-data directly.
"""

from __future__ import annotations

import importlib.metadata
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger("resem3d.simulator.robot")
# SAPIEN's Pinocchio wrapper uses a member that pin 4 deprecates
warnings.filterwarnings("ignore", category=DeprecationWarning, module="sapien.wrapper.pinocchio_model")


@dataclass
class RobotDescription:
    name: str
    urdf: Path
    srdf: Path | None
    arm_joints: list[str]
    finger_joints: list[str]
    tcp_link: str
    finger_links: list[str]
    home: list[float]
    velocity_limits: list[float]          # rad/s, arm joints
    finger_open: float                    # finger joint position when open
    finger_closed: float
    finger_force: float = 60.0            # N per finger
    stiffness: float = 1000.0
    damping: float = 100.0
    disabled_collisions: list[tuple[str, str]] = field(default_factory=list)


def _erd_robots() -> Path:
    for f in importlib.metadata.files("example-robot-data") or []:
        s = str(f)
        if s.endswith("panda_description/urdf/panda.urdf"):
            return Path(f.locate()).parents[2]
    raise FileNotFoundError("example-robot-data is not installed (pip install example-robot-data==6.0.0)")


def panda_description() -> RobotDescription:
    root = _erd_robots() / "panda_description"
    return RobotDescription(
        name="panda", urdf=root / "urdf" / "panda.urdf", srdf=root / "srdf" / "panda.srdf",
        arm_joints=[f"panda_joint{i}" for i in range(1, 8)],
        finger_joints=["panda_finger_joint1", "panda_finger_joint2"],
        tcp_link="panda_hand_tcp", finger_links=["panda_leftfinger", "panda_rightfinger"],
        home=[0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785],
        velocity_limits=[2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
        finger_open=0.04, finger_closed=0.0)


def _from_robots_package(name: str) -> RobotDescription | None:
    """Adapt a RobotSpec of resem3d.robots, when that package offers one."""
    try:
        import resem3d.robots as robots  # written in parallel; optional
    except ImportError:
        return None
    getter = getattr(robots, "get_robot", None) or getattr(robots, "get", None) or getattr(robots, "load", None)
    if getter is None:
        return None
    try:
        spec = getter(name)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        log.info("resem3d.robots has no %s: %s", name, exc)
        return None

    def attr(*names, default=None):
        for n in names:
            if hasattr(spec, n):
                return getattr(spec, n)
        return default

    arm = list(attr("arm_joints", "joint_names", default=[]))
    urdf = attr("urdf", "urdf_path")
    if not arm or urdf is None:
        return None
    vel = attr("velocity_limits", "max_velocity", default=None)
    return RobotDescription(
        name=name, urdf=Path(urdf), srdf=(Path(attr("srdf", "srdf_path")) if attr("srdf", "srdf_path") else None),
        arm_joints=arm, finger_joints=list(attr("finger_joints", "gripper_joints", default=[])),
        tcp_link=attr("tcp_link", "tool_frame", "ee_link"),
        finger_links=list(attr("finger_links", default=[])),
        home=list(attr("home", "home_q", "default_q", default=[0.0] * len(arm))),
        velocity_limits=list(vel) if vel is not None else [np.pi] * len(arm),
        finger_open=float(attr("finger_open", default=0.04)),
        finger_closed=float(attr("finger_closed", default=0.0)))


def describe(name: str) -> RobotDescription:
    desc = _from_robots_package(name)
    if desc is not None:
        return desc
    if name == "panda":
        return panda_description()
    raise ValueError(f"robot {name!r} is not available: resem3d.robots does not provide it yet "
                     "(available without it: 'panda')")


@dataclass
class CommandStats:
    clamped: int = 0
    rejected: int = 0
    expired: int = 0


class Robot:
    """A loaded robot: velocity commands in, joint state out."""

    def __init__(self, scene, desc: RobotDescription, base_pose, *, physics_dt: float,
                 with_visuals: bool = True) -> None:
        import sapien

        self.desc = desc
        self.scene = scene
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        srdf = str(desc.srdf) if desc.srdf and desc.srdf.is_file() and desc.name == "panda" else None
        if with_visuals:
            self.articulation = loader.load(str(desc.urdf), srdf_file=srdf) if srdf else loader.load(str(desc.urdf))
        else:
            builder = loader.load_file_as_articulation_builder(str(desc.urdf), srdf_file=srdf) if srdf \
                else loader.load_file_as_articulation_builder(str(desc.urdf))
            for lb in builder.link_builders:
                lb.visual_records = []
            self.articulation = builder.build()
        self.articulation.set_name(desc.name)
        self.articulation.set_root_pose(base_pose)
        self.base_pose = base_pose
        joints = {j.name: j for j in self.articulation.active_joints}
        missing = [n for n in desc.arm_joints + desc.finger_joints if n not in joints]
        if missing:
            raise ValueError(f"{desc.urdf} lacks joints {missing}")
        self.all_joints = list(self.articulation.active_joints)
        self.arm_idx = np.array([self.all_joints.index(joints[n]) for n in desc.arm_joints])
        self.finger_idx = np.array([self.all_joints.index(joints[n]) for n in desc.finger_joints], int)
        limits = self.articulation.get_qlimits()
        self.lower = limits[self.arm_idx, 0].copy()
        self.upper = limits[self.arm_idx, 1].copy()
        self.vmax = np.asarray(desc.velocity_limits, float)
        for i in self.arm_idx:
            self.all_joints[i].set_drive_properties(desc.stiffness, desc.damping, force_limit=1e4)
        for i in self.finger_idx:
            self.all_joints[i].set_drive_properties(2000.0, 100.0, force_limit=desc.finger_force)
        self.links = {l.name: l for l in self.articulation.links}
        self.tcp = self.links[desc.tcp_link]
        self.fingers = [self.links[n] for n in desc.finger_links if n in self.links]
        self.hand = self._finger_parent()
        self.physics_dt = physics_dt
        self.pin = self.articulation.create_pinocchio_model()
        self.tcp_index = [l.name for l in self.articulation.links].index(desc.tcp_link)
        self.reset(np.asarray(desc.home, float))
        self.stats = CommandStats()

    def _finger_parent(self):
        joint = next(j for j in self.articulation.joints if j.child_link is self.fingers[0])
        return joint.parent_link

    # -- state -----------------------------------------------------------------
    def reset(self, q_arm: np.ndarray) -> None:
        q = self.articulation.qpos.copy()
        q[self.arm_idx] = q_arm
        q[self.finger_idx] = self.desc.finger_open
        self.articulation.set_qpos(q)
        self.articulation.set_qvel(np.zeros_like(q))
        self.q_target = np.asarray(q_arm, float).copy()
        self.v_target = np.zeros(len(self.arm_idx))
        self.gripper_closed = False
        for k, i in enumerate(self.arm_idx):
            self.all_joints[i].set_drive_target(self.q_target[k])
            self.all_joints[i].set_drive_velocity_target(0.0)
        for i in self.finger_idx:
            self.all_joints[i].set_drive_target(self.desc.finger_open)

    @property
    def q(self) -> np.ndarray:
        return self.articulation.qpos[self.arm_idx].astype(float)

    @property
    def dq(self) -> np.ndarray:
        return self.articulation.qvel[self.arm_idx].astype(float)

    @property
    def gripper_opening(self) -> float:
        return float(np.sum(self.articulation.qpos[self.finger_idx]))

    def tcp_pose(self):
        return self.tcp.entity.pose

    # -- commands --------------------------------------------------------------
    def check_command(self, velocity) -> tuple[np.ndarray | None, str]:
        """(clamped velocity, '') or (None, reason). Counts clamps and rejections."""
        v = np.asarray(velocity, float).reshape(-1)
        if v.shape[0] != len(self.arm_idx):
            self.stats.rejected += 1
            return None, f"expected {len(self.arm_idx)} joint velocities, got {v.shape[0]}"
        if not np.all(np.isfinite(v)):
            self.stats.rejected += 1
            return None, "command contains NaN or infinite values"
        clamped = np.clip(v, -self.vmax, self.vmax)
        if np.any(clamped != v):
            self.stats.clamped += 1
        return clamped, ""

    def set_velocity(self, v: np.ndarray) -> None:
        """Set the commanded velocity (already checked) for the next control period."""
        self.v_target = np.asarray(v, float)

    def set_gripper(self, close: bool) -> None:
        self.gripper_closed = bool(close)
        target = self.desc.finger_closed if close else self.desc.finger_open
        for i in self.finger_idx:
            self.all_joints[i].set_drive_target(target)

    def before_physics_step(self) -> None:
        """Integrate the velocity target, apply drives and gravity compensation."""
        q_next = self.q_target + self.v_target * self.physics_dt
        q_next = np.clip(q_next, self.lower, self.upper)
        v = np.where((q_next <= self.lower) | (q_next >= self.upper), 0.0, self.v_target)
        self.q_target = q_next
        for k, i in enumerate(self.arm_idx):
            self.all_joints[i].set_drive_target(float(q_next[k]))
            self.all_joints[i].set_drive_velocity_target(float(v[k]))
        self.articulation.set_qf(self.articulation.compute_passive_force(gravity=True,
                                                                         coriolis_and_centrifugal=True))

    # -- kinematics (for experts and ground truth) ----------------------------
    def full_q(self, q_arm: np.ndarray) -> np.ndarray:
        q = self.articulation.qpos.astype(float).copy()
        q[self.arm_idx] = q_arm
        return q

    def tcp_jacobian(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, rotation, 6xN world-aligned Jacobian at the TCP) in the world frame."""
        q = self.full_q(q_arm)
        self.pin.compute_forward_kinematics(q)
        pose_b = self.pin.get_link_pose(self.tcp_index)
        self.pin.compute_full_jacobian(q)
        J = self.pin.get_link_jacobian(self.tcp_index, False)[:, self.arm_idx]  # spatial, base frame
        from .objects import quat_to_matrix

        Rb = quat_to_matrix(self.base_pose.q)
        p_b = np.asarray(pose_b.p, float)
        # spatial velocity at the base origin -> velocity of the TCP point: v_o + w x p
        Jv = J[:3] + np.cross(J[3:].T, p_b[None, :]).T
        Jw = J[3:]
        world = self.base_pose * pose_b
        return np.asarray(world.p, float), quat_to_matrix(world.q), np.vstack([Rb @ Jv, Rb @ Jw])
