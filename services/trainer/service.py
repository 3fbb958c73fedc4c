"""The trainer service: 3DResT training, evaluation and prediction as an HTTP job API.

    resem3d run trainer [--host 127.0.0.1] [--port 8102]
    curl -H 'content-type: application/json' -d '{"dataset": "synthetic", "label_fraction": 0.01,
         "method": "semi", "epochs": 20, "seed": 0}' http://127.0.0.1:8102/v1/jobs
    curl -F points=@cloud.npy -F expression='the red chair left of the table' -F checkpoint=JOB_ID \\
         http://127.0.0.1:8102/v1/predict

A job is ``{"kind": "train", ...TrainParams}`` (the default kind) or
``{"kind": "evaluate", "checkpoint": JOB_ID, "dataset": ..., "split": "test"}``.
Parameters are validated before the job is queued (a 422 names the bad one).
A training job resumes from its last checkpoint when it is re-run after a
crash (the job store re-queues it). Per-epoch metrics are the job's events
(``GET /v1/jobs/{id}/events``), go out on ``resem3d/jobs/trainer/<id>`` and into
the job's rerun recording; checkpoints are artifacts (``checkpoints/best.pt``).

``POST /v1/predict`` takes a point cloud (multipart ``points`` as ``.npy`` of
N x 3 xyz or N x 6 xyz + rgb in [0, 1] or 0-255; or JSON ``{"points": [[...]]}``),
an ``expression`` and a ``checkpoint`` (the id of a succeeded training job) and
returns the mask as the indices of the selected points and their count.
"""

from __future__ import annotations

import io
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fastapi import Request

from resem3d.jobs.api import BadRequest, Submission
from resem3d.jobs.service import JobService, JobServiceConfig
from resem3d.jobs.store import SUCCEEDED, JobNotFound
from resem3d.jobs.worker import job_dir

KINDS = ("train", "evaluate")
MAX_PREDICT_POINTS = 2_000_000
MAX_EXPRESSION_CHARS = 1000


@dataclass(kw_only=True)
class TrainerConfig(JobServiceConfig):
    port: int = 8102
    data_dir: Path = Path("data/trainer")


def checkpoint_path(data_dir: Path, store, checkpoint: str) -> Path:
    """The best checkpoint of a succeeded training job; ValueError naming what is wrong."""
    if not isinstance(checkpoint, str) or not checkpoint:
        raise ValueError("checkpoint must be the id of a training job")
    try:
        job = store.get(checkpoint)
    except JobNotFound:
        raise BadRequest(f"unknown checkpoint {checkpoint!r}: no such training job", status=404) from None
    if job.service != "trainer" or job.kind != "train":
        raise BadRequest(f"checkpoint {checkpoint!r} is not a training job", status=404)
    if job.status != SUCCEEDED:
        raise BadRequest(f"checkpoint {checkpoint!r} is from a job that is {job.status}, not succeeded",
                         status=409)
    folder = job_dir(data_dir, checkpoint) / "artifacts" / "checkpoints"
    for name in ("best.pt", "last.pt"):
        if (folder / name).is_file():
            return folder / name
    raise BadRequest(f"training job {checkpoint!r} left no checkpoint", status=404)


def parse_job(body: dict) -> tuple[str, dict]:
    from resem3d.trainer.train import TrainParams

    if not isinstance(body, dict):
        raise ValueError("the job must be a JSON object")
    body = dict(body)
    kind = body.pop("kind", "train")
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
    if kind == "train":
        params = TrainParams.from_dict(body)
        import dataclasses

        return kind, {f.name: _plain(getattr(params, f.name)) for f in dataclasses.fields(params) if f.init}
    unknown = sorted(set(body) - {"checkpoint", "dataset", "split"})
    if unknown:
        raise ValueError(f"unknown evaluate parameter(s) {unknown}; known: checkpoint, dataset, split")
    if "checkpoint" not in body:
        raise ValueError("an evaluate job needs 'checkpoint' (the id of a training job)")
    split = body.get("split", "test")
    if split not in ("train", "val", "test"):
        raise ValueError(f"split {split!r} is not one of train, val, test")
    return kind, {"checkpoint": body["checkpoint"], "dataset": body.get("dataset", "synthetic"), "split": split}


def _plain(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple):
        return list(value)
    return value


def decode_points(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """(xyz N x 3 float32, rgb N x 3 in [0, 1] or None) from .npy bytes or a JSON list."""
    if data[:6] == b"\x93NUMPY":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise ValueError(f"points is not a readable .npy array: {exc}") from None
    else:
        try:
            arr = np.asarray(json.loads(data), dtype=np.float32)
        except (json.JSONDecodeError, UnicodeDecodeError, ValueError, TypeError) as exc:
            raise ValueError(f"points must be a .npy array or a JSON list of [x, y, z(, r, g, b)] rows: {exc}") \
                from None
    if not np.issubdtype(arr.dtype, np.number) or arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise ValueError(f"points must be N x 3 (xyz) or N x 6 (xyz rgb) numbers, got {arr.dtype} {arr.shape}")
    if arr.shape[0] > MAX_PREDICT_POINTS:
        raise ValueError(f"points has {arr.shape[0]} rows: at most {MAX_PREDICT_POINTS}")
    arr = arr.astype(np.float32, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError("points holds NaN or infinite values")
    xyz = np.ascontiguousarray(arr[:, :3])
    rgb = None
    if arr.shape[1] == 6:
        rgb = arr[:, 3:]
        if rgb.min() < 0 or rgb.max() > 255:
            raise ValueError("colours must lie in [0, 1] or 0-255")
        if rgb.max() > 1.0:
            rgb = rgb / 255.0
        rgb = np.ascontiguousarray(rgb)
    return xyz, rgb


class TrainerService(JobService):
    name = "trainer"
    Config = TrainerConfig
    handler = "resem3d.trainer.jobs:run_job"
    description = ("3DResT: semi-supervised 3D referring-expression segmentation. POST /v1/jobs with JSON "
                   "(kind train: dataset, label_fraction, method, epochs, seed, ...; kind evaluate: checkpoint, "
                   "dataset, split); POST /v1/predict with a point cloud, an expression and a checkpoint.")

    def __init__(self, config, bus) -> None:
        super().__init__(config, bus)
        self._predictors: OrderedDict[str, object] = OrderedDict()  # checkpoint path -> Predictor, 2 at most
        self._predict_lock = threading.Lock()

    def start(self) -> None:
        super().start()
        if self.config.http:
            # The first prediction would otherwise pay for importing torch and loading MiniLM (seconds).
            threading.Thread(target=self._warm_up, name="trainer-warm-up", daemon=True).start()

    def _warm_up(self) -> None:
        try:
            from resem3d.trainer.text import load_encoder

            load_encoder()
        except Exception as exc:  # prediction reports the real error when it is asked for
            self.log.warning("text encoder warm-up failed: %s", exc)

    submit_body = {"required": True, "content": {"application/json": {"schema": {
        "type": "object",
        "properties": {
            "kind": {"type": "string", "enum": ["train", "evaluate"]},
            "dataset": {"type": "string"}, "label_fraction": {"type": "number"},
            "method": {"type": "string", "enum": ["supervised", "semi"]}, "epochs": {"type": "integer"},
            "seed": {"type": "integer"}, "checkpoint": {"type": "string"},
            "split": {"type": "string", "enum": ["train", "val", "test"]}},
        "description": "kind train: TrainParams fields; kind evaluate: checkpoint, dataset, split"}}}}

    async def parse_submission(self, request) -> Submission:
        if not request.headers.get("content-type", "").startswith("application/json"):
            raise BadRequest("send the job as JSON (content-type: application/json)", status=415)
        try:
            body = json.loads(await request.body())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BadRequest(f"the body is not JSON: {exc}") from None
        kind, params = parse_job(body)
        if kind == "evaluate":
            checkpoint_path(self.config.data_dir, self.store, params["checkpoint"])
        return Submission(params=params, kind=kind)

    def predictor(self, path: Path):
        from resem3d.trainer.predict import Predictor

        key = str(path)
        with self._predict_lock:
            if key in self._predictors:
                self._predictors.move_to_end(key)
                return self._predictors[key]
            predictor = Predictor(path)
            self._predictors[key] = predictor
            while len(self._predictors) > 2:
                self._predictors.popitem(last=False)
            return predictor

    def extra_routes(self, app) -> None:
        @app.post("/v1/predict", summary="The mask of the object an expression refers to",
                  openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
                      "type": "object", "required": ["points", "expression", "checkpoint"],
                      "properties": {"points": {"type": "string", "format": "binary",
                                                "description": ".npy N x 3 or N x 6 (xyz, rgb 0-1)"},
                                     "expression": {"type": "string"},
                                     "checkpoint": {"type": "string", "description": "a training job's id"}}}}}}})
        async def predict(request: Request):
            content_type = request.headers.get("content-type", "")
            if content_type.startswith("multipart/form-data"):
                form = await request.form()
                unknown = sorted(set(form.keys()) - {"points", "expression", "checkpoint"})
                if unknown:
                    raise BadRequest(f"unknown field(s) {unknown}; known: points, expression, checkpoint")
                value = form.get("points")
                points = (await value.read() if hasattr(value, "read") else str(value).encode()) if value else b""
                expression, checkpoint = form.get("expression"), form.get("checkpoint")
            elif content_type.startswith("application/json"):
                try:
                    body = json.loads(await request.body())
                except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                    raise BadRequest(f"the body is not JSON: {exc}") from None
                if not isinstance(body, dict):
                    raise BadRequest("the body must be a JSON object with points, expression, checkpoint")
                unknown = sorted(set(body) - {"points", "expression", "checkpoint"})
                if unknown:
                    raise BadRequest(f"unknown field(s) {unknown}; known: points, expression, checkpoint")
                points = json.dumps(body.get("points")).encode() if "points" in body else b""
                expression, checkpoint = body.get("expression"), body.get("checkpoint")
            else:
                raise BadRequest("send multipart/form-data (points as .npy) or JSON", status=415)
            if not points:
                raise BadRequest("the field 'points' is missing")
            if not isinstance(expression, str) or not expression.strip():
                raise BadRequest("expression must be a non-empty string")
            if len(expression) > MAX_EXPRESSION_CHARS:
                raise BadRequest(f"expression is {len(expression)} characters: at most {MAX_EXPRESSION_CHARS}")
            path = checkpoint_path(self.config.data_dir, self.store, checkpoint)
            try:
                xyz, rgb = decode_points(points)
            except ValueError as exc:
                raise BadRequest(str(exc)) from None
            import asyncio

            predictor = self.predictor(path)
            try:
                mask = await asyncio.to_thread(predictor.predict, xyz, rgb, expression)
            except ValueError as exc:
                raise BadRequest(str(exc)) from None
            selected = np.flatnonzero(mask)
            return {"checkpoint": checkpoint, "points": int(xyz.shape[0]), "selected": int(selected.size),
                    "indices": selected.tolist()}
