"""The controller service in-process over a private Zenoh pair (no router)."""

import math
import socket
import threading
import time

import numpy as np
import pytest

from resem3d import config as cfg
from resem3d.bus import Bus, BusConfig
from resem3d.controller.costs import default_reach_spec, spec_to_proto
from resem3d.controller.service import ControllerConfig, ControllerService
from resem3d.proto import common_pb2, control_pb2, controller_pb2, keys, sensors_pb2
from resem3d.robots import get_robot
from resem3d.testing import wait_for as _wait

PANDA = get_robot("panda")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def buses():
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    a = Bus(BusConfig(connect=[], listen=[endpoint]))
    b = Bus(BusConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"]))   # the scene worker's peer reaches it
    yield a, b
    b.close()
    a.close()


class Rec:
    def __init__(self):
        self.items = []
        self.lock = threading.Lock()

    def __call__(self, msg):
        with self.lock:
            self.items.append(msg)

    def last(self):
        with self.lock:
            return self.items[-1] if self.items else None

    def clear(self):
        with self.lock:
            self.items.clear()


def _state(q, seq, robot="panda", names=PANDA.arm_joint_names, ee=None):
    msg = sensors_pb2.JointState(header=common_pb2.Header(sim_time=0.1 * (seq + 1), seq=seq), robot=robot,
                                 names=list(names), position=list(q))
    if ee is not None:
        msg.ee_pose.position.x, msg.ee_pose.position.y, msg.ee_pose.position.z = ee
        msg.ee_pose.orientation.w = 1.0
    return msg


def test_config_is_validated():
    with pytest.raises(cfg.ConfigError, match="robot"):
        ControllerConfig(robot="kuka")
    with pytest.raises(cfg.ConfigError, match="rate_hz"):
        ControllerConfig(rate_hz=0)
    c = cfg.load(ControllerConfig, "controller", toml={}, env={"RESEM3D_CONTROLLER_RATE_HZ": "20"})
    assert c.rate_hz == 20 and c.step_dt == pytest.approx(0.05)


def test_service_closed_loop_watchdog_estop_and_bad_messages(buses):
    user, svc_bus = buses
    # no lease: this test reads "the last command" after each tick, and a renewal of the one before could be it
    config = ControllerConfig(samples=64, horizon=8, threads=1, command_lease_s=0)
    svc = ControllerService(config, svc_bus)
    svc.start()
    cmds, status = Rec(), Rec()
    user.subscribe(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand, cmds)
    user.subscribe(keys.controller_status("panda"), controller_pb2.ControllerStatus, status)
    state_pub = user.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
    spec_pub = user.publisher(keys.controller_cost("panda"), controller_pb2.CostSpec)
    estop_pub = user.publisher(keys.estop("panda"), control_pb2.EmergencyStop)
    time.sleep(0.3)

    # no joint state yet: watchdog -> zero command, STALE
    svc.tick()
    assert _wait(lambda: status.last() is not None)
    assert status.last().state == controller_pb2.CONTROLLER_STALE_STATE
    assert _wait(lambda: cmds.last() is not None) and not any(cmds.last().velocity)

    # a goal and fresh states: the loop runs and the arm approaches the target
    p_home, _ = svc.ctl.arm.tool_pose(PANDA.home_q)
    target = p_home + np.array([0.1, 0.1, -0.1])
    spec_pub.put(spec_to_proto(default_reach_spec(target, id="reach-1")))
    q = PANDA.home_q.copy()
    time.sleep(0.1)
    for k in range(1, 41):
        state_pub.put(_state(q, k))
        assert _wait(lambda: svc.q is not None and svc.state_seq == k)
        svc.tick()
        assert _wait(lambda: cmds.last() is not None and cmds.last().tick == k)
        cmd = cmds.last()
        assert list(cmd.names) == list(PANDA.arm_joint_names)
        assert cmd.deadline_sim_time == pytest.approx(0.1 * (k + 1) + config.deadline_s)
        assert all(abs(v) <= m + 1e-9 for v, m in zip(cmd.velocity, svc.ctl.u_max))
        q = q + np.array(cmd.velocity) * config.step_dt
    err = np.linalg.norm(svc.ctl.arm.tool_pose(q)[0] - target)
    assert err < 0.03, err
    assert _wait(lambda: status.last().spec_id == "reach-1")
    assert status.last().state in (controller_pb2.CONTROLLER_RUNNING, controller_pb2.CONTROLLER_CONVERGED)

    # the reported tool position agrees with base * FK: no warning; 5 cm off: the status says so
    p_now, _ = svc.ctl.arm.tool_pose(q)
    for k, offset, expect in ((50, 0.0, False), (51, 0.05, True)):
        state_pub.put(_state(q, k, ee=p_now + [0, 0, offset]))
        assert _wait(lambda: svc.state_seq == k)
        status.clear()
        svc.tick()
        assert _wait(lambda: status.last() is not None)
        assert ("base frame mismatch" in status.last().message) == expect, status.last().message
    assert svc.counts["base_mismatch_ticks"] == 1

    # stale state (older than the watchdog): zero command
    time.sleep(config.watchdog_s * 1.5)
    cmds.clear()
    svc.tick()
    assert _wait(lambda: cmds.last() is not None) and not any(cmds.last().velocity)
    assert _wait(lambda: status.last().state == controller_pb2.CONTROLLER_STALE_STATE)

    # bad joint states are dropped and counted
    n0 = svc.counts["rejected_states"]
    state_pub.put(_state([math.nan] * 7, 100))
    state_pub.put(_state(q, 101, names=PANDA.arm_joint_names[:6]))
    state_pub.put(_state(q, 102, robot="ur5e"))
    assert _wait(lambda: svc.counts["rejected_states"] == n0 + 3)
    assert svc.state_seq < 100

    # a bad cost spec is rejected with its reason, the previous goal is kept
    bad = spec_to_proto(default_reach_spec(target, id="bad"))
    bad.terms[0].kind = "teleport"
    spec_pub.put(bad)
    assert _wait(lambda: svc.counts["rejected_specs"] == 1)
    state_pub.put(_state(q, 200))
    assert _wait(lambda: svc.state_seq == 200)
    svc.tick()
    assert _wait(lambda: status.last().state == controller_pb2.CONTROLLER_FAULT)
    assert "teleport" in status.last().message and status.last().spec_id == "reach-1"

    # an iteration that raises: zero command and FAULT, the service keeps running
    real_step = svc.ctl.step
    svc.ctl.step = lambda *a: (_ for _ in ()).throw(RuntimeError("boom"))
    state_pub.put(_state(q, 150))
    assert _wait(lambda: svc.state_seq == 150)
    cmds.clear()
    svc.tick()
    assert _wait(lambda: cmds.last() is not None) and not any(cmds.last().velocity)
    assert _wait(lambda: status.last().state == controller_pb2.CONTROLLER_FAULT and "boom" in status.last().message)
    svc.ctl.step = real_step

    # emergency stop: a zero command at once, and zero until released
    cmds.clear()
    estop_pub.put(control_pb2.EmergencyStop(engaged=True, reason="test"))
    assert _wait(lambda: cmds.last() is not None) and not any(cmds.last().velocity)
    state_pub.put(_state(q, 201))
    assert _wait(lambda: svc.state_seq == 201)
    svc.tick()
    assert _wait(lambda: status.last().state == controller_pb2.CONTROLLER_STOPPED)
    assert not any(cmds.last().velocity)
    svc.stop()


def _reaching_service(buses, config):
    """A started service with a goal 10 cm from home: (service, its commands, the joint-state publisher)."""
    user, svc_bus = buses
    svc = ControllerService(config, svc_bus)
    svc.start()
    cmds = Rec()
    user.subscribe(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand, cmds)
    state_pub = user.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
    spec_pub = user.publisher(keys.controller_cost("panda"), controller_pb2.CostSpec)
    time.sleep(0.3)
    p_home, _ = svc.ctl.arm.tool_pose(PANDA.home_q)
    spec_pub.put(spec_to_proto(default_reach_spec(p_home + [0.1, 0, 0], id="g")))
    assert _wait(lambda: svc.pending_spec is not None)
    return svc, cmds, state_pub


def test_state_triggered_loop_answers_each_state_once(buses):
    config = ControllerConfig(samples=32, horizon=8, threads=1, trigger="state", rate_hz=20)
    svc, cmds, state_pub = _reaching_service(buses, config)
    for k in (1, 2, 3):
        state_pub.put(_state(PANDA.home_q, k))
        svc.tick()                                    # waits for the state, then answers it
        assert _wait(lambda: cmds.last() is not None and cmds.last().tick == k)
        assert any(cmds.last().velocity)
    n = len(cmds.items)
    t = time.monotonic()
    svc.tick()                                        # no new state, still fresh: nothing sent
    assert time.monotonic() - t < 0.2
    time.sleep(0.1)
    assert len(cmds.items) == n or not any(cmds.last().velocity)
    time.sleep(config.watchdog_s)
    svc.tick()                                        # stale now: the watchdog sends zero
    assert _wait(lambda: len(cmds.items) > n) and not any(cmds.last().velocity)
    # lockstep has no wall time to lease in: no lease, no renewal
    assert all(m.lease_s == 0 for m in cmds.items) and svc.counts["renewals"] == 0 and svc.lease is None
    svc.stop()


def test_goal_follows_constraint_points(buses):
    from resem3d.controller.costs import CostSpec, CostTerm
    from resem3d.proto import constraints_pb2

    user, svc_bus = buses
    svc = ControllerService(ControllerConfig(samples=32, horizon=8, threads=1), svc_bus)
    svc.start()
    state_pub = user.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
    spec_pub = user.publisher(keys.controller_cost("panda"), controller_pb2.CostSpec)
    cons_pub = user.publisher(keys.constraints("panda", "task1"), constraints_pb2.ConstraintSet)
    time.sleep(0.3)
    spec = CostSpec(id="follow", terms=(CostTerm(kind="position", weight=10.0, constraint_id="mug/handle",
                                                 offset=(0.0, 0.0, 0.1)),))
    spec_pub.put(spec_to_proto(spec))
    assert _wait(lambda: svc.pending_spec is not None)     # received (under load it may come after the state)
    state_pub.put(_state(PANDA.home_q, 1))
    assert _wait(lambda: svc.state_seq == 1)
    svc.tick()
    assert svc.last.state == controller_pb2.CONTROLLER_WAITING and "mug/handle" in svc.last.message

    def send(xyz, track=constraints_pb2.TRACKED):
        msg = constraints_pb2.ConstraintSet(task_id="task1")
        pt = msg.points.add(id="mug/handle", track_state=track)
        pt.position.x, pt.position.y, pt.position.z = xyz
        cons_pub.put(msg)

    send([0.5, 0.1, 0.2])
    assert _wait(lambda: "mug/handle" in svc.pending_points)
    state_pub.put(_state(PANDA.home_q, 2))
    assert _wait(lambda: svc.state_seq == 2)
    svc.tick()
    assert svc.last.state == controller_pb2.CONTROLLER_RUNNING
    np.testing.assert_allclose(svc.ctl.cost.position_target(), [0.5, 0.1, 0.3], atol=1e-6)
    send([0.9, 0.9, 0.9], track=constraints_pb2.LOST)     # a lost point does not move the goal
    time.sleep(0.2)
    svc.tick()
    np.testing.assert_allclose(svc.ctl.cost.position_target(), [0.5, 0.1, 0.3], atol=1e-6)
    send([0.5, 0.2, 0.2])                                  # a tracked one does
    assert _wait(lambda: "mug/handle" in svc.pending_points)
    svc.tick()
    np.testing.assert_allclose(svc.ctl.cost.position_target(), [0.5, 0.2, 0.3], atol=1e-6)
    svc.stop()


def _wall_frame():
    """A camera at x = 1.2 m looking back along -x at a wall 0.6 m away (the plane x = 0.6)."""
    from resem3d import frames

    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], dtype=float)
    T[:3, 3] = [1.2, 0.0, 0.4]
    depth = np.full((48, 64), 0.6, dtype=np.float32)
    color = np.zeros((48, 64, 3), dtype=np.uint8)
    intr = sensors_pb2.CameraIntrinsics(fx=50, fy=50, cx=32, cy=24, width=64, height=48)
    msg = frames.rgbd_message(color, depth, camera="front", intrinsics=intr, camera_pose=T, sim_time=0.1, seq=0,
                              depth_encoding=common_pb2.DEPTH_F32_M)
    return msg, frames.rgbd_blobs(color, depth)


@pytest.mark.parametrize("process", [False, True], ids=["thread", "process"])
def test_scene_field_from_depth_frames(buses, process):
    from resem3d.controller.scene_field import SceneField
    from resem3d.proto import scene_field_pb2

    user, svc_bus = buses
    # a sparse 64 x 48 frame puts about one point in each voxel: occupied from one point on
    svc = ControllerService(ControllerConfig(samples=32, horizon=8, threads=1, scene_cameras=["front"],
                                             scene_weight=100.0, scene_min_points=1, scene_process=process), svc_bus)
    svc.start()
    try:
        fields = Rec()
        user.subscribe(keys.scene_field("panda"), scene_field_pb2.SceneField, fields)
        state_pub = user.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
        rgbd_pub = user.publisher(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame)
        msg, blobs = _wall_frame()
        # the sensors stream, as they do: the worker (a process starting up) takes the first ones it hears
        deadline = time.monotonic() + 60.0
        while fields.last() is None and time.monotonic() < deadline:
            state_pub.put(_state(PANDA.home_q, 0))
            rgbd_pub.put(msg, blobs=blobs)
            time.sleep(0.2)
        assert fields.last() is not None
        field = SceneField.from_proto(fields.last())
        assert field.n_points > 0 and fields.last().robot == "panda"
        assert abs(field.distance(np.array([0.45, 0.0, 0.4])) - 0.15) < 0.02
        assert _wait(lambda: svc.counts["scene_fields"] >= 1)
        assert svc.ctl.scene is None
        svc.tick()
        assert svc.ctl.scene is not None
        # a goal that touches the wall: its points leave the field
        goal = spec_to_proto(default_reach_spec((0.5, 0.0, 0.4), id="touch", scene_exempt=((0.6, 0.0, 0.4),)))
        cost_pub = user.publisher(keys.controller_cost("panda"), controller_pb2.CostSpec)
        deadline = time.monotonic() + 30.0
        while fields.last().n_object_points == 0 and time.monotonic() < deadline:
            cost_pub.put(goal)
            rgbd_pub.put(msg, blobs=blobs)
            time.sleep(0.2)
        assert fields.last().n_object_points > 0
        if process:                         # a worker that dies is started again
            first = svc.scene_proc
            first.kill()
            first.wait(5.0)
            svc._scene_watched_s = 0.0
            svc.tick()
            assert svc.counts["scene_worker_exits"] == 1 and svc.scene_proc is not None
            assert svc.scene_proc.pid != first.pid and svc.scene_proc.poll() is None
    finally:
        svc.stop()
    if process:                             # and a stopped controller leaves no worker behind
        assert svc.scene_proc is None


def test_a_bad_scene_field_is_dropped(buses):
    from resem3d.proto import scene_field_pb2

    user, svc_bus = buses
    svc = ControllerService(ControllerConfig(samples=32, horizon=8, threads=1, scene_weight=30.0,
                                             scene_process=False), svc_bus)
    svc.start()
    try:
        pub = user.publisher(keys.scene_field("panda"), scene_field_pb2.SceneField)
        time.sleep(0.3)
        pub.put(scene_field_pb2.SceneField(robot="panda", voxel=0.03, size_x=2, size_y=2, size_z=2,
                                           distance_f16=b"\0" * 10))       # 5 voxels' bytes for 8
        assert _wait(lambda: svc.counts["scene_rejected"] == 1)
        assert svc.pending_field is None and svc.counts["scene_fields"] == 0
    finally:
        svc.stop()


def test_rate_trigger_keeps_its_schedule_when_wake_ups_are_late(buses):
    """Each tick is due one period after the one before: a thread that wakes 10 ms late every time still
    ticks at rate_hz (one period after each tick's start would give 1 / (period + 10 ms): 13 Hz of 15)."""
    _, svc_bus = buses
    svc = ControllerService(ControllerConfig(samples=32, horizon=8, threads=1, rate_hz=15.0), svc_bus)
    svc.start()
    try:
        svc.tick()
        n, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < 2.0:
            time.sleep(svc.tick() + 0.010)
            n += 1
        assert 28 <= n <= 31, n
        # far behind (a stall of 3 periods): the schedule starts again from now, no burst of ticks at 0 s
        time.sleep(0.2)
        assert svc.tick() > 0.05
    finally:
        svc.stop()


def test_the_scene_worker_reads_the_touched_objects_from_the_goal():
    from resem3d.controller.scene_worker import SceneFieldWorker

    worker = SceneFieldWorker(ControllerConfig(scene_weight=30.0), bus=None)
    msg = spec_to_proto(default_reach_spec((0.5, 0.0, 0.2), scene_exempt=((0.5, 0.1, 0.1),)))
    b = msg.scene_exempt_box.add()
    b.lo.x, b.lo.y, b.lo.z, b.hi.x, b.hi.y, b.hi.z = 0.4, -0.1, 0.0, 0.5, 0.1, 0.2
    msg.scene_exempt.add(x=math.nan, y=0.0, z=0.0)          # dropped
    worker.on_cost_spec(msg)
    points, boxes = worker.objects
    np.testing.assert_allclose(points, [[0.5, 0.1, 0.1]])
    assert boxes == [((0.4, -0.1, 0.0), (0.5, 0.1, 0.2))]
    worker.on_cost_spec(controller_pb2.CostSpec())              # a hold: nothing touched
    assert len(worker.objects[0]) == 0 and worker.objects[1] == []


def test_the_command_lease_renews_the_newest_command_until_its_deadline():
    from resem3d.controller.service import CommandLease

    lease = CommandLease(0.04, 0.01)
    assert lease.renewal(5, 1.0) is None                          # nothing sent yet
    sent = lease.command(control_pb2.JointVelocityCommand(
        header=common_pb2.Header(sim_time=1.0, wall_time_ns=10**9, seq=4), velocity=[0.1] * 7,
        deadline_sim_time=1.12, tick=20))
    assert sent.lease_s == pytest.approx(0.04)
    copy = lease.renewal(5, 1.05, now_ns=10**9 + 20_000_000)
    assert copy.header.seq == 5 and copy.header.wall_time_ns == 10**9 + 20_000_000
    assert (copy.tick, copy.deadline_sim_time, copy.header.sim_time, list(copy.velocity), copy.lease_s) == \
        (20, pytest.approx(1.12), pytest.approx(1.0), [pytest.approx(0.1)] * 7, pytest.approx(0.04))
    assert lease.renewal(6, 1.13, now_ns=10**9 + 30_000_000) is None      # the states passed its deadline
    assert lease.renewal(6, 1.05, now_ns=10**9 + 130_000_000) is None     # no new state for its whole span
    with pytest.raises(cfg.ConfigError, match="lease_renew_s"):
        ControllerConfig(command_lease_s=0.04, lease_renew_s=0.03)
    with pytest.raises(cfg.ConfigError, match="command_lease_s"):
        ControllerConfig(command_lease_s=0.5)


def test_the_service_renews_its_commands_lease_between_iterations(buses):
    config = ControllerConfig(samples=32, horizon=8, threads=1)
    svc, cmds, state_pub = _reaching_service(buses, config)
    state_pub.put(_state(PANDA.home_q, 1))
    assert _wait(lambda: svc.state_seq == 1)
    svc.tick()
    assert _wait(lambda: len(cmds.items) >= 4)                      # the command and its renewals
    time.sleep(0.2)                                                 # past its deadline's span: no more
    with cmds.lock:
        got = list(cmds.items)
    first = got[0]
    assert first.lease_s == pytest.approx(config.command_lease_s) and any(first.velocity)
    assert all((m.tick, list(m.velocity), m.deadline_sim_time) == (first.tick, list(first.velocity),
                                                                    first.deadline_sim_time) for m in got)
    assert len({m.header.seq for m in got}) == len(got)
    span_s = config.deadline_s
    assert 3 <= len(got) - 1 <= span_s / config.lease_renew_s + 1, len(got)
    assert svc.counts["renewals"] == len(got) - 1
    svc.stop()
