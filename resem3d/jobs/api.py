"""The HTTP job API both job services share (FastAPI).

| method and path | what |
|---|---|
| ``POST /v1/jobs`` | submit (the body is the service's: multipart for reconstruction, JSON for training); 202 with ``id`` and ``status_url`` |
| ``GET /v1/jobs/{id}`` | status, stage, progress 0-1, timestamps, error, result |
| ``GET /v1/jobs/{id}/events?after=SEQ`` | the progress events (metrics per CEM iteration or epoch) |
| ``GET /v1/jobs?status=&offset=&limit=`` | the jobs, newest first, paged |
| ``DELETE /v1/jobs/{id}`` | cancel (a queued job at once, a running one by its worker) |
| ``GET /v1/jobs/{id}/artifacts`` and ``/artifacts/{name}`` | the files a job wrote |
| ``GET /healthz`` | liveness, queue counts |
| ``GET /docs`` | the OpenAPI docs |

Every error has one shape, ``{"detail": "<what is wrong>"}``, with a 4xx status
for a bad request (422 for a value that does not validate, 413 for an upload
over the limit, 404 for an unknown job or artifact, 409 for a state conflict).
A request that fails never changes a job. Artifact names are resolved inside
the job's ``artifacts/`` folder; a name that leaves it (``..``, an absolute
path, a symlink out) is a 404.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Awaitable, Callable

from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse

from .store import FINISHED, STATUSES, Job, JobConflict, JobNotFound, JobStore
from .worker import job_dir


@dataclass
class Submission:
    """What a service's parser makes of a POST /v1/jobs body."""
    params: dict
    files: dict[str, bytes] = field(default_factory=dict)   # written to the job's inputs/ folder
    kind: str = "job"


Parser = Callable[[Request], Awaitable[Submission]]


# The largest offset or event number a request may give: a bigger one overflowed the
# databases' 64-bit integers (a 500, found by schemathesis).
MAX_INDEX = 2**53


class BadRequest(ValueError):
    """A request the service refuses; `status` is the HTTP status (4xx)."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


def iso(t: float | None) -> str | None:
    if t is None:
        return None
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int((t % 1) * 1000):03d}Z"


def job_view(job: Job, base: str = "") -> dict:
    return {
        "id": job.id, "service": job.service, "kind": job.kind, "status": job.status, "stage": job.stage,
        "progress": round(job.progress, 4), "message": job.message, "params": job.params,
        "result": job.result, "error": job.error, "attempts": job.attempts,
        "cancel_requested": job.cancel_requested,
        "created_at": iso(job.created_at), "started_at": iso(job.started_at),
        "finished_at": iso(job.finished_at), "updated_at": iso(job.updated_at),
        "status_url": f"{base}/v1/jobs/{job.id}", "artifacts_url": f"{base}/v1/jobs/{job.id}/artifacts",
    }


class UploadLimit:
    """ASGI middleware: a request body over `limit` bytes gets a 413 before it is read into memory."""

    def __init__(self, app, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        too_big = f"the request body is over the upload limit of {self.limit} bytes"
        if length is not None:
            try:
                declared = int(length)
            except ValueError:
                return await _plain(send, 400, "Content-Length is not a number")
            if declared > self.limit:
                return await _plain(send, 413, too_big)
        received = 0
        started = False

        async def counted_receive():
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise _TooLarge()
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted_receive, tracking_send)
        except _TooLarge:
            if not started:
                await _plain(send, 413, too_big)


class _TooLarge(Exception):
    pass


class StatusFastPath:
    """ASGI middleware: ``GET /v1/jobs/{id}``, the path clients poll, answered before FastAPI's
    routing and middleware stack.

    Measured with py-spy while 50 clients polled: the endpoint itself (one indexed read and the
    JSON) was under 40% of the server's time per request; FastAPI's routing, its request and
    response wrappers and the exception middleware took the rest. The route stays declared in
    the app, with the same `answer`, so /docs describes it and anything this path does not take
    (another method, a query string, an error while reading) goes the normal way.
    """

    def __init__(self, app, answer: Callable[[str], tuple[int, dict]]) -> None:
        self.app = app
        self.answer = answer

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] == "GET" and not scope.get("query_string"):
            path = scope["path"]
            job_id = path[len("/v1/jobs/"):] if path.startswith("/v1/jobs/") else ""
            if job_id and "/" not in job_id:
                try:
                    status, body = self.answer(job_id)
                    data = json.dumps(body, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
                except Exception:  # the normal path reports it, in the one error shape
                    return await self.app(scope, receive, send)
                await send({"type": "http.response.start", "status": status,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(data)).encode())]})
                await send({"type": "http.response.body", "body": data})
                return
        await self.app(scope, receive, send)


async def _plain(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path"))
        parts.append(f"{where or 'request'}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def create_app(*, service: str, store: JobStore, data_dir: Path, parse_submission: Parser,
               max_upload_bytes: int = 64 * 2**20, title: str | None = None, description: str = "",
               health: Callable[[], dict] | None = None, submit_body: dict | None = None) -> FastAPI:
    """The job API of `service` over `store`; jobs' folders live under `data_dir`/jobs.

    `submit_body` is the OpenAPI ``requestBody`` of ``POST /v1/jobs`` (the service's parser reads
    the raw request, so FastAPI cannot infer it): it documents the body in /docs, and schema-driven
    tests (schemathesis) generate bodies from it."""
    app = FastAPI(title=title or f"resem3d {service}", description=description, version="1")
    data_dir = Path(data_dir)

    @app.exception_handler(RequestValidationError)
    async def _on_validation(_request, exc: RequestValidationError):
        return JSONResponse({"detail": _validation_message(exc)}, status_code=422)

    @app.exception_handler(BadRequest)
    async def _on_bad(_request, exc: BadRequest):
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)

    def _get(job_id: str) -> Job:
        try:
            job = store.get(job_id)
        except JobNotFound:
            raise HTTPException(404, f"no job {job_id!r}") from None
        if job.service != service:
            raise HTTPException(404, f"no job {job_id!r}")
        return job

    @app.post("/v1/jobs", status_code=202, summary="Submit a job",
              responses={202: {"description": "accepted: the job is queued"}, 413: {"description": "too large"},
                         422: {"description": "the request does not validate"}},
              openapi_extra={"requestBody": submit_body} if submit_body else None)
    async def submit(request: Request):
        try:
            sub = await parse_submission(request)
        except BadRequest:
            raise
        except ValueError as exc:  # ConfigError and friends: a bad value, named by the message
            raise BadRequest(str(exc)) from None
        job_id = store.new_id()
        # Inputs are on disk before the job exists, so a worker never sees a job without them.
        inputs = job_dir(data_dir, job_id) / "inputs"
        inputs.mkdir(parents=True, exist_ok=True)
        for name, data in sub.files.items():
            (inputs / Path(name).name).write_bytes(data)
        job = store.submit(service, sub.params, kind=sub.kind, job_id=job_id)
        view = job_view(job)
        return JSONResponse({"id": job.id, "status": job.status, "status_url": view["status_url"]},
                            status_code=202, headers={"Location": view["status_url"]})

    def status_answer(job_id: str) -> tuple[int, dict]:
        try:
            return 200, job_view(_get(job_id))
        except HTTPException as exc:
            return exc.status_code, {"detail": exc.detail}

    @app.get("/v1/jobs/{job_id}", summary="A job's status")
    async def status(job_id: str):
        # The hot path (clients poll it), served by StatusFastPath; this route is its schema and fallback.
        code, body = status_answer(job_id)
        return JSONResponse(body, status_code=code)

    @app.get("/v1/jobs/{job_id}/events", summary="A job's progress events")
    def events(job_id: str, after: int = Query(0, ge=0, le=MAX_INDEX), limit: int = Query(1000, ge=1, le=10000)):
        _get(job_id)
        return {"events": [{"seq": e.seq, "time": iso(e.t), "stage": e.stage, "progress": e.progress,
                            "data": e.data} for e in store.events(job_id, after=after, limit=limit)]}

    @app.get("/v1/jobs", summary="The jobs, newest first")
    def list_jobs(status: str | None = Query(None, description=f"one of {', '.join(STATUSES)}"),
                  offset: int = Query(0, ge=0, le=MAX_INDEX), limit: int = Query(50, ge=1, le=500)):
        if status is not None and status not in STATUSES:
            raise BadRequest(f"status {status!r} is not one of {', '.join(STATUSES)}")
        items, total = store.list(service, status=status, offset=offset, limit=limit)
        return {"items": [job_view(j) for j in items], "total": total, "offset": offset, "limit": limit}

    @app.delete("/v1/jobs/{job_id}", status_code=202, summary="Cancel a job")
    def cancel(job_id: str):
        _get(job_id)
        try:
            job = store.cancel(job_id)
        except JobConflict as exc:
            raise HTTPException(409, str(exc)) from None
        return JSONResponse(job_view(job), status_code=200 if job.status in FINISHED else 202)

    def _artifacts_root(job_id: str) -> Path:
        _get(job_id)
        return (job_dir(data_dir, job_id) / "artifacts").resolve()

    @app.get("/v1/jobs/{job_id}/artifacts", summary="The files a job wrote")
    def artifacts(job_id: str):
        root = _artifacts_root(job_id)
        files = []
        if root.is_dir():
            for path in sorted(root.rglob("*")):
                if path.is_file() and not path.is_symlink():
                    rel = path.relative_to(root).as_posix()
                    files.append({"name": rel, "size": path.stat().st_size,
                                  "url": f"/v1/jobs/{job_id}/artifacts/{rel}"})
        return {"artifacts": files}

    @app.get("/v1/jobs/{job_id}/artifacts/{name:path}", summary="One file a job wrote")
    def artifact(job_id: str, name: str):
        root = _artifacts_root(job_id)
        target = (root / name).resolve()
        if not target.is_relative_to(root) or not target.is_file():
            raise HTTPException(404, f"job {job_id} has no artifact {name!r}")
        return FileResponse(target, filename=target.name)

    @app.get("/healthz", summary="Liveness and queue counts")
    def healthz():
        body = {"status": "ok", "service": service, "jobs": store.counts(service)}
        if health:
            body.update(health())
        return body

    app.add_middleware(UploadLimit, limit=max_upload_bytes)
    app.add_middleware(StatusFastPath, answer=status_answer)
    return app
