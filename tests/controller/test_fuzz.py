"""The controller under a fuzzed bus: 10,000 forged, garbage, truncated and bit-flipped messages on
each key it subscribes to (joint state, constraints, cost spec, e-stop). Nothing may raise in a
callback, no command may carry a non-finite velocity, a fuzzed message never releases the
emergency stop, and the controller still answers a real state afterwards."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import zenoh

pytest.importorskip("torch")

from resem3d import estop  # noqa: E402
from resem3d.bus import Bus, BusConfig, encoding_of, free_loopback_endpoint  # noqa: E402
from resem3d.controller.costs import default_reach_spec, spec_to_proto  # noqa: E402
from resem3d.controller.service import ControllerConfig, ControllerService  # noqa: E402
from resem3d.fuzz import mutations  # noqa: E402
from resem3d.proto import (common_pb2, constraints_pb2, control_pb2, controller_pb2, keys,  # noqa: E402
                           sensors_pb2)
from resem3d.robots import get_robot  # noqa: E402

N = 10_000
PANDA = get_robot("panda")
FORGED = [math.nan, math.inf, -math.inf, 1e12, -1.0, 1e308]


def _state(q, t, seq):
    return sensors_pb2.JointState(header=common_pb2.Header(sim_time=t, seq=seq), robot="panda",
                                  names=list(PANDA.arm_joint_names), position=list(q))


@pytest.mark.slow
def test_the_controller_survives_a_fuzzed_bus():
    endpoint = free_loopback_endpoint()
    ctl_bus = Bus(BusConfig(connect=[], listen=[endpoint]))
    client = Bus(BusConfig(connect=[endpoint], listen=[]))
    svc = ControllerService(ControllerConfig(robot="panda", rate_hz=30.0), ctl_bus)
    svc.start()
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            stop.wait(svc.tick() or 0.0)

    thread = threading.Thread(target=loop, daemon=True)
    commands = []
    lock = threading.Lock()

    def on_cmd(msg):
        with lock:
            commands.append(msg)

    client.subscribe(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand, on_cmd)
    rng = np.random.default_rng(102)

    def put_all(key, msg_type, payloads):
        enc = encoding_of(msg_type)
        for p in payloads:
            client.session.put(key, p, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)

    try:
        thread.start()
        time.sleep(0.3)
        home = np.array(PANDA.home_q)
        p_home, _ = svc.ctl.arm.tool_pose(home)
        spec = spec_to_proto(default_reach_spec(p_home + [0.1, 0.0, 0.0], id="g"))
        client.put(keys.controller_cost("panda"), spec)
        # joint states: forged times and positions, then garbage derived from real ones
        forged = []
        for k in range(N // 2):
            q = home + rng.normal(0, 0.05, 7)
            t = 0.1 + 0.01 * k
            if k % 3 == 0:
                q[k % 7] = FORGED[k % len(FORGED)]
            elif k % 3 == 1:
                t = FORGED[k % len(FORGED)]
            forged.append(_state(q, t, k).SerializeToString())
        put_all(keys.joint_state("panda"), sensors_pb2.JointState, forged)
        put_all(keys.joint_state("panda"), sensors_pb2.JointState, mutations(rng, forged[:60], N // 2))
        # constraints, cost specs and the e-stop
        cset = constraints_pb2.ConstraintSet(points=[constraints_pb2.ConstraintPoint(
            id="mug/handle", position=common_pb2.Vec3(x=0.5, y=0.0, z=0.2))])
        put_all(keys.constraints("panda", "fuzz"), constraints_pb2.ConstraintSet,
                mutations(rng, [cset.SerializeToString()], N))
        put_all(keys.controller_cost("panda"), controller_pb2.CostSpec, mutations(rng, [spec.SerializeToString()], N))
        client.put(keys.estop("panda"), estop.engage("fuzz"))
        end = time.monotonic() + 10
        while not svc.ctl.estop.engaged and time.monotonic() < end:
            time.sleep(0.01)
        assert svc.ctl.estop.engaged
        seeds = [estop.engage("x").SerializeToString(), control_pb2.EmergencyStop(release=True).SerializeToString(),
                 b"", control_pb2.EmergencyStop(engaged=False, reason="go").SerializeToString()]
        put_all(keys.estop("panda"), control_pb2.EmergencyStop, mutations(rng, seeds, N))
        end = time.monotonic() + 120
        while ctl_bus.counters["messages_in"] < 4 * N and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.5)
        assert ctl_bus.counters["messages_in"] >= 4 * N
        assert ctl_bus.counters["callback_errors"] == 0
        assert svc.ctl.estop.engaged, "a fuzzed message released the emergency stop"
        with lock:
            assert commands and all(np.isfinite(c.velocity).all() for c in commands)
            assert all(math.isfinite(c.header.sim_time) and math.isfinite(c.deadline_sim_time) for c in commands)
        # still alive: a real release and a real state get a real command
        client.put(keys.estop("panda"), estop.release())
        end = time.monotonic() + 10
        while svc.ctl.estop.engaged and time.monotonic() < end:
            time.sleep(0.01)
        assert not svc.ctl.estop.engaged
        client.put(keys.controller_cost("panda"), spec)
        with lock:
            commands.clear()
        for k in range(20):
            client.put(keys.joint_state("panda"), _state(home, 1000.0 + 0.05 * k, 10**6 + k))
            time.sleep(0.05)
        with lock:
            fresh = [c for c in commands if c.header.sim_time >= 1000.0]
        assert fresh and all(np.isfinite(c.velocity).all() and math.isfinite(c.deadline_sim_time) for c in fresh)
        assert any(np.abs(c.velocity).max() > 0 for c in fresh)
        print(f"\nfuzz: {ctl_bus.counters['messages_in']} messages in, {ctl_bus.counters['decode_errors']} did not "
              f"decode, {svc.counts['rejected_states']} states and {svc.counts['rejected_specs']} specs refused")
    finally:
        stop.set()
        thread.join(2)
        svc.stop()
        client.close()
        ctl_bus.close()
