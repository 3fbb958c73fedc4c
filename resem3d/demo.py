"""`resem3d demo` (`make demo`): the main job, offline.

Starts the whole stack locally, checks that RGB-D frames and joint states flow
from the simulator through the bus, and stops it. (The task program's demo
replaces this once the reasoner service is enabled.)
"""

from __future__ import annotations

import argparse
import socket
import sys
import threading

from resem3d import launcher
from resem3d.services import SERVICES

FIRST_FRAME_TIMEOUT_S = 60.0


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d demo", description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to watch the bus")
    args = parser.parse_args(argv)
    if not any(s.name == "simulator" for s in SERVICES):
        print("resem3d demo: the simulator service is not enabled in this checkout", file=sys.stderr)
        return 1
    from resem3d.bus import Bus, BusConfig
    from resem3d.tools import monitor_counts

    endpoint = _free_endpoint()
    stack = launcher.Stack(list(SERVICES), router_endpoint=endpoint)
    stack.start()
    try:
        missing = stack.wait_ready()
        if missing:
            dead = stack.first_exited()
            print(f"resem3d demo: {', '.join(missing)} did not start", file=sys.stderr)
            if dead:
                print(f"--- {dead.log_path} ---\n{dead.tail()}", file=sys.stderr)
            return 1
        print(f"stack up: {', '.join(['router', *(s.name for s in SERVICES)])}; logs in {stack.run_dir / 'logs'}")
        with Bus(BusConfig(connect=[endpoint])) as bus:
            # The simulator's first rendered frame compiles its shaders (5-10 s here).
            first = monitor_counts(bus, FIRST_FRAME_TIMEOUT_S, until_first_frame=True)
            if first["rgbd"] == 0:
                print(f"resem3d demo: no RGB-D frame within {FIRST_FRAME_TIMEOUT_S:.0f} s", file=sys.stderr)
            counts = monitor_counts(bus, args.seconds)
        print(f"in {args.seconds:.1f} s: {counts['rgbd']} RGB-D frames ({counts['rgbd'] / args.seconds:.1f} Hz), "
              f"{counts['joint_state']} joint states ({counts['joint_state'] / args.seconds:.1f} Hz), "
              f"{counts['decode_errors']} undecodable payloads")
        ok = counts["rgbd"] > 0 and counts["joint_state"] > 0 and counts["decode_errors"] == 0
        print("frames flow: " + ("yes" if ok else "NO"))
        return 0 if ok else 1
    finally:
        stack.stop()
