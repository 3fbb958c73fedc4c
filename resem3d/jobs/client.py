"""A small client of the job API, for the CLIs (`resem3d recon ...`, `resem3d train ...`).

    client = JobClient("http://127.0.0.1:8101")
    job = client.submit(files={...}, data={...})     # or json={...}
    final = client.follow(job["id"])                  # a progress bar until the job ends
    client.download(job["id"], Path("out/"))
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import httpx

FINISHED = ("succeeded", "failed", "cancelled")


class JobError(RuntimeError):
    """The service refused a request or a job failed; the message is the service's."""


def _detail(response: httpx.Response) -> str:
    try:
        body = response.json()
        detail = body.get("detail", body) if isinstance(body, dict) else body
    except ValueError:
        detail = response.text
    return f"HTTP {response.status_code}: {detail}"


def wait_until_up(base_url: str, service: str, *, timeout_s: float = 60.0, process=None) -> None:
    """Wait until the job service `service` answers GET /healthz at `base_url`.

    With `process` (a Popen of the service), fail at once when it exits. Raises JobError.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if process is not None and process.poll() is not None:
            raise JobError(f"{service} exited with status {process.returncode} before it answered")
        try:
            if httpx.get(f"{base_url.rstrip('/')}/healthz", timeout=1).json().get("service") == service:
                return
        except (httpx.HTTPError, ValueError):
            pass
        if time.monotonic() > deadline:
            raise JobError(f"{service} did not answer on {base_url} within {timeout_s:.0f} s")
        time.sleep(0.2)


class JobClient:
    def __init__(self, base_url: str, *, timeout_s: float = 30.0) -> None:
        self.base = base_url.rstrip("/")
        self.http = httpx.Client(base_url=self.base, timeout=timeout_s)

    def _call(self, method: str, path: str, **kwargs) -> httpx.Response:
        try:
            response = self.http.request(method, path, **kwargs)
        except httpx.TransportError as exc:
            raise JobError(f"cannot reach {self.base}{path}: {exc} (is the service running? "
                           f"`resem3d run SERVICE` or `resem3d up`)") from None
        if response.status_code >= 400:
            raise JobError(_detail(response))
        return response

    def submit(self, **kwargs) -> dict:
        return self._call("POST", "/v1/jobs", **kwargs).json()

    def status(self, job_id: str) -> dict:
        return self._call("GET", f"/v1/jobs/{job_id}").json()

    def events(self, job_id: str, after: int = 0) -> list[dict]:
        return self._call("GET", f"/v1/jobs/{job_id}/events", params={"after": after}).json()["events"]

    def cancel(self, job_id: str) -> dict:
        return self._call("DELETE", f"/v1/jobs/{job_id}").json()

    def follow(self, job_id: str, *, poll_s: float = 0.5, timeout_s: float | None = None,
               show: bool = True) -> dict:
        """Poll until the job ends, drawing a progress bar (tqdm) with its stage and latest metrics."""
        from tqdm import tqdm

        bar = tqdm(total=1000, disable=not show, file=sys.stderr, unit="‰",
                   bar_format="{l_bar}{bar}| {elapsed} {postfix}")
        start = time.monotonic()
        last_seq = 0
        try:
            while True:
                job = self.status(job_id)
                for event in self.events(job_id, after=last_seq):
                    last_seq = event["seq"]
                    numbers = {k: v for k, v in event["data"].items() if isinstance(v, (int, float))}
                    if numbers:
                        bar.set_postfix({k: (f"{v:.4g}" if isinstance(v, float) else v)
                                         for k, v in list(numbers.items())[:4]}, refresh=False)
                bar.set_description(f"{job['status']}: {job['stage']}", refresh=False)
                bar.n = int(round(job["progress"] * 1000))
                bar.refresh()
                if job["status"] in FINISHED:
                    return job
                if timeout_s is not None and time.monotonic() - start > timeout_s:
                    raise JobError(f"job {job_id} did not end within {timeout_s:.0f} s (it is {job['status']})")
                time.sleep(poll_s)
        finally:
            bar.close()

    def download(self, job_id: str, dest: Path) -> list[Path]:
        dest = Path(dest)
        out = []
        for item in self._call("GET", f"/v1/jobs/{job_id}/artifacts").json()["artifacts"]:
            target = (dest / item["name"]).resolve()
            if not target.is_relative_to(dest.resolve()):
                continue  # never write outside dest, whatever the server says
            target.parent.mkdir(parents=True, exist_ok=True)
            with self.http.stream("GET", item["url"]) as response:
                if response.status_code >= 400:
                    raise JobError(_detail(response))
                with open(target, "wb") as fh:
                    for chunk in response.iter_bytes():
                        fh.write(chunk)
            out.append(target)
        return out

    def close(self) -> None:
        self.http.close()
