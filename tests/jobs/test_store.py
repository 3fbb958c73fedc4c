"""The job store: claims are exclusive, leases recover lost jobs, cancel and paging behave."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from resem3d.jobs.store import (CANCELLED, FAILED, QUEUED, RUNNING, SUCCEEDED, JobConflict, JobNotFound, JobStore,
                                sqlite_url)


@pytest.fixture
def store(tmp_path):
    s = JobStore(sqlite_url(tmp_path))
    yield s
    s.close()


def claim_race(store_factory, n_jobs: int = 30, n_workers: int = 4) -> dict[str, list[str]]:
    """Several workers (own connections) claim until the queue is empty; returns worker -> job ids."""
    seed = store_factory()
    ids = [seed.submit("svc", {"i": i}).id for i in range(n_jobs)]
    claimed: dict[str, list[str]] = {f"w{k}": [] for k in range(n_workers)}
    barrier = threading.Barrier(n_workers)

    def work(name: str) -> None:
        own = store_factory()
        barrier.wait()
        while (job := own.claim("svc", name)) is not None:
            claimed[name].append(job.id)
        own.close()

    threads = [threading.Thread(target=work, args=(name,)) for name in claimed]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    everything = [j for js in claimed.values() for j in js]
    assert sorted(everything) == sorted(ids), "every job claimed exactly once"
    assert all(seed.get(i).status == RUNNING and seed.get(i).attempts == 1 for i in ids)
    seed.close()
    return claimed


def test_claims_are_exclusive_sqlite(tmp_path):
    claim_race(lambda: JobStore(sqlite_url(tmp_path)))


def test_submit_get_list_paging_and_filter(store):
    jobs = [store.submit("svc", {"n": i}) for i in range(5)]
    store.submit("other", {})
    assert store.get(jobs[0].id).params == {"n": 0}
    page, total = store.list("svc", offset=0, limit=2)
    assert total == 5 and len(page) == 2
    assert page[0].id == jobs[-1].id  # newest first
    rest, _ = store.list("svc", offset=2, limit=10)
    assert len(rest) == 3 and not {j.id for j in page} & {j.id for j in rest}
    store.claim("svc", "w")
    running, n_running = store.list("svc", status=RUNNING)
    assert n_running == 1 and running[0].id == jobs[0].id  # the oldest is claimed first
    assert store.counts("svc") == {QUEUED: 4, RUNNING: 1, SUCCEEDED: 0, FAILED: 0, CANCELLED: 0}
    with pytest.raises(JobNotFound):
        store.get("nope")


def test_report_and_events(store):
    job = store.submit("svc", {})
    store.claim("svc", "w")
    store.report(job.id, stage="cem", progress=0.25, data={"energy": 1.5})
    store.report(job.id, progress=2.0)  # clamped
    store.report(job.id, stage="cem", progress=0.5, data={"energy": 0.7})
    got = store.get(job.id)
    assert got.stage == "cem" and got.progress == 0.5
    events = store.events(job.id)
    assert [e.data["energy"] for e in events] == [1.5, 0.7]
    assert store.events(job.id, after=events[0].seq)[0].data == {"energy": 0.7}
    store.report(job.id, data={"energy": float("nan"), "n": np.int64(3), "xs": [np.float32(0.5), float("inf")]})
    assert store.events(job.id)[-1].data == {"energy": None, "n": 3, "xs": [0.5, None]}  # strict JSON, no NaN


def test_finish_only_by_the_owner(store):
    job = store.submit("svc", {})
    store.claim("svc", "w1")
    assert not store.finish(job.id, SUCCEEDED, result={}, worker="w2")
    assert store.finish(job.id, SUCCEEDED, result={"x": 1}, worker="w1")
    assert store.get(job.id).result == {"x": 1} and store.get(job.id).progress == 1.0
    assert not store.finish(job.id, FAILED, error="late")


def test_cancel_queued_running_finished(store):
    queued = store.submit("svc", {})
    assert store.cancel(queued.id).status == CANCELLED
    running = store.submit("svc", {})
    store.claim("svc", "w")
    job = store.cancel(running.id)
    assert job.status == RUNNING and job.cancel_requested and store.cancel_requested(running.id)
    store.finish(running.id, SUCCEEDED, result={})
    with pytest.raises(JobConflict):
        store.cancel(running.id)


def test_recover_requeues_then_fails(store):
    job = store.submit("svc", {})
    store.claim("svc", "host/svc#1")
    assert store.recover("svc", lease_s=60, max_attempts=2) == []  # heartbeat is fresh
    # A restart under the same name takes its jobs back at once.
    assert store.recover("svc", lease_s=60, max_attempts=2, own_worker_prefix="host/svc#") == [(job.id, "requeued")]
    again = store.get(job.id)
    assert again.status == QUEUED and "re-queued" in again.message
    store.claim("svc", "other#2")
    time.sleep(0.05)
    assert store.recover("svc", lease_s=0.01, max_attempts=2) == [(job.id, "failed")]
    failed = store.get(job.id)
    assert failed.status == FAILED and "gave up after 2 attempt(s)" in failed.error and "other#2" in failed.error


def test_requeue_does_not_count_the_run(store):
    job = store.submit("svc", {})
    store.claim("svc", "w")
    assert store.requeue(job.id, "w", "stopping")
    assert store.get(job.id).attempts == 0 and store.get(job.id).status == QUEUED
