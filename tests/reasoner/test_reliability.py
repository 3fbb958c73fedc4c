"""The reasoner against forged and failing peers: the clock (SimClock, BusWorld over a
private bus pair), bad task requests, and lost services."""

import math
import threading
import time

import pytest

from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
from resem3d.proto import common_pb2, episode_pb2, keys, sensors_pb2, tasks_pb2
from resem3d.reasoner.service import BusWorld, ReasonerConfig, SimClock


def feed(clock, times):
    return [clock.offer(t) for t in times]


def test_clock_syncs_on_a_consistent_stream_and_refuses_forged_times():
    c = SimClock(max_jump_s=0.5, sync_count=3)
    feed(c, [1e9])                                 # one forged sample cannot capture an unsynced clock
    assert not c.synced and c.now == 0.0
    feed(c, [10.0, 10.05, 10.1])
    assert c.synced and c.now == pytest.approx(10.1)
    assert c.offer(math.inf) == "nonfinite" and c.offer(math.nan) == "nonfinite" and c.offer(-1.0) == "nonfinite"
    assert c.offer(1e6) == "jump" and c.offer(10.0) == "backwards"
    assert c.now == pytest.approx(10.1)
    assert c.offer(10.15) == "" and c.now == pytest.approx(10.15)
    assert c.offer(10.15) == ""                    # a repeat is no change
    assert c.rejected == {"nonfinite": 3, "backwards": 1, "jump": 1}


def test_clock_restarts_at_a_reset_only():
    c = SimClock(max_jump_s=0.5, sync_count=3)
    feed(c, [5.0, 5.05, 5.1])
    c.restart(0.0)                                 # our own reset: its reply says where the clock is
    assert c.synced and c.now == 0.0 and c.offer(0.05) == "" and c.now == 0.05
    c.restart(None)                                # someone else's reset: resync on the stream
    assert c.offer(math.inf) == "nonfinite" and not c.synced
    feed(c, [0.0, 0.05, 0.1])
    assert c.synced and c.now == pytest.approx(0.1)


def test_a_forged_clock_on_the_bus_does_not_move_the_reasoners_time():
    endpoint = free_loopback_endpoint()
    mine = Bus(BusConfig(connect=[], listen=[endpoint]))
    other = Bus(BusConfig(connect=[endpoint], listen=[]))
    try:
        world = BusWorld(mine, ReasonerConfig())
        clock = other.publisher(keys.SIM_CLOCK, common_pb2.Header)
        state = other.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
        episode = other.publisher(keys.SIM_EPISODE, episode_pb2.Episode)
        time.sleep(0.5)
        episode.put(episode_pb2.Episode(episode=0))
        t = 3.0
        for _ in range(5):
            clock.put(common_pb2.Header(sim_time=t, wall_time_ns=time.time_ns()))
            t += 0.05
        deadline = time.monotonic() + 5
        while world.time() < 3.1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert world.time() == pytest.approx(3.2)
        for forged in (math.inf, math.nan, 1e12, -5.0, 0.0):
            clock.put(common_pb2.Header(sim_time=forged, wall_time_ns=time.time_ns()))
            state.put(sensors_pb2.JointState(header=common_pb2.Header(sim_time=forged, wall_time_ns=time.time_ns())))
        clock.put(common_pb2.Header(sim_time=3.25, wall_time_ns=time.time_ns()))
        deadline = time.monotonic() + 5
        while world.time() < 3.24 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert world.time() == pytest.approx(3.25)      # the real stream goes on being taken
        counts = world.clock_counters()
        assert counts["clock_rejected_nonfinite"] == 3 and counts["clock_rejected_jump"] == 1
        assert counts["clock_rejected_backwards"] == 1
        # a reset someone else asked for (a new episode): the clock follows the new episode's stream
        episode.put(episode_pb2.Episode(episode=1, start_wall_ns=time.time_ns()))
        time.sleep(0.3)
        t = 0.0
        for _ in range(4):
            clock.put(common_pb2.Header(sim_time=t, wall_time_ns=time.time_ns()))
            t += 0.05
        deadline = time.monotonic() + 5
        while world.time() > 1.0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert world.time() == pytest.approx(0.15)
    finally:
        other.close()
        mine.close()


class FakeReasoner:
    """A reasoner on the bus that accepts a task and then publishes `then` (a list of TaskStatus)."""

    def __init__(self, endpoint, then, delay_s=0.0, announce=True):
        self.bus = Bus(BusConfig(connect=[], listen=[endpoint]))
        self.pub = self.bus.publisher(keys.task_status("panda"), tasks_pb2.TaskStatus)
        self.then = then
        self.requests = 0
        if announce:
            self.bus.announce(keys.health("reasoner"))

        def declare():
            time.sleep(delay_s)
            self.bus.queryable(keys.REASONER_TASK, tasks_pb2.TaskRequest, tasks_pb2.TaskStatus, self.handle)

        threading.Thread(target=declare, daemon=True).start()

    def handle(self, req):
        self.requests += 1

        def later():
            time.sleep(0.3)
            for st in self.then:
                if st is None:
                    self.bus.close()          # the reasoner dies
                    return
                st.task_id = req.task_id
                self.pub.put(st)
                time.sleep(0.1)

        threading.Thread(target=later, daemon=True).start()
        return tasks_pb2.TaskStatus(task_id=req.task_id, state=tasks_pb2.PENDING)


def run_cli(endpoint, capsys, *extra):
    from resem3d.reasoner.cli_task import main as task_main

    code = task_main(["run", "Open the drawer.", "--id", "c1", "--timeout", "20", "--connect", endpoint, *extra])
    return code, capsys.readouterr()


def test_task_run_exits_non_zero_with_the_lost_service(capsys):
    endpoint = free_loopback_endpoint()
    lost = tasks_pb2.TaskStatus(state=tasks_pb2.FAILED, failure=tasks_pb2.SERVICE_LOST,
                                message="SERVICE_LOST: controller")
    fake = FakeReasoner(endpoint, [tasks_pb2.TaskStatus(state=tasks_pb2.RUNNING), lost])
    try:
        code, out = run_cli(endpoint, capsys)
    finally:
        fake.bus.close()
    assert code == 1 and "resem3d task: failed: SERVICE_LOST: controller" in out.err, out


def test_task_run_notices_a_dead_reasoner(capsys):
    endpoint = free_loopback_endpoint()
    fake = FakeReasoner(endpoint, [tasks_pb2.TaskStatus(state=tasks_pb2.RUNNING), None])
    t0 = time.monotonic()
    code, out = run_cli(endpoint, capsys)
    assert code == 1 and "SERVICE_LOST: reasoner" in out.err, out
    assert time.monotonic() - t0 < 10
    fake.bus.close()


def test_task_run_waits_for_a_reasoner_that_is_starting(capsys):
    endpoint = free_loopback_endpoint()
    fake = FakeReasoner(endpoint, [tasks_pb2.TaskStatus(state=tasks_pb2.SUCCEEDED)], delay_s=1.5)
    try:
        code, out = run_cli(endpoint, capsys, "--request-timeout", "8")
    finally:
        fake.bus.close()
    assert code == 0 and "task c1 accepted" in out.out, out
    assert fake.requests == 1
