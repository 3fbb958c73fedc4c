"""Measure the simulator's camera rate: control steps plus rendering, read-back
and RGB-D message encoding, as the real-time service does them.

    python -m resem3d.simulator.perf --width 640 --height 480 --seconds 5
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def measure(width: int, height: int, seconds: float = 5.0, robot_visuals: str = "full",
            task: str = "mug_to_plate") -> dict:
    from . import messages
    from .engine import EngineConfig, SimEngine

    sim = SimEngine(EngineConfig(width=width, height=height, robot_visuals=robot_visuals))
    sim.reset(task, 0)
    t0 = time.perf_counter()
    sim.capture("front")     # pipeline compilation
    first = time.perf_counter() - t0
    n, times = 0, []
    v = np.zeros(len(sim.robot.arm_idx))
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t = time.perf_counter()
        sim.step(v)
        frame = sim.capture("front")
        messages.rgbd(frame, n)
        times.append(time.perf_counter() - t)
        n += 1
    times = np.array(times)
    return {"width": width, "height": height, "robot_visuals": robot_visuals, "frames": n,
            "fps": float(n / times.sum()), "frame_ms_p50": float(np.median(times) * 1e3),
            "frame_ms_p90": float(np.percentile(times, 90) * 1e3), "first_capture_s": first}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m resem3d.simulator.perf")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--robot-visuals", default="full", choices=["full", "none"])
    a = p.parse_args(argv)
    print(json.dumps(measure(a.width, a.height, a.seconds, a.robot_visuals)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
