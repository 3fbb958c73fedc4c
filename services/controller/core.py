"""The controller's pure core: MPPI on a robot, a cost spec, safety, and progress.

`ArmController.step(q, now_s)` runs one MPPI iteration from joint positions q
and returns a `StepResult`: the safe command (velocity limits, position limits
one step ahead, zero when stopped or faulted) and a status:

| state | when |
|---|---|
| idle | no cost specification (commands zero) |
| waiting | the spec follows a constraint point not yet received (commands zero) |
| running | optimising towards the spec |
| converged | every goal error below its tolerance (position, orientation, joint; a spec of penalties only never converges); the controller keeps holding the goal |
| no_progress | the current state's cost has not dropped by `progress_fraction` for `no_progress_s` |
| timeout | `timeout_s` passed since the spec arrived without converging |
| stopped | emergency stop engaged (commands zero) |
| fault | a non-finite state or all-non-finite costs (commands zero, reason logged) |

no_progress and timeout are reported, not enforced: the controller keeps
following the spec until the reasoner sends another (or an empty one).

When a position target is farther than `ik_seed_distance` from the tool, the
nominal sequence is seeded towards a damped least-squares IK solution of the
goal's position, orientation and axis terms (with random restarts when IK
stalls at the joint limits): a joint-space straight
line at up to `ik_seed_speed` of the velocity limit. The same line, from the
current state, is offered to MPPI as one extra sample at every iteration
(`ik_guide`), so that the optimiser can leave a local minimum of the task-space
cost when the line is better; the IK goal is recomputed when the target moves
by more than 1 cm. With `ik_attraction` w > 0 and an exact IK solution q_ik
(within 2 mm and 0.02 rad), the rollout cost also gets w·‖q − q_ik‖: it
vanishes where the goal's own cost does, so it does not move the optimum, but
it keeps MPPI out of joint-space basins where a pose goal stalls (measured on
20 random full-pose targets: 20/20 converged with w = 5, 18/20 with w = 2,
15/20 without, same targets). It is not used with a collision term (IK knows
no obstacles; plane terms are fine).
IK stays inside the limit margins. The cost MPPI minimises is the spec's, plus (when
`velocity_weight` > 0 and the spec has no velocity term) w·‖u‖²: without it a
position-only goal leaves the Panda's 4-D null space free and the arm keeps
drifting in it while the tool holds still; and (when `joint_limit_weight` > 0
and the spec has no joint_limits term) a joint-limit penalty, so that rollouts,
which integrate without clamping, do not count on passing through a limit that
the safety clamp will enforce.

Floor (`floor_z` set): a plane term keeping the arm's spheres above the table
(opt-in). Measured limit: with the coarse sphere model, position goals within
about 6 cm of the plane can stall a few centimetres short (the wrist spheres
near the plane make most samples costly); 12 cm above it they are reached.

Scene collision (`scene_weight` > 0 and a field given with `set_scene_field`):
the `SceneCollisionCost` of the arm's reduced sphere set against the scene
distance field (built from the cameras' points, see `scene_field`), with
`scene_margin`, added to every goal's rollout and state cost; spheres within
`scene_exempt_radius` of the goal's position target are exempt (the object to
be grasped is in the field). The field can be replaced at any time (camera
rate); None removes the term.

Fine approach (`fine_distance` > 0, not in the official code): below that
position error the sampling σ shrinks linearly with the error, to at least
`fine_min_scale`·σ, so the arm settles instead of hovering about the target;
goals without a position term use the joint error against `fine_joint`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np
import torch

from resem3d.robots import RobotSpec

from .costs import BaseFrame, CostFunction, CostSpec, CostTerm, SceneCollisionCost
from .ik import solve_ik_restarts
from .kinematics import ArmModel, TorchFK
from .mppi import MPPI, MPPIConfig, NonFiniteCost
from .safety import EStop, check_state, safe_command

log = logging.getLogger("resem3d.controller")


@dataclass(kw_only=True)
class CoreConfig:
    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    velocity_scale: float = 0.5         # fraction of the URDF velocity limit MPPI may use
    limit_margin: float = 0.0           # rad kept from the position limits by the safety clamp
    ik_seed_distance: float = 0.15      # m
    ik_seed_speed: float = 0.6          # fraction of u_max
    ik_restarts: int = 8                # random restarts when IK stalls at the limits
    ik_guide: bool = True               # offer the line towards the IK solution as a sample
    ik_attraction: float = 0.0          # > 0: weight of a joint-space pull towards an exact IK solution
    fine_distance: float = 0.0          # m; > 0: σ shrinks linearly below this position error ...
    fine_min_scale: float = 0.2         # ... down to this fraction of σ
    fine_joint: float = 0.0             # rad; the same for goals without a position term (joint goals)
    velocity_weight: float = 0.0        # > 0: a velocity term added to specs that have none
    joint_limit_weight: float = 0.0     # > 0: a joint_limits term added to specs that have none ...
    joint_limit_margin: float = 0.02    # ... with this margin (rad)
    floor_z: float | None = None        # world z of a surface the arm stays above (a plane term) ...
    floor_weight: float = 20.0          # ... with this weight ...
    floor_margin: float = 0.01          # ... and margin (m), added to specs without a plane term
    scene_weight: float = 0.0           # > 0: the scene collision term (when a field is set) ...
    scene_margin: float = 0.03          # ... with this margin (m) ...
    scene_exempt_radius: float = 0.08   # ... and no cost for spheres this close to the position target (m) ...
    scene_margin_taper: float = 0.15    # ... the margin shrinks to 0 as the tool nears that target, over this (m)
    progress_fraction: float = 0.01
    compile: bool = False               # torch.compile the batched FK (the first iteration compiles, ~20 s)


@dataclass
class StepResult:
    command: np.ndarray
    state: str
    message: str = ""
    position_error: float = math.nan
    orientation_error: float = math.nan
    joint_error: float = math.nan
    cost: float = math.nan
    eta: float = math.nan
    step_ms: float = math.nan
    scene_cost: float = 0.0            # the collision term's part of `cost`


class ArmController:
    def __init__(self, spec: RobotSpec, cfg: CoreConfig | None = None, base: BaseFrame | None = None) -> None:
        self.spec = spec
        self.cfg = cfg or CoreConfig()
        self.base = base or BaseFrame()
        self.arm = ArmModel(spec)
        self.fk = TorchFK(self.arm)
        self.n = self.arm.nq
        self.u_max = spec.velocity_limit * self.cfg.velocity_scale
        self.lower = spec.lower + self.cfg.limit_margin
        self.upper = spec.upper - self.cfg.limit_margin
        self.mppi = MPPI(self.cfg.mppi, self.n, self.u_max)
        self.estop = EStop()
        self.cost: CostFunction | None = None
        self.q_goal: np.ndarray | None = None
        self.q_goal_target: np.ndarray | None = None
        self._attract: torch.Tensor | None = None
        self._seeded = False
        self.constraints: dict[str, np.ndarray] = {}
        self.u_prev = torch.zeros(self.n)
        self.last_info = None              # the last MPPI StepInfo (rollouts, costs: for rerun)
        self.scene: SceneCollisionCost | None = None
        self._exempt: torch.Tensor | None = None
        self._evaluate = self._rollout_cost
        self._fk_batch = self.fk.forward
        if self.cfg.compile:
            # only the FK: it does not depend on the goal, so a new cost spec never recompiles
            self._fk_batch = torch.compile(self.fk.forward, dynamic=False)
        self._reset_progress(0.0)

    # -- inputs ------------------------------------------------------------------
    def set_spec(self, spec: CostSpec | None, now_s: float) -> None:
        """Install a goal (validated; raises CostSpecError, keeping the old goal) or clear it with None.

        A spec with the same non-empty id as the current one updates the goal in
        place: the warm-started mean and the progress timers are kept.
        """
        if spec is None or not spec.terms:
            self.cost = None
            self.mppi.reset()
            return
        kinds = {t.kind for t in spec.terms}
        extra = []
        if self.cfg.velocity_weight > 0 and "velocity" not in kinds:
            extra.append(CostTerm(kind="velocity", weight=self.cfg.velocity_weight))
        if self.cfg.joint_limit_weight > 0 and "joint_limits" not in kinds:
            extra.append(CostTerm(kind="joint_limits", weight=self.cfg.joint_limit_weight,
                                  margin=self.cfg.joint_limit_margin))
        if self.cfg.floor_z is not None and self.cfg.floor_weight > 0 and "plane" not in kinds:
            extra.append(CostTerm(kind="plane", weight=self.cfg.floor_weight, target=(0.0, 0.0, self.cfg.floor_z),
                                  world_axis=(0.0, 0.0, 1.0), margin=self.cfg.floor_margin))
        if extra:
            spec = replace(spec, terms=spec.terms + tuple(extra))
        cost = CostFunction(spec, lower=self.spec.lower, upper=self.spec.upper, base=self.base,
                            constraints=self.constraints, sphere_radii=self.fk.sphere_radii,
                            sphere_joint=self.fk.sphere_joint)
        same = self.cost is not None and bool(spec.id) and spec.id == self.cost.spec.id
        self.cost = cost
        if not same:
            self.mppi.reset()
            self._seeded = False
            self.q_goal = None
            self._attract = None
            self._reset_progress(now_s)

    def set_scene_field(self, field) -> None:
        """Use a `scene_field.SceneField` (base frame) for the collision term; None removes it."""
        if field is None or self.cfg.scene_weight <= 0:
            self.scene = None
            return
        self.scene = SceneCollisionCost(field.to_torch(), self.fk.collision_radii, weight=self.cfg.scene_weight,
                                        margin=self.cfg.scene_margin, exempt_radius=self.cfg.scene_exempt_radius,
                                        links=self.fk.collision_links, margin_taper=self.cfg.scene_margin_taper)

    def _exempt_centre(self) -> torch.Tensor | None:
        """The scene term's exemption centre, base frame: the position target. The objects a motion touches
        (`CostSpec.scene_exempt`) are not exempted here but left out of the field itself (`scene_worker`):
        exempting the arm's spheres near them also exempted, for a sphere of the hand (r up to 11 cm), a
        distractor standing 3-8 cm beside the object (5 touches of a pen holder beside the mug in one
        mug_to_plate episode, seed 100)."""
        t = self.cost.position_target() if self.cost is not None else None
        return None if t is None else torch.tensor(t, dtype=torch.float32)

    @property
    def spec_id(self) -> str:
        return self.cost.spec.id if self.cost is not None else ""

    def update_constraints(self, points: Mapping[str, np.ndarray]) -> None:
        for k, v in points.items():
            v = np.asarray(v, dtype=float)
            if v.shape == (3,) and np.isfinite(v).all():
                self.constraints[k] = v
        if self.cost is not None:
            self.cost.update_constraints(self.constraints)

    def _reset_progress(self, now_s: float) -> None:
        self.spec_start_s = now_s
        self.best_cost = math.inf
        self.best_cost_s = now_s
        self.converged = False
        self.iterations = 0
        self._last_pos_error = math.inf
        self._last_joint_error = math.inf

    # -- one iteration -----------------------------------------------------------
    def _rollout_cost(self, q: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        K, H, n = q.shape
        scene = self.scene
        fk = self._fk_batch(q.reshape(K * H, n), spheres=self.cost.needs_spheres, frames=scene is not None)
        c = self.cost(q, u, u_prev, fk)
        if scene is not None:
            c = c + scene.of_frames(fk.frames, self._exempt, fk.pos).view(K, H)
        if self._attract is not None:
            c = c + self.cfg.ik_attraction * torch.linalg.vector_norm(q - self._attract, dim=-1)
        return c

    def _line_to(self, q: np.ndarray, q_goal: np.ndarray) -> torch.Tensor:
        """Constant joint velocity from q towards q_goal, at most ik_seed_speed of u_max."""
        horizon_s = self.cfg.mppi.horizon * self.cfg.mppi.dt
        u = (q_goal - q) / horizon_s
        peak = np.max(np.abs(u) / (self.u_max * self.cfg.ik_seed_speed))
        if peak > 1:
            u = u / peak
        return torch.tensor(u, dtype=torch.float32)

    def _update_ik_goal(self, q: np.ndarray, pos: np.ndarray) -> None:
        """Seed on a new goal; keep the IK goal current while the target moves."""
        target = self.cost.position_target()
        if target is None:
            self.q_goal = None
            return
        if not self._seeded:
            self._seeded = True
            self.q_goal_target = None
            if np.linalg.norm(target - pos) <= self.cfg.ik_seed_distance:
                return
            q_goal, err, rot_err = solve_ik_restarts(self.arm, q, target, self.cost.orientation_target(),
                                                     axes=self.cost.axis_targets(),
                                                     restarts=self.cfg.ik_restarts, **self._ik_bounds())
            self.q_goal, self.q_goal_target = q_goal, target.copy()
            self._set_attraction(err, rot_err)
            self.mppi.seed_mean(self._line_to(q, q_goal))
            log.debug("seeded MPPI towards IK solution (residual %.3f m, %.3f rad)", err, rot_err)
        elif self.q_goal is not None and np.linalg.norm(target - self.q_goal_target) > 0.01:
            self.q_goal, err, rot_err = solve_ik_restarts(self.arm, self.q_goal, target,
                                                          self.cost.orientation_target(),
                                                          axes=self.cost.axis_targets(), restarts=0,
                                                          **self._ik_bounds())
            self.q_goal_target = target.copy()
            self._set_attraction(err, rot_err)

    def _ik_bounds(self) -> dict:
        """IK stays inside the margins the cost and the safety clamp keep from the limits."""
        m = self.cfg.limit_margin
        if self.cfg.joint_limit_weight > 0:
            m = max(m, self.cfg.joint_limit_margin)
        m += 1e-3
        return {"lower": self.spec.lower + m, "upper": self.spec.upper - m}

    def _set_attraction(self, err: float, rot_err: float) -> None:
        exact = err < 2e-3 and rot_err < 2e-2
        # IK knows no obstacles: with a collision term the pull could hold the arm against one
        use = self.cfg.ik_attraction > 0 and exact and not self.cost.has_point_obstacles
        self._attract = torch.tensor(self.q_goal, dtype=torch.float32) if use else None

    def step(self, q, now_s: float) -> StepResult:
        zero = np.zeros(self.n)
        if self.estop.engaged:
            return StepResult(zero, "stopped", self.estop.reason)
        why = check_state(q, self.n)
        if why:
            log.warning("rejected joint state: %s", why)
            return StepResult(zero, "fault", why)
        q = np.asarray(q, dtype=float)
        if self.cost is None:
            self.u_prev.zero_()
            return StepResult(zero, "idle")
        if not self.cost.ready:
            self.u_prev.zero_()
            return StepResult(zero, "waiting", f"no position yet for constraint(s) {self.cost.missing_constraints}")
        pos, rot = self.arm.tool_pose(q)
        self._update_ik_goal(q, pos)
        guide = self._line_to(q, self.q_goal) if (self.cfg.ik_guide and self.q_goal is not None) else None
        self._exempt = self._exempt_centre()
        t0 = time.perf_counter()
        u_prev = self.u_prev
        try:
            scale = 1.0
            if self.cfg.fine_distance > 0 and math.isfinite(self._last_pos_error):
                scale = min(1.0, max(self.cfg.fine_min_scale, self._last_pos_error / self.cfg.fine_distance))
            elif self.cfg.fine_joint > 0 and math.isfinite(self._last_joint_error):
                scale = min(1.0, max(self.cfg.fine_min_scale, self._last_joint_error / self.cfg.fine_joint))
            u, info = self.mppi.step(torch.tensor(q, dtype=torch.float32),
                                     lambda qq, uu: self._evaluate(qq, uu, u_prev), guide, scale)
        except NonFiniteCost as exc:
            log.warning("rejected MPPI step: %s", exc)
            self.u_prev.zero_()
            return StepResult(zero, "fault", str(exc))
        step_ms = (time.perf_counter() - t0) * 1e3
        self.last_info = info
        self.iterations += 1
        cmd = safe_command(q, u.double().numpy(), self.cfg.mppi.dt, self.lower, self.upper, self.u_max)
        self.u_prev = torch.tensor(cmd, dtype=torch.float32)
        # progress: the current state's own cost (one configuration, no control terms)
        pe, re, je = self.cost.errors(pos, rot, q)
        self._last_pos_error = math.inf if math.isnan(pe) else pe
        self._last_joint_error = math.inf if math.isnan(je) else je
        state_cost, scene_cost = self._state_cost(q)
        spec = self.cost.spec
        if state_cost < self.best_cost * (1 - self.cfg.progress_fraction) - 1e-9:
            self.best_cost = state_cost
            self.best_cost_s = now_s
        converged = (math.isnan(pe) or pe < spec.position_tolerance) and \
                    (math.isnan(re) or re < spec.orientation_tolerance) and \
                    (math.isnan(je) or je < spec.joint_tolerance)
        has_goal = not (math.isnan(pe) and math.isnan(re) and math.isnan(je))
        converged = converged and has_goal
        if converged:
            state = "converged"
        elif now_s - self.spec_start_s > spec.timeout_s:
            state = "timeout"
        elif now_s - self.best_cost_s > spec.no_progress_s:
            state = "no_progress"
        else:
            state = "running"
        return StepResult(cmd, state, "", pe, re, je, state_cost, info.eta, step_ms, scene_cost)

    def _state_cost(self, q: np.ndarray) -> tuple[float, float]:
        """(cost, its scene collision part) of the current state alone (no control terms)."""
        qt = torch.tensor(q, dtype=torch.float32).view(1, 1, self.n)
        zero = torch.zeros_like(qt)
        scene = self.scene
        fk = self.fk.forward(qt.view(1, self.n), spheres=self.cost.needs_spheres, collision=scene is not None)
        c = float(self.cost(qt, zero, zero.view(self.n), fk)[0, 0])
        s = 0.0
        if scene is not None:
            s = float(scene(fk.cspheres, self._exempt_centre(), fk.pos)[0])
        return c + s, s
