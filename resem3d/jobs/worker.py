"""Workers: claim jobs from the store and run each in a process of its own.

    runner = JobRunner(store, "reconstruction", "resem3d.reconstruction.jobs:run_job", data_dir)
    runner.start()          # a thread: claim, spawn, heartbeat, cancel, recover
    ...
    runner.stop()

A job handler is a plain function ``handler(params: dict, ctx: JobContext) -> dict``
named by its import path (so that a freshly spawned process can import it). It
reports with ``ctx.progress(stage, fraction, **data)``; when the job is cancelled
that call raises `JobCancelled`, which the handler lets through. Its return value
is the job's result; a ValueError (bad parameters or input) fails the job with its
message; any other exception fails it with the exception's type and message, and
the traceback goes to the job's ``job.log``.

Why a process per job: a job is CPU-heavy numpy/torch/PhysX work that would hold
the GIL of the HTTP server's process (status requests must stay fast while it
runs), cancelling must be able to stop it for sure (terminate the process), and
a job that crashes its interpreter fails only itself. The child dies with its
parent (PR_SET_PDEATHSIG), so after a kill -9 of the service no orphan keeps
running the job; the restarted service re-queues it (see `store.JobStore.recover`).
"""

from __future__ import annotations

import ctypes
import importlib
import logging
import multiprocessing
import os
import signal
import socket
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .store import CANCELLED, FAILED, QUEUED, RUNNING, SUCCEEDED, Job, JobStore

log = logging.getLogger("resem3d.jobs")


class JobCancelled(Exception):
    """Raised inside a job when it has been cancelled."""


def job_dir(data_dir: Path, job_id: str) -> Path:
    return Path(data_dir) / "jobs" / job_id


class JobContext:
    """What a running job sees: its folders, progress reporting and cancellation."""

    def __init__(self, store: JobStore, job: Job, folder: Path, worker: str) -> None:
        self.store = store
        self.job = job
        self.id = job.id
        self.params = job.params
        self.folder = folder
        self.inputs = folder / "inputs"
        self.artifacts = folder / "artifacts"
        self.artifacts.mkdir(parents=True, exist_ok=True)
        self.worker = worker
        self.log = logging.getLogger(f"resem3d.jobs.{job.service}")
        self._last_write = 0.0
        self._last_stage: str | None = None
        self._last_cancel_check = 0.0
        self._rerun = None

    def check_cancelled(self, *, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_cancel_check >= 0.5:
            self._last_cancel_check = now
            if self.store.cancel_requested(self.id):
                raise JobCancelled(self.id)

    def progress(self, stage: str, fraction: float | None = None, message: str | None = None, **data) -> None:
        """Record the stage and the fraction done (0-1); `data` (metrics) becomes an event.

        Plain progress is written at most 5 times a second; a new stage or any
        data is always written.
        """
        self.check_cancelled()
        now = time.monotonic()
        if data or stage != self._last_stage or now - self._last_write >= 0.2:
            self.store.report(self.id, stage=stage if stage != self._last_stage or data else None,
                              progress=fraction, message=message, data=data or None)
            self._last_write = now
            self._last_stage = stage

    def rerun(self):
        """A rerun recording for this job: streamed to $RESEM3D_RERUN_URL, else saved as artifacts/recording.rrd.

        None when rerun is turned off (RESEM3D_RERUN=0). Made once per job process.
        """
        if self._rerun is None and os.environ.get("RESEM3D_RERUN", "1") not in ("0", "false", "off"):
            import rerun as rr

            rid = os.environ.get("RESEM3D_RECORDING_ID") or f"{self.job.service}-{self.id}"
            stream = rr.RecordingStream("resem3d", recording_id=rid)
            url = os.environ.get("RESEM3D_RERUN_URL")
            if url:
                stream.connect_grpc(url)
            else:
                stream.save(str(self.artifacts / "recording.rrd"))
            self._rerun = stream
        return self._rerun


def resolve(path: str) -> Callable:
    module, sep, name = path.partition(":")
    if not sep:
        raise ValueError(f"handler {path!r} must be 'module:function'")
    return getattr(importlib.import_module(module), name)


def die_with_parent(parent: int | None = None) -> None:
    """Have the kernel SIGKILL this process when its parent dies (Linux PR_SET_PDEATHSIG).

    For a job's process and for the pools a job starts: none may outlive a killed service.
    """
    parent = os.getppid() if parent is None else parent
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the lease recovers such jobs
        return
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


def lower_priority(nice: int, idle: bool) -> None:
    """Make this process (and what it starts: threads, pools) a background job.

    `idle` puts it in Linux's SCHED_IDLE class: it runs only on CPU time that no normal task
    wants. Nice alone was not enough beside the real-time loop: with two jobs at nice 10 (or 19)
    the niced threads still took a quarter of the two cores, and the simulator's camera lost
    10-50 % of its rate, because a loop thread that wakes waits for the niced one's slice. The
    scheduler places a waking normal task on a CPU that runs only SCHED_IDLE work as on an idle
    one and preempts at once. Where the class is missing (not Linux), nice is what remains.
    """
    if nice:
        os.nice(nice)
    if idle and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError as exc:  # a container that forbids it: nice still holds
            logging.getLogger("resem3d.jobs").warning("SCHED_IDLE refused (%s): the job runs at nice %d", exc, nice)


def _child_main(url: str, job_id: str, handler: str, folder: str, worker: str, parent: int,
                nice: int = 0, idle: bool = False) -> None:
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the service, which stops us
    folder_p = Path(folder)
    folder_p.mkdir(parents=True, exist_ok=True)
    handler_log = logging.FileHandler(folder_p / "job.log")
    handler_log.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler_log]
    root.setLevel(logging.INFO)
    lower_priority(nice, idle)          # after the log is set up: a refusal is written to job.log
    store = JobStore(url)
    job = store.get(job_id)
    try:
        ctx = JobContext(store, job, folder_p, worker)
        result = resolve(handler)(dict(job.params), ctx)
        if ctx._rerun is not None:
            ctx._rerun.flush()
        store.finish(job_id, SUCCEEDED, result=result or {}, worker=worker)
    except JobCancelled:
        store.finish(job_id, CANCELLED, error="cancelled on request", worker=worker)
    except ValueError as exc:
        logging.getLogger("resem3d.jobs").info("job %s rejected: %s", job_id, exc)
        store.finish(job_id, FAILED, error=str(exc), worker=worker)
    except Exception as exc:  # the job fails, the service does not
        logging.getLogger("resem3d.jobs").error("job %s failed:\n%s", job_id, traceback.format_exc())
        store.finish(job_id, FAILED, error=f"{type(exc).__name__}: {exc}", worker=worker)
    finally:
        store.close()


@dataclass
class _Running:
    job: Job
    process: multiprocessing.Process
    cancel_at: float | None = None
    last_seen: float = 0.0


@dataclass(kw_only=True)
class RunnerOptions:
    concurrency: int = 1        # jobs run at once by this worker
    poll_s: float = 0.5         # how often the queue, heartbeats and cancel flags are looked at
    lease_s: float = 10.0       # a running job whose heartbeat is older than this is taken back
    max_attempts: int = 2       # runs of a job, in all, before a lost worker fails it
    cancel_grace_s: float = 3.0 # time a cancelled job gets to stop by itself before it is terminated
    kinds: tuple[str, ...] | None = None
    env: dict[str, str] = field(default_factory=dict)
    # A job runs this much nicer than the service (0-19, its pools inherit it), so the
    # API and the bus adapter keep the CPU they need while a job saturates the cores:
    # without it, 50 concurrent status requests waited behind the CEM's pool workers.
    job_nice: int = 10
    job_idle: bool = True       # and in the SCHED_IDLE class (see lower_priority)


class JobRunner:
    def __init__(self, store: JobStore, service: str, handler: str, data_dir: Path, *,
                 worker_name: str | None = None, options: RunnerOptions | None = None,
                 on_update: Callable[[Job], None] | None = None) -> None:
        self.store = store
        self.service = service
        self.handler = handler
        self.data_dir = Path(data_dir)
        self.options = options or RunnerOptions()
        name = worker_name or f"{socket.gethostname()}/{service}"
        self.worker_prefix = f"{name}#"
        self.worker = f"{self.worker_prefix}{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.on_update = on_update
        self._running: dict[str, _Running] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mp = multiprocessing.get_context("spawn")
        self.recovered: list[tuple[str, str]] = []
        self.alive = False

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        self.recovered = self.store.recover(self.service, lease_s=self.options.lease_s,
                                            max_attempts=self.options.max_attempts,
                                            own_worker_prefix=self.worker_prefix)
        for job_id, verdict in self.recovered:
            log.warning("job %s of an earlier worker was %s", job_id, verdict)
        self._thread = threading.Thread(target=self._loop, name=f"{self.service}-jobs", daemon=True)
        self._thread.start()
        self.alive = True

    def stop(self, timeout: float = 5.0) -> None:
        """Stop claiming; the jobs still running are terminated and go back to the queue."""
        self._stop.set()
        if self._thread:
            self._thread.join(timeout)
        for job_id, run in list(self._running.items()):
            if run.process.is_alive():
                run.process.terminate()
                run.process.join(2.0)
                if run.process.is_alive():
                    run.process.kill()
            self.store.requeue(job_id, self.worker, "the service stopped while it ran")
        self._running.clear()
        self.alive = False

    def running(self) -> list[str]:
        return list(self._running)

    # -- the loop --------------------------------------------------------------------
    def _loop(self) -> None:
        last_recover = time.monotonic()
        while not self._stop.is_set():
            try:
                self._tend()
                if time.monotonic() - last_recover > self.options.lease_s / 2:
                    last_recover = time.monotonic()
                    for job_id, verdict in self.store.recover(self.service, lease_s=self.options.lease_s,
                                                              max_attempts=self.options.max_attempts):
                        log.warning("job %s lost its worker and was %s", job_id, verdict)
                while len(self._running) < self.options.concurrency and not self._stop.is_set():
                    job = self.store.claim(self.service, self.worker, kinds=self.options.kinds)
                    if job is None:
                        break
                    self._spawn(job)
            except Exception:  # a database hiccup must not kill the worker
                log.exception("job loop error (retrying)")
            self._stop.wait(self.options.poll_s)

    def _spawn(self, job: Job) -> None:
        folder = job_dir(self.data_dir, job.id)
        env_backup = {k: os.environ.get(k) for k in self.options.env}
        os.environ.update(self.options.env)
        try:
            process = self._mp.Process(target=_child_main, name=f"job-{job.id[:8]}",
                                       args=(self.store.url, job.id, self.handler, str(folder), self.worker,
                                             os.getpid(), self.options.job_nice, self.options.job_idle))
            process.start()
        finally:
            for k, v in env_backup.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        log.info("job %s started (attempt %d, pid %s)", job.id, job.attempts, process.pid)
        self._running[job.id] = _Running(job=job, process=process)
        self._publish(job.id)

    def _publish(self, job_id: str) -> Job | None:
        try:
            job = self.store.get(job_id)
        except KeyError:
            return None
        run = self._running.get(job_id)
        if self.on_update and (run is None or job.updated_at != run.last_seen):
            try:
                self.on_update(job)
            except Exception:
                log.exception("progress publisher failed")
        if run is not None:
            run.last_seen = job.updated_at
        return job

    def _tend(self) -> None:
        now = time.monotonic()
        for job_id, run in list(self._running.items()):
            if not run.process.is_alive():
                run.process.join()
                code = run.process.exitcode
                job = self.store.get(job_id)
                if job.status == RUNNING:  # the process died without ending its job
                    if run.cancel_at is not None:
                        self.store.finish(job_id, CANCELLED, error="cancelled on request", worker=self.worker)
                    else:
                        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                        self.store.finish(job_id, FAILED, error=f"the job's process died ({how})",
                                          worker=self.worker)
                del self._running[job_id]
                self._publish(job_id)
                log.info("job %s ended: %s", job_id, self.store.get(job_id).status)
                continue
            if not self.store.heartbeat(job_id, self.worker):
                job = self.store.get(job_id)
                if job.status == RUNNING or job.status == QUEUED:
                    # Someone else owns it now (it was recovered away): stop our copy.
                    log.warning("job %s is no longer ours; stopping its process", job_id)
                    run.process.kill()
                continue  # it ended (its process is exiting): reaped on the next pass
            if run.cancel_at is None and self.store.cancel_requested(job_id):
                run.cancel_at = now
            if run.cancel_at is not None and now - run.cancel_at > self.options.cancel_grace_s:
                run.process.terminate()
            self._publish(job_id)
