"""JSON schemas of the structured answers."""

from __future__ import annotations

from typing import Any, Sequence

LABELS = {"type": "array", "items": {"type": "integer", "minimum": 0}, "maxItems": 16}


def extraction(query_ids: Sequence[str]) -> dict[str, Any]:
    """{"<object/part>": [label numbers]} for each query (reference: {obj: {"extracted": [int]}})."""
    return {"type": "object", "properties": {q: LABELS for q in query_ids},
            "required": list(query_ids), "additionalProperties": False}


REFINEMENT: dict[str, Any] = {
    "type": "object",
    "properties": {"label": LABELS, "explanation": {"type": "string", "maxLength": 2000}},
    "required": ["label", "explanation"],
    "additionalProperties": False,
}

CODE: dict[str, Any] = {
    "type": "object",
    "properties": {"code": {"type": "string", "minLength": 1, "maxLength": 20000},
                   "explanation": {"type": "string"}},
    "required": ["code"],
}

TASK_PLANNER: dict[str, Any] = {
    "type": "object",
    "properties": {"subtasks": {"type": "array", "items": {"type": "string", "minLength": 1},
                                "minItems": 1, "maxItems": 40},
                   "objects": {"type": "array", "items": {"type": "string"}}},
    "required": ["subtasks"],
}

CONSTRAINT_EXTRACTION: dict[str, Any] = {
    "type": "object",
    "properties": {"constraints": {"type": "array", "maxItems": 16, "items": {
        "type": "object",
        "properties": {"object": {"type": "string", "minLength": 1}, "part": {"type": "string"},
                       "region": {"type": "string"}, "subtasks": {"type": "array", "items": {"type": "integer"}}},
        "required": ["object", "part"]}}},
    "required": ["constraints"],
}

CONSTRAINT_REFINEMENT: dict[str, Any] = {
    "type": "object",
    "properties": {"refinements": {"type": "array", "items": {
        "type": "object",
        "properties": {"id": {"type": "string"}, "mode": {"enum": ["none", "geometric", "positional"]},
                       "region": {"type": "string"}},
        "required": ["id", "mode"]}}},
    "required": ["refinements"],
}

SUBTASK_EXECUTION = CODE
PRECONDITIONS = CODE
POSTCONDITIONS = CODE
COST_FUNCTION = CODE
