"""The job store on a real PostgreSQL server: exclusive claims across workers, recovery, the API."""

from __future__ import annotations

import json
import time

from fastapi.testclient import TestClient
from sqlalchemy import text

from resem3d.jobs.api import create_app
from resem3d.jobs.store import FAILED, QUEUED, SUCCEEDED, JobStore, metadata
from resem3d.jobs.worker import JobRunner, RunnerOptions

from test_api import parse  # noqa: E402  (tests/jobs is on sys.path)
from test_store import claim_race  # noqa: E402


def fresh(url: str) -> JobStore:
    store = JobStore(url)
    with store.engine.begin() as conn:
        for table in reversed(metadata.sorted_tables):
            conn.execute(text(f"DELETE FROM {table.name}"))
    return store


def test_claims_are_exclusive_postgres(postgres_url):
    fresh(postgres_url).close()
    claimed = claim_race(lambda: JobStore(postgres_url), n_jobs=40, n_workers=4)
    assert sum(len(v) for v in claimed.values()) == 40


def test_two_workers_share_one_postgres_queue(postgres_url, tmp_path):
    store = fresh(postgres_url)
    ids = [store.submit("svc", {"text": str(i)}).id for i in range(4)]
    runners = [JobRunner(JobStore(postgres_url), "svc", "jobs_handlers:echo", tmp_path, worker_name=f"host{k}/svc",
                         options=RunnerOptions(poll_s=0.1)) for k in range(2)]
    for r in runners:
        r.start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(store.get(i).status != SUCCEEDED for i in ids):
            time.sleep(0.2)
    finally:
        for r in runners:
            r.stop()
    jobs = [store.get(i) for i in ids]
    assert all(j.status == SUCCEEDED and j.attempts == 1 for j in jobs)
    store.close()


def test_recovery_and_api_on_postgres(postgres_url, tmp_path):
    store = fresh(postgres_url)
    job = store.submit("svc", {})
    store.claim("svc", "gone-host/svc#1")
    time.sleep(0.05)
    assert store.recover("svc", lease_s=0.01, max_attempts=2) == [(job.id, "requeued")]
    assert store.get(job.id).status == QUEUED
    store.claim("svc", "gone-host/svc#2")
    time.sleep(0.05)
    assert store.recover("svc", lease_s=0.01, max_attempts=2) == [(job.id, "failed")]
    assert store.get(job.id).status == FAILED
    app = create_app(service="svc", store=store, data_dir=tmp_path, parse_submission=parse)
    with TestClient(app) as client:
        r = client.post("/v1/jobs", data={"params": json.dumps({"a": 1})})
        assert r.status_code == 202
        assert client.get(r.json()["status_url"]).json()["params"] == {"a": 1}
        assert client.get("/v1/jobs", params={"status": "failed"}).json()["total"] == 1
    store.close()
