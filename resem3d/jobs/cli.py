"""The commands every job service's CLI has: status, list, cancel, follow, download.

A service's CLI (``resem3d recon``, ``resem3d train``) adds its own ``submit``
and calls `main_for` with it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

from .client import JobClient, JobError


def add_common(sub, default_url: str) -> None:
    for name, help_ in [("status", "a job's status"), ("cancel", "cancel a job"),
                        ("follow", "follow a job until it ends (progress bar)"),
                        ("download", "download a job's artifacts")]:
        p = sub.add_parser(name, help=help_)
        p.add_argument("job_id")
        p.add_argument("--url", default=default_url)
        if name == "download":
            p.add_argument("--out", default=None, help="folder (default: ./<job id>)")
    p = sub.add_parser("list", help="the jobs, newest first")
    p.add_argument("--status", default=None)
    p.add_argument("--limit", type=int, default=20)
    p.add_argument("--url", default=default_url)


def finish(client: JobClient, job: dict, *, out: str | None) -> int:
    """After --wait: print the outcome, download the artifacts of a job that succeeded."""
    if job["status"] != "succeeded":
        print(f"job {job['id']} {job['status']}: {job.get('error') or ''}", file=sys.stderr)
        return 1
    dest = Path(out or job["id"])
    files = client.download(job["id"], dest)
    print(f"job {job['id']} succeeded; {len(files)} file(s) in {dest}/")
    return 0


def run_common(args, client: JobClient) -> int:
    if args.command == "status":
        print(json.dumps(client.status(args.job_id), indent=2))
    elif args.command == "cancel":
        print(json.dumps(client.cancel(args.job_id), indent=2))
    elif args.command == "follow":
        return finish(client, client.follow(args.job_id), out=None)
    elif args.command == "download":
        dest = Path(args.out or args.job_id)
        files = client.download(args.job_id, dest)
        print(f"{len(files)} file(s) in {dest}/")
    elif args.command == "list":
        params = {"limit": args.limit, **({"status": args.status} if args.status else {})}
        body = client._call("GET", "/v1/jobs", params=params).json()
        for job in body["items"]:
            print(f"{job['id']}  {job['status']:<9}  {job['stage']:<16}  {job['progress']:5.0%}  "
                  f"{job['created_at']}  {job.get('error') or ''}")
        print(f"{len(body['items'])} of {body['total']} job(s)")
    else:
        return -1
    return 0


def main_for(prog: str, description: str, default_url: str, add_submit: Callable,
             run_extra: Callable[[argparse.Namespace, JobClient], int], argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", required=True)
    add_submit(sub, default_url)
    add_common(sub, default_url)
    args = parser.parse_args(argv)
    client = JobClient(args.url)
    try:
        code = run_common(args, client)
        return run_extra(args, client) if code == -1 else code
    except JobError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except (ValueError, OSError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    finally:
        client.close()
