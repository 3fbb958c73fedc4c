"""A scripted expert: drives the robot through the engine's velocity interface
with resolved-rate inverse kinematics computed from ground truth.

It exists to show that each task can be completed in this simulator (tests,
demos) and is not part of the ReSem3D pipeline. Each task's ``demo(expert)``
composes these primitives; targets are read from the simulator state when the
primitive starts, so a demo reacts to a disturbance that happened before.

IK: damped least squares on the TCP's world Jacobian (SAPIEN's Pinocchio model
of the loaded URDF), with a null-space pull towards the home posture; the
twist is a proportional law on the position and orientation error, capped at
`speed` m/s and `wspeed` rad/s.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z pointing down, x along world x


def top_down(yaw: float) -> np.ndarray:
    """TCP orientation pointing down, the fingers closing along (sin yaw, -cos yaw, 0)."""
    return Rotation.from_euler("z", yaw).as_matrix() @ DOWN


def horizontal(approach_yaw: float, close_vertical: bool = False) -> np.ndarray:
    """TCP z horizontal along `approach_yaw`; fingers close horizontally (or vertically)."""
    z = np.array([math.cos(approach_yaw), math.sin(approach_yaw), 0.0])
    if close_vertical:
        y = np.array([0.0, 0.0, 1.0])
    else:
        y = np.array([-math.sin(approach_yaw), math.cos(approach_yaw), 0.0])
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


class ExpertFailed(RuntimeError):
    pass


class Expert:
    def __init__(self, engine, *, kp: float = 4.0, kr: float = 3.0, speed: float = 0.25,
                 wspeed: float = 1.2, damping: float = 0.03) -> None:
        self.sim = engine
        self.kp, self.kr, self.speed, self.wspeed, self.damping = kp, kr, speed, wspeed, damping
        self.home = np.asarray(engine.robot.desc.home, float)

    # -- primitives -----------------------------------------------------------
    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        p, R, _ = self.sim.robot.tcp_jacobian(self.sim.robot.q)
        return p, R

    def _closest_yaw_equivalent(self, R: np.ndarray) -> np.ndarray:
        """A top-down target rotated by pi about its z is the same grasp; pick the nearer."""
        _, Rc = self.tcp()
        flip = R @ np.diag([-1.0, -1.0, 1.0])
        d0 = Rotation.from_matrix(R @ Rc.T).magnitude()
        d1 = Rotation.from_matrix(flip @ Rc.T).magnitude()
        return R if d0 <= d1 else flip

    def goto(self, pos, R=None, *, tol: float = 0.004, rtol: float = 0.04, max_s: float = 8.0,
             speed: float | None = None, symmetric: bool = True, strict: bool = True) -> bool:
        """Move the TCP to `pos` (and orientation R, else keep the current one)."""
        pos = np.asarray(pos, float)
        if R is None:
            R = self.tcp()[1]
        elif symmetric:
            R = self._closest_yaw_equivalent(np.asarray(R, float))
        speed = speed or self.speed
        steps = int(max_s / self.sim.control_dt)
        for _ in range(steps):
            q = self.sim.robot.q
            p, Rc, J = self.sim.robot.tcp_jacobian(q)
            e_p = pos - p
            e_r = Rotation.from_matrix(R @ Rc.T).as_rotvec()
            if np.linalg.norm(e_p) < tol and np.linalg.norm(e_r) < rtol:
                self.sim.step(np.zeros_like(q))
                return True
            v = self.kp * e_p
            n = np.linalg.norm(v)
            if n > speed:
                v *= speed / n
            w = self.kr * e_r
            n = np.linalg.norm(w)
            if n > self.wspeed:
                w *= self.wspeed / n
            twist = np.concatenate([v, w])
            JJt = J @ J.T + (self.damping ** 2) * np.eye(6)
            dq = J.T @ np.linalg.solve(JJt, twist)
            Jpinv = J.T @ np.linalg.inv(JJt)
            null = (np.eye(len(q)) - Jpinv @ J) @ (0.5 * (self.home - q))
            dq = dq + null
            vmax = self.sim.robot.vmax
            scale = np.max(np.abs(dq) / vmax)
            if scale > 1.0:
                dq = dq / scale
            self.sim.step(dq)
        if strict:
            raise ExpertFailed(f"did not reach {pos.round(3).tolist()} within {max_s} s "
                               f"(at {self.tcp()[0].round(3).tolist()})")
        return False

    def hold(self, seconds: float) -> None:
        for _ in range(max(1, int(round(seconds / self.sim.control_dt)))):
            self.sim.step(np.zeros(len(self.sim.robot.arm_idx)))

    def close(self, settle_s: float = 0.6) -> None:
        self.sim.set_gripper(True)
        self.hold(settle_s)

    def open(self, settle_s: float = 0.5) -> None:
        self.sim.set_gripper(False)
        self.hold(settle_s)

    def up(self, dz: float, **kw) -> None:
        p, R = self.tcp()
        self.goto(p + [0, 0, dz], R, symmetric=False, **kw)

    def grasp_at(self, point, R, *, pre: float = 0.10, approach=None) -> None:
        """Pre-grasp `pre` metres back along the approach direction, move in, close."""
        point = np.asarray(point, float)
        R = self._closest_yaw_equivalent(np.asarray(R, float))
        approach = R[:, 2] if approach is None else np.asarray(approach, float)
        self.open(0.2)
        p, Rc = self.tcp()
        pre_point = point - pre * approach
        if Rotation.from_matrix(R @ Rc.T).magnitude() > 0.8:
            # a large turn: turn high above the table first, then come down to the pre-grasp
            high = np.array([pre_point[0], pre_point[1], max(0.32, pre_point[2])])
            q = self.solve_ik(high, R)
            if q is not None:
                self.move_joints(q)
            else:
                self.goto([p[0], p[1], max(p[2], high[2])], R, symmetric=False, tol=0.02, rtol=0.08)
            self.goto(high, R, symmetric=False, tol=0.02, rtol=0.08)
        self.goto(pre_point, R, symmetric=False, tol=0.01)
        self.goto(point, R, symmetric=False, speed=0.1)
        self.close()
        if self.sim.config.grasp == "assisted" and self.sim.attachment is None:
            raise ExpertFailed(f"grasp at {point.round(3).tolist()} closed on nothing "
                               f"(fingers touch {self.sim.touching()})")

    # -- object-centred moves (the object is held rigidly) ----------------------
    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        from .objects import quat_to_matrix

        pose = self.sim.objects[name].pose
        return np.asarray(pose.p, float), quat_to_matrix(pose.q)

    def upright(self, name: str) -> np.ndarray:
        """The object's rotation turned (minimally) so that its z axis points up."""
        _, R = self.object_pose(name)
        z = R[:, 2]
        axis = np.cross(z, [0.0, 0.0, 1.0])
        s = np.linalg.norm(axis)
        angle = math.atan2(s, z[2])
        if s < 1e-9:
            return R
        return Rotation.from_rotvec(axis / s * angle).as_matrix() @ R

    def move_object(self, name: str, R_obj, point_local, point_world, *, free_yaw: bool = False,
                    joint_space: bool = False, **kw) -> bool:
        """Move the TCP so that the held object's `point_local` reaches `point_world`
        with the object's rotation `R_obj` (uses the grasp as it is now).

        free_yaw: the object is symmetric about the world vertical; turn R_obj
        about it so that the gripper points away from the robot's base (the
        comfortable posture)."""
        p_o, R_o = self.object_pose(name)
        p_t, R_t = self.tcp()
        rel_p = R_o.T @ (p_t - p_o)
        rel_R = R_o.T @ R_t
        R_obj = np.asarray(R_obj, float)
        p_target = np.asarray(point_world, float) - R_obj @ np.asarray(point_local, float)
        if not free_yaw:
            pos, rot = p_target + R_obj @ rel_p, R_obj @ rel_R
            if joint_space:
                # IK from the current posture (continuity), then a joint-space move: no
                # Cartesian path through a wrist singularity
                q = self.solve_ik(pos, rot, seeds=[self.sim.robot.q])
                if q is not None:
                    self.move_joints(q, max_s=kw.get("max_s", 8.0))
            return self.goto(pos, rot, symmetric=False, **kw)
        # the object is symmetric about the vertical: among turns about it, take the
        # TCP pose whose IK solution stays nearest the home posture, go there in joint space
        pivot = np.asarray(point_world, float)
        best = None
        for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):
            Rz = Rotation.from_euler("z", a).as_matrix()
            Ro = Rz @ R_obj
            pt = pivot - Ro @ np.asarray(point_local, float)
            pos, rot = pt + Ro @ rel_p, Ro @ rel_R
            q = self.solve_ik(pos, rot)
            if q is not None:
                cost = float(np.sum((q - self.home) ** 2)) + 0.3 * float(np.sum((q - self.sim.robot.q) ** 2))
                if best is None or cost < best[0]:
                    best = (cost, q, pos, rot)
        if best is None:
            raise ExpertFailed(f"no IK solution to bring {name} to {pivot.round(3).tolist()}")
        _, q, pos, rot = best
        self.move_joints(q)
        return self.goto(pos, rot, symmetric=False, **kw)

    def solve_ik(self, pos, R, seeds=None, iters: int = 200) -> np.ndarray | None:
        """Joint positions placing the TCP at (pos, R), within joint limits, or None."""
        robot = self.sim.robot
        if seeds is None:
            rng = np.random.default_rng(0)
            lo_s, hi_s = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
            seeds = [robot.q, self.home] + [self.home + rng.normal(0, 0.6, len(self.home)) for _ in range(2)] \
                + [rng.uniform(lo_s, hi_s) for _ in range(6)]
        margin = 0.05
        lo, hi = robot.lower + margin, robot.upper - margin
        best = None
        for q in self._ik_candidates(pos, R, seeds, iters, lo, hi):
            # prefer solutions far from the joint limits, then near home
            room = np.minimum(q - robot.lower, robot.upper - q) / (robot.upper - robot.lower)
            cost = -10.0 * float(np.min(room)) + 0.05 * float(np.sum((q - self.home) ** 2))
            if best is None or cost < best[0]:
                best = (cost, q)
        return None if best is None else best[1]

    def _ik_candidates(self, pos, R, seeds, iters, lo, hi):
        robot = self.sim.robot
        for seed in seeds:
            q = np.clip(np.asarray(seed, float).copy(), lo, hi)
            for _ in range(iters):
                p, Rc, J = robot.tcp_jacobian(q)
                e = np.concatenate([pos - p, Rotation.from_matrix(R @ Rc.T).as_rotvec()])
                if np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3:
                    yield q
                    break
                JJt = J @ J.T + 1e-4 * np.eye(6)
                dq = J.T @ np.linalg.solve(JJt, e)
                null = (np.eye(len(q)) - J.T @ np.linalg.solve(JJt, J)) @ (0.1 * (self.home - q))
                step = dq + null
                n = np.max(np.abs(step))
                if n > 0.3:
                    step *= 0.3 / n
                q = np.clip(q + step, lo, hi)

    def move_joints(self, q_goal, *, max_s: float = 8.0, tol: float = 0.01) -> None:
        """Joint-space move at up to half the velocity limits."""
        robot = self.sim.robot
        q_goal = np.asarray(q_goal, float)
        for _ in range(int(max_s / self.sim.control_dt)):
            err = q_goal - robot.q
            if np.max(np.abs(err)) < tol:
                break
            v = 3.0 * err
            scale = np.max(np.abs(v) / (0.5 * robot.vmax))
            if scale > 1.0:
                v /= scale
            self.sim.step(v)
        self.sim.step(np.zeros(len(robot.q)))

    def grasp_lying(self, name: str, along: float, min_z: float = 0.012) -> None:
        """Grasp an object lying on the table from above, `along` metres from its origin
        along its length (local z), the fingers closing across it."""
        p_o, R_o = self.object_pose(name)
        axis = R_o[:, 2]
        point = p_o + axis * along
        point[2] = max(point[2], min_z)
        yaw = math.atan2(-axis[1], -axis[0])
        self.grasp_at(point, top_down(yaw))
