"""One task episode with the four services in one process, on a private bus:

    python -m resem3d.reasoner.episode mug_to_plate --seed 0 [--limit 180] [--verbose]

Starts the simulator (physics + the workcell camera; robot visuals off),
perception, controller and reasoner services as threads, sends a TaskRequest
for the simulator task (the reasoner resets the simulator to the seed and asks
for its verdict at the end), prints the task's progress and the final status
as JSON on the last line. A development and benchmarking tool: it needs the
simulator, perception and controller extras.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import threading
import time


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_episode(task: str, seed: int = 0, *, limit_s: float = 180.0, reasoner_overrides: dict | None = None,
                options: dict[str, str] | None = None, verbose: bool = False, printer=print) -> dict:
    """Run one episode; return its final status as a dict (state, failure, success, message, ...).
    `options` go into TaskRequest.options (setting, object_scale, refine, closed_loop)."""
    os.environ.setdefault("RESEM3D_RERUN", "0")
    from resem3d.bus import Bus, BusConfig
    from resem3d.controller.service import ControllerConfig, ControllerService
    from resem3d.perception.service import PerceptionConfig, PerceptionService
    from resem3d.proto import keys, tasks_pb2
    from resem3d.reasoner.service import ReasonerConfig, ReasonerService
    from resem3d.simulator.service import SimulatorConfig, SimulatorService

    port = _free_port()
    buses = [Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))]

    def peer() -> Bus:
        buses.append(Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"])))
        return buses[-1]

    stop = threading.Event()
    services = []

    def start(svc):
        svc.start()
        services.append(svc)

        def loop():
            while not stop.is_set():
                try:
                    delay = svc.tick()
                except Exception:  # keep the episode going; the log says what broke
                    logging.getLogger("resem3d.episode").exception("%s tick failed", svc.name)
                    delay = 1.0
                stop.wait(0.05 if delay is None else delay)

        threading.Thread(target=loop, daemon=True, name=f"{svc.name}-loop").start()
        return svc

    t0 = time.monotonic()
    final: dict = {}
    try:
        start(SimulatorService(SimulatorConfig(task=task, seed=seed, robot_visuals="none"), buses[0]))
        start(PerceptionService(PerceptionConfig(), peer()))
        start(ControllerService(ControllerConfig(), peer()))
        from resem3d import config as cfg

        overrides = {"table_height": 0.0, "request_timeout_s": 60.0, **(reasoner_overrides or {})}
        start(ReasonerService(cfg.build(ReasonerConfig, "reasoner", overrides), peer()))
        client = peer()
        done = threading.Event()
        last: dict = {}

        def on_status(m) -> None:
            key = (m.state, m.stage, tuple((s.state, s.attempts) for s in m.subtasks))
            if verbose and last.get("key") != key:
                running = [s for s in m.subtasks if s.state == tasks_pb2.RUNNING]
                what = f"{running[0].index}: {running[0].description} (try {running[0].attempts})" if running else ""
                printer(f"[{time.monotonic() - t0:6.1f} s, sim {m.header.sim_time:6.2f} s] "
                        f"{tasks_pb2.RunState.Name(m.state)} {m.stage} {what} {m.message[:160]}")
            last["key"], last["msg"] = key, m
            if m.state in (tasks_pb2.SUCCEEDED, tasks_pb2.FAILED, tasks_pb2.CANCELLED):
                done.set()

        client.subscribe(keys.task_status("panda"), tasks_pb2.TaskStatus, on_status)
        time.sleep(1.0)
        client.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id=f"{task}-{seed}", env=task, seed=seed,
                                                                 options=dict(options or {})),
                       tasks_pb2.TaskStatus, timeout_s=10.0)
        done.wait(limit_s)
        m = last.get("msg")
        final = {"task": task, "seed": seed, "wall_s": round(time.monotonic() - t0, 1),
                 "state": tasks_pb2.RunState.Name(m.state) if m else "TIMEOUT",
                 "failure": tasks_pb2.FailureCause.Name(m.failure) if m and m.failure else "",
                 "success": bool(m.success_check) if m else False,
                 "sim_time": m.header.sim_time if m else 0.0, "message": m.message if m else "no status",
                 "attempts": sum(s.attempts for s in m.subtasks) if m else 0}
    finally:
        stop.set()
        for svc in reversed(services):
            try:
                svc.stop()
            except Exception:
                pass
        for bus in reversed(buses):
            try:
                bus.close()
            except Exception:
                pass
    return final


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m resem3d.reasoner.episode", description=__doc__.split("\n\n")[0])
    parser.add_argument("task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=float, default=180.0, help="wall seconds for the task")
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a reasoner setting")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a TaskRequest option: setting, object_scale, refine, closed_loop")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.verbose:
        logging.getLogger("resem3d.reasoner.grounding").setLevel(logging.INFO)
    from resem3d import config as cfg

    overrides = cfg.parse_overrides(args.set)
    result = run_episode(args.task, args.seed, limit_s=args.limit, reasoner_overrides=overrides,
                         options=cfg.parse_overrides(args.option), verbose=args.verbose)
    print(json.dumps(result))
    return 0 if result.get("success") else 1


if __name__ == "__main__":
    raise SystemExit(main())
