"""`resem3d bench train`: supervised vs semi-supervised 3DResT on the synthetic referring-expression set.

Runs, with the same model, steps, labelled batch size and seed (so the same labelled subset),
`supervised` and `semi` at each label fraction (`--fractions`, default 0.01 and 0.1), and the
ablations `semi-no-tscs` (TSCS off) and `semi-no-qdw` (QDW off: every pseudo-label weighs 1) at
0.01. Each run trains with `resem3d.trainer.train.train` (its defaults unless overridden here),
keeps the checkpoint with the best validation mIoU (on `val_max_expressions` validation
expressions) and reports it on the synthetic test split (`--test-expressions`, default a fixed
seeded subset of 400 of its expressions, the same for every run; every point of each scene): mIoU, Acc@0.25, Acc@0.5 (strict >),
overall / unique / multiple, **in percent** (as the paper reports them). `delta_miou` = semi −
supervised mIoU at 0.01 (percentage points; the paper: +8.34 on ScanRefer at 1 %).

The burn-in epochs of a semi-supervised run are the supervised run's first epochs (the same
steps, data and seed), so they are computed once: the semi-supervised runs start from the
supervised run's `burn_in.pt` (`TrainParams.burn_in_from`); their step counts still include them.

With `--jobs N` up to N runs of a phase (first the supervised runs, then the others) train at
once in their own processes (`--threads` torch threads each). With `--overlap` (and jobs >= the
number of runs) all runs start at once and each semi-supervised run waits for its supervised run's
`burn_in.pt` (written at the end of the burn-in, after `burn_in_best.pt`), so the semi-supervised
runs train while the supervised run finishes its epochs after the burn-in; the results are the same
as without it (the same checkpoint is continued), only the wall time differs.

Also written: `wall_s` (the whole benchmark), `jobs`, each run's wall time and
per-epoch history, the machine's load average before and after (the machine is shared), and a PNG
of the training curves (validation mIoU and loss per epoch) beside the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from resem3d.bench import common

METHODS = ("supervised", "semi", "semi-no-tscs", "semi-no-qdw")
ABLATIONS = ("semi-no-tscs", "semi-no-qdw")


def run_params(method: str, fraction: float, base: dict) -> dict:
    d = dict(base, label_fraction=fraction)
    if method == "supervised":
        d["method"] = "supervised"
    else:
        d["method"] = "semi"
        if method == "semi-no-tscs":
            d["tscs"] = False
        elif method == "semi-no-qdw":
            d["qdw"] = False
    return d


def _pct(rep: dict) -> dict:
    return {k: (None if rep[k] is None else round(100.0 * rep[k], 2)) for k in ("miou", "acc25", "acc50")} | {
        "n": rep["n"]}


def plan(methods: list[str], fractions: list[float]) -> list[tuple[float, str]]:
    out = []
    for f in fractions:
        for m in methods:
            if m in ABLATIONS and abs(f - 0.01) > 1e-12:
                continue
            out.append((f, m))
    return out


def _run_one(job: tuple) -> tuple[str, dict]:
    """One training run (also in a worker process): its test figures in percent, history and wall time.

    A job may carry a fourth element, (burn-in path, supervised run's folder): the run first waits
    until that burn-in exists (or fails when the supervised run ended without writing it).
    """
    from resem3d.trainer.train import TrainParams, train

    key, d, out = job[:3]
    if len(job) > 3:
        burn_in, sup_dir = Path(job[3][0]), Path(job[3][1])
        while not burn_in.is_file():
            if (sup_dir / "metrics.json").is_file():
                raise RuntimeError(f"{key}: the supervised run ended without writing {burn_in}")
            time.sleep(2.0)
        d = dict(d, burn_in_from=str(burn_in))
    print(f"[bench train] {key} ...", flush=True)
    t_run = time.perf_counter()
    r = train(TrainParams.from_dict(d), Path(out), resume=False)
    wall = time.perf_counter() - t_run
    summary = {"test": {k: _pct(v) for k, v in r["test"].items()}, "best_epoch": r["best_epoch"],
               "val_best_miou": round(100 * r["val_best_miou"], 2), "promoted": r["promoted"],
               "labelled_expressions": r["labelled_expressions"], "wall_s": round(wall, 1),
               "burn_in_from_supervised": bool(d.get("burn_in_from")), "history": r["history"]}
    print(f"[bench train] {key}: test {summary['test']['overall']} in {wall:.0f} s", flush=True)
    return key, summary


def plot(runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for key, r in runs.items():
        h = r["history"]
        ep = [e["epoch"] + 1 for e in h if e.get("miou") is not None]
        axes[0].plot(ep, [100 * e["miou"] for e in h if e.get("miou") is not None], marker="o", ms=3, label=key)
        axes[1].plot([e["epoch"] + 1 for e in h], [e["loss"] for e in h], label=key)
    axes[0].set(xlabel="epoch", ylabel="validation mIoU (%)", title="validation mIoU (student)")
    axes[1].set(xlabel="epoch", ylabel="training loss (L_s + λ_u·L_u)", title="training loss")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a small set and few steps (a smoke run)")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/train.json)")
    parser.add_argument("--fractions", default="0.01,0.1", help="label fractions, comma-separated")
    parser.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {METHODS}")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--iters-per-epoch", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs at once (processes); the semi-supervised runs are independent of each other")
    parser.add_argument("--overlap", action="store_true",
                        help="start the semi-supervised runs with the supervised ones; each waits for its burn-in")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--test-expressions", type=int, default=400,
                        help="a fixed seeded subset of the test split, the same for every run (0 = all)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="any other TrainParams field, for every run")
    parser.add_argument("--work-dir", default=None, help="run folders (default: the trainer cache's bench/)")
    args = parser.parse_args(argv)

    from resem3d.config import parse_overrides
    from resem3d.trainer.train import TrainParams

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        parser.error(f"unknown methods {bad}; known: {list(METHODS)}")
    fractions = [float(f) for f in args.fractions.split(",") if f.strip()]
    base: dict = {"seed": args.seed, "threads": args.threads, "test_max_expressions": args.test_expressions}
    if args.quick:
        base.update(synthetic_scenes=40, epochs=4, iters_per_epoch=4, burn_in_epochs=1, tscs_every=1,
                    val_max_expressions=32, tscs_pool=32)
    if args.epochs is not None:
        base["epochs"] = args.epochs
    if args.iters_per_epoch is not None:
        base["iters_per_epoch"] = args.iters_per_epoch
    base.update(parse_overrides(args.set))
    TrainParams.from_dict(run_params("semi", fractions[0] if fractions else 0.01, base))  # fail early
    out_json = Path(args.out) if args.out else common.RESULTS_DIR / "train.json"
    work = Path(args.work_dir) if args.work_dir else TrainParams.from_dict(base).cache_root() / "bench"

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    todo = plan(methods, fractions)
    # Phase 1: the supervised runs (they write the burn-in the others continue); phase 2: the rest.
    phases = [[(f, m) for f, m in todo if m == "supervised"], [(f, m) for f, m in todo if m != "supervised"]]
    runs: dict[str, dict] = {}
    if args.overlap and "supervised" in methods and args.jobs >= len(todo) > 1:
        import multiprocessing as mp

        jobs = []
        for fraction, method in todo:
            d = run_params(method, fraction, base)
            key = f"{method}@{fraction:g}"
            job = (key, d, str(work / key.replace("@", "_")))
            if method != "supervised" and d.get("burn_in_epochs", TrainParams.burn_in_epochs) > 0:
                sup_dir = work / f"supervised_{fraction:g}"
                shared = sup_dir / "checkpoints" / "burn_in.pt"
                for stale in (sup_dir / "metrics.json", shared, shared.with_name("burn_in_best.pt")):
                    stale.unlink(missing_ok=True)  # another run's files must not be taken for this one's
                job = job + ((str(shared), str(sup_dir)),)
            jobs.append(job)
        with mp.get_context("spawn").Pool(len(jobs)) as pool:
            done = pool.map(_run_one, jobs, chunksize=1)
        runs.update(dict(done))
        phases = []
    for phase in phases:
        jobs = []
        for fraction, method in phase:
            d = run_params(method, fraction, base)
            shared = work / f"supervised_{fraction:g}" / "checkpoints" / "burn_in.pt"
            if method != "supervised" and "supervised" in methods and shared.is_file():
                d["burn_in_from"] = str(shared)  # the burn-in is the supervised run's first epochs
            TrainParams.from_dict(d)
            key = f"{method}@{fraction:g}"
            jobs.append((key, d, str(work / key.replace("@", "_"))))
        if args.jobs > 1 and len(jobs) > 1:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(min(args.jobs, len(jobs))) as pool:
                done = pool.map(_run_one, jobs)
        else:
            done = [_run_one(j) for j in jobs]
        for key, r in done:
            runs[key] = r
    wall_s = time.perf_counter() - t0
    table: dict[str, dict] = {}
    for key, r in runs.items():
        method, fraction = key.split("@")
        table.setdefault(method, {})[fraction] = r["test"]["overall"]

    def miou(method, f="0.01"):
        return table.get(method, {}).get(f, {}).get("miou")

    figures = {
        "units": "percent",
        "supervised": table.get("supervised", {}),
        "semi": table.get("semi", {}),
        "ablations": {m: table[m] for m in ABLATIONS if m in table},
        "delta_miou": (round(miou("semi") - miou("supervised"), 2)
                       if miou("semi") is not None and miou("supervised") is not None else None),
        "delta_miou_0.1": (round(miou("semi", "0.1") - miou("supervised", "0.1"), 2)
                           if miou("semi", "0.1") is not None and miou("supervised", "0.1") is not None else None),
        "tscs_gain": (round(miou("semi") - miou("semi-no-tscs"), 2)
                      if miou("semi") is not None and miou("semi-no-tscs") is not None else None),
        "qdw_gain": (round(miou("semi") - miou("semi-no-qdw"), 2)
                     if miou("semi") is not None and miou("semi-no-qdw") is not None else None),
        "wall_s": round(wall_s, 1),
        "jobs": args.jobs,
        "load_avg_before": [round(v, 2) for v in load_before],
        "load_avg_after": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        "runs": runs,
    }
    import torch

    shown = dict(base)
    params_out = {"fractions": fractions, "methods": methods, "quick": args.quick, "torch": torch.__version__,
                  "train_params": TrainParams.from_dict(run_params("semi", 0.01, shown)).to_dict()}
    result = common.result("train", params_out, figures)
    path = common.write(result, args.out)
    png = path.with_suffix(".png")
    plot(runs, png)
    rows = [(f"{m} @ {f}", json.dumps(v)) for m, d in table.items() for f, v in d.items()]
    rows += [("delta_miou", figures["delta_miou"]), ("wall_s", figures["wall_s"]), ("json", str(path)),
             ("png", str(png))]
    common.print_table(rows)
    return 0
