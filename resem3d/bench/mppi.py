"""`resem3d bench mppi`: the controller's MPPI against `pytorch_mppi`, Panda, K = 512, H = 16.

Both controllers reach the same random reachable targets in closed loop on the
kinematic model q_{t+1} = q_t + u_t·Δt (Δt = 1/15 s), from the SRDF home pose,
with the same cost (the official reach term, 10·‖p_tool − p*‖, evaluated by the
same `CostFunction` and the same batched torch FK), the same K, H, noise
variance, velocity limits and safety clamp. Targets: tool positions of
configurations drawn uniformly within the joint limits (so reachable), kept
when at least 0.15 m above the base and 0.3 m from its axis. A trial succeeds
when the tool comes within 1 cm of the target within `--max-steps` steps;
`reach_steps_p50` is over successful trials.

- ours: `resem3d.controller.core.ArmController` with the controller service's
  defaults (halton-spline noise, γ = 0.95 cost-to-go, adaptive β for η in
  [10, 20], mean step 0.98, Savitzky-Golay; noise variance 0.3, IK seed and
  guide sample, antithetic pairs, fine approach) except the velocity and
  joint-limit regularisers and the IK attraction (off, so the rollout cost is
  exactly the baseline's); `step_ms` = one
  whole controller iteration (IK upkeep, MPPI, safety clamp, progress);
- baseline: `pytorch_mppi.MPPI` 0.9.1 with Gaussian noise of the same variance,
  the discount γ^t applied inside its running cost, `lambda_` as given; its
  `step_ms` = one `command()` call.

Trials alternate between the two, so machine load affects both alike. Also
measured on the same targets: our MPPI with the official parameters only
(`official_params_*`: noise variance 10, no IK seed or guide, no antithetic
pairs, no fine approach). The baseline's `lambda_` = 1 was the best of
{0.01, 0.1, 1, 10} on 6 quick-run targets.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from resem3d.bench import common


def make_targets(arm, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    spec = arm.spec
    out = []
    while len(out) < n:
        q = rng.uniform(spec.lower, spec.upper)
        p, _ = arm.tool_pose(q)
        if p[2] > 0.15 and np.linalg.norm(p[:2]) > 0.3:
            out.append(p)
    return out


def run_ours(ctl, target, max_steps: int):
    from resem3d.controller.costs import default_reach_spec

    ctl.set_spec(default_reach_spec(target), 0.0)
    q = ctl.spec.home_q.copy()
    dt = ctl.cfg.mppi.dt
    times = []
    for k in range(max_steps):
        t0 = time.perf_counter()
        r = ctl.step(q, k * dt)
        times.append((time.perf_counter() - t0) * 1e3)
        q = q + r.command * dt
        if np.linalg.norm(ctl.arm.tool_pose(q)[0] - target) < 0.01:
            return k + 1, times
    return None, times


class Baseline:
    """pytorch_mppi on the same kinematic model and cost."""

    def __init__(self, arm, fk, samples: int, horizon: int, dt: float, noise_var: float, u_max: np.ndarray,
                 gamma: float, lambda_: float) -> None:
        from pytorch_mppi import MPPI

        self.arm, self.fk, self.dt, self.gamma = arm, fk, dt, gamma
        self.u_max = u_max
        n = arm.nq
        self.n = n
        umax = torch.tensor(u_max, dtype=torch.float32)
        self.cost = None

        def dynamics(state, u, t):
            return state + u * dt

        def running_cost(state, u, t):
            K = state.shape[0]
            q = state.view(K, 1, n)
            res = self.fk.forward(state, spheres=False)
            c = self.cost(q, u.view(K, 1, n), self.zero, res).view(K)
            return c * (gamma ** t)

        self.zero = torch.zeros(n)
        self.mppi = MPPI(dynamics, running_cost, n, noise_sigma=torch.eye(n) * noise_var, num_samples=samples,
                         horizon=horizon, lambda_=lambda_, u_min=-umax, u_max=umax, step_dependent_dynamics=True,
                         sample_null_action=True, rollout_var_discount=gamma)

    def run(self, target, max_steps: int):
        from resem3d.controller.costs import CostFunction, default_reach_spec
        from resem3d.controller.safety import safe_command

        spec = self.arm.spec
        self.cost = CostFunction(default_reach_spec(target), lower=spec.lower, upper=spec.upper)
        self.mppi.reset()
        self.mppi.U.zero_()
        q = spec.home_q.copy()
        times = []
        for k in range(max_steps):
            t0 = time.perf_counter()
            u = self.mppi.command(torch.tensor(q, dtype=torch.float32))
            times.append((time.perf_counter() - t0) * 1e3)
            u = safe_command(q, u.double().numpy(), self.dt, spec.lower, spec.upper, self.u_max)
            q = q + u * self.dt
            if np.linalg.norm(self.arm.tool_pose(q)[0] - target) < 0.01:
                return k + 1, times
        return None, times


def _summary(results) -> tuple[float, float | None]:
    steps = [s for s, _ in results]
    ok = [s for s in steps if s is not None]
    return len(ok) / len(steps), (float(np.median(ok)) if ok else None)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench mppi", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="6 targets instead of 30")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/mppi.json)")
    parser.add_argument("--targets", type=int, default=None)
    parser.add_argument("--robot", default="panda", choices=["panda", "ur5e"], help="the benchmark is the Panda's")
    parser.add_argument("--samples", type=int, default=512)
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--max-steps", type=int, default=150, help="steps per trial (150 = 10 s at 15 Hz)")
    parser.add_argument("--noise-var", type=float, default=None, help="default: the controller service's")
    parser.add_argument("--baseline-lambda", type=float, default=1.0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true", help="torch.compile our batched FK (compile time excluded)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-official", action="store_true", help="skip the official-parameters variant")
    args = parser.parse_args(argv)

    from resem3d.controller.core import ArmController
    from resem3d.controller.service import ControllerConfig, core_config
    from resem3d.robots import get_robot

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)            # pytorch_mppi samples with torch.randn
    n_targets = args.targets or (6 if args.quick else 30)
    defaults = ControllerConfig()
    noise_var = args.noise_var if args.noise_var is not None else defaults.noise_var
    # the service's defaults, less the velocity regulariser, so that the cost is exactly the baseline's
    svc_cfg = ControllerConfig(robot=args.robot, samples=args.samples, horizon=args.horizon, noise_var=noise_var,
                               compile=args.compile, seed=args.seed, velocity_weight=0.0, joint_limit_weight=0.0,
                               ik_attraction=0.0)
    spec = get_robot(args.robot)
    ours = ArmController(spec, core_config(svc_cfg))
    dt = ours.cfg.mppi.dt
    base = Baseline(ours.arm, ours.fk, args.samples, args.horizon, dt, noise_var, ours.u_max,
                    ours.cfg.mppi.gamma, args.baseline_lambda)
    official = None
    if not args.no_official:
        official = ArmController(spec, core_config(ControllerConfig(
            robot=args.robot, samples=args.samples, horizon=args.horizon, noise_var=10.0, seed=args.seed, velocity_weight=0.0,
            joint_limit_weight=0.0, ik_attraction=0.0,
            antithetic=False, ik_guide=False, fine_distance=0.0, ik_seed_distance=1e9)))
    load_before = os.getloadavg()[0]
    targets = make_targets(ours.arm, n_targets, seed=1000 + args.seed)
    # warm-up (first-call costs, compilation), not measured
    warm = make_targets(ours.arm, 1, seed=999)[0]
    run_ours(ours, warm, 10)
    base.run(warm, 10)

    res_ours, res_base, res_off = [], [], []
    for i, target in enumerate(targets):
        res_ours.append(run_ours(ours, target, args.max_steps))
        res_base.append(base.run(target, args.max_steps))
        if official is not None:
            res_off.append(run_ours(official, target, args.max_steps))
        print(f"target {i + 1}/{len(targets)}: ours {res_ours[-1][0]} steps, baseline {res_base[-1][0]} steps"
              + (f", official params {res_off[-1][0]} steps" if official is not None else ""), flush=True)

    t_ours = [t for _, ts in res_ours for t in ts]
    t_base = [t for _, ts in res_base for t in ts]
    sr, steps = _summary(res_ours)
    bsr, bsteps = _summary(res_base)
    figures = {
        "step_ms_p50": common.percentile(t_ours, 50),
        "step_ms_p99": common.percentile(t_ours, 99),
        "baseline_step_ms_p50": common.percentile(t_base, 50),
        "baseline_step_ms_p99": common.percentile(t_base, 99),
        "speedup": common.percentile(t_base, 50) / common.percentile(t_ours, 50),
        "reach_success_rate": sr,
        "reach_steps_p50": steps,
        "baseline_reach_success_rate": bsr,
        "baseline_reach_steps_p50": bsteps,
        "steps_measured": len(t_ours),
        "baseline_steps_measured": len(t_base),
    }
    if official is not None:
        osr, osteps = _summary(res_off)
        t_off = [t for _, ts in res_off for t in ts]
        figures.update({"official_params_reach_success_rate": osr, "official_params_reach_steps_p50": osteps,
                        "official_params_step_ms_p50": common.percentile(t_off, 50)})
    params = {"robot": args.robot, "samples": args.samples, "horizon": args.horizon, "dt": dt,
              "noise_var": noise_var, "velocity_limit": [float(v) for v in ours.u_max],
              "targets": n_targets, "max_steps": args.max_steps, "success_radius_m": 0.01,
              "cost": "10*|p_tool - p*|", "gamma": ours.cfg.mppi.gamma, "baseline": "pytorch_mppi 0.9.1",
              "baseline_lambda": args.baseline_lambda, "threads": args.threads, "compile": args.compile,
              "seed": args.seed, "quick": args.quick, "torch": torch.__version__,
              "load_avg_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)], "cpus": os.cpu_count()}
    result = common.result("mppi", params, figures)
    path = common.write(result, args.out)
    common.print_table([(k, v) for k, v in figures.items()])
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
