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


def test_a_point_the_arm_passes_in_front_of_is_held_and_taken_up_again():
    """A textured 'hand' 2.5 cm in front of a static surface (less than the tracker's own 3 cm
    depth-jump test) slides over a tracked point and away again. Given the arm's depth
    (RobotDepth), the point is held where it was while the hand covers it (OCCLUDED, by_robot,
    never LOST however long), and is tracked again at its place once the hand has passed. Without
    it, the point rides away on the hand."""
    from resem3d.perception.robot_mask import FAR, RobotDepth

    rng = np.random.default_rng(3)
    h, w = 240, 320
    back = cv2.GaussianBlur(rng.integers(0, 255, (h, w)).astype(np.uint8), (0, 0), 2.0)
    hand_tex = cv2.GaussianBlur(rng.integers(0, 255, (h, 60)).astype(np.uint8), (0, 0), 1.5)
    intr = Intrinsics(300, 300, 159.5, 119.5, w, h)
    xs = list(range(60, 240, 6)) + [300] * 4          # the hand's left edge, px; then it is gone
    xs = xs[:12] + [xs[12]] * 25 + xs[12:]            # it stays over the point for 25 frames
    tr = LKTracker(LKConfig(lost_after=3))
    tr.reset(back, {"p": (160.0, 120.0)}, np.full((h, w), 0.8, np.float32), intr)
    start = tr.points()[0].position.copy()
    states, by_robot = [], []
    for x in xs:
        img, depth = back.copy(), np.full((h, w), 0.8, np.float32)
        grid = np.full((h // 4, w // 4), FAR, np.float32)
        if x < w:
            img[:, x:x + 60] = hand_tex[:, :max(0, min(60, w - x))]
            depth[:, x:x + 60] = 0.775
            grid[:, max(0, x - 8) // 4:(x + 68) // 4] = 0.775      # padded, as RobotSilhouette's is
        p = tr.update(img, depth, intr, robot=RobotDepth(grid, 4))[0]
        states.append(p.state)
        by_robot.append(p.by_robot)
        if p.by_robot:
            assert np.linalg.norm(p.position - start) < 1e-3       # held where it was
    assert TrackState.LOST not in states
    assert sum(by_robot) >= 25 and all(s == TrackState.OCCLUDED for s, b in zip(states, by_robot) if b)
    final = tr.points()[0]
    assert final.state == TrackState.TRACKED and not final.by_robot
    assert np.linalg.norm(final.uv - [160.0, 120.0]) < 1.5
    # the same sequence without the arm's depth: the point goes with the hand
    tr = LKTracker(LKConfig(lost_after=3))
    tr.reset(back, {"p": (160.0, 120.0)}, np.full((h, w), 0.8, np.float32), intr)
    for x in xs[:12]:
        img, depth = back.copy(), np.full((h, w), 0.8, np.float32)
        img[:, x:x + 60] = hand_tex[:, :60]
        depth[:, x:x + 60] = 0.775
        dragged = tr.update(img, depth, intr)[0]
    assert dragged.state == TrackState.TRACKED and dragged.uv[0] > 180.0


def test_the_arm_behind_a_point_does_not_hide_it():
    """The arm's depth counts only where it lies in front of the point by more than robot_margin."""
    from resem3d.perception.robot_mask import FAR, RobotDepth

    grid = np.full((10, 10), FAR, np.float32)
    grid[2, 3] = 0.70
    arm = RobotDepth(grid, 4)
    uv = [[13.0, 9.0], [13.0, 9.0], [13.0, 9.0], [30.0, 30.0], [-5.0, 2.0]]
    z = [0.75, 0.715, 0.60, 0.75, 0.75]
    assert arm.in_front(uv, z, 0.02).tolist() == [True, False, False, False, False]
    assert np.isinf(arm.at([[30.0, 30.0]])[0]) and arm.at([[12.0, 8.0]])[0] == pytest.approx(0.70)
    assert arm.coverage() == pytest.approx(0.01)


def test_the_arm_is_placed_in_the_image_from_its_joint_state():
    """The Panda at home seen by the workcell's camera: the tool's pixel reads the arm's depth
    there (the hand's surface, within a few cm of the tool point), a pixel far off reads none."""
    from resem3d.perception.robot_mask import RobotSilhouette
    from resem3d.robots import get_robot
    from resem3d.controller.kinematics import ArmModel

    from resem3d.vision.geometry import look_at

    spec = get_robot("panda")
    tool, _ = ArmModel(spec).tool_pose(spec.home_q)
    intr = Intrinsics(500, 500, 319.5, 239.5, 640, 480)
    T = look_at([1.3, 0.0, 0.8], tool)                  # the front camera's side of the workcell
    sil = RobotSilhouette(spec)
    arm = sil.render(spec.home_q, intr, T)
    uv, z = project(np.array([tool]), intr, T)
    assert abs(uv[0] - [319.5, 239.5]).max() < 1.0
    assert -0.01 < z[0] - arm.at(uv)[0] < 0.08          # the hand's near side, in front of the tool point
    assert np.isinf(arm.at([[2.0, 470.0]])[0])           # the table's corner: no arm
    assert 0.01 < arm.coverage() < 0.6
    moved = spec.home_q.copy()
    moved[0] += 0.6                                      # the arm turned away: nothing of it in front there
    assert sil.render(moved, intr, T).at(uv)[0] > z[0] + 0.1
    with pytest.raises(ValueError, match="cell_px"):
        RobotSilhouette(spec, cell_px=0)
