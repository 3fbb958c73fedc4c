from resem3d.proto import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class RunState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RUN_STATE_UNSPECIFIED: _ClassVar[RunState]
    PENDING: _ClassVar[RunState]
    RUNNING: _ClassVar[RunState]
    SUCCEEDED: _ClassVar[RunState]
    FAILED: _ClassVar[RunState]
    CANCELLED: _ClassVar[RunState]

class FailureCause(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FAILURE_CAUSE_UNSPECIFIED: _ClassVar[FailureCause]
    SEGMENTATION: _ClassVar[FailureCause]
    EXTRACTION: _ClassVar[FailureCause]
    REFINEMENT: _ClassVar[FailureCause]
    CONTROLLER: _ClassVar[FailureCause]
    TRACKING: _ClassVar[FailureCause]
    OTHER: _ClassVar[FailureCause]
    PRECONDITION: _ClassVar[FailureCause]
    RETRY_BUDGET: _ClassVar[FailureCause]
    SERVICE_LOST: _ClassVar[FailureCause]
    END_STATE: _ClassVar[FailureCause]
RUN_STATE_UNSPECIFIED: RunState
PENDING: RunState
RUNNING: RunState
SUCCEEDED: RunState
FAILED: RunState
CANCELLED: RunState
FAILURE_CAUSE_UNSPECIFIED: FailureCause
SEGMENTATION: FailureCause
EXTRACTION: FailureCause
REFINEMENT: FailureCause
CONTROLLER: FailureCause
TRACKING: FailureCause
OTHER: FailureCause
PRECONDITION: FailureCause
RETRY_BUDGET: FailureCause
SERVICE_LOST: FailureCause
END_STATE: FailureCause

class TaskRequest(_message.Message):
    __slots__ = ("task_id", "instruction", "env", "seed", "options")
    class OptionsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    ENV_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    task_id: str
    instruction: str
    env: str
    seed: int
    options: _containers.ScalarMap[str, str]
    def __init__(self, task_id: _Optional[str] = ..., instruction: _Optional[str] = ..., env: _Optional[str] = ..., seed: _Optional[int] = ..., options: _Optional[_Mapping[str, str]] = ...) -> None: ...

class SubtaskStatus(_message.Message):
    __slots__ = ("index", "description", "state", "stage", "attempts", "failure", "message", "started_sim_time", "ended_sim_time")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    STAGE_FIELD_NUMBER: _ClassVar[int]
    ATTEMPTS_FIELD_NUMBER: _ClassVar[int]
    FAILURE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    STARTED_SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    ENDED_SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    index: int
    description: str
    state: RunState
    stage: str
    attempts: int
    failure: FailureCause
    message: str
    started_sim_time: float
    ended_sim_time: float
    def __init__(self, index: _Optional[int] = ..., description: _Optional[str] = ..., state: _Optional[_Union[RunState, str]] = ..., stage: _Optional[str] = ..., attempts: _Optional[int] = ..., failure: _Optional[_Union[FailureCause, str]] = ..., message: _Optional[str] = ..., started_sim_time: _Optional[float] = ..., ended_sim_time: _Optional[float] = ...) -> None: ...

class TaskStatus(_message.Message):
    __slots__ = ("header", "task_id", "instruction", "state", "stage", "subtasks", "failure", "message", "success_check", "episode")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    STAGE_FIELD_NUMBER: _ClassVar[int]
    SUBTASKS_FIELD_NUMBER: _ClassVar[int]
    FAILURE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_CHECK_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    task_id: str
    instruction: str
    state: RunState
    stage: str
    subtasks: _containers.RepeatedCompositeFieldContainer[SubtaskStatus]
    failure: FailureCause
    message: str
    success_check: bool
    episode: int
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., task_id: _Optional[str] = ..., instruction: _Optional[str] = ..., state: _Optional[_Union[RunState, str]] = ..., stage: _Optional[str] = ..., subtasks: _Optional[_Iterable[_Union[SubtaskStatus, _Mapping]]] = ..., failure: _Optional[_Union[FailureCause, str]] = ..., message: _Optional[str] = ..., success_check: _Optional[bool] = ..., episode: _Optional[int] = ...) -> None: ...
