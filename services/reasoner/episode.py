"""One task episode with the four services on a private bus:

    python -m resem3d.reasoner.episode mug_to_plate --seed 0 [--limit 180] [--verbose]

Starts the simulator (physics + the workcell camera), perception and reasoner
services as threads of this process and the controller as a process of its own
(`python -m resem3d.controller`, as `resem3d up` runs it; `--controller-thread`
makes it a thread too), sends a TaskRequest for the simulator task (the
reasoner resets the simulator to the seed and asks for its verdict at the end),
prints the task's progress and the final status as JSON on the last line. A
development and benchmarking tool: it needs the simulator, perception and
controller extras.

Why the controller runs apart: its MPPI step drops and takes the interpreter
lock at each of its few hundred torch calls and waits, each time, for whichever
thread holds it (CPython's convoy effect); with the simulator's, perception's
and the reasoner's Python work in the same process, its batched FK took 6-28 ms
p50 in an episode instead of 4 ms, and the collision term 20-90 ms instead of
2-6 (mug_to_plate seed 100, this machine). Users meet it as its own process.
The episode's record gets the controller's step time and rate, from its status
messages (`controller`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import socket
import subprocess
import sys
import threading
import time


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_episode(task: str, seed: int = 0, *, limit_s: float = 180.0, reasoner_overrides: dict | None = None,
                options: dict[str, str] | None = None, verbose: bool = False, printer=print,
                mode: str = "realtime", robot: str = "panda", sim_overrides: dict | None = None,
                controller_overrides: dict | None = None, controller_process: bool = True) -> dict:
    """Run one episode; return its final status as a dict (state, failure, success, message, ...).
    `options` go into TaskRequest.options (setting, object_scale, refine, closed_loop).
    `mode`: the simulator's clock, "realtime" or "lockstep" (the controller then answers every
    joint state, its rollout step the simulator's control period). `robot`: the arm of all four
    services. `sim_overrides`: simulator settings over its realistic defaults (the arm drawn, depth
    noise, 2-5 distractors); the old kind scene is
    ``{"robot_visuals": "none", "depth_noise": "false", "distractors": "0,0"}``.
    `controller_overrides`: controller settings over its defaults (e.g. ``{"scene_weight": 0}``: no
    collision term). `controller_process`: the controller as a process of its own (see the module), or a
    thread of this one.

    The dict also holds the episode's record for the task benchmark (resem3d.bench.tasks):
    `config` (the resolved settings of the four services, as they ran), `groundings` (every
    constraint point as grounded, with the simulator's regions of its object at that moment),
    `final` (each constraint's believed position at the end with its object's regions then, the
    held object, the check's details), `disturbance` (what the disturbance moved, if it did) and
    `subtask_log` (each subtask attempt's end as the task status said it: state, cause, message)."""
    os.environ.setdefault("RESEM3D_RERUN", "0")
    from resem3d.bus import Bus, BusConfig
    from resem3d.controller.service import ControllerConfig, ControllerService
    from resem3d.perception.service import PerceptionConfig, PerceptionService
    from resem3d.proto import controller_pb2, keys, tasks_pb2
    from resem3d.reasoner.service import ReasonerConfig, ReasonerService
    from resem3d.simulator.service import SimulatorConfig, SimulatorService

    port = _free_port()
    buses = [Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))]

    def peer() -> Bus:
        buses.append(Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"])))
        return buses[-1]

    stop = threading.Event()
    services = []
    children: list[_ControllerProcess] = []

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
        from resem3d import config as cfg

        sim_config = cfg.build(SimulatorConfig, "simulator",
                               {**(sim_overrides or {}), "task": task, "seed": seed, "mode": mode, "robot": robot})
        sim = start(SimulatorService(sim_config, buses[0]))
        perception = start(PerceptionService(PerceptionConfig(robot=robot), peer()))
        clock = {"trigger": "state", "dt": sim.engine.control_dt} if mode == "lockstep" else {}
        controller_config = cfg.build(ControllerConfig, "controller",
                                      {**(controller_overrides or {}), **clock, "robot": robot})
        steps = _ControllerSteps()
        buses[0].subscribe(keys.controller_status(robot), controller_pb2.ControllerStatus, steps.on_status)
        if controller_process:
            controller = _ControllerProcess(controller_config, port)
            children.append(controller)
            controller.wait_ready(steps, limit_s=120.0)
        else:
            controller = start(ControllerService(controller_config, peer()))

        overrides = {"table_height": 0.0, "request_timeout_s": 60.0, "robot": robot, **(reasoner_overrides or {})}
        reasoner = start(ReasonerService(cfg.build(ReasonerConfig, "reasoner", overrides), peer()))
        recorder = _Recorder(sim, reasoner, stop)
        threading.Thread(target=recorder.run, daemon=True, name="episode-recorder").start()
        client = peer()
        done = threading.Event()
        last: dict = {}

        said: dict[tuple[int, int], tuple[str, str]] = {}   # (subtask, attempt) -> (state, message) last logged
        subtask_log: list[dict] = []

        def on_status(m) -> None:
            for s in m.subtasks:
                # each attempt's end, with what it said (a failure's reason, a look at a lifted object)
                entry = (tasks_pb2.RunState.Name(s.state), s.message)
                if s.state in (tasks_pb2.SUCCEEDED, tasks_pb2.FAILED) and said.get((s.index, s.attempts)) != entry:
                    said[(s.index, s.attempts)] = entry
                    subtask_log.append({"index": s.index, "attempt": s.attempts, "state": entry[0],
                                        "failure": tasks_pb2.FailureCause.Name(s.failure) if s.failure else "",
                                        "message": s.message, "sim_time": round(m.header.sim_time, 2)})
            key = (m.state, m.stage, tuple((s.state, s.attempts) for s in m.subtasks))
            if verbose and last.get("key") != key:
                running = [s for s in m.subtasks if s.state == tasks_pb2.RUNNING]
                what = f"{running[0].index}: {running[0].description} (try {running[0].attempts})" if running else ""
                printer(f"[{time.monotonic() - t0:6.1f} s, sim {m.header.sim_time:6.2f} s] "
                        f"{tasks_pb2.RunState.Name(m.state)} {m.stage} {what} {m.message[:160]}")
            last["key"], last["msg"] = key, m
            if m.state in (tasks_pb2.SUCCEEDED, tasks_pb2.FAILED, tasks_pb2.CANCELLED):
                done.set()

        client.subscribe(keys.task_status(robot), tasks_pb2.TaskStatus, on_status)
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
                 "attempts": sum(s.attempts for s in m.subtasks) if m else 0,
                 "subtasks": [{"index": s.index, "state": tasks_pb2.RunState.Name(s.state), "attempts": s.attempts,
                               "failure": tasks_pb2.FailureCause.Name(s.failure) if s.failure else ""}
                              for s in m.subtasks] if m else [],
                 "subtask_log": subtask_log,
                 "mode": mode, "timed_out": not done.is_set(),
                 "config": {svc.name: _settings(svc.config) for svc in (sim, perception, controller, reasoner)},
                 "controller": {"process": controller_process, **steps.summary()}}
        params = getattr(reasoner.planner, "params", None)      # the template planner's numbers
        if dataclasses.is_dataclass(params):
            final["config"]["templates"] = _settings(params)
        recorder.poll()
        final.update(recorder.finish())
    finally:
        stop.set()
        for child in children:
            child.stop()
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


class _ControllerSteps:
    """The controller's step times and status rate while it runs a goal (from its status messages)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.step_ms: list[float] = []
        self.running_wall: list[float] = []
        self.any = threading.Event()

    def on_status(self, m) -> None:
        from resem3d.proto import controller_pb2

        self.any.set()
        if m.state == controller_pb2.CONTROLLER_RUNNING and m.step_ms == m.step_ms:
            with self.lock:
                self.step_ms.append(float(m.step_ms))
                # the controller's own stamp: arrival here would add this process's delays
                self.running_wall.append(m.header.wall_time_ns * 1e-9 if m.header.wall_time_ns else time.time())

    def summary(self) -> dict:
        import numpy as np

        with self.lock:
            ms, t = np.array(self.step_ms), np.array(self.running_wall)
        if len(ms) == 0:
            return {"running_steps": 0}
        gaps = np.diff(t)
        gaps = gaps[gaps < 0.5]             # a gap between two goals is not the loop's period
        return {"running_steps": int(len(ms)), "step_ms_p50": round(float(np.median(ms)), 2),
                "step_ms_p90": round(float(np.percentile(ms, 90)), 2),
                "rate_hz_p50": round(float(1.0 / np.median(gaps)), 2) if len(gaps) else None}


class _ControllerProcess:
    """The controller service as a child process on the episode's private bus, with exactly the settings
    `config` holds (passed as --set; the environment's controller settings and TOML file are not read)."""

    name = "controller"

    def __init__(self, config, port: int) -> None:
        self.config = config
        sets = [a for kv in settings_overrides(config) for a in ("--set", kv)]
        env = {k: v for k, v in os.environ.items()
               if not (k.startswith("RESEM3D_CONTROLLER_") or k.startswith("RESEM3D_BUS_") or k == "RESEM3D_CONFIG")}
        env.update({"RESEM3D_BUS_CONNECT": f"tcp/127.0.0.1:{port}", "RESEM3D_BUS_LISTEN": "tcp/127.0.0.1:0",
                    "RESEM3D_RERUN": "0", "RESEM3D_LOG_LEVEL": "warning"})
        from resem3d.runtime import spawn_dying_with_parent
        from resem3d.services import by_name

        env.update(by_name("controller").env)          # as the launchers run it (QUICK_EXIT_ENV)

        self.proc = spawn_dying_with_parent([sys.executable, "-m", "resem3d.controller", *sets], env=env,
                                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)

    def wait_ready(self, steps: "_ControllerSteps", limit_s: float) -> None:
        """Until its first status message; RuntimeError when it exits or stays silent."""
        deadline = time.monotonic() + limit_s
        while not steps.any.wait(0.2):
            if self.proc.poll() is not None:
                raise RuntimeError(f"the controller process exited with status {self.proc.returncode} at start")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the controller process sent no status within {limit_s:.0f} s")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def settings_overrides(config) -> list[str]:
    """KEY=VALUE for each setting of `config` that is not its default: what `--set` needs to rebuild it."""
    out = []
    for f in dataclasses.fields(config):
        value, default = getattr(config, f.name), _default(f)
        if value != default:
            text = ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)
            out.append(f"{f.name}={text}")
    return out


def _default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


_SECRET_WORDS = ("key", "token", "secret", "password")


def _settings(config) -> dict:
    """A service's resolved settings as JSON values (a secret-looking field is left out)."""
    out = {}
    for f in dataclasses.fields(config):
        if any(w in f.name.lower() for w in _SECRET_WORDS):
            continue
        value = getattr(config, f.name)
        out[f.name] = value if isinstance(value, (bool, int, float, str, type(None))) else json.loads(
            json.dumps(value, default=str))
    return out


def _regions(engine, obj: str) -> list[dict]:
    """The simulator's named regions of `obj` now: centre, rotation (rows) and half extents."""
    spec = engine.objects[obj].spec
    out = []
    for r in spec.regions:
        c, rot, half = engine.region(obj, r.name)
        out.append({"name": r.name, "center": [round(float(v), 5) for v in c],
                    "rotation": [[round(float(v), 6) for v in row] for row in rot],
                    "half": [round(float(v), 5) for v in half]})
    return out


class _Recorder:
    """Watches the reasoner's constraint store from the episode's process: a point grounded anew
    (a new extraction frame) is recorded with its object's simulator regions at that moment (the
    arm holds still while the program grounds). Ground truth is read for scoring only; nothing
    of it reaches the pipeline."""

    def __init__(self, sim, reasoner, stop: threading.Event) -> None:
        self.sim, self.reasoner, self.stop = sim, reasoner, stop
        self.seen: set[tuple[str, str]] = set()
        self.groundings: list[dict] = []

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                self.poll()
            except Exception:   # a scene being reset, a store being written: look again
                pass
            self.stop.wait(0.05)

    def poll(self) -> None:
        program = getattr(self.reasoner, "_program", None)
        if program is None:
            return
        items = list(program.store.items.values())
        new = [g for g in items if (g.id, g.frame_id) not in self.seen]
        if not new:
            return
        engine = self.sim.engine
        with self.sim.lock:
            regions = {g.object: _regions(engine, g.object) for g in new if g.object in engine.objects}
            t = float(engine.sim_time)
        for g in new:
            self.seen.add((g.id, g.frame_id))
            self.groundings.append({"sim_time": round(t, 3), "id": g.id, "object": g.object, "part": g.part,
                                    "region": g.region, "kind": g.kind, "frame_id": g.frame_id,
                                    "position": [round(float(v), 5) for v in g.position],
                                    "regions": regions.get(g.object)})

    def finish(self) -> dict:
        program = getattr(self.reasoner, "_program", None)
        engine = self.sim.engine
        final: list[dict] = []
        with self.sim.lock:
            held = engine.grasped
            try:
                _, details = engine.evaluate()
                details = {k: (v if isinstance(v, (bool, int, float, str)) else str(v)) for k, v in details.items()}
            except Exception as exc:
                details = {"error": f"{type(exc).__name__}: {exc}"}
            disturbance = engine.disturbance
            clutter = {"distractors": list(getattr(engine, "clutter", [])),
                       "arm_contacts": dict(getattr(engine, "clutter_contacts", {}))}
            regions = {}
            for g in (program.store.all() if program is not None else []):
                if g.object in engine.objects and g.object not in regions:
                    regions[g.object] = _regions(engine, g.object)
        for g in (program.store.all() if program is not None else []):
            try:
                believed = [round(float(v), 5) for v in program.prims.get_constraint(g.id)]
            except Exception:
                believed = None
            final.append({"id": g.id, "object": g.object, "part": g.part, "region": g.region, "kind": g.kind,
                          "position": believed, "regions": regions.get(g.object)})
        from resem3d.simulator.service import BRAKE_COUNTERS

        brakes = {k: int(self.sim.stats.get(k, 0)) for k in BRAKE_COUNTERS}   # what braked the arm
        return {"groundings": self.groundings, "final": {"constraints": final, "held": held or "", "check": details},
                "clutter": clutter, "brakes": brakes,
                "disturbance": json.loads(json.dumps(disturbance, default=float)) if disturbance else None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m resem3d.reasoner.episode", description=__doc__.split("\n\n")[0])
    parser.add_argument("task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=float, default=180.0, help="wall seconds for the task")
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--robot", default="panda", choices=("panda", "ur5e"))
    parser.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"),
                        help="the simulator's clock (lockstep: the simulator waits for each command)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a reasoner setting")
    parser.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE",
                        help="a simulator setting, e.g. robot_visuals=none, depth_noise=false, distractors=0,0 "
                             "(the kind scene; the defaults are realistic)")
    parser.add_argument("--ctl", action="append", default=[], metavar="KEY=VALUE",
                        help="a controller setting, e.g. scene_weight=0 (no collision term)")
    parser.add_argument("--controller-thread", action="store_true",
                        help="run the controller as a thread of this process (default: a process of its own)")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a TaskRequest option: setting, object_scale, refine, closed_loop")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.verbose:
        logging.getLogger("resem3d.reasoner.grounding").setLevel(logging.INFO)
    from resem3d import config as cfg

    overrides = cfg.parse_overrides(args.set)
    result = run_episode(args.task, args.seed, limit_s=args.limit, reasoner_overrides=overrides,
                         options=cfg.parse_overrides(args.option), verbose=args.verbose, mode=args.mode,
                         robot=args.robot, sim_overrides=cfg.parse_overrides(args.sim),
                         controller_overrides=cfg.parse_overrides(args.ctl),
                         controller_process=not args.controller_thread)
    print(json.dumps(result))
    return 0 if result.get("success") else 1


if __name__ == "__main__":
    raise SystemExit(main())
