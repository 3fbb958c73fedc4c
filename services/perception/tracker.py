"""Constraint-point tracking in the image, re-lifted to 3-D from depth.

`LKTracker` (the default, OpenCV pyramidal Lucas-Kanade):
- At `reset`, each constraint point gets up to `max_features` corners
  (goodFeaturesToTrack) within `patch_radius` px, restricted to its support mask
  when one is given (the part's mask), else to pixels whose depth is within
  `support_depth` m of the point's; the search radius doubles (up to 4x) while too few
  are found; the point itself and 8 neighbours are added too (`grid_seeds`, on: a point
  on a flat, uniform surface still has candidates; off, they are added only when few
  corners are found — less bias along an edge, but on the bench sequence it jumped once).
- Every frame, all features go forward (prev → cur) and backward in one call on
  the same pair of frames; a feature survives when LK found it both ways
  and the forward-backward error is below `fb_max_px`. The point moves by the
  median displacement of its surviving features; features more than
  `inlier_px` from that median are dropped; features are re-seeded when fewer
  than half remain. With `depth_scaled`, each feature's motion is first scaled by
  z_feature / z_point (the image motion of a translation falls with depth), so that
  features on a nearer or farther surface of the same object do not drag the point.
- A point whose features all fail but whose patch is unchanged since the previous
  frame (mean |Δgray| < `still_tol`: a uniform surface standing still) stays TRACKED
  with confidence 0.5.
- Occlusion: fewer than `min_inliers` survivors, or the depth at the new pixel
  closer than the point's last depth by more than `occlusion_depth_jump` (something
  in front of it) or, when `behind_depth_jump` is set (off by default), farther by more
  than that (it slid off its surface onto what lies behind), makes the point OCCLUDED:
  its pixel and 3-D position are held, and each frame a template of the point taken
  while it was tracked is searched for (normalised cross-correlation ≥ `reacquire_ncc`
  within `search_px`, at a depth consistent with the held one); a match re-acquires it (TRACKED again).
  OCCLUDED for more than `lost_after` frames makes it LOST (it must be grounded
  again); a LOST point keeps searching, so it can still come back.
- Keyframe (`keyframe`, on): after the frame-to-frame step, each point is measured again
  against the frame it was seeded on (LK from that frame, started at the frame-to-frame
  estimate, forward-backward checked), and moved there when that is within
  `keyframe_max_px`; so small per-frame errors do not add up. When fewer than
  `keyframe_min_good` of the keyframe's features track for 3 frames, the current frame
  becomes the keyframe.
- 3-D: p = T_world_cam·z·K⁻¹[u, v, 1]ᵀ with the robust bilinear depth; where the new
  pixel has no depth, the point's previous depth is used (confidence 0.5).
- The arm (`update(..., robot=RobotDepth)`, perception.robot_mask: the arm's depth per
  pixel from its joint state): a point with the arm more than `robot_margin` nearer the
  camera than its last depth is held where it was (OCCLUDED, `by_robot`; it does not count
  towards LOST while the arm covers it: a new grounding would see the same arm), it is not
  searched for, a re-acquisition or keyframe match under the arm is refused, and features
  that land in front of the point on the arm are dropped before the median (they would drag
  the point along with the hand).

Any other tracker (a learned one) plugs in by implementing `PointTracker`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from resem3d import config as cfg
from resem3d.vision.geometry import Intrinsics, lift, sample_depth


class TrackState(enum.IntEnum):
    """Numbered as `resem3d.TrackState` in proto/constraints.proto."""
    TRACKED = 1
    OCCLUDED = 2
    LOST = 3


@dataclass
class TrackedPoint:
    id: str
    uv: np.ndarray                      # (2,) pixel
    position: np.ndarray                # (3,) world, NaN when never lifted
    state: TrackState = TrackState.TRACKED
    confidence: float = 1.0
    depth: float = float("nan")         # camera z at the last good update
    n_features: int = 0
    occluded_frames: int = 0
    by_robot: bool = False              # held because the arm is in front of it (this frame)


class PointTracker(Protocol):
    def reset(self, gray: np.ndarray, points: dict[str, tuple[float, float]], depth: np.ndarray,
              intrinsics: Intrinsics, T_world_cam: np.ndarray | None = None,
              support: dict[str, np.ndarray] | None = None) -> list[TrackedPoint]: ...

    def update(self, gray: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
               T_world_cam: np.ndarray | None = None, robot=None) -> list[TrackedPoint]: ...
    # robot: the arm's depth in the frame (perception.robot_mask.RobotDepth) or None


@dataclass(kw_only=True)
class LKConfig:
    win: int = 21
    levels: int = 3
    patch_radius: int = 15
    max_features: int = 24
    quality: float = 0.01
    min_distance: int = 3
    support_depth: float = 0.05
    fb_max_px: float = 1.0
    inlier_px: float = 2.0
    min_inliers: int = 3
    occlusion_depth_jump: float = 0.03
    # m: the depth at the point's new pixel this much farther than its last depth: it slid off its
    # surface onto what lies behind (the table past an object's edge, after riding on the passing
    # hand), so it is held as OCCLUDED; 0 (the default): off. Off because a point that is not on a
    # surface (an opening's centre, held in the air over its rim) sees through to a far wall or the
    # table, whose depth jumps as the view changes: on at 0.05, the stir on seed 101 lost the
    # beaker's opening and the rod in 2 of 2 episodes; off, 1 of 2 succeeded (the other ran out of
    # time). 0.05 when set: an object carried away from the camera at 0.5 m/s moves 5 cm a frame.
    behind_depth_jump: float = 0.0
    lost_after: int = 15
    search_px: int = 24
    template_radius: int = 8
    reacquire_ncc: float = 0.8
    depth_scaled: bool = True       # scale each feature's motion by z_feature / z_point (perspective)
    min_eig: float = 1e-4          # LK's minEigThreshold: higher drops edge-only (aperture) features
    still_tol: float = 2.0          # mean |Δgray| under which a featureless patch counts as unchanged
    grid_seeds: bool = True         # always add the point and its 8 neighbours as features (else only when few corners)
    keyframe: bool = True           # correct frame-to-frame drift against the frame the point was seeded on
    keyframe_max_px: float = 5.0    # largest correction accepted
    keyframe_min_good: float = 0.3  # share of keyframe features that must track; below: new keyframe
    # how a point's pixel is lifted to 3-D: "surface" (the median of a 5x5 window's depths on the
    # same surface, resem3d.vision.geometry.surface_depth) or "bilinear" (sample_depth). With the
    # D435i-like noise (σ = 0.01·z², ~5 mm at 0.75 m) a beaker's tracked rim centre moved 0.41-0.43 m
    # from frame to frame, and the service's offset of an opening's centre from the surface behind
    # it, measured on the first frame, kept that frame's error for the whole episode (1.1 cm along
    # the ray, tuning seed 103)
    lift: str = "surface"
    # m: the arm (update's `robot`) this much nearer the camera than a point's last depth hides it;
    # the fingers round a held handle lie 1-2 cm in front of it, the depth noise is ~5 mm at 0.75 m
    robot_margin: float = 0.02

    def __post_init__(self) -> None:
        s = "perception.tracker"
        cfg.check(self.win >= 5 and self.win % 2 == 1, s, "win", self.win, "an odd integer >= 5")
        cfg.check(0 <= self.levels <= 6, s, "levels", self.levels, "an integer in [0, 6]")
        cfg.check(self.patch_radius >= 2, s, "patch_radius", self.patch_radius, "an integer >= 2")
        cfg.check(self.max_features >= 1, s, "max_features", self.max_features, "an integer >= 1")
        cfg.check(self.fb_max_px > 0, s, "fb_max_px", self.fb_max_px, "a number > 0")
        cfg.check(self.min_inliers >= 1, s, "min_inliers", self.min_inliers, "an integer >= 1")
        cfg.check(self.occlusion_depth_jump > 0, s, "occlusion_depth_jump", self.occlusion_depth_jump, "metres > 0")
        cfg.check(self.behind_depth_jump >= 0, s, "behind_depth_jump", self.behind_depth_jump, "metres >= 0 (0: off)")
        cfg.check(self.lost_after >= 0, s, "lost_after", self.lost_after, "an integer >= 0")
        cfg.check(0 < self.reacquire_ncc <= 1, s, "reacquire_ncc", self.reacquire_ncc, "a number in (0, 1]")
        cfg.check(self.lift in ("surface", "bilinear"), s, "lift", self.lift, "'surface' or 'bilinear'")
        cfg.check(self.robot_margin >= 0, s, "robot_margin", self.robot_margin, "metres >= 0")


@dataclass
class _Track:
    point: TrackedPoint
    feats: np.ndarray                   # F x 2 float32
    n_seed: int
    template: np.ndarray | None = None
    support: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    kf: dict | None = None              # keyframe: gray, uv, feats, ratio (z_feature / z_point)


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {img.dtype}")
    return img


class LKTracker:
    name = "lk"

    def __init__(self, config: LKConfig | None = None) -> None:
        self.config = config or LKConfig()
        self.tracks: list[_Track] = []
        self._prev_pyr = None
        self._prev_shape = None
        self._prev_depth = None
        self._robot = None                  # this frame's RobotDepth (update's `robot`), or None
        self.frames = 0

    # -- helpers --------------------------------------------------------------------
    def _pyramid(self, gray):
        # OpenCV 5's Python binding of calcOpticalFlowPyrLK takes images only (not the
        # pyramids of buildOpticalFlowPyramid), so each call builds its own levels.
        return gray

    def _seed(self, gray, uv, depth, support) -> np.ndarray:
        """Corners near `uv` on the point's surface; the search radius doubles (up to 4x)
        while fewer than `min_inliers + 3` are found (a point amid a uniform surface)."""
        c = self.config
        h, w = gray.shape
        u, v = float(uv[0]), float(uv[1])
        z0 = sample_depth(depth, [(u, v)])[0]
        pts: list = []
        for r in (c.patch_radius, 2 * c.patch_radius, 4 * c.patch_radius):
            x0, x1 = max(0, int(u) - r), min(w, int(u) + r + 1)
            y0, y1 = max(0, int(v) - r), min(h, int(v) + r + 1)
            if x1 <= x0 or y1 <= y0:
                break
            region = np.ones((y1 - y0, x1 - x0), bool)
            if support is not None:
                region &= support[y0:y1, x0:x1].astype(bool)
            elif np.isfinite(z0):
                with np.errstate(invalid="ignore"):
                    region &= np.abs(depth[y0:y1, x0:x1] - z0) < c.support_depth
            if min(region.shape) < 7:
                continue
            # on the crop only (a whole-image call costs ~2 ms); corners within 2 px of the
            # crop's border are dropped by OpenCV, which the doubling radius makes up for
            corners = cv2.goodFeaturesToTrack(np.ascontiguousarray(gray[y0:y1, x0:x1]), c.max_features, c.quality,
                                              c.min_distance, mask=region.astype(np.uint8), blockSize=5)
            pts = [] if corners is None else list(corners.reshape(-1, 2) + np.array([x0, y0], np.float32))
            if len(pts) >= c.min_inliers + 3:
                break
        if len(pts) < c.min_inliers + 3 or c.grid_seeds:   # few corners: the point and 8 neighbours
            for du in (-4, 0, 4):
                for dv in (-4, 0, 4):
                    q = (u + du, v + dv)
                    if 0 <= q[0] < w and 0 <= q[1] < h:
                        pts.append(np.array(q, np.float32))
        return np.array(pts, np.float32).reshape(-1, 2)

    def _set_keyframe(self, t: _Track, gray, depth) -> None:
        tp = t.point
        if not len(t.feats):
            t.kf = None
            return
        ratio = np.ones(len(t.feats))
        if self.config.depth_scaled and np.isfinite(tp.depth):
            zf = sample_depth(depth, t.feats)
            ratio = np.clip(np.where(np.isfinite(zf), zf / tp.depth, 1.0), 0.5, 2.0)
        t.kf = {"gray": gray, "uv": tp.uv.copy(), "feats": t.feats.copy(), "ratio": ratio, "misses": 0}

    def _keyframe_pass(self, tracks: list[_Track], gray, depth, intr, T) -> None:
        """Re-measure each point against its keyframe (LK from the keyframe, started at the
        frame-to-frame estimate), so that small per-frame errors do not accumulate."""
        c = self.config
        groups: dict[int, list[_Track]] = {}
        for t in tracks:
            if t.kf is not None and t.point.state == TrackState.TRACKED:
                groups.setdefault(id(t.kf["gray"]), []).append(t)
        # started within a few pixels: one pyramid level above the base is enough
        lk = dict(winSize=(c.win, c.win), maxLevel=min(1, c.levels), minEigThreshold=c.min_eig,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
        for group in groups.values():
            kgray = group[0].kf["gray"]
            k0 = np.concatenate([t.kf["feats"] for t in group]).astype(np.float32)
            init = np.concatenate([t.kf["feats"] + (t.point.uv - t.kf["uv"]) / t.kf["ratio"][:, None]
                                   for t in group]).astype(np.float32)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(kgray, gray, k0.reshape(-1, 1, 2), init.reshape(-1, 1, 2).copy(),
                                                  flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
            back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, kgray, p1, k0.reshape(-1, 1, 2).copy(),
                                                    flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
            p1 = p1.reshape(-1, 2)
            good = (st1.ravel() == 1) & (st2.ravel() == 1) & \
                (np.linalg.norm(back.reshape(-1, 2) - k0, axis=1) < c.fb_max_px)
            k = 0
            for t in group:
                n = len(t.kf["feats"])
                g = good[k:k + n]
                d = (p1[k:k + n] - t.kf["feats"]) * t.kf["ratio"][:, None]
                k += n
                if g.sum() < max(c.min_inliers, c.keyframe_min_good * n):
                    t.kf["misses"] += 1
                    if t.kf["misses"] >= 3:
                        self._set_keyframe(t, gray, depth)
                    continue
                t.kf["misses"] = 0
                med = np.median(d[g], axis=0)
                inl = np.linalg.norm(d[g] - med, axis=1) <= c.inlier_px
                if inl.sum() >= c.min_inliers:
                    med = np.median(d[g][inl], axis=0)
                uv = t.kf["uv"] + med
                if np.linalg.norm(uv - t.point.uv) > c.keyframe_max_px or self._under_robot(uv, t.point.depth)[0]:
                    continue
                tp = t.point
                tp.uv = uv
                z = sample_depth(depth, [uv])[0]
                if np.isfinite(z):
                    tp.depth = z
                    tp.position = lift([uv], depth, intr, T, interpolation=self.config.lift)[0]

    def _under_robot(self, uv, z) -> np.ndarray:
        """(N,) True where this frame's arm is in front of depth(s) z at pixels uv (False: no arm given)."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if self._robot is None:
            return np.zeros(len(uv), dtype=bool)
        return self._robot.in_front(uv, z, self.config.robot_margin)

    def _hide(self, t: _Track) -> None:
        """The arm covers the point: hold it where it was, without counting towards LOST."""
        tp = t.point
        if tp.state != TrackState.LOST:
            tp.state = TrackState.OCCLUDED
        tp.confidence = 0.0
        tp.by_robot = True

    def _template(self, gray, uv):
        r = self.config.template_radius
        h, w = gray.shape
        u, v = int(round(uv[0])), int(round(uv[1]))
        if u - r < 0 or v - r < 0 or u + r + 1 > w or v + r + 1 > h:
            return None
        return gray[v - r:v + r + 1, u - r:u + r + 1].copy()

    # -- API ------------------------------------------------------------------------
    def reset(self, gray, points, depth, intrinsics, T_world_cam=None, support=None) -> list[TrackedPoint]:
        gray = _gray(gray)
        if np.shape(depth) != gray.shape:
            raise ValueError(f"depth shape {np.shape(depth)} differs from the image's {gray.shape}")
        self.tracks = []
        for pid, uv in points.items():
            uv = np.asarray(uv, float)
            z = sample_depth(depth, [uv])[0]
            pos = lift([uv], depth, intrinsics, T_world_cam, interpolation=self.config.lift)[0]
            sup = None if support is None else support.get(pid)
            feats = self._seed(gray, uv, depth, sup)
            tp = TrackedPoint(pid, uv.copy(), pos, TrackState.TRACKED, 1.0 if np.isfinite(z) else 0.5, z, len(feats))
            self.tracks.append(_Track(tp, feats, len(feats), self._template(gray, uv), sup))
            if self.config.keyframe:
                self._set_keyframe(self.tracks[-1], gray, depth)
        self._prev_pyr = self._pyramid(gray)
        self._prev_gray = gray
        self._prev_depth = np.asarray(depth)
        self.frames = 0
        return self.points()

    def points(self) -> list[TrackedPoint]:
        return [t.point for t in self.tracks]

    def replace(self, pid: str, uv, intrinsics: Intrinsics, T_world_cam=None, support=None,
                depth: np.ndarray | None = None) -> TrackedPoint:
        """Re-seed point `pid` at `uv` on the last frame the tracker saw (after re-grounding)."""
        if self._prev_pyr is None:
            raise RuntimeError("tracker: reset() first")
        depth = self._prev_depth if depth is None else depth
        for t in self.tracks:
            if t.point.id == pid:
                uv = np.asarray(uv, float)
                tp = t.point
                tp.uv = uv.copy()
                tp.depth = sample_depth(depth, [uv])[0]
                tp.position = lift([uv], depth, intrinsics, T_world_cam, interpolation=self.config.lift)[0]
                tp.state, tp.occluded_frames = TrackState.TRACKED, 0
                tp.confidence = 1.0 if np.isfinite(tp.depth) else 0.5
                t.support = support
                t.feats = self._seed(self._prev_gray, uv, depth, support)
                t.n_seed = len(t.feats)
                tp.n_features = len(t.feats)
                t.template = self._template(self._prev_gray, uv)
                if self.config.keyframe:
                    self._set_keyframe(t, self._prev_gray, depth)
                return tp
        raise KeyError(f"no tracked point {pid!r}")

    def update(self, gray, depth, intrinsics, T_world_cam=None, robot=None) -> list[TrackedPoint]:
        """Track every point into this frame; `robot`: the arm's depth in it (a RobotDepth), or None."""
        c = self.config
        gray = _gray(gray)
        if self._prev_pyr is None:
            raise RuntimeError("tracker: reset() first")
        if gray.shape != self._prev_gray.shape:
            raise ValueError(f"frame size changed from {self._prev_gray.shape} to {gray.shape}; reset the tracker")
        if np.shape(depth) != gray.shape:
            raise ValueError(f"depth shape {np.shape(depth)} differs from the image's {gray.shape}")
        pyr = self._pyramid(gray)
        self._robot = robot
        active = []
        for t in self.tracks:
            t.point.by_robot = False
            if t.point.state == TrackState.TRACKED and len(t.feats):
                if self._under_robot(t.point.uv, t.point.depth)[0]:
                    self._hide(t)
                else:
                    active.append(t)
        if active:
            p0 = np.concatenate([t.feats for t in active]).reshape(-1, 1, 2)
            lk = dict(winSize=(c.win, c.win), maxLevel=c.levels, minEigThreshold=c.min_eig,
                      criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(self._prev_pyr, pyr, p0, None, **lk)
            p0b, st2, _ = cv2.calcOpticalFlowPyrLK(pyr, self._prev_pyr, p1, None, **lk)
            fb = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1)
            good_all = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < c.fb_max_px)
            p0, p1 = p0.reshape(-1, 2), p1.reshape(-1, 2)
            k = 0
            for t in active:
                n = len(t.feats)
                self._advance(t, p0[k:k + n], p1[k:k + n], good_all[k:k + n], gray, depth, intrinsics, T_world_cam)
                k += n
            if c.keyframe:
                self._keyframe_pass(active, gray, depth, intrinsics, T_world_cam)
        for t in self.tracks:
            if t.point.state != TrackState.TRACKED and not t.point.by_robot:
                self._search(t, gray, depth, intrinsics, T_world_cam)
        self._robot = None
        self._prev_pyr = pyr
        self._prev_gray = gray
        self._prev_depth = np.asarray(depth)
        self.frames += 1
        return self.points()

    def _occlude(self, t: _Track) -> None:
        tp = t.point
        tp.occluded_frames += 1
        tp.state = TrackState.LOST if tp.occluded_frames > self.config.lost_after else TrackState.OCCLUDED
        tp.confidence = 0.0

    def _advance(self, t, f0, f1, good, gray, depth, intr, T) -> None:
        c = self.config
        tp = t.point
        if self._robot is not None:
            good = good & ~self._under_robot(f1, tp.depth)   # features that landed on the arm
        z_here = sample_depth(depth, [tp.uv])[0]
        in_front = np.isfinite(z_here) and np.isfinite(tp.depth) and z_here < tp.depth - c.occlusion_depth_jump
        if good.sum() < c.min_inliers and not in_front and self._still(tp.uv, gray):
            # nothing to track (a uniform surface), but nothing changed around the point either
            z = z_here
            if np.isfinite(z):
                tp.depth = z
                tp.position = lift([tp.uv], depth, intr, T, interpolation=self.config.lift)[0]
            tp.state, tp.occluded_frames, tp.confidence = TrackState.TRACKED, 0, 0.5
            return
        if good.sum() < c.min_inliers:
            tp.n_features = int(good.sum())
            tp.state = TrackState.OCCLUDED
            tp.occluded_frames = 0
            self._occlude(t)
            return
        d = f1[good] - f0[good]
        if c.depth_scaled and self._prev_depth is not None and np.isfinite(tp.depth):
            # image motion of a translation scales with 1/z: bring each feature's motion to the point's depth
            zf = sample_depth(self._prev_depth, f0[good])
            ratio = np.where(np.isfinite(zf), zf / tp.depth, 1.0)
            d = d * np.clip(ratio, 0.5, 2.0)[:, None]
        med = np.median(d, axis=0)
        inl = np.linalg.norm(d - med, axis=1) <= c.inlier_px
        if inl.sum() >= c.min_inliers:
            med = np.median(d[inl], axis=0)
        new_uv = tp.uv + med
        h, w = gray.shape
        if not (0 <= new_uv[0] <= w - 1 and 0 <= new_uv[1] <= h - 1):
            tp.occluded_frames = 0
            self._occlude(t)
            return
        if self._under_robot(new_uv, tp.depth)[0]:
            self._hide(t)
            return
        z = sample_depth(depth, [new_uv])[0]
        behind = c.behind_depth_jump > 0 and z > tp.depth + c.behind_depth_jump
        if np.isfinite(z) and np.isfinite(tp.depth) and (z < tp.depth - c.occlusion_depth_jump or behind):
            tp.occluded_frames = 0          # something came in front of the point, or it slid off its surface
            self._occlude(t)
            return
        tp.uv = new_uv
        keep = good.copy()
        keep[np.nonzero(good)[0][~inl]] = False
        t.feats = f1[keep].astype(np.float32)
        tp.n_features = len(t.feats)
        if np.isfinite(z):
            tp.depth = z
            tp.position = lift([new_uv], depth, intr, T, interpolation=self.config.lift)[0]
            tp.confidence = float(min(1.0, inl.sum() / max(1, t.n_seed) * 2))
        else:                                # no depth here: keep the last depth along the new ray
            pc = np.array([(new_uv[0] - intr.cx) / intr.fx, (new_uv[1] - intr.cy) / intr.fy, 1.0]) * tp.depth
            tp.position = pc if T is None else T[:3, :3] @ pc + T[:3, 3]
            tp.confidence = 0.5
        tp.state = TrackState.TRACKED
        tp.occluded_frames = 0
        if len(t.feats) < max(c.min_inliers, t.n_seed // 2):
            t.feats = self._seed(gray, new_uv, depth, None)
            t.n_seed = len(t.feats)
        tmpl = self._template(gray, new_uv)
        if tmpl is not None and t.template is None:
            t.template = tmpl

    def _still(self, uv, gray) -> bool:
        """Whether the patch around `uv` is unchanged since the previous frame."""
        r = self.config.patch_radius
        h, w = gray.shape
        u, v = int(round(uv[0])), int(round(uv[1]))
        ys, xs = slice(max(0, v - r), min(h, v + r + 1)), slice(max(0, u - r), min(w, u + r + 1))
        a = self._prev_gray[ys, xs].astype(np.int16)
        b = gray[ys, xs].astype(np.int16)
        return a.size > 0 and float(np.abs(a - b).mean()) < self.config.still_tol

    def _search(self, t, gray, depth, intr, T) -> None:
        """Try to re-acquire an occluded or lost point by template matching near where it was."""
        c = self.config
        tp = t.point
        if self._under_robot(tp.uv, tp.depth)[0]:
            self._hide(t)
            return
        if t.template is None:
            self._occlude(t)
            return
        r, s = c.template_radius, c.search_px
        h, w = gray.shape
        u, v = int(round(tp.uv[0])), int(round(tp.uv[1]))
        x0, y0 = max(0, u - s - r), max(0, v - s - r)
        x1, y1 = min(w, u + s + r + 1), min(h, v + s + r + 1)
        win = gray[y0:y1, x0:x1]
        if win.shape[0] <= 2 * r or win.shape[1] <= 2 * r:
            self._occlude(t)
            return
        res = cv2.matchTemplate(win, t.template, cv2.TM_CCOEFF_NORMED)
        _, best, _, loc = cv2.minMaxLoc(res)
        cand = np.array([x0 + loc[0] + r, y0 + loc[1] + r], float)
        z = sample_depth(depth, [cand])[0]
        depth_ok = np.isfinite(z) and (not np.isfinite(tp.depth) or abs(z - tp.depth) < c.occlusion_depth_jump)
        depth_ok = depth_ok and not self._under_robot(cand, tp.depth)[0]
        if best >= c.reacquire_ncc and depth_ok:
            tp.uv = cand
            tp.depth = z
            tp.position = lift([cand], depth, intr, T, interpolation=self.config.lift)[0]
            tp.state = TrackState.TRACKED
            tp.occluded_frames = 0
            tp.confidence = float(best)
            t.feats = self._seed(gray, cand, depth, None)
            t.n_seed = len(t.feats)
            if c.keyframe:
                self._set_keyframe(t, gray, depth)
            return
        self._occlude(t)


TRACKERS = {"lk": (LKTracker, LKConfig)}


def make_tracker(name: str = "lk", options: dict | None = None):
    if name not in TRACKERS:
        raise cfg.ConfigError(f"[perception] tracker = {name!r} is not valid: expected one of {sorted(TRACKERS)}")
    cls, conf_cls = TRACKERS[name]
    return cls(cfg.build(conf_cls, "perception.tracker", dict(options or {})))
