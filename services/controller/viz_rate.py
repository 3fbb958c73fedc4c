"""The controller's loop rate with rerun logging on and off (issue #15).

    python -m resem3d.controller.viz_rate [--blocks 4] [--seconds 6] [--rate 15]

One process, the Panda's ArmController with the service's MPPI settings, a reach goal
tracked in closed loop on the kinematic model (q += u·dt). Each block runs the service's
loop body (one MPPI iteration, then `ControllerViz.step` when logging is on, into a
recording file as in a run) for `seconds`, alternating off / on so that both see the
same machine load: paced at `rate` Hz (what the service does: the achieved rate and the
iteration time), then unpaced (the most the loop could do). Prints a JSON line per block
and a summary.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _block(ctl, viz_logger, seconds: float, rate: float | None) -> dict:
    from resem3d.controller.costs import default_reach_spec

    rng = np.random.default_rng(0)
    q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    targets = [np.array([0.45, 0.0, 0.45]) + rng.uniform(-0.15, 0.15, 3) for _ in range(50)]
    ti, n, t_goal = 0, 0, 0.0
    ctl.set_spec(default_reach_spec(targets[0], id="t0"), 0.0)
    times, viz_times = [], []
    t0 = time.monotonic()
    next_t = t0
    while time.monotonic() - t0 < seconds:
        s = time.perf_counter()
        result = ctl.step(q, n * ctl.mppi.dt)
        if viz_logger is not None:
            v0 = time.perf_counter()
            viz_logger.step(ctl, q, result, n * ctl.mppi.dt)
            viz_logger.status(result.state, result.message, ctl.spec_id, n * ctl.mppi.dt)
            viz_times.append((time.perf_counter() - v0) * 1e3)
        times.append((time.perf_counter() - s) * 1e3)
        q = q + result.command * ctl.mppi.dt
        n += 1
        if result.state == "converged" or n * ctl.mppi.dt - t_goal > 6.0:
            ti = (ti + 1) % len(targets)
            t_goal = n * ctl.mppi.dt
            ctl.set_spec(default_reach_spec(targets[ti], id=f"t{ti}"), t_goal)
        if rate:
            next_t += 1.0 / rate
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()
    wall = time.monotonic() - t0
    out = {"hz": n / wall, "iterations": n, "iter_p50_ms": float(np.percentile(times, 50)),
           "iter_p99_ms": float(np.percentile(times, 99))}
    if viz_times:   # the logging's own share: mean per iteration and its cost in a second of the loop
        out.update(viz_mean_ms=float(np.mean(viz_times)), viz_p99_ms=float(np.percentile(viz_times, 99)),
                   viz_ms_per_s=float(np.sum(viz_times) / wall))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m resem3d.controller.viz_rate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--blocks", type=int, default=2, help="blocks per setting and pacing")
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--rate", type=float, default=15.0, help="the service's rate_hz")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)

    import torch

    from resem3d import viz
    from resem3d.controller.core import ArmController
    from resem3d.controller.service import ControllerConfig, core_config
    from resem3d.controller.viz import ControllerViz
    from resem3d.robots import get_robot

    torch.set_num_threads(args.threads)
    spec = get_robot("panda")
    ctl = ArmController(spec, core_config(ControllerConfig(rate_hz=args.rate)))
    folder = Path(tempfile.mkdtemp(prefix="viz_rate_"))
    rec = viz.open_stream("controller", folder=folder)
    on_logger = ControllerViz(rec, spec.arm_joint_names)
    _block(ctl, None, 1.0, None)      # warm up
    results: dict[str, list[dict]] = {}
    for _ in range(args.blocks):
        for pacing, rate in (("paced", args.rate), ("unpaced", None)):
            for setting, logger in (("off", None), ("on", on_logger)):
                r = _block(ctl, logger, args.seconds, rate)
                r.update(setting=setting, pacing=pacing)
                print(json.dumps(r), flush=True)
                results.setdefault(f"{pacing}_{setting}", []).append(r)
    rec.flush()
    rec.disconnect()
    summary = {k: {key: float(np.mean([r[key] for r in v])) for key in v[0]
                   if key not in ("setting", "pacing", "iterations")} for k, v in results.items()}
    size = (folder / "controller.rrd").stat().st_size
    print(json.dumps({"summary": summary, "recording_bytes": size, "rate_hz": args.rate}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
