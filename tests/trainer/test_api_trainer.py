"""The trainer service's HTTP API over a real worker and real (tiny) training: a job to a
checkpoint, evaluation and prediction with it, and bad input refused with a clear 4xx."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from resem3d.jobs.worker import JobRunner, RunnerOptions
from resem3d.trainer.service import TrainerConfig, TrainerService

TINY = {"synthetic_scenes": 6, "epochs": 2, "iters_per_epoch": 2, "batch_size": 2, "unlabelled_batch_size": 2,
        "num_points": 128, "centers1": 32, "centers2": 8, "d_model": 16, "fusion_layers": 1, "knn": 8,
        "burn_in_epochs": 1, "tscs_pool": 4, "val_max_expressions": 4, "max_train_expressions": 24,
        "eval_batch_size": 4, "label_fraction": 0.5, "method": "semi", "seed": 0, "threads": 1}


class _NoBus:
    def put(self, *_args, **_kw):
        pass


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trainer")
    service = TrainerService(TrainerConfig(data_dir=folder), _NoBus())
    runner = JobRunner(service.store, "trainer", TrainerService.handler, folder, worker_name="t/trainer",
                       options=RunnerOptions(poll_s=0.1))
    runner.start()
    with TestClient(service.build_app()) as client:
        yield client, service.store, folder
    runner.stop()
    service.store.close()


def wait(client, job_id, timeout=300):
    deadline = time.monotonic() + timeout
    while (body := client.get(f"/v1/jobs/{job_id}").json())["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, body
        time.sleep(0.3)
    return body


def npy(array) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def test_train_evaluate_predict(api, tmp_path_factory):
    client, _, _ = api
    cache = str(tmp_path_factory.mktemp("cache"))
    r = client.post("/v1/jobs", json={**TINY, "cache_dir": cache})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    body = wait(client, job_id)
    assert body["status"] == "succeeded", body["error"]
    epochs = [e["data"] for e in client.get(f"/v1/jobs/{job_id}/events").json()["events"] if "epoch" in e["data"]]
    assert epochs and all("loss" in e for e in epochs)
    names = {a["name"] for a in client.get(f"/v1/jobs/{job_id}/artifacts").json()["artifacts"]}
    assert "checkpoints/last.pt" in names

    ev = client.post("/v1/jobs", json={"kind": "evaluate", "checkpoint": job_id, "dataset": "synthetic",
                                       "split": "val"})
    assert ev.status_code == 202, ev.text
    result = wait(client, ev.json()["id"])
    assert result["status"] == "succeeded", result["error"]

    rng = np.random.default_rng(0)
    cloud = np.c_[rng.uniform(-2, 2, (5000, 3)), rng.uniform(0, 1, (5000, 3))].astype(np.float32)
    r = client.post("/v1/predict", files={"points": ("c.npy", npy(cloud))},
                    data={"expression": "the red chair", "checkpoint": job_id})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["points"] == 5000 and out["selected"] == len(out["indices"])
    r = client.post("/v1/predict", json={"points": cloud[:200].tolist(), "expression": "the box",
                                         "checkpoint": job_id})
    assert r.status_code == 200 and r.json()["points"] == 200
    # bad prediction requests
    cases = [
        ({"files": {"points": ("c.npy", npy(cloud))}, "data": {"expression": "  ", "checkpoint": job_id}},
         422, "non-empty"),
        ({"files": {"points": ("c.npy", npy(cloud[:, :2]))}, "data": {"expression": "x", "checkpoint": job_id}},
         422, "N x 3"),
        ({"files": {"points": ("c.npy", npy(np.full((100, 3), np.nan, np.float32)))},
          "data": {"expression": "x", "checkpoint": job_id}}, 422, "NaN"),
        ({"files": {"points": ("c.npy", b"garbage")}, "data": {"expression": "x", "checkpoint": job_id}},
         422, "points must be"),
        ({"files": {"points": ("c.npy", npy(cloud))}, "data": {"expression": "x", "checkpoint": "nope"}},
         404, "unknown checkpoint"),
        ({"files": {"points": ("c.npy", npy(cloud))}, "data": {"expression": "x", "checkpoint": ev.json()["id"]}},
         404, "not a training job"),
    ]
    for kwargs, status, fragment in cases:
        r = client.post("/v1/predict", **kwargs)
        assert r.status_code == status and fragment in r.json()["detail"], (fragment, r.status_code, r.text)


def test_bad_jobs_are_refused(api):
    client, store, _ = api
    before = store.counts("trainer")
    cases = [
        ({"label_fraction": -0.1}, "label_fraction"),
        ({"label_fraction": 7}, "label_fraction"),
        ({"epochs": 10**9}, "epochs"),
        ({"epochs": -3}, "epochs"),
        ({"dataset": "/no/such/folder"}, "dataset"),
        ({"method": "magic"}, "method"),
        ({"learning_speed": 3}, "unknown setting(s) ['learning_speed']"),
        ({"kind": "dance"}, "kind"),
        ({"kind": "evaluate"}, "needs 'checkpoint'"),
        ({"kind": "evaluate", "checkpoint": "nope"}, "unknown checkpoint"),
    ]
    for body, fragment in cases:
        r = client.post("/v1/jobs", json=body)
        assert 400 <= r.status_code < 500 and fragment in r.json()["detail"], (body, r.status_code, r.text)
    r = client.post("/v1/jobs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and "not JSON" in r.json()["detail"]
    r = client.post("/v1/jobs", data={"a": "b"})
    assert r.status_code == 415
    assert store.counts("trainer") == before
