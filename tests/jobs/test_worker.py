"""Workers run each job in its own process: results, failures, crashes, cancel, restarts."""

from __future__ import annotations

import time

import pytest

from resem3d.jobs.store import CANCELLED, FAILED, QUEUED, RUNNING, SUCCEEDED, JobStore, sqlite_url
from resem3d.jobs.worker import JobRunner, RunnerOptions


def wait_for(store, job_id, statuses, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = store.get(job_id)
        if job.status in statuses:
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still {store.get(job_id).status} after {timeout} s")


@pytest.fixture
def store(tmp_path):
    s = JobStore(sqlite_url(tmp_path))
    yield s
    s.close()


def runner_for(store, tmp_path, handler, **opts):
    updates = []
    runner = JobRunner(store, "svc", f"jobs_handlers:{handler}", tmp_path, worker_name="test/svc",
                       options=RunnerOptions(poll_s=0.1, **opts), on_update=updates.append)
    return runner, updates


def test_job_runs_in_its_own_process_and_reports(store, tmp_path):
    runner, updates = runner_for(store, tmp_path, "echo")
    job = store.submit("svc", {"text": "hello"})
    runner.start()
    try:
        done = wait_for(store, job.id, {SUCCEEDED, FAILED})
        deadline = time.monotonic() + 10
        while not (updates and updates[-1].status == SUCCEEDED) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        runner.stop()
    assert done.status == SUCCEEDED, done.error
    assert done.result["echo"] == {"text": "hello"} and done.result["attempt"] == 1
    assert (tmp_path / "jobs" / job.id / "artifacts" / "out.txt").read_text() == "hello"
    assert [e.data["value"] for e in store.events(job.id) if "value" in e.data] == [0.0, 1.0, 2.0]
    assert updates and updates[-1].status == SUCCEEDED  # the publisher saw the end


def test_bad_input_and_crash_fail_only_the_job(store, tmp_path):
    runner, _ = runner_for(store, tmp_path, "bad")
    bad = store.submit("svc", {})
    runner.start()
    try:
        failed = wait_for(store, bad.id, {SUCCEEDED, FAILED})
    finally:
        runner.stop()
    assert failed.status == FAILED and failed.error == "the input has no depth"

    runner, _ = runner_for(store, tmp_path, "crash")
    crash = store.submit("svc", {})
    runner.start()
    try:
        died = wait_for(store, crash.id, {SUCCEEDED, FAILED})
        assert runner.alive and runner._thread.is_alive()  # the worker goes on
    finally:
        runner.stop()
    assert died.status == FAILED and "exit code 3" in died.error


def test_cancel_a_running_job(store, tmp_path):
    runner, _ = runner_for(store, tmp_path, "slow")
    job = store.submit("svc", {"seconds": 30})
    runner.start()
    try:
        wait_for(store, job.id, {RUNNING})
        time.sleep(0.5)
        store.cancel(job.id)
        done = wait_for(store, job.id, {CANCELLED, SUCCEEDED, FAILED}, timeout=10)
    finally:
        runner.stop()
    assert done.status == CANCELLED


def test_cancel_a_job_that_ignores_it(store, tmp_path):
    runner, _ = runner_for(store, tmp_path, "ignores_cancel", cancel_grace_s=0.5)
    job = store.submit("svc", {})
    runner.start()
    try:
        wait_for(store, job.id, {RUNNING})
        time.sleep(1.0)
        store.cancel(job.id)
        done = wait_for(store, job.id, {CANCELLED, FAILED}, timeout=10)
    finally:
        runner.stop()
    assert done.status == CANCELLED


def test_stop_and_restart_loses_nothing(store, tmp_path):
    runner, _ = runner_for(store, tmp_path, "slow")
    running = store.submit("svc", {"seconds": 2.0})
    waiting = store.submit("svc", {"seconds": 0.2})
    runner.start()
    wait_for(store, running.id, {RUNNING})
    deadline = time.monotonic() + 20
    while not store.events(running.id) and time.monotonic() < deadline:  # the handler has begun
        time.sleep(0.05)
    runner.stop()
    assert store.get(running.id).status == QUEUED and store.get(waiting.id).status == QUEUED
    again, _ = runner_for(store, tmp_path, "slow")
    again.start()
    try:
        first = wait_for(store, running.id, {SUCCEEDED, FAILED}, timeout=40)
        second = wait_for(store, waiting.id, {SUCCEEDED, FAILED}, timeout=40)
    finally:
        again.stop()
    assert first.status == SUCCEEDED and first.result["starts"] == 2  # re-run after the interruption
    assert second.status == SUCCEEDED


@pytest.mark.parametrize("idle", [True, False])
def test_a_job_runs_nicer_than_the_service(store, tmp_path, idle):
    """The API and the real-time loop keep the CPU while a job saturates the cores: the job's
    process is reniced and, by default, in the SCHED_IDLE class, and so is a pool it spawns."""
    import os

    runner, _ = runner_for(store, tmp_path, "niceness", job_nice=7, job_idle=idle)
    job = store.submit("svc", {"parent_nice": os.nice(0)})
    runner.start()
    try:
        done = wait_for(store, job.id, {SUCCEEDED, FAILED})
    finally:
        runner.stop()
    assert done.status == SUCCEEDED, done.error
    assert done.result["nice"] == min(19, done.result["parent_nice"] + 7)
    policy = os.SCHED_IDLE if idle else os.sched_getscheduler(0)
    assert done.result["policy"] == policy and done.result["pool_policy"] == policy


def test_the_job_priority_is_on_by_default_and_checked():
    from resem3d.jobs.service import JobServiceConfig

    assert RunnerOptions().job_idle and JobServiceConfig().job_idle
    with pytest.raises(Exception, match="job_idle"):
        JobServiceConfig(job_idle="yes")
