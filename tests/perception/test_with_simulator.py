"""Perception on the simulator's own frames, over the bus (skipped where SAPIEN cannot render)."""

import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("sapien")

from resem3d.bus import Bus, BusConfig  # noqa: E402
from resem3d.perception.service import PerceptionConfig, PerceptionService  # noqa: E402
from resem3d.proto import constraints_pb2, keys, perception_pb2, sim_pb2  # noqa: E402

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_extract_refine_track_on_simulator_frames():
    try:
        from resem3d.simulator.service import SimulatorConfig, SimulatorService
        from resem3d.simulator.vulkan import VulkanMissing
    except ImportError as exc:
        pytest.skip(f"simulator not importable: {exc}")
    port = free_port()
    buses = [Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))]
    buses += [Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"])) for _ in range(2)]
    sim_bus, per_bus, client = buses
    stop = threading.Event()
    threads = []
    services = []
    try:
        sim = SimulatorService(SimulatorConfig(task="flask_onto_stirrer", robot_visuals="none", depth_noise=True,
                                               camera_hz=10.0), sim_bus)
        try:
            sim.start()
        except VulkanMissing as exc:
            pytest.skip(str(exc))
        services.append(sim)
        per = PerceptionService(PerceptionConfig(width=640, height=480), per_bus)
        per.start()
        services.append(per)

        def loop(svc):
            while not stop.is_set():
                d = svc.tick()
                stop.wait(0.001 if d is None else max(0.0, d))

        threads = [threading.Thread(target=loop, args=(s,), daemon=True) for s in (sim, per)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 90
        while per.frames_in == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert per.frames_in > 0, per.frame_error
        rep = client.request(keys.perception("extract"), perception_pb2.ExtractRequest(),
                             perception_pb2.ExtractReply, timeout_s=60)
        assert rep.ok, rep.error
        gt = client.request(keys.sim("ground_truth"), sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruth)
        flask = next(o for o in gt.scene.objects if o.name == "flask")
        fx, fy = flask.pose.position.x, flask.pose.position.y
        labs = sorted((l for l in rep.labels if l.has_position),
                      key=lambda l: np.hypot(l.position.x - fx, l.position.y - fy))
        # the flask's opening, refined positionally (circle variant), at its rim
        opening = None
        for lab in labs[:3]:
            ref = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
                label=lab.number, mode=perception_pb2.POSITIONAL, method="circle"), perception_pb2.RefineReply)
            if ref.ok and ref.points[0].position.z > 0.1:
                opening = ref.points[0].position
                break
        assert opening is not None
        assert np.hypot(opening.x - fx, opening.y - fy) < 0.015
        sets = []
        client.subscribe(keys.constraints("panda", "sim"), constraints_pb2.ConstraintSet, sets.append)
        tr = client.request(keys.perception("track"), perception_pb2.TrackRequest(
            task_id="sim", extraction_id=rep.extraction_id,
            points=[constraints_pb2.ConstraintPoint(id=f"l{l.number}", source_label=l.number, pixel_u=l.u,
                                                    pixel_v=l.v) for l in labs[:5]]), perception_pb2.TrackReply)
        assert tr.ok, tr.error
        time.sleep(0.5)
        n0 = len(sets)
        time.sleep(2.0)
        # the stream flows (its rate is a benchmark figure, not a timed test on a shared machine)
        assert len(sets) - n0 >= 5
        assert sum(p.track_state == constraints_pb2.TRACKED for p in sets[-1].points) >= 4
        # the arm was placed in the tracked frames from the simulator's joint states (robot_mask)
        assert per.frames_robot_masked > 0, per.counters()
    finally:
        stop.set()
        for t in threads:
            t.join(2)
        for svc in reversed(services):
            svc.stop()
        for b in reversed(buses):
            b.close()
