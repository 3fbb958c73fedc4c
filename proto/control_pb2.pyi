from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class GripperAction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    GRIPPER_ACTION_UNSPECIFIED: _ClassVar[GripperAction]
    GRIPPER_OPEN: _ClassVar[GripperAction]
    GRIPPER_CLOSE: _ClassVar[GripperAction]
GRIPPER_ACTION_UNSPECIFIED: GripperAction
GRIPPER_OPEN: GripperAction
GRIPPER_CLOSE: GripperAction

class JointVelocityCommand(_message.Message):
    __slots__ = ("header", "robot", "names", "velocity", "deadline_sim_time", "tick", "lease_s")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    NAMES_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    LEASE_S_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    robot: str
    names: _containers.RepeatedScalarFieldContainer[str]
    velocity: _containers.RepeatedScalarFieldContainer[float]
    deadline_sim_time: float
    tick: int
    lease_s: float
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., robot: _Optional[str] = ..., names: _Optional[_Iterable[str]] = ..., velocity: _Optional[_Iterable[float]] = ..., deadline_sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., lease_s: _Optional[float] = ...) -> None: ...

class GripperCommand(_message.Message):
    __slots__ = ("header", "robot", "action")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    robot: str
    action: GripperAction
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., robot: _Optional[str] = ..., action: _Optional[_Union[GripperAction, str]] = ...) -> None: ...

class EmergencyStop(_message.Message):
    __slots__ = ("header", "engaged", "reason", "release")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ENGAGED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    RELEASE_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    engaged: bool
    reason: str
    release: bool
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., engaged: _Optional[bool] = ..., reason: _Optional[str] = ..., release: _Optional[bool] = ...) -> None: ...
