"""`resem3d bench transport`: RGB-D frames between two processes.

A publisher process sends 640x480 RGB + uint16 depth at 30 Hz; this process
subscribes and measures latency (receive time minus the send time stamped in
the frame; one machine, one clock), rate and loss. Two paths run in the same
invocation, in alternating blocks so that machine load affects both alike:
  - project: RgbdFrame messages through resem3d.bus (pixels as wire blobs,
    typed decode and checks, zero-copy numpy views of the images; see resem3d.wire);
  - raw: plain Zenoh put/subscribe of the same bytes, send time in the first 8.
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from resem3d import frames
from resem3d.bench import common
from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
from resem3d.proto import keys, sensors_pb2

KEY_TYPED = keys.rgbd("bench", "transport")
KEY_RAW = "resem3d/bench/transport/raw"


def make_images(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    color = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = rng.integers(300, 3000, (height, width), dtype=np.uint16)
    return color, depth


def publish(mode: str, endpoint: str, rate_hz: float, count: int, width: int, height: int) -> int:
    """The publisher process: wait for the subscriber, send `count` frames at `rate_hz`."""
    color, depth = make_images(width, height)
    intrinsics = sensors_pb2.CameraIntrinsics(fx=600, fy=600, cx=width / 2, cy=height / 2,
                                              width=width, height=height)
    config = BusConfig(connect=[endpoint], listen=[])
    with Bus(config) as bus:
        if mode == "typed":
            pub = bus.publisher(KEY_TYPED, sensors_pb2.RgbdFrame)
            matching = lambda: pub.has_subscribers  # noqa: E731
        else:
            raw = bus.session.declare_publisher(KEY_RAW, congestion_control=zenoh.CongestionControl.BLOCK)
            matching = lambda: raw.matching_status.matching  # noqa: E731
        deadline = time.monotonic() + 10
        while not matching() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        payload = bytearray(color.tobytes() + depth.tobytes())
        msg = frames.rgbd_message(color, depth, camera="transport", intrinsics=intrinsics,
                                  camera_pose=np.eye(4), sim_time=0.0, seq=0)
        start = time.monotonic()
        for seq in range(count):
            target = start + seq / rate_hz
            delay = target - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.time_ns()
            if mode == "typed":
                # A fixed camera: the frame's description is built once, the header per frame.
                msg.header.seq, msg.header.sim_time, msg.header.wall_time_ns = seq, seq / rate_hz, now
                pub.put(msg, blobs=frames.rgbd_blobs(color, depth))
            else:
                payload[:16] = struct.pack("<qq", now, seq)
                raw.put(bytes(payload))
        time.sleep(0.5)
    return 0


def run_block(mode: str, rate_hz: float, seconds: float, width: int, height: int) -> dict:
    """Start a publisher process for one block and collect what arrives."""
    endpoint = free_loopback_endpoint()
    count = int(round(rate_hz * seconds))
    latencies: list[float] = []
    arrivals: list[float] = []
    seqs: set[int] = set()
    lock = threading.Lock()

    def on_typed(frame: sensors_pb2.RgbdFrame, blobs: dict) -> None:
        now = time.time_ns()
        frames.image_array(frame.color, blobs["color.data"])
        frames.image_array(frame.depth, blobs["depth.data"])
        with lock:
            latencies.append((now - frame.header.wall_time_ns) / 1e6)
            arrivals.append(time.monotonic())
            seqs.add(frame.header.seq)

    def on_raw(sample: zenoh.Sample) -> None:
        # Stamped once the bytes are in hand, as the typed path is (its decode runs before the callback).
        data = sample.payload.to_bytes()
        sent, seq = struct.unpack_from("<qq", data)
        now = time.time_ns()
        with lock:
            latencies.append((now - sent) / 1e6)
            arrivals.append(time.monotonic())
            seqs.add(seq)

    with Bus(BusConfig(connect=[], listen=[endpoint])) as bus:
        if mode == "typed":
            bus.subscribe(KEY_TYPED, sensors_pb2.RgbdFrame, on_typed, blobs=frames.RGBD_BLOBS)
        else:
            bus.session.declare_subscriber(KEY_RAW, on_raw)
        proc = subprocess.run([sys.executable, "-m", "resem3d.bench.transport", "--role", "publisher",
                               "--mode", mode, "--endpoint", endpoint, "--rate", str(rate_hz),
                               "--count", str(count), "--width", str(width), "--height", str(height)],
                              timeout=seconds + 60, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"publisher failed:\n{proc.stderr[-2000:]}")
        decode_errors = bus.counters.get("decode_errors", 0)
    with lock:
        span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else float("nan")
        return {"sent": count, "received": len(seqs), "latencies": list(latencies),
                "fps": (len(arrivals) - 1) / span if len(arrivals) > 1 else 0.0,
                "decode_errors": decode_errors}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench transport", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="2 blocks of 3 s per path instead of 2 of 10 s")
    parser.add_argument("--out", default=None)
    parser.add_argument("--seconds", type=float, default=None, help="seconds per block")
    parser.add_argument("--blocks", type=int, default=2, help="blocks per path, alternating")
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--role", choices=["bench", "publisher"], default="bench", help=argparse.SUPPRESS)
    parser.add_argument("--mode", choices=["typed", "raw"], default="typed", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", default="", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "publisher":
        return publish(args.mode, args.endpoint, args.rate, args.count, args.width, args.height)

    seconds = args.seconds or (3.0 if args.quick else 10.0)
    blocks = {"typed": [], "raw": []}
    for _ in range(args.blocks):
        for mode in ("raw", "typed"):
            blocks[mode].append(run_block(mode, args.rate, seconds, args.width, args.height))

    def summary(mode: str) -> dict:
        runs = blocks[mode]
        lat = [x for r in runs for x in r["latencies"]]
        return {"fps": float(np.median([r["fps"] for r in runs])),
                "lost": int(sum(r["sent"] - r["received"] for r in runs)),
                "p50_ms": common.percentile(lat, 50), "p99_ms": common.percentile(lat, 99),
                "decode_errors": int(sum(r["decode_errors"] for r in runs))}

    typed, raw = summary("typed"), summary("raw")
    figures = {
        "fps": typed["fps"], "lost": typed["lost"], "p50_ms": typed["p50_ms"], "p99_ms": typed["p99_ms"],
        "raw_fps": raw["fps"], "raw_lost": raw["lost"], "raw_p50_ms": raw["p50_ms"], "raw_p99_ms": raw["p99_ms"],
        "overhead_p50_ratio": typed["p50_ms"] / raw["p50_ms"] if raw["p50_ms"] else None,
        "decode_errors": typed["decode_errors"],
    }
    params = {"width": args.width, "height": args.height, "rate_hz": args.rate, "seconds_per_block": seconds,
              "blocks_per_path": args.blocks, "frame_bytes": args.width * args.height * 5,
              "transport": "zenoh peer-to-peer tcp on loopback, shared memory on"}
    res = common.result("transport", params, figures)
    common.print_table([(k, v) for k, v in figures.items()])
    print(f"wrote {common.write(res, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
