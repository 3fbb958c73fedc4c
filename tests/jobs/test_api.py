"""The shared HTTP job API over a real store and worker (FastAPI's TestClient)."""

from __future__ import annotations

import json
import time

import pytest
from fastapi.testclient import TestClient

from resem3d.jobs.api import BadRequest, Submission, create_app
from resem3d.jobs.store import JobStore, sqlite_url
from resem3d.jobs.worker import JobRunner, RunnerOptions


async def parse(request) -> Submission:
    form = await request.form()
    if "params" not in form:
        raise BadRequest("missing the 'params' field")
    try:
        params = json.loads(form["params"])
    except json.JSONDecodeError as exc:
        raise BadRequest(f"params is not JSON: {exc}") from None
    if not isinstance(params, dict):
        raise ValueError("params must be a JSON object")
    files = {name: await value.read() for name, value in form.items() if hasattr(value, "read")}
    return Submission(params=params, files=files)


@pytest.fixture
def api(tmp_path):
    store = JobStore(sqlite_url(tmp_path))
    runner = JobRunner(store, "svc", "jobs_handlers:echo", tmp_path, worker_name="api-test/svc",
                       options=RunnerOptions(poll_s=0.1))
    app = create_app(service="svc", store=store, data_dir=tmp_path, parse_submission=parse,
                     max_upload_bytes=10_000)
    runner.start()
    with TestClient(app) as client:
        yield client, store
    runner.stop()
    store.close()


def follow(client, job_id, timeout=30):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = client.get(f"/v1/jobs/{job_id}").json()
        if body["status"] in ("succeeded", "failed", "cancelled"):
            return body
        time.sleep(0.1)
    raise AssertionError("job did not end")


def test_submit_follow_artifacts(api):
    client, _ = api
    r = client.post("/v1/jobs", data={"params": json.dumps({"text": "hi"})}, files={"rgb": ("a.png", b"xyz")})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    assert r.headers["location"] == f"/v1/jobs/{job_id}" == r.json()["status_url"]
    body = follow(client, job_id)
    assert body["status"] == "succeeded" and body["progress"] == 1.0
    assert body["result"]["inputs"] == ["rgb"] and body["created_at"].endswith("Z")
    assert body["started_at"] <= body["finished_at"]
    events = client.get(f"/v1/jobs/{job_id}/events").json()["events"]
    assert [e["data"].get("value") for e in events if "value" in e["data"]] == [0.0, 1.0, 2.0]
    names = {a["name"] for a in client.get(f"/v1/jobs/{job_id}/artifacts").json()["artifacts"]}
    assert {"out.txt", "sub/inner.txt"} <= names
    assert client.get(f"/v1/jobs/{job_id}/artifacts/out.txt").text == "hi"
    assert client.get(f"/v1/jobs/{job_id}/artifacts/sub/inner.txt").text == "inner"


def test_artifact_paths_never_leave_the_job(api, tmp_path):
    client, _ = api
    job_id = client.post("/v1/jobs", data={"params": "{}"}).json()["id"]
    follow(client, job_id)
    (tmp_path / "secret.txt").write_text("secret\n")
    for name in ["../inputs/x", "../../../secret.txt", "%2e%2e/%2e%2e/%2e%2e/secret.txt", "/etc/passwd",
                 "sub/../../job.log"]:
        r = client.get(f"/v1/jobs/{job_id}/artifacts/{name}")
        assert r.status_code == 404, (name, r.status_code)
        assert "secret\n" not in r.text and r.text != "secret"
    link = tmp_path / "jobs" / job_id / "artifacts" / "link.txt"
    link.symlink_to(tmp_path / "secret.txt")
    assert client.get(f"/v1/jobs/{job_id}/artifacts/link.txt").status_code == 404


def test_bad_requests_get_clear_4xx(api):
    client, store = api
    r = client.post("/v1/jobs", data={"other": "1"})
    assert r.status_code == 422 and r.json() == {"detail": "missing the 'params' field"}
    r = client.post("/v1/jobs", data={"params": "[1, 2]"})
    assert r.status_code == 422 and "JSON object" in r.json()["detail"]
    r = client.post("/v1/jobs", data={"params": "{}"}, files={"rgb": ("a.png", b"x" * 20_000)})
    assert r.status_code == 413 and "upload limit" in r.json()["detail"]
    assert client.get("/v1/jobs/nope").status_code == 404
    assert "no job" in client.get("/v1/jobs/nope").json()["detail"]
    assert client.delete("/v1/jobs/nope").status_code == 404
    r = client.get("/v1/jobs", params={"status": "sleeping"})
    assert r.status_code == 422 and "not one of" in r.json()["detail"]
    r = client.get("/v1/jobs", params={"limit": 0})
    assert r.status_code == 422 and isinstance(r.json()["detail"], str)
    assert store.counts("svc")["queued"] == 0  # nothing was created by the refused requests
    assert client.get("/healthz").json()["status"] == "ok"  # and the service goes on


def test_list_paging_filter_and_cancel(api):
    client, store = api
    ids = [client.post("/v1/jobs", data={"params": json.dumps({"n": i})}).json()["id"] for i in range(3)]
    for job_id in ids:
        follow(client, job_id)
    page = client.get("/v1/jobs", params={"limit": 2}).json()
    assert page["total"] == 3 and len(page["items"]) == 2
    assert client.get("/v1/jobs", params={"status": "succeeded"}).json()["total"] == 3
    assert client.get("/v1/jobs", params={"status": "failed"}).json()["total"] == 0
    r = client.delete(f"/v1/jobs/{ids[0]}")
    assert r.status_code == 409 and "already succeeded" in r.json()["detail"]
    queued = store.submit("svc", {}, job_id="q" * 32)  # behind nothing, but cancel before a claim may win
    r = client.delete(f"/v1/jobs/{queued.id}")
    assert r.status_code in (200, 202, 409)
    assert client.get("/docs").status_code == 200
    assert "/v1/jobs" in client.get("/openapi.json").json()["paths"]


def test_the_status_fast_path_answers_as_the_route_does(tmp_path):
    """GET /v1/jobs/{id} is served before FastAPI's routing (StatusFastPath); a query string takes
    the declared route. Both give the same body, status and error shape; a read that fails goes
    the normal way."""
    store = JobStore(sqlite_url(tmp_path))
    app = create_app(service="svc", store=store, data_dir=tmp_path, parse_submission=parse)
    job = store.submit("svc", {"text": "é", "n": 3})
    other = store.submit("another-service", {})
    with TestClient(app) as client:
        fast, routed = client.get(f"/v1/jobs/{job.id}"), client.get(f"/v1/jobs/{job.id}?via=route")
        assert fast.status_code == routed.status_code == 200
        assert fast.json() == routed.json() and fast.json()["params"] == {"text": "é", "n": 3}
        assert fast.headers["content-type"] == "application/json"
        for missing in ("nope", other.id):   # unknown, and another service's job
            a, b = client.get(f"/v1/jobs/{missing}"), client.get(f"/v1/jobs/{missing}?via=route")
            assert a.status_code == b.status_code == 404 and a.json() == b.json() == {"detail": f"no job {missing!r}"}
        original = store.get                     # the store fails: the normal path answers (a 500)
        store.get = lambda job_id: (_ for _ in ()).throw(RuntimeError("database is gone"))
        try:
            with TestClient(app, raise_server_exceptions=False) as broken:
                r = broken.get(f"/v1/jobs/{job.id}")
                assert r.status_code == 500
        finally:
            store.get = original
    store.close()
