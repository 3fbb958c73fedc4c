"""The perception service: a thin bus adapter over the pure core.

| key (resem3d.proto.keys) | message | direction |
|---|---|---|
| rgbd(<robot>, <camera>) | RgbdFrame | in: the latest frame is kept |
| ground_truth(<robot>, <camera>) | GroundTruth (sim.proto) | in, only with segmenter = "ground_truth" |
| perception("extract") | ExtractRequest -> ExtractReply | queryable: numbered prompt, labels, 3-D points |
| perception("refine") | RefineRequest -> RefineReply | queryable: label grid / refined 3-D points |
| perception("track") | TrackRequest -> TrackReply | queryable: start, replace or stop tracking |
| constraints(<robot>, <task>) | ConstraintSet | out, at rate_hz while tracking |
| joint_state(<robot>) | JointState | in, with `robot_mask`: where the arm is in each frame |

Extraction and refinement run on the latest frame (refinement on the frame and
masks of the extraction it names; the last `keep_extractions` are kept). Bad
input — a frame of the wrong size or a malformed one, no masks, no valid depth,
an unknown label — is answered with ok = false and an error that says what was
wrong; the service keeps running. Intermediates (prompt, grid, tracked points)
are logged to rerun unless RESEM3D_RERUN=0.

Tracked positions keep their offset from the surface: when tracking starts, each
point's given 3-D position minus the surface point lifted at its pixel is kept,
and every report is the re-lifted surface point plus that offset. A point on a
surface has a near-zero offset; a point in free space (the centre of an opening,
whose pixel sees the inner wall or the floor) stays at its height instead of
falling onto what its pixel sees (measured: the pen holder's opening reported
2.7 cm low and 2.5 cm off before). Exact for translations of the object, which is
what a disturbance does.

The arm (`robot_mask`, on): each tracked frame gets the arm's depth in the image
(`robot_mask.RobotSilhouette`, the robot's URDF at the joint state nearest the
frame's sim time, within `robot_mask_max_age_s`; the robot's base at
`base_position` / `base_orientation`, [] = the workcell's mounting, as the
controller's), and the tracker holds the points the arm hides rather than let
them ride on it. A frame with no recent joint state is tracked without it
(counted: `frames_without_joint_state`).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np

from resem3d import config as cfg
from resem3d import frames, viz
from resem3d.perception.extraction import ExtractionParams, PartExtraction, extract_parts
from resem3d.vision.geometry import Intrinsics, project, valid_depth
from resem3d.perception.refinement import refine_geometric, refine_hole, refine_positional
from resem3d.perception.reground import make_reference, reground
from resem3d.vision.segmenters import SEGMENTERS, SegmenterUnavailable, make_segmenter, masks_from_labels
from resem3d.perception.tracker import TRACKERS, TrackState, make_tracker
from resem3d.proto import common_pb2, constraints_pb2, keys, perception_pb2, sensors_pb2
from resem3d.replies import error_text
from resem3d.robots import joint_positions
from resem3d.runtime import Service

try:  # only for decoding the simulator's ground truth; absent in a perception-only checkout
    from resem3d.proto import sim_pb2
except ImportError:  # pragma: no cover
    sim_pb2 = None


@dataclass(kw_only=True)
class PerceptionConfig:
    robot: str = "panda"
    camera: str = "front"
    segmenter: str = "embedded"
    segmenter_options: dict = field(default_factory=dict)
    tracker: str = "lk"
    tracker_options: dict = field(default_factory=dict)
    rate_hz: float = 30.0              # ConstraintSet stream while tracking
    width: int = 0                     # expected frame size; 0 = any
    height: int = 0
    contained_num: int = 2
    cluster_eps: float = 20.0
    cluster_solo_ratio: float = 0.0    # 0 = off (the official behaviour)
    cluster_require_overlap: bool = True   # merge only overlapping masks (False = the official DBSCAN)
    snap_labels: bool = False
    positional_method: str = "faithful"
    keep_extractions: int = 8
    reground: bool = True              # look for LOST points again in a fresh extraction
    reground_interval_s: float = 2.0   # at most one re-grounding attempt per interval
    robot_mask: bool = True            # hold tracked points the arm hides (module docstring)
    robot_mask_max_age_s: float = 0.2  # sim seconds between a frame and the joint state that places the arm
    base_position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_orientation: list[float] = field(default_factory=list)   # w, x, y, z; [] = the robot's mounting

    def __post_init__(self) -> None:
        s = "perception"
        for name in ("segmenter_options", "tracker_options"):   # --set NAME='{"scale": 200}'
            value = getattr(self, name)
            if isinstance(value, str):
                import json
                try:
                    setattr(self, name, json.loads(value) if value.strip() else {})
                except json.JSONDecodeError:
                    cfg.check(False, s, name, value, "a table (TOML) or a JSON object")
        for name in ("robot", "camera"):
            value = getattr(self, name)
            try:
                keys.rgbd(value if name == "robot" else "r", value if name == "camera" else "c")
            except ValueError:
                cfg.check(False, s, name, value, "letters, digits, '_', '-', '.'")
        cfg.check(self.segmenter in SEGMENTERS, s, "segmenter", self.segmenter, f"one of {sorted(SEGMENTERS)}")
        cfg.check(self.tracker in TRACKERS, s, "tracker", self.tracker, f"one of {sorted(TRACKERS)}")
        cfg.check(isinstance(self.segmenter_options, dict), s, "segmenter_options", self.segmenter_options, "a table")
        cfg.check(isinstance(self.tracker_options, dict), s, "tracker_options", self.tracker_options, "a table")
        cfg.check(1.0 <= self.rate_hz <= 500.0, s, "rate_hz", self.rate_hz, "1..500")
        cfg.check(self.width >= 0 and self.height >= 0, s, "width/height", (self.width, self.height), ">= 0")
        cfg.check(self.contained_num >= 1, s, "contained_num", self.contained_num, "an integer >= 1")
        cfg.check(self.cluster_eps > 0, s, "cluster_eps", self.cluster_eps, "pixels > 0")
        cfg.check(0.0 <= self.cluster_solo_ratio <= 1.0, s, "cluster_solo_ratio", self.cluster_solo_ratio, "0..1")
        cfg.check(self.positional_method in ("faithful", "circle"), s, "positional_method",
                  self.positional_method, "'faithful' or 'circle'")
        cfg.check(self.keep_extractions >= 1, s, "keep_extractions", self.keep_extractions, "an integer >= 1")
        cfg.check(self.reground_interval_s > 0, s, "reground_interval_s", self.reground_interval_s, "seconds > 0")
        cfg.check(self.robot_mask_max_age_s > 0, s, "robot_mask_max_age_s", self.robot_mask_max_age_s, "seconds > 0")
        cfg.check(len(self.base_position) == 3 and all(map(math.isfinite, self.base_position)), s,
                  "base_position", self.base_position, "3 finite numbers (m)")
        cfg.check(not self.base_orientation
                  or (len(self.base_orientation) == 4 and all(map(math.isfinite, self.base_orientation))
                      and float(np.linalg.norm(self.base_orientation)) > 1e-6), s, "base_orientation",
                  self.base_orientation, "a quaternion w, x, y, z, or [] for the robot's mounting")
        if self.robot_mask:
            from resem3d.robots import ROBOTS
            cfg.check(self.robot in ROBOTS, s, "robot", self.robot,
                      f"one of {list(ROBOTS)} with robot_mask on (its URDF places the arm)")


class PerceptionError(ValueError):
    """Bad input to a request; the message is returned to the caller."""


@dataclass
class Frame:
    header: common_pb2.Header
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_cam: np.ndarray
    received: float


@dataclass
class Extraction:
    id: int
    frame: Frame
    result: PartExtraction


def png_image(img: np.ndarray) -> common_pb2.Image:
    """An Image message holding `img` (RGB or gray uint8) as PNG."""
    bgr = img[..., ::-1] if img.ndim == 3 else img
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return common_pb2.Image(width=img.shape[1], height=img.shape[0], encoding=common_pb2.PNG, data=buf.tobytes())


def vec3(p) -> common_pb2.Vec3:
    return common_pb2.Vec3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def frame_from_view(view: frames.RgbdView, expected: tuple[int, int] = (0, 0)) -> Frame:
    """Check and convert a received frame (raises BadImage / PerceptionError saying why)."""
    h, w = view.color.shape[:2]
    ew, eh = expected
    if (ew and w != ew) or (eh and h != eh):
        raise PerceptionError(f"frame is {w}x{h}, this service expects {ew or w}x{eh or h}")
    k = view.msg.intrinsics
    if not (k.fx > 0 and k.fy > 0):
        raise PerceptionError(f"frame intrinsics fx={k.fx}, fy={k.fy} are not positive")
    intr = Intrinsics(k.fx, k.fy, k.cx, k.cy, w, h)
    try:
        T = view.T_world_camera
    except ValueError as exc:
        raise PerceptionError(f"frame camera_pose: {exc}") from None
    return Frame(view.msg.header, np.array(view.color), np.array(view.depth_m), intr, T, time.monotonic())


MAX_TRACK_POINTS = 256
MAX_GT_LABELS = 512          # ids in a ground-truth segmentation (one mask each; the simulator's have < 100)
MAX_LABELS = 1024
REFINE_METHODS = ("", "faithful", "circle", "hole")


def check_request(req) -> None:
    """Refuse (PerceptionError) requests out of range before any work: non-finite or too many
    points, over-long ids, unknown refinement methods, too many labels."""
    if isinstance(req, perception_pb2.TrackRequest):
        if len(req.points) > MAX_TRACK_POINTS:
            raise PerceptionError(f"{len(req.points)} points: at most {MAX_TRACK_POINTS}")
        for p in req.points:
            if len(p.id) > 200 or len(p.object) > 200 or len(p.camera) > 100:
                raise PerceptionError(f"point {p.id[:50]!r}: id, object up to 200 and camera up to 100 characters")
            values = (p.position.x, p.position.y, p.position.z, p.pixel_u, p.pixel_v, p.confidence)
            if not all(math.isfinite(v) for v in values):
                raise PerceptionError(f"point {p.id[:50]!r} has a non-finite position, pixel or confidence")
            if not all(abs(v) <= 1e4 for v in values[:3]):
                raise PerceptionError(f"point {p.id[:50]!r} is more than 10 km away")
    elif isinstance(req, perception_pb2.RefineRequest):
        if req.method not in REFINE_METHODS:
            raise PerceptionError(f"method {req.method[:50]!r} is not one of {REFINE_METHODS[1:]}")
        if len(req.grid_labels) > MAX_LABELS or len(req.more_labels) > MAX_LABELS:
            raise PerceptionError(f"at most {MAX_LABELS} grid_labels and more_labels")


class PerceptionService(Service):
    name = "perception"
    Config = PerceptionConfig

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> None:
        c = self.config
        try:
            self.segmenter = make_segmenter(c.segmenter, c.segmenter_options)
        except SegmenterUnavailable as exc:
            raise cfg.ConfigError(f"[perception] segmenter = {c.segmenter!r}: {exc}") from None
        self.tracker = make_tracker(c.tracker, c.tracker_options)
        self.params = ExtractionParams(contained_num=c.contained_num, cluster_eps=c.cluster_eps,
                                       cluster_solo_ratio=c.cluster_solo_ratio or None, snap_labels=c.snap_labels,
                                       cluster_require_overlap=c.cluster_require_overlap)
        self._frame_lock = threading.Lock()
        self._track_lock = threading.Lock()
        self._extract_lock = threading.Lock()
        self.frame: Frame | None = None
        self.frame_error = ""
        self.frames_in = 0
        self.frames_rejected = 0
        self.rejected: dict[str, int] = {}   # bad input messages refused, by input (see _refusing)
        self.extractions: OrderedDict[int, Extraction] = OrderedDict()
        self._next_id = 1
        self.task_id = ""
        self.track_meta: dict[str, constraints_pb2.ConstraintPoint] = {}
        # given position - surface point lifted at its pixel when tracking began (see constraint_set)
        self.track_offsets: dict[str, np.ndarray] = {}
        self._tracked_seq = None
        self._pub_seq = 0
        self.refs: dict = {}
        self.regrounded = 0
        self._regrounding = False
        self._last_reground = -1e9
        self.pub = None
        self.rr_errors = 0
        self.rr = self._init_rerun()
        self._rr_track_rate = viz.RateLimit(10.0)
        self._frame_cv = threading.Condition(self._frame_lock)
        self.fresh_frame_timeout_s = 10.0   # an extraction after a reset waits this long for a new frame
        self.episode_resets = 0
        self.silhouette = None              # robot_mask.RobotSilhouette, built aside at start (robot_mask)
        self.arm_states: "collections.deque[tuple[float, np.ndarray]]" = collections.deque(maxlen=64)
        self.frames_without_joint_state = 0
        self.frames_robot_masked = 0
        self.point_frames_hidden_by_robot = 0
        self._arm_lock = threading.Lock()
        if c.robot_mask:
            from resem3d.robots import get_robot
            self.arm_spec = get_robot(c.robot)
            # its URDF meshes take ~1 s to sample: built aside, frames are tracked without it until then
            threading.Thread(target=self._build_silhouette, name="robot-silhouette", daemon=True).start()
            self.bus.subscribe(keys.joint_state(c.robot), sensors_pb2.JointState,
                               self._refusing("joint_state", self._on_joint_state))
        viz.EPISODES.on_new(self._on_episode)
        self.bus.subscribe(keys.rgbd(c.robot, c.camera), sensors_pb2.RgbdFrame, self._on_frame,
                           blobs=frames.RGBD_BLOBS)
        if c.segmenter == "ground_truth" and sim_pb2 is not None:
            self.bus.subscribe(keys.ground_truth(c.robot, c.camera), sim_pb2.GroundTruth,
                               self._refusing("ground_truth", self._on_ground_truth))
        self.bus.queryable(keys.perception("extract"), perception_pb2.ExtractRequest, perception_pb2.ExtractReply,
                           self._guard(self.extract, perception_pb2.ExtractReply),
                           on_error=lambda t: perception_pb2.ExtractReply(ok=False, error=error_text("bad_request", t)))
        self.bus.queryable(keys.perception("refine"), perception_pb2.RefineRequest, perception_pb2.RefineReply,
                           self._guard(self.refine, perception_pb2.RefineReply),
                           on_error=lambda t: perception_pb2.RefineReply(ok=False, error=error_text("bad_request", t)))
        self.bus.queryable(keys.perception("track"), perception_pb2.TrackRequest, perception_pb2.TrackReply,
                           self._guard(self.track, perception_pb2.TrackReply),
                           on_error=lambda t: perception_pb2.TrackReply(ok=False, error=error_text("bad_request", t)))

    def stop(self) -> None:
        pass

    def counters(self) -> dict[str, float]:
        out = super().counters()
        out.update(frames_in=self.frames_in, frames_rejected=self.frames_rejected,
                   tracking=len(self.track_meta), extractions=len(self.extractions), regrounded=self.regrounded,
                   frames_robot_masked=self.frames_robot_masked,
                   frames_without_joint_state=self.frames_without_joint_state,
                   point_frames_hidden_by_robot=self.point_frames_hidden_by_robot)
        out.update({f"{what}_rejected": n for what, n in self.rejected.items()})
        return out

    def _refusing(self, what: str, fn):
        """A subscription callback that refuses bad content instead of failing: a ValueError
        (frames.BadImage is one) from `fn` is counted in ``rejected[what]`` (the Health counter
        ``<what>_rejected``) and logged at the 1st, 10th, 100th and every 1000th; the message is
        dropped and what was kept from earlier ones stays. Other exceptions are bugs: they
        still reach the bus's ``callback_errors``."""
        def callback(*args):
            try:
                fn(*args)
            except ValueError as exc:
                n = self.rejected[what] = self.rejected.get(what, 0) + 1
                if n in (1, 10, 100) or n % 1000 == 0:
                    self.log.warning("%s message refused (%d so far): %s", what, n, exc)
        return callback

    def _guard(self, fn, reply_type):
        """Answer bad input with ok=false and its reason (logged), not an exception; the error
        text is ``bad_request: ...`` (``failed: ...`` when no segmenter can run; resem3d.replies)."""
        def handler(req):
            try:
                check_request(req)
                return fn(req)
            except (PerceptionError, SegmenterUnavailable, ValueError, KeyError) as exc:
                text = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
                self.log.warning("%s request refused: %s", fn.__name__, text)
                kind = "failed" if isinstance(exc, SegmenterUnavailable) else "bad_request"
                return reply_type(ok=False, error=error_text(kind, str(text)))
        return handler

    # -- rerun ------------------------------------------------------------------------
    def _init_rerun(self):
        # the process's one stream, opened by the runtime (a second stream into the same file corrupts it)
        return viz.stream()

    def _rr(self, path: str, make, sim_time: float | None = None, wall_ns: int = 0) -> None:
        if self.rr is None:
            return
        try:
            import rerun as rr
            if sim_time is not None:
                viz.set_time(self.rr, sim_time, wall_ns)
            self.rr.log(path, make(rr))
        except Exception as exc:
            self.rr_errors += 1
            self.log.debug("rerun log %s failed: %s", path, exc)

    # -- inputs -----------------------------------------------------------------------
    def _on_frame(self, msg, blobs) -> None:
        try:
            frame = frame_from_view(frames.RgbdView.from_message(msg, blobs), (self.config.width, self.config.height))
        except (frames.BadImage, PerceptionError, ValueError) as exc:
            self.frames_rejected += 1
            self.frame_error = f"frame {msg.header.seq} rejected: {exc}"
            if self.frames_rejected in (1, 10, 100) or self.frames_rejected % 1000 == 0:
                self.log.warning(self.frame_error)
            return
        with self._frame_lock:
            self.frame = frame
            self.frames_in += 1
            self.frame_error = ""
            self._frame_cv.notify_all()

    def _on_joint_state(self, msg) -> None:
        """Keep the arm's recent states (sim time, q) for placing it in the frames."""
        if msg.robot and msg.robot != self.config.robot:
            return
        q = joint_positions(msg, self.arm_spec.arm_joint_names)      # ValueError: refused and counted
        with self._arm_lock:
            self.arm_states.append((float(msg.header.sim_time), q))

    def _build_silhouette(self) -> None:
        from resem3d.perception.robot_mask import RobotSilhouette
        from resem3d.vision.geometry import quat_to_matrix
        c = self.config
        quat = c.base_orientation or self.arm_spec.mount_quat
        try:
            self.silhouette = RobotSilhouette(self.arm_spec, c.base_position, quat_to_matrix(*(float(v) for v in quat)))
        except Exception as exc:            # a robot without collision geometry: track without the arm
            self.log.warning("robot_mask: the arm cannot be placed in the frames (%s); tracking without it", exc)

    def _arm_depth(self, frame: Frame):
        """The arm's depth in `frame` (robot_mask.RobotDepth), or None without a recent joint state."""
        if not self.config.robot_mask:
            return None
        t = frame.header.sim_time
        with self._arm_lock:
            near = min(self.arm_states, key=lambda s: abs(s[0] - t), default=None)
        if near is None or abs(near[0] - t) > self.config.robot_mask_max_age_s or self.silhouette is None:
            self.frames_without_joint_state += 1
            return None
        self.frames_robot_masked += 1
        return self.silhouette.render(near[1], frame.intrinsics, frame.T_world_cam)

    def _on_episode(self, info) -> None:
        """The simulator was reset: the kept frame, the extractions and the tracked points belong to
        the previous scene. Drop them, so that the next request waits for a frame of the new one."""
        with self._frame_lock:
            if self.frame is not None and info.start_wall_ns and self.frame.header.wall_time_ns >= info.start_wall_ns:
                return                      # already a frame of the new episode
            self.frame = None
            self.frame_error = f"waiting for a frame of episode {info.episode}"
        with self._track_lock:
            self.track_meta = {}
            self.track_offsets = {}
            self.refs = {}
        with self._arm_lock:
            self.arm_states.clear()          # the new episode's clock starts again
        with self._extract_lock:
            self.extractions.clear()
        self.episode_resets += 1
        self.log.info("episode %d: frame, extractions and tracking reset", info.episode)

    def _on_ground_truth(self, msg) -> None:
        if not msg.HasField("segmentation"):
            return
        labels = frames.image_array(msg.segmentation)
        if labels.ndim != 2 or labels.dtype.kind not in "ui":
            raise frames.BadImage(f"segmentation is {common_pb2.ImageEncoding.Name(msg.segmentation.encoding)}, "
                                  "expected a label image (LABEL_U32)")
        n = len(np.unique(labels))
        if n > MAX_GT_LABELS:
            raise frames.BadImage(f"segmentation has {n} ids: at most {MAX_GT_LABELS}")
        self.segmenter.update(masks_from_labels(np.array(labels)))

    def latest_frame(self, not_before_ns: int = 0, timeout_s: float | None = None) -> Frame:
        """The latest frame; with `not_before_ns`, one stamped (header.wall_time_ns) no earlier,
        waiting up to `timeout_s` for it (a request after a simulator reset)."""
        timeout_s = self.fresh_frame_timeout_s if timeout_s is None else timeout_s
        with self._frame_lock:
            if not_before_ns:
                fresh = lambda: self.frame is not None and self.frame.header.wall_time_ns >= not_before_ns  # noqa: E731
                if not self._frame_cv.wait_for(fresh, timeout_s):
                    got = "none" if self.frame is None else f"frame {self.frame.header.seq} is older"
                    raise PerceptionError(f"no RGB-D frame stamped after {not_before_ns} ns within {timeout_s:g} s "
                                          f"({got})")
            frame = self.frame
        if frame is None:
            why = f" ({self.frame_error})" if self.frame_error else ""
            raise PerceptionError(f"no RGB-D frame on {keys.rgbd(self.config.robot, self.config.camera)} yet{why}")
        return frame

    # -- extract ----------------------------------------------------------------------
    def extract(self, req: perception_pb2.ExtractRequest) -> perception_pb2.ExtractReply:
        # header.wall_time_ns > 0: only a frame stamped at or after it (the reasoner sends its task's reset time).
        # A stamp further ahead of this clock than the wait is refused at once: no frame stamped then can
        # come within the wait, and each such request would hold one of the bus's callback threads for all of
        # it (found by fuzzing: bit flips of the stamp held the extract queryable for 10 s a request).
        not_before = int(req.header.wall_time_ns)
        if not_before > time.time_ns() + int(self.fresh_frame_timeout_s * 1e9):
            raise PerceptionError(f"header.wall_time_ns {not_before} is more than {self.fresh_frame_timeout_s:g} s "
                                  "after this clock: no frame stamped then can come within the wait")
        frame = self.latest_frame(not_before)
        if not valid_depth(frame.depth).any():
            raise PerceptionError(f"frame {frame.header.seq} has no valid depth (all NaN or 0): cannot lift labels")
        with self._extract_lock:
            t0 = time.perf_counter()
            masks = self.segmenter.segment(frame.rgb, frame.depth, frame.intrinsics)
            seg_ms = (time.perf_counter() - t0) * 1e3
            if len(masks) == 0:
                raise PerceptionError(f"segmenter {self.config.segmenter!r} found no masks in frame {frame.header.seq}")
            result = extract_parts(frame.rgb, masks, self.params, depth=frame.depth, intrinsics=frame.intrinsics,
                                   T_world_cam=frame.T_world_cam)
            result.stages_ms["segment"] = seg_ms
            ex = Extraction(self._next_id, frame, result)
            self._next_id += 1
            self.extractions[ex.id] = ex
            while len(self.extractions) > self.config.keep_extractions:
                self.extractions.popitem(last=False)
        reply = perception_pb2.ExtractReply(ok=True, header=frame.header, extraction_id=ex.id,
                                            prompt=png_image(result.prompt), masks_in=result.n_masks,
                                            masks_area=result.n_area, masks_kept=result.n_contained,
                                            segmenter=self.config.segmenter)
        for lab in result.labels:
            has = lab.position is not None and bool(np.isfinite(lab.position).all())
            pl = reply.labels.add(number=lab.number, u=lab.u, v=lab.v, has_position=has, area_px=lab.area_px,
                                  inside_mask=lab.inside_mask, snap_px=lab.snap_px)
            if has:
                pl.position.CopyFrom(vec3(lab.position))
            if lab.normal is not None:
                pl.normal.CopyFrom(vec3(lab.normal))
                pl.has_normal = True
            if lab.box is not None:
                pl.box_lo.CopyFrom(vec3(lab.box[0]))
                pl.box_hi.CopyFrom(vec3(lab.box[1]))
                pl.has_box = True
            if req.include_masks:
                pl.mask.CopyFrom(png_image(lab.mask.astype(np.uint8) * 255))
        for k, v in result.stages_ms.items():
            reply.stages_ms[k] = v
        st, wall = frame.header.sim_time, frame.header.wall_time_ns
        self._rr("perception/extract/prompt", lambda rr: rr.Image(result.prompt), st, wall)
        after = (f", {(wall - req.header.wall_time_ns) / 1e6:.0f} ms after the reset"
                 if req.header.wall_time_ns else "")
        self._rr("perception/log", lambda rr: rr.TextLog(
            f"extraction {ex.id}: frame {frame.header.seq} (sim {st:.2f} s{after}), "
            f"{result.n_masks} masks -> {len(result.labels)} labels"), st, wall)

        def label_image(rr):
            img = np.zeros(frame.depth.shape, np.uint16)
            for lab in sorted(result.labels, key=lambda l: -l.area_px):   # small parts drawn last, on top
                img[lab.mask] = lab.number + 1
            return rr.SegmentationImage(img)

        self._rr("perception/extract/labels", label_image, st, wall)
        self.log.info("extraction %d on frame %d (sim %.2f s, wall %d%s): %d masks -> %d labels (%.0f ms)", ex.id,
                      frame.header.seq, st, wall, after, result.n_masks, len(result.labels),
                      sum(result.stages_ms.values()))
        return reply

    def _extraction(self, extraction_id: int) -> Extraction:
        if not self.extractions:
            raise PerceptionError("no extraction yet: call extract first")
        if extraction_id == 0:
            return next(reversed(self.extractions.values()))
        if extraction_id not in self.extractions:
            raise PerceptionError(f"extraction {extraction_id} is unknown or expired; kept: {list(self.extractions)}")
        return self.extractions[extraction_id]

    # -- refine -----------------------------------------------------------------------
    def refine(self, req: perception_pb2.RefineRequest) -> perception_pb2.RefineReply:
        ex = self._extraction(req.extraction_id)
        try:
            lab = ex.result.by_number(req.label)
        except KeyError as exc:
            raise PerceptionError(str(exc.args[0])) from None
        f = ex.frame
        reply = perception_pb2.RefineReply(ok=True, extraction_id=ex.id, label=lab.number, mode=req.mode)
        t0 = time.perf_counter()
        mask = lab.mask.copy()           # an object the segmenter split: refined over all its pieces
        for n in req.more_labels:
            try:
                mask |= ex.result.by_number(n).mask
            except KeyError as exc:
                raise PerceptionError(str(exc.args[0])) from None
        if req.mode == perception_pb2.GEOMETRIC:
            g = refine_geometric(mask, (lab.u, lab.v), depth=f.depth, intrinsics=f.intrinsics,
                                 T_world_cam=f.T_world_cam, rgb=f.rgb)
            reply.stages_ms["refine_geometric"] = (time.perf_counter() - t0) * 1e3
            reply.grid_prompt.CopyFrom(png_image(g.prompt))
            reply.extracted_grid_label = g.extracted_label or 0
            n = g.norm
            reply.grid_map.CopyFrom(perception_pb2.GridMap(left=n.left, top=n.top, scale_x=n.scale_x, scale_y=n.scale_y,
                                                           offset_x=n.top_left_x, offset_y=n.top_left_y))
            for cell in g.cells:
                has = cell.position is not None and bool(np.isfinite(cell.position).all())
                gl = reply.grid_labels.add(number=cell.number, row=cell.row, col=cell.col, canvas_x=cell.canvas_x,
                                           canvas_y=cell.canvas_y, u=cell.u, v=cell.v, has_position=has)
                if has:
                    gl.position.CopyFrom(vec3(cell.position))
            for number in req.grid_labels:
                try:
                    cell = g.cell(number)
                except KeyError as exc:
                    raise PerceptionError(str(exc.args[0])) from None
                if cell.position is None or not np.isfinite(cell.position).all():
                    raise PerceptionError(f"grid label {number} has no depth at ({cell.u:.0f}, {cell.v:.0f})")
                reply.points.add(id=f"{lab.number}.{number}", kind=constraints_pb2.REGION, source_label=lab.number,
                                 position=vec3(cell.position), confidence=1.0, track_state=constraints_pb2.STATIC,
                                 pixel_u=cell.u, pixel_v=cell.v, camera=self.config.camera)
            self._rr("perception/refine/grid", lambda rr: rr.Image(g.prompt), f.header.sim_time,
                     f.header.wall_time_ns)
        elif req.mode == perception_pb2.POSITIONAL:
            method = req.method or self.config.positional_method
            if method not in ("faithful", "circle", "hole"):
                raise PerceptionError(f"positional method {method!r}: expected 'faithful', 'circle' or 'hole'")
            res = (refine_hole(mask, f.depth, f.intrinsics, f.T_world_cam) if method == "hole" else
                   refine_positional(mask, f.depth, f.intrinsics, f.T_world_cam, method=method))
            reply.stages_ms["refine_positional"] = (time.perf_counter() - t0) * 1e3
            if res.point is None:
                why = ("no hole through its top" if method == "hole" else
                       "no opening found (too few edge points with depth)")
                raise PerceptionError(f"label {lab.number}: {why}")
            uv, _ = project(res.point[None], f.intrinsics, f.T_world_cam)
            reply.points.add(id=f"{lab.number}.p", kind=constraints_pb2.REGION, source_label=lab.number,
                             position=vec3(res.point), confidence=1.0, track_state=constraints_pb2.STATIC,
                             pixel_u=float(uv[0, 0]), pixel_v=float(uv[0, 1]), camera=self.config.camera)
            self._rr("world/perception/refined", lambda rr: rr.Points3D([res.point], radii=0.008,
                                                                        labels=[f"{lab.number}.p ({method})"]),
                     f.header.sim_time, f.header.wall_time_ns)
        else:
            raise PerceptionError("refine mode must be GEOMETRIC or POSITIONAL")
        return reply

    # -- track ------------------------------------------------------------------------
    def track(self, req: perception_pb2.TrackRequest) -> perception_pb2.TrackReply:
        if req.stop:
            with self._track_lock:
                self.track_meta = {}
                self.refs = {}
                self.task_id = ""
            return perception_pb2.TrackReply(ok=True, tracking=0)
        try:
            keys.constraints(self.config.robot, req.task_id)
        except ValueError as exc:
            raise PerceptionError(f"task_id: {exc}") from None
        if not req.points:
            raise PerceptionError("no points to track")
        if req.extraction_id:
            ex = self._extraction(req.extraction_id)
            frame, support_src = ex.frame, ex.result
        else:
            frame, support_src = self.latest_frame(), None
        h, w = frame.depth.shape
        points, support, meta = {}, {}, {}
        for p in req.points:
            if not p.id:
                raise PerceptionError("every point needs an id")
            if p.id in points:
                raise PerceptionError(f"point id {p.id!r} given twice")
            uv = np.array([p.pixel_u, p.pixel_v])
            if p.pixel_u == 0 and p.pixel_v == 0:
                uv, z = project(np.array([[p.position.x, p.position.y, p.position.z]]), frame.intrinsics,
                                frame.T_world_cam)
                if z[0] <= 0:
                    raise PerceptionError(f"point {p.id!r} is behind the camera")
                uv = uv[0]
            if not (0 <= uv[0] <= w - 1 and 0 <= uv[1] <= h - 1):
                raise PerceptionError(f"point {p.id!r} at ({uv[0]:.1f}, {uv[1]:.1f}) is outside the {w}x{h} image")
            points[p.id] = uv
            meta[p.id] = p
            if support_src is not None and p.source_label:
                try:
                    support[p.id] = support_src.by_number(p.source_label).mask
                except KeyError:
                    pass
            if support_src is not None and p.id not in support:   # the label most present around the pixel
                ui, vi = int(round(uv[0])), int(round(uv[1]))
                win = (slice(max(0, vi - 3), vi + 4), slice(max(0, ui - 3), ui + 4))
                counts = [(int(lab.mask[win].sum()), -lab.area_px, k) for k, lab in enumerate(support_src.labels)]
                best = max(counts)
                if best[0] > 0:
                    support[p.id] = support_src.labels[best[2]].mask
        refs = {pid: make_reference(frame.rgb, m, points[pid]) for pid, m in support.items() if m.any()}
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        with self._track_lock:
            started = self.tracker.reset(gray, points, frame.depth, frame.intrinsics, frame.T_world_cam,
                                         support or None)
            self.track_meta = meta
            self.track_offsets = {}
            for tp in started:
                p = meta[tp.id]
                given = np.array([p.position.x, p.position.y, p.position.z]) if p.HasField("position") else None
                if given is not None and np.isfinite(tp.position).all() and np.isfinite(given).all():
                    self.track_offsets[tp.id] = given - tp.position
            self.refs = refs
            self.task_id = req.task_id
            self._tracked_seq = frame.header.seq
            self._track_frame_received = frame.received
            key = keys.constraints(self.config.robot, req.task_id)
            if self.pub is None or self.pub.key != key:
                if self.pub is not None:
                    try:
                        self.pub.close()
                    except Exception:   # already gone with the session
                        pass
                self.pub = self.bus.publisher(key, constraints_pb2.ConstraintSet, drop_when_congested=True)
        self.log.info("tracking %d points for task %s", len(points), req.task_id)
        return perception_pb2.TrackReply(ok=True, tracking=len(points))

    def _maybe_reground(self, frame: Frame, lost: list[str]) -> None:
        now = time.monotonic()
        if not self.config.reground or self._regrounding or now - self._last_reground < self.config.reground_interval_s:
            return
        self._regrounding = True
        self._last_reground = now
        threading.Thread(target=self._reground_worker, args=(frame, lost), daemon=True,
                         name="perception-reground").start()

    def _reground_worker(self, frame: Frame, lost: list[str]) -> None:
        """Segment the frame, find each lost point's part again, re-seed the tracker there."""
        try:
            with self._extract_lock:
                masks = self.segmenter.segment(frame.rgb, frame.depth, frame.intrinsics)
                if len(masks) == 0:
                    return
                ex = extract_parts(frame.rgb, masks, self.params)
            cands = [l.mask for l in ex.labels]
            for pid in lost:
                ref = self.refs.get(pid)
                found = None if ref is None else reground(ref, frame.rgb, cands)
                if found is None:
                    continue
                with self._track_lock:
                    if pid not in self.track_meta:
                        continue
                    tp = self.tracker.replace(pid, found.uv, frame.intrinsics, frame.T_world_cam,
                                              support=cands[found.index])
                    self.refs[pid] = make_reference(frame.rgb, cands[found.index], found.uv)
                self.regrounded += 1
                self.log.info("re-grounded %s at (%.0f, %.0f), score %.2f", pid, tp.uv[0], tp.uv[1], found.score)
        except Exception:
            self.log.exception("re-grounding failed")
        finally:
            self._regrounding = False

    def constraint_set(self, header: common_pb2.Header) -> constraints_pb2.ConstraintSet:
        out = constraints_pb2.ConstraintSet(header=header, task_id=self.task_id)
        state_map = {TrackState.TRACKED: constraints_pb2.TRACKED, TrackState.OCCLUDED: constraints_pb2.OCCLUDED,
                     TrackState.LOST: constraints_pb2.LOST}
        for tp in self.tracker.points():
            src = self.track_meta[tp.id]
            cp = out.points.add()
            cp.CopyFrom(src)
            cp.track_state = state_map[tp.state]
            cp.confidence = float(tp.confidence)
            cp.pixel_u, cp.pixel_v = float(tp.uv[0]), float(tp.uv[1])
            cp.camera = self.config.camera
            if np.isfinite(tp.position).all():
                cp.position.CopyFrom(vec3(tp.position + self.track_offsets.get(tp.id, 0.0)))
        return out

    def _log_tracked(self, msg: constraints_pb2.ConstraintSet) -> None:
        """Tracked points in the image (over the simulator's camera image) and in 3D, coloured by state."""
        names = {constraints_pb2.TRACKED: "tracked", constraints_pb2.OCCLUDED: "occluded",
                 constraints_pb2.LOST: "lost", constraints_pb2.STATIC: "static"}
        colors = {"tracked": (0, 220, 0), "occluded": (255, 170, 0), "lost": (255, 0, 0), "static": (0, 160, 255)}
        states = [names.get(p.track_state, "tracked") for p in msg.points]
        labels = [f"{p.id} ({s})" for p, s in zip(msg.points, states)]
        cols = [colors[s] for s in states]
        st, wall = msg.header.sim_time, self._last_header.wall_time_ns if getattr(self, "_last_header", None) else 0
        self._rr(f"world/camera/{self.config.camera}/tracked", lambda rr: rr.Points2D(
            [[p.pixel_u, p.pixel_v] for p in msg.points], labels=labels, colors=cols, radii=4.0), st, wall)
        self._rr("world/tracked", lambda rr: rr.Points3D(
            [[p.position.x, p.position.y, p.position.z] for p in msg.points], labels=labels, colors=cols,
            radii=0.006), st, wall)

    def _next_delay(self, period: float) -> float:
        """Seconds to the next tick of a fixed-rate clock (work time does not slow the stream)."""
        now = time.monotonic()
        nxt = getattr(self, "_next_tick", now) + period
        if nxt < now - period:          # far behind (a stall): restart the clock
            nxt = now + period
        self._next_tick = nxt
        return max(0.0, nxt - now)

    def tick(self) -> float | None:
        period = 1.0 / self.config.rate_hz
        if not self.track_meta:
            return period
        with self._frame_lock:
            frame = self.frame
        with self._track_lock:
            if not self.track_meta or self.pub is None:
                return period
            if frame is not None and frame.received > self._track_frame_received \
                    and frame.header.seq != self._tracked_seq:
                try:
                    gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
                    self.tracker.update(gray, frame.depth, frame.intrinsics, frame.T_world_cam,
                                        robot=self._arm_depth(frame))
                    self.point_frames_hidden_by_robot += sum(tp.by_robot for tp in self.tracker.points())
                    self._tracked_seq = frame.header.seq
                    self._track_frame_received = frame.received
                    self._last_header = frame.header
                except ValueError as exc:   # e.g. the frame size changed: stop rather than guess
                    self.log.warning("tracking stopped: %s", exc)
                    self.track_meta = {}
                    return period
            header = common_pb2.Header()
            header.CopyFrom(getattr(self, "_last_header", None) or (frame.header if frame else header))
            header.wall_time_ns = time.time_ns()
            header.seq = self._pub_seq
            header.frame_id = "world"
            self._pub_seq += 1
            msg = self.constraint_set(header)
            self.pub.put(msg)
            lost = [tp.id for tp in self.tracker.points() if tp.state == TrackState.LOST and tp.id in self.refs]
        if lost and frame is not None:
            self._maybe_reground(frame, lost)
        if self.rr is not None and self._rr_track_rate.ready():
            self._log_tracked(msg)
        return self._next_delay(period)
