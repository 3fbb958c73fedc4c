"""`resem3d sim`: build a task's scene and save what a camera sees.

    resem3d sim --task mug_to_plate --seed 0 --save frame.png

writes ``frame.png`` (RGB), ``frame_depth.png`` (16-bit, millimetres, 0 = no
depth), ``frame_intrinsics.json`` (fx, fy, cx, cy, width, height and the
camera-to-world ``camera_pose``, OpenCV axes; what `resem3d recon submit`
reads beside the image) and ``frame_seg.png`` (each object part in its own colour) and prints
the segmentation legend and the task's success check. ``--demo`` runs the
scripted expert first (ground-truth IK, not the pipeline).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="resem3d sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="mug_to_plate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robot", default="panda", choices=["panda", "ur5e"])
    p.add_argument("--camera", default="front")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--setting", default="static", choices=["static", "disturbance"])
    p.add_argument("--scale", type=float, default=1.0, help="object scale (0.25..2)")
    p.add_argument("--noise", action="store_true", help="apply the depth noise model")
    p.add_argument("--demo", action="store_true", help="run the scripted expert before saving")
    p.add_argument("--save", default="frame.png", help="RGB output; _depth and _seg files go beside it")
    p.add_argument("--list", action="store_true", help="list the tasks and exit")
    return p


def palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    colours = rng.integers(40, 256, size=(n, 3), dtype=np.uint8)
    colours[0] = 0
    return colours


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from .tasks import task_names

    if args.list:
        print("\n".join(task_names()))
        return 0
    if args.task not in task_names():
        print(f"resem3d sim: unknown task {args.task!r}; known: {', '.join(task_names())}", file=sys.stderr)
        return 2
    import cv2

    from . import vulkan
    from .engine import EngineConfig, SimEngine
    from .scripted import Expert

    try:
        sim = SimEngine(EngineConfig(robot=args.robot, cameras=[args.camera], width=args.width,
                                     height=args.height, depth_noise=args.noise))
    except vulkan.VulkanMissing as exc:
        print(f"resem3d sim: {exc}", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"resem3d sim: {exc}", file=sys.stderr)
        return 2
    info = sim.reset(args.task, args.seed, setting=args.setting, object_scale=args.scale)
    if args.demo:
        sim.task.demo(Expert(sim))
    frame = sim.capture(args.camera)
    out = Path(args.save)
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.with_suffix("")
    cv2.imwrite(str(out), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(f"{stem}_depth.png", np.clip(np.round(frame.depth * 1000), 0, 65535).astype(np.uint16))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = frame.rotation, frame.position
    Path(f"{stem}_intrinsics.json").write_text(json.dumps(
        {**{k: float(v) for k, v in frame.intrinsics.items() if k in ("fx", "fy", "cx", "cy")},
         "width": int(frame.intrinsics["width"]), "height": int(frame.intrinsics["height"]),
         "camera_pose": pose.tolist()}, indent=2) + "\n")
    labels = sim.label_parts()
    ids = sorted(labels)
    lut = {i: k + 1 for k, i in enumerate(ids)}
    dense = np.vectorize(lambda v: lut.get(int(v), 0), otypes=[np.int64])(frame.ids) if frame.ids.size else frame.ids
    colours = palette(len(ids) + 1)
    cv2.imwrite(f"{stem}_seg.png", cv2.cvtColor(colours[dense], cv2.COLOR_RGB2BGR))
    print(f"{info.task} seed {info.seed}: {info.instruction}")
    print(f"wrote {out}, {stem}_depth.png, {stem}_intrinsics.json, {stem}_seg.png ({args.width}x{args.height}, camera {args.camera})")
    present = set(np.unique(frame.ids).tolist())
    for i in ids:
        obj, part = labels[i]
        if i in present:
            r, g, b = colours[lut[i]]
            print(f"  id {i:3d}  rgb({r:3d},{g:3d},{b:3d})  {obj}/{part}")
    ok, details = sim.evaluate()
    print(f"success: {ok}  " + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in details.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
