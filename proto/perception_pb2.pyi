from resem3d.proto import common_pb2 as _common_pb2
from resem3d.proto import constraints_pb2 as _constraints_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class RefineMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    REFINE_MODE_UNSPECIFIED: _ClassVar[RefineMode]
    GEOMETRIC: _ClassVar[RefineMode]
    POSITIONAL: _ClassVar[RefineMode]
REFINE_MODE_UNSPECIFIED: RefineMode
GEOMETRIC: RefineMode
POSITIONAL: RefineMode

class ExtractRequest(_message.Message):
    __slots__ = ("header", "include_masks")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_MASKS_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    include_masks: bool
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., include_masks: _Optional[bool] = ...) -> None: ...

class PartLabel(_message.Message):
    __slots__ = ("number", "u", "v", "position", "has_position", "area_px", "inside_mask", "snap_px", "mask", "normal", "has_normal", "box_lo", "box_hi", "has_box")
    NUMBER_FIELD_NUMBER: _ClassVar[int]
    U_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    HAS_POSITION_FIELD_NUMBER: _ClassVar[int]
    AREA_PX_FIELD_NUMBER: _ClassVar[int]
    INSIDE_MASK_FIELD_NUMBER: _ClassVar[int]
    SNAP_PX_FIELD_NUMBER: _ClassVar[int]
    MASK_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FIELD_NUMBER: _ClassVar[int]
    HAS_NORMAL_FIELD_NUMBER: _ClassVar[int]
    BOX_LO_FIELD_NUMBER: _ClassVar[int]
    BOX_HI_FIELD_NUMBER: _ClassVar[int]
    HAS_BOX_FIELD_NUMBER: _ClassVar[int]
    number: int
    u: float
    v: float
    position: _common_pb2.Vec3
    has_position: bool
    area_px: int
    inside_mask: bool
    snap_px: float
    mask: _common_pb2.Image
    normal: _common_pb2.Vec3
    has_normal: bool
    box_lo: _common_pb2.Vec3
    box_hi: _common_pb2.Vec3
    has_box: bool
    def __init__(self, number: _Optional[int] = ..., u: _Optional[float] = ..., v: _Optional[float] = ..., position: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., has_position: _Optional[bool] = ..., area_px: _Optional[int] = ..., inside_mask: _Optional[bool] = ..., snap_px: _Optional[float] = ..., mask: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., normal: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., has_normal: _Optional[bool] = ..., box_lo: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., box_hi: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., has_box: _Optional[bool] = ...) -> None: ...

class ExtractReply(_message.Message):
    __slots__ = ("ok", "error", "header", "extraction_id", "prompt", "labels", "masks_in", "masks_area", "masks_kept", "stages_ms", "segmenter")
    class StagesMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    HEADER_FIELD_NUMBER: _ClassVar[int]
    EXTRACTION_ID_FIELD_NUMBER: _ClassVar[int]
    PROMPT_FIELD_NUMBER: _ClassVar[int]
    LABELS_FIELD_NUMBER: _ClassVar[int]
    MASKS_IN_FIELD_NUMBER: _ClassVar[int]
    MASKS_AREA_FIELD_NUMBER: _ClassVar[int]
    MASKS_KEPT_FIELD_NUMBER: _ClassVar[int]
    STAGES_MS_FIELD_NUMBER: _ClassVar[int]
    SEGMENTER_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    error: str
    header: _common_pb2.Header
    extraction_id: int
    prompt: _common_pb2.Image
    labels: _containers.RepeatedCompositeFieldContainer[PartLabel]
    masks_in: int
    masks_area: int
    masks_kept: int
    stages_ms: _containers.ScalarMap[str, float]
    segmenter: str
    def __init__(self, ok: _Optional[bool] = ..., error: _Optional[str] = ..., header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., extraction_id: _Optional[int] = ..., prompt: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., labels: _Optional[_Iterable[_Union[PartLabel, _Mapping]]] = ..., masks_in: _Optional[int] = ..., masks_area: _Optional[int] = ..., masks_kept: _Optional[int] = ..., stages_ms: _Optional[_Mapping[str, float]] = ..., segmenter: _Optional[str] = ...) -> None: ...

class RefineRequest(_message.Message):
    __slots__ = ("extraction_id", "label", "mode", "grid_labels", "method", "more_labels")
    EXTRACTION_ID_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    GRID_LABELS_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    MORE_LABELS_FIELD_NUMBER: _ClassVar[int]
    extraction_id: int
    label: int
    mode: RefineMode
    grid_labels: _containers.RepeatedScalarFieldContainer[int]
    method: str
    more_labels: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, extraction_id: _Optional[int] = ..., label: _Optional[int] = ..., mode: _Optional[_Union[RefineMode, str]] = ..., grid_labels: _Optional[_Iterable[int]] = ..., method: _Optional[str] = ..., more_labels: _Optional[_Iterable[int]] = ...) -> None: ...

class GridLabel(_message.Message):
    __slots__ = ("number", "row", "col", "canvas_x", "canvas_y", "u", "v", "position", "has_position")
    NUMBER_FIELD_NUMBER: _ClassVar[int]
    ROW_FIELD_NUMBER: _ClassVar[int]
    COL_FIELD_NUMBER: _ClassVar[int]
    CANVAS_X_FIELD_NUMBER: _ClassVar[int]
    CANVAS_Y_FIELD_NUMBER: _ClassVar[int]
    U_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    HAS_POSITION_FIELD_NUMBER: _ClassVar[int]
    number: int
    row: int
    col: int
    canvas_x: float
    canvas_y: float
    u: float
    v: float
    position: _common_pb2.Vec3
    has_position: bool
    def __init__(self, number: _Optional[int] = ..., row: _Optional[int] = ..., col: _Optional[int] = ..., canvas_x: _Optional[float] = ..., canvas_y: _Optional[float] = ..., u: _Optional[float] = ..., v: _Optional[float] = ..., position: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., has_position: _Optional[bool] = ...) -> None: ...

class GridMap(_message.Message):
    __slots__ = ("left", "top", "scale_x", "scale_y", "offset_x", "offset_y")
    LEFT_FIELD_NUMBER: _ClassVar[int]
    TOP_FIELD_NUMBER: _ClassVar[int]
    SCALE_X_FIELD_NUMBER: _ClassVar[int]
    SCALE_Y_FIELD_NUMBER: _ClassVar[int]
    OFFSET_X_FIELD_NUMBER: _ClassVar[int]
    OFFSET_Y_FIELD_NUMBER: _ClassVar[int]
    left: float
    top: float
    scale_x: float
    scale_y: float
    offset_x: float
    offset_y: float
    def __init__(self, left: _Optional[float] = ..., top: _Optional[float] = ..., scale_x: _Optional[float] = ..., scale_y: _Optional[float] = ..., offset_x: _Optional[float] = ..., offset_y: _Optional[float] = ...) -> None: ...

class RefineReply(_message.Message):
    __slots__ = ("ok", "error", "extraction_id", "label", "mode", "grid_prompt", "extracted_grid_label", "grid_labels", "points", "stages_ms", "grid_map")
    class StagesMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    EXTRACTION_ID_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    GRID_PROMPT_FIELD_NUMBER: _ClassVar[int]
    EXTRACTED_GRID_LABEL_FIELD_NUMBER: _ClassVar[int]
    GRID_LABELS_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    STAGES_MS_FIELD_NUMBER: _ClassVar[int]
    GRID_MAP_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    error: str
    extraction_id: int
    label: int
    mode: RefineMode
    grid_prompt: _common_pb2.Image
    extracted_grid_label: int
    grid_labels: _containers.RepeatedCompositeFieldContainer[GridLabel]
    points: _containers.RepeatedCompositeFieldContainer[_constraints_pb2.ConstraintPoint]
    stages_ms: _containers.ScalarMap[str, float]
    grid_map: GridMap
    def __init__(self, ok: _Optional[bool] = ..., error: _Optional[str] = ..., extraction_id: _Optional[int] = ..., label: _Optional[int] = ..., mode: _Optional[_Union[RefineMode, str]] = ..., grid_prompt: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., extracted_grid_label: _Optional[int] = ..., grid_labels: _Optional[_Iterable[_Union[GridLabel, _Mapping]]] = ..., points: _Optional[_Iterable[_Union[_constraints_pb2.ConstraintPoint, _Mapping]]] = ..., stages_ms: _Optional[_Mapping[str, float]] = ..., grid_map: _Optional[_Union[GridMap, _Mapping]] = ...) -> None: ...

class TrackRequest(_message.Message):
    __slots__ = ("task_id", "points", "extraction_id", "stop")
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    EXTRACTION_ID_FIELD_NUMBER: _ClassVar[int]
    STOP_FIELD_NUMBER: _ClassVar[int]
    task_id: str
    points: _containers.RepeatedCompositeFieldContainer[_constraints_pb2.ConstraintPoint]
    extraction_id: int
    stop: bool
    def __init__(self, task_id: _Optional[str] = ..., points: _Optional[_Iterable[_Union[_constraints_pb2.ConstraintPoint, _Mapping]]] = ..., extraction_id: _Optional[int] = ..., stop: _Optional[bool] = ...) -> None: ...

class TrackReply(_message.Message):
    __slots__ = ("ok", "error", "tracking")
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    TRACKING_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    error: str
    tracking: int
    def __init__(self, ok: _Optional[bool] = ..., error: _Optional[str] = ..., tracking: _Optional[int] = ...) -> None: ...
