"""`resem3d bench jobs`: how fast a job service answers status requests while a job runs.

Starts the reconstruction service as its own process (`python -m
resem3d.reconstruction` on a free loopback port, a fresh SQLite data folder),
submits a real reconstruction of a synthetic simulator scene, and while that
job runs sends rounds of 50 concurrent ``GET /v1/jobs/{id}`` requests (httpx,
one connection each, as 50 clients would). The same rounds are sent after the
job has ended (idle), in the same run, as the baseline.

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


async def _round(base: str, path: str, n: int) -> tuple[list[float], int]:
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
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rounds = 5 if args.quick else args.rounds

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
              "service": "reconstruction", "store": "sqlite", "load_avg_1m": os.getloadavg()[0]}
    result = common.result("jobs", params, figures)
    path_out = common.write(result, args.out)
    common.print_table([(k, v) for k, v in figures.items()])
    print(f"wrote {path_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
