"""Each service's rerun recording decodes (`rerun rrd verify`) and holds its entities (issue #15).

The services' loggers are fed what the services feed them, each into its own file as in a
run (`runs/<id>/<service>.rrd`); the files are then checked with the rerun CLI."""

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from resem3d import viz
from resem3d.proto import common_pb2, constraints_pb2, sim_pb2

RERUN = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def entities(path: Path) -> dict[str, int]:
    """{entity path: chunks} of a recording, after checking that it decodes."""
    ok = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    stats = subprocess.run([RERUN, "rrd", "stats", str(path)], capture_output=True, text=True, timeout=60)
    assert stats.returncode == 0, stats.stderr
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(/\S+): (\d+)$", stats.stdout, re.M)}


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def close(rec) -> None:
    rec.flush()
    rec.disconnect()


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("RESEM3D_RECORDING_ID", "rec-test")
    return tmp_path


def test_simulator_recording(folder):
    from resem3d.robots import get_robot
    from resem3d.simulator.viz import SimViz

    eps = viz.Episodes()
    eps.update(viz.EpisodeInfo(1, time.time_ns(), 3.0, "mug_to_plate"))
    rec = viz.open_stream("simulator", folder=folder)
    v = SimViz(rec, episodes=eps)
    scene = sim_pb2.SceneDescription(task="mug_to_plate", seed=0, setting="static", instruction="Put the mug.")
    mug = scene.objects.add(name="mug", pose=common_pb2.Pose(position=common_pb2.Vec3(x=0.5, y=0.1, z=0.0),
                                                             orientation=common_pb2.Quaternion(w=1.0)))
    mug.regions.add(name="handle", part="handle", pose=common_pb2.Pose(position=common_pb2.Vec3(x=0.5, z=0.05)),
                    half_extents=common_pb2.Vec3(x=0.01, y=0.02, z=0.03))
    v.episode(eps.current, get_robot("panda").urdf_path, [0, 0, 0], [1, 0, 0, 0], scene, {1: ("mug", "body")})
    assert v.state_due()
    names = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]
    v.state(0.5, names, np.zeros(9), [0.3, 0.0, 0.5], scene.objects)
    assert v.frame_due("front")
    k = {"fx": 100.0, "fy": 100.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48}
    v.frame("front", np.zeros((48, 64, 3), np.uint8), np.ones((48, 64), np.float32),
            np.ones((48, 64), np.int32), k, [1, 0, 1], np.eye(3), 0.5)
    v.check(0.5, False, {"on_plate": 0.0, "tilt_deg": 3.0}, verdict=True)
    v.event("emergency stop engaged: test", "WARN", 0.6)
    close(rec)
    assert v.errors == 0
    e = entities(folder / "simulator.rrd")
    for path in ["/world/panda", "/world/robot/base", "/world/robot/joints/panda_joint4", "/world/robot/tcp",
                 "/world/objects/mug", "/world/regions/mug", "/world/camera/front", "/world/camera/front/rgb",
                 "/world/camera/front/depth", "/world/camera/front/segmentation", "/simulator/check/on_plate",
                 "/simulator/check/success", "/simulator/events"]:
        assert path in e, (path, sorted(e))
    assert any(p.startswith("/world/panda/visual_geometries/") for p in e)    # the URDF's meshes


def test_controller_recording(folder):
    pytest.importorskip("torch")
    from resem3d.controller.core import ArmController
    from resem3d.controller.costs import default_reach_spec
    from resem3d.controller.viz import ControllerViz
    from resem3d.robots import get_robot

    spec = get_robot("panda")
    ctl = ArmController(spec)
    rec = viz.open_stream("controller", folder=folder)
    v = ControllerViz(rec, spec.arm_joint_names, rollout_hz=1000.0)
    q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    ctl.set_spec(default_reach_spec([0.5, 0.1, 0.4], id="reach"), 0.0)
    for i in range(3):
        result = ctl.step(q, 0.1 * i)
        v.step(ctl, q, result, 0.1 * i)
        v.status(result.state, result.message, ctl.spec_id, 0.1 * i)
    v.status("stale", "no joint state for 0.2 s", "reach", 0.4)
    v.event("emergency stop engaged: test", "WARN", 0.5)
    close(rec)
    assert v.errors == 0
    e = entities(folder / "controller.rrd")
    for path in ["/world/controller/rollouts/best", "/world/controller/rollouts/plan",
                 "/world/controller/rollouts/samples", "/world/controller/target", "/controller/cost",
                 "/controller/mppi", "/controller/error", "/controller/velocity", "/controller/events"]:
        assert path in e, (path, sorted(e))


def test_reasoner_recording(folder):
    from resem3d.reasoner.interfaces import GroundedConstraint
    from resem3d.reasoner.modules import ConstraintQuery, SubtaskPlan, TaskPlan
    from resem3d.reasoner.program import Status, SubtaskState
    from resem3d.reasoner.viz import ReasonerViz

    rec = viz.open_stream("reasoner", folder=folder)
    v = ReasonerViz(rec, track_hz=1000.0)
    plan = TaskPlan("Put the mug on the plate.", [
        SubtaskPlan(0, "open the gripper", "open_gripper", "open_gripper()", "return True", "return True"),
        SubtaskPlan(1, "move to the handle", "move", "move()", "return True", "return True",
                    cost="return reach(mug_handle)", constraints=["mug/handle"])],
        [ConstraintQuery("mug/handle", "mug", region="handle", mode="geometric")], backend="template")
    status = Status("t1", plan.instruction, state="RUNNING", stage="execution",
                    subtasks=[SubtaskState(0, "open the gripper", state="SUCCEEDED", attempts=1),
                              SubtaskState(1, "move to the handle", state="RUNNING", attempts=2,
                                           failure="TRACKING", message="lost mug/handle")])
    v.status(SimpleNamespace(status=status, plan=plan), 2.0)
    v.grounded([GroundedConstraint("mug/handle", "mug", "", "handle", "region", 5, "1", np.array([0.5, 0.1, 0.05]))],
               1.0)
    v.tracked({"mug/handle": (np.array([0.5, 0.1, 0.05]), "occluded")}, 2.1)
    close(rec)
    assert v.errors == 0
    e = entities(folder / "reasoner.rrd")
    for path in ["/reasoner/log", "/reasoner/plan", "/reasoner/program/1_open_gripper", "/reasoner/program/2_move",
                 "/world/constraints/grounded", "/world/constraints/tracked"]:
        assert path in e, (path, sorted(e))


def test_perception_recording(folder):
    from resem3d.bus import Bus, BusConfig
    from resem3d.perception import synthetic as S
    from resem3d.perception.service import Frame, PerceptionConfig, PerceptionService
    from resem3d.proto import perception_pb2

    port = free_port()
    rec = viz.open_stream("perception", folder=folder)
    with Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        svc = PerceptionService(PerceptionConfig(), bus)
        svc.start()
        svc.rr = rec
        r = S.demo_scene(0).render(*S.workcell_camera(320, 240))
        svc.frame = Frame(common_pb2.Header(seq=1, sim_time=0.1), r.rgb, r.depth, r.intrinsics, r.T_world_cam,
                          time.monotonic())
        rep = svc.extract(perception_pb2.ExtractRequest())
        lab = max(rep.labels, key=lambda l: l.area_px)
        assert svc.refine(perception_pb2.RefineRequest(label=lab.number, mode=perception_pb2.GEOMETRIC)).ok
        assert svc.track(perception_pb2.TrackRequest(task_id="t", extraction_id=rep.extraction_id, points=[
            constraints_pb2.ConstraintPoint(id="a", pixel_u=lab.u, pixel_v=lab.v)])).ok
        svc.frame = Frame(common_pb2.Header(seq=2, sim_time=0.2), r.rgb, r.depth, r.intrinsics, r.T_world_cam,
                          time.monotonic())
        svc.tick()
        assert svc.rr_errors == 0
    close(rec)
    e = entities(folder / "perception.rrd")
    for path in ["/perception/extract/prompt", "/perception/extract/labels", "/perception/refine/grid",
                 "/perception/log", "/world/camera/front/tracked", "/world/tracked"]:
        assert path in e, (path, sorted(e))


def test_one_stream_per_process_streams_and_saves(tmp_path):
    """init twice gives one stream; with RESEM3D_RERUN_URL the file is still saved (and not corrupt)."""
    code = ("import rerun as rr, numpy as np; from resem3d import viz;"
            "a = viz.init('svc', enabled=True); b = viz.init('svc', enabled=True); assert a is b;"
            "[a.log('p', rr.Points3D(np.zeros((3, 3)))) for _ in range(20)]; viz.shutdown()")
    import os

    server = ("import rerun as rr, sys, time; s = rr.RecordingStream('srv');"
              "print(s.serve_grpc(grpc_port=int(sys.argv[1])), flush=True); time.sleep(60)")
    port = free_port()
    srv = subprocess.Popen([sys.executable, "-c", server, str(port)], stdout=subprocess.PIPE, text=True)
    try:
        assert "proxy" in srv.stdout.readline()
        env = dict(os.environ, RESEM3D_RECORDING_ID="one", RESEM3D_RUNS_DIR=str(tmp_path),
                   RESEM3D_RERUN_URL=f"rerun+http://127.0.0.1:{port}/proxy")
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
    finally:
        srv.kill()
        srv.wait()
    assert "/p" in entities(tmp_path / "one" / "svc.rrd")
