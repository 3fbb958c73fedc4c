"""A job service: the HTTP API (uvicorn in a thread), a worker, and progress on Zenoh.

A subclass names its service, its handler and its submission parser:

    class Reconstruction(JobService):
        name = "reconstruction"
        Config = ReconstructionConfig         # a JobServiceConfig with its own port and data folder
        handler = "resem3d.reconstruction.jobs:run_job"
        def parse_submission(self, request) -> Submission: ...

Every change of a job (stage, progress, the end) is published as a JobProgress
on ``resem3d/jobs/<service>/<id>``, with the numeric values of its latest
event as metrics (the CEM energy, an epoch's loss and mIoU).

Scaling out: several hosts run the same service against one PostgreSQL
database (``database_url``); each claims jobs atomically. ``http = false`` runs
a worker only, ``worker = false`` an API only. Jobs' folders (inputs and
artifacts) live under ``data_dir``, which hosts then share (a network mount).
"""

from __future__ import annotations

import abc
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from resem3d import config as cfg
from resem3d.proto import common_pb2, jobs_pb2, keys
from resem3d.runtime import Service

from .api import Submission, create_app
from .store import FINISHED, Job, JobStore, sqlite_url
from .worker import JobRunner, RunnerOptions

log = logging.getLogger("resem3d.jobs")


@dataclass(kw_only=True)
class JobServiceConfig:
    host: str = "127.0.0.1"           # loopback by default; 0.0.0.0 in a container
    port: int = 8100
    data_dir: Path = Path("data/jobs")
    database_url: str = ""            # "" = SQLite in data_dir; e.g. postgresql+psycopg://user@host:5432/db
    max_upload_mb: float = 64.0       # a bigger request body gets a 413
    concurrency: int = 1              # jobs this worker runs at once
    worker_name: str = ""             # "" = <host>/<service>; give each worker sharing a database its own
    lease_s: float = 10.0             # a running job without a heartbeat for this long is taken back
    max_attempts: int = 2             # runs of a job before a lost worker fails it
    job_nice: int = 10                # a job's process runs this much nicer than the API (0-19)
    job_idle: bool = True             # and in Linux's SCHED_IDLE class: only on CPU time no one else wants
    http: bool = True                 # serve the API
    worker: bool = True               # run jobs

    def __post_init__(self) -> None:
        s = type(self).__name__.removesuffix("Config").lower() or "jobs"
        cfg.check(bool(self.host), s, "host", self.host, "an address such as 127.0.0.1")
        cfg.check(0 < self.port < 65536, s, "port", self.port, "a TCP port 1-65535")
        cfg.check(math.isfinite(self.max_upload_mb) and 0 < self.max_upload_mb <= 4096, s, "max_upload_mb",
                  self.max_upload_mb, "a size in MB in (0, 4096]")
        cfg.check(1 <= self.concurrency <= 64, s, "concurrency", self.concurrency, "an integer 1-64")
        cfg.check(math.isfinite(self.lease_s) and self.lease_s >= 2, s, "lease_s", self.lease_s, "seconds >= 2")
        cfg.check(1 <= self.max_attempts <= 10, s, "max_attempts", self.max_attempts, "an integer 1-10")
        cfg.check(isinstance(self.job_nice, int) and 0 <= self.job_nice <= 19, s, "job_nice", self.job_nice,
                  "an integer 0-19")
        cfg.check(isinstance(self.job_idle, bool), s, "job_idle", self.job_idle, "true or false")
        cfg.check(self.database_url == "" or self.database_url.startswith(("sqlite", "postgresql")), s,
                  "database_url", self.database_url, "'' (SQLite in data_dir), sqlite:///... or postgresql+psycopg://...")
        cfg.check(self.http or self.worker, s, "http/worker", (self.http, self.worker),
                  "at least one of http and worker on")

    @property
    def store_url(self) -> str:
        return self.database_url or sqlite_url(self.data_dir)


def progress_message(job: Job, metrics: dict[str, float] | None = None) -> jobs_pb2.JobProgress:
    return jobs_pb2.JobProgress(
        header=common_pb2.Header(wall_time_ns=time.time_ns()), service=job.service, job_id=job.id,
        status=job.status, stage=job.stage, progress=job.progress, message=job.message or "",
        error=job.error or "", attempts=job.attempts, metrics=metrics or {})


class JobService(Service, metaclass=abc.ABCMeta):
    Config: ClassVar[type] = JobServiceConfig
    handler: ClassVar[str]
    description: ClassVar[str] = ""
    submit_body: ClassVar[dict | None] = None   # the OpenAPI requestBody of POST /v1/jobs

    @abc.abstractmethod
    async def parse_submission(self, request) -> Submission:
        """Turn a POST /v1/jobs request into a Submission; raise ValueError/BadRequest on bad input."""

    def extra_routes(self, app) -> None:
        """Add the service's own routes (e.g. POST /v1/predict)."""

    def health_extra(self) -> dict:
        return {"worker": bool(self.runner and self.runner.alive),
                "running": self.runner.running() if self.runner else []}

    def __init__(self, config, bus) -> None:
        super().__init__(config, bus)
        config.data_dir.mkdir(parents=True, exist_ok=True)
        self.store = JobStore(config.store_url)
        self._last_event: dict[str, int] = {}
        self.runner: JobRunner | None = None
        self.server = None

    def build_app(self):
        """The FastAPI app of this service over its store (start() serves it; tests call it directly)."""
        conf = self.config
        app = create_app(service=self.name, store=self.store, data_dir=conf.data_dir,
                         parse_submission=self.parse_submission, max_upload_bytes=int(conf.max_upload_mb * 2**20),
                         description=self.description, health=self.health_extra,
                         submit_body=self.submit_body)
        self.extra_routes(app)
        return app

    def start(self) -> None:
        import uvicorn

        conf = self.config
        if conf.worker:
            self.runner = JobRunner(
                self.store, self.name, self.handler, conf.data_dir, worker_name=conf.worker_name or None,
                options=RunnerOptions(concurrency=conf.concurrency, lease_s=conf.lease_s,
                                      max_attempts=conf.max_attempts, job_nice=conf.job_nice,
                                      job_idle=conf.job_idle),
                on_update=self.publish)
        if conf.http:
            self.app = self.build_app()
            self.server = uvicorn.Server(uvicorn.Config(self.app, host=conf.host, port=conf.port,
                                                        log_level="warning", access_log=False))
            self._http_thread = threading.Thread(target=self._serve, name=f"{self.name}-http", daemon=True)
            self._http_thread.start()
            deadline = time.monotonic() + 10
            while not self.server.started and self._http_thread.is_alive() and time.monotonic() < deadline:
                time.sleep(0.05)
            if not self.server.started:
                self.store.close()
                raise cfg.ConfigError(f"[{self.name}] cannot serve HTTP on {conf.host}:{conf.port} "
                                      "(is the port taken?)")
            log.info("serving http://%s:%d (docs at /docs)", conf.host, conf.port)
        if self.runner is not None:
            self.runner.start()

    def _serve(self) -> None:
        try:
            self.server.run()
        except SystemExit:  # uvicorn exits when it cannot bind; start() reports it
            pass

    def publish(self, job: Job) -> None:
        metrics: dict[str, float] = {}
        for event in self.store.events(job.id, after=self._last_event.get(job.id, 0)):
            self._last_event[job.id] = event.seq
            metrics.update({k: float(v) for k, v in event.data.items()
                            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)})
        self.bus.put(keys.job(self.name, job.id), progress_message(job, metrics))
        if job.status in FINISHED:
            self._last_event.pop(job.id, None)

    def tick(self) -> float | None:
        if self.server is not None and not self._http_thread.is_alive():
            raise RuntimeError("the HTTP server stopped")
        return 1.0

    def stop(self) -> None:
        if self.server is not None:
            self.server.should_exit = True
        if self.runner is not None:
            self.runner.stop(timeout=1.0)
        if self.server is not None:
            self._http_thread.join(1.0)
        self.store.close()

    def counters(self) -> dict[str, float]:
        out = super().counters()
        try:
            out.update({f"jobs_{k}": float(v) for k, v in self.store.counts(self.name).items()})
        except Exception:  # the database is down: health still answers
            pass
        return out
