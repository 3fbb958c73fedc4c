"""rerun logging of a reconstruction (rerun-sdk 0.41; never calls rr.init).

`log_scene(stream, result, prefix="reconstruction")` logs, into `stream` (a
RecordingStream) or, with None, the process's global recording (a no-op when none was
started, e.g. RESEM3D_RERUN=0):
- `<prefix>/before/<obj>` and `<prefix>/after/<obj>`: each object's mesh as rr.Mesh3D in
  scene coordinates (z up) at its canonicalised (pre-CEM) and final pose, static;
- `<prefix>/energy/<stage>`: the best energy after every CEM iteration as rr.Scalars on
  the sequence timeline `cem_iteration` (local groups and the joint stage one after
  another, so the timeline counts every iteration of the run).
"""

from __future__ import annotations

import numpy as np
import rerun as rr


def _colour(k: int) -> np.ndarray:
    rng = np.random.default_rng(k + 7)
    return np.r_[rng.integers(60, 230, 3), 255].astype(np.uint8)


def log_scene(stream: rr.RecordingStream | None, result, prefix: str = "reconstruction") -> None:
    def log(path, entity, static=False):
        if stream is None:
            rr.log(path, entity, static=static)
        else:
            stream.log(path, entity, static=static)

    log(prefix, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for k, ob in enumerate(result.objects):
        v = np.asarray(ob.mesh.vertices, float)
        f = np.asarray(ob.mesh.faces, np.uint32)
        col = np.tile(_colour(k), (len(v), 1))
        for which, poses in (("before", result.before), ("after", result.after)):
            T = np.asarray(poses[ob.name], float)
            log(f"{prefix}/{which}/{ob.name}",
                rr.Mesh3D(vertex_positions=v @ T[:3, :3].T + T[:3, 3], triangle_indices=f, vertex_colors=col),
                static=True)
    for i, h in enumerate(result.energy_history):
        if stream is None:
            rr.set_time("cem_iteration", sequence=i)
        else:
            stream.set_time("cem_iteration", sequence=i)
        log(f"{prefix}/energy/{h['stage']}", rr.Scalars(float(h["energy"])))
