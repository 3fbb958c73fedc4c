"""`resem3d bench recon`: REST3D reconstruction on synthetic scenes with ground truth, per method.

Scenes: `resem3d.reconstruction.synthetic.make_scene(n, seed, floor=seed % 2 == 1)` for every
object count of `--objects` (default 1, 3, 5, 10, 20) and every seed of `--seeds` (default
0-9, the reporting seeds; nothing is tuned on them: tune on seeds >= 100): boxes,
cylinders, trays, bowls and mugs, stacked and inside containers, on a table (even seeds)
or on the floor (odd seeds), settled in SAPIEN, rendered at 640x480 with the D435i-like
depth noise (`--no-noise` for the kinder setting). Each scene is reconstructed by every
method of `--methods`:

- `raw`: the lifted amodal meshes as they are (no per-object gravity alignment, no
  canonicalisation, no optimisation: the SAM3D† baseline's role);
- `canonicalized`: + per-object gravity alignment + support canonicalisation;
- `full`: + the physics-constrained CEM (local groups, then joint).

with `ReconOptions(method=..., segmenter=--segmenter, export=False)` and the CEM settings
given (population, iterations, executor; `params` records them). The segmenter defaults to
`ground_truth` (the scene's instance labels) so that the figures measure the reconstruction,
not the segmentation (perception has its own benchmark); `--segmenter embedded` runs the
project's segmenter instead.

Figures per method (definitions: `reconstruction.metrics` for the physical ones,
`reconstruction.evaluation` for the GT ones):
- `collision_rate`: fraction of scenes with any intersecting pair (convex hulls, exact GJK)
  at the final poses; `pair_collision_rate`: mean over scenes of the intersecting fraction
  of pairs;
- `stability_rate`: fraction of all objects (pooled over scenes) that move < 1 cm and
  turn < 5 deg in a 2 s settle from the final poses; `drift_m`: their mean displacement;
  `linear_velocity` / `angular_velocity`: their mean speeds after 0.25 s (pooled too);
- `chamfer_m`, `fscore` (5 cm), `b_iou`, `tree_accuracy`: means over scenes, in the GT
  world frame (the reconstruction's scene frame mapped back with `T_scene_input`);
  objects are matched by name (the ground-truth segmenter names each object after its
  label, i.e. maximal mask overlap), otherwise by the Hungarian assignment on centres;
- `b_iou_by_place`: the matched objects' box IoU pooled by where the GT object lies
  (`floor`: on the support surface, `stacked`: on another object, `inside`: in a container);
- `objects_per_gt_object`: reconstructed objects / GT objects (1 with the GT segmenter;
  above 1 when a segmenter over-splits objects, below when it merges or loses them);
- `seconds_p50`: median wall time of `reconstruct`; `by_objects` / `by_support`: the same
  figures per object count / per support (table, floor). `params.scenes` keeps every
  scene's record: per method its object count, stability, collision, the names of the
  objects that moved in the settle (`unstable`) and its seconds.
Beside them: `seconds_per_scene_p50` (of `full`, else of the last method run),
`seconds_by_objects` (object count -> median seconds of `full`), `seconds_fit` (least
squares seconds = a + b * objects, with R^2), and `ground_truth`: the physical metrics of
the GT objects at the GT poses under the same metric code (what the metric makes of
truth), each object given as the convex pieces SAPIEN simulated (a tray or a bowl as its
floor and wall boxes, a cylinder as one prism). The GT objects rest in contact (PhysX
rest offset 0), and the metric counts touching hulls as colliding, so the GT's collision
rate mostly measures resting contacts.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from resem3d.bench import common

METHODS = ("raw", "canonicalized", "full")
OBJECTS = (1, 3, 5, 10, 20)
PHYS = ("collision", "pair_collision_rate", "stability_rate", "drift", "linear_velocity", "angular_velocity")


def parse_ints(text: str) -> list[int]:
    """'0-9' -> 0..9, '1,3,5' -> [1, 3, 5], '0-2,7' -> [0, 1, 2, 7]."""
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            lo, hi = int(a), int(b)
            if hi < lo:
                raise ValueError(f"range {part!r} runs backwards")
            out.extend(range(lo, hi + 1))
        else:
            out.append(int(part))
    if not out:
        raise ValueError(f"no numbers in {text!r}")
    return out


def gt_physical(scene) -> dict:
    """The physical metrics of the ground truth (GT meshes at GT poses)."""
    from resem3d.reconstruction.collision import hull_vertices
    from resem3d.reconstruction.metrics import physical_metrics

    hulls, poses, parts = {}, {}, {}
    for o in scene.objects:
        w = o.world_mesh()
        lo, hi = w.bounds
        c = (lo + hi) / 2
        hulls[o.name] = hull_vertices(w.vertices - c)
        R, t = o.pose[:3, :3], o.pose[:3, 3]
        if len(o.parts) > 1:          # open containers (and the mug) as the simulator's convex pieces
            parts[o.name] = [np.asarray(q) @ R.T + t - c for q in o.parts]
        T = np.eye(4)
        T[:3, 3] = c
        poses[o.name] = T
    return physical_metrics(hulls, poses, parts=parts)


def inputs_of(scene):
    from resem3d.reconstruction.lifting import ReconInputs

    return ReconInputs(scene.rgb, scene.depth, dict(scene.intrinsics), scene.camera_pose, scene.labels,
                       {o.label: o.name for o in scene.objects})


def score(scene, result) -> dict:
    """GT metrics of a ReconResult against the scene (module docstring)."""
    from resem3d.reconstruction import evaluation as ev

    T_world_scene = np.linalg.inv(result.T_scene_input)
    pred = [ob.world_mesh().apply_transform(T_world_scene) for ob in result.objects]
    gt = scene.world_meshes()
    gt_names = [o.name for o in scene.objects]
    names = [ob.name for ob in result.objects]
    matches = None
    if names and all(n in gt_names for n in names):
        matches = [(i, gt_names.index(n)) for i, n in enumerate(names)]
    out = ev.evaluate(pred, gt, matches=matches)
    if matches is not None:
        name_map = {n: n for n in names}
    else:
        name_map = {names[i]: gt_names[j] for i, j in out["matches"]}
    tree = result.tree.to_json() if hasattr(result.tree, "to_json") else result.tree
    out.update(ev.tree_accuracy(tree, scene.tree, name_map))
    # matched IoU by the GT object's place: on the support, stacked on an object, inside a container
    by_rel: dict[str, list[float]] = {"floor": [], "stacked": [], "inside": []}
    for (i, j), iou in zip(out["matches"], out["matched_iou"]):
        o = scene.objects[j]
        by_rel["floor" if o.parent == "floor" else ("inside" if o.relation == "inside" else "stacked")].append(iou)
    out["iou_by_place"] = by_rel
    return out


def run_scene(scene, methods, options: dict, workdir: Path) -> dict:
    from resem3d.reconstruction.pipeline import ReconOptions, reconstruct

    rows = {}
    for m in methods:
        opts = ReconOptions(method=m, export=False, **options)
        t0 = time.perf_counter()
        res = reconstruct(inputs_of(scene), opts, workdir / m)
        seconds = time.perf_counter() - t0
        row = {k: res.metrics.get(k) for k in PHYS}
        row["n_movable"] = res.metrics.get("n_movable", len(res.objects))
        row.update({k: v for k, v in score(scene, res).items() if k not in ("matches", "matched_iou")})
        row["cem_s"] = res.info.get("timings", {}).get("optimise")
        row["seconds"] = seconds
        row["n_objects_rec"] = len(res.objects)
        row["unstable"] = sorted(k for k, v in (res.metrics.get("per_object") or {}).items() if not v["stable"])
        rows[m] = row
    return rows


def aggregate(rows: list[dict]) -> dict:
    """Scene rows of one method -> the method's figures (module docstring)."""
    if not rows:
        return {}
    w = np.array([max(r["n_movable"], 0) for r in rows], float)
    wsum = w.sum() if w.sum() > 0 else 1.0

    def pooled(key):
        return float(sum(r[key] * wi for r, wi in zip(rows, w)) / wsum)

    def mean(key):
        vals = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
        return float(np.mean(vals)) if vals else None

    return {
        "collision_rate": mean("collision"),
        "pair_collision_rate": mean("pair_collision_rate"),
        "stability_rate": pooled("stability_rate"),
        "drift_m": pooled("drift"),
        "linear_velocity": pooled("linear_velocity"),
        "angular_velocity": pooled("angular_velocity"),
        "chamfer_m": mean("chamfer_m"),
        "fscore": mean("fscore"),
        "b_iou": mean("b_iou"),
        "tree_accuracy": mean("tree_accuracy"),
        "b_iou_by_place": {p: (float(np.mean(v)) if v else None) for p in ("floor", "stacked", "inside")
                           for v in [[x for r in rows for x in r.get("iou_by_place", {}).get(p, [])]]},
        "seconds_p50": common.percentile([r["seconds"] for r in rows], 50),
        "scenes": len(rows),
        "objects": int(sum(r["n_movable"] for r in rows)),
        # segmentation's share: reconstructed objects per GT object (> 1: over-split, < 1: merged or lost)
        "objects_per_gt_object": (float(sum(r["n_objects_rec"] for r in rows) / sum(r["n"] for r in rows))
                                  if all("n_objects_rec" in r and r.get("n") for r in rows) else None),
    }


def aggregate_gt(rows: list[dict]) -> dict:
    fake = [{**r, "n_movable": r.get("n_movable", 0), "seconds": 0.0} for r in rows]
    agg = aggregate(fake)
    return {k: agg[k] for k in ("collision_rate", "pair_collision_rate", "stability_rate", "drift_m",
                                "linear_velocity", "angular_velocity", "scenes", "objects")}


def linear_fit(xs, ys) -> dict | None:
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    if len(set(xs.tolist())) < 2:
        return None
    b, a = np.polyfit(xs, ys, 1)
    pred = a + b * xs
    ss = float(((ys - ys.mean()) ** 2).sum())
    r2 = 1.0 - float(((ys - pred) ** 2).sum()) / ss if ss > 0 else 1.0
    return {"intercept_s": float(a), "seconds_per_object": float(b), "r2": r2}


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


def print_table(figures: dict, methods) -> None:
    cols = ["collision_rate", "stability_rate", "drift_m", "linear_velocity", "angular_velocity", "chamfer_m",
            "fscore", "b_iou", "tree_accuracy", "seconds_p50"]
    short = ["coll", "stab", "drift_m", "lin_v", "ang_v", "CD_m", "F@5cm", "B-IoU", "tree", "s_p50"]
    names = [m for m in methods if m in figures] + (["ground_truth"] if "ground_truth" in figures else [])
    width = max(len(n) for n in names)
    print(f"{'method':<{width}}  " + "  ".join(f"{s:>7}" for s in short))
    for n in names:
        f = figures[n]
        print(f"{n:<{width}}  " + "  ".join(f"{_fmt(f.get(c)):>7}" for c in cols))
    if figures.get("seconds_by_objects"):
        print("full, seconds by object count: " + ", ".join(f"{k}: {v:.1f}" for k, v in
                                                            figures["seconds_by_objects"].items()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench recon", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="objects 1,3,5 and seed 0 (about a minute)")
    parser.add_argument("--objects", default=None, help="object counts, e.g. 1,3,5,10,20")
    parser.add_argument("--seeds", default=None, help="seeds, e.g. 0-9 (reporting) or 100-104 (tuning)")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of raw,canonicalized,full")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/recon.json)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--no-noise", action="store_true", help="noiseless depth (the kinder setting)")
    parser.add_argument("--support", default="alternate", choices=["alternate", "table", "floor"],
                        help="alternate: table for even seeds, floor for odd ones")
    parser.add_argument("--segmenter", default="ground_truth", choices=["ground_truth", "embedded"])
    parser.add_argument("--population", type=int, default=None, help="CEM population (default: the executor's)")
    parser.add_argument("--iterations", type=int, default=None, help="CEM iterations per stage (default 15)")
    parser.add_argument("--episodes", type=int, default=None, help="CEM episodes (default 2)")
    parser.add_argument("--executor", default=None, help="CEM executor (default: ReconOptions')")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--save-scenes", default=None, help="also write every scene (synthetic.save) under this folder")
    args = parser.parse_args(argv)

    from resem3d.reconstruction import synthetic
    from resem3d.reconstruction.pipeline import ReconOptions

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        parser.error(f"--methods: unknown {bad}; known: {', '.join(METHODS)}")
    objects = parse_ints(args.objects) if args.objects else ([1, 3, 5] if args.quick else list(OBJECTS))
    seeds = parse_ints(args.seeds) if args.seeds else ([0] if args.quick else list(range(10)))
    options = {"segmenter": args.segmenter}
    for key in ("population", "iterations", "episodes", "executor", "workers"):
        if getattr(args, key) is not None:
            options[key] = getattr(args, key)
    defaults = ReconOptions(**options)
    commit_at_start = common.git_commit()     # the code imported now is the code measured
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    per_method: dict[str, list[dict]] = {m: [] for m in methods}
    gt_rows: list[dict] = []
    scenes_meta = []
    with tempfile.TemporaryDirectory(prefix="bench_recon_") as tmp:
        for n in objects:
            for seed in seeds:
                floor = (seed % 2 == 1) if args.support == "alternate" else (args.support == "floor")
                t0 = time.perf_counter()
                scene = synthetic.make_scene(n, seed, floor=floor, noise=not args.no_noise, width=args.width,
                                             height=args.height)
                t_scene = time.perf_counter() - t0
                if args.save_scenes:
                    synthetic.save(scene, Path(args.save_scenes) / f"n{n}_s{seed}")
                g = gt_physical(scene)
                gt_rows.append({k: g[k] for k in PHYS} | {"n_movable": g["n_movable"], "n": n, "seed": seed})
                rows = run_scene(scene, methods, options, Path(tmp) / f"n{n}_s{seed}")
                for m, r in rows.items():
                    per_method[m].append(r | {"n": n, "seed": seed, "floor": floor})
                scenes_meta.append({"n": n, "seed": seed, "floor": floor, "attempts": scene.attempts,
                                    "scene_s": round(t_scene, 2),
                                    # per method: objects reconstructed, stability, the objects that moved
                                    "methods": {m: {"objects": r["n_objects_rec"], "stability": r["stability_rate"],
                                                    "collision": r["collision"], "unstable": r["unstable"],
                                                    "seconds": round(r["seconds"], 2)} for m, r in rows.items()}})
                print(f"n={n:2d} seed={seed} {'floor' if floor else 'table'}: " + "; ".join(
                    f"{m} coll {r['collision']:.0f} stab {r['stability_rate']:.2f} drift {r['drift']:.3f} "
                    f"CD {r['chamfer_m']:.3f} F {r['fscore']:.2f} B-IoU {r['b_iou']:.2f} {r['seconds']:.1f}s"
                    for m, r in rows.items()) + f" | GT coll {g['collision']:.0f} stab {g['stability_rate']:.2f}",
                    flush=True)
    figures: dict = {}
    for m in methods:
        f = aggregate(per_method[m])
        f["by_objects"] = {str(n): aggregate([r for r in per_method[m] if r["n"] == n]) for n in objects}
        f["by_support"] = {s: aggregate([r for r in per_method[m] if r["floor"] == (s == "floor")])
                           for s in ("table", "floor") if any(r["floor"] == (s == "floor") for r in per_method[m])}
        figures[m] = f
    figures["ground_truth"] = aggregate_gt(gt_rows)
    timed = "full" if "full" in methods else methods[-1]
    figures["seconds_per_scene_p50"] = figures[timed]["seconds_p50"]
    figures["seconds_method"] = timed
    if "full" in methods:
        figures["seconds_by_objects"] = {str(n): common.percentile(
            [r["seconds"] for r in per_method["full"] if r["n"] == n], 50) for n in objects}
        figures["seconds_fit"] = linear_fit([r["n"] for r in per_method["full"]],
                                            [r["seconds"] for r in per_method["full"]])
    cem = defaults.cem_config()
    params = {"objects": objects, "seeds": seeds, "methods": methods, "support": args.support,
              "noise": not args.no_noise, "width": args.width, "height": args.height,
              "segmenter": args.segmenter, "population": cem.population, "iterations": cem.iterations,
              "episodes": cem.episodes, "elite_frac": cem.elite_frac, "min_elites": cem.min_elites,
              "executor": defaults.executor, "workers": defaults.workers,
              "fscore_threshold_m": 0.05, "scenes": scenes_meta, "quick": args.quick,
              "wall_s": round(time.perf_counter() - t_start, 1), "cpus": os.cpu_count(),
              "load_avg_1_5_15_before": [round(v, 2) for v in load_before],
              "load_avg_1_5_15_after": [round(v, 2) for v in os.getloadavg()],
              "machine": "2 shared cores (several people's jobs run beside this one; see load_avg)"}
    result = common.result("recon", params, figures)
    if result["commit"] != commit_at_start:
        params["commit_at_end"] = result["commit"]
        result["commit"] = commit_at_start
    path = common.write(result, args.out)
    print_table(figures, methods)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
