"""`resem3d train`: submit training or evaluation jobs, follow them, predict with a checkpoint.

    resem3d train submit --dataset synthetic --label-fraction 0.01 --method semi --seed 0 --wait
    resem3d train submit --set batch_size=8 --set tscs=false ...         # any other TrainParams field
    resem3d train evaluate JOB_ID [--split test] [--wait]
    resem3d train predict cloud.npy "the red chair left of the table" --checkpoint JOB_ID [--out mask.npy]
    resem3d train status|follow|cancel|download JOB_ID
    resem3d train list [--status running]

The service must be running (`resem3d run trainer` or `resem3d up`).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from resem3d.jobs.cli import finish, main_for

DEFAULT_URL = "http://127.0.0.1:8102"


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def add_submit(sub, default_url: str) -> None:
    p = sub.add_parser("submit", help="submit a training job")
    p.add_argument("--dataset", default="synthetic", help="'synthetic' or a ScanRefer-format folder")
    p.add_argument("--label-fraction", type=float, default=0.01)
    p.add_argument("--method", default="semi", help="supervised or semi")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="any other parameter")
    p.add_argument("--wait", action="store_true", help="follow the job and download its checkpoints")
    p.add_argument("--out", default=None)
    p.add_argument("--url", default=default_url)
    e = sub.add_parser("evaluate", help="evaluate a training job's checkpoint")
    e.add_argument("checkpoint")
    e.add_argument("--dataset", default="synthetic")
    e.add_argument("--split", default="test")
    e.add_argument("--wait", action="store_true")
    e.add_argument("--url", default=default_url)
    q = sub.add_parser("predict", help="the mask an expression selects in a point cloud")
    q.add_argument("points", help=".npy of N x 3 (xyz) or N x 6 (xyz rgb)")
    q.add_argument("expression")
    q.add_argument("--checkpoint", required=True, help="the id of a succeeded training job")
    q.add_argument("--out", default=None, help="write the boolean mask as .npy")
    q.add_argument("--url", default=default_url)


def run_extra(args, client) -> int:
    if args.command == "submit":
        body = {"dataset": args.dataset, "label_fraction": args.label_fraction, "method": args.method,
                "seed": args.seed, **({"epochs": args.epochs} if args.epochs is not None else {})}
        for pair in args.set:
            key, sep, value = pair.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"--set {pair!r} is not KEY=VALUE")
            body[key.strip()] = _value(value.strip())
        job = client.submit(json=body)
    elif args.command == "evaluate":
        job = client.submit(json={"kind": "evaluate", "checkpoint": args.checkpoint, "dataset": args.dataset,
                                  "split": args.split})
        args.out = None
    elif args.command == "predict":
        path = Path(args.points)
        if not path.is_file():
            raise ValueError(f"no such file {path}")
        data = path.read_bytes()
        start = time.monotonic()
        response = client._call("POST", "/v1/predict", files={"points": (path.name, data)},
                                data={"expression": args.expression, "checkpoint": args.checkpoint},
                                timeout=120)  # a checkpoint's first use loads it
        body = response.json()
        print(f"{body['selected']} of {body['points']} points selected ({(time.monotonic() - start) * 1000:.0f} ms)")
        if args.out:
            mask = np.zeros(body["points"], bool)
            mask[np.asarray(body["indices"], int)] = True
            np.save(args.out, mask)
            print(f"mask written to {args.out}")
        return 0
    else:
        return 2
    print(f"submitted job {job['id']} ({client.base}{job['status_url']})", file=sys.stderr)
    if not args.wait:
        print(job["id"])
        return 0
    final = client.follow(job["id"])
    if args.command == "evaluate" and final["status"] == "succeeded":
        print(json.dumps(final["result"], indent=2))
        return 0
    return finish(client, final, out=args.out)


def main(argv: list[str] | None = None) -> int:
    return main_for("resem3d train", __doc__.split("\n\n")[0], DEFAULT_URL, add_submit, run_extra, argv)


if __name__ == "__main__":
    sys.exit(main())
