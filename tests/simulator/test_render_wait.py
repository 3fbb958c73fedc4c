"""RenderWait: the simulator sleeps through most of a render instead of blocking in SAPIEN's
read-back, which holds Python's interpreter lock (see resem3d.simulator.camera.RenderWait)."""

import time

import numpy as np
import pytest

from resem3d.simulator.camera import Camera, CameraSpec, RenderWait


def test_the_first_read_back_teaches_the_render_time():
    w = RenderWait(fraction=0.8, gain=0.3)
    assert w.sleep_s(0.0) == 0.0                         # nothing learnt: no sleep
    w.update(since_submit_s=0.0, blocked_s=0.050)         # blocked 50 ms: the render ended at 50 - 2.5 ms
    assert w.estimate_s == pytest.approx(0.0475)
    assert w.sleep_s(0.001) == pytest.approx(0.8 * 0.0475 - 0.001)
    assert w.sleep_s(0.040) == 0.0                       # already past 80 % of it


def test_blocked_and_unblocked_read_backs_move_the_estimate():
    w = RenderWait(fraction=0.8, gain=0.3)
    w.update(0.0, 0.050)                                   # 0.0475
    w.update(0.060, 0.002)                                 # not blocked: ended before 60 ms (an upper bound)
    assert w.estimate_s == pytest.approx(0.0475 + 0.3 * (0.060 - 0.0475))
    est = w.estimate_s
    w.update(0.040, 0.0125)                                # blocked: ended at 40 + 12.5 - 2.5 = 50 ms
    assert w.estimate_s == pytest.approx(est + 0.3 * (0.050 - est))
    w.update(0.0, 5.0)                                     # a stalled render is capped
    assert w.estimate_s <= RenderWait.MAX_S


class _FakeRender:
    """A render that is done `render_s` after take_picture; get_picture blocks until then."""

    def __init__(self, render_s: float) -> None:
        self.render_s = render_s
        self.blocked: list[float] = []

    def take_picture(self) -> None:
        self.done_at = time.monotonic() + self.render_s

    def get_picture(self, name: str) -> np.ndarray:
        t = time.monotonic()
        while time.monotonic() < self.done_at:   # spin: the real call does not sleep either
            pass
        if name == "Color":
            self.blocked.append(time.monotonic() - t)
            return np.zeros((4, 4, 4), np.float32)
        return np.zeros((4, 4, 4), np.float32)


def test_the_camera_sleeps_before_it_reads_back():
    fake = _FakeRender(0.030)
    cam = Camera.__new__(Camera)
    cam.spec = CameraSpec(name="front", eye=(1.0, 0.0, 1.0), target=(0.0, 0.0, 0.0), width=4, height=4)
    cam.cam, cam.render_wait, cam._submitted = fake, RenderWait(), 0.0
    cam.pose = type("Pose", (), {"to_transformation_matrix": lambda self: np.eye(4)})()
    for k in range(8):
        cam.start(sim_time=0.05 * k)
        frame = cam.finish()
        assert frame.sim_time == pytest.approx(0.05 * k)
    assert fake.blocked[0] > 0.025                         # the first one blocks for the whole render
    # later ones sleep through about 80 % of it and block for the rest (6 ms of 30); a loaded machine
    # only oversleeps, which shortens the block
    assert np.median(fake.blocked[3:]) < 0.5 * fake.blocked[0], fake.blocked
