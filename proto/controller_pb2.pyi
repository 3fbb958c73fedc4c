from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ControllerState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CONTROLLER_STATE_UNSPECIFIED: _ClassVar[ControllerState]
    CONTROLLER_IDLE: _ClassVar[ControllerState]
    CONTROLLER_WAITING: _ClassVar[ControllerState]
    CONTROLLER_RUNNING: _ClassVar[ControllerState]
    CONTROLLER_CONVERGED: _ClassVar[ControllerState]
    CONTROLLER_NO_PROGRESS: _ClassVar[ControllerState]
    CONTROLLER_TIMEOUT: _ClassVar[ControllerState]
    CONTROLLER_STOPPED: _ClassVar[ControllerState]
    CONTROLLER_STALE_STATE: _ClassVar[ControllerState]
    CONTROLLER_FAULT: _ClassVar[ControllerState]
CONTROLLER_STATE_UNSPECIFIED: ControllerState
CONTROLLER_IDLE: ControllerState
CONTROLLER_WAITING: ControllerState
CONTROLLER_RUNNING: ControllerState
CONTROLLER_CONVERGED: ControllerState
CONTROLLER_NO_PROGRESS: ControllerState
CONTROLLER_TIMEOUT: ControllerState
CONTROLLER_STOPPED: ControllerState
CONTROLLER_STALE_STATE: ControllerState
CONTROLLER_FAULT: ControllerState

class CostTerm(_message.Message):
    __slots__ = ("kind", "weight", "target_position", "constraint_id", "offset", "target_orientation", "tool_axis", "world_axis", "angle", "margin", "points_xyz_f32", "joint_target")
    KIND_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    TARGET_POSITION_FIELD_NUMBER: _ClassVar[int]
    CONSTRAINT_ID_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    TARGET_ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    TOOL_AXIS_FIELD_NUMBER: _ClassVar[int]
    WORLD_AXIS_FIELD_NUMBER: _ClassVar[int]
    ANGLE_FIELD_NUMBER: _ClassVar[int]
    MARGIN_FIELD_NUMBER: _ClassVar[int]
    POINTS_XYZ_F32_FIELD_NUMBER: _ClassVar[int]
    JOINT_TARGET_FIELD_NUMBER: _ClassVar[int]
    kind: str
    weight: float
    target_position: _common_pb2.Vec3
    constraint_id: str
    offset: _common_pb2.Vec3
    target_orientation: _common_pb2.Quaternion
    tool_axis: _common_pb2.Vec3
    world_axis: _common_pb2.Vec3
    angle: float
    margin: float
    points_xyz_f32: bytes
    joint_target: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, kind: _Optional[str] = ..., weight: _Optional[float] = ..., target_position: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., constraint_id: _Optional[str] = ..., offset: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., target_orientation: _Optional[_Union[_common_pb2.Quaternion, _Mapping]] = ..., tool_axis: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., world_axis: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., angle: _Optional[float] = ..., margin: _Optional[float] = ..., points_xyz_f32: _Optional[bytes] = ..., joint_target: _Optional[_Iterable[float]] = ...) -> None: ...

class CostSpec(_message.Message):
    __slots__ = ("header", "id", "terms", "position_tolerance", "orientation_tolerance", "joint_tolerance", "timeout_s", "no_progress_s", "scene_exempt", "scene_exempt_box")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ID_FIELD_NUMBER: _ClassVar[int]
    TERMS_FIELD_NUMBER: _ClassVar[int]
    POSITION_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    JOINT_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    NO_PROGRESS_S_FIELD_NUMBER: _ClassVar[int]
    SCENE_EXEMPT_FIELD_NUMBER: _ClassVar[int]
    SCENE_EXEMPT_BOX_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    id: str
    terms: _containers.RepeatedCompositeFieldContainer[CostTerm]
    position_tolerance: float
    orientation_tolerance: float
    joint_tolerance: float
    timeout_s: float
    no_progress_s: float
    scene_exempt: _containers.RepeatedCompositeFieldContainer[_common_pb2.Vec3]
    scene_exempt_box: _containers.RepeatedCompositeFieldContainer[ExemptBox]
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., id: _Optional[str] = ..., terms: _Optional[_Iterable[_Union[CostTerm, _Mapping]]] = ..., position_tolerance: _Optional[float] = ..., orientation_tolerance: _Optional[float] = ..., joint_tolerance: _Optional[float] = ..., timeout_s: _Optional[float] = ..., no_progress_s: _Optional[float] = ..., scene_exempt: _Optional[_Iterable[_Union[_common_pb2.Vec3, _Mapping]]] = ..., scene_exempt_box: _Optional[_Iterable[_Union[ExemptBox, _Mapping]]] = ...) -> None: ...

class ExemptBox(_message.Message):
    __slots__ = ("lo", "hi")
    LO_FIELD_NUMBER: _ClassVar[int]
    HI_FIELD_NUMBER: _ClassVar[int]
    lo: _common_pb2.Vec3
    hi: _common_pb2.Vec3
    def __init__(self, lo: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., hi: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ...) -> None: ...

class ControllerStatus(_message.Message):
    __slots__ = ("header", "robot", "spec_id", "state", "message", "position_error", "orientation_error", "joint_error", "cost", "elapsed_s", "step_ms", "eta", "iterations", "scene_cost")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    SPEC_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    POSITION_ERROR_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_ERROR_FIELD_NUMBER: _ClassVar[int]
    JOINT_ERROR_FIELD_NUMBER: _ClassVar[int]
    COST_FIELD_NUMBER: _ClassVar[int]
    ELAPSED_S_FIELD_NUMBER: _ClassVar[int]
    STEP_MS_FIELD_NUMBER: _ClassVar[int]
    ETA_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    SCENE_COST_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    robot: str
    spec_id: str
    state: ControllerState
    message: str
    position_error: float
    orientation_error: float
    joint_error: float
    cost: float
    elapsed_s: float
    step_ms: float
    eta: float
    iterations: int
    scene_cost: float
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., robot: _Optional[str] = ..., spec_id: _Optional[str] = ..., state: _Optional[_Union[ControllerState, str]] = ..., message: _Optional[str] = ..., position_error: _Optional[float] = ..., orientation_error: _Optional[float] = ..., joint_error: _Optional[float] = ..., cost: _Optional[float] = ..., elapsed_s: _Optional[float] = ..., step_ms: _Optional[float] = ..., eta: _Optional[float] = ..., iterations: _Optional[int] = ..., scene_cost: _Optional[float] = ...) -> None: ...
