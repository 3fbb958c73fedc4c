"""What the controller logs to rerun.

| entity | what | rate |
|---|---|---|
| world/controller/rollouts/best | the tool's path along the lowest-cost MPPI sample (line strip, world) | `rollout_hz` |
| world/controller/rollouts/plan | the tool's path along the smoothed mean, the plan whose first step is sent | `rollout_hz` |
| world/controller/rollouts/samples | `samples` other sampled rollouts (thin line strips) | `rollout_hz` |
| world/controller/target | the goal's position target, when the spec has one | `rollout_hz` |
| controller/cost | series state, rollout_min, rollout_mean: the current state's cost; the rollouts' lowest and mean cost-to-go | `scalar_hz` |
| controller/mppi | series eta, beta: MPPI's effective sample count and temperature | `scalar_hz` |
| controller/error | series position (m), orientation (rad), joint (rad): the goal's errors | `scalar_hz` |
| controller/velocity | a series per joint: the commanded joint velocities | `scalar_hz` |
| controller/events | state changes (running, converged, no progress, ...), watchdog and e-stop events | as they happen, state changes at most every `status_min_s` |

Each group of scalars is one entity with a series per value (one log call, not one per value:
measured with `python -m resem3d.controller.viz_rate`). The rollouts are subsampled: `samples` of the K samples (a fixed spread of indices),
at `rollout_hz`; their tool positions come from Pinocchio (one forward kinematics per
horizon step), about 0.2 ms for 8 paths of 16 steps.

State changes are coalesced: on a loaded machine the state flaps between
running and stale many times a second, which flooded the task log. A change
within `status_min_s` of the last line is held back; the next line (or the
next MPPI step after the interval) logs the current state with the number of
changes held back, so the log always ends on the current state.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from resem3d import viz

log = logging.getLogger("resem3d.controller.viz")


class ControllerViz:
    def __init__(self, rec, joint_names, *, rollout_hz: float = 5.0, scalar_hz: float = 10.0, samples: int = 6,
                 episodes: viz.Episodes = viz.EPISODES, status_min_s: float = 1.0, clock=time.monotonic) -> None:
        self.rec = rec
        self.status_min_s = status_min_s
        self.clock = clock
        self._last_line = -math.inf
        self._held: tuple | None = None   # the latest state change not logged yet
        self._held_count = 0
        self.joint_names = list(joint_names)
        self.rollout_rate = viz.RateLimit(rollout_hz)
        self.scalar_rate = viz.RateLimit(scalar_hz)
        self.samples = samples
        self.episodes = episodes
        self.errors = 0
        self._state = ""
        self._named = False

    def _guard(self, fn, *args) -> None:
        if self.rec is None:
            return
        try:
            fn(*args)
        except Exception as exc:  # logging must never stop the control loop
            self.errors += 1
            if self.errors in (1, 10, 100):
                log.warning("rerun logging failed (%d so far): %s", self.errors, exc)

    def event(self, text: str, level: str = "INFO", sim_time: float | None = None, wall_ns: int = 0) -> None:
        def go():
            import rerun as rr

            if sim_time is not None:
                viz.set_time(self.rec, sim_time, wall_ns, self.episodes)
            self.rec.log("controller/events", rr.TextLog(text, level=level))
        self._guard(go)

    def status(self, state: str, message: str, spec_id: str, sim_time: float, wall_ns: int = 0) -> None:
        """A line in the log when the controller's state changes (coalesced, see the module's doc)."""
        if self.rec is None or state == self._state:
            return
        self._state = state
        self._held = (state, message, spec_id, sim_time, wall_ns)
        self._held_count += 1
        self._flush_status()

    def _flush_status(self) -> None:
        now = self.clock()
        if self._held is None or now - self._last_line < self.status_min_s:
            return
        state, message, spec_id, sim_time, wall_ns = self._held
        level = {"fault": "ERROR", "stale": "WARN", "stopped": "WARN", "no_progress": "WARN",
                 "timeout": "WARN"}.get(state, "INFO")
        what = f" ({spec_id})" if spec_id else ""
        held = f" [{self._held_count - 1} state changes within {self.status_min_s:g} s not shown]" \
            if self._held_count > 1 else ""
        self._held, self._held_count, self._last_line = None, 0, now
        self.event(f"{state}{what}" + (f": {message}" if message else "") + held, level, sim_time, wall_ns)

    def step(self, ctl, q, result, sim_time: float, wall_ns: int = 0) -> None:
        """After an MPPI iteration of `ctl` (an ArmController) from joint positions `q`."""
        if self.rec is None:
            return
        if self._held is not None:
            self._flush_status()
        if self.scalar_rate.ready():
            self._guard(self._scalars, ctl, result, sim_time, wall_ns)
        if self.rollout_rate.ready("rollouts"):
            self._guard(self._rollouts, ctl, q, sim_time, wall_ns)

    SERIES = {"controller/cost": ("state", "rollout_min", "rollout_mean"), "controller/mppi": ("eta", "beta"),
              "controller/error": ("position", "orientation", "joint")}

    def _scalars(self, ctl, result, sim_time, wall_ns) -> None:
        import rerun as rr

        rec = self.rec
        if not self._named:   # the series' names, once
            for path, names in {**self.SERIES, "controller/velocity": tuple(self.joint_names)}.items():
                rec.log(path, rr.SeriesLines(names=list(names)), static=True)
            self._named = True
        viz.set_time(rec, sim_time, wall_ns, self.episodes)
        info = getattr(ctl, "last_info", None)
        nan = math.nan
        values = {"controller/cost": (result.cost, info.min_cost if info else nan, info.mean_cost if info else nan),
                  "controller/mppi": (info.eta if info else nan, info.beta if info else nan),
                  "controller/error": (result.position_error, result.orientation_error, result.joint_error)}
        for path, vs in values.items():
            if any(v is not None and math.isfinite(v) for v in vs):
                rec.log(path, rr.Scalars([float(v) if v is not None else nan for v in vs]))
        rec.log("controller/velocity", rr.Scalars(np.asarray(result.command, float)))

    def _tool_path(self, ctl, qs: np.ndarray) -> np.ndarray:
        base = ctl.base
        pts = [ctl.arm.tool_pose(qq)[0] for qq in qs]
        return np.asarray(pts) @ np.asarray(base.rotation).T + np.asarray(base.position)

    def _rollouts(self, ctl, q, sim_time, wall_ns) -> None:
        import rerun as rr

        info = getattr(ctl, "last_info", None)
        if info is None or info.rollouts is None:
            return
        rec = self.rec
        viz.set_time(rec, sim_time, wall_ns, self.episodes)
        Q = info.rollouts.detach().double().numpy()          # (K, H, n)
        S = info.costs.detach().double().numpy()             # (K,)
        q0 = np.asarray(q, float)
        start = self._tool_path(ctl, q0[None])[0]
        finite = np.isfinite(S)
        best = int(np.argmin(np.where(finite, S, np.inf)))
        plan_q = q0 + np.cumsum(info.plan.detach().double().numpy(), 0) * ctl.mppi.dt
        best_path = np.vstack([start, self._tool_path(ctl, Q[best])])
        plan_path = np.vstack([start, self._tool_path(ctl, plan_q)])
        rec.log("world/controller/rollouts/best", rr.LineStrips3D([best_path], colors=[(255, 60, 60)],
                                                                  radii=[0.004], labels=[f"best {S[best]:.3g}"]))
        rec.log("world/controller/rollouts/plan", rr.LineStrips3D([plan_path], colors=[(60, 255, 60)],
                                                                  radii=[0.004], labels=["plan"]))
        K = Q.shape[0]
        idx = np.unique(np.linspace(0, K - 4, self.samples).astype(int))  # the last 3 are mean, null, guide
        idx = [i for i in idx if i != best and finite[i]]
        if idx:
            strips = [np.vstack([start, self._tool_path(ctl, Q[i])]) for i in idx]
            rec.log("world/controller/rollouts/samples", rr.LineStrips3D(
                strips, colors=[(150, 150, 255)] * len(strips), radii=[0.0015] * len(strips)))
        target = ctl.cost.position_target() if ctl.cost is not None else None
        if target is not None:
            target = np.asarray(ctl.base.rotation) @ np.asarray(target, float) + np.asarray(ctl.base.position)
            rec.log("world/controller/target", rr.Points3D([target], radii=0.012,
                                                           colors=[(255, 0, 255)], labels=["goal"]))
        else:
            rec.log("world/controller/target", rr.Clear(recursive=False))
