from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SceneField(_message.Message):
    __slots__ = ("header", "robot", "voxel", "origin_x", "origin_y", "origin_z", "size_x", "size_y", "size_z", "distance_f16", "n_points", "n_robot_points", "n_held_points", "far", "build_ms", "n_object_points")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    VOXEL_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_X_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_Y_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_Z_FIELD_NUMBER: _ClassVar[int]
    SIZE_X_FIELD_NUMBER: _ClassVar[int]
    SIZE_Y_FIELD_NUMBER: _ClassVar[int]
    SIZE_Z_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_F16_FIELD_NUMBER: _ClassVar[int]
    N_POINTS_FIELD_NUMBER: _ClassVar[int]
    N_ROBOT_POINTS_FIELD_NUMBER: _ClassVar[int]
    N_HELD_POINTS_FIELD_NUMBER: _ClassVar[int]
    FAR_FIELD_NUMBER: _ClassVar[int]
    BUILD_MS_FIELD_NUMBER: _ClassVar[int]
    N_OBJECT_POINTS_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    robot: str
    voxel: float
    origin_x: float
    origin_y: float
    origin_z: float
    size_x: int
    size_y: int
    size_z: int
    distance_f16: bytes
    n_points: int
    n_robot_points: int
    n_held_points: int
    far: float
    build_ms: float
    n_object_points: int
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., robot: _Optional[str] = ..., voxel: _Optional[float] = ..., origin_x: _Optional[float] = ..., origin_y: _Optional[float] = ..., origin_z: _Optional[float] = ..., size_x: _Optional[int] = ..., size_y: _Optional[int] = ..., size_z: _Optional[int] = ..., distance_f16: _Optional[bytes] = ..., n_points: _Optional[int] = ..., n_robot_points: _Optional[int] = ..., n_held_points: _Optional[int] = ..., far: _Optional[float] = ..., build_ms: _Optional[float] = ..., n_object_points: _Optional[int] = ...) -> None: ...
