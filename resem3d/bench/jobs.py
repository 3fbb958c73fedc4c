"""`resem3d bench jobs`: how fast a job service answers status requests while a job runs.

Starts the reconstruction service as its own process (`python -m
resem3d.reconstruction` on a free loopback port, a fresh SQLite data folder),
submits a real reconstruction of a synthetic simulator scene, and while that
job runs sends rounds of 50 concurrent ``GET /v1/jobs/{id}`` requests (httpx,
one connection each, as 50 clients would). The same rounds are sent after the
job has ended (idle), in the same run, as the baseline.

The client: by default each of the 50 requests is a minimal HTTP/1.1 GET over
its own asyncio connection (``--client raw``), because the measuring process
shares this machine's two cores with the service, and httpx's own per-request
work (measured: about 2x the server's time) would be counted as the server's
latency. ``--client httpx`` measures through httpx, one AsyncClient per request,
as 50 Python clients would.

Figures: ``status_p50_ms`` / ``status_p99_ms`` while the job runs (target
p99 <= 100 ms), ``idle_p50_ms`` / ``idle_p99_ms``, ``requests``, ``errors``,
``job_status`` (the job's end) and ``job_s``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from resem3d.bench import common
from resem3d.jobs.client import JobError, wait_until_up


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _raw_get(host: str, port: int, path: str) -> float | None:
    start = time.perf_counter()
    try:
        reader, writer = await asyncio.open_connection(host, port)
        writer.write(f"GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
        await writer.drain()
        data = await asyncio.wait_for(reader.read(), 10)
        writer.close()
    except (OSError, asyncio.TimeoutError):
        return None
    ok = data.startswith(b"HTTP/1.1 200 ") and data.rstrip().endswith(b"}")  # the whole JSON body arrived
    return (time.perf_counter() - start) * 1000 if ok else None


async def _raw_round(base: str, path: str, n: int) -> tuple[list[float], int]:
    host, port = base.removeprefix("http://").rsplit(":", 1)
    results = await asyncio.gather(*(_raw_get(host, int(port), path) for _ in range(n)))
    return [r for r in results if r is not None], sum(r is None for r in results)


async def _httpx_round(base: str, path: str, n: int) -> tuple[list[float], int]:
    async def one(client: httpx.AsyncClient) -> float | None:
        start = time.perf_counter()
        try:
            r = await client.get(path)
            ok = r.status_code == 200
        except httpx.HTTPError:
            ok = False
        return (time.perf_counter() - start) * 1000 if ok else None

    clients = [httpx.AsyncClient(base_url=base, timeout=10) for _ in range(n)]
    try:
        results = await asyncio.gather(*(one(c) for c in clients))
    finally:
        await asyncio.gather(*(c.aclose() for c in clients))
    return [r for r in results if r is not None], sum(r is None for r in results)


def _frame(folder: Path, n_objects: int, seed: int) -> dict[str, Path]:
    from resem3d.reconstruction.synthetic import make_scene, save

    scene = make_scene(n_objects, seed)
    save(scene, folder)
    return {"rgb": folder / "rgb.png", "depth": folder / "depth.png", "intrinsics": folder / "intrinsics.json"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="resem3d bench jobs", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer rounds")
    p.add_argument("--concurrency", type=int, default=50)
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--objects", type=int, default=5, help="objects in the scene the running job reconstructs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--client", choices=["raw", "httpx"], default="raw",
                   help="raw: minimal asyncio HTTP/1.1 requests (the default); httpx: one httpx.AsyncClient each")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rounds = 5 if args.quick else args.rounds
    _round = _raw_round if args.client == "raw" else _httpx_round

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="resem3d-bench-jobs-") as tmp:
        tmp_p = Path(tmp)
        files = _frame(tmp_p / "frame", args.objects, args.seed)
        env = {**os.environ, "RESEM3D_RERUN": "0"}
        proc = subprocess.Popen([sys.executable, "-m", "resem3d.reconstruction", "--port", str(port),
                                 "--set", f"data_dir={tmp_p / 'data'}", "--set", "worker_name=bench"],
                                env=env, stdout=subprocess.DEVNULL, stderr=open(tmp_p / "service.log", "wb"))
        try:
            try:
                wait_until_up(base, "reconstruction", timeout_s=60, process=proc)
            except JobError as exc:
                print(f"{exc}\n{(tmp_p / 'service.log').read_text()[-2000:]}", file=sys.stderr)
                return 1
            upload = {k: (v.name, v.read_bytes()) for k, v in files.items()}
            job = httpx.post(f"{base}/v1/jobs", files=upload, data={"options": json.dumps({"method": "full"})},
                             timeout=30).json()
            job_id = job["id"]
            start = time.monotonic()
            path = f"/v1/jobs/{job_id}"
            while httpx.get(base + path).json()["status"] == "queued" and time.monotonic() - start < 60:
                time.sleep(0.1)
            busy, errors, measured_rounds = [], 0, 0
            while measured_rounds < rounds:
                status = httpx.get(base + path).json()["status"]
                if status != "running":
                    break
                lat, err = asyncio.run(_round(base, path, args.concurrency))
                busy += lat
                errors += err
                measured_rounds += 1
                time.sleep(0.2)
            while (final := httpx.get(base + path).json())["status"] in ("queued", "running"):
                time.sleep(0.5)
            job_s = time.monotonic() - start
            idle, idle_errors = [], 0
            for _ in range(rounds):  # the baseline: the same requests with no job running
                lat, err = asyncio.run(_round(base, path, args.concurrency))
                idle += lat
                idle_errors += err
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
    if not busy:
        print("resem3d bench jobs: the job ended before any round was measured", file=sys.stderr)
        return 1
    figures = {
        "status_p50_ms": common.percentile(busy, 50), "status_p99_ms": common.percentile(busy, 99),
        "idle_p50_ms": common.percentile(idle, 50), "idle_p99_ms": common.percentile(idle, 99),
        "requests": len(busy) + errors, "rounds_while_running": measured_rounds, "errors": errors + idle_errors,
        "job_status": final["status"], "job_s": round(job_s, 2),
    }
    params = {"concurrency": args.concurrency, "rounds": rounds, "objects": args.objects, "seed": args.seed,
              "service": "reconstruction", "store": "sqlite", "client": args.client,
              "load_avg_1m": os.getloadavg()[0]}
    result = common.result("jobs", params, figures)
    path_out = common.write(result, args.out)
    common.print_table([(k, v) for k, v in figures.items()])
    print(f"wrote {path_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
