"""The task suite: the reasoner's whole loop (offline template planner + oracle vision, perception,
the MPPI controller, the SAPIEN simulator) on the ten tasks, judged by the simulator's checks.

    resem3d bench tasks [--tasks a,b] [--seeds 0,1,2] [--setting static] [--limit 200] [--quick]

Each episode runs in its own process (`python -m resem3d.reasoner.episode`, the four services
as threads on a private bus, the simulator in real time), so one episode's failure or memory
cannot touch the next. Per task: successes / episodes, and the medians of wall time, simulated
time and subtask attempts. The simulator runs in real time, so a loaded machine changes what the
controller achieves: the load average is recorded before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from resem3d.bench import common

TASKS = ("mug_to_plate", "open_drawer", "pen_into_holder", "press_toaster_lever", "pour_beaker_into_flask",
         "tube_into_rack", "stir_beaker", "grind_in_mortar", "flask_onto_stirrer", "dropper_over_tube")


def run_one(task: str, seed: int, setting: str, limit_s: float) -> dict:
    cmd = [sys.executable, "-m", "resem3d.reasoner.episode", task, "--seed", str(seed), "--limit", str(limit_s),
           "--option", f"setting={setting}"]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=limit_s + 120)
    except subprocess.TimeoutExpired:
        return {"task": task, "seed": seed, "success": False, "state": "TIMEOUT", "wall_s": time.monotonic() - t0}
    for line in reversed(proc.stdout.strip().splitlines()):
        try:
            out = json.loads(line)
            break
        except json.JSONDecodeError:
            continue
    else:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        out = {"task": task, "seed": seed, "success": False, "state": "CRASHED", "message": tail[0][:300]}
    out.setdefault("wall_s", round(time.monotonic() - t0, 1))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench tasks", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--setting", default="static", choices=("static", "disturbance"))
    parser.add_argument("--limit", type=float, default=200.0, help="wall seconds per episode")
    parser.add_argument("--quick", action="store_true", help="seed 0 only")
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        parser.error(f"unknown task(s) {unknown}; the tasks are {', '.join(TASKS)}")
    seeds = [0] if args.quick else [int(s) for s in args.seeds.split(",") if s.strip()]
    load_before = os.getloadavg()[0]
    episodes = []
    for task in tasks:
        for seed in seeds:
            r = run_one(task, seed, args.setting, args.limit)
            episodes.append(r)
            print(f"{task} seed {seed}: {'success' if r.get('success') else 'failure'} "
                  f"({r.get('state')}, {r.get('wall_s')} s) {str(r.get('message', ''))[:120]}", flush=True)
    per_task = {}
    for task in tasks:
        rs = [r for r in episodes if r["task"] == task]
        per_task[task] = {
            "successes": sum(bool(r.get("success")) for r in rs), "episodes": len(rs),
            "wall_s_p50": common.percentile([r["wall_s"] for r in rs if "wall_s" in r], 50),
            "sim_s_p50": common.percentile([r["sim_time"] for r in rs if "sim_time" in r], 50),
            "attempts_p50": common.percentile([r["attempts"] for r in rs if "attempts" in r], 50)}
    n_ok = sum(bool(r.get("success")) for r in episodes)
    figures = {"success_rate": n_ok / len(episodes) if episodes else None, "successes": n_ok,
               "episodes": len(episodes),
               "tasks_solved_at_least_once": sum(v["successes"] > 0 for v in per_task.values()),
               "per_task": per_task, "runs": episodes}
    params = {"tasks": tasks, "seeds": seeds, "setting": args.setting, "limit_s": args.limit,
              "planner": "template", "vision": "oracle", "segmenter": "embedded", "robot": "panda",
              "load_avg_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)], "cpus": os.cpu_count()}
    result = common.result("tasks", params, figures)
    path = common.write(result, args.out)
    common.print_table([(f"{t} (successes/episodes)", f"{v['successes']}/{v['episodes']}")
                        for t, v in per_task.items()] + [("success_rate", figures["success_rate"])])
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
