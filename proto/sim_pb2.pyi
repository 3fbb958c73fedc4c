from resem3d.proto import common_pb2 as _common_pb2
from resem3d.proto import sensors_pb2 as _sensors_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SimRegion(_message.Message):
    __slots__ = ("name", "part", "pose", "half_extents")
    NAME_FIELD_NUMBER: _ClassVar[int]
    PART_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    HALF_EXTENTS_FIELD_NUMBER: _ClassVar[int]
    name: str
    part: str
    pose: _common_pb2.Pose
    half_extents: _common_pb2.Vec3
    def __init__(self, name: _Optional[str] = ..., part: _Optional[str] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., half_extents: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ...) -> None: ...

class SimJoint(_message.Message):
    __slots__ = ("name", "position", "lower", "upper")
    NAME_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    name: str
    position: float
    lower: float
    upper: float
    def __init__(self, name: _Optional[str] = ..., position: _Optional[float] = ..., lower: _Optional[float] = ..., upper: _Optional[float] = ...) -> None: ...

class SimObject(_message.Message):
    __slots__ = ("name", "pose", "parts", "regions", "joints", "material", "kind")
    NAME_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    PARTS_FIELD_NUMBER: _ClassVar[int]
    REGIONS_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    MATERIAL_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    name: str
    pose: _common_pb2.Pose
    parts: _containers.RepeatedScalarFieldContainer[str]
    regions: _containers.RepeatedCompositeFieldContainer[SimRegion]
    joints: _containers.RepeatedCompositeFieldContainer[SimJoint]
    material: str
    kind: str
    def __init__(self, name: _Optional[str] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., parts: _Optional[_Iterable[str]] = ..., regions: _Optional[_Iterable[_Union[SimRegion, _Mapping]]] = ..., joints: _Optional[_Iterable[_Union[SimJoint, _Mapping]]] = ..., material: _Optional[str] = ..., kind: _Optional[str] = ...) -> None: ...

class SegmentLabel(_message.Message):
    __slots__ = ("id", "object", "part")
    ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    PART_FIELD_NUMBER: _ClassVar[int]
    id: int
    object: str
    part: str
    def __init__(self, id: _Optional[int] = ..., object: _Optional[str] = ..., part: _Optional[str] = ...) -> None: ...

class SceneDescription(_message.Message):
    __slots__ = ("header", "task", "seed", "instruction", "scene", "setting", "object_scale", "target_object", "objects", "labels", "cameras", "robot")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    SETTING_FIELD_NUMBER: _ClassVar[int]
    OBJECT_SCALE_FIELD_NUMBER: _ClassVar[int]
    TARGET_OBJECT_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    LABELS_FIELD_NUMBER: _ClassVar[int]
    CAMERAS_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    task: str
    seed: int
    instruction: str
    scene: str
    setting: str
    object_scale: float
    target_object: str
    objects: _containers.RepeatedCompositeFieldContainer[SimObject]
    labels: _containers.RepeatedCompositeFieldContainer[SegmentLabel]
    cameras: _containers.RepeatedScalarFieldContainer[str]
    robot: str
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., task: _Optional[str] = ..., seed: _Optional[int] = ..., instruction: _Optional[str] = ..., scene: _Optional[str] = ..., setting: _Optional[str] = ..., object_scale: _Optional[float] = ..., target_object: _Optional[str] = ..., objects: _Optional[_Iterable[_Union[SimObject, _Mapping]]] = ..., labels: _Optional[_Iterable[_Union[SegmentLabel, _Mapping]]] = ..., cameras: _Optional[_Iterable[str]] = ..., robot: _Optional[str] = ...) -> None: ...

class ResetRequest(_message.Message):
    __slots__ = ("task", "seed", "setting", "object_scale", "options")
    class OptionsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    TASK_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    SETTING_FIELD_NUMBER: _ClassVar[int]
    OBJECT_SCALE_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    task: str
    seed: int
    setting: str
    object_scale: float
    options: _containers.ScalarMap[str, str]
    def __init__(self, task: _Optional[str] = ..., seed: _Optional[int] = ..., setting: _Optional[str] = ..., object_scale: _Optional[float] = ..., options: _Optional[_Mapping[str, str]] = ...) -> None: ...

class ResetReply(_message.Message):
    __slots__ = ("ok", "error", "scene", "episode", "start_wall_ns")
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    START_WALL_NS_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    error: str
    scene: SceneDescription
    episode: int
    start_wall_ns: int
    def __init__(self, ok: _Optional[bool] = ..., error: _Optional[str] = ..., scene: _Optional[_Union[SceneDescription, _Mapping]] = ..., episode: _Optional[int] = ..., start_wall_ns: _Optional[int] = ...) -> None: ...

class EvaluateRequest(_message.Message):
    __slots__ = ("has_point", "point")
    HAS_POINT_FIELD_NUMBER: _ClassVar[int]
    POINT_FIELD_NUMBER: _ClassVar[int]
    has_point: bool
    point: _common_pb2.Vec3
    def __init__(self, has_point: _Optional[bool] = ..., point: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ...) -> None: ...

class EvaluateReply(_message.Message):
    __slots__ = ("ok", "error", "success", "task", "sim_time", "metrics", "notes")
    class MetricsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class NotesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    NOTES_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    error: str
    success: bool
    task: str
    sim_time: float
    metrics: _containers.ScalarMap[str, float]
    notes: _containers.ScalarMap[str, str]
    def __init__(self, ok: _Optional[bool] = ..., error: _Optional[str] = ..., success: _Optional[bool] = ..., task: _Optional[str] = ..., sim_time: _Optional[float] = ..., metrics: _Optional[_Mapping[str, float]] = ..., notes: _Optional[_Mapping[str, str]] = ...) -> None: ...

class DisturbRequest(_message.Message):
    __slots__ = ("object", "distance", "has_direction", "direction")
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    HAS_DIRECTION_FIELD_NUMBER: _ClassVar[int]
    DIRECTION_FIELD_NUMBER: _ClassVar[int]
    object: str
    distance: float
    has_direction: bool
    direction: float
    def __init__(self, object: _Optional[str] = ..., distance: _Optional[float] = ..., has_direction: _Optional[bool] = ..., direction: _Optional[float] = ...) -> None: ...

class DisturbReply(_message.Message):
    __slots__ = ("ok", "error", "object", "displacement", "pose")
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    DISPLACEMENT_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    error: str
    object: str
    displacement: _common_pb2.Vec3
    pose: _common_pb2.Pose
    def __init__(self, ok: _Optional[bool] = ..., error: _Optional[str] = ..., object: _Optional[str] = ..., displacement: _Optional[_Union[_common_pb2.Vec3, _Mapping]] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ...) -> None: ...

class GroundTruthRequest(_message.Message):
    __slots__ = ("camera", "segmentation")
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    SEGMENTATION_FIELD_NUMBER: _ClassVar[int]
    camera: str
    segmentation: bool
    def __init__(self, camera: _Optional[str] = ..., segmentation: _Optional[bool] = ...) -> None: ...

class GroundTruth(_message.Message):
    __slots__ = ("header", "scene", "camera", "segmentation", "intrinsics", "camera_pose", "held", "held_object", "error")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    SEGMENTATION_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    CAMERA_POSE_FIELD_NUMBER: _ClassVar[int]
    HELD_FIELD_NUMBER: _ClassVar[int]
    HELD_OBJECT_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    scene: SceneDescription
    camera: str
    segmentation: _common_pb2.Image
    intrinsics: _sensors_pb2.CameraIntrinsics
    camera_pose: _common_pb2.Pose
    held: bool
    held_object: str
    error: str
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., scene: _Optional[_Union[SceneDescription, _Mapping]] = ..., camera: _Optional[str] = ..., segmentation: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., intrinsics: _Optional[_Union[_sensors_pb2.CameraIntrinsics, _Mapping]] = ..., camera_pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., held: _Optional[bool] = ..., held_object: _Optional[str] = ..., error: _Optional[str] = ...) -> None: ...
