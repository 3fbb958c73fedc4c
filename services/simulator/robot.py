"""Robots in the simulator: description, loading, joint-velocity control, gripper.

Control model (what a real arm's velocity interface does, e.g. UR's speedj):
each commanded joint velocity is clamped to the joint's velocity limit,
integrated into a position target that is clamped to the joint's position
limits and to MAX_LAG around the joint's actual position (so a blocked arm
does not wind up and jump when freed), and both the target position and the velocity are given to PhysX's
joint drives (stiffness 1000, damping 100 on the Panda). Gravity and Coriolis
forces are compensated every physics step with the articulation's passive
forces, so a zero command holds the arm still.

Braking (`Robot.brake`, what a stale or lost command stream triggers): a zero
command alone lets the arm run on to its position target (up to MAX_LAG ahead)
and settle through the overdamped position drive, which took 0.3-0.5 s to fall
below 0.01 rad/s (engine test, seeds 100-101). The brake instead makes the drives
pure dampers (stiffness 0, BRAKE_DAMPING_FACTOR x the damping, velocity target 0)
until the arm is still (max |dq| < BRAKE_STILL_RAD_S) or BRAKE_MAX_PHYSICS_STEPS
have passed, then holds the position it stopped at.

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


MAX_LAG = 0.05   # rad: how far a joint's integrated target may run ahead of the joint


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
    base_yaw: float = 0.0                 # the base is turned so that home faces +x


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


def _finger_links(urdf: Path, finger_joints: list[str]) -> list[str]:
    import xml.etree.ElementTree as ET

    children = {}
    for j in ET.parse(urdf).getroot().iter("joint"):
        child = j.find("child")
        if child is not None:
            children[j.get("name")] = child.get("link")
    return [children[n] for n in finger_joints if n in children]


def _from_robots_package(name: str) -> RobotDescription | None:
    """Adapt resem3d.robots.get_robot(name) (a RobotSpec), when that package is there."""
    try:
        from resem3d.robots import get_robot
    except ImportError:
        return None
    try:
        spec = get_robot(name)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        log.info("resem3d.robots has no %s: %s", name, exc)
        return None
    fingers = [n for n in spec.gripper_joint_names]
    home = [float(v) for v in spec.home_q]
    if name == "panda":
        home = panda_description().home   # a higher, camera-friendly start posture
    return RobotDescription(
        name=name, urdf=Path(spec.urdf_path), srdf=Path(spec.srdf_path) if spec.srdf_path else None,
        arm_joints=list(spec.arm_joint_names), finger_joints=fingers, tcp_link=spec.tool_frame,
        finger_links=_finger_links(Path(spec.urdf_path), fingers), home=home,
        velocity_limits=[float(v) for v in spec.velocity_limit],
        finger_open=float(spec.gripper_open), finger_closed=float(spec.gripper_closed),
        base_yaw=float(spec.mount_yaw))  # the workcell's mounting (resem3d.robots): home faces +x


def describe(name: str) -> RobotDescription:
    desc = _from_robots_package(name)
    if desc is not None:
        return desc
    if name == "panda":
        return panda_description()
    raise ValueError(f"robot {name!r} is not available: resem3d.robots does not provide it yet "
                     "(available without it: 'panda')")


def _without_visuals(urdf: Path) -> Path:
    """A copy of `urdf` without <visual> elements (a physics-only scene cannot
    build render materials), package:// paths made absolute; cached in .cache/."""
    import hashlib
    import re

    text = urdf.read_text()
    out_dir = Path(__file__).resolve().parents[2] / ".cache" / "simulator" / "urdf"
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    out = out_dir / f"{urdf.stem}_physics_{digest}.urdf"
    if out.is_file():
        return out
    share = _erd_robots().parent
    text = re.sub(r"<visual\b.*?</visual>", "", text, flags=re.S)
    text = text.replace("package://example-robot-data/", f"{share}/")
    text = re.sub(r'filename="(?!/)([^"]+)"', lambda m: f'filename="{(urdf.parent / m.group(1)).resolve()}"', text)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return out


BRAKE_DAMPING_FACTOR = 10.0
BRAKE_STILL_RAD_S = 0.002
BRAKE_MAX_PHYSICS_STEPS = 72          # 0.3 s at 240 Hz


@dataclass
class CommandStats:
    clamped: int = 0
    rejected: int = 0
    expired: int = 0


class Robot:
    """A loaded robot: velocity commands in, joint state out."""

    def __init__(self, scene, desc: RobotDescription, base_pose, *, physics_dt: float,
                 with_visuals: bool = True, simple_visuals: bool = False) -> None:
        import sapien

        self.desc = desc
        self.scene = scene
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        if with_visuals and simple_visuals:
            loader.collision_is_visual = True   # coarse collision meshes, rendered grey (fast)
        srdf = str(desc.srdf) if desc.srdf and desc.srdf.is_file() else None
        urdf = str(desc.urdf) if with_visuals else str(_without_visuals(desc.urdf))
        try:
            builder = loader.load_file_as_articulation_builder(urdf, srdf_file=srdf or "")
        except (KeyError, RuntimeError) as exc:  # e.g. an SRDF without 'reason' attributes
            log.warning("SAPIEN could not read %s (%s); loading the URDF without it", srdf, exc)
            builder = loader.load_file_as_articulation_builder(urdf, srdf_file="")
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
        self.braking = 0                  # physics steps braked so far (0 = not braking)
        self._drive_properties(desc.stiffness, desc.damping)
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

    def _drive_properties(self, stiffness: float, damping: float) -> None:
        for i in self.arm_idx:
            self.all_joints[i].set_drive_properties(stiffness, damping, force_limit=1e4)

    # -- braking -------------------------------------------------------------------
    def brake(self) -> None:
        """Stop the arm as fast as the drives allow (see the module docstring)."""
        if self.braking:
            return
        self.braking = 1
        self.v_target = np.zeros(len(self.arm_idx))
        self._drive_properties(0.0, BRAKE_DAMPING_FACTOR * self.desc.damping)

    def _end_brake(self) -> None:
        self.braking = 0
        self.q_target = self.q.copy()
        self._drive_properties(self.desc.stiffness, self.desc.damping)

    # -- state -----------------------------------------------------------------
    def reset(self, q_arm: np.ndarray) -> None:
        if self.braking:
            self._end_brake()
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
        """Set the commanded velocity (already checked) for the next control period.
        A non-zero velocity ends a brake (from the position the arm stopped at)."""
        v = np.asarray(v, float)
        if self.braking and np.any(v != 0):
            self._end_brake()
        self.v_target = v

    def set_gripper(self, close: bool) -> None:
        if close and self.gripper_closed:
            return      # a repeated close keeps the fingers where they are (held at an object's width)
        self.gripper_closed = bool(close)
        target = self.desc.finger_closed if close else self.desc.finger_open
        for i in self.finger_idx:
            self.all_joints[i].set_drive_target(target)

    def hold_fingers(self, opening: float) -> None:
        """Keep the fingers at `opening` (the sum over the finger joints), closed as commanded."""
        per = max(self.desc.finger_closed, float(opening) / len(self.finger_idx))
        for i in self.finger_idx:
            self.all_joints[i].set_drive_target(per)

    def before_physics_step(self) -> None:
        """Integrate the velocity target, apply drives and gravity compensation."""
        if self.braking:
            if self.braking > BRAKE_MAX_PHYSICS_STEPS or np.max(np.abs(self.dq)) < BRAKE_STILL_RAD_S:
                self._end_brake()
            else:
                self.braking += 1
                for i in self.arm_idx:
                    self.all_joints[i].set_drive_velocity_target(0.0)
                self.articulation.set_qf(self.articulation.compute_passive_force(
                    gravity=True, coriolis_and_centrifugal=True))
                return
        q_next = self.q_target + self.v_target * self.physics_dt
        # anti-windup: a blocked joint's target stays within MAX_LAG of where the joint is
        q_now = self.articulation.qpos[self.arm_idx]
        q_next = np.clip(q_next, q_now - MAX_LAG, q_now + MAX_LAG)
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
