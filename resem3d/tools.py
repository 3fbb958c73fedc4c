"""Small bus tools: `resem3d status` and `resem3d monitor`."""

from __future__ import annotations

import threading
import time
from collections import defaultdict

from resem3d import frames
from resem3d.bus import Bus, load_bus_config
from resem3d.proto import common_pb2, health_pb2, keys, sensors_pb2


def status(timeout_s: float = 1.0) -> int:
    """Print the live services with their pid, uptime and counters; 1 if none."""
    with Bus(load_bus_config()) as bus:
        tokens = bus.alive(keys.HEALTH_ALL, timeout_s=timeout_s)
        if not tokens:
            print("no live services (is `resem3d up` running?)")
            return 1
        print(f"{'service':<16}{'state':<10}{'pid':>8}{'uptime_s':>10}  counters")
        for token in tokens:
            name = token.rsplit("/", 1)[-1]
            try:
                h = bus.request(token, common_pb2.Header(), health_pb2.Health, timeout_s=timeout_s)
                uptime = (time.time_ns() - h.started_wall_ns) / 1e9
                counters = ", ".join(f"{k}={v:g}" for k, v in sorted(h.counters.items()))
                print(f"{name:<16}{h.state:<10}{h.pid:>8}{uptime:>10.1f}  {counters}")
            except (TimeoutError, RuntimeError) as exc:
                print(f"{name:<16}{'alive':<10}{'?':>8}{'?':>10}  ({exc})")
    return 0


def monitor_counts(bus: Bus, seconds: float, *, until_first_frame: bool = False) -> dict[str, int]:
    """Count RGB-D frames and joint states on any robot and camera for `seconds`
    (or until the first RGB-D frame, with `until_first_frame`)."""
    counts: dict[str, int] = defaultdict(int)
    lock = threading.Lock()
    first_frame = threading.Event()

    def counter(key: str):
        def on_msg(*_msg) -> None:
            with lock:
                counts[key] += 1
            if key == "rgbd":
                first_frame.set()
        return on_msg

    before = bus.counters.get("decode_errors", 0)
    subs = [bus.subscribe(f"{keys.ROOT}/*/camera/*/rgbd", sensors_pb2.RgbdFrame, counter("rgbd"),
                          blobs=frames.RGBD_BLOBS),
            bus.subscribe(f"{keys.ROOT}/*/joint_state", sensors_pb2.JointState, counter("joint_state"))]
    if until_first_frame:
        first_frame.wait(seconds)
    else:
        time.sleep(seconds)
    for sub in subs:
        sub.undeclare()
    with lock:
        result = dict(counts)
    result.setdefault("rgbd", 0)
    result.setdefault("joint_state", 0)
    result["decode_errors"] = bus.counters.get("decode_errors", 0) - before
    return result


def monitor(seconds: float, *, min_frames: int = 0) -> int:
    """Print the rates of RGB-D frames and joint states; 1 if fewer than min_frames frames."""
    with Bus(load_bus_config()) as bus:
        counts = monitor_counts(bus, seconds)
    print(f"in {seconds:.1f} s: {counts['rgbd']} RGB-D frames ({counts['rgbd'] / seconds:.1f} Hz), "
          f"{counts['joint_state']} joint states ({counts['joint_state'] / seconds:.1f} Hz), "
          f"{counts['decode_errors']} undecodable payloads")
    return 0 if counts["rgbd"] >= min_frames else 1
