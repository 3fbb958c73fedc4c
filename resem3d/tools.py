"""Small bus tools: `resem3d status` and `resem3d monitor`.

Both join the configured bus (``[bus]`` of $RESEM3D_CONFIG, RESEM3D_BUS_*), or with
``--connect ENDPOINT`` the router of a stack that `resem3d demo` or `resem3d task
run` started (they print its endpoint).
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict

from resem3d import frames
from resem3d.bus import Bus, BusConfig, load_bus_config
from resem3d.proto import common_pb2, health_pb2, keys, sensors_pb2


def open_bus(connect: list[str] | None = None) -> Bus:
    """A session on `connect` (router endpoints, as a client) or on the configured bus."""
    if connect:
        return Bus(BusConfig(mode="client", connect=list(connect), listen=[]))
    return Bus(load_bus_config())


def status(timeout_s: float = 1.0, connect: list[str] | None = None) -> int:
    """Print the live services with their pid, uptime and counters; 1 if none."""
    with open_bus(connect) as bus:
        tokens = bus.alive(keys.HEALTH_ALL, timeout_s=timeout_s)
        if not tokens:
            where = ", ".join(connect) if connect else "the configured bus"
            print(f"no live services on {where} (is `resem3d up` running? a stack started by `resem3d demo` "
                  f"or `resem3d task run` prints its router: use --connect ENDPOINT)")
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


# What `monitor` names each key (its last parts after resem3d/<robot>/ or resem3d/).
KEY_KINDS = (
    ("camera/*/rgbd", "frames"), ("camera/*/ground_truth", "ground truth"), ("joint_state", "states"),
    ("cmd/joint_velocity", "commands"), ("cmd/gripper", "gripper commands"), ("estop", "e-stops"),
    ("constraints/*", "constraints"), ("task/status", "task statuses"), ("controller/cost", "cost specs"),
    ("controller/status", "controller statuses"), ("sim/clock", "sim clock"), ("sim/episode", "episodes"),
)


def key_kind(key: str) -> str:
    """`monitor`'s name for a key ("frames", "states", ...; the key itself when unknown)."""
    parts = key.split("/")
    for pattern, name in KEY_KINDS:
        p = pattern.split("/")
        tail = parts[-len(p):]
        if len(parts) > len(p) and all(a == "*" or a == b for a, b in zip(p, tail)):
            return name
    return key


def monitor_keys(bus: Bus, seconds: float) -> dict[str, dict]:
    """Messages on every key under resem3d/ for `seconds`: {key: {count, bytes, encoding}}."""
    stats: dict[str, dict] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        size = len(sample.payload)
        with lock:
            s = stats.setdefault(key, {"count": 0, "bytes": 0, "encoding": str(sample.encoding)})
            s["count"] += 1
            s["bytes"] += size

    sub = bus.session.declare_subscriber(f"{keys.ROOT}/**", on_sample)
    try:
        time.sleep(seconds)
    finally:
        sub.undeclare()
    with lock:
        return {k: dict(v) for k, v in stats.items()}


def monitor(seconds: float, *, min_frames: int = 0, connect: list[str] | None = None) -> int:
    """Print the rate of every key that carries messages (frames, states, commands, constraints,
    statuses, ...); 1 if fewer than min_frames RGB-D frames arrived."""
    with open_bus(connect) as bus:
        stats = monitor_keys(bus, seconds)
    if not stats:
        print(f"in {seconds:.1f} s: no messages (is a stack running? --connect ENDPOINT joins the one "
              f"`resem3d demo` or `resem3d task run` started)")
        return 0 if min_frames <= 0 else 1
    print(f"in {seconds:.1f} s:")
    print(f"{'what':<20}{'key':<46}{'messages':>9}{'rate Hz':>9}{'KB/msg':>9}")
    frames_n = 0
    for key in sorted(stats, key=lambda k: (key_kind(k), k)):
        s = stats[key]
        kind = key_kind(key)
        if kind == "frames":
            frames_n += s["count"]
        print(f"{kind:<20}{key:<46}{s['count']:>9}{s['count'] / seconds:>9.1f}{s['bytes'] / s['count'] / 1024:>9.1f}")
    return 0 if frames_n >= min_frames else 1
