"""The simulator service over a private Zenoh session pair: lockstep, safety, queryables."""

import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("sapien")

from resem3d.bus import Bus, BusConfig  # noqa: E402
from resem3d.proto import common_pb2, control_pb2, keys, sensors_pb2, sim_pb2  # noqa: E402
from resem3d.simulator.service import SimulatorConfig, SimulatorService  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def running():
    port = free_port()
    sim_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    client = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    svc = SimulatorService(SimulatorConfig(render=False, mode="lockstep", lockstep_timeout_s=0.1,
                                           task="flask_onto_stirrer"), sim_bus)
    svc.start()
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            svc.tick()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    time.sleep(0.3)
    yield svc, client
    stop.set()
    thread.join(2)
    client.close()
    sim_bus.close()


def test_lockstep_commands_and_queries(running):
    svc, client = running
    states: list[sensors_pb2.JointState] = []
    clock: list[common_pb2.Header] = []
    got = threading.Event()

    def on_state(msg):
        states.append(msg)
        got.set()

    client.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, on_state)
    client.subscribe(keys.SIM_CLOCK, common_pb2.Header, clock.append)
    pub = client.publisher(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand)
    reply = client.request(keys.sim("reset"), sim_pb2.ResetRequest(task="mug_to_plate", seed=1), sim_pb2.ResetReply)
    assert reply.ok and reply.scene.task == "mug_to_plate"
    names = {o.name for o in reply.scene.objects}
    clutter = {n for n in names if n.startswith("clutter")}
    assert names - clutter == {"mug", "plate"} and 2 <= len(clutter) <= 5   # realistic by default
    mug = next(o for o in reply.scene.objects if o.name == "mug")
    assert "handle" in mug.parts and any(r.name == "handle" for r in mug.regions)

    # drive joint 1 at 0.5 rad/s for 10 lockstep ticks, answering each joint state
    answered = 0
    deadline = time.time() + 20
    start_q = None
    while answered < 10 and time.time() < deadline:
        got.wait(1.0)
        got.clear()
        last = states[-1]
        if start_q is None:
            start_q = np.array(last.position)
        pub.put(control_pb2.JointVelocityCommand(robot="panda", velocity=[0.5, 0, 0, 0, 0, 0, 0],
                                                 header=common_pb2.Header(sim_time=last.header.sim_time),
                                                 deadline_sim_time=last.header.sim_time + 0.1,
                                                 tick=last.header.seq))
        answered += 1
    time.sleep(0.5)
    q = np.array(states[-1].position)
    assert q[0] - start_q[0] > 0.1, (start_q, q)
    assert clock and clock[-1].seq == states[-1].header.seq

    # safety: NaN and wrong count rejected, over-limit clamped
    before = svc.stats["commands_rejected"]
    tick = states[-1].header.seq
    pub.put(control_pb2.JointVelocityCommand(robot="panda", velocity=[float("nan")] * 7, tick=tick))
    pub.put(control_pb2.JointVelocityCommand(robot="panda", velocity=[0.1] * 6, tick=tick))
    time.sleep(0.3)
    assert svc.stats["commands_rejected"] == before + 2
    tick = states[-1].header.seq
    pub.put(control_pb2.JointVelocityCommand(robot="panda", velocity=[50, 0, 0, 0, 0, 0, 0], tick=tick,
                                             header=common_pb2.Header(sim_time=states[-1].header.sim_time),
                                             deadline_sim_time=states[-1].header.sim_time + 0.1))
    time.sleep(0.5)
    assert svc.stats["commands_clamped"] >= 1
    time.sleep(1.5)   # past the deadline: zero velocity
    assert svc.stats["commands_expired"] >= 1
    q1 = np.array(states[-1].position)
    time.sleep(0.5)
    assert np.max(np.abs(np.array(states[-1].position) - q1)) < 5e-3

    ev = client.request(keys.sim("evaluate"), sim_pb2.EvaluateRequest(), sim_pb2.EvaluateReply)
    assert ev.ok and not ev.success and "tilt_deg" in ev.metrics
    d = client.request(keys.sim("disturb"), sim_pb2.DisturbRequest(distance=0.06, has_direction=True,
                                                                    direction=0.0), sim_pb2.DisturbReply)
    assert d.ok and d.object == "mug" and abs(d.displacement.x - 0.06) < 1e-6
    gt = client.request(keys.sim("ground_truth"), sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruth)
    assert gt.scene.task == "mug_to_plate" and not gt.held
    bad = client.request(keys.sim("reset"), sim_pb2.ResetRequest(task="nope"), sim_pb2.ResetReply)
    assert not bad.ok and "unknown task" in bad.error


def test_a_command_after_stop_is_refused_not_raised():
    """Commands still in flight when the service stops (its scene closed) are refused and counted:
    seen in every in-process episode's teardown as an AttributeError in the callback."""
    bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{free_port()}"]))
    try:
        svc = SimulatorService(SimulatorConfig(render=False, mode="lockstep", task="mug_to_plate"), bus)
        svc.start()
        svc.stop()
        before = svc.stats["commands_rejected"]
        svc._on_velocity(control_pb2.JointVelocityCommand(robot="panda", velocity=[0.0] * 7))
        assert svc.stats["commands_rejected"] == before + 1
    finally:
        bus.close()
