"""Perception under a fuzzed bus, as its own process: 10,000 forged, garbage, truncated and
bit-flipped messages on each key it subscribes to (the RGB-D frames, the simulator's ground
truth, the simulator's episodes) while it tracks points, and garbage requests to each of its
queryables (extract, refine, track). Its bus counters (read from its Health reply) must show
0 callback errors, the process must still run, and it must still answer a real extraction
on a real frame and track from it afterwards."""

from __future__ import annotations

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
import zenoh

from resem3d import frames
from resem3d.bus import Bus, BusConfig, encoding_of, free_loopback_endpoint
from resem3d.fuzz import mutations
from resem3d.perception import synthetic as S
from resem3d.proto import common_pb2, constraints_pb2, episode_pb2, health_pb2, keys, perception_pb2, sensors_pb2
from resem3d.proto import sim_pb2
from resem3d.testing import wait_for

N = 10_000            # per subscribed key
NQ = 1_000            # garbage requests per queryable
W, H = 96, 72         # small frames: the fuzz is about their structure, not their size
FORGED = [math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -1.0, 1e-300]


def frame_message(render, seq: int, *, fx_scale=1.0, pose=None, depth_encoding=common_pb2.DEPTH_U16_MM):
    """A complete RgbdFrame (pixels inside) of a synthetic render."""
    k = render.intrinsics
    if depth_encoding == common_pb2.DEPTH_U16_MM:
        depth = np.nan_to_num(render.depth * 1000.0, nan=0.0).clip(0, 65535).astype(np.uint16)
    else:
        depth = np.nan_to_num(render.depth, nan=0.0).astype(np.float32)
    intr = sensors_pb2.CameraIntrinsics(fx=k.fx * fx_scale, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width,
                                        height=k.height)
    msg = frames.rgbd_message(render.rgb, depth, camera="front", intrinsics=intr,
                              camera_pose=render.T_world_cam, sim_time=0.1 * seq, seq=seq,
                              depth_encoding=depth_encoding)
    msg.color.data = np.ascontiguousarray(render.rgb).tobytes()
    msg.depth.data = np.ascontiguousarray(depth).tobytes()
    if pose is not None:
        msg.camera_pose.CopyFrom(pose)
    return msg


def forged_frames(render, n: int, rng) -> list[bytes]:
    """Well-formed frames with forged values: non-finite or absurd intrinsics, camera poses,
    sizes that do not fit the pixels, depth encodings, times and sequence numbers."""
    out = []
    for k in range(n):
        x = FORGED[k % len(FORGED)]
        kind = k % 8
        if kind == 0:
            m = frame_message(render, k, fx_scale=x if x else 1.0)
            m.intrinsics.fx = x
        elif kind == 1:
            m = frame_message(render, k)
            setattr(m.intrinsics, ("cx", "cy", "fy")[k % 3], x)
        elif kind == 2:
            pose = common_pb2.Pose(position=common_pb2.Vec3(x=x, y=0.0, z=0.5),
                                   orientation=common_pb2.Quaternion(w=x, x=0.0, y=0.0, z=0.0))
            m = frame_message(render, k, pose=pose)
        elif kind == 3:
            m = frame_message(render, k)
            m.color.width, m.color.height = [(0, H), (W, 0), (2 ** 32 - 1, H), (W, 2 ** 32 - 1),
                                             (W // 2, H), (W, H * 2)][k % 6]
        elif kind == 4:
            m = frame_message(render, k)
            m.depth.encoding = int(rng.integers(0, 12))
            m.color.step = int(rng.integers(0, 4 * W))
        elif kind == 5:
            m = frame_message(render, k, depth_encoding=common_pb2.DEPTH_F32_M)
            d = np.frombuffer(m.depth.data, np.float32).copy()
            d[rng.integers(0, d.size, 50)] = x
            m.depth.data = d.tobytes()
        elif kind == 6:
            m = frame_message(render, k)
            m.header.sim_time, m.header.wall_time_ns = x, int(rng.integers(0, 2 ** 63))
            m.intrinsics.width, m.intrinsics.height = W + 1, H
        else:
            m = frame_message(render, k)
            m.header.seq = int(rng.integers(0, 2 ** 63))
        out.append(m.SerializeToString())
    return out


def put_all(bus: Bus, key: str, msg_type, payloads) -> None:
    enc = encoding_of(msg_type)
    for p in payloads:
        bus.session.put(key, p, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)


def garbage_requests(bus: Bus, key: str, msg_type, payloads, timeout_s: float = 30.0) -> int:
    """Send every payload (tagged as `msg_type`, so that it reaches the parser) as a request,
    50 at a time without waiting for each; return how many got a reply."""
    encoding = encoding_of(msg_type)
    answered = 0
    batch = 50
    for i in range(0, len(payloads), batch):
        handlers = [bus.session.get(key, payload=p, encoding=encoding, timeout=timeout_s) for p in payloads[i:i + batch]]
        for h in handlers:
            answered += any(True for _ in h)
    return answered


def health(bus: Bus) -> health_pb2.Health:
    return bus.request(keys.health("perception"), common_pb2.Header(), health_pb2.Health, timeout_s=10)


def errors(log_path: Path, n: int = 5) -> str:
    """The last `n` error lines of the service's log (and its last lines)."""
    lines = log_path.read_text(errors="replace").splitlines()
    return "\n".join([l[:1500] for l in lines if '"level": "error"' in l][-n:] + lines[-5:])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_perception_survives_a_fuzzed_bus(tmp_path):
    endpoint = free_loopback_endpoint()
    hub = Bus(BusConfig(connect=[], listen=[endpoint]))
    env = dict(os.environ, RESEM3D_BUS_CONNECT=endpoint, RESEM3D_BUS_LISTEN="tcp/127.0.0.1:0", RESEM3D_RERUN="0",
               RESEM3D_RUNS_DIR=str(tmp_path), OMP_NUM_THREADS="1")
    env.pop("RESEM3D_CONFIG", None)
    log_path = Path(os.environ.get("FUZZ_LOG", tmp_path / "perception.log"))
    log = open(log_path, "wb")
    proc = subprocess.Popen([sys.executable, "-m", "resem3d.perception", "--set", "segmenter=ground_truth",
                             "--set", "rate_hz=30"], env=env, stdout=log, stderr=subprocess.STDOUT)
    rng = np.random.default_rng(103)
    t_start = time.monotonic()
    try:
        assert wait_for(lambda: keys.health("perception") in hub.alive(keys.health("perception"), 0.3), 120), \
            errors(log_path)
        intr, T = S.workcell_camera(W, H)
        render = S.demo_scene(0).render(intr, T)
        gt = sim_pb2.GroundTruth(segmentation=frames.to_image(render.part_id.astype(np.uint32),
                                                              common_pb2.LABEL_U32))
        good_frame = frame_message(render, 1)
        frame_pub = hub.publisher(keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame)
        assert wait_for(lambda: frame_pub.has_subscribers)

        def real_extraction(seq):
            hub.put(keys.ground_truth("panda", "front"), gt)
            m = frame_message(render, seq)
            frame_pub.put(m)
            assert wait_for(lambda: health(hub).counters["frames_in"] >= 1 and
                            hub.request(keys.perception("extract"), perception_pb2.ExtractRequest(),
                                        perception_pb2.ExtractReply, timeout_s=30).header.seq == seq, 20)
            rep = hub.request(keys.perception("extract"), perception_pb2.ExtractRequest(),
                              perception_pb2.ExtractReply, timeout_s=30)
            assert rep.ok and len(rep.labels) >= 2, rep.error
            return rep

        rep = real_extraction(1)
        objects = [lab for lab in rep.labels if lab.has_position][:4]
        track = perception_pb2.TrackRequest(task_id="fuzz", extraction_id=rep.extraction_id, points=[
            constraints_pb2.ConstraintPoint(id=f"l{lab.number}", source_label=lab.number, pixel_u=lab.u,
                                            pixel_v=lab.v) for lab in objects])
        tr = hub.request(keys.perception("track"), track, perception_pb2.TrackReply)
        assert tr.ok and tr.tracking == len(objects), tr.error
        sets = []
        hub.subscribe(keys.constraints("panda", "fuzz"), constraints_pb2.ConstraintSet, sets.append)
        before = health(hub).counters
        t_setup = time.monotonic() - t_start

        # frames: forged values, then bit flips, truncations and garbage of real and forged ones;
        # the tracker runs on every frame that is taken (it is tracking throughout)
        t0 = time.monotonic()
        forged = forged_frames(render, N // 2, rng)
        put_all(hub, keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame, forged)
        put_all(hub, keys.rgbd("panda", "front"), sensors_pb2.RgbdFrame,
                mutations(rng, [good_frame.SerializeToString()] + forged[:40], N // 2))
        # the simulator's ground truth (the segmenter's masks)
        labels = render.part_id.astype(np.uint32)
        gt_seeds = [gt.SerializeToString()]
        for k, (w, h, enc) in enumerate([(W, H, common_pb2.LABEL_U32), (W * 2, H, common_pb2.LABEL_U32),
                                         (W, H, common_pb2.RGB8), (0, 0, common_pb2.LABEL_U32),
                                         (W, H, common_pb2.PNG)]):
            g = sim_pb2.GroundTruth(segmentation=common_pb2.Image(width=w, height=h, encoding=enc,
                                                                  data=labels.tobytes()[:(k + 1) * 1000]))
            gt_seeds.append(g.SerializeToString())
        wild = labels.copy()
        wild[::7, ::5] = rng.integers(0, 2 ** 32, wild[::7, ::5].shape, dtype=np.uint32)
        gt_seeds.append(sim_pb2.GroundTruth(segmentation=frames.to_image(wild, common_pb2.LABEL_U32))
                        .SerializeToString())
        gt_payloads = [gt_seeds[k % len(gt_seeds)] for k in range(N // 2)] + mutations(rng, gt_seeds, N // 2)
        put_all(hub, keys.ground_truth("panda", "front"), sim_pb2.GroundTruth, gt_payloads)
        # episodes (each new one drops the kept frame and the tracking)
        ep_seeds = [episode_pb2.Episode(episode=e, start_wall_ns=s, task="mug_to_plate").SerializeToString()
                    for e, s in ((1, time.time_ns()), (2 ** 31, 2 ** 62), (0, 0), (7, 1))]
        put_all(hub, keys.SIM_EPISODE, episode_pb2.Episode,
                [ep_seeds[k % 4] for k in range(N // 2)] + mutations(rng, ep_seeds, N // 2))
        sent = 3 * N
        assert wait_for(lambda: health(hub).counters["messages_in"] - before["messages_in"] >= sent, 180)
        t_subs = time.monotonic() - t0
        print(f"\nsubscriptions fuzzed in {t_subs:.1f} s", flush=True)

        # garbage requests to each queryable (the fuzz above ends tracking: episodes reset it)
        t0 = time.monotonic()
        hub.put(keys.ground_truth("panda", "front"), gt)
        frame_pub.put(frame_message(render, 10 ** 6))
        assert wait_for(lambda: hub.request(keys.perception("extract"), perception_pb2.ExtractRequest(),
                                            perception_pb2.ExtractReply, timeout_s=30).ok, 20)
        now = time.time_ns()
        q_seeds = {
            "extract": [perception_pb2.ExtractRequest(include_masks=True),
                        perception_pb2.ExtractRequest(header=common_pb2.Header(wall_time_ns=now - 10 ** 9))],
            "refine": [perception_pb2.RefineRequest(label=objects[0].number, mode=perception_pb2.GEOMETRIC,
                                                    grid_labels=[1, 2]),
                       perception_pb2.RefineRequest(label=objects[0].number, mode=perception_pb2.POSITIONAL,
                                                    method="circle", more_labels=[objects[-1].number])],
            "track": [track, perception_pb2.TrackRequest(stop=True),
                      perception_pb2.TrackRequest(task_id="f", points=[constraints_pb2.ConstraintPoint(
                          id="p", position=common_pb2.Vec3(x=0.0, y=0.0, z=0.05))])],
        }
        # frames keep coming, as from a simulator (an extract request stamped a little ahead waits for one)
        streaming = threading.Event()

        def stream():
            seq = 10 ** 6 + 1
            while not streaming.wait(0.1):
                frame_pub.put(frame_message(render, seq))
                seq += 1

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        answered = {}
        for name, seeds in q_seeds.items():
            good = [m.SerializeToString() for m in seeds]
            t1 = time.monotonic()
            answered[name] = garbage_requests(hub, keys.perception(name), type(seeds[0]), mutations(rng, good, NQ))
            print(f"{name}: {NQ} garbage requests in {time.monotonic() - t1:.1f} s", flush=True)
        t_queries = time.monotonic() - t0
        streaming.set()
        streamer.join(5)

        after = health(hub).counters
        assert proc.poll() is None, errors(log_path)
        assert after["callback_errors"] == 0, errors(log_path)
        assert all(n == NQ for n in answered.values()), answered     # every request answered, none hung
        # still working: a real frame, a real extraction, tracking that streams
        rep = real_extraction(2 * 10 ** 6)
        objects = [lab for lab in rep.labels if lab.has_position][:4]
        sets.clear()
        tr = hub.request(keys.perception("track"), perception_pb2.TrackRequest(
            task_id="fuzz", extraction_id=rep.extraction_id, points=[
                constraints_pb2.ConstraintPoint(id=f"l{lab.number}", source_label=lab.number, pixel_u=lab.u,
                                                pixel_v=lab.v) for lab in objects]), perception_pb2.TrackReply)
        assert tr.ok, tr.error
        frame_pub.put(frame_message(render, 2 * 10 ** 6 + 1))
        assert wait_for(lambda: len(sets) >= 5, 10)
        assert all(np.isfinite([p.position.x, p.position.y, p.position.z]).all() for p in sets[-1].points)
        final = health(hub).counters
        assert final["callback_errors"] == 0 and proc.poll() is None
        print(f"\nperception fuzz: {int(final['messages_in'])} messages in, {int(final['decode_errors'])} did not "
              f"decode, {int(final['frames_rejected'])} frames refused, {int(final['frames_in'])} taken, "
              f"{int(final.get('ground_truth_rejected', 0))} ground truths refused, "
              f"{int(final['request_errors'])} request errors, {sum(answered.values())} garbage requests answered, "
              f"0 callback errors; setup {t_setup:.1f} s, subscriptions {t_subs:.1f} s, "
              f"queryables {t_queries:.1f} s; load {open('/proc/loadavg').read().split()[0]}")
    finally:
        hub.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


def test_bad_ground_truth_and_far_future_stamps_are_refused_at_once():
    """What the fuzz found: a ground truth that is no label image failed in the callback
    (now refused and counted), and an extract request stamped far ahead held the queryable
    for the whole fresh-frame wait (now refused at once)."""
    from resem3d.perception.service import MAX_GT_LABELS, Frame, PerceptionConfig, PerceptionService

    endpoint = free_loopback_endpoint()
    with Bus(BusConfig(connect=[], listen=[endpoint])) as bus:
        svc = PerceptionService(PerceptionConfig(segmenter="ground_truth"), bus)
        svc.start()
        on_gt = svc._refusing("ground_truth", svc._on_ground_truth)
        render = S.demo_scene(0).render(*S.workcell_camera(W, H))
        good = render.part_id.astype(np.uint32)
        on_gt(sim_pb2.GroundTruth(segmentation=frames.to_image(good, common_pb2.LABEL_U32)))
        masks = svc.segmenter.masks
        assert len(masks) == len(np.unique(good)) - 1
        many = np.arange(W * H, dtype=np.uint32).reshape(H, W)
        for bad in (common_pb2.Image(width=W, height=H, encoding=common_pb2.LABEL_U32, data=b"\0" * 10),
                    frames.to_image(render.rgb, common_pb2.RGB8),
                    common_pb2.Image(width=0, height=0, encoding=common_pb2.LABEL_U32),
                    frames.to_image(many, common_pb2.LABEL_U32)):
            on_gt(sim_pb2.GroundTruth(segmentation=bad))
        assert svc.rejected["ground_truth"] == 4 and svc.segmenter.masks is masks   # the last good masks stay
        assert svc.counters()["ground_truth_rejected"] == 4 and W * H > MAX_GT_LABELS
        svc.frame = Frame(common_pb2.Header(seq=1, wall_time_ns=time.time_ns()), render.rgb, render.depth,
                          render.intrinsics, render.T_world_cam, time.monotonic())
        t0 = time.monotonic()
        rep = svc._guard(svc.extract, perception_pb2.ExtractReply)(perception_pb2.ExtractRequest(
            header=common_pb2.Header(wall_time_ns=time.time_ns() + 60 * 10 ** 9)))
        assert not rep.ok and "after this clock" in rep.error and time.monotonic() - t0 < 1.0, rep
        rep = svc._guard(svc.extract, perception_pb2.ExtractReply)(perception_pb2.ExtractRequest(
            header=common_pb2.Header(wall_time_ns=time.time_ns() - 10 ** 9)))
        assert rep.ok, rep.error                     # a stamp in the past takes the kept frame
