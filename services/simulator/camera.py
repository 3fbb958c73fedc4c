"""Cameras: D435i-like pinhole cameras fixed in the workcell, RGB + depth + ground-truth ids.

Intrinsics: square pixels with the D435i colour sensor's vertical field of
view (42 deg, Intel datasheet), principal point at the image centre; the same
field of view at every resolution. Rendering uses SAPIEN's shader ``minimal``
(the fast one): ``Color`` and ``PositionSegmentation`` (xyz in mm in the
OpenGL camera frame, w = entity id), so depth = -z and the segmentation is the
per-scene entity id. Pixels that see nothing have depth 0 (missing).

Poses are reported as T_world_camera in the OpenCV convention (x right, y down,
z forward) as RgbdFrame documents.

Depth noise model (DepthNoise, off unless enabled): Gaussian noise with a
standard deviation that grows with the square of the distance,
sigma = k * z^2 (k = 0.01 / m gives 2% at 2 m, the datasheet's RMS bound),
quantised to 1 mm, plus holes at depth edges: pixels whose 3x3 neighbourhood
spans more than `edge_jump` metres relative to their depth lose their depth
with probability `edge_drop`. Optionally (`glass_holes`) depth is removed on
objects whose material is glass, the harder setting of benchmarks.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

D435I_COLOR_VFOV_DEG = 42.0

# OpenCV camera axes expressed in SAPIEN's camera frame (x forward, y left, z up)
_CV_IN_SAPIEN = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(kw_only=True)
class CameraSpec:
    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    width: int = 640
    height: int = 480
    vfov_deg: float = D435I_COLOR_VFOV_DEG
    near: float = 0.05
    far: float = 5.0

    @property
    def fy(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    def intrinsics(self) -> dict[str, float]:
        """Pinhole intrinsics in OpenCV's convention, as a RealSense reports them: the centre of
        pixel index u is at u, so the image centre is at (W - 1) / 2. SAPIEN's pixel centres lie at
        u + 0.5 from the image edge; cx = W / 2 in the index-based back-projection
        (`resem3d.vision.geometry`) put every point half a pixel off (2.5 mm at 160x120)."""
        return {"fx": self.fy, "fy": self.fy, "cx": (self.width - 1) / 2, "cy": (self.height - 1) / 2,
                "width": self.width, "height": self.height}


@dataclass(kw_only=True)
class DepthNoise:
    enabled: bool = False
    k: float = 0.01           # sigma = k * z^2 (metres)
    edge_jump: float = 0.03   # relative depth jump that counts as an edge
    edge_drop: float = 0.7    # probability that an edge pixel loses its depth
    glass_holes: bool = False


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """SAPIEN camera pose (x forward, y left, z up) looking from eye at target."""
    import sapien

    eye = np.asarray(eye, float)
    fwd = np.asarray(target, float) - eye
    fwd /= np.linalg.norm(fwd)
    left = np.cross(np.asarray(up, float), fwd)
    if np.linalg.norm(left) < 1e-6:
        left = np.cross([0.0, 1.0, 0.0], fwd)
    left /= np.linalg.norm(left)
    upv = np.cross(fwd, left)
    mat = np.eye(4)
    mat[:3, 0], mat[:3, 1], mat[:3, 2], mat[:3, 3] = fwd, left, upv, eye
    return sapien.Pose(mat)


def opencv_pose(sapien_pose) -> tuple[np.ndarray, np.ndarray]:
    """(position, rotation 3x3) of the OpenCV camera frame in the world."""
    m = sapien_pose.to_transformation_matrix()
    return m[:3, 3].copy(), m[:3, :3] @ _CV_IN_SAPIEN


@dataclass
class Frame:
    camera: str
    rgb: np.ndarray           # (H, W, 3) uint8
    depth: np.ndarray         # (H, W) float32 metres, 0 = missing
    ids: np.ndarray           # (H, W) int32 entity ids (0 = nothing)
    intrinsics: dict
    position: np.ndarray      # OpenCV camera frame in the world
    rotation: np.ndarray
    sim_time: float


class RenderWait:
    """How long to sleep between submitting a render and reading it back.

    SAPIEN's ``take_picture`` only submits the render; ``get_picture`` then waits for it to finish
    while holding Python's interpreter lock (SAPIEN 3.0.3's binding does not release it). With the
    software renderer that wait was 40-75 ms a frame (measured on 2 cores at 10 Hz), and every
    other thread of the simulator stood still through it: the physics steps, and the callback
    that brakes the arm when the controller's liveliness token goes (with the dead process's own
    teardown, that notice came 0.11-0.13 s after a kill -9). Sleeping first releases the lock; the
    read-back of a finished render takes 2-3 ms.

    The render's duration is learnt from the frames, as a moving average (weight `gain`): a
    read-back that blocked longer than ``READBACK_S`` shows when the render ended (the sleep so
    far plus the block, less the copy); one that did not block shows only that it had ended,
    and its start is taken as the sample (an upper bound). The sleep is `fraction` of the
    estimate: the read-back then blocks for the rest, about (1 - fraction) of a render, and a
    frame comes no later than it would without the sleep unless the render gets much faster.
    """

    READBACK_S = 0.004     # a read-back that took longer than this waited for the render
    COPY_S = 0.0025        # the copy itself (measured 2-3 ms at 640x480)
    MAX_S = 1.0

    def __init__(self, fraction: float = 0.8, gain: float = 0.3) -> None:
        self.fraction, self.gain = fraction, gain
        self.estimate_s = 0.0

    def sleep_s(self, since_submit_s: float) -> float:
        """How much longer to sleep, `since_submit_s` after the render was submitted."""
        return max(0.0, self.fraction * self.estimate_s - since_submit_s)

    def update(self, since_submit_s: float, blocked_s: float) -> None:
        """The read-back started `since_submit_s` after the submit and took `blocked_s`."""
        ended = since_submit_s + blocked_s - self.COPY_S if blocked_s > self.READBACK_S else since_submit_s
        ended = min(self.MAX_S, max(0.0, ended))
        self.estimate_s = ended if self.estimate_s == 0.0 else self.estimate_s + self.gain * (ended - self.estimate_s)


class Camera:
    def __init__(self, scene, spec: CameraSpec) -> None:
        self.spec = spec
        self.render_wait = RenderWait()
        self._submitted = 0.0
        self.cam = scene.add_camera(spec.name, spec.width, spec.height, math.radians(spec.vfov_deg),
                                    spec.near, spec.far)
        self.pose = look_at(spec.eye, spec.target)
        self.cam.entity.set_pose(self.pose)

    def capture(self, sim_time: float) -> Frame:
        self.start(sim_time)
        return self.finish()

    def start(self, sim_time: float) -> None:
        """Submit the render of the scene as last updated (returns before it is done)."""
        self.cam.take_picture()
        self._submitted = time.monotonic()
        self._started_at = sim_time

    def finish(self) -> Frame:
        """Wait for the render started last (asleep, without the interpreter lock: RenderWait)
        and read it back."""
        sim_time = self._started_at
        wait = self.render_wait
        pause = wait.sleep_s(time.monotonic() - self._submitted)
        if pause > 0:
            time.sleep(pause)
        t_read = time.monotonic()
        color = self.cam.get_picture("Color")
        wait.update(t_read - self._submitted, time.monotonic() - t_read)
        ps = self.cam.get_picture("PositionSegmentation")
        rgb = (np.clip(color[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        depth = (-ps[..., 2]).astype(np.float32) / 1000.0
        depth[depth < 0] = 0.0
        ids = ps[..., 3].astype(np.int32)
        pos, rot = opencv_pose(self.pose)
        return Frame(self.spec.name, rgb, depth, ids, self.spec.intrinsics(), pos, rot, sim_time)


def apply_depth_noise(depth: np.ndarray, rng: np.random.Generator, noise: DepthNoise,
                      glass_mask: np.ndarray | None = None) -> np.ndarray:
    """Return a noisy copy of `depth` (metres, 0 = missing) following `noise`."""
    z = depth.astype(np.float32)
    valid = z > 0
    out = z + rng.standard_normal(z.shape).astype(np.float32) * (noise.k * z * z)
    out = np.round(out * 1000.0) / 1000.0
    pad = np.pad(np.where(valid, z, 0.0), 1, mode="edge")
    h, w = z.shape
    win = np.stack([pad[i:i + h, j:j + w] for i in range(3) for j in range(3)])
    jump = win.max(0) - np.where(win > 0, win, np.inf).min(0)
    edge = valid & (jump > noise.edge_jump * np.maximum(z, 1e-3))
    edge |= valid & (win.min(0) == 0)   # next to missing depth
    drop = edge & (rng.random(z.shape) < noise.edge_drop)
    out[drop | ~valid] = 0.0
    if noise.glass_holes and glass_mask is not None:
        out[glass_mask] = 0.0
    out[out < 0] = 0.0
    return out
