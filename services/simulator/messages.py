"""Conversions between the engine's state and the bus messages (no Zenoh here)."""

from __future__ import annotations

import time

import numpy as np

from resem3d import frames
from resem3d.proto import common_pb2, sensors_pb2, sim_pb2

from .camera import Frame


def pose_msg(p, q) -> common_pb2.Pose:
    return common_pb2.Pose(position=common_pb2.Vec3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                           orientation=common_pb2.Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]),
                                                             z=float(q[3])))


def header(sim_time: float, seq: int, frame_id: str = "world") -> common_pb2.Header:
    return common_pb2.Header(sim_time=sim_time, wall_time_ns=time.time_ns(), seq=seq, frame_id=frame_id)


def intrinsics_msg(k: dict) -> sensors_pb2.CameraIntrinsics:
    return sensors_pb2.CameraIntrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"],
                                        width=int(k["width"]), height=int(k["height"]))


def camera_matrix(frame: Frame) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = frame.rotation
    m[:3, 3] = frame.position
    return m


def depth_mm(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype("<u2")


def rgbd(frame: Frame, seq: int) -> tuple[sensors_pb2.RgbdFrame, dict]:
    """(message without pixels, blobs) for TypedPublisher.put(msg, blobs)."""
    depth = depth_mm(frame.depth)
    msg = frames.rgbd_message(frame.rgb, depth, camera=frame.camera, intrinsics=intrinsics_msg(frame.intrinsics),
                              camera_pose=camera_matrix(frame), sim_time=frame.sim_time, seq=seq)
    return msg, frames.rgbd_blobs(frame.rgb, depth)


def joint_state(robot_name: str, state: dict, sim_time: float, seq: int) -> sensors_pb2.JointState:
    return sensors_pb2.JointState(
        header=header(sim_time, seq), robot=robot_name, names=state["names"],
        position=[float(v) for v in state["position"]], velocity=[float(v) for v in state["velocity"]],
        gripper_opening=float(state["gripper_opening"]), gripper_closed=bool(state["gripper_closed"]),
        ee_pose=pose_msg(state["ee_position"], state["ee_quat"]))


def scene(info, robot: str, cameras: list[str], seq: int = 0) -> sim_pb2.SceneDescription:
    out = sim_pb2.SceneDescription(header=header(info.sim_time, seq), task=info.task, seed=info.seed,
                                   instruction=info.instruction, scene=info.scene, setting=info.setting,
                                   object_scale=info.object_scale, target_object=info.target,
                                   cameras=cameras, robot=robot)
    for o in info.objects:
        obj = out.objects.add(name=o.name, pose=pose_msg(o.position, o.quat), parts=o.parts,
                              material=o.material, kind=o.kind)
        for r in o.regions:
            obj.regions.add(name=r.name, part=r.part, pose=pose_msg(r.center, r.quat),
                            half_extents=common_pb2.Vec3(x=r.half_extents[0], y=r.half_extents[1],
                                                         z=r.half_extents[2]))
        for name, (pos, lo, hi) in o.joints.items():
            obj.joints.add(name=name, position=pos, lower=lo, upper=hi)
    for i, (obj, part) in sorted(info.labels.items()):
        out.labels.add(id=int(i), object=obj, part=part)
    return out


def evaluation(task: str, ok: bool, details: dict, sim_time: float) -> sim_pb2.EvaluateReply:
    reply = sim_pb2.EvaluateReply(ok=True, success=bool(ok), task=task, sim_time=sim_time)
    for k, v in details.items():
        if isinstance(v, (bool, np.bool_)):
            reply.metrics[k] = float(bool(v))
        elif isinstance(v, (int, float, np.integer, np.floating)):
            reply.metrics[k] = float(v)
        else:
            reply.notes[k] = str(v)
    return reply


def label_image(ids: np.ndarray) -> common_pb2.Image:
    arr = np.ascontiguousarray(ids.astype("<u4"))
    return frames.to_image(arr, common_pb2.LABEL_U32)
