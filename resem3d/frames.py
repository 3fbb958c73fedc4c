"""Images and RGB-D frames between numpy and the messages, with checks.

`rgbd_message` + `rgbd_blobs` build a frame for `TypedPublisher.put(msg, blobs)`;
`RgbdView.from_wire` reads one from `Bus.subscribe(..., blobs=RGBD_BLOBS)`
without copying the pixels. Every size and encoding is checked: a frame whose
bytes do not match its declared size is rejected with a message saying so.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from resem3d.proto import common_pb2, sensors_pb2
from resem3d.rotations import matrix_to_quat, quat_to_matrix

RGBD_BLOBS = ("color.data", "depth.data")

_LAYOUT = {  # encoding -> (dtype, channels)
    common_pb2.RGB8: (np.uint8, 3),
    common_pb2.MONO8: (np.uint8, 1),
    common_pb2.DEPTH_U16_MM: (np.dtype("<u2"), 1),
    common_pb2.DEPTH_F32_M: (np.dtype("<f4"), 1),
    common_pb2.LABEL_U32: (np.dtype("<u4"), 1),
}


class BadImage(ValueError):
    """An image whose bytes, size or encoding do not fit together."""


def image_array(image: common_pb2.Image, data=None) -> np.ndarray:
    """A read-only view (no copy) of the image's pixels as (H, W) or (H, W, C)."""
    data = image.data if data is None else data
    if image.encoding not in _LAYOUT:
        raise BadImage(f"encoding {common_pb2.ImageEncoding.Name(image.encoding)} is not a raw pixel format")
    dtype, channels = _LAYOUT[image.encoding]
    dtype = np.dtype(dtype)
    if image.width == 0 or image.height == 0:
        raise BadImage(f"image is {image.width}x{image.height}: empty")
    row = image.width * channels * dtype.itemsize
    step = image.step or row
    if step < row:
        raise BadImage(f"step {step} is shorter than a row of {row} bytes")
    need = step * (image.height - 1) + row
    if len(data) < need:
        raise BadImage(f"{image.width}x{image.height} {common_pb2.ImageEncoding.Name(image.encoding)} "
                       f"needs {need} bytes, got {len(data)}")
    flat = np.frombuffer(data, np.uint8, count=step * image.height if len(data) >= step * image.height else need)
    if step == row:
        arr = flat[: row * image.height].view(dtype).reshape(image.height, image.width, channels)
    else:
        arr = np.lib.stride_tricks.as_strided(flat.view(np.uint8), (image.height, row), (step, 1))
        arr = np.ascontiguousarray(arr).view(dtype).reshape(image.height, image.width, channels)
    return arr[..., 0] if channels == 1 else arr


def image_meta(array: np.ndarray, encoding: int) -> common_pb2.Image:
    """The Image message (without data) describing `array` in `encoding`."""
    if encoding not in _LAYOUT:
        raise BadImage(f"encoding {encoding} is not a raw pixel format")
    dtype, channels = _LAYOUT[encoding]
    expected_ndim = 3 if channels > 1 else 2
    if array.ndim != expected_ndim or (channels > 1 and array.shape[2] != channels):
        raise BadImage(f"array of shape {array.shape} does not fit {common_pb2.ImageEncoding.Name(encoding)}")
    if np.dtype(array.dtype) != np.dtype(dtype):
        raise BadImage(f"array dtype {array.dtype} does not fit {common_pb2.ImageEncoding.Name(encoding)}")
    height, width = array.shape[:2]
    return common_pb2.Image(width=width, height=height, encoding=encoding,
                            step=width * channels * np.dtype(dtype).itemsize)


def to_image(array: np.ndarray, encoding: int) -> common_pb2.Image:
    """A complete Image message (copies the pixels)."""
    image = image_meta(array, encoding)
    image.data = np.ascontiguousarray(array).tobytes()
    return image


def intrinsics_matrix(k: sensors_pb2.CameraIntrinsics) -> np.ndarray:
    return np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])


def pose_matrix(pose: common_pb2.Pose) -> np.ndarray:
    """4x4 homogeneous matrix of a Pose (quaternion normalised)."""
    q = pose.orientation
    mat = np.eye(4)
    mat[:3, :3] = quat_to_matrix((q.w, q.x, q.y, q.z))
    mat[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return mat


def matrix_pose(mat: np.ndarray) -> common_pb2.Pose:
    """Pose of a 4x4 homogeneous matrix."""
    w, x, y, z = matrix_to_quat(mat[:3, :3])
    return common_pb2.Pose(position=common_pb2.Vec3(x=mat[0, 3], y=mat[1, 3], z=mat[2, 3]),
                           orientation=common_pb2.Quaternion(w=w, x=x, y=y, z=z))


def rgbd_message(color: np.ndarray, depth: np.ndarray, *, camera: str, intrinsics: sensors_pb2.CameraIntrinsics,
                 camera_pose: np.ndarray, sim_time: float, seq: int,
                 depth_encoding: int = common_pb2.DEPTH_U16_MM) -> sensors_pb2.RgbdFrame:
    """The frame's message without pixel data; send with blobs=rgbd_blobs(color, depth)."""
    if color.shape[:2] != depth.shape[:2]:
        raise BadImage(f"colour {color.shape[:2]} and depth {depth.shape[:2]} differ in size")
    return sensors_pb2.RgbdFrame(
        header=common_pb2.Header(sim_time=sim_time, wall_time_ns=time.time_ns(), seq=seq, frame_id=camera),
        camera=camera, color=image_meta(color, common_pb2.RGB8), depth=image_meta(depth, depth_encoding),
        intrinsics=intrinsics, camera_pose=matrix_pose(camera_pose))


def rgbd_blobs(color: np.ndarray, depth: np.ndarray) -> dict[str, np.ndarray]:
    return {"color.data": np.ascontiguousarray(color), "depth.data": np.ascontiguousarray(depth)}


@dataclass
class RgbdView:
    """A received RGB-D frame: the message (pixels not copied in) and numpy views."""

    msg: sensors_pb2.RgbdFrame
    color: np.ndarray          # (H, W, 3) uint8
    depth_m: np.ndarray        # (H, W) float32 metres, NaN where there is no depth

    @classmethod
    def from_message(cls, msg: sensors_pb2.RgbdFrame, blobs: dict | None = None) -> "RgbdView":
        blobs = blobs or {}
        color = image_array(msg.color, blobs.get("color.data"))
        depth_raw = image_array(msg.depth, blobs.get("depth.data"))
        if color.ndim != 3:
            raise BadImage("colour image must be RGB8")
        if color.shape[:2] != depth_raw.shape[:2]:
            raise BadImage(f"colour {color.shape[:2]} and depth {depth_raw.shape[:2]} differ in size")
        k = msg.intrinsics
        if (k.width, k.height) != (color.shape[1], color.shape[0]):
            raise BadImage(f"intrinsics are for {k.width}x{k.height}, image is {color.shape[1]}x{color.shape[0]}")
        if msg.depth.encoding == common_pb2.DEPTH_U16_MM:
            depth = depth_raw.astype(np.float32) / 1000.0
            depth[depth_raw == 0] = np.nan
        elif msg.depth.encoding == common_pb2.DEPTH_F32_M:
            depth = np.where(depth_raw > 0, depth_raw, np.nan).astype(np.float32)
        else:
            raise BadImage(f"depth encoding {common_pb2.ImageEncoding.Name(msg.depth.encoding)} is not a depth format")
        return cls(msg=msg, color=color, depth_m=depth)

    @property
    def K(self) -> np.ndarray:
        return intrinsics_matrix(self.msg.intrinsics)

    @property
    def T_world_camera(self) -> np.ndarray:
        return pose_matrix(self.msg.camera_pose)
