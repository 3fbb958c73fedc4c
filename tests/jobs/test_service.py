"""A JobService over the real bus and a real HTTP port: progress reaches Zenoh, health answers."""

from __future__ import annotations

import json
import socket
import threading
import time
from dataclasses import dataclass

import httpx
import pytest

from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
from resem3d.config import ConfigError
from resem3d.jobs.api import Submission
from resem3d.jobs.service import JobService, JobServiceConfig
from resem3d.proto import jobs_pb2, keys


@dataclass(kw_only=True)
class EchoConfig(JobServiceConfig):
    pass


class EchoService(JobService):
    name = "echo"
    Config = EchoConfig
    handler = "jobs_handlers:echo"

    async def parse_submission(self, request) -> Submission:
        return Submission(params=json.loads(await request.body() or b"{}"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_job_service_serves_http_and_publishes_progress(tmp_path):
    endpoint = free_loopback_endpoint()
    listener = Bus(BusConfig(mode="peer", listen=[endpoint], connect=[]))
    got: list[jobs_pb2.JobProgress] = []
    done = threading.Event()

    def on_progress(msg: jobs_pb2.JobProgress) -> None:
        got.append(msg)
        if msg.status == "succeeded":
            done.set()

    listener.subscribe(f"{keys.ROOT}/jobs/echo/*", jobs_pb2.JobProgress, on_progress)
    bus = Bus(BusConfig(mode="peer", listen=[], connect=[endpoint]))
    port = free_port()
    service = EchoService(EchoConfig(port=port, data_dir=tmp_path, worker_name="svc-test"), bus)
    service.start()
    try:
        base = f"http://127.0.0.1:{port}"
        r = httpx.post(f"{base}/v1/jobs", content=json.dumps({"text": "x"}))
        assert r.status_code == 202
        job_id = r.json()["id"]
        assert done.wait(30), [m.status for m in got]
        assert {m.job_id for m in got} == {job_id}
        assert any(m.metrics.get("value") == 2.0 for m in got)  # the handler's metrics travel with it
        health = httpx.get(f"{base}/healthz").json()
        assert health["worker"] is True and health["jobs"]["succeeded"] == 1
        assert service.counters()["jobs_succeeded"] == 1.0
        assert service.tick() == 1.0
        # The same port cannot be served twice: a clear configuration error.
        other = EchoService(EchoConfig(port=port, data_dir=tmp_path / "b"), bus)
        with pytest.raises(ConfigError, match="cannot serve HTTP"):
            other.start()
    finally:
        service.stop()
        bus.close()
        listener.close()


def test_config_is_validated():
    with pytest.raises(ConfigError, match="port"):
        EchoConfig(port=70000)
    with pytest.raises(ConfigError, match="database_url"):
        EchoConfig(database_url="mysql://x")
    with pytest.raises(ConfigError, match="http/worker"):
        EchoConfig(http=False, worker=False)
    with pytest.raises(ConfigError, match="max_upload_mb"):
        EchoConfig(max_upload_mb=float("nan"))
