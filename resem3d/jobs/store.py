"""The job store: jobs and their progress events in one SQL database (SQLAlchemy).

SQLite in the service's data folder is the embedded default; a PostgreSQL URL
(``postgresql+psycopg://user@host:port/db``) lets several workers on several
hosts share one queue. Nothing here is engine-specific:

- **Claiming is a compare-and-set.** A worker picks the oldest queued job and
  runs ``UPDATE jobs SET status='running', worker=... WHERE id=:id AND
  status='queued'``; only the worker whose update changed a row owns the job.
  Both engines execute one UPDATE atomically, so two workers never run the
  same job (tests/jobs race several claimers against one database).
- **Leases.** A running job's owner renews ``heartbeat_at``. A job whose
  heartbeat is older than the lease (its worker died or its host vanished) is
  re-queued, up to ``max_attempts`` runs in all, then failed with the reason.
  A worker that restarts under the same name takes back its own running jobs
  at once, without waiting for the lease to run out.
- **Cancelling** a queued job ends it at once; a running one gets
  ``cancel_requested``, which its worker acts on.

Times are Unix seconds (float) in the database and ISO 8601 (UTC) in the API.
"""

from __future__ import annotations

import json
import math
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from sqlalchemy import (Boolean, Column, Float, Integer, MetaData, String, Table, Text, bindparam, create_engine,
                        event, func, insert, select, update)
from sqlalchemy.engine import Engine

QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED = "queued", "running", "succeeded", "failed", "cancelled"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED)
FINISHED = (SUCCEEDED, FAILED, CANCELLED)

metadata = MetaData()
jobs_table = Table(
    "jobs", metadata,
    Column("id", String(40), primary_key=True),
    Column("service", String(40), nullable=False, index=True),
    Column("kind", String(40), nullable=False, default="job"),
    Column("status", String(16), nullable=False, index=True),
    Column("stage", String(64), nullable=False, default=""),
    Column("progress", Float, nullable=False, default=0.0),
    Column("message", Text, nullable=False, default=""),
    Column("params", Text, nullable=False, default="{}"),
    Column("result", Text, nullable=True),
    Column("error", Text, nullable=True),
    Column("created_at", Float, nullable=False, index=True),
    Column("started_at", Float, nullable=True),
    Column("finished_at", Float, nullable=True),
    Column("updated_at", Float, nullable=False),
    Column("heartbeat_at", Float, nullable=True),
    Column("worker", String(200), nullable=True),
    Column("attempts", Integer, nullable=False, default=0),
    Column("cancel_requested", Boolean, nullable=False, default=False),
)
events_table = Table(
    "job_events", metadata,
    Column("seq", Integer, primary_key=True, autoincrement=True),
    Column("job_id", String(40), nullable=False, index=True),
    Column("t", Float, nullable=False),
    Column("stage", String(64), nullable=False, default=""),
    Column("progress", Float, nullable=False, default=0.0),
    Column("data", Text, nullable=False, default="{}"),
)


@dataclass(frozen=True)
class Job:
    id: str
    service: str
    kind: str
    status: str
    stage: str
    progress: float
    message: str
    params: dict
    result: dict | None
    error: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None
    updated_at: float
    heartbeat_at: float | None
    worker: str | None
    attempts: int
    cancel_requested: bool

    @property
    def finished(self) -> bool:
        return self.status in FINISHED

    @classmethod
    def from_row(cls, row) -> "Job":
        return cls.from_mapping(row._mapping)

    @classmethod
    def from_mapping(cls, m) -> "Job":
        return cls(id=m["id"], service=m["service"], kind=m["kind"], status=m["status"], stage=m["stage"],
                   progress=float(m["progress"]), message=m["message"], params=json.loads(m["params"] or "{}"),
                   result=json.loads(m["result"]) if m["result"] else None, error=m["error"],
                   created_at=m["created_at"], started_at=m["started_at"], finished_at=m["finished_at"],
                   updated_at=m["updated_at"], heartbeat_at=m["heartbeat_at"], worker=m["worker"],
                   attempts=int(m["attempts"]), cancel_requested=bool(m["cancel_requested"]))


@dataclass(frozen=True)
class Event:
    seq: int
    job_id: str
    t: float
    stage: str
    progress: float
    data: dict


# The status hot path's statement, built once: building a select per request cost
# about a quarter of a status request's server time (measured with cProfile).
_GET_JOB = select(jobs_table).where(jobs_table.c.id == bindparam("job_id"))


class JobNotFound(KeyError):
    pass


class JobConflict(RuntimeError):
    """The job is in a state that does not allow the operation (e.g. cancelling a finished job)."""


def sqlite_url(folder: str | Path) -> str:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{(folder / 'jobs.sqlite3').resolve()}"


def _engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record) -> None:
            cur = dbapi_conn.cursor()
            # WAL: readers (status requests) never wait for the writer (progress updates).
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20)


def _json(value: Any) -> str:
    """Strict JSON; a non-finite number (a NaN metric) becomes null rather than failing the job."""
    return json.dumps(_finite(value), allow_nan=False, default=_json_default)


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if type(value).__module__ == "numpy" and hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        return _finite(value.item())
    return value


def _json_default(value: Any):
    try:
        import numpy as np

        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, np.ndarray):
            return value.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class JobStore:
    def __init__(self, url: str) -> None:
        self.url = url
        self.engine = _engine(url)
        metadata.create_all(self.engine)
        # The status read, compiled once for this database's driver (qmark for SQLite,
        # pyformat for psycopg) and run on the driver's cursor: SQLAlchemy's statement
        # execution and result objects were ~60% of its time (0.34 of 0.5 ms, measured).
        compiled = _GET_JOB.compile(dialect=self.engine.dialect)
        self._get_sql = str(compiled)
        self._get_positional = bool(compiled.positional)
        self._columns = [c.name for c in jobs_table.columns]

    def close(self) -> None:
        self.engine.dispose()

    # -- creating and reading ---------------------------------------------------------
    @staticmethod
    def new_id() -> str:
        return uuid.uuid4().hex

    def submit(self, service: str, params: dict, *, kind: str = "job", job_id: str | None = None) -> Job:
        now = time.time()
        job_id = job_id or self.new_id()
        with self.engine.begin() as conn:
            conn.execute(insert(jobs_table).values(
                id=job_id, service=service, kind=kind, status=QUEUED, stage="queued", progress=0.0, message="",
                params=_json(params), created_at=now, updated_at=now, attempts=0, cancel_requested=False))
        return self.get(job_id)

    def get(self, job_id: str) -> Job:
        raw = self.engine.raw_connection()
        try:
            cursor = raw.cursor()
            cursor.execute(self._get_sql, (job_id,) if self._get_positional else {"job_id": job_id})
            row = cursor.fetchone()
            cursor.close()
            raw.commit()   # ends the read transaction (PostgreSQL) before the connection goes back
        finally:
            raw.close()
        if row is None:
            raise JobNotFound(job_id)
        return Job.from_mapping(dict(zip(self._columns, row)))

    def list(self, service: str | None = None, *, status: str | None = None, offset: int = 0,
             limit: int = 50) -> tuple[list[Job], int]:
        query = select(jobs_table)
        count = select(func.count()).select_from(jobs_table)
        if service:
            query = query.where(jobs_table.c.service == service)
            count = count.where(jobs_table.c.service == service)
        if status:
            query = query.where(jobs_table.c.status == status)
            count = count.where(jobs_table.c.status == status)
        query = query.order_by(jobs_table.c.created_at.desc(), jobs_table.c.id).offset(offset).limit(limit)
        with self.engine.connect() as conn:
            rows = conn.execute(query).all()
            total = int(conn.execute(count).scalar_one())
        return [Job.from_row(r) for r in rows], total

    def counts(self, service: str | None = None) -> dict[str, int]:
        query = select(jobs_table.c.status, func.count()).group_by(jobs_table.c.status)
        if service:
            query = query.where(jobs_table.c.service == service)
        with self.engine.connect() as conn:
            found = {status: int(n) for status, n in conn.execute(query).all()}
        return {s: found.get(s, 0) for s in STATUSES}

    def events(self, job_id: str, *, after: int = 0, limit: int = 1000) -> list[Event]:
        query = (select(events_table).where(events_table.c.job_id == job_id, events_table.c.seq > after)
                 .order_by(events_table.c.seq).limit(limit))
        with self.engine.connect() as conn:
            rows = conn.execute(query).all()
        out = []
        for row in rows:
            m = row._mapping
            out.append(Event(seq=m["seq"], job_id=m["job_id"], t=m["t"], stage=m["stage"], progress=m["progress"],
                             data=json.loads(m["data"] or "{}")))
        return out

    # -- the worker's side ------------------------------------------------------------
    def claim(self, service: str, worker: str, *, kinds: Iterable[str] | None = None) -> Job | None:
        """Take the oldest queued job of `service`; None when there is none (or others took them)."""
        query = (select(jobs_table.c.id).where(jobs_table.c.service == service, jobs_table.c.status == QUEUED)
                 .order_by(jobs_table.c.created_at, jobs_table.c.id).limit(8))
        if kinds is not None:
            query = query.where(jobs_table.c.kind.in_(list(kinds)))
        with self.engine.connect() as conn:
            candidates = [r[0] for r in conn.execute(query).all()]
        for job_id in candidates:
            now = time.time()
            with self.engine.begin() as conn:
                changed = conn.execute(
                    update(jobs_table)
                    .where(jobs_table.c.id == job_id, jobs_table.c.status == QUEUED)
                    .values(status=RUNNING, worker=worker, started_at=now, heartbeat_at=now, updated_at=now,
                            attempts=jobs_table.c.attempts + 1, stage="starting", message="")).rowcount
            if changed == 1:
                return self.get(job_id)
        return None

    def heartbeat(self, job_id: str, worker: str) -> bool:
        """Renew the lease; False when the job is no longer this worker's running job."""
        with self.engine.begin() as conn:
            changed = conn.execute(
                update(jobs_table)
                .where(jobs_table.c.id == job_id, jobs_table.c.worker == worker, jobs_table.c.status == RUNNING)
                .values(heartbeat_at=time.time())).rowcount
        return changed == 1

    def report(self, job_id: str, *, stage: str | None = None, progress: float | None = None,
               message: str | None = None, data: dict | None = None) -> None:
        """Record progress of a running job (and an event when `data` or a stage is given)."""
        now = time.time()
        values: dict[str, Any] = {"updated_at": now}
        if stage is not None:
            values["stage"] = stage[:64]
        if progress is not None:
            values["progress"] = float(min(1.0, max(0.0, progress)))
        if message is not None:
            values["message"] = message
        with self.engine.begin() as conn:
            conn.execute(update(jobs_table).where(jobs_table.c.id == job_id, jobs_table.c.status == RUNNING)
                         .values(**values))
            if data is not None or stage is not None:
                conn.execute(insert(events_table).values(
                    job_id=job_id, t=now, stage=(stage or "")[:64], progress=values.get("progress", 0.0),
                    data=_json(data or {})))

    def finish(self, job_id: str, status: str, *, result: dict | None = None, error: str | None = None,
               worker: str | None = None) -> bool:
        """End a running job; False if it was not running (or not this worker's)."""
        assert status in FINISHED, status
        now = time.time()
        values: dict[str, Any] = {"status": status, "finished_at": now, "updated_at": now, "error": error}
        if status == SUCCEEDED:
            values.update(progress=1.0, stage="done")
        if result is not None:
            values["result"] = _json(result)
        cond = [jobs_table.c.id == job_id, jobs_table.c.status == RUNNING]
        if worker is not None:
            cond.append(jobs_table.c.worker == worker)
        with self.engine.begin() as conn:
            changed = conn.execute(update(jobs_table).where(*cond).values(**values)).rowcount
        return changed == 1

    def requeue(self, job_id: str, worker: str, reason: str) -> bool:
        """Put a running job of `worker` back in the queue without counting the interrupted run."""
        with self.engine.begin() as conn:
            changed = conn.execute(
                update(jobs_table)
                .where(jobs_table.c.id == job_id, jobs_table.c.status == RUNNING, jobs_table.c.worker == worker)
                .values(status=QUEUED, worker=None, heartbeat_at=None, updated_at=time.time(), stage="queued",
                        message=f"re-queued: {reason}", attempts=jobs_table.c.attempts - 1)).rowcount
        return changed == 1

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued job at once, or ask the worker of a running one to stop."""
        now = time.time()
        with self.engine.begin() as conn:
            done = conn.execute(update(jobs_table).where(jobs_table.c.id == job_id, jobs_table.c.status == QUEUED)
                                .values(status=CANCELLED, finished_at=now, updated_at=now, stage="cancelled",
                                        error="cancelled before it started")).rowcount
            if not done:
                conn.execute(update(jobs_table).where(jobs_table.c.id == job_id, jobs_table.c.status == RUNNING)
                             .values(cancel_requested=True, updated_at=now))
        job = self.get(job_id)
        if job.status in (SUCCEEDED, FAILED):
            raise JobConflict(f"job {job_id} already {job.status}; nothing to cancel")
        return job

    def cancel_requested(self, job_id: str) -> bool:
        with self.engine.connect() as conn:
            row = conn.execute(select(jobs_table.c.cancel_requested, jobs_table.c.status)
                               .where(jobs_table.c.id == job_id)).first()
        return row is None or bool(row[0]) or row[1] != RUNNING

    def recover(self, service: str, *, lease_s: float, max_attempts: int, own_worker_prefix: str | None = None
                ) -> list[tuple[str, str]]:
        """Re-queue (or fail, after `max_attempts` runs) running jobs whose worker is gone.

        Gone = heartbeat older than `lease_s`, or the job belongs to an earlier
        incarnation of this worker (its name starts with `own_worker_prefix`).
        Returns [(job id, "requeued" | "failed")].
        """
        now = time.time()
        cond = jobs_table.c.heartbeat_at < now - lease_s
        if own_worker_prefix:
            cond = cond | jobs_table.c.worker.startswith(own_worker_prefix)
        with self.engine.connect() as conn:
            rows = conn.execute(select(jobs_table.c.id, jobs_table.c.attempts, jobs_table.c.worker,
                                       jobs_table.c.heartbeat_at)
                                .where(jobs_table.c.service == service, jobs_table.c.status == RUNNING, cond)).all()
        out = []
        for job_id, attempts, worker, beat in rows:
            seen = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(beat or now))
            reason = f"its worker {worker} stopped (last heartbeat {seen})"
            base = update(jobs_table).where(jobs_table.c.id == job_id, jobs_table.c.status == RUNNING,
                                            jobs_table.c.worker == worker)
            if attempts < max_attempts:
                values = dict(status=QUEUED, worker=None, heartbeat_at=None, updated_at=now, stage="queued",
                              message=f"re-queued: {reason}")
                verdict = "requeued"
            else:
                values = dict(status=FAILED, finished_at=now, updated_at=now,
                              error=f"{reason}; gave up after {attempts} attempt(s)")
                verdict = "failed"
            with self.engine.begin() as conn:
                if conn.execute(base.values(**values)).rowcount == 1:
                    out.append((job_id, verdict))
        return out
