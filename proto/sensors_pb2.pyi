from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class CameraIntrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy", "width", "height")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...

class RgbdFrame(_message.Message):
    __slots__ = ("header", "camera", "color", "depth", "intrinsics", "camera_pose")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    COLOR_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    CAMERA_POSE_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    camera: str
    color: _common_pb2.Image
    depth: _common_pb2.Image
    intrinsics: CameraIntrinsics
    camera_pose: _common_pb2.Pose
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., camera: _Optional[str] = ..., color: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., depth: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., intrinsics: _Optional[_Union[CameraIntrinsics, _Mapping]] = ..., camera_pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ...) -> None: ...

class JointState(_message.Message):
    __slots__ = ("header", "robot", "names", "position", "velocity", "gripper_opening", "gripper_closed", "ee_pose")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    NAMES_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_OPENING_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_CLOSED_FIELD_NUMBER: _ClassVar[int]
    EE_POSE_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    robot: str
    names: _containers.RepeatedScalarFieldContainer[str]
    position: _containers.RepeatedScalarFieldContainer[float]
    velocity: _containers.RepeatedScalarFieldContainer[float]
    gripper_opening: float
    gripper_closed: bool
    ee_pose: _common_pb2.Pose
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., robot: _Optional[str] = ..., names: _Optional[_Iterable[str]] = ..., position: _Optional[_Iterable[float]] = ..., velocity: _Optional[_Iterable[float]] = ..., gripper_opening: _Optional[float] = ..., gripper_closed: _Optional[bool] = ..., ee_pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ...) -> None: ...
