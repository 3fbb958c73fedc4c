"""The reconstruction service's HTTP API over a real worker and the real pipeline: a job from
upload to scene.json, and every kind of bad input refused with a clear 4xx."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from resem3d.jobs.api import create_app
from resem3d.jobs.store import JobStore, sqlite_url
from resem3d.jobs.worker import JobRunner, RunnerOptions
from resem3d.reconstruction.service import ReconstructionService, parse_reconstruction

W, H, F, CAM_Z = 96, 72, 80.0, 1.2
BOXES = [  # (x0, x1, y0, y1, top height, label, colour)
    (-0.25, -0.05, -0.1, 0.1, 0.12, 1, (200, 40, 40)),
    (0.05, 0.25, -0.12, 0.08, 0.08, 2, (40, 160, 60)),
]


def looking_down_frame():
    """An analytic RGB-D frame: a camera 1.2 m above a floor, two boxes' tops in view."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rx, ry = (u - W / 2) / F, (v - H / 2) / F
    depth = np.full((H, W), CAM_Z, np.float32)
    labels = np.zeros((H, W), np.int32)
    rgb = np.full((H, W, 3), 128, np.uint8)
    for x0, x1, y0, y1, h, label, colour in BOXES:
        d = CAM_Z - h
        wx, wy = d * rx, -d * ry
        hit = (wx >= x0) & (wx <= x1) & (wy >= y0) & (wy <= y1) & (d < depth)
        depth[hit], labels[hit], rgb[hit] = d, label, colour
    pose = np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, CAM_Z], [0, 0, 0, 1]], float)
    intrinsics = {"fx": F, "fy": F, "cx": W / 2, "cy": H / 2, "width": W, "height": H, "camera_pose": pose.tolist()}
    return rgb, depth, labels, intrinsics


def png(image) -> bytes:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


def upload(rgb=None, depth=None, labels=None, intrinsics=None, options=None):
    f_rgb, f_depth, f_labels, f_k = looking_down_frame()
    files = {"rgb": ("rgb.png", png(f_rgb) if rgb is None else rgb),
             "depth": ("depth.png", png(np.round(f_depth * 1000).astype(np.uint16)) if depth is None else depth),
             "intrinsics": ("k.json", json.dumps(f_k if intrinsics is None else intrinsics).encode())}
    if labels is not False:
        files["labels"] = ("labels.png", png(f_labels.astype(np.uint16)) if labels is None else labels)
    data = {"options": json.dumps(options if options is not None else
                                  {"segmenter": "ground_truth", "method": "full", "population": 8,
                                   "iterations": 2, "episodes": 1, "executor": "inline"})}
    return files, data


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recon")
    store = JobStore(sqlite_url(folder))
    runner = JobRunner(store, "reconstruction", ReconstructionService.handler, folder, worker_name="t/recon",
                       options=RunnerOptions(poll_s=0.1))
    app = create_app(service="reconstruction", store=store, data_dir=folder, parse_submission=parse_reconstruction,
                     max_upload_bytes=2_000_000)
    runner.start()
    with TestClient(app) as client:
        yield client, store
    runner.stop()
    store.close()


def test_a_job_from_upload_to_scene(api):
    client, _ = api
    files, data = upload()
    r = client.post("/v1/jobs", files=files, data=data)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    deadline = time.monotonic() + 240
    while (body := client.get(f"/v1/jobs/{job_id}").json())["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, body
        time.sleep(0.3)
    assert body["status"] == "succeeded", body["error"]
    names = {a["name"] for a in client.get(f"/v1/jobs/{job_id}/artifacts").json()["artifacts"]}
    assert {"scene.json", "scene.glb"} <= names and any(n.startswith("urdf/") for n in names)
    scene = client.get(f"/v1/jobs/{job_id}/artifacts/scene.json").json()
    assert len(scene["objects"]) == 2 and len(body["result"]["objects"]) == 2
    stages = {e["stage"] for e in client.get(f"/v1/jobs/{job_id}/events").json()["events"]}
    assert {"segment", "optimise_local", "export"} <= stages or {"segment", "optimise_joint", "export"} <= stages
    energies = [e["data"]["energy"] for e in client.get(f"/v1/jobs/{job_id}/events").json()["events"]
                if "energy" in e["data"]]
    assert energies, "the CEM energy is reported per iteration"


def _refused(client, files, data, status, fragment):
    r = client.post("/v1/jobs", files=files, data=data)
    assert r.status_code == status, (r.status_code, r.text)
    assert fragment in r.json()["detail"], r.json()["detail"]


def test_bad_inputs_are_refused_with_clear_messages(api):
    client, store = api
    before = store.counts("reconstruction")
    rgb, depth, labels, k = looking_down_frame()
    files, data = upload(rgb=b"\x89PNG not really")
    _refused(client, files, data, 422, "rgb is not a readable image")
    files, data = upload(depth=png(np.zeros((10, 10), np.uint16) + 500))
    _refused(client, files, data, 422, "must match")
    files, data = upload(depth=png(rgb))
    _refused(client, files, data, 422, "16-bit")
    bad_k = dict(k)
    del bad_k["fx"]
    files, data = upload(intrinsics=bad_k)
    _refused(client, files, data, 422, "lacks fx")
    files, data = upload(intrinsics={**k, "fx": "wide"})
    _refused(client, files, data, 422, "finite number")
    files, data = upload()
    files["intrinsics"] = ("k.json", b"{not json")
    _refused(client, files, data, 422, "intrinsics is not JSON")
    files, data = upload(intrinsics={**k, "width": 640})
    _refused(client, files, data, 422, "intrinsics are for 640x72")
    files, data = upload(options={"method": "full", "colour": "red"})
    _refused(client, files, data, 422, "unknown setting(s) ['colour']")
    files, data = upload(options={"method": "perfect"})
    _refused(client, files, data, 422, "method")
    files, data = upload(labels=False, options={"segmenter": "ground_truth"})
    _refused(client, files, data, 422, "needs a labels image")
    files, data = upload()
    del files["depth"]
    _refused(client, files, data, 422, "no depth was given")
    files, data = upload()
    files["extra"] = ("x", b"1")
    _refused(client, files, data, 422, "unknown field(s) ['extra']")
    _refused(client, {"rgb": ("big.png", b"x" * 2_500_000)}, {}, 413, "upload limit")
    r = client.post("/v1/jobs", json={"rgb": "x"})
    assert r.status_code == 415 and "multipart" in r.json()["detail"]
    assert client.get("/v1/jobs/0123").status_code == 404
    assert store.counts("reconstruction") == before  # nothing was queued by a refused request
    assert client.get("/healthz").json()["status"] == "ok"
