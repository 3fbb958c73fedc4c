"""Any OpenAI-compatible chat-completions endpoint (OpenAI, vLLM, llama.cpp
server, Ollama's /v1, ...), over httpx.

* Images go as base64 PNG data URLs in ``image_url`` content parts.
* The answer is asked for as a JSON object (``response_format: json_object``,
  and the schema is stated in the prompt), parsed and validated against the
  request's schema. A malformed or invalid answer is retried with a repair
  turn that quotes the problem.
* Temperature 0 by default; per-request timeout; retries with exponential
  backoff on timeouts, connection errors, 408/409/429/5xx (``Retry-After``
  honoured up to 30 s); 4xx other than those fail at once.
* Missing endpoint or key fails at construction with a message saying which
  setting to give.
"""

from __future__ import annotations

import base64
import json
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

import httpx

from resem3d.reasoner.mllm.base import (MLLMError, MLLMTimeout, Request, SchemaError, check_answer,
                                        encode_png, parse_json_answer)

RETRYABLE_STATUS = {408, 409, 429, 500, 502, 503, 504}


@dataclass(kw_only=True)
class OpenAIConfig:
    base_url: str = ""                  # e.g. https://api.openai.com/v1 or http://127.0.0.1:8000/v1
    model: str = "gpt-4o"
    api_key: str = ""                   # if empty, read from the environment variable api_key_env
    api_key_env: str = "OPENAI_API_KEY"
    base_url_env: str = "OPENAI_BASE_URL"
    timeout_s: float = 60.0
    retries: int = 3                    # extra attempts after the first
    backoff_s: float = 1.0              # first wait; doubles each retry
    temperature: float = 0.0
    max_tokens: int = 1024
    json_mode: bool = True              # send response_format {"type": "json_object"}


class OpenAIBackend:
    name = "openai"

    def __init__(self, config: OpenAIConfig | None = None, *, transport: httpx.BaseTransport | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.config = config = config or OpenAIConfig()
        base_url = config.base_url or os.environ.get(config.base_url_env, "")
        if not base_url:
            raise MLLMError(f"openai backend: no endpoint: set base_url (e.g. https://api.openai.com/v1) "
                            f"or the environment variable {config.base_url_env}")
        if not base_url.startswith(("http://", "https://")):
            raise MLLMError(f"openai backend: base_url {base_url!r} must start with http:// or https://")
        key = config.api_key or os.environ.get(config.api_key_env, "")
        if not key:
            raise MLLMError(f"openai backend: no API key: set api_key or the environment variable "
                            f"{config.api_key_env} (any non-empty value for a local server without keys)")
        if config.retries < 0 or config.timeout_s <= 0:
            raise MLLMError("openai backend: retries must be >= 0 and timeout_s > 0")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self._sleep = sleep
        self._client = httpx.Client(timeout=config.timeout_s, transport=transport,
                                    headers={"Authorization": f"Bearer {key}"})
        self.calls = 0

    def close(self) -> None:
        self._client.close()

    # -- messages ---------------------------------------------------------------
    def messages(self, request: Request) -> list[dict[str, Any]]:
        text = (request.prompt.rstrip() + "\n\nAnswer with a single JSON object that satisfies this JSON "
                "schema:\n" + json.dumps(request.schema, sort_keys=True))
        content: list[dict[str, Any]] = [{"type": "text", "text": text}]
        for img in request.images:
            data = base64.b64encode(encode_png(img)).decode()
            content.append({"type": "image_url", "image_url": {"url": f"data:image/png;base64,{data}"}})
        return [{"role": "system", "content": request.system}, {"role": "user", "content": content}]

    def ask(self, request: Request) -> dict[str, Any]:
        cfg = self.config
        messages = self.messages(request)
        last_error: MLLMError | None = None
        for attempt in range(cfg.retries + 1):
            if attempt:
                self._sleep(self._delay(attempt, last_error))
            try:
                content = self._complete(messages)
            except _Retry as exc:
                last_error = exc.error
                continue
            try:
                return check_answer(request, parse_json_answer(content))
            except SchemaError as exc:
                last_error = SchemaError(f"{request.kind}: invalid answer: {exc}")
                last_error.retry_after = 0.0  # type: ignore[attr-defined]
                messages = messages[:2] + [
                    {"role": "assistant", "content": content},
                    {"role": "user", "content": f"That answer is not valid: {exc}. Answer again with only "
                                                "the JSON object."}]
        assert last_error is not None
        raise type(last_error)(f"{last_error} (after {cfg.retries + 1} attempts)")

    def _delay(self, attempt: int, error: MLLMError | None) -> float:
        retry_after = getattr(error, "retry_after", None)
        if retry_after is not None:
            return min(30.0, float(retry_after))
        return self.config.backoff_s * (2 ** (attempt - 1))

    def _complete(self, messages: list[dict[str, Any]]) -> str:
        cfg = self.config
        body: dict[str, Any] = {"model": cfg.model, "messages": messages, "temperature": cfg.temperature,
                                "max_tokens": cfg.max_tokens}
        if cfg.json_mode:
            body["response_format"] = {"type": "json_object"}
        self.calls += 1
        try:
            resp = self._client.post(self.url, json=body)
        except httpx.TimeoutException:
            raise _Retry(MLLMTimeout(f"openai backend: no answer from {self.url} within {cfg.timeout_s:g} s"))
        except httpx.TransportError as exc:
            raise _Retry(MLLMError(f"openai backend: cannot reach {self.url}: {exc}"))
        if resp.status_code != 200:
            detail = resp.text[:300]
            error = MLLMError(f"openai backend: {self.url} answered HTTP {resp.status_code}: {detail}")
            if resp.status_code in RETRYABLE_STATUS:
                ra = resp.headers.get("retry-after")
                try:
                    error.retry_after = float(ra) if ra is not None else None  # type: ignore[attr-defined]
                except ValueError:
                    pass
                raise _Retry(error)
            raise error
        try:
            data = resp.json()
            choice = data["choices"][0]
            content = choice["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError):
            raise _Retry(MLLMError(f"openai backend: malformed chat-completions response: {resp.text[:200]!r}"))
        if not isinstance(content, str):
            raise _Retry(MLLMError("openai backend: answer has no text content"))
        return content


class _Retry(Exception):
    def __init__(self, error: MLLMError) -> None:
        super().__init__(str(error))
        self.error = error
