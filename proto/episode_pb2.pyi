from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Episode(_message.Message):
    __slots__ = ("header", "episode", "task", "seed", "start_wall_ns", "run_time_offset")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    START_WALL_NS_FIELD_NUMBER: _ClassVar[int]
    RUN_TIME_OFFSET_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    episode: int
    task: str
    seed: int
    start_wall_ns: int
    run_time_offset: float
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., episode: _Optional[int] = ..., task: _Optional[str] = ..., seed: _Optional[int] = ..., start_wall_ns: _Optional[int] = ..., run_time_offset: _Optional[float] = ...) -> None: ...
