"""`resem3d bench perception`: stage timings, tracking and visual grounding at 640x480.

Figures (benchmarks.md, `perception`):
- `stages_ms` (p50 per stage: segment, filter, cluster, prompt, lift, refine_geometric,
  refine_positional) and `extraction_ms_p50` (segment → lifted labels) on simulator
  frames (`services/simulator`, tasks mug_to_plate and flask_onto_stirrer, depth noise
  on) when SAPIEN renders here, else on the synthetic ray-cast scenes
  (`resem3d.perception.synthetic`); `frames_source` says which.
- `tracker_hz` (5 constraints, one `update` per frame: p50 over frames of the fastest of
  3 passes over the sequence, so other users' load on a shared machine counts less;
  `tracker_hz_single_pass` is the first pass alone; `load_average_1min` is recorded) and `tracker_error_px_p50`
  on a rendered sequence with known motion (a mug sliding and weaving on the table,
  a static beaker and box; truth = the projections of known surface points; also
  `tracker_error_px_p50_moving` over the three points on the moving mug only);
  `tracker_error_px_p50_textured` on a textured image under known sub-pixel shifts.
- `grounding` (object → scale → success rate) and `grounding_success_rate`: the scale
  study (vase neck: positional; toaster lever and pestle head: geometric) at scales
  0.5, 1.0, 1.5 with the embedded segmenter and an oracle that answers only what an
  MLLM would be asked (which numbered label: the one whose lifted point is nearest the
  target region; which grid label: likewise); success = the refined 3-D point within
  the target region + 1 cm. The simulator's task set has no vase, toaster or pestle
  task yet, so the scale study runs on synthetic scenes (`grounding_source`); the
  simulator's own tasks give `grounding_sim` (mug handle, mug opening, flask opening).
  `grounding_part_level` is the same with no refinement (the part label's point).
- `reground_success_rate`: a tracked beaker's rim point after the beaker jumps 5-10 cm
  (seeded) while unseen, re-grounded from a fresh extraction: success = within 5 px of
  the truth's projection (`reground_error_px_p50`; `reground_error_mm_p50` is the 3-D
  error of lifting that pixel, large on a rim because it sits on a depth edge).
- `positional_bias_mm`: the positional refinement (faithful and circle) on open
  cylinders seen from a camera 45° above the table, per mask (inside only, rim +
  inside, whole object): mean error (x, y, z) and mean norm in mm.
- `labels_outside_mask_rate`, `snap_px_mean`: how often a label's plain mean lies off
  its mask, and how far snapping moves those.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from resem3d.bench import common
from resem3d.perception import synthetic as S
from resem3d.perception.extraction import ExtractionParams, extract_parts
from resem3d.vision.geometry import Intrinsics, project
from resem3d.perception.refinement import refine_geometric, refine_positional
from resem3d.vision.segmenters import make_segmenter
from resem3d.perception.tracker import LKTracker, TrackState

STAGES = ("segment", "filter", "cluster", "prompt", "lift", "refine_geometric", "refine_positional")


def box_distance(p, centre, R, half) -> float:
    """Distance from p to an oriented box (0 inside)."""
    q = R.T @ (np.asarray(p, float) - centre)
    d = np.maximum(np.abs(q) - half, 0.0)
    return float(np.linalg.norm(d))


# -- frames ---------------------------------------------------------------------------
def sim_frames(seeds, quick, camera="front"):
    """(name, rgb, depth, intr, T, regions {name: (centre, R, half)}, gt ids→part) from the simulator."""
    from resem3d.simulator.engine import EngineConfig, SimEngine

    eng = SimEngine(EngineConfig(cameras=[camera]))   # realistic: arm drawn, depth noise, distractors
    out = []
    targets = {"mug_to_plate": [("mug", "handle", "geometric"), ("mug", "opening", "positional")],
               "flask_onto_stirrer": [("flask", "opening", "positional"), ("flask", "neck", "positional")]}
    for task, tlist in targets.items():
        for seed in seeds:
            eng.reset(task, seed=seed)
            f = eng.capture(camera)
            k = f.intrinsics
            intr = Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"], k["width"], k["height"])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = f.rotation, f.position
            depth = np.where(f.depth > 0, f.depth, np.nan).astype(np.float32)
            regions = {}
            for obj, reg, mode in tlist:
                if obj in eng.objects:
                    try:
                        regions[f"{obj}/{reg}"] = (*eng.region(obj, reg), mode)
                    except KeyError:
                        pass
            out.append((f"{task}/{seed}", f.rgb, depth, intr, T, regions))
    return out


# The scale study's targets in the simulator: (candidate tasks, object, candidate region names,
# refinement). The simulator's scale-study scenes (ground_*) come first; the neck, lever and
# head are sub-regions of a part, so they are refined geometrically.
SIM_SCALE = {"vase": (("ground_vase_neck",), "vase", ("vase_neck", "neck"), "geometric"),
             "toaster": (("ground_toaster_lever", "press_toaster_lever"), "toaster", ("lever_top", "lever"),
                         "geometric"),
             "pestle": (("ground_pestle_head", "grind_in_mortar"), "pestle", ("pestle_head", "head"), "geometric")}


def visible_px(depth, intr, T, region) -> int:
    """Pixels whose lifted point lies within the target region + 1 cm (is the target in view?)."""
    from resem3d.vision.geometry import backproject

    centre, R, half, _mode = region
    P = backproject(depth, intr, T).reshape(-1, 3)
    ok = np.isfinite(P).all(1)
    q = (P[ok] - centre) @ R
    return int((np.linalg.norm(np.maximum(np.abs(q) - half, 0.0), axis=1) <= 0.01).sum())


def sim_scale_study(seeds, scales, seg, params, stages, camera="front"):
    """{kind: {scale: {variant: [ok...]}}} for the scale-study objects the simulator has a task for."""
    from resem3d.simulator.engine import EngineConfig, SimEngine
    from resem3d.simulator.tasks import task_names

    names = set(task_names())
    todo = {}
    for kind, (tasks, obj, regions, mode) in SIM_SCALE.items():
        task = next((t for t in tasks if t in names), None)
        if task is not None:
            todo[kind] = (task, obj, regions, mode)
    if not todo:
        return {}
    eng = SimEngine(EngineConfig(cameras=[camera]))   # realistic: arm drawn, depth noise, distractors
    out: dict = {}
    for kind, (task, obj, regions, mode) in todo.items():
        for scale in scales:
            for seed in seeds:
                eng.reset(task, seed=seed, object_scale=scale)
                region = None
                for rname in regions:
                    try:
                        region = (*eng.region(obj, rname), mode)
                        break
                    except KeyError:
                        continue
                if region is None:
                    break
                f = eng.capture(camera)
                k = f.intrinsics
                intr = Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"], k["width"], k["height"])
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = f.rotation, f.position
                depth = np.where(f.depth > 0, f.depth, np.nan).astype(np.float32)
                g = ground(f.rgb, depth, intr, T, region, seg, params, stages)
                for v in ("faithful", "circle", "part"):
                    out.setdefault(kind, {}).setdefault(str(scale), {}).setdefault(v, []).append(g[v])
                out[kind][str(scale)].setdefault("visible", []).append(visible_px(depth, intr, T, region) >= 20)
        out.setdefault(kind, {})["task"] = task
    return out


def synthetic_frames(seeds, depth_k):
    intr, T = S.workcell_camera()
    out = []
    for seed in seeds:
        r = S.demo_scene(seed).render(intr, T, depth_noise=depth_k, edge_holes=True, rng=np.random.default_rng(seed))
        out.append((f"demo/{seed}", r.rgb, r.depth, intr, T, {}))
    return out


def scale_scene(kind: str, scale: float, seed: int):
    """A target object at `scale` among distractors, and its target region (centre, R, half, mode)."""
    rng = np.random.default_rng([seed, int(scale * 10)])
    x, y = rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.05)
    I = np.eye(3)
    if kind == "vase":
        obj = S.vase("vase", x, y, scale)
        top = 0.12 * scale - 0.005 + 0.07 * scale
        region = (np.array([x, y, top - 0.01]), I, np.array([0.022 * scale, 0.022 * scale, 0.01]), "positional")
    elif kind == "toaster":
        obj = S.toaster("toaster", x, y, scale)
        sx, sz = 0.24 * scale, 0.17 * scale
        region = (np.array([x + sx / 2 + 0.0175 * scale, y, sz * 0.7]), I,
                  np.array([0.0175, 0.015, 0.0075]) * scale, "geometric")
    elif kind == "pestle":
        obj = S.pestle("pestle", x, y, scale)
        L, hr = 0.14 * scale, 0.024 * scale
        region = (np.array([x + L / 2 + hr * 0.6, y, hr]), I, np.full(3, hr), "geometric")
    else:
        raise ValueError(kind)
    distractors = [S.box("box", -0.22, -0.12, size=(0.07, 0.05, 0.06), yaw=0.4),
                   S.beaker("beaker", 0.24, -0.1, radius=0.03, height=0.08)]
    return S.Scene([obj, *distractors]), region


# -- grounding ------------------------------------------------------------------------
def ground(rgb, depth, intr, T, region, seg, params, stages=None):
    """Success of one target region: {"faithful": bool, "circle": bool, "part": bool, "dist_mm": {...}}.

    "faithful" is the reference pipeline (positional refinement as the official code);
    "circle" the same with the improved positional variant (identical for geometric targets);
    "part" the part-level label's own point (no refinement).
    """
    centre, R, half, mode = region
    t0 = time.perf_counter()
    masks = seg.segment(rgb, depth, intr)
    seg_ms = (time.perf_counter() - t0) * 1e3
    ex = extract_parts(rgb, masks, params, depth=depth, intrinsics=intr, T_world_cam=T)
    ex.stages_ms["segment"] = seg_ms
    out = {"faithful": False, "circle": False, "part": False, "dist_mm": {}, "extraction": ex}
    cands = [l for l in ex.labels if l.position is not None and np.isfinite(l.position).all()]
    if not cands:
        return out
    lab = min(cands, key=lambda l: box_distance(l.position, centre, R, half))      # the oracle's label
    out["part"] = box_distance(lab.position, centre, R, half) <= 0.01
    points = {}
    if mode == "positional":
        for method in ("faithful", "circle"):
            t0 = time.perf_counter()
            points[method] = refine_positional(lab.mask, depth, intr, T, method=method).point
            if stages is not None and method == "faithful":
                stages.setdefault("refine_positional", []).append((time.perf_counter() - t0) * 1e3)
    else:
        t0 = time.perf_counter()
        g = refine_geometric(lab.mask, (lab.u, lab.v), depth=depth, intrinsics=intr, T_world_cam=T)
        if stages is not None:
            stages.setdefault("refine_geometric", []).append((time.perf_counter() - t0) * 1e3)
        ok_cells = [c for c in g.cells if c.position is not None and np.isfinite(c.position).all()]
        best = min(ok_cells, key=lambda c: box_distance(c.position, centre, R, half)).position if ok_cells else None
        points = {"faithful": best, "circle": best}
    for method, point in points.items():
        if point is not None:
            d = box_distance(point, centre, R, half)
            out[method] = d <= 0.01
            out["dist_mm"][method] = d * 1e3
    return out


# -- tracking -------------------------------------------------------------------------
def tracking_sequence(n: int, depth_k: float):
    intr, T = S.workcell_camera(640, 480)
    yaw = np.pi * 0.8
    out_dir = np.array([np.cos(yaw), np.sin(yaw), 0])

    def scene(dx, dy):
        return S.Scene([S.mug("mug", -0.05 + dx, dy, yaw=yaw), S.beaker("b", 0.1, 0.05, radius=0.035),
                        S.box("box", 0.0, -0.12)])

    def truth(dx, dy):
        m = np.array([-0.05 + dx, dy, 0])
        return np.array([m + [0, -0.04, 0.09], m + [0, -0.04, 0.05], m + out_dir * 0.068 + [0, 0, 0.045],
                         [0.1, 0.05 - 0.035, 0.1], [0.0, -0.12, 0.05]])

    traj = [(0.002 * k, 0.001 * k * np.sin(k / 5)) for k in range(n)]
    renders = [scene(*d).render(intr, T, depth_noise=depth_k, rng=np.random.default_rng(k)) for k, d in enumerate(traj)]
    return intr, T, renders, [truth(*d) for d in traj]


def bench_tracker(n: int, depth_k: float) -> dict:
    intr, T, renders, truths = tracking_sequence(n, depth_k)
    uv0, _ = project(truths[0], intr, T)
    tr = LKTracker()
    grays = [cv2.cvtColor(r.rgb, cv2.COLOR_RGB2GRAY) for r in renders]
    tr.reset(grays[0], {str(k): uv for k, uv in enumerate(uv0)}, renders[0].depth, intr, T)
    errs, errs3, times, tracked, errs_moving = [], [], [], 0, []
    for k in range(1, n):
        t0 = time.perf_counter()
        out = tr.update(grays[k], renders[k].depth, intr, T)
        times.append(time.perf_counter() - t0)
        uvt, _ = project(truths[k], intr, T)
        for j, (tp, u, p) in enumerate(zip(out, uvt, truths[k])):
            errs.append(float(np.linalg.norm(tp.uv - u)))
            if j < 3:                                  # the three points on the moving mug
                errs_moving.append(errs[-1])
            errs3.append(float(np.linalg.norm(tp.position - p)))
            tracked += tp.state == TrackState.TRACKED
    # timing: the same sequence twice more with fresh trackers (deterministic: same outputs);
    # each frame's time is the minimum over the passes, which keeps other users' load out
    passes = [times]
    for _ in range(2):
        again = LKTracker()
        again.reset(grays[0], {str(k): uv for k, uv in enumerate(uv0)}, renders[0].depth, intr, T)
        ts = []
        for k in range(1, n):
            t0 = time.perf_counter()
            again.update(grays[k], renders[k].depth, intr, T)
            ts.append(time.perf_counter() - t0)
        passes.append(ts)
    times_min = np.min(np.array(passes), axis=0)
    # textured: a random texture under known sub-pixel shifts
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (680, 840)).astype(np.uint8), (0, 0), 2.0)
    shifts = np.cumsum(np.column_stack([np.full(n, 1.7), 0.8 * np.sin(np.arange(n) / 3)]), 0)
    seq = [cv2.warpAffine(tex, np.float32([[1, 0, sx - 100], [0, 1, sy - 100]]), (640, 480), flags=cv2.INTER_CUBIC)
           for sx, sy in shifts]
    flat = np.ones((480, 640), np.float32)
    pts = {f"p{k}": (100.0 + 100 * k, 150.0 + 40 * k) for k in range(5)}
    tt = LKTracker()
    tt.reset(seq[0], pts, flat, intr)
    errs_t, times_t = [], []
    for k in range(1, n):
        t0 = time.perf_counter()
        out = tt.update(seq[k], flat, intr)
        times_t.append(time.perf_counter() - t0)
        errs_t += [float(np.linalg.norm(tp.uv - (np.array(p) + shifts[k] - shifts[0]))) for tp, p in zip(out, pts.values())]
    return {"tracker_hz": 1.0 / float(np.median(times_min)), "tracker_update_ms_p50": float(np.median(times_min)) * 1e3,
            "tracker_update_ms_p99": common.percentile(times_min * 1e3, 99),
            "tracker_hz_single_pass": 1.0 / float(np.median(times)),
            "load_average_1min": os.getloadavg()[0],
            "tracker_error_px_p50": common.percentile(errs, 50), "tracker_error_px_p90": common.percentile(errs, 90),
            "tracker_error_px_p50_moving": common.percentile(errs_moving, 50),
            "tracker_error_px_p90_moving": common.percentile(errs_moving, 90),
            "tracker_error_3d_mm_p50": common.percentile(np.array(errs3) * 1e3, 50),
            "tracker_tracked_fraction": tracked / max(1, len(errs)),
            "tracker_error_px_p50_textured": common.percentile(errs_t, 50),
            "tracker_hz_textured": 1.0 / float(np.median(times_t)),
            "tracker_frames": n, "tracker_points": 5}


# -- re-grounding ---------------------------------------------------------------------
def bench_reground(trials: int, seg, depth_k: float) -> dict:
    """A tracked object jumps 5-10 cm (seeded direction) while unseen; the point must be found again."""
    from resem3d.perception.reground import make_reference, reground

    intr, T = S.workcell_camera(640, 480)
    ok, errs, errs_px = [], [], []
    for trial in range(trials):
        rng = np.random.default_rng([trial, 7])
        dist, ang = rng.uniform(0.05, 0.10), rng.uniform(0, 2 * np.pi)
        a = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03)])
        b = a + dist * np.array([np.cos(ang), np.sin(ang)])

        def scene(m):
            return S.Scene([S.beaker("beaker", m[0], m[1], radius=0.035, height=0.09, color=(70, 150, 220)),
                            S.box("box", -0.2, -0.12), S.mug("mug", 0.2, 0.08)])

        ra = scene(a).render(intr, T, depth_noise=depth_k, rng=np.random.default_rng(trial))
        rb = scene(b).render(intr, T, depth_noise=depth_k, rng=np.random.default_rng(trial + 100))
        rim = lambda m: np.array([m[0], m[1] - 0.035, 0.09])  # noqa: E731
        uv_a = project(rim(a)[None], intr, T)[0][0]
        ex_a = extract_parts(ra.rgb, seg.segment(ra.rgb, ra.depth, intr))
        win = (slice(int(uv_a[1]) - 3, int(uv_a[1]) + 4), slice(int(uv_a[0]) - 3, int(uv_a[0]) + 4))
        lab = max(ex_a.labels, key=lambda l: (l.mask[win].sum(), -l.area_px))
        ref = make_reference(ra.rgb, lab.mask, uv_a)
        ex_b = extract_parts(rb.rgb, seg.segment(rb.rgb, rb.depth, intr))
        found = reground(ref, rb.rgb, [l.mask for l in ex_b.labels])
        if found is None:
            ok.append(False)
            continue
        from resem3d.vision.geometry import lift
        p = lift([found.uv], rb.depth, intr, T)[0]
        e = float(np.linalg.norm(p - rim(b))) if np.isfinite(p).all() else float("inf")
        e_px = float(np.linalg.norm(found.uv - project(rim(b)[None], intr, T)[0][0]))
        errs.append(e * 1e3)
        errs_px.append(e_px)
        ok.append(e_px <= 5.0)
    return {"reground_success_rate": float(np.mean(ok)), "reground_error_px_p50": common.percentile(errs_px, 50),
            "reground_error_mm_p50": common.percentile(errs, 50), "reground_trials": trials}


# -- positional bias -------------------------------------------------------------------
def positional_bias(cases, depth_k: float) -> dict:
    intr, T = S.workcell_camera(640, 480, eye=(0.0, -0.5, 0.5))
    out: dict = {}
    for x, y, r, h in cases:
        rd = S.Scene([S.beaker("b", x, y, radius=r, height=h)]).render(intr, T, depth_noise=depth_k,
                                                                          rng=np.random.default_rng(1))
        c = np.array([x, y, h])
        for mname, mask in (("inside", rd.part_mask("b/inner")), ("rim_and_inside", rd.part_mask("b/rim", "b/inner")),
                            ("whole_object", rd.object_mask("b"))):
            for method in ("faithful", "circle"):
                res = refine_positional(mask, rd.depth, intr, T, method=method)
                if res.point is not None:
                    out.setdefault(f"{method}/{mname}", []).append((res.point - c) * 1e3)
    return {k: {"mean_xyz_mm": np.mean(v, 0).round(2).tolist(),
                "mean_norm_mm": round(float(np.mean(np.linalg.norm(v, axis=1))), 2), "n": len(v)}
            for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench perception", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="1 seed per case, 20 tracking frames")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/perception.json)")
    parser.add_argument("--source", choices=["auto", "sim", "synthetic"], default="auto",
                        help="frames for the stage timings: the simulator's, or synthetic")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per case (default 1 quick, 3 full)")
    parser.add_argument("--camera", default="front", help="the simulator's workcell camera (front, side)")
    parser.add_argument("--depth-noise", type=float, default=0.01,
                        help="k of the synthetic scenes' depth noise sigma = k z^2 (the simulator's default: 0.01)")
    args = parser.parse_args(argv)
    n_seeds = args.seeds or (1 if args.quick else 3)
    seeds = list(range(n_seeds))
    n_track = 20 if args.quick else 60
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    seg = make_segmenter("embedded")
    params = ExtractionParams()
    depth_k = args.depth_noise
    t_start = time.perf_counter()

    frames, source, sim_error = [], "synthetic", ""
    if args.source in ("auto", "sim"):
        try:
            frames = sim_frames(seeds, args.quick, args.camera)
            source = "simulator"
        except Exception as exc:  # no SAPIEN / no Vulkan here
            sim_error = f"{type(exc).__name__}: {exc}"
            if args.source == "sim":
                raise
    if not frames:
        frames = synthetic_frames(seeds, depth_k)

    stages: dict[str, list[float]] = {}
    extraction_ms, outside, snaps, n_labels = [], 0, [], 0
    sim_ground: dict[str, dict[str, list]] = {"faithful": {}, "circle": {}, "part": {}}
    for name, rgb, depth, intr, T, regions in frames:
        if regions:
            for key, region in regions.items():
                g = ground(rgb, depth, intr, T, region, seg, params, stages)
                ex = g["extraction"]
                for variant in sim_ground:
                    sim_ground[variant].setdefault(key, []).append(g[variant])
        else:
            t0 = time.perf_counter()
            masks = seg.segment(rgb, depth, intr)
            seg_ms = (time.perf_counter() - t0) * 1e3
            ex = extract_parts(rgb, masks, params, depth=depth, intrinsics=intr, T_world_cam=T)
            ex.stages_ms["segment"] = seg_ms
            lab = max(ex.labels[1:] or ex.labels, key=lambda l: -abs(l.area_px - 3000))
            t0 = time.perf_counter()
            refine_geometric(lab.mask, (lab.u, lab.v), depth=depth, intrinsics=intr, T_world_cam=T)
            stages.setdefault("refine_geometric", []).append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            refine_positional(lab.mask, depth, intr, T)
            stages.setdefault("refine_positional", []).append((time.perf_counter() - t0) * 1e3)
        for k, v in ex.stages_ms.items():
            stages.setdefault(k, []).append(v)
        extraction_ms.append(sum(ex.stages_ms[k] for k in ("segment", "filter", "cluster", "prompt", "lift")))
        n_labels += len(ex.labels)
        outside += sum(not l.inside_mask for l in ex.labels)
        snapped = extract_parts(rgb, ex.filtered_masks, ExtractionParams(snap_labels=True, min_ratio=0.0,
                                                                         max_ratio=1.0, contained_num=10**6))
        snaps += [l.snap_px for l in snapped.labels if l.snap_px > 0]

    # scale study (synthetic)
    variants = ("faithful", "circle", "part")
    grounding = {v: {} for v in variants}
    dists: dict[str, list] = {}
    scales = (0.5, 1.0, 1.5)
    intr, T = S.workcell_camera()
    for kind in ("vase", "toaster", "pestle"):
        for v in variants:
            grounding[v][kind] = {}
        for scale in scales:
            res = {v: [] for v in variants}
            for seed in seeds:
                scene, region = scale_scene(kind, scale, seed)
                r = scene.render(intr, T, depth_noise=depth_k, edge_holes=True, rng=np.random.default_rng(seed))
                g = ground(r.rgb, r.depth, intr, T, region, seg, params, stages)
                for v in variants:
                    res[v].append(g[v])
                dists.setdefault(kind, []).append(g["dist_mm"].get("faithful", float("inf")))
            for v in variants:
                grounding[v][kind][str(scale)] = float(np.mean(res[v]))
    sim_scale: dict = {}
    if source == "simulator":
        try:
            sim_scale = sim_scale_study(seeds, scales, seg, params, stages, args.camera)
        except Exception as exc:
            sim_error = f"scale study: {type(exc).__name__}: {exc}"
    grounding_source = {kind: "synthetic" for kind in grounding["faithful"]}
    target_visible: dict = {}
    for kind, per in sim_scale.items():          # simulator frames replace synthetic ones where there is a task
        grounding_source[kind] = f"simulator ({per.pop('task', '?')})"
        for scale, res in per.items():
            for v in variants:
                grounding[v][kind][scale] = float(np.mean(res[v]))
            target_visible.setdefault(kind, {})[scale] = float(np.mean(res["visible"]))
    rate = {v: float(np.mean([x for k in grounding[v].values() for x in k.values()])) for v in variants}

    track = bench_tracker(n_track, depth_k)
    regr = bench_reground(2 if args.quick else 6, seg, depth_k)
    cyl = [(0.0, 0.0, 0.04, 0.10), (0.10, 0.05, 0.03, 0.12), (-0.10, 0.08, 0.05, 0.08)]
    bias = {f"k={k:g}": positional_bias(cyl, k) for k in sorted({0.0, 0.004, depth_k})}

    figures = {
        "frames_source": source,
        "stages_ms": {k: common.percentile(stages.get(k, []), 50) for k in STAGES},
        "extraction_ms_p50": common.percentile(extraction_ms, 50),
        "extraction_frames": len(frames),
        **track,
        **regr,
        "grounding": grounding["faithful"],
        "grounding_success_rate": rate["faithful"],
        "grounding_circle": grounding["circle"],
        "grounding_success_rate_circle": rate["circle"],
        "grounding_part_level": grounding["part"],
        "grounding_success_rate_part_level": rate["part"],
        "grounding_source": grounding_source,
        "grounding_target_visible": target_visible,
        "grounding_distance_mm_p50": {k: common.percentile(v, 50) for k, v in dists.items()},
        "grounding_sim": {v: {k: float(np.mean(x)) for k, x in sim_ground[v].items()} for v in variants},
        "positional_bias_mm": bias,
        "labels_outside_mask_rate": outside / max(1, n_labels),
        "snap_px_mean": float(np.mean(snaps)) if snaps else 0.0,
        "wall_s": time.perf_counter() - t_start,
    }
    if sim_error:
        figures["simulator_unavailable"] = sim_error
    result = common.result("perception", {"quick": args.quick, "camera": args.camera, "seeds": n_seeds, "width": 640, "height": 480,
                                          "segmenter": "embedded", "tracker": "lk", "source": args.source,
                                          "depth_noise_k": depth_k,
                                          "depth_noise": "sigma = k z^2 plus holes at depth edges"}, figures)
    path = common.write(result, args.out)
    rows = [("frames", f"{source} ({len(frames)})")]
    rows += [(f"stage {k} ms p50", v) for k, v in figures["stages_ms"].items() if v is not None]
    rows += [("extraction ms p50", figures["extraction_ms_p50"]), ("tracker Hz (5 pts)", track["tracker_hz"]),
             ("tracker error px p50", track["tracker_error_px_p50"]),
             ("tracker error px p50 (moving mug only)", track["tracker_error_px_p50_moving"]),
             ("tracker error px p50 (textured)", track["tracker_error_px_p50_textured"]),
             ("re-grounding success (5 px)", regr["reground_success_rate"])]
    for variant in variants:
        for kind, per in grounding[variant].items():
            rows.append((f"grounding {variant} {kind}", " ".join(f"{s}:{v:.2f}" for s, v in per.items())))
        rows.append((f"grounding {variant} success rate", rate[variant]))
    for variant, per in figures["grounding_sim"].items():
        for k, v in per.items():
            rows.append((f"grounding sim {variant} {k}", v))
    for noise, per in bias.items():
        for k, v in per.items():
            rows.append((f"positional {noise} {k} mm", f"{v['mean_xyz_mm']} |{v['mean_norm_mm']}|"))
    rows.append(("labels outside their mask", figures["labels_outside_mask_rate"]))
    common.print_table(rows)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
