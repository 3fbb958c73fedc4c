"""`resem3d bench brake`: how soon the arm stops after kill -9 of the controller, mid-task.

Starts the loop as processes (`launcher.Stack`: router, simulator, perception, controller,
reasoner; the demo's settings, rerun off). Then, `--kills` times: a task (`--task`, seed k) is
started; once it runs and the arm moves, the controller's process group gets SIGKILL at a random
time within one control period (50 ms) after a state of the moving arm arrives (``after_state_ms``;
a crash comes at any phase of the simulator's period); the controller is started again.
Per kill, from a client on the bus:

- ``brake_sim_s``: simulated seconds from the death to the first joint state below 0.01 rad/s
  that stays below it for 0.6 s (the issue's target: 0.1 s). The simulator's time at the kill
  is read from its own wall stamps on the states, not from the last state received.
- ``lost_s``: wall seconds from the kill to the reasoner's ``SERVICE_LOST: controller``.
- ``exit_ms``: wall milliseconds from the kill until the process could be reaped. Its Zenoh
  links, and so the liveliness token that the simulator brakes on, close only then.
- ``commands_lapsed`` / ``commands_expired`` / ``controller_lost`` / ...: the simulator's
  `BRAKE_COUNTERS` over the kill: what braked the arm (the command's lease, its deadline, the
  liveliness token).
- ``lapsed_while_live`` / ``expired_while_live``: the same counters from the task's start to the
  kill, while the controller ran: each a brake that a live controller did not ask for.
- ``renewals``, ``renewals_late``, ``renewal_gap_ms_max``: the controller's lease renewals
  before the kill (its Health counters).

The kills alternate between the controller as the launchers run it (``lease``:
`resem3d.services.QUICK_EXIT_ENV` and its command lease, `controller.service.CommandLease`) and
the same process without the lease (``no_lease``: the liveliness token and the deadline alone),
so both are measured in the same run, on the same machine load. `--quick`: 4 kills.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from resem3d.bench import common

MOVING = 0.05            # rad/s: the arm counts as moving above this
STILL = 0.01             # rad/s: the threshold
TARGET_S = 0.1
PERIOD_S = 0.05          # the simulator's control period (control_hz 20): a kill comes at most this long after a state
# the kills alternate: the controller as the launchers run it (QUICK_EXIT_ENV, its command lease), and the
# same without the lease (the liveliness token and the deadline alone)
VARIANTS = ("lease", "no_lease")
NO_LEASE = ("RESEM3D_CONTROLLER_COMMAND_LEASE_S", "0")
RENEWAL_COUNTERS = ("renewals", "renewals_late", "renewal_gap_ms_max")     # the controller's, before the kill
# the simulator's brake counters (simulator.service.BRAKE_COUNTERS) from the task's start to the kill
WHILE_LIVE = {"commands_lapsed": "lapsed_while_live", "commands_expired": "expired_while_live",
              "lease_rechecks_renewed": "rechecks_renewed_while_live"}


class States:
    """(sim time, fastest joint speed, the simulator's wall stamp) of every joint state."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[float, float, int]] = []
        self.on_moving = None

    def __call__(self, m) -> None:
        speed = float(np.abs(np.asarray(m.velocity)).max()) if len(m.velocity) else 0.0
        with self.lock:
            self.items.append((m.header.sim_time, speed, m.header.wall_time_ns))
            fire, self.on_moving = (self.on_moving, None) if speed > MOVING and self.on_moving else (None, None)
        if fire is not None:
            fire()

    def clear(self) -> None:
        with self.lock:
            self.items.clear()

    def sim_time_at(self, wall_ns: int) -> float:
        """The simulator's time at `wall_ns`: the last state stamped before it, advanced at the rate
        sim time ran over the 20 states before."""
        with self.lock:
            k = max(i for i, (_t, _v, w) in enumerate(self.items) if w <= wall_ns)
            j = max(0, k - 20)
            t, _, w = self.items[k]
            rate = (t - self.items[j][0]) / max(1, w - self.items[j][2]) if k > j else 1e-9
        return t + (wall_ns - w) * rate

    def stop_time(self, t0: float, window_s: float = 0.6) -> float:
        with self.lock:
            win = [(t, v) for t, v, _w in self.items if t0 < t <= t0 + window_s]
        for i, (t, _v) in enumerate(win):
            if all(v < STILL for _, v in win[i:]):
                return t - t0
        return math.inf

    def last(self) -> tuple[float, float]:
        with self.lock:
            return self.items[-1][:2] if self.items else (-1.0, 0.0)

    def moving_since(self, n0: int) -> bool:
        with self.lock:
            return any(v > MOVING for _t, v, _w in self.items[n0:])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench brake", description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=12, help="kills in all, alternating the two variants")
    parser.add_argument("--task", default="mug_to_plate")
    parser.add_argument("--quick", action="store_true", help="4 kills")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    kills = 4 if args.quick else args.kills
    if kills < 2:
        parser.error("--kills must be at least 2 (one of each variant)")

    from resem3d import launcher
    from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
    from resem3d.demo import DEMO_CONFIG, request_task
    from resem3d.proto import common_pb2, health_pb2, keys, sensors_pb2, tasks_pb2
    from resem3d.services import LOOP_SERVICES, QUICK_EXIT_ENV, by_name
    from resem3d.simulator.service import BRAKE_COUNTERS
    from resem3d.testing import wait_for
    from resem3d.tools import monitor_counts

    work = Path(tempfile.mkdtemp(prefix="resem3d-bench-brake-"))
    endpoint = free_loopback_endpoint()
    env = {"RESEM3D_CONFIG": os.environ.get("RESEM3D_CONFIG") or str(DEMO_CONFIG), "RESEM3D_RERUN": "0",
           "RESEM3D_RUNS_DIR": str(work), "OMP_NUM_THREADS": "1"}
    stack = launcher.Stack(list(LOOP_SERVICES), router_endpoint=endpoint, run_dir=work / "run", extra_env=env)
    statuses: list[tuple[float, object]] = []
    lock = threading.Lock()

    def on_status(m) -> None:
        with lock:
            statuses.append((time.monotonic(), m))

    def lost_at(task_id: str) -> float | None:
        with lock:
            return next((t for t, m in statuses if m.task_id == task_id and m.state == tasks_pb2.FAILED), None)

    def state_of(task_id: str) -> int | None:
        with lock:
            return next((m.state for _t, m in reversed(statuses) if m.task_id == task_id), None)

    def controller():
        return next(c for c in reversed(stack.children) if c.name == "controller")

    def restart_controller(variant: str) -> None:
        """Started again (stopped first if a skipped kill left it running: one controller at a time)."""
        env = {k: v for k, v in stack.env().items() if k not in QUICK_EXIT_ENV} | by_name("controller").env
        env.pop(NO_LEASE[0], None)
        if variant == "no_lease":
            env[NO_LEASE[0]] = NO_LEASE[1]
        new = stack.restart("controller", env)
        if not wait_for(lambda: keys.health("controller") in bus.alive(keys.health("controller"), 0.3)
                        or new.exited is not None, 180) or new.exited is not None:
            raise RuntimeError(f"the controller did not start again:\n{new.tail(30)}")

    def health_counts(service: str, names) -> dict[str, float]:
        """The service's Health counters `names`, {} when it does not answer."""
        try:
            h = bus.request(keys.health(service), common_pb2.Header(), health_pb2.Health, timeout_s=3.0)
        except Exception:
            return {}
        return {k: h.counters.get(k, 0.0) for k in names}

    def sim_counts() -> dict[str, float]:
        return health_counts("simulator", BRAKE_COUNTERS)

    rows = []
    phase_rng = np.random.default_rng(0)
    load_before = os.getloadavg()[0]
    t_all = time.monotonic()
    bus = None
    stack.start()
    try:
        missing = stack.wait_ready()
        if missing:
            raise RuntimeError(f"{missing} did not start")
        bus = Bus(BusConfig(connect=[endpoint]))
        if monitor_counts(bus, 120, until_first_frame=True)["rgbd"] == 0:
            raise RuntimeError("no camera frame within 120 s")
        states = States()
        bus.subscribe(keys.task_status("panda"), tasks_pb2.TaskStatus, on_status)
        bus.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, states)
        variant = VARIANTS[0]           # as the stack started it
        for k in range(kills):
            if k:
                variant = VARIANTS[k % 2]
                restart_controller(variant)
            states.clear()
            at_start = sim_counts()
            task_id = f"brake-{k}-{int(time.time())}"
            request_task(bus, tasks_pb2.TaskRequest(task_id=task_id, env=args.task, seed=k))
            running = wait_for(lambda: state_of(task_id) == tasks_pb2.RUNNING, 240)
            with states.lock:
                n0 = len(states.items)
            moving = running and wait_for(
                lambda: states.moving_since(n0) or state_of(task_id) != tasks_pb2.RUNNING, 240)
            if not (moving and state_of(task_id) == tasks_pb2.RUNNING):
                print(f"kill {k + 1}/{kills}: the task did not run and move ({state_of(task_id)}); skipped", flush=True)
                continue
            time.sleep(0.5)
            before = sim_counts()
            ctl_counts = health_counts("controller", RENEWAL_COUNTERS)
            killed: dict = {}

            def kill_now() -> None:
                proc = controller().process
                killed["wall"] = time.time_ns()
                killed["t"] = time.monotonic()
                os.killpg(proc.pid, signal.SIGKILL)

                def reap() -> None:
                    proc.wait()
                    killed["reaped"] = time.monotonic()
                threading.Thread(target=reap, daemon=True).start()

            # at a random phase of the simulator's 50 ms control period: a kill that comes as a state arrives
            # is the kindest case (the next period begins ~50 ms later), a real crash comes at any time
            delay_s = float(phase_rng.uniform(0.0, PERIOD_S))
            states.on_moving = lambda: threading.Timer(delay_s, kill_now).start()
            if not wait_for(lambda: "t" in killed, 60):
                states.on_moving = None
                print(f"kill {k + 1}/{kills}: the arm did not move again; skipped", flush=True)
                continue
            if not wait_for(lambda: "reaped" in killed, 30):
                raise RuntimeError("the controller's process did not end within 30 s of SIGKILL")
            exit_ms = (killed["reaped"] - killed["t"]) * 1e3
            t_kill = states.sim_time_at(killed["wall"])
            wait_for(lambda: states.last()[0] > t_kill + 0.6, 30)
            wait_for(lambda: lost_at(task_id) is not None, 10)
            lost = lost_at(task_id)
            row = {"variant": variant, "brake_sim_s": round(states.stop_time(t_kill), 4),
                   "lost_s": round(lost - killed["t"], 4) if lost is not None else None,
                   "exit_ms": round(exit_ms, 1), "load": round(os.getloadavg()[0], 2),
                   "after_state_ms": round(delay_s * 1e3, 1)}
            after = sim_counts()
            row |= {k: int(after[k] - before[k]) for k in BRAKE_COUNTERS if k in before and k in after}
            row |= ctl_counts
            for name, key in WHILE_LIVE.items():                  # while the controller ran
                if name in at_start and name in before:
                    row[key] = int(before[name] - at_start[name])
            rows.append(row)
            print(f"kill {k + 1}/{kills}: {row}", flush=True)
            time.sleep(1.0)
    finally:
        if bus is not None:
            bus.close()
        stack.stop()

    def summary(variant: str) -> dict:
        r = [x for x in rows if x["variant"] == variant]
        brakes = [x["brake_sim_s"] for x in r]
        lost = [x["lost_s"] for x in r if x["lost_s"] is not None]
        return {"kills": len(r), "brake_sim_s_p50": common.percentile(brakes, 50),
                "brake_sim_s_max": max(brakes) if brakes else None,
                "within_target": sum(b <= TARGET_S + 1e-6 for b in brakes),
                "lost_s_p50": common.percentile(lost, 50),
                "exit_ms_p50": common.percentile([x["exit_ms"] for x in r], 50),
                "lapsed_while_live": sum(x.get("lapsed_while_live", 0) for x in r),
                "expired_while_live": sum(x.get("expired_while_live", 0) for x in r)}

    figures = {v: summary(v) for v in VARIANTS} | {"target_brake_sim_s": TARGET_S,
               "kills": rows, "load_before": round(load_before, 2), "load_after": round(os.getloadavg()[0], 2),
               "wall_s": round(time.monotonic() - t_all, 1)}
    result = common.result("brake", {"kills": kills, "task": args.task, "quick": args.quick}, figures)
    path = common.write(result, args.out)
    table = []
    for v in VARIANTS:
        s = figures[v]
        table += [(f"{v}.kills", s["kills"]), (f"{v}.within_target", s["within_target"]),
                  (f"{v}.brake_sim_s_p50", s["brake_sim_s_p50"]), (f"{v}.brake_sim_s_max", s["brake_sim_s_max"]),
                  (f"{v}.exit_ms_p50", s["exit_ms_p50"]), (f"{v}.lost_s_p50", s["lost_s_p50"]),
                  (f"{v}.lapsed_while_live", s["lapsed_while_live"])]
    common.print_table(table)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
