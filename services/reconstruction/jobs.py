"""The reconstruction job, as the worker runs it in its own process (see `resem3d.jobs.worker`)."""

from __future__ import annotations

import numpy as np

from . import inputs as inp


def run_job(params: dict, ctx) -> dict:
    from .lifting import ReconInputs
    from .pipeline import ReconOptions, reconstruct
    from .viz import log_scene

    rgb, depth, intrinsics, labels = inp.load_folder(ctx.inputs, params["inputs"])
    pose = np.asarray(intrinsics["camera_pose"]) if "camera_pose" in intrinsics else None
    frame = ReconInputs(rgb=rgb, depth=depth, intrinsics={k: intrinsics[k] for k in ("fx", "fy", "cx", "cy")},
                        pose=pose, labels=labels).validate()
    options = ReconOptions.from_dict(params.get("options", {}))
    stream = ctx.rerun()
    step = 0

    def progress(stage: str, fraction: float | None = None, **data) -> None:
        nonlocal step
        ctx.progress(stage, fraction, **data)
        if stream is not None and "energy" in data and np.isfinite(data["energy"]):
            import rerun as rr

            step += 1
            stream.set_time("cem_iteration", sequence=step)
            stream.log(f"reconstruction/{ctx.id[:8]}/energy/{stage}", rr.Scalars(float(data["energy"])))

    ctx.progress("starting", 0.0)
    result = reconstruct(frame, options, ctx.artifacts, progress=progress)
    if stream is not None:
        log_scene(stream, result)
    return result_summary(result, ctx.artifacts)


def result_summary(result, folder) -> dict:
    """What GET /v1/jobs/{id} shows as the result: the objects' poses, the metrics, the artifacts."""
    objects = []
    for obj in result.objects:
        pose = np.asarray(obj.pose, float)
        objects.append({"name": obj.name, "position": pose[:3, 3].round(5).tolist()})
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    return {"objects": objects, "metrics": result.metrics, "artifacts": files}  # the store nulls NaNs
