"""The simulator service: the engine behind the bus.

Interface (keys from resem3d.proto.keys; <robot> is the configured robot):

| key | message | direction |
|---|---|---|
| rgbd(<robot>, <camera>) | RgbdFrame (uint16 mm depth) | out, at camera_hz (simulated time) |
| ground_truth(<robot>, <camera>) | GroundTruth (sim.proto) | out, with the frames when publish_ground_truth |
| joint_state(<robot>) | JointState; header.seq = control tick | out, every control period |
| SIM_CLOCK | Header; seq = control tick | out, every control period |
| SIM_EPISODE | Episode (episode.proto): +1 at every reset, with its start wall time | out, at each reset and 1 Hz |
| cmd_joint_velocity(<robot>) | JointVelocityCommand | in |
| cmd_gripper(<robot>) | GripperCommand | in |
| estop(<robot>) | EmergencyStop | in |
| sim("reset") | ResetRequest -> ResetReply | queryable |
| sim("evaluate") | EvaluateRequest -> EvaluateReply | queryable |
| sim("disturb") | DisturbRequest -> DisturbReply | queryable |
| sim("ground_truth") | GroundTruthRequest -> GroundTruth | queryable |

Time. ``realtime``: one control period per 1/control_hz wall seconds (when
the machine keeps up; the counter ``realtime_factor`` says how well).
``lockstep``: the simulator publishes the joint state of tick n and advances
only when a JointVelocityCommand with ``tick == n`` has arrived, or after
``lockstep_timeout_s`` wall seconds (counted as ``lockstep_timeouts``); so a
run gives the same result on a busy machine.

Safety at the command intake: velocities beyond the joint limits are clamped
(counted: ``commands_clamped``); NaN or infinite values, a wrong joint count,
wrong names, another robot's name, a non-finite stamp or deadline, and a
deadline more than ``command_max_horizon_s`` after the command's stamp
(header.sim_time) or after the simulator's own time are rejected with a logged
reason (``commands_rejected``). A command past its ``deadline_sim_time`` (or
older than ``command_timeout_s`` of simulated time when it has none) expires
(``commands_expired``), and so does one whose lease lapses (``lease_s`` > 0:
wall seconds from its arrival with no renewed copy; ``commands_lapsed``; real
time only; checked as a control period begins, not between its substeps, where
the renewals that came meanwhile may still wait for this process's interpreter
lock), and the arm brakes (`Robot.brake`: the drives become dampers until it is
still, then hold where it stopped). The arm also brakes at
once when the controller's liveliness token (``resem3d/health/<watch_controller>``)
disappears, e.g. when its process is killed (``controller_lost``); its next
command, from a restarted controller, is taken as usual. That notice needs
Python's interpreter lock, so nothing in this process may hold the lock for
long: the camera sleeps through most of a render instead of blocking in
SAPIEN's read-back (`camera.RenderWait`). An EmergencyStop
engages and releases only when well-formed (`resem3d.estop.classify`; refused
ones are counted in ``estop_refused``); engaged, it brakes and holds the arm and
ignores gripper commands until released.

Queries are checked before anything changes: ``disturb`` needs finite values and
``|distance| <= max_disturb_m``; ``reset`` a seed below 2**32, a finite
``object_scale`` in 0.25..2 (0 = 1) and a known setting. Every reply of a failed
request is ``ok = false`` with ``error = "<kind>: <text>"`` (`error_text`).

Rerun (`viz.SimViz`, rate-limited): every camera's images with pinhole and pose, the
robot (URDF) with its joints, the objects, the success check's values, events.
"""

from __future__ import annotations

import math
import re
import threading
import traceback
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from resem3d import config as cfg
from resem3d import estop as estop_rules
from resem3d import frames, viz
from resem3d.proto import common_pb2, control_pb2, episode_pb2, keys, sensors_pb2, sim_pb2
from resem3d.replies import BadRequest, error_text, finite, require
from resem3d.runtime import Service

from . import messages
from .engine import EngineConfig, SimEngine
from .viz import SimViz


@dataclass(kw_only=True)
class SimulatorConfig(EngineConfig):
    task: str = "mug_to_plate"
    seed: int = 0
    setting: Literal["static", "disturbance"] = "static"
    object_scale: float = 1.0
    mode: Literal["realtime", "lockstep"] = "realtime"
    lockstep_timeout_s: float = 1.0
    camera_hz: float = 10.0
    # A command's validity: deadline - stamp (and deadline - now) at most this; 0.13 s is 2 periods of the
    # controller at its default 15 Hz (its deadline_s is 0.12). Without a deadline: command_timeout_s.
    command_max_horizon_s: float = 0.13
    command_timeout_s: float = 0.13
    watch_controller: str = "controller"     # brake when resem3d/health/<this> disappears ("" = off)
    max_disturb_m: float = 0.5
    publish_ground_truth: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        s = "simulator"
        from .tasks import task_names

        names = task_names()
        cfg.check(self.task in names, s, "task", self.task, f"one of {names}")
        cfg.check(self.seed >= 0, s, "seed", self.seed, "a non-negative integer")
        cfg.check(self.setting in ("static", "disturbance"), s, "setting", self.setting,
                  "'static' or 'disturbance'")
        cfg.check(0.25 <= self.object_scale <= 2.0, s, "object_scale", self.object_scale, "0.25..2.0")
        cfg.check(self.mode in ("realtime", "lockstep"), s, "mode", self.mode, "'realtime' or 'lockstep'")
        cfg.check(0.001 <= self.lockstep_timeout_s <= 60.0, s, "lockstep_timeout_s", self.lockstep_timeout_s,
                  "0.001..60 seconds")
        cfg.check(0.0 < self.camera_hz <= 60.0, s, "camera_hz", self.camera_hz, "0 < camera_hz <= 60 "
                  "(in lockstep mode frames come every round(control_hz / camera_hz) ticks, at least 1)")
        cfg.check(math.isfinite(self.command_max_horizon_s) and 0.0 < self.command_max_horizon_s <= 1.0, s,
                  "command_max_horizon_s", self.command_max_horizon_s,
                  "0 < seconds <= 1 (at most 2 periods of the controller: 0.13 at 15 Hz)")
        cfg.check(0.0 < self.command_timeout_s <= self.command_max_horizon_s, s, "command_timeout_s",
                  self.command_timeout_s, f"0 < seconds <= command_max_horizon_s ({self.command_max_horizon_s})")
        cfg.check(self.watch_controller == "" or bool(re.match(r"^[A-Za-z0-9_\-.]+$", self.watch_controller)), s,
                  "watch_controller", self.watch_controller, "a service name, or '' for none")
        cfg.check(math.isfinite(self.max_disturb_m) and 0.0 < self.max_disturb_m <= 2.0, s, "max_disturb_m",
                  self.max_disturb_m, "0 < metres <= 2")


# the counters that say what braked the arm: a lease lapsed, a deadline passed (either while the controller ran
# is a brake it did not ask for), a renewal that came in the wait below, the controller's liveliness token went
BRAKE_COUNTERS = ("commands_lapsed", "commands_expired", "lease_rechecks_renewed", "controller_lost", "brakes")

# how long a lease that looks lapsed waits for a renewal stuck behind this process's interpreter lock. It
# costs no simulated time: the period it decides has not begun (its wall schedule slips by this, once)
LEASE_RECHECK_S = 0.015


def command_horizon_problem(msg: control_pb2.JointVelocityCommand, now: float, max_horizon_s: float) -> str:
    """Why a command's deadline is refused ('' when it is fine): a non-finite stamp or
    deadline, a stamp after `now` + `max_horizon_s` (from the future), a deadline before its
    stamp, a deadline more than `max_horizon_s` after the stamp or after `now`, or a lease
    (`lease_s`) that is not finite or lies outside 0..`max_horizon_s`."""
    stamp, deadline = msg.header.sim_time, msg.deadline_sim_time
    if not finite(stamp, deadline):
        return f"non-finite stamp {stamp!r} or deadline {deadline!r}"
    if not (math.isfinite(msg.lease_s) and 0.0 <= msg.lease_s <= max_horizon_s):
        return f"lease {msg.lease_s!r} s is not in 0..{max_horizon_s:.3f} s"
    if stamp > now + max_horizon_s + 1e-9:
        return f"stamp {stamp:.3f} s lies after the simulator's time {now:.3f} s"
    if deadline == 0:
        return ""                                   # no deadline: command_timeout_s from its arrival
    if deadline < stamp:
        return f"deadline {deadline:.3f} s lies before the command's stamp {stamp:.3f} s"
    if deadline - stamp > max_horizon_s + 1e-9:
        return (f"deadline {deadline:.3f} s is {deadline - stamp:.3f} s after the command's stamp "
                f"{stamp:.3f} s (at most {max_horizon_s:g} s)")
    if deadline - now > max_horizon_s + 1e-9:
        return (f"deadline {deadline:.3f} s is {deadline - now:.3f} s after the simulator's time "
                f"{now:.3f} s (at most {max_horizon_s:g} s)")
    return ""


SETTINGS = ("static", "disturbance")


def check_reset(req: sim_pb2.ResetRequest) -> None:
    """Refuse (BadRequest) a reset with a bad seed, scale or setting before anything changes."""
    require(req.seed < 2 ** 32, f"seed {req.seed} is not valid: expected 0..{2 ** 32 - 1}")
    require(finite(req.object_scale) and (req.object_scale == 0 or 0.25 <= req.object_scale <= 2.0),
            f"object_scale {req.object_scale!r} is not valid: expected 0.25..2.0 (0 = 1.0)")
    require(req.setting in ("", *SETTINGS), f"setting {req.setting!r} is not valid: expected one of {SETTINGS}")
    from .tasks import task_names

    require(not req.task or req.task in task_names(),
            f"unknown task {req.task[:100]!r}; known: {', '.join(task_names())}")
    require(len(req.options) <= 32 and all(len(k) <= 100 and len(v) <= 1000 for k, v in req.options.items()),
            "options are not valid: at most 32, keys up to 100 and values up to 1000 characters")


def check_disturb(req: sim_pb2.DisturbRequest, objects, max_distance_m: float) -> None:
    """Refuse (BadRequest) a disturbance that is not finite, too far or of an unknown object."""
    require(finite(req.distance, req.direction), f"distance {req.distance!r} and direction {req.direction!r} "
            "must be finite")
    require(abs(req.distance) <= max_distance_m,
            f"distance {req.distance!r} m is not valid: expected |distance| <= {max_distance_m:g} m")
    require(not req.object or req.object in objects,
            f"no object {req.object[:100]!r}; the scene has {sorted(objects)}")


class SimulatorService(Service):
    name = "simulator"
    Config = SimulatorConfig

    def start(self) -> None:
        c = self.config
        self.engine = SimEngine(c)
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self.robot_name = c.robot
        self.engine.reset(c.task, c.seed, setting=c.setting, object_scale=c.object_scale)
        self.viz = SimViz(viz.stream())
        self.episode = 0                 # +1 at every reset (episode.proto)
        self.run_time_offset = 0.0       # simulated seconds of the earlier episodes
        self.episode_wall_ns = time.time_ns()
        self._episode_sent = 0.0
        self.tick_count = 0              # control ticks since start (lockstep tick, header.seq)
        self.frame_seq = 0
        self.command: control_pb2.JointVelocityCommand | None = None
        self.command_received_sim = 0.0
        self._lease_until = math.inf       # monotonic time the command's lease lapses at (inf: none)
        self._cmd_lock = threading.Lock()  # command and its arrival time, set by the command callback
        self._brake_next = False           # brake at the next step (controller lost, emergency stop)
        # ... and within the step under way: set without the lock (a step holds it for its whole
        # period), read by the engine between physics substeps
        self._brake_now = threading.Event()
        self._warned: dict[str, tuple[float, int]] = {}
        self.estop = False
        self.pending_gripper: bool | None = None
        self.stats = {"commands_in": 0, "commands_clamped": 0, "commands_expired": 0, "commands_lapsed": 0,
                      "lease_rechecks_renewed": 0, "commands_rejected": 0,
                      "lockstep_timeouts": 0, "frames_out": 0, "estop_engaged": 0, "estop_refused": 0,
                      "controller_lost": 0, "brakes": 0, "requests_refused": 0}
        self.controller_alive = False
        self.camera_every = max(1, int(round(c.control_hz / c.camera_hz)))
        self.stats["frames_late"] = 0
        self.render_lock = threading.RLock()   # re-entered: a lockstep step renders under it
        self.frames_stop = threading.Event()
        self.frame_thread = None
        self.wall_start = time.monotonic()
        self.sim_start = 0.0
        self.next_wall = time.monotonic()
        r = self.robot_name
        self.pub_state = self.bus.publisher(keys.joint_state(r), sensors_pb2.JointState)
        self.pub_clock = self.bus.publisher(keys.SIM_CLOCK, common_pb2.Header)
        self.pub_episode = self.bus.publisher(keys.SIM_EPISODE, episode_pb2.Episode)
        self.pub_rgbd = {cam: self.bus.publisher(keys.rgbd(r, cam), sensors_pb2.RgbdFrame, drop_when_congested=True)
                         for cam in c.cameras} if c.render else {}
        self.pub_gt = {cam: self.bus.publisher(keys.ground_truth(r, cam), sim_pb2.GroundTruth,
                                               drop_when_congested=True)
                       for cam in c.cameras} if (c.render and c.publish_ground_truth) else {}
        self.bus.subscribe(keys.cmd_joint_velocity(r), control_pb2.JointVelocityCommand, self._on_velocity)
        self.bus.subscribe(keys.cmd_gripper(r), control_pb2.GripperCommand, self._on_gripper)
        self.bus.subscribe(keys.estop(r), control_pb2.EmergencyStop, self._on_estop)
        if c.watch_controller:
            self.bus.watch(keys.health(c.watch_controller), self._on_controller_liveliness)
        for verb, req_t, rep_t, handler in (
                ("reset", sim_pb2.ResetRequest, sim_pb2.ResetReply, self._reset),
                ("evaluate", sim_pb2.EvaluateRequest, sim_pb2.EvaluateReply, self._evaluate),
                ("disturb", sim_pb2.DisturbRequest, sim_pb2.DisturbReply, self._disturb),
                ("ground_truth", sim_pb2.GroundTruthRequest, sim_pb2.GroundTruth, self._ground_truth)):
            self.bus.queryable(keys.sim(verb), req_t, rep_t, self._guarded(verb, handler, rep_t),
                               on_error=self._decode_error_reply(rep_t))
        self._new_episode()
        self._publish_state()
        if c.mode == "realtime" and self.pub_rgbd:
            self.frame_thread = threading.Thread(target=self._frame_worker, name="sim-frames", daemon=True)
            self.frame_thread.start()
        self.log.info("simulating %s seed %d (%s, %s mode, %s)", c.task, c.seed, c.setting, c.mode, c.robot)

    @staticmethod
    def _error_reply(reply_type):
        def make(text: str):
            if reply_type is sim_pb2.GroundTruth:
                return sim_pb2.GroundTruth(error=text)   # no ok field: a set error (and an empty scene)
            return reply_type(ok=False, error=text)
        return make

    def _decode_error_reply(self, reply_type):
        make = self._error_reply(reply_type)

        def on_error(text: str):
            self.stats["requests_refused"] += 1
            return make(error_text("bad_request", text))
        return on_error

    def _guarded(self, verb: str, handler, reply_type):
        """Answer a failing request with an error reply (ok=False, error=...) instead of raising."""
        make = self._error_reply(reply_type)

        def run(req):
            try:
                return handler(req)
            except BadRequest as exc:
                self.stats["requests_refused"] += 1
                text = error_text("bad_request", str(exc))
            except Exception as exc:  # noqa: BLE001 - every failure becomes a reply
                text = error_text("failed", f"{type(exc).__name__}: {exc}")
                # Zenoh finishes a query when its Query object is freed; a traceback kept
                # alive by a reference cycle would hold it (and delay the reply) until a GC run
                traceback.clear_frames(exc.__traceback__)
                exc.__traceback__ = None
            self.log.warning("sim/%s failed: %s", verb, text)
            return make(text)
        return run

    # -- intake ----------------------------------------------------------------
    def _warn(self, what: str, text: str, *args) -> None:
        """A warning at most once a second per kind (a flood of bad messages must not flood the log)."""
        now = time.monotonic()
        last, skipped = self._warned.get(what, (-1e9, 0))
        if now - last >= 1.0:
            self._warned[what] = (now, 0)
            self.log.warning(text + (f" (and {skipped} more like it)" if skipped else ""), *args)
        else:
            self._warned[what] = (last, skipped + 1)

    def _reject(self, reason: str) -> None:
        self.stats["commands_rejected"] += 1
        self._warn("reject", "rejected a joint velocity command: %s", reason)

    def _on_velocity(self, msg: control_pb2.JointVelocityCommand) -> None:
        """Checked and kept without waiting for the step under way: the callback runs on Zenoh's
        thread for the router link, and blocked there it delayed the controller's liveliness
        loss behind it (the brake after a kill -9 came 0.14 s late at load 6)."""
        self.stats["commands_in"] += 1
        robot = self.engine.robot
        if robot is None:                  # between scenes, or after stop: nothing to drive
            return self._reject("no scene is loaded")
        if msg.robot and msg.robot != self.robot_name:
            return self._reject(f"robot {msg.robot!r} is not {self.robot_name!r}")
        if msg.names and list(msg.names) != list(robot.desc.arm_joints):
            return self._reject(f"joint names {list(msg.names)} are not {robot.desc.arm_joints}")
        v = np.asarray(msg.velocity, float)
        if v.shape[0] != len(robot.arm_idx):
            return self._reject(f"expected {len(robot.arm_idx)} joint velocities, got {v.shape[0]}")
        if not np.all(np.isfinite(v)):
            return self._reject("command contains NaN or infinite values")
        now = self.engine.sim_time
        why = command_horizon_problem(msg, now, self.config.command_max_horizon_s)
        if why:
            return self._reject(why)
        with self._cmd_lock:
            self.command = msg
            self.command_received_sim = now
            self._lease_until = (time.monotonic() + msg.lease_s
                                 if msg.lease_s > 0 and self.config.mode == "realtime" else math.inf)
        if self.config.mode == "lockstep":      # the tick waits for it (with the lock released)
            with self.cond:
                self.cond.notify_all()

    def _on_gripper(self, msg: control_pb2.GripperCommand) -> None:
        with self.lock:
            if msg.robot and msg.robot != self.robot_name:
                return
            if self.estop:
                self._warn("gripper", "gripper command ignored: emergency stop engaged")
                return
            if msg.action == control_pb2.GRIPPER_CLOSE:
                self.pending_gripper = True
            elif msg.action == control_pb2.GRIPPER_OPEN:
                self.pending_gripper = False

    def _on_estop(self, msg: control_pb2.EmergencyStop) -> None:
        action, why = estop_rules.classify(msg)
        with self.cond:
            if not action:
                self.stats["estop_refused"] += 1
                self._warn("estop", "refused an emergency stop message: %s", why)
                return
            engaged = action == estop_rules.ENGAGE
            if engaged and not self.estop:
                self.stats["estop_engaged"] += 1
                self.log.warning("emergency stop engaged: %s", msg.reason or "(no reason)")
                self.viz.event(f"emergency stop engaged: {msg.reason or '(no reason)'}", "WARN",
                               self.engine.sim_time)
                self.command = None
                self._brake_next = True
            elif not engaged and self.estop:
                self.log.info("emergency stop released")
                self.viz.event("emergency stop released", "INFO", self.engine.sim_time)
            self.estop = engaged
            self.cond.notify_all()

    def _on_controller_liveliness(self, key: str, alive: bool) -> None:
        if not alive and self.controller_alive:
            self._brake_now.set()              # before waiting for the lock: the step under way brakes
        with self.cond:
            if alive:
                self.controller_alive = True
                return
            if not self.controller_alive:
                return
            self.controller_alive = False
            self.stats["controller_lost"] += 1
            self.log.warning("the controller's liveliness token is gone: braking")
            self.viz.event("controller lost: braking", "WARN", self.engine.sim_time)
            self.command = None
            self._brake_next = True
            self.cond.notify_all()

    def _lease_lapsed(self) -> bool:
        """The command's lease (`lease_s`, wall seconds from its arrival) has passed with no renewal."""
        return self.command is not None and time.monotonic() > self._lease_until

    def _command_and_deadline(self) -> tuple[control_pb2.JointVelocityCommand | None, float]:
        """The command in force and the sim time it expires at (its deadline, or `command_timeout_s`
        after its arrival when it has none)."""
        with self._cmd_lock:
            cmd, received = self.command, self.command_received_sim
        if cmd is None:
            return None, 0.0
        return cmd, (cmd.deadline_sim_time if cmd.deadline_sim_time > 0 else received + self.config.command_timeout_s)

    def _velocity_now(self) -> np.ndarray:
        n = len(self.engine.robot.arm_idx)
        cmd, deadline = self._command_and_deadline()
        if self._brake_next:
            self._brake_next = False
            self._brake_now.clear()
            self.stats["brakes"] += 1
            self.engine.brake()
        if self.estop or cmd is None:
            return np.zeros(n)
        now = self.engine.sim_time
        lapsed = self._lease_lapsed()
        if lapsed:
            # a renewal may have come and wait for this process's interpreter lock (the camera's read-back
            # holds it): let the command callback run before the lapse is believed
            time.sleep(LEASE_RECHECK_S)
            lapsed = self._lease_lapsed()
            if not lapsed:
                self.stats["lease_rechecks_renewed"] += 1
                cmd, deadline = self._command_and_deadline()
                if cmd is None:                           # the controller was lost meanwhile, or an e-stop
                    return np.zeros(n)
        if lapsed or now > deadline + 1e-9:
            self.stats["commands_lapsed" if lapsed else "commands_expired"] += 1
            if lapsed:
                self._warn("lapse", "a command's lease lapsed, braking: no renewal for %.0f ms (lease %.0f ms)",
                           (time.monotonic() - self._lease_until + cmd.lease_s) * 1e3, cmd.lease_s * 1e3)
            with self._cmd_lock:
                if self.command is cmd:          # not one that came in meanwhile
                    self.command = None
            self.stats["brakes"] += 1
            self.engine.brake()
            return np.zeros(n)
        v = np.asarray(cmd.velocity, float)
        clamped, _ = self.engine.robot.check_command(v)
        if np.any(clamped != v):
            self.stats["commands_clamped"] += 1
        return clamped

    # -- loop ------------------------------------------------------------------
    def tick(self) -> float | None:
        c = self.config
        if c.mode == "lockstep":
            deadline = time.monotonic() + c.lockstep_timeout_s
            with self.cond:
                while not (self.command is not None and self.command.tick == self.tick_count):
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.stats["lockstep_timeouts"] += 1
                        break
                    self.cond.wait(left)
            # the step renders under render_lock: take it before the engine lock, in the order a
            # reset takes them (holding cond while waiting for render_lock deadlocked a reset)
            with self.render_lock, self.cond:
                self._step()
                self._periodic()
            return 0.0
        with self.lock:
            self._step()
            self._periodic()
        self.next_wall += self.engine.control_dt
        now = time.monotonic()
        if self.next_wall < now - 1.0:      # far behind: do not try to catch up in a burst
            self.next_wall = now
        return max(0.0, self.next_wall - now)

    def _step(self) -> None:
        e = self.engine
        if e.robot is None:                  # the scene is closed (stopping): nothing to step
            return
        if self.pending_gripper is not None:
            e.set_gripper(self.pending_gripper)
            self.pending_gripper = None
        v = self._velocity_now()
        e.step(v, brake_now=self._brake_now.is_set)
        self.tick_count += 1
        self._publish_state()
        if self.pub_rgbd and self.config.mode == "lockstep" and e.tick % self.camera_every == 0:
            self._publish_frames()

    def _publish_state(self) -> None:
        e = self.engine
        state = e.joint_state()
        self.pub_state.put(messages.joint_state(self.robot_name, state, e.sim_time, self.tick_count))
        self.pub_clock.put(messages.header(e.sim_time, self.tick_count))
        if self.viz.state_due():
            robot = e.robot
            self.viz.state(e.sim_time, [j.name for j in robot.all_joints], robot.articulation.qpos,
                           state["ee_position"], self._scene().objects)

    # -- episodes ----------------------------------------------------------------
    def _episode_msg(self) -> episode_pb2.Episode:
        e = self.engine
        return episode_pb2.Episode(header=messages.header(e.sim_time, self.tick_count), episode=self.episode,
                                   task=e.task.name, seed=e.seed, start_wall_ns=self.episode_wall_ns,
                                   run_time_offset=self.run_time_offset)

    def _new_episode(self) -> None:
        """After a reset (and at the start): announce the episode, log the robot and the scene."""
        e = self.engine
        self.episode_wall_ns = time.time_ns()
        info = viz.EpisodeInfo(self.episode, self.episode_wall_ns, self.run_time_offset, e.task.name)
        viz.EPISODES.update(info)
        self.pub_episode.put(self._episode_msg())
        self._episode_sent = time.monotonic()
        if self.viz.rec is not None:
            scene = self._scene()
            self.viz.episode(info, e.robot.desc.urdf, e.robot.base_pose.p, e.robot.base_pose.q, scene,
                             {int(l.id): (l.object, l.part) for l in scene.labels})

    def _periodic(self) -> None:
        """Once a second the episode (for late joiners); the success check's values for rerun."""
        now = time.monotonic()
        if now - self._episode_sent >= 1.0:
            self._episode_sent = now
            self.pub_episode.put(self._episode_msg())
        if self.viz.check_due():
            try:
                ok, details = self.engine.evaluate()
            except Exception as exc:  # noqa: BLE001 - a check that cannot run now is not logged
                self.log.debug("success check for rerun failed: %s", exc)
                return
            m = messages.evaluation(self.engine.task.name, ok, details, self.engine.sim_time)
            self.viz.check(self.engine.sim_time, ok, dict(m.metrics))

    def _publish_frames(self) -> None:
        """Lockstep: render and publish now (the tick waits, so frames fall on fixed ticks)."""
        with self.render_lock:
            cams = list(self.pub_rgbd)
            self.engine.start_capture(cams)
            gt = {cam: self._gt_message(cam, None, with_image=False) for cam in self.pub_gt}
            self._send_frames(self.engine, cams, self.frame_seq, gt)
            self.frame_seq += 1

    def _send_frames(self, engine, cams, seq, gt) -> None:
        for cam in cams:
            frame = engine.finish_capture(cam)
            msg, blobs = messages.rgbd(frame, seq)
            self.pub_rgbd[cam].put(msg, blobs)
            if self.viz.frame_due(cam):
                self.viz.frame(cam, frame.rgb, frame.depth, frame.ids, frame.intrinsics, frame.position,
                               frame.rotation, frame.sim_time, msg.header.wall_time_ns)
            if cam in gt:
                g = gt[cam]
                g.camera = cam
                g.segmentation.CopyFrom(messages.label_image(frame.ids))
                g.intrinsics.CopyFrom(messages.intrinsics_msg(frame.intrinsics))
                g.camera_pose.CopyFrom(frames.matrix_pose(messages.camera_matrix(frame)))
                self.pub_gt[cam].put(g)
        self.stats["frames_out"] += 1

    def _frame_worker(self) -> None:
        """Real time: render at camera_hz of wall time on this thread, so that the physics
        goes on while the software renderer works. The scene's state is copied to the
        renderer under the engine lock (a consistent snapshot); the render and the read-back
        run outside it. A frame that comes late delays the next (counted: frames_late)."""
        period = 1.0 / self.config.camera_hz
        next_t = time.monotonic()
        while not self.frames_stop.is_set():
            now = time.monotonic()
            if now < next_t:
                self.frames_stop.wait(next_t - now)
                continue
            next_t += period
            if next_t < time.monotonic() - period:     # more than a period behind: drop it, resync
                self.stats["frames_late"] += 1
                next_t = time.monotonic()
            try:
                with self.render_lock:
                    with self.lock:
                        engine = self.engine
                        cams = list(self.pub_rgbd)
                        engine.start_capture(cams)
                        gt = {cam: self._gt_message(cam, None, with_image=False) for cam in self.pub_gt}
                        seq = self.frame_seq
                        self.frame_seq += 1
                    self._send_frames(engine, cams, seq, gt)
            except Exception:  # noqa: BLE001 - a failed frame must not stop the worker
                if self.frames_stop.is_set():   # stopping: the frame in flight may find the bus closed
                    return
                if self.bus.closed:             # the service's bus is gone: rendering on would only burn a core
                    self.log.warning("the bus is closed: the camera stops")
                    return
                self.log.exception("publishing a frame failed")
                self.frames_stop.wait(0.5)

    # -- queryables --------------------------------------------------------------
    def _scene(self) -> sim_pb2.SceneDescription:
        return messages.scene(self.engine.describe(), self.robot_name, list(self.engine.cameras), self.tick_count)

    def _reset(self, req: sim_pb2.ResetRequest) -> sim_pb2.ResetReply:
        check_reset(req)
        with self.render_lock, self.cond:
            task = req.task or self.config.task
            elapsed = self.engine.sim_time
            self.engine.reset(task, int(req.seed), setting=req.setting or "static",
                              object_scale=req.object_scale or 1.0, options=dict(req.options))
            self.command = None
            self.pending_gripper = None
            self.next_wall = time.monotonic()
            self.run_time_offset += elapsed
            self.episode += 1
            self._new_episode()
            self._publish_state()
            self.log.info("reset to %s seed %d (%s): episode %d", task, req.seed, req.setting or "static",
                          self.episode)
            return sim_pb2.ResetReply(ok=True, scene=self._scene(), episode=self.episode,
                                      start_wall_ns=self.episode_wall_ns)

    def _evaluate(self, req: sim_pb2.EvaluateRequest) -> sim_pb2.EvaluateReply:
        with self.lock:
            point = [req.point.x, req.point.y, req.point.z] if req.has_point else None
            ok, details = self.engine.evaluate(point)
            reply = messages.evaluation(self.engine.task.name, ok, details, self.engine.sim_time)
            self.viz.check(self.engine.sim_time, ok, dict(reply.metrics), verdict=True)
            return reply

    def _disturb(self, req: sim_pb2.DisturbRequest) -> sim_pb2.DisturbReply:
        with self.lock:
            check_disturb(req, self.engine.objects, self.config.max_disturb_m)
            d = self.engine.disturb(req.object or None, req.distance or None,
                                    req.direction if req.has_direction else None)
            pose = self.engine.objects[d["object"]].pose
            dx, dy, dz = d["displacement"]
            self.viz.event(f"disturbance: {d['object']} moved by ({dx:.3f}, {dy:.3f}, {dz:.3f}) m", "WARN",
                           self.engine.sim_time)
            return sim_pb2.DisturbReply(ok=True, object=d["object"], displacement=common_pb2.Vec3(x=dx, y=dy, z=dz),
                                        pose=messages.pose_msg(pose.p, pose.q))

    def _gt_message(self, camera: str, frame=None, *, with_image: bool = True) -> sim_pb2.GroundTruth:
        e = self.engine
        held = e.grasped
        msg = sim_pb2.GroundTruth(header=messages.header(e.sim_time, self.tick_count), scene=self._scene(),
                                  held=held is not None, held_object=held or "")
        if camera and with_image:
            if frame is None:
                frame = e.capture(camera, noise=False)
            msg.camera = camera
            msg.segmentation.CopyFrom(messages.label_image(frame.ids))
            msg.intrinsics.CopyFrom(messages.intrinsics_msg(frame.intrinsics))
            msg.camera_pose.CopyFrom(frames.matrix_pose(messages.camera_matrix(frame)))
        return msg

    def _ground_truth(self, req: sim_pb2.GroundTruthRequest) -> sim_pb2.GroundTruth:
        with self.render_lock, self.lock:
            if req.camera and req.camera not in self.engine.cameras:
                raise BadRequest(f"no camera {req.camera[:100]!r}; configured: {sorted(self.engine.cameras)}")
            return self._gt_message(req.camera if req.segmentation else "")

    def counters(self) -> dict[str, float]:
        out = super().counters()
        out.update({k: float(v) for k, v in self.stats.items()})
        robot = self.engine.robot
        out["commands_clamped_engine"] = float(robot.stats.clamped) if robot else 0.0
        wall = time.monotonic() - self.wall_start
        out["sim_time"] = self.engine.sim_time
        out["episode"] = float(self.episode)
        out["rerun_errors"] = float(self.viz.errors)
        out["realtime_factor"] = self.tick_count * self.engine.control_dt / wall if wall > 0 else 0.0
        return out

    def stop(self) -> None:
        self.frames_stop.set()
        if self.frame_thread is not None and self.frame_thread.is_alive():
            self.frame_thread.join(1.0)
        with self.lock:
            self.engine.close_scene()
