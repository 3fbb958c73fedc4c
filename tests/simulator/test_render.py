"""Rendering with the software Vulkan driver (skipped when scripts/setup_vulkan.sh has not run)."""

import numpy as np
import pytest

pytest.importorskip("sapien")
from resem3d.simulator import vulkan  # noqa: E402

if vulkan.find_icd() is None:
    pytest.skip("no software Vulkan driver: run scripts/setup_vulkan.sh", allow_module_level=True)

from resem3d.simulator import cli  # noqa: E402
from resem3d.simulator.camera import DepthNoise, apply_depth_noise  # noqa: E402
from resem3d.simulator.engine import EngineConfig, SimEngine  # noqa: E402


@pytest.fixture(scope="module")
def sim():
    s = SimEngine(EngineConfig(width=160, height=120, cameras=["front", "side"], robot_visuals="none"))
    s.reset("mug_to_plate", seed=0)
    return s


def test_frame_depth_and_parts(sim):
    f = sim.capture("front")
    assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
    labels = sim.label_parts()
    names = {labels[i] for i in np.unique(f.ids) if i in labels}
    assert ("mug", "body") in names and ("plate", "plate") in names and ("table", "top") in names
    # depth agrees with the geometry: the mug's pixels back-project onto the mug
    mug_id = next(i for i, v in labels.items() if v == ("mug", "body"))
    v, u = np.argwhere(f.ids == mug_id).mean(0).round().astype(int)
    z = f.depth[v, u]
    k = f.intrinsics
    p_cam = np.array([(u - k["cx"]) / k["fx"] * z, (v - k["cy"]) / k["fy"] * z, z])   # OpenCV convention
    p_world = f.rotation @ p_cam + f.position
    mug = sim.task.position("mug")
    assert np.linalg.norm(p_world[:2] - mug[:2]) < 0.05 and -0.01 < p_world[2] - mug[2] < 0.10


def test_depth_noise_model():
    rng = np.random.default_rng(0)
    depth = np.full((60, 80), 2.0, np.float32)
    depth[:, 40:] = 1.0
    noisy = apply_depth_noise(depth, rng, DepthNoise(enabled=True))
    far = noisy[5:55, 5:35]
    near = noisy[5:55, 45:75]
    assert abs(far.std() / near.std() - 4.0) < 1.0       # sigma grows with z^2
    assert abs(far.std() - 0.04) < 0.01                   # 2% at 2 m
    edge = noisy[:, 39:41]
    assert (edge == 0).mean() > 0.4 and (noisy[:, 10] == 0).mean() == 0


def test_cli_writes_three_pngs_and_the_intrinsics(tmp_path, capsys):
    import json

    out = tmp_path / "f.png"
    assert cli.main(["--task", "flask_onto_stirrer", "--seed", "1", "--width", "160", "--height", "120",
                     "--save", str(out)]) == 0
    for name in ("f.png", "f_depth.png", "f_seg.png"):
        assert (tmp_path / name).stat().st_size > 100
    assert "flask/neck" in capsys.readouterr().out
    k = json.loads((tmp_path / "f_intrinsics.json").read_text())
    assert (k["width"], k["height"], k["cx"], k["cy"]) == (160, 120, 79.5, 59.5) and k["fx"] == k["fy"] > 0
    pose = np.asarray(k["camera_pose"])
    assert pose.shape == (4, 4) and np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)


def test_realtime_service_publishes_rgbd_and_ground_truth():
    import socket
    import threading
    import time

    from resem3d.bus import Bus, BusConfig
    from resem3d.frames import RGBD_BLOBS, RgbdView
    from resem3d.proto import keys, sensors_pb2, sim_pb2
    from resem3d.simulator.service import SimulatorConfig, SimulatorService

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sim_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    client = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    svc = SimulatorService(SimulatorConfig(width=160, height=120, camera_hz=10, robot_visuals="none",
                                           task="flask_onto_stirrer"), sim_bus)
    views = []
    client.subscribe(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame,
                     lambda m, b=None: views.append(RgbdView.from_message(m, b)), blobs=RGBD_BLOBS)
    svc.start()
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            time.sleep(svc.tick() or 0.0)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        deadline = time.time() + 30
        while len(views) < 3 and time.time() < deadline:
            time.sleep(0.1)
        assert len(views) >= 3
        v = views[-1]
        assert v.color.shape == (120, 160, 3) and np.nanmax(v.depth_m) < 3.0
        gt = client.request(keys.sim("ground_truth"), sim_pb2.GroundTruthRequest(camera="front", segmentation=True),
                            sim_pb2.GroundTruth)
        ids = np.frombuffer(gt.segmentation.data, "<u4").reshape(120, 160)
        names = {(lab.object, lab.part) for lab in gt.scene.labels if lab.id in set(np.unique(ids).tolist())}
        assert ("flask", "neck") in names and ("stirrer", "top_plate") in names
    finally:
        stop.set()
        thread.join(2)
        svc.stop()
        client.close()
        sim_bus.close()


def test_the_camera_stops_when_its_bus_is_closed_without_stop():
    """A service left without stop() (a test, a crashed launcher) must not keep rendering in its
    process: its frames fail on the closed bus and the camera thread ends. A leaked camera of one
    test once rendered on through the rest of a CI suite and starved a timed test."""
    import time

    from resem3d.bus import Bus, BusConfig
    from resem3d.simulator.service import SimulatorConfig, SimulatorService

    sim_bus = Bus(BusConfig(connect=[], listen=["tcp/127.0.0.1:0"]))
    svc = SimulatorService(SimulatorConfig(width=160, height=120, camera_hz=20, robot_visuals="none",
                                           task="flask_onto_stirrer"), sim_bus)
    svc.start()
    try:
        deadline = time.monotonic() + 30
        while svc.stats["frames_out"] < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert svc.stats["frames_out"] >= 2
        assert not sim_bus.closed
        sim_bus.close()
        assert sim_bus.closed
        svc.frame_thread.join(5.0)
        assert not svc.frame_thread.is_alive()
    finally:
        svc.stop()
        sim_bus.close()
