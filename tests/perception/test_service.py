"""The perception service over a private Zenoh session pair: extract, refine, track, bad input."""

import socket
import threading
import time

import numpy as np
import pytest

from resem3d import config as cfg
from resem3d import frames
from resem3d.bus import Bus, BusConfig
from resem3d.perception import synthetic as S
from resem3d.perception.refinement import refine_geometric
from resem3d.vision.geometry import project
from resem3d.perception.service import Frame, PerceptionConfig, PerceptionService
from resem3d.proto import common_pb2, constraints_pb2, keys, perception_pb2, sensors_pb2
from resem3d.testing import wait_for


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def publish(pub, render, seq, depth=None):
    depth = render.depth if depth is None else depth
    d16 = np.nan_to_num(depth * 1000.0, nan=0.0).clip(0, 65535).astype(np.uint16)
    k = render.intrinsics
    intr = sensors_pb2.CameraIntrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width, height=k.height)
    msg = frames.rgbd_message(render.rgb, d16, camera="front", intrinsics=intr, camera_pose=render.T_world_cam,
                              sim_time=seq * 0.1, seq=seq)
    pub.put(msg, frames.rgbd_blobs(render.rgb, d16))


@pytest.fixture
def running():
    port = free_port()
    svc_bus = Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    client = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    svc = PerceptionService(PerceptionConfig(width=640, height=480, rate_hz=30.0), svc_bus)
    svc.start()
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            stop.wait(svc.tick() or 0.05)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    pub = client.publisher(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame)
    deadline = time.monotonic() + 5
    while not pub.has_subscribers and time.monotonic() < deadline:
        time.sleep(0.02)
    yield svc, client, pub
    stop.set()
    thread.join(2)
    client.close()
    svc_bus.close()


def test_extract_refine_track_and_bad_input(running):
    svc, client, pub = running
    extract = lambda: client.request(keys.perception("extract"), perception_pb2.ExtractRequest(),  # noqa: E731
                                     perception_pb2.ExtractReply, timeout_s=30)
    rep = extract()
    assert not rep.ok and "no RGB-D frame" in rep.error

    intr, T = S.workcell_camera(640, 480)
    scene = S.demo_scene(0)
    r0 = scene.render(intr, T)
    publish(pub, r0, 0)
    assert wait_for(lambda: svc.frames_in == 1)
    rep = extract()
    assert rep.ok, rep.error
    assert rep.prompt.encoding == 7 and rep.prompt.data[:4] == b"\x89PNG"
    assert len(rep.labels) >= 4 and rep.masks_kept <= rep.masks_area <= rep.masks_in
    assert {"segment", "filter", "cluster", "prompt", "lift"} <= set(rep.stages_ms)
    # the label nearest the beaker's inside, refined positionally, lands at its opening
    inner = r0.part_mask("beaker/inner")
    best = max(rep.labels, key=lambda l: (svc.extractions[rep.extraction_id].result.by_number(l.number).mask
                                           & inner).sum())
    lab = rep.labels[list(rep.labels).index(best)]
    assert lab.has_position
    assert lab.has_normal and abs(np.linalg.norm([lab.normal.x, lab.normal.y, lab.normal.z]) - 1.0) < 1e-6
    # its box holds its point
    p, lo, hi = (np.array([v.x, v.y, v.z]) for v in (lab.position, lab.box_lo, lab.box_hi))
    assert lab.has_box and (lo <= p + 1e-3).all() and (p <= hi + 1e-3).all() and (hi - lo).max() < 0.5
    ref = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
        extraction_id=rep.extraction_id, label=lab.number, mode=perception_pb2.POSITIONAL, method="circle"),
        perception_pb2.RefineReply)
    assert ref.ok, ref.error
    bx, by = scene.objects[1].prims[0].pose[:2, 3]
    p = ref.points[0].position
    assert np.linalg.norm([p.x - bx, p.y - by, p.z - 0.10]) < 0.015
    geo = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
        label=rep.labels[1].number, mode=perception_pb2.GEOMETRIC, grid_labels=[1]), perception_pb2.RefineReply)
    assert geo.ok, geo.error
    assert geo.grid_prompt.data[:4] == b"\x89PNG" and len(geo.grid_labels) >= 1 and len(geo.points) == 1
    # the exact grid map: every label's canvas centroid maps back onto its image centroid
    m = geo.grid_map
    assert geo.HasField("grid_map") and m.scale_x > 0 and m.scale_y > 0
    for g in geo.grid_labels:
        back = [(g.canvas_x - m.offset_x) * m.scale_x + m.left, (g.canvas_y - m.offset_y) * m.scale_y + m.top]
        assert np.allclose(back, [g.u, g.v], atol=1e-6)
    bad = client.request(keys.perception("refine"), perception_pb2.RefineRequest(label=999, mode=1),
                         perception_pb2.RefineReply)
    assert not bad.ok and "no label 999" in bad.error
    # an opening refined over the label united with others; an unknown one is named
    both = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
        extraction_id=rep.extraction_id, label=lab.number, mode=perception_pb2.POSITIONAL, method="circle",
        more_labels=[lab.number]), perception_pb2.RefineReply)
    assert both.ok and np.allclose([both.points[0].position.x, both.points[0].position.y], [p.x, p.y])
    bad = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
        extraction_id=rep.extraction_id, label=lab.number, mode=perception_pb2.POSITIONAL, more_labels=[998]),
        perception_pb2.RefineReply)
    assert not bad.ok and "no label 998" in bad.error
    # a grid over two labels (an object the segmenter split) is the grid of their united masks
    objects = sorted((l for l in rep.labels if l.has_position and l.area_px < 20000), key=lambda l: -l.area_px)
    a, b = objects[0], objects[1]
    two = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
        extraction_id=rep.extraction_id, label=a.number, mode=perception_pb2.GEOMETRIC, more_labels=[b.number]),
        perception_pb2.RefineReply)
    assert two.ok, two.error
    result = svc.extractions[rep.extraction_id].result
    cells = lambda g: [(c.number, round(c.canvas_x, 3), round(c.canvas_y, 3)) for c in g]  # noqa: E731
    united = refine_geometric(result.by_number(a.number).mask | result.by_number(b.number).mask)
    alone = refine_geometric(result.by_number(a.number).mask)
    assert cells(two.grid_labels) == cells(united.cells) != cells(alone.cells)
    bad = client.request(keys.perception("refine"), perception_pb2.RefineRequest(
        extraction_id=rep.extraction_id, label=a.number, mode=perception_pb2.GEOMETRIC, more_labels=[997]),
        perception_pb2.RefineReply)
    assert not bad.ok and "no label 997" in bad.error

    # tracking: a ConstraintSet stream (points on objects: the table and the background are
    # uniform, nothing there can be tracked); its rate is measured by `resem3d bench perception`,
    # not here, where a loaded machine would make a timed assertion flaky
    objects = [l for l in rep.labels if l.has_position and l.area_px < 20000]
    sets = []
    client.subscribe(keys.constraints("panda", "t1"), constraints_pb2.ConstraintSet, sets.append)
    tr = client.request(keys.perception("track"), perception_pb2.TrackRequest(
        task_id="t1", extraction_id=rep.extraction_id,
        points=[constraints_pb2.ConstraintPoint(id=f"l{l.number}", source_label=l.number, pixel_u=l.u, pixel_v=l.v)
                for l in objects[:5]] + [constraints_pb2.ConstraintPoint(id="opening", position=p)]),
        perception_pb2.TrackReply)
    assert tr.ok and tr.tracking == 6, tr.error
    publish(pub, r0, 1)
    time.sleep(1.0)
    n0 = len(sets)
    time.sleep(1.0)
    assert len(sets) - n0 >= 5
    assert all(pt.track_state == constraints_pb2.TRACKED for pt in sets[-1].points), \
        [(pt.id, pt.track_state, pt.pixel_u, pt.pixel_v) for pt in sets[-1].points]
    # the opening's centre is in free space (its pixel sees the beaker's floor): it keeps its height
    opening = next(pt.position for pt in sets[-1].points if pt.id == "opening")
    assert np.linalg.norm([opening.x - p.x, opening.y - p.y, opening.z - p.z]) < 0.005, (opening, p)

    # bad input: wrong size, all-NaN depth; the service keeps answering
    small = S.demo_scene(0).render(*S.workcell_camera(320, 240))
    publish(pub, small, 2)
    assert wait_for(lambda: svc.frames_rejected == 1)
    assert "expects 640x480" in svc.frame_error
    publish(pub, r0, 3, depth=np.full(r0.depth.shape, np.nan, np.float32))
    assert wait_for(lambda: svc.frames_in == 3)
    rep = extract()
    assert not rep.ok and "no valid depth" in rep.error
    stop = client.request(keys.perception("track"), perception_pb2.TrackRequest(stop=True), perception_pb2.TrackReply)
    assert stop.ok
    bad = client.request(keys.perception("track"), perception_pb2.TrackRequest(task_id="t2"),
                         perception_pb2.TrackReply)
    assert not bad.ok and "no points" in bad.error


def test_ground_truth_segmenter_without_masks_is_a_clear_error():
    port = free_port()
    with Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        svc = PerceptionService(PerceptionConfig(segmenter="ground_truth"), bus)
        svc.start()
        r = S.demo_scene(0).render(*S.workcell_camera(160, 120))
        svc.frame = Frame(common_pb2.Header(seq=7), r.rgb, r.depth, r.intrinsics, r.T_world_cam, time.monotonic())
        with pytest.raises(Exception, match="no ground-truth"):
            svc.extract(perception_pb2.ExtractRequest())
        svc.segmenter.update(np.zeros((0, 120, 160), bool))
        reply = svc._guard(svc.extract, perception_pb2.ExtractReply)(perception_pb2.ExtractRequest())
        assert not reply.ok and "found no masks" in reply.error


def test_config_errors():
    with pytest.raises(cfg.ConfigError, match="segmenter"):
        cfg.build(PerceptionConfig, "perception", {"segmenter": "sam"})
    with pytest.raises(cfg.ConfigError, match="rate_hz"):
        cfg.build(PerceptionConfig, "perception", {"rate_hz": "0"})
    c = cfg.build(PerceptionConfig, "perception", {"segmenter_options": '{"scale": 200}'})
    assert c.segmenter_options == {"scale": 200}
    port = free_port()
    with Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        svc = PerceptionService(PerceptionConfig(segmenter="fastsam", segmenter_options={"weights": "/nope.pt"}), bus)
        with pytest.raises(cfg.ConfigError, match="weights file"):
            svc.start()


def test_rerun_logging_on_does_not_break_requests(tmp_path, monkeypatch):
    monkeypatch.setenv("RESEM3D_RERUN", "1")
    monkeypatch.setenv("RESEM3D_RUNS_DIR", str(tmp_path))
    monkeypatch.setenv("RESEM3D_RECORDING_ID", "test-perception")
    port = free_port()
    from resem3d import viz

    viz.init("perception")               # what the runtime does, once per process
    with Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        svc = PerceptionService(PerceptionConfig(), bus)
        svc.start()
        assert svc.rr is viz.stream() and svc.rr is not None   # the service opens no stream of its own
        r = S.demo_scene(0).render(*S.workcell_camera(320, 240))
        svc.frame = Frame(common_pb2.Header(seq=1), r.rgb, r.depth, r.intrinsics, r.T_world_cam, time.monotonic())
        rep = svc.extract(perception_pb2.ExtractRequest())
        assert rep.ok and len(rep.labels) > 0
        ref = svc.refine(perception_pb2.RefineRequest(label=rep.labels[0].number, mode=perception_pb2.GEOMETRIC))
        assert ref.ok
        assert svc.track(perception_pb2.TrackRequest(task_id="t", extraction_id=rep.extraction_id, points=[
            constraints_pb2.ConstraintPoint(id="a", pixel_u=rep.labels[0].u, pixel_v=rep.labels[0].v)])).ok
        svc.frame = Frame(common_pb2.Header(seq=2), r.rgb, r.depth, r.intrinsics, r.T_world_cam, time.monotonic())
        svc.tick()
        assert svc.rr_errors == 0
    viz.shutdown()
    assert (tmp_path / "test-perception" / "perception.rrd").stat().st_size > 0


def test_service_regrounds_a_lost_point():
    """The tracked object jumps 8 cm between frames: LOST, then found again by a fresh extraction."""
    port = free_port()
    with Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        svc = PerceptionService(PerceptionConfig(tracker_options={"lost_after": 1}, reground_interval_s=0.1), bus)
        svc.start()
        intr, T = S.workcell_camera(640, 480)

        def scene(mx, my):
            return S.Scene([S.beaker("beaker", mx, my, radius=0.035, height=0.09, color=(70, 150, 220)),
                            S.box("box", -0.15, -0.1), S.mug("mug", 0.15, 0.05)])

        ra, rb = scene(0.0, 0.0).render(intr, T), scene(0.07, -0.05).render(intr, T)
        svc.frame = Frame(common_pb2.Header(seq=1), ra.rgb, ra.depth, intr, T, time.monotonic())
        rep = svc.extract(perception_pb2.ExtractRequest())
        uv = project(np.array([[0.0, -0.035, 0.09]]), intr, T)[0][0]
        assert svc.track(perception_pb2.TrackRequest(task_id="t", extraction_id=rep.extraction_id, points=[
            constraints_pb2.ConstraintPoint(id="rim", pixel_u=uv[0], pixel_v=uv[1])])).ok
        assert "rim" in svc.refs
        for seq in range(2, 6):
            svc.frame = Frame(common_pb2.Header(seq=seq), rb.rgb, rb.depth, intr, T, time.monotonic())
            svc.tick()
        assert wait_for(lambda: svc.regrounded == 1, timeout=30)
        svc.frame = Frame(common_pb2.Header(seq=9), rb.rgb, rb.depth, intr, T, time.monotonic())
        svc.tick()
        tp = svc.tracker.points()[0]
        assert tp.state.name == "TRACKED"
        assert np.linalg.norm(tp.position - [0.07, -0.085, 0.09]) < 0.015


def test_ground_truth_segmentation_message_feeds_the_segmenter():
    from resem3d import frames as fr
    from resem3d.proto import sim_pb2

    port = free_port()
    with Bus(BusConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        svc = PerceptionService(PerceptionConfig(segmenter="ground_truth"), bus)
        svc.start()
        r = S.demo_scene(0).render(*S.workcell_camera(320, 240))
        ids = r.part_id.astype(np.uint32)
        svc._on_ground_truth(sim_pb2.GroundTruth(segmentation=fr.to_image(ids, common_pb2.LABEL_U32)))
        assert len(svc.segmenter.masks) == len(np.unique(ids)) - 1
        svc.frame = Frame(common_pb2.Header(seq=1), r.rgb, r.depth, r.intrinsics, r.T_world_cam, time.monotonic())
        rep = svc.extract(perception_pb2.ExtractRequest(include_masks=True))
        assert rep.ok and rep.segmenter == "ground_truth" and rep.labels[0].mask.data[:4] == b"\x89PNG"
