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

`collision` section (skipped with `--no-collision`): the same reaching problem
with one obstacle per target, a box or a vertical cylinder (the simulator asset
library's `geometry.box` / `geometry.cylinder_piece`, 32 sides), centred near
the midpoint of the straight segment from the start tool position to the
target, so that the straight path goes through it. Sizes: box half extents
4-7 cm, cylinder radius 3.5-6 cm and half height 5-9 cm. A target is kept when
the obstacle is at least 10 cm from both ends and the start pose clears it by
5 cm. The obstacle is perceived as a point cloud: points sampled on the mesh
(about 1 per 0.5 cm²) and kept where the face looks at one of three fixed
cameras (front, left, right; a convex shape's visible side), with 2 mm
Gaussian noise, plus the arm's own points at the start state (points on its
collision spheres facing a camera), which the field builder must leave out.
The `SceneField` (2 cm voxels) is built from that cloud with the arm's
spheres at the frame's joint state; both controllers get the same cost:
10·‖p_tool − p*‖ + `SceneCollisionCost` (weight `--collision-weight`, margin
and exemption radius of the controller's defaults) on the same reduced sphere
set. Per episode: ours with the field, ours on the same target with no field
(`no_collision_step_ms_p50`, the ratio's denominator), pytorch_mppi with the
field. Collision-free: no sphere of the full set (26 for the Panda) at any
executed state came closer to the true obstacle than its radius (analytic
box / cylinder distance); clearance: the episode's minimum of that distance
less the radius, p50 over episodes.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace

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


def run_ours(ctl, target, max_steps: int, on_state=None):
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
        if on_state is not None:
            on_state(q)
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
        self.scene = None                   # a SceneCollisionCost, added to the running cost when set
        self.exempt = None

        def dynamics(state, u, t):
            return state + u * dt

        def running_cost(state, u, t):
            K = state.shape[0]
            q = state.view(K, 1, n)
            scene = self.scene
            res = self.fk.forward(state, spheres=False, frames=scene is not None)
            c = self.cost(q, u.view(K, 1, n), self.zero, res).view(K)
            if scene is not None:
                c = c + scene.of_frames(res.frames, self.exempt, res.pos)
            return c * (gamma ** t)

        self.zero = torch.zeros(n)
        self.mppi = MPPI(dynamics, running_cost, n, noise_sigma=torch.eye(n) * noise_var, num_samples=samples,
                         horizon=horizon, lambda_=lambda_, u_min=-umax, u_max=umax, step_dependent_dynamics=True,
                         sample_null_action=True, rollout_var_discount=gamma)

    def run(self, target, max_steps: int, scene=None, on_state=None):
        from resem3d.controller.costs import CostFunction, default_reach_spec
        from resem3d.controller.safety import safe_command

        spec = self.arm.spec
        self.cost = CostFunction(default_reach_spec(target), lower=spec.lower, upper=spec.upper)
        self.scene = scene
        self.exempt = torch.tensor(target, dtype=torch.float32)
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
            if on_state is not None:
                on_state(q)
            if np.linalg.norm(self.arm.tool_pose(q)[0] - target) < 0.01:
                return k + 1, times
        return None, times


def _summary(results) -> tuple[float, float | None]:
    steps = [s for s, _ in results]
    ok = [s for s in steps if s is not None]
    return len(ok) / len(steps), (float(np.median(ok)) if ok else None)


# -- the collision section -------------------------------------------------------
CAMERAS = np.array([[1.5, 0.0, 0.9], [0.4, 1.3, 0.9], [0.4, -1.3, 0.9]])   # base frame, m


class Obstacle:
    """A box (centre, half extents) or a vertical cylinder (centre, radius, half height), base frame."""

    def __init__(self, kind: str, centre, size) -> None:
        self.kind, self.centre, self.size = kind, np.asarray(centre, float), np.asarray(size, float)

    def mesh(self):
        from resem3d.simulator.assets import geometry

        if self.kind == "box":
            return geometry.box(self.size, self.centre)
        r, h = self.size
        return geometry.cylinder_piece(r, self.centre[2] - h, self.centre[2] + h, n=32, center=self.centre[:2])

    def distance(self, x: np.ndarray) -> np.ndarray:
        """Distance (..., ) from points x (..., 3) to the solid (0 inside)."""
        d = x - self.centre
        if self.kind == "box":
            return np.linalg.norm(np.maximum(np.abs(d) - self.size, 0.0), axis=-1)
        r, h = self.size
        radial = np.maximum(np.linalg.norm(d[..., :2], axis=-1) - r, 0.0)
        axial = np.maximum(np.abs(d[..., 2]) - h, 0.0)
        return np.hypot(radial, axial)


def perceive(obstacle: Obstacle, sphere_centres: np.ndarray, sphere_radii: np.ndarray, rng,
             noise: float = 0.002) -> np.ndarray:
    """Camera-like points: the obstacle's and the arm's surfaces facing one of CAMERAS, with noise."""
    import trimesh

    mesh = obstacle.mesh()
    n = max(200, int(mesh.area / 0.5e-4))
    pts, faces = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 31)))
    normals = mesh.face_normals[faces]
    seen = (np.einsum("pk,pck->pc", normals, CAMERAS[None] - pts[:, None]) > 0).any(1)
    out = [pts[seen]]
    dirs = rng.normal(size=(len(sphere_centres), 60, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    rp = (sphere_centres[:, None] + sphere_radii[:, None, None] * dirs).reshape(-1, 3)
    rn = dirs.reshape(-1, 3)
    seen = (np.einsum("pk,pck->pc", rn, CAMERAS[None] - rp[:, None]) > 0).any(1)
    out.append(rp[seen])
    pts = np.concatenate(out)
    return pts + rng.normal(scale=noise, size=pts.shape)


def make_collision_problems(arm, fk, n: int, seed: int):
    """(target, obstacle) pairs: the obstacle sits in the way of the straight tool path."""
    rng = np.random.default_rng(seed)
    home = arm.spec.home_q
    p0 = arm.tool_pose(home)[0]
    start_spheres = fk.forward(torch.tensor(home, dtype=torch.float32).view(1, -1), spheres=True).spheres[0].numpy()
    radii = fk.sphere_radii.numpy()
    out = []
    while len(out) < n:
        target = make_targets(arm, 1, int(rng.integers(1 << 31)))[0]
        if np.linalg.norm(target - p0) < 0.3:
            continue
        centre = (p0 + target) / 2 + rng.uniform(-0.02, 0.02, 3)
        if rng.random() < 0.5:
            obs = Obstacle("box", centre, rng.uniform(0.04, 0.07, 3))
        else:
            obs = Obstacle("cylinder", centre, (rng.uniform(0.035, 0.06), rng.uniform(0.05, 0.09)))
        if obs.distance(target) < 0.1 or obs.distance(p0) < 0.1:
            continue
        if (obs.distance(start_spheres) - radii).min() < 0.05:
            continue
        out.append((target, obs))
    return out


def true_clearance(fk, q, obstacle: Obstacle) -> float:
    """min over the full sphere set of (distance to the obstacle − radius) at q."""
    c = fk.forward(torch.tensor(q, dtype=torch.float32).view(1, -1), spheres=True).spheres[0].double().numpy()
    return float((obstacle.distance(c) - fk.sphere_radii.double().numpy()).min())


def run_collision(args, ours, base, n_problems: int) -> dict:
    from resem3d.controller.costs import SceneCollisionCost
    from resem3d.controller.scene_field import SceneField

    fk = ours.fk
    problems = make_collision_problems(ours.arm, fk, n_problems, seed=2000 + args.seed)
    rng = np.random.default_rng(3000 + args.seed)
    home = torch.tensor(ours.spec.home_q, dtype=torch.float32).view(1, -1)
    start = fk.forward(home, spheres=True).spheres[0].double().numpy()
    radii = fk.sphere_radii.double().numpy()
    rec = {"ours": [], "none": [], "base": []}
    build_ms, n_points, n_robot = [], [], []
    for i, (target, obs) in enumerate(problems):
        pts = perceive(obs, start, radii, rng)
        t0 = time.perf_counter()
        field = SceneField.from_points(pts, voxel=args.collision_voxel, robot_spheres=(start, radii))
        build_ms.append((time.perf_counter() - t0) * 1e3)
        n_points.append(field.n_points)
        n_robot.append(field.n_robot)
        for name in ("ours", "none", "base"):
            clear = [true_clearance(fk, ours.spec.home_q, obs)]
            on_state = lambda q: clear.append(true_clearance(fk, q, obs))  # noqa: E731
            if name == "base":
                scene = SceneCollisionCost(field.to_torch(), fk.collision_radii, weight=ours.cfg.scene_weight,
                                           margin=ours.cfg.scene_margin, exempt_radius=ours.cfg.scene_exempt_radius,
                                           links=fk.collision_links, margin_taper=ours.cfg.scene_margin_taper)
                steps, times = base.run(target, args.max_steps, scene=scene, on_state=on_state)
            else:
                ours.set_scene_field(field if name == "ours" else None)
                steps, times = run_ours(ours, target, args.max_steps, on_state=on_state)
            rec[name].append((steps, times, min(clear)))
        ours.set_scene_field(None)
        print(f"obstacle {i + 1}/{len(problems)} ({obs.kind}): ours {rec['ours'][-1][0]} steps, clearance "
              f"{rec['ours'][-1][2]:+.3f} m; no field {rec['none'][-1][0]} steps, clearance {rec['none'][-1][2]:+.3f} m;"
              f" baseline {rec['base'][-1][0]} steps, clearance {rec['base'][-1][2]:+.3f} m", flush=True)

    def times(name):
        return [t for _, ts, _ in rec[name] for t in ts]

    def rates(name):
        r = rec[name]
        return (sum(s is not None for s, _, _ in r) / len(r), sum(c >= 0 for _, _, c in r) / len(r),
                common.percentile([c for _, _, c in r], 50))

    step, none, bstep = (common.percentile(times(k), 50) for k in ("ours", "none", "base"))
    sr, cf, cl = rates("ours")
    nsr, ncf, ncl = rates("none")
    bsr, bcf, bcl = rates("base")
    return {
        "step_ms_p50": step, "step_ms_p99": common.percentile(times("ours"), 99),
        "no_collision_step_ms_p50": none, "ratio": step / none,
        "baseline_step_ms_p50": bstep, "speedup": bstep / step,
        "reach_success_rate": sr, "collision_free_rate": cf, "clearance_m_p50": cl,
        "reach_steps_p50": (float(np.median([s for s, _, _ in rec["ours"] if s is not None]))
                            if sr > 0 else None),
        "baseline_reach_success_rate": bsr, "baseline_collision_free_rate": bcf, "baseline_clearance_m_p50": bcl,
        "no_field_reach_success_rate": nsr, "no_field_collision_free_rate": ncf, "no_field_clearance_m_p50": ncl,
        "field_build_ms_p50": common.percentile(build_ms, 50), "field_points_p50": common.percentile(n_points, 50),
        "field_robot_points_left_out_p50": common.percentile(n_robot, 50),
        "episodes": len(problems), "obstacles": {k: sum(o.kind == k for _, o in problems) for k in ("box", "cylinder")},
        "steps_measured": len(times("ours")), "baseline_steps_measured": len(times("base")),
    }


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
    parser.add_argument("--no-collision", action="store_true", help="skip the collision section")
    parser.add_argument("--collision-only", action="store_true", help="only the collision section (for tuning)")
    parser.add_argument("--collision-targets", type=int, default=None, help="default: 6 quick, 20 full")
    parser.add_argument("--collision-weight", type=float, default=30.0,
                        help="scene collision weight (the service's value when the term is on; it is off by "
                             "default)")
    parser.add_argument("--collision-voxel", type=float, default=0.02)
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
    core = core_config(svc_cfg)
    if args.collision_weight is not None:
        core = replace(core, scene_weight=args.collision_weight)
    ours = ArmController(spec, core)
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
    if args.collision_only:
        targets = []
    for i, target in enumerate(targets):
        res_ours.append(run_ours(ours, target, args.max_steps))
        res_base.append(base.run(target, args.max_steps))
        if official is not None:
            res_off.append(run_ours(official, target, args.max_steps))
        print(f"target {i + 1}/{len(targets)}: ours {res_ours[-1][0]} steps, baseline {res_base[-1][0]} steps"
              + (f", official params {res_off[-1][0]} steps" if official is not None else ""), flush=True)

    collision = None
    if not args.no_collision:
        collision = run_collision(args, ours, base, args.collision_targets or (6 if args.quick else 20))
    t_ours = [t for _, ts in res_ours for t in ts] or [math.nan]
    t_base = [t for _, ts in res_base for t in ts] or [math.nan]
    sr, steps = _summary(res_ours) if res_ours else (None, None)
    bsr, bsteps = _summary(res_base) if res_base else (None, None)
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
    if official is not None and res_off:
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
    if collision is not None:
        params["collision"] = {"targets": collision["episodes"], "voxel_m": args.collision_voxel,
                               "weight": ours.cfg.scene_weight, "margin_m": ours.cfg.scene_margin,
                               "exempt_radius_m": ours.cfg.scene_exempt_radius,
                               "spheres_in_cost": int(len(ours.fk.collision_radii)),
                               "spheres_checked": int(len(ours.fk.sphere_radii)), "cameras": CAMERAS.tolist(),
                               "depth_noise_m": 0.002, "seed": 2000 + args.seed}
        figures["collision"] = collision
    result = common.result("mppi", params, figures)
    path = common.write(result, args.out)
    common.print_table([(k, v) for k, v in figures.items() if k != "collision"]
                       + [(f"collision.{k}", v) for k, v in (collision or {}).items()])
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
