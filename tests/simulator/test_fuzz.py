"""10,000 fuzzed, truncated, bit-flipped and forged messages on each key the simulator
subscribes to (joint commands, gripper, e-stop), over a private bus pair: nothing
crashes, no callback fails, the arm stays finite, a forged deadline, stamp or value never
drives it, and nothing but an explicit release releases the emergency stop. (A random bit
flip can make a valid command, which the simulator cannot tell from the controller's:
that is for the bus's access control, tests/foundation/test_access_control.py.)"""

import math
import threading
import time

import numpy as np
import pytest
import zenoh

pytest.importorskip("sapien")

from resem3d import estop  # noqa: E402
from resem3d.bus import Bus, BusConfig, encoding_of, free_loopback_endpoint  # noqa: E402
from resem3d.fuzz import mutations  # noqa: E402
from resem3d.proto import common_pb2, control_pb2, keys, sensors_pb2  # noqa: E402
from resem3d.simulator.service import SimulatorConfig, SimulatorService  # noqa: E402

N = 10_000
FORGED = [math.nan, math.inf, -math.inf, 1e12, -1.0, 1e308]


@pytest.mark.slow
def test_the_simulator_survives_a_fuzzed_bus():
    endpoint = free_loopback_endpoint()
    sim_bus = Bus(BusConfig(connect=[], listen=[endpoint]))
    client = Bus(BusConfig(connect=[endpoint], listen=[]))
    svc = SimulatorService(SimulatorConfig(render=False, mode="realtime"), sim_bus)
    svc.start()
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            stop.wait(svc.tick() or 0.0)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    states = []
    client.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, states.append)
    rng = np.random.default_rng(100)
    try:
        end = time.monotonic() + 10
        while not states and time.monotonic() < end:
            time.sleep(0.01)
        assert states
        q0 = np.array(states[-1].position)

        def put_all(key, msg_type, payloads):
            enc = encoding_of(msg_type)
            for p in payloads:
                client.session.put(key, p, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)

        # joint commands: forged deadlines and stamps (each must be refused) ...
        t = states[-1].header.sim_time
        forged = []
        for k in range(N // 2):
            v = rng.uniform(-1, 1, 7)
            stamp, deadline = t, t + 0.1
            which = k % 4
            if which == 0:
                deadline = FORGED[k % len(FORGED)]
            elif which == 1:
                stamp = FORGED[k % len(FORGED)]
            elif which == 2:
                v[k % 7] = FORGED[k % 3]                     # NaN or inf velocity
            else:
                stamp, deadline = t + 100.0, t + 100.1       # a stamp from the future
            forged.append(control_pb2.JointVelocityCommand(header=common_pb2.Header(sim_time=stamp), robot="panda",
                                                           velocity=list(v), deadline_sim_time=deadline))
        before = svc.stats["commands_rejected"]
        put_all(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand,
                [m.SerializeToString() for m in forged])
        end = time.monotonic() + 60
        while svc.stats["commands_in"] < N // 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert svc.stats["commands_in"] >= N // 2
        assert svc.stats["commands_rejected"] - before == N // 2        # every forged one refused
        time.sleep(0.2)
        assert np.abs(np.array(states[-1].position) - q0).max() < 1e-3  # and the arm did not move
        # ... and garbage derived from them
        put_all(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand,
                mutations(rng, [m.SerializeToString() for m in forged[:50]], N // 2))
        # gripper
        grip = [control_pb2.GripperCommand(robot="panda", action=a).SerializeToString() for a in (1, 2)]
        put_all(keys.cmd_gripper("panda"), control_pb2.GripperCommand, mutations(rng, grip, N))
        # the e-stop: engaged, then 10,000 mutations of engage, unstamped releases and empty messages
        client.put(keys.estop("panda"), estop.engage("fuzz"))
        end = time.monotonic() + 10
        while not svc.estop and time.monotonic() < end:
            time.sleep(0.01)
        assert svc.estop
        seeds = [estop.engage("x").SerializeToString(), control_pb2.EmergencyStop(release=True).SerializeToString(),
                 b"", control_pb2.EmergencyStop(engaged=False, reason="go").SerializeToString()]
        put_all(keys.estop("panda"), control_pb2.EmergencyStop, mutations(rng, seeds, N))
        end = time.monotonic() + 60
        while sim_bus.counters["messages_in"] < 3 * N and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.5)
        assert svc.estop, "a fuzzed message released the emergency stop"
        n_before = len(states)
        time.sleep(0.5)
        assert len(states) > n_before                                   # still stepping
        last = states[-1]
        assert math.isfinite(last.header.sim_time) and np.all(np.isfinite(last.position))
        assert sim_bus.counters["callback_errors"] == 0
        assert sim_bus.counters["messages_in"] >= 3 * N
        print(f"\nfuzz: {sim_bus.counters['messages_in']} messages in, {sim_bus.counters['decode_errors']} did not "
              f"decode, {svc.stats['commands_rejected']} commands and {svc.stats['estop_refused']} e-stops refused")
    finally:
        stop.set()
        thread.join(2)
        client.close()
        sim_bus.close()
