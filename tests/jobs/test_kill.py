"""kill -9 of a job service mid-job loses nothing: the restarted service re-runs the job at once."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from resem3d.bus import free_loopback_endpoint
from resem3d.jobs.client import JobError, wait_until_up

HERE = Path(__file__).parent


def start(port: int, data: Path, router: str) -> subprocess.Popen:
    env = {**os.environ, "RESEM3D_RERUN": "0", "RESEM3D_BUS_CONNECT": router, "RESEM3D_BUS_LISTEN": ""}
    return subprocess.Popen([sys.executable, str(HERE / "echo_service.py"), "--port", str(port),
                             "--set", f"data_dir={data}", "--set", "worker_name=kill-test"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def wait_up(base: str, proc: subprocess.Popen, timeout: float = 30) -> None:
    try:
        wait_until_up(base, "echo", timeout_s=timeout, process=proc)
    except JobError as exc:
        raise AssertionError(f"{exc}: {proc.stderr.read().decode()[-2000:]}") from None


def test_kill_9_mid_job_loses_nothing(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    base = f"http://127.0.0.1:{port}"
    router = free_loopback_endpoint()  # nobody listens there: the service runs without peers
    proc = start(port, tmp_path, router)
    try:
        wait_up(base, proc)
        running = httpx.post(f"{base}/v1/jobs", content=json.dumps({"seconds": 3})).json()["id"]
        queued = httpx.post(f"{base}/v1/jobs", content=json.dumps({"seconds": 0.2})).json()["id"]
        deadline = time.monotonic() + 30
        while not httpx.get(f"{base}/v1/jobs/{running}/events").json()["events"]:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        time.sleep(1.0)
        starts = tmp_path / "jobs" / running / "starts"
        assert starts.read_text() == "1"
        # The job's own process died with the service (no orphan finishing it behind our back).
        time.sleep(0.5)
        proc = start(port, tmp_path, router)
        wait_up(base, proc)
        deadline = time.monotonic() + 60
        while True:
            a = httpx.get(f"{base}/v1/jobs/{running}").json()
            b = httpx.get(f"{base}/v1/jobs/{queued}").json()
            if a["status"] not in ("queued", "running") and b["status"] not in ("queued", "running"):
                break
            assert time.monotonic() < deadline, (a["status"], b["status"])
            time.sleep(0.2)
        assert a["status"] == "succeeded" and a["result"]["starts"] == 2 and a["attempts"] == 2
        assert b["status"] == "succeeded"
    finally:
        proc.terminate()
        proc.wait(10)
