"""Job handlers for the job machinery's tests (imported by the spawned job processes)."""

from __future__ import annotations

import os
import time


def echo(params: dict, ctx) -> dict:
    for i in range(3):
        ctx.progress("step", (i + 1) / 3, value=float(i))
    (ctx.artifacts / "out.txt").write_text(str(params.get("text", "")))
    (ctx.artifacts / "sub").mkdir(exist_ok=True)
    (ctx.artifacts / "sub" / "inner.txt").write_text("inner")
    inputs = sorted(p.name for p in ctx.inputs.iterdir()) if ctx.inputs.is_dir() else []
    return {"echo": params, "inputs": inputs, "attempt": ctx.job.attempts}


def slow(params: dict, ctx) -> dict:
    """Runs for params['seconds'], reporting progress; a marker file counts its starts."""
    marker = ctx.folder / "starts"
    marker.write_text(str(int(marker.read_text()) + 1 if marker.exists() else 1))
    seconds = float(params.get("seconds", 5))
    start = time.monotonic()
    while (done := time.monotonic() - start) < seconds:
        ctx.progress("working", done / seconds, elapsed=done)
        time.sleep(0.05)
    return {"starts": int(marker.read_text())}


def bad(params: dict, ctx) -> dict:
    raise ValueError("the input has no depth")


def crash(params: dict, ctx) -> dict:
    ctx.progress("about to crash", 0.5)
    os._exit(3)


def ignores_cancel(params: dict, ctx) -> dict:
    time.sleep(60)
    return {}


def niceness(params: dict, ctx) -> dict:
    import multiprocessing as mp
    import os

    with mp.get_context("spawn").Pool(1) as pool:       # as the reconstruction's CEM pool starts
        pool_policy = pool.apply(os.sched_getscheduler, (0,))
    return {"nice": os.nice(0), "parent_nice": params["parent_nice"], "policy": os.sched_getscheduler(0),
            "pool_policy": pool_policy}
