"""``resem3d task``: give the running reasoner a task and follow it.

    resem3d task run "Put the pen into the pen holder."          # as the scene is
    resem3d task run --env pen_into_holder --seed 3               # reset the simulator first
    resem3d task cancel
    resem3d task episode mug_to_plate --seed 0                   # the four services on a private bus

``run`` starts the whole stack locally when no reasoner is on the configured bus
(not with --connect or --no-start; it stops the stack at the end), prints each change of the task's state, stage and subtasks and exits 0
when the task succeeded (and, with --env, the simulator agrees), 1 when it
failed (the cause on stderr, e.g. ``SERVICE_LOST: controller`` when a service
died; ``SERVICE_LOST: reasoner`` when the reasoner itself did), 2 when no
reasoner answered within --request-timeout. On a stack that is already running
the request is sent again until the reasoner answers or that timeout passes (a
reasoner that has just started may not be reachable yet); a repeated request
carries the same task id, so it never starts a second task. The bus settings
are the usual ones (``[bus]`` of $RESEM3D_CONFIG, RESEM3D_BUS_*), or --connect.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from resem3d.proto import keys, tasks_pb2

FINAL = (tasks_pb2.SUCCEEDED, tasks_pb2.FAILED, tasks_pb2.CANCELLED)


def _bus(connect: list[str]):
    from resem3d.bus import Bus, BusConfig, load_bus_config

    if connect:
        return Bus(BusConfig(mode="client", connect=connect, listen=[]))
    return Bus(load_bus_config())


def _line(m: tasks_pb2.TaskStatus) -> str:
    running = [s for s in m.subtasks if s.state == tasks_pb2.RUNNING]
    what = f" | {running[0].index}. {running[0].description} (try {running[0].attempts})" if running else ""
    fail = f" | {tasks_pb2.FailureCause.Name(m.failure)}" if m.failure else ""
    msg = f" | {m.message}" if m.message else ""
    return (f"[episode {m.episode} sim {m.header.sim_time:7.2f} s] {tasks_pb2.RunState.Name(m.state)} "
            f"{m.stage}{what}{fail}{msg}")


def _ask(bus, req: tasks_pb2.TaskRequest, timeout_s: float) -> tasks_pb2.TaskStatus:
    """Send `req` to the reasoner, again and again until it answers or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        try:
            return bus.request(keys.REASONER_TASK, req, tasks_pb2.TaskStatus, timeout_s=max(0.2, min(left, 2.0)))
        except TimeoutError:
            if deadline - time.monotonic() <= 0.05:
                raise TimeoutError(f"no reply on {keys.REASONER_TASK} within {timeout_s:g} s "
                                   "(is the reasoner running?)") from None
            time.sleep(0.2)


def _open(connect: list[str]):
    try:
        return _bus(connect)
    except Exception as exc:  # zenoh raises its own error type when no endpoint answers
        print(f"resem3d task: cannot join the bus ({', '.join(connect) or 'configured endpoints'}): {exc}",
              file=sys.stderr)
        return None


def _start_stack_if_needed(bus, args):
    """Without a live reasoner on the bus, start the whole stack locally (offline
    settings of configs/demo.toml unless $RESEM3D_CONFIG says otherwise).
    Returns (bus to use, Stack to stop at the end, or None)."""
    import os

    from resem3d import launcher
    from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
    from resem3d.demo import DEMO_CONFIG
    from resem3d.services import LOOP_SERVICES as SERVICES

    if keys.health("reasoner") in bus.alive(keys.health("reasoner"), timeout_s=1.0):
        return bus, None
    bus.close()
    print("no reasoner on the bus: starting the stack locally", flush=True)
    os.environ.setdefault("RESEM3D_CONFIG", str(DEMO_CONFIG))
    args.robot = _select_robot(args.robot)
    endpoint = free_loopback_endpoint()
    stack = launcher.Stack(list(SERVICES), router_endpoint=endpoint)
    stack.start()
    missing = stack.wait_ready()
    if missing:
        dead = stack.first_exited()
        stack.stop()
        raise RuntimeError(f"{', '.join(missing)} did not start" + (f":\n{dead.tail()}" if dead else ""))
    print(f"stack up; logs in {stack.run_dir / 'logs'}; rerun recording {stack.run_dir}/*.rrd", flush=True)
    print(f"router: {endpoint} (inspect with `resem3d status --connect {endpoint}`, "
          f"`resem3d monitor --connect {endpoint}`)", flush=True)
    client = Bus(BusConfig(connect=[endpoint]))
    # a request sent before the router has told this new session about the reasoner's queryable
    # gets no reply (seen once from a fresh clone): wait until the reasoner is seen from here
    if not any(keys.health("reasoner") in client.alive(keys.health("reasoner"), timeout_s=0.5) for _ in range(10)):
        client.close()
        stack.stop()
        raise RuntimeError("the reasoner started but is not reachable on the local router")
    return client, stack


SERVICES_WITH_A_ROBOT = ("simulator", "perception", "controller", "reasoner")
KNOWN_ROBOTS = ("panda", "ur5e")


def _select_robot(robot: str | None) -> str:
    """The robot of the stack this command starts: `--robot`, else the configuration's
    ([simulator] robot), else the Panda. Every service runs it (RESEM3D_<SERVICE>_ROBOT); an
    environment variable that names another robot for one of them is an error, at once."""
    import os

    from resem3d import launcher

    robot = robot or launcher._robot()
    if robot not in KNOWN_ROBOTS:
        raise RuntimeError(f"--robot {robot!r} is not valid: expected one of {list(KNOWN_ROBOTS)}")
    for svc in SERVICES_WITH_A_ROBOT:
        env = f"RESEM3D_{svc.upper()}_ROBOT"
        if os.environ.get(env, robot) != robot:
            raise RuntimeError(f"--robot {robot} but {env}={os.environ[env]}: the stack would run two robots")
        os.environ[env] = robot
    return robot


def _stack_robot(bus, timeout_s: float = 3.0) -> str | None:
    """The robot whose joint states the running stack publishes (None: none within `timeout_s`)."""
    from resem3d.proto import sensors_pb2

    seen: list[str] = []
    for name in KNOWN_ROBOTS:
        bus.subscribe(keys.joint_state(name), sensors_pb2.JointState, lambda _m, n=name: seen.append(n))
    deadline = time.monotonic() + timeout_s
    while not seen and time.monotonic() < deadline:
        time.sleep(0.05)
    return seen[0] if seen else None


def _run(args) -> int:
    bus = _open(args.connect)
    if bus is None:
        return 2
    stack = None
    if not args.no_start and not args.connect:  # an explicit --connect names the bus to use as it is
        try:
            bus, stack = _start_stack_if_needed(bus, args)
        except RuntimeError as exc:
            print(f"resem3d task: {exc}", file=sys.stderr)
            return 2
    try:
        done = threading.Event()
        last: dict = {}
        task_id = args.id or f"cli-{int(time.time())}"
        # the robot the running stack drives: the default of --robot, and with a simulator task it must
        # be the one asked for, or the command says so now
        running = _stack_robot(bus) if (args.robot is None or args.env) else None
        robot = args.robot = args.robot or running or "panda"
        if args.env:
            if running is not None and running != robot:
                print(f"resem3d task: the running stack drives the {running}, not the {robot} (--robot); "
                      f"stop it, or run with --robot {running}", file=sys.stderr)
                return 2

        def on_status(m: tasks_pb2.TaskStatus) -> None:
            if m.task_id != task_id:
                return
            key = (m.state, m.stage, tuple((s.state, s.attempts) for s in m.subtasks))
            if last.get("key") != key:
                print(_line(m), flush=True)
            last["key"], last["msg"] = key, m
            if m.state in FINAL:
                done.set()

        bus.subscribe(keys.task_status(robot), tasks_pb2.TaskStatus, on_status)
        reasoner = {"seen": False, "lost": False}

        def on_reasoner(_key: str, alive: bool) -> None:
            if alive:
                reasoner["seen"] = True
            elif reasoner["seen"]:
                reasoner["lost"] = True
                done.set()

        bus.watch(keys.health("reasoner"), on_reasoner)
        req = tasks_pb2.TaskRequest(task_id=task_id, instruction=args.instruction or "", env=args.env or "",
                                    seed=args.seed)
        for pair in args.option:
            key, sep, value = pair.partition("=")
            if not sep:
                print(f"resem3d task: --option {pair!r}: expected KEY=VALUE", file=sys.stderr)
                return 2
            req.options[key.strip()] = value.strip()
        try:
            reply = _ask(bus, req, args.request_timeout)
        except (TimeoutError, RuntimeError) as exc:
            print(f"resem3d task: {exc}", file=sys.stderr)
            return 2
        if reply.state == tasks_pb2.FAILED:
            print(f"resem3d task: refused: {reply.message}", file=sys.stderr)
            return 1
        print(f"task {reply.task_id} accepted", flush=True)
        if args.no_wait:
            return 0
        if not done.wait(args.timeout):
            print(f"resem3d task: no final status within {args.timeout:g} s", file=sys.stderr)
            return 1
        m = last.get("msg")
        if m is None or m.state not in FINAL:
            print("resem3d task: failed: SERVICE_LOST: reasoner", file=sys.stderr)
            return 1
        ok = m.state == tasks_pb2.SUCCEEDED and (m.success_check or not args.env)
        if not ok:
            cause = tasks_pb2.FailureCause.Name(m.failure) if m.failure else tasks_pb2.RunState.Name(m.state)
            text = m.message if m.message.startswith(f"{cause}:") else f"{cause}: {m.message}" if m.message else cause
            print(f"resem3d task: failed: {text}", file=sys.stderr)
        return 0 if ok else 1
    finally:
        bus.close()
        if stack is not None:
            stack.stop()


def _cancel(args) -> int:
    bus = _open(args.connect)
    if bus is None:
        return 2
    try:
        reply = _ask(bus, tasks_pb2.TaskRequest(options={"cancel": "true"}), args.request_timeout)
        print(_line(reply))
        return 0
    except (TimeoutError, RuntimeError) as exc:
        print(f"resem3d task: {exc}", file=sys.stderr)
        return 2
    finally:
        bus.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d task", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="start a task on the running reasoner and follow it")
    run.add_argument("instruction", nargs="?", default="", help="empty with --env: the task's own instruction")
    run.add_argument("--env", default="", help="simulator task to reset to first")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--id", default="")
    run.add_argument("--robot", choices=KNOWN_ROBOTS, default=None,
                     help="the arm (default: the running stack's, else the configuration's, else panda)")
    run.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the end")
    run.add_argument("--no-wait", action="store_true")
    run.add_argument("--no-start", action="store_true",
                     help="fail instead of starting the stack when no reasoner is running")
    run.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                     help="TaskRequest option: setting, object_scale, refine, closed_loop")
    cancel = sub.add_parser("cancel", help="cancel the running task")
    ep = sub.add_parser("episode", help="run one simulator task with the four services on a private bus "
                                             "(the controller a process of its own)")
    ep.add_argument("task")
    ep.add_argument("--seed", type=int, default=0)
    ep.add_argument("--limit", type=float, default=180.0)
    for p in (run, cancel):
        p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="router endpoint (default: the bus configuration)")
        p.add_argument("--request-timeout", type=float, default=10.0)
    args = parser.parse_args(argv)
    if args.command == "run":
        if not args.instruction and not args.env:
            parser.error("give an instruction or --env")
        return _run(args)
    if args.command == "cancel":
        return _cancel(args)
    from resem3d.reasoner.episode import main as episode_main

    return episode_main([args.task, "--seed", str(args.seed), "--limit", str(args.limit), "--verbose"])


if __name__ == "__main__":
    sys.exit(main())
