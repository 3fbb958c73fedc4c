"""`resem3d bench loop_jobs`: the loop's rates while a reconstruction and a training job run.

Starts the loop's real-time part as processes (`launcher.Stack`: router, simulator,
perception, controller; the demo's settings, rerun off), makes it work as in a task:
perception extracts parts on the simulator's frame and tracks up to five of them (its
ConstraintSet stream), and the controller is given reach goals that alternate every
`--switch` seconds between two points 10 cm either side of where the tool started (MPPI
runs at every tick, the arm keeps moving). Then it measures, over a window of `--window`
wall seconds, from a client on the bus:

- ``camera_hz``: RGB-D frames on the simulator's camera key;
- ``tracker_hz``: distinct frames the tracker reported on (ConstraintSets of a new frame's
  sim_time), and ``constraints_hz``: ConstraintSets published;
- ``controller_hz``: joint velocity commands, and ``controller_step_ms_p50`` / ``_p90``: its
  MPPI step as its ControllerStatus reports it (above 1000/15 = 67 ms a tick overruns).

The same window is measured twice: first with the job services not running
(``before``), then with the reconstruction service and the trainer service started as
their own processes (`python -m resem3d.reconstruction` / `resem3d.trainer`, fresh SQLite
folders, their jobs at the services' `job_nice` and in the SCHED_IDLE class) and one real job submitted to each (a
synthetic scene of `--objects` objects; a training run of many epochs, cancelled at the
end), from the moment both jobs are running. ``during.both_running`` says whether both
were still running when the window ended (else the window is cut where one ended and
``during.window_s`` says how long it was). A third window (``after``), with the jobs
cancelled and their services stopped, brackets it: on a machine shared with others, a
change seen in both ``during`` and ``after`` is the machine's, not the jobs'.

Targets (`targets` in the JSON; `held` per rate): the controller at least 15 Hz (its
configured `rate_hz`: a rate-driven loop cannot exceed it, so the target is taken as held
at >= 0.97 of it), the camera at its configured `camera_hz` (same 0.97) and the tracker
at the camera's rate (it can track no more frames than come; its own stream runs at
perception's `rate_hz`). `--quick`: 8 s windows.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from resem3d.bench import common

HELD = 0.97          # a rate counts as held at this fraction of its target (see the module's docstring)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rates:
    """Counts of the loop's messages on the bus, by wall-clock time of arrival."""

    def __init__(self, bus, robot: str, camera: str, task: str):
        from resem3d.proto import constraints_pb2, controller_pb2, keys

        self.lock = threading.Lock()
        self.frames: list[float] = []
        self.commands: list[float] = []
        self.sets: list[tuple[float, float]] = []        # (arrival, sim_time of the frame tracked)
        ss = bus.session
        self.subs = [
            ss.declare_subscriber(keys.rgbd(robot, camera), lambda _s: self._add(self.frames)),
            ss.declare_subscriber(keys.cmd_joint_velocity(robot), lambda _s: self._add(self.commands)),
        ]
        self.steps: list[tuple[float, float]] = []       # (arrival, the controller's MPPI step in ms)
        bus.subscribe(keys.constraints(robot, task), constraints_pb2.ConstraintSet, self._on_set)
        bus.subscribe(keys.controller_status(robot), controller_pb2.ControllerStatus, self._on_status)

    def _add(self, where: list) -> None:
        t = time.monotonic()
        with self.lock:
            where.append(t)

    def _on_set(self, m) -> None:
        t = time.monotonic()
        with self.lock:
            self.sets.append((t, m.header.sim_time))

    def _on_status(self, m) -> None:
        t = time.monotonic()
        if m.step_ms > 0:
            with self.lock:
                self.steps.append((t, m.step_ms))

    def window(self, t0: float, t1: float) -> dict:
        with self.lock:
            frames = sum(t0 <= t < t1 for t in self.frames)
            commands = sum(t0 <= t < t1 for t in self.commands)
            sets = [(t, s) for t, s in self.sets if t0 <= t < t1]
            steps = [ms for t, ms in self.steps if t0 <= t < t1]
        tracked = len({s for _, s in sets})
        dt = t1 - t0
        p50, p90 = common.percentile(steps, 50), common.percentile(steps, 90)
        return {"window_s": round(dt, 2), "camera_hz": round(frames / dt, 2), "tracker_hz": round(tracked / dt, 2),
                "constraints_hz": round(len(sets) / dt, 2), "controller_hz": round(commands / dt, 2),
                "controller_step_ms_p50": None if p50 is None else round(p50, 1),
                "controller_step_ms_p90": None if p90 is None else round(p90, 1)}


def _setting(section: str, name: str, default):
    from resem3d import config as cfg
    from resem3d.demo import DEMO_CONFIG

    return cfg.read_toml(os.environ.get("RESEM3D_CONFIG") or str(DEMO_CONFIG)).get(section, {}).get(name, default)


def _goals(bus, robot: str, stop: threading.Event, switch_s: float, ee0: np.ndarray) -> threading.Thread:
    """Reach goals alternating between ee0 -/+ 10 cm in y every `switch_s` seconds."""
    from resem3d.controller.costs import default_reach_spec, spec_to_proto
    from resem3d.proto import keys

    def run():
        k = 0
        while not stop.is_set():
            target = ee0 + np.array([0.0, 0.1 if k % 2 else -0.1, 0.0])
            bus.put(keys.controller_cost(robot), spec_to_proto(default_reach_spec(target, id=f"bench-{k}")))
            k += 1
            stop.wait(switch_s)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _start_job_service(module: str, port: int, data: Path, env: dict, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, "--port", str(port), "--set", f"data_dir={data}",
                             "--set", "worker_name=bench"], env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def measure(*, window_s: float, switch_s: float, objects: int, seed: int, work: Path, after_s: float = 0.0,
            printer=print) -> dict:
    """Run the whole measurement (see the module's docstring); the figures as a dict."""
    import httpx

    from resem3d import launcher
    from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
    from resem3d.demo import DEMO_CONFIG
    from resem3d.jobs.client import wait_until_up
    from resem3d.bench.jobs import _frame
    from resem3d.proto import constraints_pb2, keys, perception_pb2, sensors_pb2
    from resem3d.services import by_name
    from resem3d.tools import monitor_counts

    robot, camera, task = "panda", "front", "bench"
    endpoint = free_loopback_endpoint()
    env = {"RESEM3D_CONFIG": os.environ.get("RESEM3D_CONFIG") or str(DEMO_CONFIG), "RESEM3D_RERUN": "0",
           "RESEM3D_RUNS_DIR": str(work / "runs"), "OMP_NUM_THREADS": "1"}
    stack = launcher.Stack([by_name(n) for n in ("simulator", "perception", "controller")],
                           router_endpoint=endpoint, run_dir=work / "run", extra_env=env)
    camera_hz = float(_setting("simulator", "camera_hz", 10.0))
    controller_hz = float(_setting("controller", "rate_hz", 15.0))
    perception_hz = float(_setting("perception", "rate_hz", 30.0))
    recon = trainer = None
    stop_goals = threading.Event()
    goals = None
    out: dict = {}
    stack.start()
    try:
        missing = stack.wait_ready()
        if missing:
            dead = stack.first_exited()
            raise RuntimeError(f"{missing} did not start" + (f":\n{dead.tail()}" if dead else ""))
        bus = Bus(BusConfig(connect=[endpoint]))
        try:
            if monitor_counts(bus, 120, until_first_frame=True)["rgbd"] == 0:
                raise RuntimeError("no RGB-D frame within 120 s")
            ee = []
            sub = bus.subscribe(keys.joint_state(robot), sensors_pb2.JointState, lambda m: ee.append(
                [m.ee_pose.position.x, m.ee_pose.position.y, m.ee_pose.position.z]))
            deadline = time.monotonic() + 30
            while not ee and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
            if not ee:
                raise RuntimeError("no joint state within 30 s")
            rep = bus.request(keys.perception("extract"), perception_pb2.ExtractRequest(),
                              perception_pb2.ExtractReply, timeout_s=120)
            if not rep.ok:
                raise RuntimeError(f"extraction failed: {rep.error}")
            labels = sorted((lab for lab in rep.labels if lab.has_position), key=lambda lab: lab.area_px)[:5]
            tr = bus.request(keys.perception("track"), perception_pb2.TrackRequest(
                task_id=task, extraction_id=rep.extraction_id, points=[constraints_pb2.ConstraintPoint(
                    id=f"l{lab.number}", source_label=lab.number, pixel_u=lab.u, pixel_v=lab.v) for lab in labels]),
                perception_pb2.TrackReply, timeout_s=60)
            if not tr.ok:
                raise RuntimeError(f"tracking failed: {tr.error}")
            rates = Rates(bus, robot, camera, task)
            goals = _goals(bus, robot, stop_goals, switch_s, np.array(ee[-1]))
            time.sleep(3.0)                                  # goals and tracking under way
            printer(f"[bench loop_jobs] before: {window_s:.0f} s window")
            t0 = time.monotonic()
            time.sleep(window_s)
            out["before"] = rates.window(t0, time.monotonic())
            out["before"]["load_avg_1m"] = os.getloadavg()[0]
            printer(f"[bench loop_jobs] before: {out['before']}")

            # the job services, each with one real job
            jenv = {**os.environ, **env, "RESEM3D_BUS_CONNECT": endpoint}
            ports = {"reconstruction": _free_port(), "trainer": _free_port()}
            recon = _start_job_service("resem3d.reconstruction", ports["reconstruction"], work / "recon",
                                       jenv, work / "reconstruction.log")
            trainer = _start_job_service("resem3d.trainer", ports["trainer"], work / "trainer", jenv,
                                         work / "trainer.log")
            base = {k: f"http://127.0.0.1:{p}" for k, p in ports.items()}
            wait_until_up(base["reconstruction"], "reconstruction", timeout_s=120, process=recon)
            wait_until_up(base["trainer"], "trainer", timeout_s=120, process=trainer)
            files = _frame(work / "frame", objects, seed)
            upload = {k: (v.name, v.read_bytes()) for k, v in files.items()}
            jobs = {
                "reconstruction": httpx.post(f"{base['reconstruction']}/v1/jobs", files=upload,
                                             data={"options": json.dumps({"method": "full"})}, timeout=30).json(),
                "trainer": httpx.post(f"{base['trainer']}/v1/jobs", timeout=30, json={
                    "synthetic_scenes": 40, "epochs": 1000, "iters_per_epoch": 20, "threads": 1, "seed": seed,
                    "method": "semi", "label_fraction": 0.5, "cache_dir": str(work / "trainer-cache")}).json(),
            }
            for name, job in jobs.items():
                if "id" not in job:
                    raise RuntimeError(f"{name} refused the job: {job}")

            def status(name):
                return httpx.get(f"{base[name]}/v1/jobs/{jobs[name]['id']}", timeout=30).json()["status"]

            deadline = time.monotonic() + 120
            while not all(status(n) == "running" for n in jobs):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the jobs did not both start: {[status(n) for n in jobs]}")
                time.sleep(0.2)
            printer(f"[bench loop_jobs] during: both jobs running; {window_s:.0f} s window")
            t0 = time.monotonic()
            both = True
            while time.monotonic() - t0 < window_s:
                time.sleep(0.5)
                if not all(status(n) == "running" for n in jobs):
                    both = False
                    break
            t1 = time.monotonic()
            out["during"] = rates.window(t0, t1)
            out["during"]["both_running"] = both
            out["during"]["load_avg_1m"] = os.getloadavg()[0]
            out["jobs"] = {n: status(n) for n in jobs}
            printer(f"[bench loop_jobs] during: {out['during']}; jobs {out['jobs']}")
            for name in jobs:
                if out["jobs"][name] in ("queued", "running"):
                    httpx.delete(f"{base[name]}/v1/jobs/{jobs[name]['id']}", timeout=30)
            if after_s > 0:   # the job services gone again: how much of a change was the machine's own
                _stop(recon)
                _stop(trainer)
                time.sleep(3.0)
                t0 = time.monotonic()
                time.sleep(after_s)
                out["after"] = rates.window(t0, time.monotonic())
                out["after"]["load_avg_1m"] = os.getloadavg()[0]
                printer(f"[bench loop_jobs] after: {out['after']}")
        finally:
            stop_goals.set()
            if goals is not None:
                goals.join(5)
            bus.close()
    finally:
        _stop(recon)
        _stop(trainer)
        stack.stop()
    targets = {"controller_hz": controller_hz, "camera_hz": camera_hz, "tracker_hz": camera_hz}
    out["targets"] = targets
    out["configured"] = {"camera_hz": camera_hz, "controller_hz": controller_hz,
                         "perception_rate_hz": perception_hz}
    out["held"] = {phase: {k: bool(out[phase][k] >= HELD * v) for k, v in targets.items()}
                   for phase in ("before", "during")}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="resem3d bench loop_jobs", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="8 s windows")
    p.add_argument("--window", type=float, default=30.0, help="wall seconds of each window")
    p.add_argument("--switch", type=float, default=3.0, help="seconds between the controller's goal switches")
    p.add_argument("--objects", type=int, default=20, help="objects in the scene the reconstruction job runs on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    window = 8.0 if args.quick else args.window
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="resem3d-bench-loop-jobs-") as tmp:
        try:
            figures = measure(window_s=window, switch_s=args.switch, objects=args.objects, seed=args.seed,
                              work=Path(tmp), after_s=window)
        except RuntimeError as exc:
            print(f"resem3d bench loop_jobs: {exc}", file=sys.stderr)
            return 1
    figures["wall_s"] = round(time.monotonic() - started, 1)
    params = {"window_s": window, "switch_s": args.switch, "objects": args.objects, "seed": args.seed,
              "stack": ["simulator", "perception", "controller"], "jobs": ["reconstruction", "trainer"],
              "load_avg_1m_end": os.getloadavg()[0]}
    result = common.result("loop_jobs", params, figures)
    path_out = common.write(result, args.out)
    rows = [(f"{phase}.{k}", figures[phase][k]) for phase in ("before", "during", "after")
            for k in ("camera_hz", "tracker_hz", "constraints_hz", "controller_hz", "controller_step_ms_p50",
                      "controller_step_ms_p90", "window_s")]
    rows += [("during.both_running", figures["during"]["both_running"]), ("held.during", figures["held"]["during"])]
    common.print_table(rows)
    print(f"wrote {path_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
