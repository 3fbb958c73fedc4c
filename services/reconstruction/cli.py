"""`resem3d recon`: submit a reconstruction, follow it, download the scene.

    resem3d sim --task mug_to_plate --seed 0 --save frame.png      # an RGB-D frame
    resem3d recon submit frame.png --wait                           # finds frame_depth.png, frame_intrinsics.json
    resem3d recon submit rgb.png --depth d.png --intrinsics k.json --options '{"method": "full"}' --wait
    resem3d recon status|follow|cancel|download JOB_ID
    resem3d recon list [--status running]

The service must be running (`resem3d run reconstruction` or `resem3d up`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from resem3d.jobs.cli import finish, main_for

DEFAULT_URL = "http://127.0.0.1:8101"


def add_submit(sub, default_url: str) -> None:
    p = sub.add_parser("submit", help="submit an RGB-D frame")
    p.add_argument("rgb", help="the colour image (PNG/JPEG)")
    p.add_argument("--depth", help="16-bit PNG in mm or .npy metres (default: <stem>_depth.png beside RGB)")
    p.add_argument("--intrinsics", help="JSON fx, fy, cx, cy (default: <stem>_intrinsics.json beside RGB)")
    p.add_argument("--labels", help="instance-id image for the ground_truth segmenter")
    p.add_argument("--options", default="{}", help='JSON object of options, e.g. \'{"method": "full"}\'')
    p.add_argument("--wait", action="store_true", help="follow the job and download its result")
    p.add_argument("--out", default=None, help="where --wait puts the result (default: ./<job id>)")
    p.add_argument("--url", default=default_url)


def beside(rgb: Path, suffix: str) -> Path | None:
    candidate = rgb.with_name(rgb.stem + suffix)
    return candidate if candidate.is_file() else None


def run_submit(args, client) -> int:
    if args.command != "submit":
        return 2
    rgb = Path(args.rgb)
    if not rgb.is_file():
        raise ValueError(f"no such file {rgb}")
    depth = Path(args.depth) if args.depth else beside(rgb, "_depth.png")
    intrinsics = Path(args.intrinsics) if args.intrinsics else beside(rgb, "_intrinsics.json")
    if intrinsics is None:
        raise ValueError(f"no intrinsics: give --intrinsics K.json (or put {rgb.stem}_intrinsics.json beside "
                         f"{rgb.name})")
    try:
        json.loads(args.options)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--options is not JSON: {exc}") from None
    files = {"rgb": (rgb.name, rgb.read_bytes()), "intrinsics": (intrinsics.name, intrinsics.read_bytes())}
    for field, path in (("depth", depth), ("labels", Path(args.labels) if args.labels else None)):
        if path is not None:
            if not path.is_file():
                raise ValueError(f"no such file {path}")
            files[field] = (path.name, path.read_bytes())
    job = client.submit(files=files, data={"options": args.options})
    print(f"submitted job {job['id']} ({client.base}{job['status_url']})", file=sys.stderr)
    if not args.wait:
        print(job["id"])
        return 0
    return finish(client, client.follow(job["id"]), out=args.out)


def main(argv: list[str] | None = None) -> int:
    return main_for("resem3d recon", __doc__.split("\n\n")[0], DEFAULT_URL, add_submit, run_submit, argv)


if __name__ == "__main__":
    sys.exit(main())
