"""rerun: every service logs into one recording.

The launcher gives every process the same recording id (RESEM3D_RECORDING_ID).
Each process saves ``runs/<recording id>/<service>.rrd``; with RESEM3D_RERUN_URL
set (``resem3d up --viewer``, ``resem3d demo --serve``) it also streams to that
gRPC server, so the files are kept while the viewer shows the live data (never
``rr.spawn()``: without a display it hangs and drops data). Open the saved
files together with ``rerun runs/<id>/*.rrd``.

Rerun is initialised once per process (`init` returns the same stream when
called again): two streams writing one file corrupt it.

Timelines. Everything is logged on ``episode`` (the simulator's episode
number, +1 at each reset), ``sim_time`` (the episode's simulated time, 0 at the
reset) and ``run_time`` (simulated time over the whole run: earlier episodes'
durations plus sim_time, so successive tasks follow each other instead of
overlapping). `EPISODES` learns the episodes from ``resem3d/sim/episode``
(`follow_episodes`); `set_time` picks the episode a message belongs to from its
wall time, so a message from before a reset is not put into the next episode.
"""

from __future__ import annotations

import bisect
import os
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import rerun as rr

APPLICATION_ID = "resem3d"
FLUSH_TICK_S = 1.0                       # the SDK's batching tick (RERUN_FLUSH_TICK_SECS overrides it)

_lock = threading.Lock()
_stream: rr.RecordingStream | None = None
_service: str | None = None


def recording_id() -> str:
    rid = os.environ.get("RESEM3D_RECORDING_ID")
    if not rid:
        rid = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
        os.environ["RESEM3D_RECORDING_ID"] = rid
    return rid


def runs_dir() -> Path:
    return Path(os.environ.get("RESEM3D_RUNS_DIR", "runs"))


def enabled_by_env() -> bool:
    return os.environ.get("RESEM3D_RERUN", "1") not in ("0", "false", "off")


def open_stream(name: str, *, url: str | None = None, folder: Path | None = None,
                blueprint=None) -> rr.RecordingStream:
    """A new stream into the shared recording: saved to ``folder/<name>.rrd`` and, with
    `url`, streamed there too. Call `init` in a service; this is for tools and tests."""
    # chunks of about a second: at rerun's default tick a 5 Hz entity makes a chunk of 1-2 rows, and a
    # demo's files hold thousands of tiny chunks that the (web) viewer ingests slowly
    batcher = None if os.environ.get("RERUN_FLUSH_TICK_SECS") else rr.ChunkBatcherConfig(flush_tick=FLUSH_TICK_S)
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(), batcher_config=batcher)
    sinks = []
    if url:
        sinks.append(rr.GrpcSink(url))
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(folder / f"{name}.rrd")))
    if sinks:
        stream.set_sinks(*sinks, default_blueprint=blueprint)
    return stream


def init(service: str, *, enabled: bool | None = None) -> rr.RecordingStream | None:
    """Start logging this process into the shared recording; returns the stream.

    Once per process: a second call returns the first call's stream.
    RESEM3D_RERUN=0 turns rerun off (tests); the default is on.
    """
    global _stream, _service
    if enabled is None:
        enabled = enabled_by_env()
    if not enabled:
        return None
    with _lock:
        if _stream is not None:
            return _stream
        stream = open_stream(service, url=os.environ.get("RESEM3D_RERUN_URL") or None,
                             folder=runs_dir() / recording_id())
        rr.set_global_data_recording(stream)
        _stream, _service = stream, service
        return stream


def stream() -> rr.RecordingStream | None:
    """This process's stream (None before `init`, or with rerun off)."""
    return _stream


def shutdown() -> None:
    """Flush and forget this process's stream (the next `init` makes a new one)."""
    global _stream, _service
    with _lock:
        if _stream is not None:
            try:
                _stream.flush(timeout_sec=1.5)   # a viewer that went away must not hold the exit
            except Exception:
                pass
            finally:
                _stream.disconnect()
        _stream, _service = None, None


# ---------------------------------------------------------------------------
# Timelines
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeInfo:
    episode: int
    start_wall_ns: int
    run_time_offset: float = 0.0
    task: str = ""


class Episodes:
    """The simulator's episodes as they were announced (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._list: list[EpisodeInfo] = [EpisodeInfo(0, 0, 0.0)]
        self._listeners: list = []

    def update(self, info: EpisodeInfo, *, replace: bool = True) -> bool:
        """Record an episode (an announced one replaces what was known of it, unless not
        `replace`); True when it is new (listeners are called then)."""
        with self._lock:
            old = next((e for e in self._list if e.episode == info.episode), None)
            placeholder = old is not None and old.start_wall_ns == 0
            if old is not None and (old == info or not (replace or placeholder)):
                return False
            self._list = sorted([e for e in self._list if e.episode != info.episode] + [info],
                                key=lambda e: (e.start_wall_ns, e.episode))
            listeners = list(self._listeners)
            if old is not None and not placeholder:
                return False
        for fn in listeners:
            try:
                fn(info)
            except Exception:  # a listener must not stop the others
                pass
        return True

    def on_new(self, fn) -> None:
        with self._lock:
            self._listeners.append(fn)

    @property
    def current(self) -> EpisodeInfo:
        with self._lock:
            return self._list[-1]

    def at(self, wall_ns: int) -> EpisodeInfo:
        """The episode that was running at `wall_ns` (the current one for 0)."""
        with self._lock:
            if not wall_ns:
                return self._list[-1]
            starts = [e.start_wall_ns for e in self._list]
            i = bisect.bisect_right(starts, wall_ns) - 1
            return self._list[max(i, 0)]


EPISODES = Episodes()


def follow_episodes(bus, episodes: Episodes = EPISODES):
    """Keep `episodes` up to date from the simulator's ``resem3d/sim/episode``."""
    from resem3d.proto import episode_pb2, keys

    def on_episode(m: episode_pb2.Episode) -> None:
        episodes.update(EpisodeInfo(int(m.episode), int(m.start_wall_ns), float(m.run_time_offset), m.task))

    return bus.subscribe(keys.SIM_EPISODE, episode_pb2.Episode, on_episode)


def set_time(rec: rr.RecordingStream | None, sim_time: float, wall_ns: int = 0,
             episodes: Episodes = EPISODES) -> EpisodeInfo | None:
    """Put this thread's next logs to `rec` at `sim_time` of the episode running at
    `wall_ns` (a message's header.wall_time_ns; 0 = the current episode)."""
    if rec is None:
        return None
    ep = episodes.at(wall_ns)
    rec.set_time("episode", sequence=ep.episode)
    rec.set_time("sim_time", duration=float(sim_time))
    rec.set_time("run_time", duration=ep.run_time_offset + float(sim_time))
    return ep


class RateLimit:
    """`ready(key)` is True at most `hz` times a second per key (wall clock)."""

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz if hz > 0 else float("inf")
        self._last: dict[str, float] = {}

    def ready(self, key: str = "", now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        if now - self._last.get(key, -1e18) >= self.period:
            self._last[key] = now
            return True
        return False


# ---------------------------------------------------------------------------
# The viewer and the blueprint
# ---------------------------------------------------------------------------
def viewer_url(web_port: int, grpc_url: str, host: str = "127.0.0.1") -> str:
    """The web viewer's address that opens on the stream (``?url=`` the gRPC proxy)."""
    from urllib.parse import quote

    return f"http://{host}:{web_port}/?url={quote(grpc_url, safe='')}"


def blueprint(cameras: tuple[str, ...] = ("front",)):
    """The layout: the 3D scene; the cameras and prompts; scalars; the task log and documents."""
    import rerun.blueprint as rrb

    cams = [rrb.Spatial2DView(origin=f"world/camera/{c}", name=f"camera {c}",
                              contents=[f"world/camera/{c}/rgb", f"world/camera/{c}/tracked/**",
                                        f"world/camera/{c}/constraints/**"])
            for c in cameras]
    depth = [rrb.Spatial2DView(origin=f"world/camera/{c}", name=f"{c} depth / segmentation",
                               contents=[f"world/camera/{c}/depth", f"world/camera/{c}/segmentation"])
             for c in cameras]
    prompts = rrb.Tabs(
        rrb.Spatial2DView(origin="perception/extract", name="part prompt",
                          contents=["perception/extract/prompt"]),
        rrb.Spatial2DView(origin="perception/refine", name="grid prompt", contents=["perception/refine/grid"]),
        rrb.Spatial2DView(origin="perception/extract", name="part masks", contents=["perception/extract/labels"]),
        name="prompts")
    scalars = rrb.Tabs(
        rrb.TimeSeriesView(origin="controller/cost", name="MPPI costs"),
        rrb.TimeSeriesView(origin="controller/error", name="goal errors"),
        rrb.TimeSeriesView(origin="controller/velocity", name="commanded velocity"),
        rrb.TimeSeriesView(origin="simulator/check", name="success check"),
        name="scalars")
    docs = rrb.Tabs(
        rrb.TextLogView(origin="/", name="task log"),
        rrb.TextDocumentView(origin="reasoner/plan", name="plan"),
        rrb.TextDocumentView(origin="reasoner/program", name="programs"),
        name="log")
    return rrb.Blueprint(
        rrb.Horizontal(
            # depth and segmentation stay out of the 3D view: a depth image under a pinhole is drawn as a
            # point cloud there (307 k points at 640x480), which a software rasteriser cannot keep up with
            rrb.Vertical(rrb.Spatial3DView(origin="world", name="3D scene",
                                           # the workcell from the front right, above the table (z up)
                                           eye_controls=rrb.EyeControls3D(position=[1.45, -0.95, 0.95],
                                                                          look_target=[0.35, 0.0, 0.1],
                                                                          eye_up=[0.0, 0.0, 1.0]),
                                           contents=["+ $origin/**",
                                                     *(f"- /world/camera/{c}/{kind}" for c in cameras
                                                       for kind in ("depth", "segmentation"))]),
                         docs, row_shares=[3, 2]),
            rrb.Vertical(rrb.Horizontal(*cams, prompts), rrb.Horizontal(*depth, scalars), row_shares=[1, 1]),
            column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="run_time", state="collapsed"))
