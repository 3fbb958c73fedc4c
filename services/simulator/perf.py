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
    p.add_argument("--robot-visuals", default="full", choices=["full", "simple", "none"])
    p.add_argument("--service", type=float, default=0.0, metavar="CAMERA_HZ",
                   help="measure the real-time service at this camera rate instead")
    a = p.parse_args(argv)
    if a.service:
        print(json.dumps(measure_service(a.width, a.height, a.service, a.seconds, a.robot_visuals)))
    else:
        print(json.dumps(measure(a.width, a.height, a.seconds, a.robot_visuals)))
    return 0



def measure_service(width: int, height: int, camera_hz: float, seconds: float = 8.0,
                    robot_visuals: str = "full") -> dict:
    """The real-time service in this process, frames counted by a subscriber on a second session."""
    import socket
    import threading

    from resem3d.bus import Bus, BusConfig
    from resem3d.proto import keys, sensors_pb2

    from .service import SimulatorConfig, SimulatorService

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sim_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    client = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    svc = SimulatorService(SimulatorConfig(width=width, height=height, camera_hz=camera_hz, mode="realtime",
                                           robot_visuals=robot_visuals), sim_bus)
    svc.start()
    frames: list[float] = []
    lat: list[float] = []
    client.subscribe(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame,
                     lambda m: (frames.append(time.perf_counter()), lat.append(time.time_ns() - m.header.wall_time_ns)))
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            d = svc.tick()
            if d:
                time.sleep(d)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    time.sleep(2.0)                  # pipeline compilation, warm-up
    n0, t0, sim0 = len(frames), time.perf_counter(), svc.engine.sim_time
    time.sleep(seconds)
    n1, t1, sim1 = len(frames), time.perf_counter(), svc.engine.sim_time
    stop.set()
    t.join(2)
    svc.stop()
    client.close()
    sim_bus.close()
    return {"width": width, "height": height, "camera_hz": camera_hz, "robot_visuals": robot_visuals,
            "received_fps": (n1 - n0) / (t1 - t0), "realtime_factor": (sim1 - sim0) / (t1 - t0),
            "latency_ms_p50": float(np.median(lat[n0:n1]) / 1e6) if n1 > n0 else None}


if __name__ == "__main__":
    raise SystemExit(main())
