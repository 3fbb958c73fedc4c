"""One interface for every (M)LLM backend: a `Request` in, a JSON object out.

A request carries what an MLLM is asked (the rendered prompt, images, the JSON
schema its answer must satisfy) and, for the offline backends, the same
question in structured form (`inputs`, `attachments`): the template planner
reads `inputs`, the oracle reads `inputs` and `attachments` (label masks) with
its ground truth. Every backend validates its answer against `schema` before
returning it.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

SYSTEM_PROMPT = ("You are a helpful assistant that writes plans and Python code for a robot arm "
                 "in a tabletop environment. Answer with one JSON object and nothing else.")


class MLLMError(RuntimeError):
    """The backend could not produce a valid answer."""


class MLLMTimeout(MLLMError):
    """The backend did not answer in time."""


class SchemaError(MLLMError):
    """An answer does not satisfy the request's schema."""


class CacheMiss(MLLMError):
    """Replay mode and no recorded answer for this request."""


@dataclass
class Request:
    kind: str                                   # "extract", "refine" or a module name
    prompt: str                                 # the text the model reads
    schema: dict[str, Any]                      # JSON schema of the answer
    images: list[Any] = field(default_factory=list)        # RGB uint8 arrays or PNG bytes
    inputs: dict[str, Any] = field(default_factory=dict)   # the question, structured (JSON-able)
    attachments: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. label masks (oracle)
    system: str = SYSTEM_PROMPT

    def content_hash(self, namespace: str = "") -> str:
        """A key over everything that determines the answer."""
        h = hashlib.sha256()
        doc = {"ns": namespace, "kind": self.kind, "prompt": self.prompt, "schema": self.schema,
               "system": self.system, "inputs": self.inputs}
        h.update(json.dumps(doc, sort_keys=True, default=_json_default).encode())
        for img in self.images:
            h.update(b"img")
            h.update(_image_digest(img))
        for name in sorted(self.attachments):
            arr = np.ascontiguousarray(self.attachments[name])
            h.update(name.encode())
            h.update(str((arr.dtype.str, arr.shape)).encode())
            h.update(hashlib.sha256(arr.tobytes()).digest())
        return h.hexdigest()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _image_digest(img: Any) -> bytes:
    if isinstance(img, (bytes, bytearray)):
        return hashlib.sha256(bytes(img)).digest()
    arr = np.ascontiguousarray(img)
    return hashlib.sha256(str(arr.shape).encode() + arr.tobytes()).digest()


@runtime_checkable
class MLLM(Protocol):
    name: str

    def ask(self, request: Request) -> dict[str, Any]:
        """Answer `request` with a JSON object valid under `request.schema`."""


# ---------------------------------------------------------------------------
# A small JSON-schema validator (the subset the requests use)
# ---------------------------------------------------------------------------
_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def validate(value: Any, schema: dict[str, Any], path: str = "$") -> None:
    """Raise `SchemaError` naming the first place where `value` breaks `schema`.

    Supports type (one or a list), enum, properties, required,
    additionalProperties (bool or schema), items, minItems, maxItems,
    minimum, maximum, minLength, maxLength.
    """
    t = schema.get("type")
    if t is not None:
        types = t if isinstance(t, list) else [t]
        if not any(_TYPES[x](value) for x in types):
            raise SchemaError(f"{path}: expected {' or '.join(types)}, got {type(value).__name__} {_short(value)}")
    if "enum" in schema and value not in schema["enum"]:
        raise SchemaError(f"{path}: {_short(value)} is not one of {schema['enum']}")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            if key not in value:
                raise SchemaError(f"{path}: missing required key {key!r}")
        extra = schema.get("additionalProperties", True)
        for key, v in value.items():
            if key in props:
                validate(v, props[key], f"{path}.{key}")
            elif extra is False:
                raise SchemaError(f"{path}: unexpected key {key!r} (allowed: {sorted(props)})")
            elif isinstance(extra, dict):
                validate(v, extra, f"{path}.{key}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            raise SchemaError(f"{path}: needs at least {schema['minItems']} items, has {len(value)}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            raise SchemaError(f"{path}: at most {schema['maxItems']} items, has {len(value)}")
        if "items" in schema:
            for i, v in enumerate(value):
                validate(v, schema["items"], f"{path}[{i}]")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            raise SchemaError(f"{path}: {value} is below the minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            raise SchemaError(f"{path}: {value} is above the maximum {schema['maximum']}")
    if isinstance(value, str):
        if "minLength" in schema and len(value) < schema["minLength"]:
            raise SchemaError(f"{path}: string shorter than {schema['minLength']}")
        if "maxLength" in schema and len(value) > schema["maxLength"]:
            raise SchemaError(f"{path}: string longer than {schema['maxLength']}")


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def parse_json_answer(text: str) -> Any:
    """The JSON object in a model's answer (tolerates ```json fences and prose around it)."""
    s = text.strip()
    if s.startswith("```"):
        s = s.split("\n", 1)[1] if "\n" in s else ""
        if s.rstrip().endswith("```"):
            s = s.rstrip()[:-3]
    try:
        return json.loads(s)
    except json.JSONDecodeError:
        pass
    start = s.find("{")
    end = s.rfind("}")
    if start >= 0 and end > start:
        try:
            return json.loads(s[start:end + 1])
        except json.JSONDecodeError as exc:
            raise SchemaError(f"answer is not valid JSON: {exc}") from None
    raise SchemaError(f"answer contains no JSON object: {_short(text)}")


# ---------------------------------------------------------------------------
# Images
# ---------------------------------------------------------------------------
def encode_png(img: Any) -> bytes:
    """PNG bytes of an RGB (H, W, 3) or grey (H, W) uint8 image (no extra dependency)."""
    if isinstance(img, (bytes, bytearray)):
        return bytes(img)
    arr = np.asarray(img)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    if arr.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {arr.dtype}")
    if arr.ndim == 2:
        color_type, channels = 0, 1
        arr = arr[:, :, None]
    elif arr.ndim == 3 and arr.shape[2] in (3, 4):
        channels = arr.shape[2]
        color_type = 2 if channels == 3 else 6
    else:
        raise ValueError(f"image shape must be (H, W), (H, W, 3) or (H, W, 4), got {arr.shape}")
    h, w = arr.shape[:2]
    raw = b"".join(b"\x00" + arr[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    out = io.BytesIO()
    out.write(b"\x89PNG\r\n\x1a\n")
    out.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)))
    out.write(chunk(b"IDAT", zlib.compress(raw, 6)))
    out.write(chunk(b"IEND", b""))
    return out.getvalue()


def check_answer(request: Request, answer: Any) -> dict[str, Any]:
    if not isinstance(answer, dict):
        raise SchemaError(f"answer must be a JSON object, got {type(answer).__name__}")
    validate(answer, request.schema)
    return answer
