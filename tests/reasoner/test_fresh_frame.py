"""After a simulator reset the task's first extraction uses a frame stamped after the reset,
and the reasoner's clock restarts with the simulator's (issue #15: a stale frame was grounded)."""

import socket
import threading
import time

import numpy as np
import pytest

from resem3d import frames, viz
from resem3d.bus import Bus, BusConfig
from resem3d.perception import synthetic as S
from resem3d.perception.service import PerceptionConfig, PerceptionService
from resem3d.proto import common_pb2, keys, sensors_pb2
from resem3d.reasoner.service import BusPerception, BusWorld, ReasonerConfig
from resem3d.testing import wait_for


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def publish(pub, render, seq, wall_ns):
    d16 = np.nan_to_num(render.depth * 1000.0, nan=0.0).clip(0, 65535).astype(np.uint16)
    k = render.intrinsics
    intr = sensors_pb2.CameraIntrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width, height=k.height)
    msg = frames.rgbd_message(render.rgb, d16, camera="front", intrinsics=intr, camera_pose=render.T_world_cam,
                              sim_time=0.05 * seq, seq=seq)
    msg.header.wall_time_ns = wall_ns
    pub.put(msg, frames.rgbd_blobs(render.rgb, d16))


@pytest.fixture
def pair():
    port = free_port()
    svc_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    client = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    yield svc_bus, client
    client.close()
    svc_bus.close()


def test_first_extraction_after_a_reset_uses_a_frame_stamped_after_it(pair):
    svc_bus, client = pair
    episodes = viz.Episodes()
    svc = PerceptionService(PerceptionConfig(width=320, height=240), svc_bus)
    svc.start()
    episodes.on_new(svc._on_episode)
    pub = client.publisher(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame)
    assert wait_for(lambda: pub.has_subscribers)
    render = S.demo_scene(0).render(*S.workcell_camera(320, 240))

    before = time.time_ns()
    publish(pub, render, 1, before)                       # the last frame of the old episode
    assert wait_for(lambda: svc.frame is not None and svc.frame.header.seq == 1)
    reset_ns = time.time_ns()
    # the reset is announced after the old frame arrived: perception drops what it kept
    episodes.update(viz.EpisodeInfo(1, reset_ns, 12.0, "mug_to_plate"))
    assert svc.frame is None and svc.episode_resets == 1

    # a frame from before the reset still in flight must not be used either
    publish(pub, render, 2, before + 1)
    client_perception = BusPerception(client, ReasonerConfig(), include_masks=False)
    client_perception.not_before_ns = reset_ns
    result = {}

    def extract():
        result["labels"] = client_perception.extract_labels()

    thread = threading.Thread(target=extract)
    thread.start()
    time.sleep(0.5)
    assert "labels" not in result                          # waiting: no frame of the new episode yet
    publish(pub, render, 3, time.time_ns())               # the first frame after the reset
    thread.join(20)
    labels = result["labels"]
    ex = svc.extractions[int(labels.frame_id)]
    assert ex.frame.header.seq == 3 and ex.frame.header.wall_time_ns >= reset_ns
    assert len(labels.labels) > 0


def test_extraction_refuses_when_no_fresh_frame_comes(pair):
    svc_bus, client = pair
    svc = PerceptionService(PerceptionConfig(width=320, height=240), svc_bus)
    svc.start()
    svc.fresh_frame_timeout_s = 0.3
    pub = client.publisher(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame)
    assert wait_for(lambda: pub.has_subscribers)
    render = S.demo_scene(0).render(*S.workcell_camera(320, 240))
    old = time.time_ns()
    publish(pub, render, 1, old)
    assert wait_for(lambda: svc.frame is not None)
    bp = BusPerception(client, ReasonerConfig(request_timeout_s=5.0), include_masks=False)
    bp.not_before_ns = old + 1
    with pytest.raises(RuntimeError, match="no RGB-D frame stamped after"):
        bp.extract_labels()


def test_world_clock_restarts_with_the_simulator(pair):
    svc_bus, client = pair
    world = BusWorld(client, ReasonerConfig(clock_sync_count=1))
    pub_state = svc_bus.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
    pub_clock = svc_bus.publisher(keys.SIM_CLOCK, common_pb2.Header)
    assert wait_for(lambda: pub_state.has_subscribers and pub_clock.has_subscribers)

    def state(sim_time, wall_ns):
        m = sensors_pb2.JointState(robot="panda", names=["j"], position=[0.0])
        m.header.sim_time, m.header.wall_time_ns = sim_time, wall_ns
        pub_state.put(m)
        pub_clock.put(common_pb2.Header(sim_time=sim_time, wall_time_ns=wall_ns))

    state(40.0, time.time_ns())                            # late in the old episode
    assert wait_for(lambda: world.time() == 40.0)
    reset_ns = time.time_ns()
    world.reset_clock(0.0, reset_ns)
    assert world.time() == 0.0 and not world.wait_ready(0.05)
    state(41.0, reset_ns - 1)                              # stale: stamped before the reset
    time.sleep(0.3)
    assert world.time() == 0.0 and not world.wait_ready(0.05)
    state(0.1, time.time_ns())
    assert world.wait_ready(5.0) and wait_for(lambda: world.time() == 0.1)
