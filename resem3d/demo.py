"""`resem3d demo` (`make demo`): the main job, offline.

Starts the whole stack locally (router, simulator, perception, controller,
reasoner; settings from configs/demo.toml), runs one household and one
chemistry-lab task through the reasoner with the offline backends (template
planner, oracle vision from the simulator's ground truth), prints what
happened (subtasks, constraints, times, the simulator's success check), leaves
a rerun recording under runs/<recording id>/, and exits 0 only when every task
succeeded by the simulator's own check.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from resem3d import launcher
from resem3d.services import LOOP_SERVICES as SERVICES

DEMO_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "demo.toml"
DEFAULT_TASKS = ("mug_to_plate", "flask_onto_stirrer")   # one household, one chemistry lab
FIRST_FRAME_TIMEOUT_S = 90.0
FINAL_STATES = ("SUCCEEDED", "FAILED", "CANCELLED")


@dataclass
class Episode:
    task: str
    seed: int
    state: str = "TIMEOUT"
    success_check: bool = False
    failure: str = ""
    message: str = ""
    sim_time: float = 0.0
    wall_s: float = 0.0
    subtasks: list[tuple[str, str, int]] = field(default_factory=list)   # description, state, attempts
    constraints: dict[str, str] = field(default_factory=dict)           # id -> kind

    @property
    def ok(self) -> bool:
        return self.state == "SUCCEEDED" and self.success_check


def run_task(bus, task: str, seed: int, *, robot: str, timeout_s: float, printer=print) -> Episode:
    """Send one TaskRequest to the reasoner and follow it to its end."""
    from resem3d.proto import constraints_pb2, keys, tasks_pb2

    episode = Episode(task, seed)
    task_id = f"demo-{task}-{seed}-{int(time.time())}"
    done = threading.Event()
    lock = threading.Lock()
    last_line = [""]

    def on_status(m: tasks_pb2.TaskStatus) -> None:
        if m.task_id != task_id:
            return
        with lock:
            episode.state = tasks_pb2.RunState.Name(m.state)
            episode.success_check = m.success_check
            episode.failure = tasks_pb2.FailureCause.Name(m.failure) if m.failure else ""
            episode.message = m.message
            episode.sim_time = m.header.sim_time
            episode.subtasks = [(s.description, tasks_pb2.RunState.Name(s.state), s.attempts) for s in m.subtasks]
            running = [s for s in m.subtasks if s.state == tasks_pb2.RUNNING]
            line = f"  [{task} episode {m.episode} sim {m.header.sim_time:6.1f} s] {episode.state} {m.stage}" + (
                f": {running[0].index + 1}. {running[0].description}" if running else "")
        if line != last_line[0]:
            last_line[0] = line
            printer(line)
        if episode.state in FINAL_STATES:
            done.set()

    def on_constraints(m: constraints_pb2.ConstraintSet) -> None:
        with lock:
            for p in m.points:
                episode.constraints[p.id] = constraints_pb2.ConstraintKind.Name(p.kind).lower()

    subs = [bus.subscribe(keys.task_status(robot), tasks_pb2.TaskStatus, on_status),
            bus.subscribe(keys.constraints(robot, task_id), constraints_pb2.ConstraintSet, on_constraints)]
    start = time.monotonic()
    try:
        reply = request_task(bus, tasks_pb2.TaskRequest(task_id=task_id, env=task, seed=seed), timeout_s=30.0)
        if reply is None:
            episode.state, episode.message = "FAILED", "the reasoner did not answer the task request within 60 s"
            return episode
        if reply.state == tasks_pb2.FAILED:
            episode.state, episode.message = "FAILED", f"refused: {reply.message}"
            return episode
        if not done.wait(timeout_s):
            episode.state, episode.message = "TIMEOUT", f"no final status within {timeout_s:.0f} s"
    except (TimeoutError, RuntimeError) as exc:
        episode.state, episode.message = "FAILED", str(exc)
    finally:
        episode.wall_s = time.monotonic() - start
        for sub in subs:
            sub.undeclare()
    return episode


def request_task(bus, request, *, wait_s: float = 60.0, timeout_s: float = 10.0,
                 pause_s: float = 0.5):
    """Ask the reasoner to run a task; its reply, or None when it never answered within `wait_s`.

    A reply "busy" is asked again until `wait_s`: the reasoner finishes its previous task's bookkeeping
    after that task's final status, so a request right after it may meet it busy. So is a request
    that timed out (a reasoner that is still starting). The last "busy" reply is returned when
    `wait_s` runs out. `request` is a `tasks_pb2.TaskRequest`.
    """
    from resem3d.proto import keys, tasks_pb2

    deadline = time.monotonic() + wait_s
    reply = None
    while True:
        try:
            reply = bus.request(keys.REASONER_TASK, request, tasks_pb2.TaskStatus, timeout_s=timeout_s)
        except TimeoutError:
            pass
        else:
            if not (reply.state == tasks_pb2.FAILED and "busy" in reply.message):
                return reply
        if time.monotonic() >= deadline:
            return reply
        time.sleep(pause_s)


def print_report(episodes: list[Episode], run_dir: Path, out=sys.stdout) -> None:
    print("\n" + f"{'task':<22}{'result':<11}{'sim check':<11}{'subtasks':<10}{'tries':<7}"
          f"{'constraints':<13}{'sim s':>7}{'wall s':>8}", file=out)
    for e in episodes:
        tries = sum(a for _, _, a in e.subtasks)
        print(f"{e.task:<22}{e.state:<11}{('pass' if e.success_check else 'fail'):<11}{len(e.subtasks):<10}"
              f"{tries:<7}{len(e.constraints):<13}{e.sim_time:>7.1f}{e.wall_s:>8.1f}", file=out)
    for e in episodes:
        print(f"\n{e.task} (seed {e.seed}): {e.state}" + (f", {e.failure}" if e.failure else "")
              + (f": {e.message}" if e.message else ""), file=out)
        for i, (desc, state, attempts) in enumerate(e.subtasks, 1):
            print(f"  {i}. {desc:<58} {state:<10} tries {attempts}", file=out)
        if e.constraints:
            print("  constraints: " + ", ".join(f"{cid} ({kind})" for cid, kind in sorted(e.constraints.items())),
                  file=out)
    print(f"\nrerun recording: {run_dir}/*.rrd (open with `.venv/bin/rerun {run_dir}/*.rrd`)", file=out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help="comma-separated simulator tasks")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=600.0, help="wall seconds per task")
    parser.add_argument("--serve", "--viewer", dest="viewer", action="store_true",
                        help="serve the rerun web viewer on 127.0.0.1 (port 9090 when free) and print its link")
    args = parser.parse_args(argv)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    missing = {"simulator", "perception", "controller", "reasoner"} - {s.name for s in SERVICES}
    if missing:
        print(f"resem3d demo: services not enabled in this checkout: {', '.join(sorted(missing))}", file=sys.stderr)
        return 1
    from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
    from resem3d.tools import monitor_counts

    os.environ.setdefault("RESEM3D_CONFIG", str(DEMO_CONFIG))
    endpoint = free_loopback_endpoint()
    stack = launcher.Stack(list(SERVICES), viewer=args.viewer, router_endpoint=endpoint)
    stack.start()
    episodes: list[Episode] = []
    try:
        missing_now = stack.wait_ready()
        if missing_now:
            dead = stack.first_exited()
            print(f"resem3d demo: {', '.join(missing_now)} did not start", file=sys.stderr)
            if dead:
                print(f"--- {dead.log_path} ---\n{dead.tail()}", file=sys.stderr)
            return 1
        print(f"stack up: {', '.join(['router', *(s.name for s in SERVICES)])}; logs in {stack.run_dir / 'logs'}",
              flush=True)
        print(f"router: {endpoint} (inspect with `resem3d status --connect {endpoint}`, "
              f"`resem3d monitor --connect {endpoint}`)", flush=True)
        if args.viewer:
            print(f"rerun viewer (live): {stack.viewer_link}", flush=True)
        print(f"rerun recording (saved while it runs): {stack.run_dir}/*.rrd", flush=True)
        with Bus(BusConfig(connect=[endpoint])) as bus:
            # The simulator's first rendered frame compiles its shaders (5-10 s here).
            if monitor_counts(bus, FIRST_FRAME_TIMEOUT_S, until_first_frame=True)["rgbd"] == 0:
                print(f"resem3d demo: no RGB-D frame within {FIRST_FRAME_TIMEOUT_S:.0f} s", file=sys.stderr)
                return 1
            for task in tasks:
                print(f"task {task} (seed {args.seed}):", flush=True)
                episodes.append(run_task(bus, task, args.seed, robot="panda", timeout_s=args.timeout))
                dead = stack.first_exited()
                if dead is not None:
                    print(f"resem3d demo: {dead.name} exited\n{dead.tail()}", file=sys.stderr)
                    break
    finally:
        stack.stop()
    print_report(episodes, stack.run_dir)
    ok = len(episodes) == len(tasks) and all(e.ok for e in episodes)
    print("\ndemo " + ("succeeded: every task passed the simulator's check" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
