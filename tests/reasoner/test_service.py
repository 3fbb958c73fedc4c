"""The reasoner's bus adapter: message conversions, the oracle's ground truth
from simulator messages, and a whole task over a private Zenoh session pair
against a fake robot, perception and simulator."""

import socket
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from resem3d.bus import Bus, BusConfig
from resem3d.proto import common_pb2, constraints_pb2, control_pb2, controller_pb2, keys, perception_pb2
from resem3d.proto import sensors_pb2, sim_pb2, tasks_pb2
from resem3d.reasoner.costs import CostSpec, axis_cost, orientation_cost, reach_cost
from resem3d.reasoner.program import Status, SubtaskState
from resem3d.reasoner.service import (ReasonerConfig, ReasonerService, SimGroundTruth, cost_spec_to_proto,
                                      fit_affine, grid_affine, status_to_proto, task_options)
from resem3d import config as cfg


def test_cost_spec_matches_the_controllers_wire_contract():
    spec_from_proto = pytest.importorskip("resem3d.controller.costs").spec_from_proto   # needs torch
    spec = 10 * reach_cost([0.1, 0.2, 0.3]) + 2 * orientation_cost([0, 1, 0, 0]) + \
        0.05 * axis_cost([0, 0, 0.2], [0, 0, -1], 135)
    theirs = spec_from_proto(cost_spec_to_proto(spec, "s1"))
    assert theirs.id == "s1" and [t.kind for t in theirs.terms] == ["position", "orientation", "axis"]
    assert theirs.terms[0].target == (0.1, 0.2, 0.3) and theirs.terms[0].weight == 10
    assert theirs.terms[1].target == (0.0, 1.0, 0.0, 0.0)
    assert theirs.terms[2].axis == (0.0, 0.0, 1.0) and theirs.terms[2].world_axis == (0.0, 0.0, -1.0)
    assert theirs.terms[2].angle == 135
    assert theirs.scene_exempt == ()
    # the objects' points for the scene term's exemption: finite ones only, at most the controller's 64
    pts = [np.array([0.5, 0.1, 0.05]), np.array([np.nan, 0.0, 0.0])] + [np.array([0.4, 0.0, 0.1])] * 70
    theirs = spec_from_proto(cost_spec_to_proto(spec, "s2", exempt=pts))
    assert theirs.scene_exempt[0] == (0.5, 0.1, 0.05) and len(theirs.scene_exempt) == 63


def test_status_to_proto():
    st = Status("t", "Open the drawer.", state="FAILED", stage="execution", failure="RETRY_BUDGET", message="m",
                subtasks=[SubtaskState(0, "open the gripper", state="FAILED", attempts=2, failure="PRECONDITION")])
    msg = status_to_proto(st, 1.5)
    assert msg.state == tasks_pb2.FAILED and msg.failure == tasks_pb2.RETRY_BUDGET and msg.header.sim_time == 1.5
    assert msg.subtasks[0].failure == tasks_pb2.PRECONDITION and msg.subtasks[0].attempts == 2


def test_fit_affine():
    cells = [perception_pb2.GridLabel(number=1, canvas_x=80, canvas_y=80, u=10, v=20),
             perception_pb2.GridLabel(number=2, canvas_x=240, canvas_y=400, u=14, v=28)]
    a = fit_affine(cells)
    assert np.allclose(a.to_image(80, 80), (10, 20)) and np.allclose(a.to_image(240, 400), (14, 28))
    assert fit_affine(cells[:1]) is None


def _cells(canvas, scale=(0.1, 0.1), offset=(50.0, 20.0)):
    return [perception_pb2.GridLabel(number=i + 1, canvas_x=x, canvas_y=y, u=scale[0] * x + offset[0],
                                     v=scale[1] * y + offset[1]) for i, (x, y) in enumerate(canvas)]


def test_fit_affine_of_one_row_of_cells_takes_the_other_axis_scale():
    """A thin lever seen along its length: its labels lie in one row, all at one canvas y (the
    per-axis fit had no y scale and the refinement failed on the missing map)."""
    a = fit_affine(_cells([(80, 300), (240, 300), (400, 300)]))
    assert a is not None and np.isclose(a.scale_y, 0.1) and np.isclose(a.scale_x, 0.1)
    for x, y in [(80, 300), (560, 620), (0, 0)]:
        assert np.allclose(a.to_image(x, y), (0.1 * x + 50, 0.1 * y + 20))
    col = fit_affine(_cells([(320, 100), (320, 260), (320, 420)]))    # one column
    assert np.allclose(col.to_image(100, 500), (60, 70))


def test_grid_affine_takes_the_replys_exact_map_even_for_a_single_label():
    one = _cells([(320, 300)])
    reply = perception_pb2.RefineReply(ok=True, grid_labels=one, grid_map=perception_pb2.GridMap(
        left=200, top=100, scale_x=0.1, scale_y=0.12, offset_x=20, offset_y=245))
    a = grid_affine(reply)
    assert np.allclose(a.to_image(20, 245), (200, 100)) and np.allclose(a.to_image(120, 345), (210, 112))
    assert grid_affine(perception_pb2.RefineReply(ok=True, grid_labels=one)) is None   # no map, one label


def test_fit_affine_of_labels_close_together_fits_one_scale_over_both_axes():
    a = fit_affine(_cells([(150, 300), (170, 330)]))    # two labels either side of a cell border
    assert np.allclose(a.to_image(400, 100), (90, 30))
    assert fit_affine(_cells([(150, 300), (150, 300)])) is None


def test_config_needs_an_endpoint_for_openai():
    with pytest.raises(cfg.ConfigError, match="openai_base_url"):
        ReasonerConfig(planner="openai")
    ReasonerConfig(vision="openai", openai_base_url="http://127.0.0.1:1/v1")


# -- a small world seen from above ---------------------------------------------------
W, H = 160, 120
FX = 200.0
CAM_T = np.array([0.5, -0.2, 1.0])     # looking straight down: camera z = -world z, camera y = -world y


def project(p):
    x, y, z = p
    return FX * (x - CAM_T[0]) / (CAM_T[2] - z) + W / 2, FX * (-(y - CAM_T[1])) / (CAM_T[2] - z) + H / 2


def png(mask):
    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    return common_pb2.Image(width=mask.shape[1], height=mask.shape[0], encoding=common_pb2.PNG, data=buf.tobytes())


def ground_truth_message(lever_top):
    gt = sim_pb2.GroundTruth(camera="front")
    gt.intrinsics.fx, gt.intrinsics.fy, gt.intrinsics.cx, gt.intrinsics.cy = FX, FX, W / 2, H / 2
    gt.intrinsics.width, gt.intrinsics.height = W, H
    gt.camera_pose.position.x, gt.camera_pose.position.y, gt.camera_pose.position.z = CAM_T
    gt.camera_pose.orientation.x = 1.0      # 180 deg about x
    obj = gt.scene.objects.add(name="toaster", parts=["body", "lever"])
    reg = obj.regions.add(name="lever_top", part="lever")
    reg.pose.position.x, reg.pose.position.y, reg.pose.position.z = lever_top
    reg.pose.orientation.w = 1.0
    reg.half_extents.x, reg.half_extents.y, reg.half_extents.z = 0.01, 0.01, 0.003
    gt.scene.labels.add(id=1, object="toaster", part="body")
    gt.scene.labels.add(id=2, object="toaster", part="lever")
    seg = np.zeros((H, W), np.uint32)
    seg[20:50, 20:70] = 1
    u, v = project(lever_top)
    seg[int(v) - 5:int(v) + 12, int(u) - 5:int(u) + 6] = 2
    gt.segmentation.width, gt.segmentation.height, gt.segmentation.step = W, H, 4 * W
    gt.segmentation.encoding = common_pb2.LABEL_U32
    gt.segmentation.data = seg.astype("<u4").tobytes()
    return gt, seg


class FakeBusGT:
    def __init__(self, msg):
        self.msg = msg

    def request(self, key, req, reply_type, timeout_s=0):
        assert key == keys.sim("ground_truth") and req.segmentation
        return self.msg


def test_sim_ground_truth_masks():
    lever = np.array([0.5, -0.2, 0.15])
    msg, seg = ground_truth_message(lever)
    gt = SimGroundTruth(FakeBusGT(msg), ReasonerConfig())
    assert np.array_equal(gt.mask("f", "toaster", "lever"), seg == 2)
    assert np.array_equal(gt.mask("f", "toaster"), seg > 0)
    top = gt.mask("f", "toaster", "lever", "top")
    assert not (top & (seg != 2)).any()          # only the lever's pixels
    ys, xs = np.nonzero(top)
    u, v = project(lever)
    assert top.sum() > 4 and abs(xs.mean() - u) < 1.5 and abs(ys.mean() - v) < 1.5
    assert gt.mask("f", "mug") is None


# -- end to end over the bus ------------------------------------------------------------
def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeStack:
    """Robot + controller + perception + simulator ground truth on the bus, around FakeScene."""

    def __init__(self, bus, env):
        self.bus, self.env, self.scene = bus, env, env.scene
        self.lever = self.scene.points["toaster/lever_top"].copy()
        self.gt, self.seg = ground_truth_message(self.lever)
        self.task_id = None
        self.specs = 0
        self.lock = threading.Lock()
        self.state_pub = bus.publisher(keys.joint_state("panda"), sensors_pb2.JointState)
        self.clock_pub = bus.publisher(keys.SIM_CLOCK, common_pb2.Header)
        bus.subscribe(keys.controller_cost("panda"), controller_pb2.CostSpec, self.on_cost)
        bus.subscribe(keys.cmd_gripper("panda"), control_pb2.GripperCommand, self.on_gripper)
        bus.queryable(keys.perception("extract"), perception_pb2.ExtractRequest, perception_pb2.ExtractReply,
                      self.extract)
        bus.queryable(keys.perception("refine"), perception_pb2.RefineRequest, perception_pb2.RefineReply, self.refine)
        bus.queryable(keys.perception("track"), perception_pb2.TrackRequest, perception_pb2.TrackReply, self.track)
        bus.queryable(keys.sim("ground_truth"), sim_pb2.GroundTruthRequest, sim_pb2.GroundTruth, lambda r: self.gt)
        self.cset_pub = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def on_cost(self, msg):
        with self.lock:
            self.specs += 1
            if not msg.terms:
                self.scene.spec = None
                return
            spec = CostSpec()
            for t in msg.terms:
                if t.kind == "position":
                    p = t.target_position
                    spec = spec + t.weight * reach_cost([p.x, p.y, p.z])
            self.scene.spec = spec if spec.terms else None

    def on_gripper(self, msg):
        with self.lock:
            if msg.action == control_pb2.GRIPPER_CLOSE:
                self.scene.close_gripper()
            else:
                self.scene.closed, self.scene.attached = False, None

    def extract(self, req):
        assert req.include_masks
        r = perception_pb2.ExtractReply(ok=True, extraction_id=7)
        r.prompt.CopyFrom(png(np.zeros((H, W), bool)))
        body = r.labels.add(number=1, u=45, v=35, has_position=True, area_px=1500)
        body.position.x, body.position.y, body.position.z = self.lever + [0.1, 0.0, -0.05]   # the lever sticks out
        body.normal.x, body.has_normal = -1.0, True           # of its front, which faces the robot
        body.mask.CopyFrom(png(self.seg == 1))
        now = self.scene.points["toaster/lever_top"]          # where the lever is (pressed: lower)
        lever = r.labels.add(number=2, u=project(self.lever)[0], v=project(self.lever)[1] + 3, has_position=True)
        lever.position.x, lever.position.y, lever.position.z = now + [0.0, 0.0, -0.02]
        lever.mask.CopyFrom(png(self.seg == 2))
        return r

    def refine(self, req):
        assert req.extraction_id == 7 and req.label == 2 and req.mode == perception_pb2.GEOMETRIC
        r = perception_pb2.RefineReply(ok=True, extraction_id=7, label=2, mode=req.mode, extracted_grid_label=2)
        u, v = project(self.lever)
        r.grid_labels.add(number=1, row=0, col=0, canvas_x=80, canvas_y=80, u=u - 2, v=v - 3)
        r.grid_labels.add(number=2, row=1, col=1, canvas_x=240, canvas_y=240, u=u + 2, v=v + 7)
        if req.grid_labels:
            assert list(req.grid_labels) == [1], "the oracle should pick the cell over the lever top"
            p = r.points.add(id="r", kind=constraints_pb2.REGION)
            p.position.x, p.position.y, p.position.z = self.scene.points["toaster/lever_top"]
        return r

    def track(self, req):
        if not req.stop:
            self.task_id = req.task_id
            assert sorted(p.id for p in req.points) == ["toaster/body", "toaster/lever_top"]
            self.cset_pub = self.bus.publisher(keys.constraints("panda", req.task_id), constraints_pb2.ConstraintSet)
        return perception_pb2.TrackReply(ok=True, tracking=len(req.points))

    def loop(self):
        while not self.stop.is_set():
            with self.lock:
                self.scene.wait(0.05)
                s = self.scene
                msg = sensors_pb2.JointState(robot="panda", gripper_closed=s.closed,
                                             gripper_opening=(0.02 if s.attached else 0.0) if s.closed else 0.08)
                msg.header.sim_time = s.t
                msg.ee_pose.position.x, msg.ee_pose.position.y, msg.ee_pose.position.z = s.ee
                o = msg.ee_pose.orientation
                o.w, o.x, o.y, o.z = s.quat
            self.state_pub.put(msg)
            self.clock_pub.put(common_pb2.Header(sim_time=msg.header.sim_time, wall_time_ns=time.time_ns()))
            if self.cset_pub is not None:
                cs = constraints_pb2.ConstraintSet(task_id=self.task_id)
                p = cs.points.add(id="toaster/lever_top", track_state=constraints_pb2.TRACKED)
                p.position.x, p.position.y, p.position.z = self.scene.points["toaster/lever_top"]
                self.cset_pub.put(cs)
            time.sleep(0.01)


def test_a_task_over_the_bus(fakes):
    port = free_port()
    svc_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    other = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    env = fakes.make("press_toaster_lever")
    stack = FakeStack(other, env)
    svc = ReasonerService(ReasonerConfig(vision="oracle", planner="template", request_timeout_s=5.0,
                                         verify_home_timeout_s=0.0), svc_bus)   # the fake has no joints to home
    svc.start()
    statuses = []
    other.subscribe(keys.task_status("panda"), tasks_pb2.TaskStatus, statuses.append)
    try:
        time.sleep(0.3)
        reply = other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id="t7",
                              instruction="Push the toaster lever down."), tasks_pb2.TaskStatus, timeout_s=5.0)
        assert reply.state == tasks_pb2.PENDING and reply.task_id == "t7"
        busy = other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id="t8", instruction="Open the drawer."),
                             tasks_pb2.TaskStatus, timeout_s=5.0)
        assert busy.state == tasks_pb2.FAILED and "busy" in busy.message
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (statuses and statuses[-1].state in (
                tasks_pb2.SUCCEEDED, tasks_pb2.FAILED)):
            time.sleep(0.05)
        last = statuses[-1]
        assert last.state == tasks_pb2.SUCCEEDED, last
        assert [s.state for s in last.subtasks] == [tasks_pb2.SUCCEEDED] * len(last.subtasks)
        assert stack.task_id == "t7" and stack.specs > 0
        assert min(ee[2] for _, ee, _ in env.scene.trace) < stack.lever[2] - 0.045
        stages = {s.stage for s in statuses}
        assert {"planning", "grounding", "execution"} <= stages
    finally:
        stack.stop.set()
        stack.thread.join(2)
        svc.stop()
        other.close()
        svc_bus.close()


def test_task_cli_follows_a_task(capsys):
    from resem3d.reasoner.cli_task import main as task_main

    port = free_port()
    bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    pub = bus.publisher(keys.task_status("panda"), tasks_pb2.TaskStatus)

    def handle(req):
        def later():
            time.sleep(0.3)
            for state in (tasks_pb2.RUNNING, tasks_pb2.SUCCEEDED):
                st = tasks_pb2.TaskStatus(task_id=req.task_id, state=state, stage="execution", success_check=True)
                st.subtasks.add(index=0, description="open the gripper", state=state, attempts=1)
                pub.put(st)
                time.sleep(0.1)

        threading.Thread(target=later, daemon=True).start()
        return tasks_pb2.TaskStatus(task_id=req.task_id, state=tasks_pb2.PENDING)

    bus.queryable(keys.REASONER_TASK, tasks_pb2.TaskRequest, tasks_pb2.TaskStatus, handle)
    try:
        code = task_main(["run", "Open the drawer.", "--env", "open_drawer", "--id", "c1", "--timeout", "10",
                          "--connect", f"tcp/127.0.0.1:{port}"])
        out = capsys.readouterr().out
        assert code == 0 and "task c1 accepted" in out and "SUCCEEDED" in out
    finally:
        bus.close()
    assert task_main(["run", "x", "--connect", f"tcp/127.0.0.1:{free_port()}", "--request-timeout", "0.5"]) == 2


def test_task_options():
    assert task_options({}) == {"setting": "static", "object_scale": 1.0, "refine": True, "closed_loop": True}
    o = task_options({"setting": "disturbance", "object_scale": "1.5", "refine": "false", "closed_loop": "0"})
    assert o == {"setting": "disturbance", "object_scale": 1.5, "refine": False, "closed_loop": False}
    for bad in ({"setting": "windy"}, {"refine": "maybe"}, {"object_scale": "big"}, {"speed": "1"}):
        with pytest.raises(ValueError):
            task_options(bad)


def test_ground_truth_names_resolve_to_the_most_specific_simulator_object():
    # "pen_holder" shares "pen" with the pen and "holder" with the holder: it is the holder
    assert SimGroundTruth._match("pen_holder", ["pen", "holder"]) == "holder"
    assert SimGroundTruth._match("pen", ["pen", "holder"]) == "pen"
    assert SimGroundTruth._match("glass_rod", ["rod", "beaker"]) == "rod"
    assert SimGroundTruth._match("test_tube", ["tube", "rack"]) == "tube"
    assert SimGroundTruth._match("mortar", ["pestle"]) is None


def test_a_lost_service_fails_the_task_and_a_restarted_one_runs_the_next(fakes):
    port = free_port()
    svc_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    other = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    env = fakes.make("press_toaster_lever", speed=0.02)     # slow: the task is still running when we kill
    stack = FakeStack(other, env)
    svc = ReasonerService(ReasonerConfig(vision="oracle", planner="template", request_timeout_s=5.0,
                                         verify_home_timeout_s=0.0), svc_bus)   # the fake has no joints to home
    svc.start()
    statuses = []
    other.subscribe(keys.task_status("panda"), tasks_pb2.TaskStatus, statuses.append)

    def announce():
        b = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
        b.announce(keys.health("controller"))
        return b

    def announce_process():
        """A process holding the controller's token, to be killed with SIGKILL."""
        code = ("import sys, time; from resem3d.bus import Bus, BusConfig; from resem3d.proto import keys; "
                f"b = Bus(BusConfig(connect=['tcp/127.0.0.1:{port}'], listen=[])); "
                "b.announce(keys.health('controller')); print('ready', flush=True); time.sleep(600)")
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
        assert proc.stdout.readline().strip() == b"ready"
        return proc

    def wait(pred, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not pred():
            time.sleep(0.02)
        return pred()

    process = announce_process()
    controller = announce()
    try:
        assert wait(lambda: "controller" in svc._alive, 5)
        controller.close()                                   # the process's token stays
        time.sleep(0.5)
        assert "controller" in svc._alive
        reply = other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id="k1", instruction="Push the toaster "
                              "lever down."), tasks_pb2.TaskStatus, timeout_s=5.0)
        assert reply.state == tasks_pb2.PENDING
        again = other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id="k1", instruction="Push the toaster "
                              "lever down."), tasks_pb2.TaskStatus, timeout_s=5.0)
        assert again.task_id == "k1" and again.state != tasks_pb2.FAILED     # a retry is not a second task
        assert wait(lambda: any(s.stage == "execution" for s in statuses), 60)
        t0 = time.monotonic()
        process.kill()                                       # kill -9: its token disappears with it
        process.wait(5)
        assert wait(lambda: statuses and statuses[-1].state == tasks_pb2.FAILED, 5)
        took = time.monotonic() - t0
        last = statuses[-1]
        assert last.failure == tasks_pb2.SERVICE_LOST and last.message == "SERVICE_LOST: controller", last
        assert took < 2.0, took
        time.sleep(0.5)
        assert statuses[-1].state == tasks_pb2.FAILED and statuses[-1].failure == tasks_pb2.SERVICE_LOST
        refused = other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id="k2", instruction="Push the "
                                "toaster lever down."), tasks_pb2.TaskStatus, timeout_s=5.0)
        assert refused.state == tasks_pb2.FAILED and refused.message == "service_lost: SERVICE_LOST: controller"
        controller = announce()                              # restarted: the next task runs normally
        assert wait(lambda: "controller" in svc._alive, 5)
        env.scene.speed = 0.5
        reply = other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(task_id="k3", instruction="Push the toaster "
                              "lever down."), tasks_pb2.TaskStatus, timeout_s=5.0)
        assert reply.state == tasks_pb2.PENDING, reply
        assert wait(lambda: statuses[-1].task_id == "k3" and statuses[-1].state in (tasks_pb2.SUCCEEDED,
                                                                                     tasks_pb2.FAILED), 60)
        assert statuses[-1].state == tasks_pb2.SUCCEEDED, statuses[-1]
        print(f"\nSERVICE_LOST after {took:.3f} s")
    finally:
        if process.poll() is None:
            process.kill()
        stack.stop.set()
        stack.thread.join(2)
        svc.stop()
        controller.close()
        other.close()
        svc_bus.close()


def test_task_requests_are_checked_and_cancel_only_cancels():
    port = free_port()
    svc_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    other = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    svc = ReasonerService(ReasonerConfig(vision="oracle", planner="template", request_timeout_s=1.0,
                                         verify_home_timeout_s=0.0), svc_bus)   # the fake has no joints to home
    svc.start()
    try:
        time.sleep(0.3)

        def ask(**kw):
            return other.request(keys.REASONER_TASK, tasks_pb2.TaskRequest(**kw), tasks_pb2.TaskStatus, timeout_s=5.0)

        for kw, why in (({}, "an empty request"), ({"instruction": "   "}, "an empty request"),
                        ({"instruction": "x" * 1_000_000}, "at most 2000"),
                        ({"instruction": "Open the drawer.", "task_id": "a/b"}, "task_id"),
                        ({"instruction": "Open the drawer.", "options": {"speed": "9"}}, "unknown option"),
                        ({"instruction": "Open the drawer.", "options": {"cancel": "maybe"}}, "cancel")):
            r = ask(**kw)
            assert r.state == tasks_pb2.FAILED and r.message.startswith("bad_request: ") and why in r.message, r
            assert len(r.SerializeToString()) < 1000                     # nothing echoed back
        idle = ask(options={"cancel": "true"})
        assert "nothing to cancel" in idle.message and svc._thread is None   # no task was started
        garbage = [x for x in other.session.get(keys.REASONER_TASK, payload=b"\xff\x00", timeout=5.0)]
        bad = tasks_pb2.TaskStatus()
        bad.ParseFromString(garbage[0].ok.payload.to_bytes())
        assert bad.state == tasks_pb2.FAILED and bad.message.startswith("bad_request: "), bad
    finally:
        svc.stop()
        other.close()
        svc_bus.close()
