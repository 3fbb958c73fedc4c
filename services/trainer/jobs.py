"""The trainer's jobs, as the worker runs them in their own process (see `resem3d.jobs.worker`)."""

from __future__ import annotations

import math
from pathlib import Path

from resem3d.jobs.worker import job_dir


def run_job(params: dict, ctx) -> dict:
    if ctx.job.kind == "evaluate":
        return run_evaluate(params, ctx)
    from .train import TrainParams, train

    stream = ctx.rerun()

    def progress(stage: str, fraction: float | None = None, **data) -> None:
        ctx.progress(stage, fraction, **data)
        if stream is not None and "epoch" in data:
            import rerun as rr

            stream.set_time("epoch", sequence=int(data["epoch"]))
            for key, value in data.items():
                if key != "epoch" and isinstance(value, (int, float)) and math.isfinite(value):
                    stream.log(f"trainer/{ctx.id[:8]}/{key}", rr.Scalars(float(value)))

    params = dict(params)
    if not params.get("cache_dir"):  # synthetic sets and text features stay in the service's data folder
        params["cache_dir"] = str(ctx.folder.parent.parent / "cache")
    # A re-run after a crash resumes from artifacts/checkpoints/last.pt.
    return train(TrainParams.from_dict(params), ctx.artifacts, progress=progress, resume=True)


def run_evaluate(params: dict, ctx) -> dict:
    from .train import evaluate

    data_dir = ctx.folder.parent.parent
    folder = job_dir(data_dir, params["checkpoint"]) / "artifacts" / "checkpoints"
    path = next((folder / n for n in ("best.pt", "last.pt") if (folder / n).is_file()), None)
    if path is None:
        raise ValueError(f"training job {params['checkpoint']} left no checkpoint")
    ctx.progress("evaluate", 0.0)
    return evaluate(Path(path), params.get("dataset", "synthetic"), params.get("split", "test"))
