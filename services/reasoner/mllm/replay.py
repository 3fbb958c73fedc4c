"""Record every request and answer; replay them offline.

The cache is a folder of JSON files named by `Request.content_hash` (kind,
prompt, schema, system text, structured inputs, image and attachment bytes,
and a namespace, e.g. the model name). Modes:

* ``record``: ask the inner backend, write the answer (overwrites);
* ``replay``: never call anything; a missing entry raises `CacheMiss` naming
  the key, the kind and the start of the prompt;
* ``auto``: replay when cached, else record.

Each file holds the answer and, for reading, the kind, the prompt and a summary
of the request. Answers are validated against the schema when replayed.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Literal

from resem3d.reasoner.mllm.base import MLLM, CacheMiss, MLLMError, Request, check_answer

Mode = Literal["record", "replay", "auto"]


class ReplayBackend:
    def __init__(self, cache_dir: str | os.PathLike, inner: MLLM | None = None, *, mode: Mode = "auto",
                 namespace: str = "") -> None:
        if mode not in ("record", "replay", "auto"):
            raise MLLMError(f"replay backend: mode must be record, replay or auto, got {mode!r}")
        if mode != "replay" and inner is None:
            raise MLLMError(f"replay backend: mode {mode!r} needs an inner backend to record from")
        self.dir = Path(cache_dir)
        self.inner = inner
        self.mode = mode
        self.namespace = namespace
        self.name = f"replay({inner.name if inner else 'offline'})"
        self.hits = 0
        self.misses = 0

    def path_of(self, request: Request) -> Path:
        return self.dir / f"{request.content_hash(self.namespace)}.json"

    def ask(self, request: Request) -> dict[str, Any]:
        path = self.path_of(request)
        if self.mode != "record" and path.is_file():
            try:
                entry = json.loads(path.read_text())
                answer = entry["answer"]
            except (ValueError, KeyError) as exc:
                raise MLLMError(f"replay backend: corrupt cache entry {path}: {exc}") from None
            self.hits += 1
            return check_answer(request, answer)
        if self.mode == "replay":
            self.misses += 1
            excerpt = request.prompt.strip().replace("\n", " ")[:120]
            raise CacheMiss(f"replay backend: no recorded answer for {request.kind} request "
                            f"{path.stem[:16]}... in {self.dir} (prompt: {excerpt!r}); record it first "
                            "with mode 'record' or 'auto' and a live backend")
        assert self.inner is not None
        answer = self.inner.ask(request)
        self._write(path, request, answer)
        return answer

    def _write(self, path: Path, request: Request, answer: dict[str, Any]) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        entry = {"key": path.stem, "kind": request.kind, "backend": self.inner.name if self.inner else "",
                 "namespace": self.namespace, "prompt": request.prompt, "schema": request.schema,
                 "images": len(request.images), "attachments": sorted(request.attachments),
                 "answer": answer}
        fd, tmp = tempfile.mkstemp(dir=self.dir, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            json.dump(entry, f, indent=1, sort_keys=True, default=str)
        os.replace(tmp, path)
