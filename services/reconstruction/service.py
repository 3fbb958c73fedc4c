"""The reconstruction service: REST3D as an HTTP job API (the shared `resem3d.jobs` machinery).

    resem3d run reconstruction [--host 127.0.0.1] [--port 8101]
    curl -F rgb=@frame.png -F depth=@frame_depth.png -F intrinsics=@frame_intrinsics.json \\
         -F 'options={"method": "full"}' http://127.0.0.1:8101/v1/jobs

A submission is checked whole before it is queued (`inputs.py`: readable
images of one size, intrinsics, known options); a job runs `pipeline.reconstruct`
in its own process and leaves ``scene.json``, ``scene.glb``, ``urdf/``,
``meshes/`` and a rerun recording as artifacts. Progress goes out on
``resem3d/jobs/reconstruction/<id>`` (stage, progress, CEM energy).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from resem3d.jobs.api import BadRequest, Submission
from resem3d.jobs.service import JobService, JobServiceConfig

from . import inputs as inp


@dataclass(kw_only=True)
class ReconstructionConfig(JobServiceConfig):
    port: int = 8101
    data_dir: Path = Path("data/reconstruction")


class ReconstructionService(JobService):
    name = "reconstruction"
    Config = ReconstructionConfig
    handler = "resem3d.reconstruction.jobs:run_job"
    description = ("REST3D: a physically stable 3D scene (meshes and 6-DoF poses) from one RGB-D image. "
                   "POST /v1/jobs as multipart: rgb (PNG/JPEG), depth (16-bit PNG in mm or .npy metres), "
                   "intrinsics (JSON fx, fy, cx, cy [, width, height, camera_pose]), labels (optional), "
                   "options (JSON of ReconOptions).")

    submit_body = {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["rgb", "intrinsics"],
        "properties": {
            "rgb": {"type": "string", "format": "binary", "description": "PNG or JPEG"},
            "depth": {"type": "string", "format": "binary", "description": "16-bit PNG in mm or .npy in metres"},
            "intrinsics": {"type": "string", "format": "binary",
                           "description": "JSON: fx, fy, cx, cy [, width, height, camera_pose]"},
            "labels": {"type": "string", "format": "binary", "description": "optional instance label PNG/.npy"},
            "options": {"type": "string", "description": "JSON object of ReconOptions"}}}}}}

    async def parse_submission(self, request) -> Submission:
        return await parse_reconstruction(request)


async def parse_reconstruction(request) -> Submission:
    from resem3d.reconstruction.pipeline import ReconOptions

    content_type = request.headers.get("content-type", "")
    if not content_type.startswith("multipart/form-data"):
        raise BadRequest("send the job as multipart/form-data with the fields rgb, depth, intrinsics, options",
                         status=415)
    form = await request.form()
    unknown = sorted(set(form.keys()) - set(inp.FIELDS))
    if unknown:
        raise BadRequest(f"unknown field(s) {unknown}; known: {', '.join(inp.FIELDS)}")
    raw: dict[str, bytes] = {}
    for name in inp.FIELDS:
        if name in form:
            value = form[name]
            raw[name] = await value.read() if hasattr(value, "read") else str(value).encode()
    for required in ("rgb", "intrinsics"):
        if required not in raw:
            raise BadRequest(f"the field {required!r} is missing")
    rgb = inp.decode_rgb(raw["rgb"])
    depth = inp.decode_depth(raw["depth"]) if "depth" in raw else None
    labels = inp.decode_labels(raw["labels"]) if "labels" in raw else None
    intrinsics = inp.parse_intrinsics(raw["intrinsics"])
    inp.check_frame(rgb, depth, intrinsics, labels)
    options = ReconOptions.from_dict(inp.parse_options(raw.get("options")))
    check_options_fit(options, depth=depth, labels=labels)
    files = {k: v for k, v in raw.items() if k != "options"}
    names = inp.stored_names(files)
    return Submission(params={"options": options_dict(options), "inputs": names,
                              "size": [int(rgb.shape[1]), int(rgb.shape[0])]},
                      files={names[k]: v for k, v in files.items()})


def options_dict(options) -> dict:
    import dataclasses

    return {f.name: getattr(options, f.name) for f in dataclasses.fields(options) if f.init}


def check_options_fit(options, *, depth, labels) -> None:
    """Options that cannot work with these inputs are refused now, not after the job is queued."""
    if getattr(options, "segmenter", None) == "ground_truth" and labels is None:
        raise BadRequest("segmenter 'ground_truth' needs a labels image (the field 'labels')")
    if depth is None and getattr(options, "depth_backend", "sensor") == "sensor":
        raise BadRequest("no depth was given: send the field 'depth', or choose a depth_backend for "
                         "RGB-only input (options.depth_backend)")
