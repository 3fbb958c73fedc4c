"""Controller and simulator services together over Zenoh (lockstep, physics only, no rendering)."""

import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("sapien")

from resem3d.bus import Bus, BusConfig  # noqa: E402
from resem3d.controller.costs import default_reach_spec, spec_to_proto  # noqa: E402
from resem3d.controller.service import ControllerConfig, ControllerService  # noqa: E402
from resem3d.proto import controller_pb2, keys, sensors_pb2  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_reaches_a_target_in_the_simulator(robot):
    from resem3d.simulator.engine import TABLE_TOP
    from resem3d.simulator.service import SimulatorConfig, SimulatorService

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    router = Bus(BusConfig(mode="router", connect=[], listen=[endpoint]))
    sim_bus, ctl_bus = Bus(BusConfig(connect=[endpoint])), Bus(BusConfig(connect=[endpoint]))
    yaw = np.pi if robot == "ur5e" else 0.0      # the simulator's UR5e base faces the table
    sim = SimulatorService(SimulatorConfig(robot=robot, render=False, cameras=[], mode="lockstep",
                                           lockstep_timeout_s=0.2), sim_bus)
    ctl = ControllerService(ControllerConfig(robot=robot, trigger="state", rate_hz=20, dt=0.05, samples=256,
                                             base_position=[0, 0, TABLE_TOP],
                                             base_orientation=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]), ctl_bus)
    states, status = [], []
    router.subscribe(keys.joint_state(robot), sensors_pb2.JointState, states.append)
    router.subscribe(keys.controller_status(robot), controller_pb2.ControllerStatus, status.append)
    stop = threading.Event()
    try:
        sim.start()
        ctl.start()

        def loop(svc):
            while not stop.is_set():
                time.sleep(svc.tick() or 0.0)

        threads = [threading.Thread(target=loop, args=(svc,), daemon=True) for svc in (sim, ctl)]
        for t in threads:
            t.start()
        end = time.monotonic() + 10
        while not (states and status) and time.monotonic() < end:
            time.sleep(0.05)
        assert states and status
        e = states[-1].ee_pose.position
        target = np.array([e.x, e.y, e.z]) + [0.1, -0.1, -0.08]
        router.publisher(keys.controller_cost(robot), controller_pb2.CostSpec).put(
            spec_to_proto(default_reach_spec(target, id="reach")))
        end = time.monotonic() + 20
        err = np.inf
        while time.monotonic() < end:
            time.sleep(0.1)
            e = states[-1].ee_pose.position
            err = np.linalg.norm(np.array([e.x, e.y, e.z]) - target)
            if status[-1].state == controller_pb2.CONTROLLER_CONVERGED and err < 0.015:
                break
        assert status[-1].state == controller_pb2.CONTROLLER_CONVERGED and err < 0.015, (status[-1], err)
        assert ctl.counts["base_mismatch_ticks"] == 0 and ctl.counts["rejected_states"] == 0
    finally:
        stop.set()
        time.sleep(0.3)
        ctl.stop()
        sim.stop()
        for b in (ctl_bus, sim_bus, router):
            b.close()
