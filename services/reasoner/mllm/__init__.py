"""MLLM backends behind one interface (`MLLM.ask(Request) -> dict`).

* `OpenAIBackend`: any OpenAI-compatible chat-completions endpoint.
* `OracleBackend`: vision answers from simulator ground truth; planning from the template planner.
* `ReplayBackend`: record / replay by content hash.
* `resem3d.reasoner.planner.TemplateBackend`: the offline task-template planner (no vision).
"""

from resem3d.reasoner.mllm.base import (MLLM, CacheMiss, MLLMError, MLLMTimeout, Request, SchemaError,
                                        check_answer, encode_png, parse_json_answer, validate)
from resem3d.reasoner.mllm.openai import OpenAIBackend, OpenAIConfig
from resem3d.reasoner.mllm.oracle import GroundTruth, MaskGroundTruth, OracleBackend
from resem3d.reasoner.mllm.replay import ReplayBackend

__all__ = [
    "MLLM", "CacheMiss", "MLLMError", "MLLMTimeout", "Request", "SchemaError", "check_answer", "encode_png",
    "parse_json_answer", "validate", "OpenAIBackend", "OpenAIConfig", "GroundTruth", "MaskGroundTruth",
    "OracleBackend", "ReplayBackend",
]
