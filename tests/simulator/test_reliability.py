"""The simulator against stale, forged and lost commands: the deadline bound, the
brake, the controller's liveliness, the emergency stop's release, request checks;
in-process over a private bus pair and, for kill -9, over real processes."""

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sapien")

from resem3d import estop  # noqa: E402
from resem3d.bus import Bus, BusConfig, encoding_of, free_loopback_endpoint  # noqa: E402
from resem3d.proto import common_pb2, control_pb2, keys, sensors_pb2, sim_pb2  # noqa: E402
from resem3d.replies import BadRequest, error_kind  # noqa: E402
from resem3d.simulator.engine import EngineConfig, SimEngine  # noqa: E402
from resem3d.simulator.service import (SimulatorConfig, SimulatorService, check_disturb,  # noqa: E402
                                       check_reset, command_horizon_problem)
from resem3d.testing import wait_for  # noqa: E402

HERE = Path(__file__).parent
MOVING = np.array([0.8, -0.6, 0.6, 0.7, -0.8, 0.8, 1.2])


def cmd(stamp, deadline, v=MOVING, lease=0.0):
    return control_pb2.JointVelocityCommand(header=common_pb2.Header(sim_time=stamp), robot="panda",
                                            velocity=list(v), deadline_sim_time=deadline, lease_s=lease)


def test_command_deadlines_are_bounded():
    assert command_horizon_problem(cmd(1.0, 1.12), 1.0, 0.13) == ""
    assert command_horizon_problem(cmd(1.0, 0.0), 1.0, 0.13) == ""          # no deadline: command_timeout_s
    assert "after the command's stamp" in command_horizon_problem(cmd(1.0, 1e12), 1.0, 0.13)
    assert "after the simulator's time" in command_horizon_problem(cmd(5.0, 5.1), 1.0, 0.13)  # forged stamp
    assert "non-finite" in command_horizon_problem(cmd(math.inf, 1.1), 1.0, 0.13)
    assert "non-finite" in command_horizon_problem(cmd(1.0, math.nan), 1.0, 0.13)
    assert command_horizon_problem(cmd(1.0, 1.12, lease=0.04), 1.0, 0.13) == ""
    for lease in (math.nan, math.inf, -0.01, 0.5):
        assert "lease" in command_horizon_problem(cmd(1.0, 1.12, lease=lease), 1.0, 0.13), lease
    with pytest.raises(Exception, match="command_timeout_s"):
        SimulatorConfig(render=False, command_timeout_s=0.25)


def test_reset_and_disturb_requests_are_checked():
    check_reset(sim_pb2.ResetRequest(task="mug_to_plate", seed=3, object_scale=1.5, setting="disturbance"))
    check_reset(sim_pb2.ResetRequest())
    for bad in (sim_pb2.ResetRequest(seed=2 ** 40), sim_pb2.ResetRequest(object_scale=math.nan),
                sim_pb2.ResetRequest(object_scale=9.0), sim_pb2.ResetRequest(setting="chaos"),
                sim_pb2.ResetRequest(task="nope")):
        with pytest.raises(BadRequest):
            check_reset(bad)
    objects = {"mug": None, "plate": None}
    check_disturb(sim_pb2.DisturbRequest(object="mug", distance=0.06, has_direction=True, direction=1.0), objects, 0.5)
    for bad in (sim_pb2.DisturbRequest(distance=1e6), sim_pb2.DisturbRequest(distance=math.nan),
                sim_pb2.DisturbRequest(distance=0.05, has_direction=True, direction=math.inf),
                sim_pb2.DisturbRequest(object="sofa", distance=0.05)):
        with pytest.raises(BadRequest):
            check_disturb(bad, objects, 0.5)


def test_emergency_stop_messages_are_classified():
    assert estop.classify(estop.engage("test")) == (estop.ENGAGE, "")
    assert estop.classify(control_pb2.EmergencyStop(engaged=True)) == (estop.ENGAGE, "")
    assert estop.classify(estop.release()) == (estop.RELEASE, "")
    empty = control_pb2.EmergencyStop()
    empty.ParseFromString(b"")
    assert estop.classify(empty)[0] == ""                                  # an empty payload releases nothing
    assert estop.classify(control_pb2.EmergencyStop(release=True))[0] == ""  # a release needs a stamp
    both = estop.engage()
    both.release = True
    assert estop.classify(both)[0] == ""
    # bit flips of a well-formed engage: none may release; those that change its meaning are refused
    good = estop.engage("operator").SerializeToString()
    rng = np.random.default_rng(100)
    released = 0
    for _ in range(2000):
        b = bytearray(good)
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
        m = control_pb2.EmergencyStop()
        try:
            m.ParseFromString(bytes(b))
        except Exception:
            continue
        released += estop.classify(m)[0] == estop.RELEASE
    assert released == 0


def test_the_brake_stops_the_arm_within_one_control_period():
    sim = SimEngine(EngineConfig(render=False))
    for seed in (100, 101):
        sim.reset("mug_to_plate", seed=seed)
        for _ in range(10):
            sim.step(MOVING)
        assert np.abs(sim.robot.dq).max() > 0.5
        sim.brake()
        sim.step(None)
        assert np.abs(sim.robot.dq).max() < 0.01, seed
        q = sim.robot.q.copy()
        for _ in range(10):
            sim.step(None)
        assert np.abs(sim.robot.q - q).max() < 1e-3          # it holds where it stopped
        sim.step(MOVING)                                     # and moves again on a command
        assert np.abs(sim.robot.dq).max() > 0.1 and not sim.robot.braking


def test_a_brake_asked_for_mid_step_acts_within_that_step():
    """The controller's death noticed while a step runs brakes at the next physics substep, not
    a control period later: the arm is already slower at the end of that step."""
    sim = SimEngine(EngineConfig(render=False, distractors=[0, 0]))
    ends = {}
    for case in ("none", "mid-step"):
        sim.reset("mug_to_plate", seed=100)
        for _ in range(10):
            sim.step(MOVING)
        calls = []

        def brake_now():
            calls.append(1)
            return case == "mid-step" and len(calls) > sim.substeps // 2

        sim.step(MOVING, brake_now=brake_now)
        ends[case] = float(np.abs(sim.robot.dq).max())
        assert bool(sim.robot.braking) == (case == "mid-step") and len(calls) >= sim.substeps // 2
    assert ends["none"] > 0.5 and ends["mid-step"] < 0.5 * ends["none"], ends


@pytest.fixture
def realtime():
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
    yield svc, client, endpoint
    stop.set()
    thread.join(2)
    client.close()
    sim_bus.close()


class States:
    def __init__(self):
        self.items = []
        self.lock = threading.Lock()

    def __call__(self, m):
        with self.lock:
            self.items.append((m.header.sim_time, float(np.abs(np.asarray(m.velocity)).max())))

    def last(self):
        with self.lock:
            return self.items[-1]

    def after(self, t):
        with self.lock:
            return [x for x in self.items if x[0] > t]


def stop_time(states, t0, threshold=0.01):
    """Simulated seconds from t0 to the first state below `threshold` that stays below it."""
    after = states.after(t0)
    for k, (t, v) in enumerate(after):
        if v < threshold and all(w < threshold for _, w in after[k:]):
            return t - t0
    return math.inf


def drive(client, states, stop):
    """Answer every joint state with MOVING, as a controller would, until `stop` is set."""
    pub = client.publisher(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand)

    def run():
        seen = None
        while not stop.is_set():
            t, _ = states.last()
            if t != seen:
                seen = t
                try:
                    pub.put(cmd(t, t + 0.12))
                except Exception:          # its session was closed under it
                    return
            time.sleep(0.005)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_lost_or_silent_controller_and_estop_over_the_bus(realtime):
    svc, client, endpoint = realtime
    states = States()
    client.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, states)
    assert wait_for(lambda: states.items)
    # a forged far deadline is refused
    pub = client.publisher(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand)
    t, _ = states.last()
    before = svc.stats["commands_rejected"]
    pub.put(cmd(t, 1e12))
    assert wait_for(lambda: svc.stats["commands_rejected"] == before + 1)

    # the controller's token goes away (its session closes): the arm brakes at once
    controller = Bus(BusConfig(connect=[endpoint], listen=[]))
    controller.announce(keys.health("controller"))
    assert wait_for(lambda: svc.controller_alive)
    stop = threading.Event()
    thread = drive(controller, states, stop)
    assert wait_for(lambda: states.last()[1] > 0.5)
    t_lost = states.last()[0]
    controller.close()
    assert wait_for(lambda: svc.stats["controller_lost"] == 1)
    assert wait_for(lambda: stop_time(states, t_lost) < math.inf and states.last()[0] > t_lost + 0.5)
    stop.set()
    thread.join(2)
    lost_s = stop_time(states, t_lost)
    assert lost_s <= 0.1 + 1e-6, lost_s

    # a live controller that goes silent: still within its deadline plus the brake
    stop = threading.Event()
    thread = drive(client, states, stop)
    assert wait_for(lambda: states.last()[1] > 0.5)
    stop.set()
    thread.join(2)
    t_silent = states.last()[0]
    assert wait_for(lambda: states.last()[0] > t_silent + 0.6)
    silent_s = stop_time(states, t_silent)
    assert silent_s <= 0.12 + 0.1 + 1e-6, silent_s

    # the emergency stop: empty and unstamped releases change nothing; a proper release does
    estop_pub = client.publisher(keys.estop("panda"), control_pb2.EmergencyStop)
    estop_pub.put(estop.engage("test"))
    assert wait_for(lambda: svc.estop)
    client.session.put(keys.estop("panda"), b"", encoding=encoding_of(control_pb2.EmergencyStop))  # tagged empty
    estop_pub.put(control_pb2.EmergencyStop(release=True))
    estop_pub.put(control_pb2.EmergencyStop(engaged=False))
    assert wait_for(lambda: svc.stats["estop_refused"] >= 3)
    assert svc.estop
    estop_pub.put(estop.release("done"))
    assert wait_for(lambda: not svc.estop)
    print(f"\nbraked after controller loss {lost_s:.3f} s, after silence {silent_s:.3f} s (sim)")


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_leased_command_lapses_in_real_time_only(mode):
    bus = Bus(BusConfig(connect=[], listen=[free_loopback_endpoint()]))
    svc = SimulatorService(SimulatorConfig(render=False, mode=mode), bus)
    svc.start()
    try:
        svc._on_velocity(cmd(0.0, 0.12, lease=0.04))
        assert svc.command is not None and not svc._lease_lapsed()
        time.sleep(0.06)
        assert svc._lease_lapsed() == (mode == "realtime")
        v = svc._velocity_now()
        assert (not v.any()) == (mode == "realtime")
        assert svc.stats["commands_lapsed"] == (mode == "realtime") and svc.stats["commands_expired"] == 0
        svc._on_velocity(cmd(0.0, 0.12))                           # no lease: the deadline alone
        time.sleep(0.06)
        assert not svc._lease_lapsed() and svc._velocity_now().any()
    finally:
        svc.stop()
        bus.close()


def test_a_silent_leaseholder_brakes_on_its_lease_not_its_deadline(realtime):
    """A driver that renews a leased command every 10 ms, then stops, alive: the lease lapses
    before the deadline (0.12 s after the stamp) passes."""
    svc, client, _ = realtime
    states = States()
    client.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, states)
    assert wait_for(lambda: states.items)
    pub = client.publisher(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand)
    stop = threading.Event()

    def renew():
        while not stop.is_set():
            t, _ = states.last()
            pub.put(cmd(t, t + 0.12, lease=0.04))
            time.sleep(0.01)

    thread = threading.Thread(target=renew, daemon=True)
    thread.start()
    assert wait_for(lambda: states.last()[1] > 0.5)
    time.sleep(0.5)
    stop.set()
    thread.join(2)
    t_silent = states.last()[0]
    expired = svc.stats["commands_expired"]
    assert wait_for(lambda: states.last()[0] > t_silent + 0.6)
    stopped_s = stop_time(states, t_silent)
    assert svc.stats["commands_lapsed"] >= 1 and svc.stats["commands_expired"] == expired
    # the bound that proves a brake (as for the deadline); the lease's own figure is the brake bench's
    assert stopped_s <= 0.2 + 1e-6, stopped_s
    print(f"\na silent leaseholder: arm below 0.01 rad/s after {stopped_s:.3f} s of simulated time, "
          f"{svc.stats['commands_lapsed']} lapse(s)")


def test_disturb_and_reset_refusals_over_the_bus(realtime):
    svc, client, _ = realtime
    for req in (sim_pb2.DisturbRequest(distance=1e6), sim_pb2.DisturbRequest(distance=math.nan)):
        reply = client.request(keys.sim("disturb"), req, sim_pb2.DisturbReply)
        assert not reply.ok and error_kind(reply.error) == "bad_request", reply
    reply = client.request(keys.sim("reset"), sim_pb2.ResetRequest(object_scale=math.inf), sim_pb2.ResetReply)
    assert not reply.ok and error_kind(reply.error) == "bad_request" and "object_scale" in reply.error
    garbage = client.session.get(keys.sim("reset"), payload=b"\xff\xff\xff", timeout=5.0)
    replies = [r for r in garbage]
    bad = sim_pb2.ResetReply()
    bad.ParseFromString(replies[0].ok.payload.to_bytes())
    assert not bad.ok and error_kind(bad.error) == "bad_request"
    good = client.request(keys.sim("disturb"), sim_pb2.DisturbRequest(distance=0.05, has_direction=True,
                                                                      direction=0.0), sim_pb2.DisturbReply)
    assert good.ok and math.isfinite(good.pose.position.x)


def test_kill_9_of_the_controller_process_brakes_the_arm(tmp_path):
    """Real processes: the simulator, a stand-in controller; kill -9 the controller mid-motion."""
    endpoint = free_loopback_endpoint()
    hub = Bus(BusConfig(connect=[], listen=[endpoint]))
    env = dict(os.environ, RESEM3D_BUS_CONNECT=endpoint, RESEM3D_BUS_LISTEN="tcp/127.0.0.1:0", RESEM3D_RERUN="0",
               RESEM3D_RUNS_DIR=str(tmp_path), PYTHONPATH=f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("RESEM3D_CONFIG", None)
    sim = subprocess.Popen([sys.executable, "-m", "resem3d.simulator", "--set", "render=false"], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctl = None
    try:
        states = States()
        hub.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, states)
        assert wait_for(lambda: states.items, 60), "the simulator did not start"
        ctl = subprocess.Popen([sys.executable, str(HERE / "fake_controller.py"), endpoint], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        assert ctl.stdout.readline().strip() == b"ready"
        assert wait_for(lambda: states.last()[1] > 0.5, 20)
        time.sleep(0.3)
        t_kill = states.last()[0]
        os.kill(ctl.pid, signal.SIGKILL)
        ctl.wait(5)
        assert wait_for(lambda: states.last()[0] > t_kill + 0.6, 20)
        stopped_s = stop_time(states, t_kill)
        print(f"\nkill -9 of the controller: arm below 0.01 rad/s after {stopped_s:.3f} s of simulated time")
        # the bound that proves a brake, by liveliness or by the command's deadline (horizon 0.13 s, one
        # control period to stop), as in tests/system/test_kill_services.py; the 0.1 s is met when
        # the liveliness notice is quick, not on a loaded machine (0.200 s in one clean-clone suite)
        assert stopped_s <= 0.2 + 1e-6, stopped_s
    finally:
        for p in (ctl, sim):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        hub.close()


def test_a_refused_ground_truth_request_says_why(realtime):
    svc, client, _ = realtime
    gt = client.request(keys.sim("ground_truth"), sim_pb2.GroundTruthRequest(camera="nope", segmentation=True),
                        sim_pb2.GroundTruth)
    assert error_kind(gt.error) == "bad_request" and "no camera" in gt.error
    ok = client.request(keys.sim("ground_truth"), sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruth)
    assert not ok.error and ok.scene.task
