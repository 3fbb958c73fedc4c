from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ConstraintKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CONSTRAINT_KIND_UNSPECIFIED: _ClassVar[ConstraintKind]
    PART: _ClassVar[ConstraintKind]
    REGION: _ClassVar[ConstraintKind]

class TrackState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TRACK_STATE_UNSPECIFIED: _ClassVar[TrackState]
    TRACKED: _ClassVar[TrackState]
    OCCLUDED: _ClassVar[TrackState]
    LOST: _ClassVar[TrackState]
    STATIC: _ClassVar[TrackState]
CONSTRAINT_KIND_UNSPECIFIED: ConstraintKind
PART: ConstraintKind
REGION: ConstraintKind
TRACK_STATE_UNSPECIFIED: TrackState
TRACKED: TrackState
OCCLUDED: TrackState
LOST: TrackState
STATIC: TrackState

class ConstraintPoint(_message.Message):
    __slots__ = ("id", "object", "kind", "source_label", "position", "confidence", "track_state", "pixel_u", "pixel_v", "camera")
    ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    SOURCE_LABEL_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    TRACK_STATE_FIELD_NUMBER: _ClassVar[int]
    PIXEL_U_FIELD_NUMBER: _ClassVar[int]
    PIXEL_V_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    id: str
    object: str
    kind: ConstraintKind
    source_label: int
    position: _common_pb2.Vec3
    confidence: float
    track_state: TrackState
    pixel_u: float
    pixel_v: float
    camera: str
    def __init__(self, id: _Optional[str] = ..., object: _Optional[str] = ..., kind: _Optional[_Union[ConstraintKind, str]] = ..., source_label: _Optional[int] = ..., position: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., confidence: _Optional[float] = ..., track_state: _Optional[_Union[TrackState, str]] = ..., pixel_u: _Optional[float] = ..., pixel_v: _Optional[float] = ..., camera: _Optional[str] = ...) -> None: ...

class ConstraintSet(_message.Message):
    __slots__ = ("header", "task_id", "points")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    task_id: str
    points: _containers.RepeatedCompositeFieldContainer[ConstraintPoint]
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., task_id: _Optional[str] = ..., points: _Optional[_Iterable[_Union[ConstraintPoint, _Mapping]]] = ...) -> None: ...
