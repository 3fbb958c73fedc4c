"""rerun: every service logs into one recording.

The launcher gives every process the same recording id (RESEM3D_RECORDING_ID).
With RESEM3D_RERUN_URL set (``resem3d up --viewer``) a service streams to that
gRPC server; otherwise it saves ``runs/<recording id>/<service>.rrd`` (never
``rr.spawn()``: without a display it hangs and drops data). Open the saved
files together with ``rerun runs/<id>/*.rrd``.
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import rerun as rr

APPLICATION_ID = "resem3d"


def recording_id() -> str:
    rid = os.environ.get("RESEM3D_RECORDING_ID")
    if not rid:
        rid = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
        os.environ["RESEM3D_RECORDING_ID"] = rid
    return rid


def runs_dir() -> Path:
    return Path(os.environ.get("RESEM3D_RUNS_DIR", "runs"))


def init(service: str, *, enabled: bool | None = None) -> rr.RecordingStream | None:
    """Start logging this process into the shared recording; returns the stream.

    RESEM3D_RERUN=0 turns rerun off (tests); the default is on.
    """
    if enabled is None:
        enabled = os.environ.get("RESEM3D_RERUN", "1") not in ("0", "false", "off")
    if not enabled:
        return None
    rid = recording_id()
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=rid)
    url = os.environ.get("RESEM3D_RERUN_URL")
    if url:
        stream.connect_grpc(url)
    else:
        folder = runs_dir() / rid
        folder.mkdir(parents=True, exist_ok=True)
        stream.save(str(folder / f"{service}.rrd"))
    rr.set_global_data_recording(stream)
    return stream
