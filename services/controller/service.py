"""The controller service: the bus adapter around `ArmController`.

Subscribes (robot = `robot_id`, default the robot's name):
- ``resem3d/<robot>/joint_state`` (JointState): positions of the arm joints by name;
- ``resem3d/<robot>/constraints/*`` (ConstraintSet): tracked points by id; a goal
  term with a `constraint_id` follows its point at every iteration (a point
  reported LOST does not move the target: the last known position is kept);
- ``resem3d/<robot>/controller/cost`` (CostSpec): the goal; an empty one clears it;
- ``resem3d/<robot>/estop`` (EmergencyStop): engage halts at once (a zero command
  is sent from the callback), release resumes;
- ``resem3d/<robot>/scene/field`` (SceneField), when `scene_weight` > 0: the
  scene distance field, built by the controller's own worker
  (`scene_worker`: a process of its own started and watched by this service
  when `scene_process`, a thread here otherwise) from the depth of the newest
  frame of each of `scene_cameras`, with the robot's own points (within
  `robot_pad` of its URDF collision surface at the joint state nearest the
  frame's sim time, `resem3d.robots.surface`) and, while the gripper holds something, the
  points near the tool and those within `scene_object_radius` of the points
  of the objects the goal touches (its `scene_exempt`) left out (`scene_field`; a voxel is occupied from
  `scene_min_points` points on, so that lone depth-noise points are not),
  rebuilt at up to `scene_rate_hz`; the control loop takes the newest one for
  its collision term, for every goal. A field that does not decode is dropped
  (logged, counted). Off by default
  (`scene_weight = 0`; 30 when on). History, in task runs on this machine:
  with weight 100 and the cost's spheres as the self-filter, the arm's own
  elbow and wrist points stayed in the field and the controller pushed the arm
  off its own ghost; with the URDF self-filter, the hand's side spheres held a
  pen grasp 6 cm short of its target beside a mug (pen_into_holder, seed 100;
  replayed offline from the recorded field: 2 of 2 converged with weight 30 or
  10, 0 of 2 with 100, all collision-free on the MPPI bench's obstacles);
  with the field built in its own process and the touched objects left out
  (the task suite on seed 100, see the README): 2-3 of 10 tasks against 4 of
  10 with the term off, contact-free in 6 of 10 episodes against 4 of 10.
  Near the goal the margin tapers to 0 (`scene_margin_taper`). Points
  below `scene_min_z` (base frame; the workcell's table top is z = 0; 2 cm:
  the depth noise puts 4 % of the table's points above 1 cm, 0.15 % above
  2 cm) are left out: the table itself would put every sphere of an arm
  working near it into the field's broad phase and make low goals stall (the
  `plane` term, `floor_z`, is the way to keep the arm off the table); what
  stands on it is the field's business (a pen lying flat is not).

Publishes at `rate_hz` (default 15; `trigger = "rate"`), or once per new joint
state (`trigger = "state"`, for the simulator's lockstep mode: the simulator
waits for the command answering its tick, so the loop runs as fast as both
compute; with no new state within 1/rate_hz the watchdog path still runs). The
rollout step `dt` should equal how long a command is applied: 1/rate_hz in
real time, the simulator's control period (1/control_hz) in lockstep:
- ``resem3d/<robot>/cmd/joint_velocity`` (JointVelocityCommand), valid until the
  joint state's sim time + `deadline_s`, `tick` = the joint state's header seq,
  with a lease of `command_lease_s` wall seconds that a thread of its own
  renews every `lease_renew_s` (`CommandLease`; real time only);
- ``resem3d/<robot>/controller/status`` (ControllerStatus).

Safety: the command is the safe one of `safety.safe_command`; with no joint
state fresher than `watchdog_s` (wall clock of this process) the command is
zero and the status STALE_STATE. A joint state that lacks an arm joint, has a
non-finite value or names another robot is dropped with a logged reason (and
counted); a cost spec that does not validate is rejected (the next status is
FAULT with the reason) and the previous goal is kept.

Timers of a goal (timeout, no progress) use the joint state's sim time when it
is set (> 0), the wall clock otherwise.

Base frame check: goals are in the world frame and the controller maps them
with `base_position` / `base_orientation`. When the joint state carries the
robot's own `ee_pose`, the controller compares it with base · FK(q); a
difference above `base_check_m` is logged (at most every 5 s), counted and
appended to the status message, since every world-frame goal would then be
missed by that much.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from resem3d import config as cfg
from resem3d import viz
from resem3d.proto import common_pb2, constraints_pb2, control_pb2, controller_pb2, keys, sensors_pb2
from resem3d.robots import ROBOTS, get_robot, joint_positions
from resem3d.runtime import Service

from .costs import BaseFrame, CostSpecError, quat_to_matrix, spec_from_proto
from .safety import Watchdog
from .viz import ControllerViz

log = logging.getLogger("resem3d.controller")

STATES = {
    "idle": controller_pb2.CONTROLLER_IDLE, "waiting": controller_pb2.CONTROLLER_WAITING,
    "running": controller_pb2.CONTROLLER_RUNNING, "converged": controller_pb2.CONTROLLER_CONVERGED,
    "no_progress": controller_pb2.CONTROLLER_NO_PROGRESS, "timeout": controller_pb2.CONTROLLER_TIMEOUT,
    "stopped": controller_pb2.CONTROLLER_STOPPED, "stale": controller_pb2.CONTROLLER_STALE_STATE,
    "fault": controller_pb2.CONTROLLER_FAULT,
}


@dataclass(kw_only=True)
class ControllerConfig:
    """Settings of the controller (``[controller]``).

    `noise_var` defaults to 0.3 (rad/s)², not the official 10: with the kinematic
    model at dt = 1/15 s and velocity limits of about 1 rad/s, variance 10
    saturates almost every sample at the limits and the closed loop stalls a few
    centimetres from the target (the `mppi` benchmark measures both). The other
    MPPI parameters are the official ones. `ik_guide`, `ik_attraction`,
    `antithetic`, `fine_distance`, `velocity_weight` and `joint_limit_weight`
    are this project's additions (see `core` and `mppi`); set them to false / 0 (and
    `ik_seed_distance` very large) for the official algorithm.
    """

    robot: str = "panda"
    robot_id: str = ""                 # the robot's name on the bus; default: `robot`
    rate_hz: float = 15.0
    trigger: Literal["rate", "state"] = "rate"
    samples: int = 512
    horizon: int = 16
    dt: float = 0.0                    # rollout step, s; 0 = 1 / rate_hz
    noise_var: float = 0.3
    gamma: float = 0.95
    beta_adapt_iters: int = 1
    velocity_scale: float = 0.5        # of the URDF velocity limits
    limit_margin: float = 0.0          # rad, kept from the position limits
    ik_seed_distance: float = 0.15     # m
    ik_guide: bool = True              # offer the line towards the IK solution as a sample
    ik_attraction: float = 5.0         # joint-space pull towards an exact IK solution (0 = off)
    antithetic: bool = True            # mirrored noise pairs
    fine_distance: float = 0.05        # m: sampling noise shrinks below this position error ...
    fine_min_scale: float = 0.2        # ... to this fraction
    fine_joint: float = 0.2            # rad: the same for joint-space goals
    velocity_weight: float = 0.1       # velocity term added to specs without one (0 = off)
    joint_limit_weight: float = 10.0   # joint_limits term added to specs without one (0 = off) ...
    joint_limit_margin: float = 0.02   # ... with this margin, rad
    floor_z: float | None = None       # world z of the table the arm must stay above (None = no floor term) ...
    floor_weight: float = 20.0         # ... its weight (targets within ~6 cm of the plane may stall, see core)
    scene_weight: float = 0.0          # scene collision term against the scene distance field (0 = off; 30 when on) ...
    scene_margin: float = 0.03         # ... its margin (m) ...
    scene_exempt_radius: float = 0.08  # ... and the exemption ball around the position target (m) ...
    scene_margin_taper: float = 0.15   # ... the margin shrinks to 0 over this last distance to that target (m)
    scene_cameras: list[str] = field(default_factory=lambda: ["front"])   # depth for the field ([] = none)
    scene_rate_hz: float = 10.0        # most field rebuilds per second (the fixed camera's 640x480 rate)
    scene_stride: int = 4              # every n-th depth pixel
    scene_voxel: float = 0.03          # m (see scene_field.SceneFieldBuilder)
    scene_min_z: float = 0.02          # m, base frame: lower points are the table top (left out, see below)
    scene_min_points: int = 2          # points a voxel needs to be occupied (lone depth-noise points are not)
    scene_held_radius: float = 0.08    # m around the tool left out while the gripper holds something
    scene_object_radius: float = 0.08  # m around the touched objects' points (CostSpec.scene_exempt), left out
    scene_object_pad: float = 0.02     # m the touched objects' boxes (CostSpec.scene_exempt_box) grow by, left out
    scene_process: bool = True         # build the field in a process of its own (scene_worker; false = a thread here)
    watchdog_s: float = 0.1
    deadline_s: float = 0.12           # the simulator refuses more than its command_max_horizon_s (0.13)
    command_lease_s: float = 0.03      # wall s a command stays in force unless renewed (0 = none; CommandLease)
    lease_renew_s: float = 0.005       # ... renewed this often by a thread of its own (trigger "rate" only)
    base_check_m: float = 0.01         # tolerated |base·FK(q) - reported ee_pose| (0 = no check)
    compile: bool = False              # torch.compile the batched FK (~15-20 s on the first iteration; ~15% faster steps)
    threads: int = 1                   # torch threads; 1 keeps the tail short on a shared 2-core machine
    seed: int = 0
    base_position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # w, x, y, z; [] = the workcell's mounting of the robot (resem3d.robots: the UR5e's base is turned by pi)
    base_orientation: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        s = "controller"
        cfg.check(self.robot in ROBOTS, s, "robot", self.robot, f"one of {list(ROBOTS)}")
        cfg.check(self.rate_hz > 0 and math.isfinite(self.rate_hz), s, "rate_hz", self.rate_hz, "a rate > 0")
        cfg.check(self.samples >= 4, s, "samples", self.samples, "an integer >= 4")
        cfg.check(self.horizon >= 2, s, "horizon", self.horizon, "an integer >= 2")
        cfg.check(self.dt >= 0 and math.isfinite(self.dt), s, "dt", self.dt, "seconds >= 0 (0 = 1/rate_hz)")
        cfg.check(self.noise_var > 0 and math.isfinite(self.noise_var), s, "noise_var", self.noise_var, "a variance > 0")
        cfg.check(0 < self.gamma <= 1, s, "gamma", self.gamma, "0 < gamma <= 1")
        cfg.check(self.beta_adapt_iters >= 1, s, "beta_adapt_iters", self.beta_adapt_iters, "an integer >= 1")
        cfg.check(0 < self.velocity_scale <= 1, s, "velocity_scale", self.velocity_scale, "0 < scale <= 1")
        cfg.check(self.limit_margin >= 0, s, "limit_margin", self.limit_margin, "rad >= 0")
        cfg.check(self.ik_attraction >= 0 and math.isfinite(self.ik_attraction), s, "ik_attraction",
                  self.ik_attraction, "a finite weight >= 0")
        cfg.check(self.fine_distance >= 0, s, "fine_distance", self.fine_distance, "metres >= 0 (0 = off)")
        cfg.check(self.fine_joint >= 0, s, "fine_joint", self.fine_joint, "rad >= 0 (0 = off)")
        cfg.check(0 < self.fine_min_scale <= 1, s, "fine_min_scale", self.fine_min_scale, "0 < scale <= 1")
        cfg.check(self.velocity_weight >= 0 and math.isfinite(self.velocity_weight), s, "velocity_weight",
                  self.velocity_weight, "a finite weight >= 0")
        cfg.check(self.joint_limit_weight >= 0 and math.isfinite(self.joint_limit_weight), s,
                  "joint_limit_weight", self.joint_limit_weight, "a finite weight >= 0")
        cfg.check(self.floor_z is None or math.isfinite(self.floor_z), s, "floor_z", self.floor_z,
                  "a finite height (m) or none")
        cfg.check(self.floor_weight >= 0 and math.isfinite(self.floor_weight), s, "floor_weight",
                  self.floor_weight, "a finite weight >= 0")
        cfg.check(self.scene_rate_hz > 0, s, "scene_rate_hz", self.scene_rate_hz, "a rate > 0")
        cfg.check(self.scene_stride >= 1, s, "scene_stride", self.scene_stride, "an integer >= 1")
        cfg.check(self.scene_voxel >= 0.005, s, "scene_voxel", self.scene_voxel, "metres >= 0.005")
        cfg.check(math.isfinite(self.scene_min_z), s, "scene_min_z", self.scene_min_z, "a finite height (m)")
        cfg.check(self.scene_min_points >= 1, s, "scene_min_points", self.scene_min_points, "an integer >= 1")
        for name in ("scene_weight", "scene_margin", "scene_exempt_radius", "scene_held_radius", "scene_margin_taper",
                     "scene_object_radius", "scene_object_pad"):
            v = getattr(self, name)
            cfg.check(v >= 0 and math.isfinite(v), s, name, v, "a finite number >= 0")
        cfg.check(self.joint_limit_margin >= 0, s, "joint_limit_margin", self.joint_limit_margin, "rad >= 0")
        cfg.check(self.watchdog_s > 0, s, "watchdog_s", self.watchdog_s, "seconds > 0")
        cfg.check(self.deadline_s > 0, s, "deadline_s", self.deadline_s, "seconds > 0")
        cfg.check(math.isfinite(self.command_lease_s) and 0 <= self.command_lease_s <= self.deadline_s, s,
                  "command_lease_s", self.command_lease_s, f"0 <= seconds <= deadline_s ({self.deadline_s}); 0 = off")
        cfg.check(self.command_lease_s == 0 or 0 < self.lease_renew_s <= self.command_lease_s / 2, s,
                  "lease_renew_s", self.lease_renew_s,
                  f"0 < seconds <= half of command_lease_s ({self.command_lease_s})")
        cfg.check(self.base_check_m >= 0, s, "base_check_m", self.base_check_m, "metres >= 0 (0 = off)")
        cfg.check(self.threads >= 1, s, "threads", self.threads, "an integer >= 1")
        cfg.check(len(self.base_position) == 3 and all(map(math.isfinite, self.base_position)), s,
                  "base_position", self.base_position, "3 finite numbers (m)")
        cfg.check(not self.base_orientation
                  or (len(self.base_orientation) == 4 and all(map(math.isfinite, self.base_orientation))
                      and np.linalg.norm(self.base_orientation) > 1e-6), s, "base_orientation",
                  self.base_orientation, "a quaternion w, x, y, z, or [] for the robot's mounting")
        if self.robot_id:
            try:
                keys.joint_state(self.robot_id)
            except ValueError as exc:
                raise cfg.ConfigError(f"[controller] robot_id = {self.robot_id!r} is not valid: {exc}") from None

    @property
    def bus_robot(self) -> str:
        return self.robot_id or self.robot

    @property
    def step_dt(self) -> float:
        return self.dt or 1.0 / self.rate_hz


def core_config(c: ControllerConfig):
    from .core import CoreConfig
    from .mppi import MPPIConfig

    return CoreConfig(mppi=MPPIConfig(samples=c.samples, horizon=c.horizon, dt=c.step_dt, noise_var=c.noise_var,
                                      gamma=c.gamma, beta_adapt_iters=c.beta_adapt_iters, seed=c.seed,
                                      antithetic=c.antithetic),
                      velocity_scale=c.velocity_scale, limit_margin=c.limit_margin,
                      ik_seed_distance=c.ik_seed_distance, ik_guide=c.ik_guide, ik_attraction=c.ik_attraction,
                      fine_distance=c.fine_distance, fine_joint=c.fine_joint,
                      fine_min_scale=c.fine_min_scale, velocity_weight=c.velocity_weight,
                      joint_limit_weight=c.joint_limit_weight, joint_limit_margin=c.joint_limit_margin,
                      floor_z=c.floor_z, floor_weight=c.floor_weight,
                      scene_weight=c.scene_weight, scene_margin=c.scene_margin,
                      scene_exempt_radius=c.scene_exempt_radius, scene_margin_taper=c.scene_margin_taper,
                      compile=c.compile)


class CommandLease:
    """The newest joint command, and the copies that renew its lease until its deadline.

    Why: a killed controller's links, and so the liveliness token the
    simulator brakes on, close only when the kernel has torn down the
    process's memory: 12-117 ms after SIGKILL in the brake benchmark's runs,
    the longer ones under load; and the
    command's deadline (`deadline_s`, two control periods of simulated time)
    may be later still. A command with a lease of L wall seconds lapses in the
    simulator L after it arrived unless a copy renews it, and a copy comes
    every `renew_s` from a thread of this process, which dies with it at
    once; so the arm brakes within L of the last copy, however long the kernel
    takes. A copy is the same command (velocities, tick, deadline, stamp) with
    a new sequence number and wall stamp: the deadline keeps guarding against
    a controller that is alive but no longer computing, since no copy is sent
    once the newest joint state's sim time has passed it, or once the command is
    older in wall time than its deadline lies after its stamp (no states come).

    Chosen: L = 30 ms, renewed every 5 ms. The simulator checks the lease as
    each control period begins (every 50 ms at 20 Hz), and a period, once
    begun, runs its 50 ms of physics at once; so after a kill the arm brakes at
    the start of the first period that begins more than L after the last copy.
    The simulator runs its command callback only when its own threads release
    the interpreter lock (the camera's read-back holds it): with L = 30 ms it
    saw gaps of 32-45 ms between renewals that the renewer had sent at most 26
    ms apart. So a lease that looks lapsed is believed only after a 15 ms wait
    that lets such a callback run (`simulator.service.LEASE_RECHECK_S`).
    Measured (`resem3d bench brake`, kills at random phases of the period,
    alternating with and without the lease, commit a9addc1): idle, 6 of 6 within
    0.1 s of simulated time with it (max 0.059 s) and 6 of 6 without (max 0.062 s);
    beside two CPU hogs 8 of 8 (max 0.067 s) against 8 of 8 (max 0.089 s), the
    process taking 30-37 ms (p50) to go; no lease lapsed while the controller
    ran (``commands_lapsed``; the benchmark's ``lapsed_while_live``). In the
    earlier runs of the same lease with a 5 ms wait the process took up to 89
    ms to go, and every kill with the lease was within 0.1 s (36 of 36);
    without it the worst were 0.112 s idle and 0.142 s under the hogs. In the
    task suite on seed 101, 3 of 10 episodes had one lapse each. In tuning runs
    that killed as a state arrived:
    L = 45 ms without the wait gave stops of 0.087-0.099 s under the hogs, just
    inside the target, and 1-2 lapses a task; L = 25-30 ms without it, 1-5
    lapses a task even idle.
    """

    def __init__(self, lease_s: float, renew_s: float) -> None:
        self.lease_s = float(lease_s)
        self.renew_s = float(renew_s)
        self.last: control_pb2.JointVelocityCommand | None = None
        self.sent_ns = 0

    def command(self, msg: control_pb2.JointVelocityCommand) -> control_pb2.JointVelocityCommand:
        """Give `msg` its lease and keep it as the one to renew."""
        msg.lease_s = self.lease_s
        self.last = msg
        self.sent_ns = msg.header.wall_time_ns or time.time_ns()
        return msg

    def renewal(self, seq: int, state_sim_time: float, now_ns: int | None = None
                ) -> control_pb2.JointVelocityCommand | None:
        """A copy of the newest command to send now, with header seq `seq`; None when there is
        none, when the newest joint state (`state_sim_time`) lies past its deadline, or when it was
        computed longer ago (wall clock, `now_ns`) than its deadline lies after its stamp."""
        m = self.last
        if m is None:
            return None
        now_ns = time.time_ns() if now_ns is None else now_ns
        span = m.deadline_sim_time - m.header.sim_time
        if m.deadline_sim_time > 0 and (state_sim_time > m.deadline_sim_time
                                        or now_ns - self.sent_ns > span * 1e9):
            return None
        out = control_pb2.JointVelocityCommand()
        out.CopyFrom(m)
        out.header.seq = seq
        out.header.wall_time_ns = now_ns
        return out


class ControllerService(Service):
    name = "controller"
    Config = ControllerConfig

    def start(self) -> None:
        import torch

        from .core import ArmController

        c: ControllerConfig = self.config
        torch.set_num_threads(c.threads)
        self.spec = get_robot(c.robot)
        base = BaseFrame(np.asarray(c.base_position, dtype=float),
                         quat_to_matrix(c.base_orientation or self.spec.mount_quat))
        self.ctl = ArmController(self.spec, core_config(c), base)
        self.robot = c.bus_robot
        self.lock = threading.Lock()
        self.new_state = threading.Condition(self.lock)
        self.state_count = 0
        self.processed_count = 0
        self._tick_due = 0.0                # when the current tick was due (the rate trigger's schedule; 0 = none yet)
        self.watchdog = Watchdog(c.watchdog_s)
        self.q: np.ndarray | None = None
        self.state_sim_time = 0.0
        self.state_wall_ns = 0
        self.state_seq = 0
        self.viz = ControllerViz(viz.stream(), self.spec.arm_joint_names)
        self.pending_spec = None            # (CostSpec | None,) when a new goal arrived
        self.pending_points: dict[str, np.ndarray] = {}
        self.spec_error = ""
        self.seq = 0
        self.pub_lock = threading.Lock()
        # lockstep (trigger "state") has no wall time to lease in, and a command with a lease must be renewed
        self.lease = (CommandLease(c.command_lease_s, c.lease_renew_s)
                      if c.command_lease_s > 0 and c.trigger == "rate" else None)
        self._renew_stop = threading.Event()
        self._renewer: threading.Thread | None = None
        self.counts = {"rejected_states": 0, "rejected_specs": 0, "commands": 0, "renewals": 0, "renewals_late": 0,
                       "renewal_gap_ms_max": 0.0, "stale_ticks": 0,
                       "base_mismatch_ticks": 0}
        self.ee_reported: np.ndarray | None = None
        self._base_warned_s = -math.inf
        self.last = None
        self._start_scene(base)
        self.cmd_pub = self.bus.publisher(keys.cmd_joint_velocity(self.robot), control_pb2.JointVelocityCommand)
        self.status_pub = self.bus.publisher(keys.controller_status(self.robot), controller_pb2.ControllerStatus,
                                             drop_when_congested=True)
        self.bus.subscribe(keys.joint_state(self.robot), sensors_pb2.JointState, self.on_joint_state)
        self.bus.subscribe(keys.constraints(self.robot, "_").rsplit("/", 1)[0] + "/*", constraints_pb2.ConstraintSet,
                           self.on_constraints)
        self.bus.subscribe(keys.controller_cost(self.robot), controller_pb2.CostSpec, self.on_cost_spec)
        self.bus.subscribe(keys.estop(self.robot), control_pb2.EmergencyStop, self.on_estop)
        if self.lease is not None:
            self._renewer = threading.Thread(target=self._renew_loop, name="command-lease", daemon=True)
            self._renewer.start()

    def _renew_loop(self) -> None:
        """Send a copy of the newest command every `lease_renew_s` (`CommandLease`)."""
        period = self.lease.renew_s
        last_sent = None
        while not self._renew_stop.wait(period):
            with self.lock:
                state_sim_time = self.state_sim_time
            with self.pub_lock:
                msg = self.lease.renewal(self.seq, state_sim_time)
                if msg is None:
                    last_sent = None
                    continue
                self.seq += 1
                try:
                    self.cmd_pub.put(msg)
                except Exception as exc:   # the bus is closing: the loop ends with the service
                    log.debug("lease renewal not sent: %s", exc)
                    continue
                now = time.monotonic()
                if last_sent is not None:  # the longest wait between two copies: the lease must outlast it
                    gap_ms = (now - last_sent) * 1e3
                    self.counts["renewal_gap_ms_max"] = max(self.counts["renewal_gap_ms_max"], gap_ms)
                    if gap_ms > self.lease.lease_s * 1e3:
                        self.counts["renewals_late"] += 1
                last_sent = now
                self.counts["renewals"] += 1

    # -- the scene distance field ------------------------------------------------
    def _start_scene(self, base) -> None:
        c: ControllerConfig = self.config
        self.pending_field = None
        self.scene_worker = None            # a SceneFieldWorker thread (scene_process = false)
        self.scene_proc = None              # or the worker's process
        self.scene_restarts: collections.deque = collections.deque(maxlen=8)
        self._scene_watched_s = 0.0
        self.counts.update({"scene_fields": 0, "scene_build_ms": 0.0, "scene_rejected": 0, "scene_worker_exits": 0})
        if c.scene_weight <= 0 or not c.scene_cameras:
            return
        from resem3d.proto import scene_field_pb2

        self.bus.subscribe(keys.scene_field(self.robot), scene_field_pb2.SceneField, self.on_scene_field)
        bc = self.bus.config
        in_process = not c.scene_process
        if c.scene_process and bc.mode == "peer" and not bc.listen:
            # peers do not forward for each other: the worker's peer could reach the others but not this one
            log.warning("scene_process = true needs a listening peer or client mode (bus listen = []): the scene "
                        "field is built in a thread of this process")
            in_process = True
        if not in_process:
            self._spawn_scene_worker()
        else:
            from .scene_worker import SceneFieldWorker

            self.scene_worker = SceneFieldWorker(c, self.bus)
            self.scene_worker.start()

    def _spawn_scene_worker(self) -> None:
        import subprocess

        from resem3d.runtime import spawn_dying_with_parent

        from .scene_worker import worker_command

        self.scene_restarts.append(time.monotonic())
        self.scene_proc = spawn_dying_with_parent(worker_command(self.config, self.bus.config),
                                                  stdin=subprocess.DEVNULL)
        log.info("scene field worker started (pid %d)", self.scene_proc.pid)

    def _watch_scene_worker(self) -> None:
        """Start the worker again when it exited (at most 8 starts in any 60 s: then it stays down, logged)."""
        proc = self.scene_proc
        if proc is None or proc.poll() is None:
            return
        self.counts["scene_worker_exits"] += 1
        self.scene_proc = None
        recent = [t for t in self.scene_restarts if time.monotonic() - t < 60.0]
        if len(recent) >= self.scene_restarts.maxlen:
            log.error("scene field worker exited with status %s, %d starts within 60 s: the collision term keeps "
                      "its last field", proc.returncode, len(recent))
            return
        log.warning("scene field worker exited with status %s; starting it again", proc.returncode)
        self._spawn_scene_worker()

    def on_scene_field(self, msg) -> None:
        from .scene_field import SceneField

        if msg.robot and msg.robot != self.robot:
            return
        try:
            field = SceneField.from_proto(msg)
        except ValueError as exc:
            with self.lock:
                self.counts["scene_rejected"] += 1
            log.warning("dropped scene field: %s", exc)
            return
        with self.lock:
            self.pending_field = field
            self.counts["scene_fields"] += 1
            self.counts["scene_build_ms"] = msg.build_ms

    def stop(self) -> None:
        if getattr(self, "_renewer", None) is not None:
            self._renew_stop.set()
            self._renewer.join(timeout=1.0)
        if getattr(self, "scene_worker", None) is not None:
            self.scene_worker.stop()
        proc = getattr(self, "scene_proc", None)
        if proc is not None:
            self.scene_proc = None
            proc.terminate()
            try:
                proc.wait(timeout=3.0)
            except Exception:
                proc.kill()
        super().stop()

    # -- callbacks (Zenoh's thread) ---------------------------------------------
    def on_joint_state(self, msg: sensors_pb2.JointState) -> None:
        if msg.robot and msg.robot != self.robot:
            self._reject_state(f"joint state for robot {msg.robot!r}, this controller drives {self.robot!r}")
            return
        if not math.isfinite(msg.header.sim_time):   # it would stamp (and date) every command after it
            self._reject_state(f"non-finite sim_time {msg.header.sim_time!r}")
            return
        try:
            q = joint_positions(msg, self.spec.arm_joint_names)
        except ValueError as exc:
            self._reject_state(str(exc))
            return
        ee = None
        if msg.HasField("ee_pose"):
            o = msg.ee_pose.orientation
            if abs(o.w) + abs(o.x) + abs(o.y) + abs(o.z) > 0.5:
                p = msg.ee_pose.position
                ee = np.array([p.x, p.y, p.z])
        with self.lock:
            self.q = q
            self.ee_reported = ee
            self.state_sim_time = msg.header.sim_time
            self.state_wall_ns = msg.header.wall_time_ns
            self.state_seq = msg.header.seq
            self.state_count += 1
            self.watchdog.feed(time.monotonic())
            self.new_state.notify_all()

    def _reject_state(self, why: str) -> None:
        with self.lock:
            self.counts["rejected_states"] += 1
        log.warning("dropped joint state: %s", why)

    def on_constraints(self, msg: constraints_pb2.ConstraintSet) -> None:
        points = {}
        for p in msg.points:
            if p.track_state == constraints_pb2.LOST:
                continue                    # keep following the last position the tracker was sure of
            xyz = np.array([p.position.x, p.position.y, p.position.z])
            if p.id and np.isfinite(xyz).all():
                points[p.id] = xyz
        with self.lock:
            self.pending_points.update(points)

    def on_cost_spec(self, msg: controller_pb2.CostSpec) -> None:
        if not msg.terms:
            with self.lock:
                self.pending_spec = (None,)
                self.spec_error = ""
            return
        try:
            spec = spec_from_proto(msg)
        except CostSpecError as exc:
            with self.lock:
                self.counts["rejected_specs"] += 1
                self.spec_error = f"rejected cost spec {msg.id!r}: {exc}"
            log.warning("rejected cost spec %r: %s", msg.id, exc)
            return
        with self.lock:
            self.pending_spec = (spec,)
            self.spec_error = ""

    def on_estop(self, msg: control_pb2.EmergencyStop) -> None:
        from resem3d import estop as estop_rules

        action, why = estop_rules.classify(msg)   # an empty or corrupt payload changes nothing
        if not action:
            log.warning("refused an emergency stop message: %s", why)
            return
        msg.engaged = action == estop_rules.ENGAGE
        with self.lock:
            if msg.engaged:
                self.ctl.estop.engage(msg.reason)
            else:
                self.ctl.estop.release()
        if msg.engaged:
            log.warning("emergency stop: %s", msg.reason or "(no reason)")
        self.viz.event(f"emergency stop {'engaged' if msg.engaged else 'released'}"
                       + (f": {msg.reason}" if msg.reason else ""), "WARN" if msg.engaged else "INFO",
                       self.state_sim_time, self.state_wall_ns)
        if msg.engaged:
            self._publish_command(np.zeros(self.ctl.n), self.state_sim_time, self.state_seq)

    # -- periodic work -------------------------------------------------------------
    def _publish_command(self, u: np.ndarray, sim_time: float, tick: int) -> None:
        c: ControllerConfig = self.config
        with self.pub_lock:  # the estop callback publishes from Zenoh's thread
            msg = control_pb2.JointVelocityCommand(
                header=common_pb2.Header(sim_time=sim_time, wall_time_ns=time.time_ns(), seq=self.seq),
                robot=self.robot, names=list(self.spec.arm_joint_names), velocity=[float(v) for v in u],
                deadline_sim_time=sim_time + c.deadline_s, tick=tick)
            if self.lease is not None:
                self.lease.command(msg)
            self.seq += 1
            self.cmd_pub.put(msg)
            self.counts["commands"] += 1

    def tick(self) -> float | None:
        c: ControllerConfig = self.config
        if c.trigger == "state":
            with self.lock:
                if self.state_count == self.processed_count:
                    self.new_state.wait(1.0 / c.rate_hz)
                new = self.state_count != self.processed_count
                fresh_now = self.watchdog.fresh(time.monotonic())
            if not new and fresh_now:
                return 0.0                  # this state was answered already
        t0 = time.monotonic()
        if self.scene_proc is not None and t0 - self._scene_watched_s >= 1.0:
            self._scene_watched_s = t0
            self._watch_scene_worker()
        with self.lock:
            self.processed_count = self.state_count
            q = None if self.q is None else self.q.copy()
            ee_reported = self.ee_reported
            sim_time, tick, wall_ns = self.state_sim_time, self.state_seq, self.state_wall_ns
            fresh = self.watchdog.fresh(t0)
            pending, self.pending_spec = self.pending_spec, None
            points, self.pending_points = self.pending_points, {}
            scene, self.pending_field = self.pending_field, None
            spec_error, self.spec_error = self.spec_error, ""   # reported once
        clock = sim_time if sim_time > 0 else t0
        if points:
            self.ctl.update_constraints(points)
        if scene is not None:
            self.ctl.set_scene_field(scene)
        if pending is not None:
            try:
                self.ctl.set_spec(pending[0], clock)
            except CostSpecError as exc:  # e.g. a joint target of the wrong length
                spec_error = f"rejected cost spec: {exc}"
                with self.lock:
                    self.counts["rejected_specs"] += 1
                log.warning("%s", spec_error)
        if not fresh or q is None:
            self.counts["stale_ticks"] += 1
            self._publish_command(np.zeros(self.ctl.n), sim_time, tick)
            age = self.watchdog.age(t0)
            self._publish_status("stale", f"no joint state for {age:.3f} s (watchdog {c.watchdog_s} s)"
                                 if math.isfinite(age) else "no joint state received yet", None, sim_time)
        else:
            try:
                result = self.ctl.step(q, clock)
            except Exception as exc:  # never leave the arm on its last command
                log.exception("controller iteration failed")
                self._publish_command(np.zeros(self.ctl.n), sim_time, tick)
                self._publish_status("fault", f"controller iteration failed: {type(exc).__name__}: {exc}",
                                     None, sim_time)
                return 0.0 if c.trigger == "state" else self._next_delay(t0)
            self._publish_command(result.command, sim_time, tick)
            self.viz.step(self.ctl, q, result, sim_time, wall_ns)
            state, message = result.state, result.message
            mismatch = self._check_base(q, ee_reported, t0)
            if mismatch:
                message = f"{message}; {mismatch}" if message else mismatch
            if spec_error and state != "stopped":
                state, message = "fault", spec_error
            self._publish_status(state, message, result, sim_time)
        if c.trigger == "state":
            return 0.0
        return self._next_delay(t0)

    def _next_delay(self, t0: float) -> float:
        """Seconds to the next tick on a fixed schedule: each tick is due one period after the one before
        (not one period after this one began), so a late wake-up of this thread (the scheduler of a busy
        machine) is made up by the next wait instead of stretching every period; more than a period
        behind, the schedule restarts from now (no burst of catch-up ticks)."""
        period = 1.0 / self.config.rate_hz
        due = self._tick_due + period if self._tick_due else t0 + period
        now = time.monotonic()
        if now - due > period:
            due = now + period
        self._tick_due = due
        return max(0.0, due - now)

    def _check_base(self, q: np.ndarray, ee_reported: np.ndarray | None, now: float) -> str:
        c: ControllerConfig = self.config
        if ee_reported is None or c.base_check_m <= 0:
            return ""
        p, _ = self.ctl.arm.tool_pose(q)
        predicted = self.ctl.base.rotation @ p + self.ctl.base.position
        err = float(np.linalg.norm(predicted - ee_reported))
        if err <= c.base_check_m:
            return ""
        self.counts["base_mismatch_ticks"] += 1
        text = (f"base frame mismatch: base*FK(q) is {err:.3f} m from the reported ee_pose "
                f"(check base_position / base_orientation)")
        if now - self._base_warned_s >= 5.0:
            self._base_warned_s = now
            log.warning("%s", text)
        return text

    def _publish_status(self, state: str, message: str, result, sim_time: float) -> None:
        nan = math.nan
        msg = controller_pb2.ControllerStatus(
            header=common_pb2.Header(sim_time=sim_time, wall_time_ns=time.time_ns()),
            robot=self.robot, spec_id=self.ctl.spec_id, state=STATES[state], message=message,
            position_error=result.position_error if result else nan,
            orientation_error=result.orientation_error if result else nan,
            joint_error=result.joint_error if result else nan,
            cost=result.cost if result else nan, step_ms=result.step_ms if result else nan,
            eta=result.eta if result else nan, iterations=self.ctl.iterations,
            scene_cost=result.scene_cost if result else 0.0,
            elapsed_s=(sim_time if sim_time > 0 else time.monotonic()) - self.ctl.spec_start_s
            if self.ctl.cost is not None else 0.0)
        self.status_pub.put(msg)
        self.last = msg
        self.viz.status(state, message, self.ctl.spec_id, sim_time)

    def counters(self) -> dict[str, float]:
        out = super().counters()
        out.update({k: float(v) for k, v in self.counts.items()})
        return out
