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
nominal sequence is seeded towards a damped least-squares IK solution (a
joint-space straight line at up to `ik_seed_speed` of the velocity limit).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import torch

from resem3d.robots import RobotSpec

from .costs import BaseFrame, CostFunction, CostSpec, CostSpecError
from .ik import solve_ik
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
    progress_fraction: float = 0.01
    compile: bool = False               # torch.compile the FK + cost (first call compiles, ~30 s)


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
        self.constraints: dict[str, np.ndarray] = {}
        self.u_prev = torch.zeros(self.n)
        self._evaluate = self._rollout_cost
        if self.cfg.compile:
            self._evaluate = torch.compile(self._rollout_cost, dynamic=False)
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
        cost = CostFunction(spec, lower=self.spec.lower, upper=self.spec.upper, base=self.base,
                            constraints=self.constraints, sphere_radii=self.fk.sphere_radii)
        same = self.cost is not None and bool(spec.id) and spec.id == self.cost.spec.id
        self.cost = cost
        if not same:
            self.mppi.reset()
            self._seeded = False
            self._reset_progress(now_s)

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

    # -- one iteration -----------------------------------------------------------
    def _rollout_cost(self, q: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        K, H, n = q.shape
        fk = self.fk.forward(q.reshape(K * H, n), spheres=self.cost.needs_spheres)
        return self.cost(q, u, u_prev, fk)

    def _maybe_seed(self, q: np.ndarray, pos: np.ndarray) -> None:
        self._seeded = True
        target = self.cost.position_target()
        if target is None or np.linalg.norm(target - pos) <= self.cfg.ik_seed_distance:
            return
        q_goal, err = solve_ik(self.arm, q, target, self.cost.orientation_target())
        dq = q_goal - q
        horizon_s = self.cfg.mppi.horizon * self.cfg.mppi.dt
        u = dq / horizon_s
        peak = np.max(np.abs(u) / (self.u_max * self.cfg.ik_seed_speed))
        if peak > 1:
            u = u / peak
        self.mppi.seed_mean(torch.tensor(u, dtype=torch.float32))
        log.debug("seeded MPPI towards IK solution (residual %.3f m)", err)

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
        if not self._seeded:
            self._maybe_seed(q, pos)
        t0 = time.perf_counter()
        u_prev = self.u_prev
        try:
            u, info = self.mppi.step(torch.tensor(q, dtype=torch.float32),
                                     lambda qq, uu: self._evaluate(qq, uu, u_prev))
        except NonFiniteCost as exc:
            log.warning("rejected MPPI step: %s", exc)
            self.u_prev.zero_()
            return StepResult(zero, "fault", str(exc))
        step_ms = (time.perf_counter() - t0) * 1e3
        self.iterations += 1
        cmd = safe_command(q, u.double().numpy(), self.cfg.mppi.dt, self.lower, self.upper, self.u_max)
        self.u_prev = torch.tensor(cmd, dtype=torch.float32)
        # progress: the current state's own cost (one configuration, no control terms)
        pe, re, je = self.cost.errors(pos, rot, q)
        state_cost = self._state_cost(q)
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
        return StepResult(cmd, state, "", pe, re, je, state_cost, info.eta, step_ms)

    def _state_cost(self, q: np.ndarray) -> float:
        qt = torch.tensor(q, dtype=torch.float32).view(1, 1, self.n)
        zero = torch.zeros_like(qt)
        fk = self.fk.forward(qt.view(1, self.n), spheres=self.cost.needs_spheres)
        return float(self.cost(qt, zero, zero.view(self.n), fk)[0, 0])
