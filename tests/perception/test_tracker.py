"""Tracker: accuracy on sequences with known motion, occlusion and loss, bad input."""


import cv2
import numpy as np
import pytest

from resem3d import config as cfg
from resem3d.perception import synthetic as S
from resem3d.vision.geometry import Intrinsics, project
from resem3d.perception.tracker import LKConfig, LKTracker, TrackState, make_tracker


def textured_sequence(n=20, h=480, w=640, seed=0):
    """A random texture translated by a known sub-pixel motion per frame (bicubic warp)."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (h + 200, w + 200)).astype(np.uint8), (0, 0), 2.0)
    shifts = np.cumsum(np.column_stack([np.full(n, 1.7), 0.8 * np.sin(np.arange(n) / 3)]), 0)
    frames = []
    for sx, sy in shifts:
        M = np.float32([[1, 0, sx - 100], [0, 1, sy - 100]])
        frames.append(cv2.warpAffine(tex, M, (w, h), flags=cv2.INTER_CUBIC))
    return frames, shifts


def test_textured_translation_sub_pixel():
    frames, shifts = textured_sequence()
    intr = Intrinsics(500, 500, 319.5, 239.5, 640, 480)
    depth = np.ones((480, 640), np.float32)
    pts = {f"p{k}": (100.0 + 100 * k, 150.0 + 40 * k) for k in range(5)}
    tr = LKTracker()
    tr.reset(frames[0], pts, depth, intr)
    errs = []   # accuracy only: the tracker's speed is measured by `resem3d bench perception`, not here
    for k in range(1, len(frames)):
        out = tr.update(frames[k], depth, intr)
        for tp, p0 in zip(out, pts.values()):
            errs.append(np.linalg.norm(tp.uv - (np.array(p0) + shifts[k] - shifts[0])))
            assert tp.state == TrackState.TRACKED
    assert np.median(errs) < 0.2


def moving_scene(dx, dy, occluder_x=None):
    objs = [S.mug("mug", -0.05 + dx, dy, yaw=np.pi * 0.8), S.beaker("b", 0.1, 0.05, radius=0.035),
            S.box("box", 0.0, -0.12)]
    if occluder_x is not None:
        objs.append(S.box("occluder", occluder_x, -0.25, size=(0.08, 0.03, 0.25), color=(30, 30, 200)))
    return S.Scene(objs)


def test_rendered_objects_known_motion():
    intr, T = S.workcell_camera(640, 480)
    n = 16
    traj = [(0.002 * k, 0.001 * k * np.sin(k / 5)) for k in range(n)]

    def truth(dx, dy):
        out = np.array([np.cos(np.pi * 0.8), np.sin(np.pi * 0.8), 0])
        m = np.array([-0.05 + dx, dy, 0])
        return np.array([m + [0, -0.04, 0.09], m + out * 0.068 + [0, 0, 0.045],
                         [0.1, 0.05 - 0.035, 0.1], [0.0, -0.12, 0.05]])

    frames = [moving_scene(*d).render(intr, T) for d in traj]
    uv0, _ = project(truth(0, 0), intr, T)
    tr = LKTracker()
    tr.reset(frames[0].rgb, {str(k): uv for k, uv in enumerate(uv0)}, frames[0].depth, intr, T)
    errs, errs3 = [], []
    for k in range(1, n):
        out = tr.update(frames[k].rgb, frames[k].depth, intr, T)
        uvt, _ = project(truth(*traj[k]), intr, T)
        errs += [np.linalg.norm(tp.uv - u) for tp, u in zip(out, uvt)]
        errs3 += [np.linalg.norm(tp.position - p) for tp, p in zip(out, truth(*traj[k]))]
    assert np.median(errs) <= 1.0
    assert np.median(errs3) < 0.005
    assert all(tp.state == TrackState.TRACKED for tp in out)


def test_occlusion_loss_and_reacquisition():
    intr, T = S.workcell_camera(320, 240)
    xs = np.concatenate([np.full(2, -0.4), np.linspace(-0.2, 0.15, 24), np.full(6, 0.45)])
    frames = [moving_scene(0, 0, x).render(intr, T) for x in xs]
    target = np.array([[-0.05, -0.04, 0.05]])        # the mug's front face, behind the occluder's path
    uv, _ = project(target, intr, T)
    tr = LKTracker(LKConfig(lost_after=3))
    tr.reset(frames[0].rgb, {"mug": uv[0]}, frames[0].depth, intr, T)
    states = []
    for f in frames[1:]:
        states.append(tr.update(f.rgb, f.depth, intr, T)[0].state)
    assert TrackState.OCCLUDED in states and TrackState.LOST in states
    assert states[0] == TrackState.TRACKED and states[-1] == TrackState.TRACKED
    final = tr.points()[0]
    assert np.linalg.norm(final.uv - uv[0]) < 1.5
    assert np.linalg.norm(final.position - target[0]) < 0.01


def test_bad_input():
    intr = Intrinsics(100, 100, 31.5, 23.5, 64, 48)
    tr = LKTracker()
    with pytest.raises(RuntimeError):
        tr.update(np.zeros((48, 64), np.uint8), np.ones((48, 64)), intr)
    with pytest.raises(ValueError):
        tr.reset(np.zeros((48, 64), np.uint8), {"a": (5, 5)}, np.ones((10, 10)), intr)
    tr.reset(np.zeros((48, 64), np.uint8), {"a": (5, 5)}, np.full((48, 64), np.nan), intr)
    assert np.isnan(tr.points()[0].position).all()
    with pytest.raises(ValueError, match="frame size"):
        tr.update(np.zeros((40, 64), np.uint8), np.ones((40, 64)), intr)
    with pytest.raises(ValueError, match="uint8"):
        tr.update(np.zeros((48, 64), np.float32), np.ones((48, 64)), intr)
    with pytest.raises(cfg.ConfigError):
        make_tracker("tapnext")
    with pytest.raises(cfg.ConfigError, match="fb_max_px"):
        make_tracker("lk", {"fb_max_px": 0})


@pytest.mark.parametrize("behind_depth_jump, expected", [(0.05, TrackState.OCCLUDED), (0.0, TrackState.TRACKED)])
def test_a_point_that_slides_off_its_surface_onto_the_background_is_held(behind_depth_jump, expected):
    """The texture moves 12 px a frame to the right while the depth stays: the point crosses from a
    near surface (0.5 m) to one 40 cm behind it. Held there, not lifted onto the far surface."""
    frames, _ = textured_sequence(n=6)
    shift = [np.float32([[1, 0, 12 * k], [0, 1, 0]]) for k in range(6)]
    frames = [cv2.warpAffine(frames[0], M, (640, 480), flags=cv2.INTER_CUBIC) for M in shift]
    intr = Intrinsics(500, 500, 319.5, 239.5, 640, 480)
    depth = np.full((480, 640), 0.5, np.float32)
    depth[:, 330:] = 0.9
    tr = LKTracker(LKConfig(behind_depth_jump=behind_depth_jump, keyframe=False))
    start = tr.reset(frames[0], {"edge": (300.0, 240.0)}, depth, intr)[0].position.copy()
    states = [tr.update(f, depth, intr)[0].state for f in frames[1:]]
    p = tr.points()[0]
    assert states[0] == TrackState.TRACKED and states[-1] == expected, states
    if expected == TrackState.OCCLUDED:
        assert abs(p.position[2] - 0.5) < 0.01 and p.depth == pytest.approx(0.5, abs=0.01)
    else:
        assert p.position[2] == pytest.approx(0.9, abs=0.01) and start[2] == pytest.approx(0.5, abs=0.01)


def test_points_are_lifted_with_less_depth_noise_on_the_surface_median():
    """A beaker seen from the front camera with the simulator's D435i-like noise (σ = 0.01·z²):
    the tracked rim and side points lie nearer their true places with the window median."""
    from resem3d.simulator.camera import DepthNoise, apply_depth_noise

    intr, T = S.workcell_camera(640, 480, eye=(1.05, 0.0, 0.60))
    noise = DepthNoise(enabled=True)
    errs = {"bilinear": [], "surface": []}
    for mode in errs:
        for seed in range(4):
            rng = np.random.default_rng(seed)
            x, y = 0.40 + 0.04 * seed, -0.1 + 0.06 * seed
            clean = S.Scene([S.beaker("b", x, y, radius=0.03, height=0.09)]).render(intr, T)
            pts = {"top": np.array([x + 0.03, y, 0.09]), "side": np.array([x + 0.0305, y, 0.05])}
            uv = {k: project(v[None], intr, T)[0][0] for k, v in pts.items()}
            gray = cv2.cvtColor(clean.rgb, cv2.COLOR_RGB2GRAY)
            tracker = LKTracker(LKConfig(lift=mode))
            for k in range(6):
                depth = apply_depth_noise(clean.depth, rng, noise)
                depth[depth == 0] = np.nan
                out = (tracker.reset(gray, uv, depth, intr, T) if k == 0 else tracker.update(gray, depth, intr, T))
                errs[mode] += [float(np.linalg.norm(tp.position - pts[tp.id])) for tp in out]
    p90 = {m: np.percentile(e, 90) for m, e in errs.items()}
    assert p90["surface"] < 0.004 and p90["surface"] < 0.7 * p90["bilinear"], p90


def test_lift_setting_is_checked():
    with pytest.raises(cfg.ConfigError, match="lift"):
        LKConfig(lift="nearest")
