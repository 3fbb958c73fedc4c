"""10,000 fuzzed, truncated, bit-flipped and forged messages on each key the reasoner
subscribes to (joint state, sim clock, episode, controller status, a task's constraints),
over a private bus pair: no callback fails, and the clock stays where the real stream puts it."""

import math
import time

import numpy as np
import pytest
import zenoh

from resem3d.bus import Bus, BusConfig, encoding_of, free_loopback_endpoint
from resem3d.fuzz import mutations
from resem3d.proto import common_pb2, constraints_pb2, controller_pb2, episode_pb2, keys, sensors_pb2
from resem3d.reasoner.service import BusController, BusWorld, ReasonerConfig

N = 10_000
FORGED_TIMES = [math.inf, -math.inf, math.nan, 1e12, -5.0, 1e308, 0.0]


@pytest.mark.slow
def test_the_reasoner_survives_a_fuzzed_bus():
    endpoint = free_loopback_endpoint()
    mine = Bus(BusConfig(connect=[], listen=[endpoint]))
    other = Bus(BusConfig(connect=[endpoint], listen=[]))
    rng = np.random.default_rng(101)
    try:
        config = ReasonerConfig()
        world = BusWorld(mine, config)
        BusController(mine, config, world)
        world.follow_task("fuzz")
        time.sleep(0.5)
        clock = other.publisher(keys.SIM_CLOCK, common_pb2.Header)
        t = 5.0
        for _ in range(4):
            clock.put(common_pb2.Header(sim_time=t, wall_time_ns=time.time_ns()))
            t += 0.05
        end = time.monotonic() + 10
        while world.time() < 5.1 and time.monotonic() < end:
            time.sleep(0.01)
        assert world.time() == pytest.approx(5.15)
        seeds = {
            keys.SIM_CLOCK: (common_pb2.Header, [common_pb2.Header(sim_time=x, wall_time_ns=time.time_ns())
                                                  for x in FORGED_TIMES]),
            keys.joint_state("panda"): (sensors_pb2.JointState, [sensors_pb2.JointState(
                header=common_pb2.Header(sim_time=x), position=[x] * 7) for x in FORGED_TIMES]),
            keys.SIM_EPISODE: (episode_pb2.Episode, [episode_pb2.Episode(episode=0, start_wall_ns=1),
                                                     episode_pb2.Episode(episode=2 ** 31, start_wall_ns=2 ** 62)]),
            keys.controller_status("panda"): (controller_pb2.ControllerStatus, [controller_pb2.ControllerStatus(
                spec_id="x", state=controller_pb2.CONTROLLER_RUNNING)]),
            keys.constraints("panda", "fuzz"): (constraints_pb2.ConstraintSet, [constraints_pb2.ConstraintSet(
                task_id="fuzz", points=[constraints_pb2.ConstraintPoint(id="a/b", position=common_pb2.Vec3(
                    x=math.nan, y=math.inf, z=1e308))])]),
        }
        for key, (msg_type, msgs) in seeds.items():
            good = [m.SerializeToString() for m in msgs]
            payloads = [good[k % len(good)] for k in range(N // 2)] + mutations(rng, good, N // 2)
            enc = encoding_of(msg_type)
            for p in payloads:
                other.session.put(key, p, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)
        end = time.monotonic() + 60
        while mine.counters["messages_in"] < 4 + 5 * N and time.monotonic() < end:
            time.sleep(0.05)
        assert mine.counters["messages_in"] >= 4 + 5 * N
        assert mine.counters["callback_errors"] == 0
        now = world.time()
        assert math.isfinite(now) and 5.15 - 1e-9 <= now <= 5.15 + config.clock_max_jump_s
        # the real stream goes on (a forged Episode may have unsynced the clock: 3 samples resync it)
        for k in (1, 2, 3):
            clock.put(common_pb2.Header(sim_time=now + 0.05 * k, wall_time_ns=time.time_ns()))
        end = time.monotonic() + 10
        while world.time() < now + 0.14 and time.monotonic() < end:
            time.sleep(0.01)
        assert world.time() == pytest.approx(now + 0.15)
        print(f"\nfuzz: {mine.counters['messages_in']} messages in, {mine.counters['decode_errors']} did not decode, "
              f"clock refused {world.clock_counters()}")
    finally:
        other.close()
        mine.close()
