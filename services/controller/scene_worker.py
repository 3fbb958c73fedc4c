"""The scene distance field's builder, in its own process beside the controller.

    python -m resem3d.controller.scene_worker --spec '{"controller": {...}, "bus": {...}}'

The controller service starts it (`ControllerService`, `scene_process = true`)
with its own resolved settings and bus settings, so the worker joins the bus
as the controller does (same user and credentials: it publishes and
subscribes nothing the controller may not). It subscribes to the joint state
and the RGB-D frames of `scene_cameras`, rebuilds the field at up to
`scene_rate_hz` (`scene_field.SceneFieldBuilder`) and publishes it on
``resem3d/<robot>/scene/field``; the control loop takes the newest one from
there.

Why a process of its own: the build's Python work holds the interpreter
lock, and the MPPI step drops and takes that lock again at every one of its
few hundred torch calls, waiting each time for whichever thread holds it
(CPython's convoy effect). Measured on this machine on a recorded frame of
mug_to_plate seed 100 (panda, K 512, H 16): the collision step took 8.2 ms
p50 alone and 14.1 ms with the builder as a thread of the same process at
10 Hz (its build 13.7 ms); against a thread that never releases the lock,
the batched FK alone took 542 ms instead of 4.7 ms. In a process of its own
the builder shares only the cores.

`SceneFieldWorker` is the same work as a thread on a given bus
(`scene_process = false`, and the tests). The worker exits when its parent
does (the service starts it with `runtime.spawn_dying_with_parent`; it also
notices its parent's pid change).
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import signal
import sys
import threading
import time

import numpy as np

from resem3d.proto import controller_pb2, keys, sensors_pb2

log = logging.getLogger("resem3d.controller.scene")


class SceneFieldWorker:
    """Depth frames + joint states in, `SceneField` messages out, on `bus`."""

    def __init__(self, config, bus) -> None:
        self.config, self.bus = config, bus
        self.lock = threading.Lock()
        self.frames: dict[str, tuple] = {}
        self.state_history: collections.deque = collections.deque(maxlen=64)   # (sim_time, q, holding)
        self.event = threading.Event()
        self.stop_event = threading.Event()
        self.thread: threading.Thread | None = None
        self.counts = {"fields": 0, "build_ms": 0.0, "frames": 0, "frames_without_state": 0, "build_errors": 0}

    def start(self) -> None:
        from resem3d import frames
        from resem3d.proto import scene_field_pb2
        from resem3d.robots import get_robot

        from .costs import BaseFrame, quat_to_matrix
        from .kinematics import ArmModel, TorchFK
        from .scene_field import SceneFieldBuilder
        from resem3d.robots.surface import RobotSurface

        c = self.config
        spec = get_robot(c.robot)
        arm = ArmModel(spec)
        base = BaseFrame(np.asarray(c.base_position, dtype=float),
                         quat_to_matrix(c.base_orientation or spec.mount_quat))
        self.names = spec.arm_joint_names
        self.robot = c.bus_robot
        self.builder = SceneFieldBuilder(TorchFK(arm), base, voxel=c.scene_voxel, lo=(-1.0, -1.0, c.scene_min_z),
                                         held_radius=c.scene_held_radius, min_points=c.scene_min_points,
                                         surface=RobotSurface(arm), object_radius=c.scene_object_radius,
                                         object_pad=c.scene_object_pad)
        self.objects: tuple | None = None       # newest (CostSpec.scene_exempt, scene_exempt_box), world frame
        self.field_pub = self.bus.publisher(keys.scene_field(self.robot), scene_field_pb2.SceneField,
                                            drop_when_congested=True)
        self.bus.subscribe(keys.joint_state(self.robot), sensors_pb2.JointState, self.on_joint_state)
        self.bus.subscribe(keys.controller_cost(self.robot), controller_pb2.CostSpec, self.on_cost_spec)
        for cam in c.scene_cameras:
            self.bus.subscribe(keys.rgbd(self.robot, cam), sensors_pb2.RgbdFrame, self.on_rgbd,
                               blobs=frames.RGBD_BLOBS)
        self.thread = threading.Thread(target=self._loop, name="scene-field", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(timeout=2.0)

    # -- callbacks (Zenoh's threads) ----------------------------------------------
    def on_joint_state(self, msg: sensors_pb2.JointState) -> None:
        from resem3d.robots import joint_positions

        if msg.robot and msg.robot != self.robot:
            return
        try:
            q = joint_positions(msg, self.names)
        except ValueError:
            return                          # the controller logs and counts a bad state; this only skips it
        holding = bool(msg.gripper_closed and msg.gripper_opening > 0.004)
        with self.lock:
            self.state_history.append((msg.header.sim_time, q, holding))

    def on_cost_spec(self, msg: controller_pb2.CostSpec) -> None:
        """The goal's touched objects (an empty goal: none). Non-finite points are dropped here; the
        controller rejects such a spec and says why."""
        pts = np.array([[p.x, p.y, p.z] for p in msg.scene_exempt][:64], dtype=float).reshape(-1, 3)
        boxes = [((b.lo.x, b.lo.y, b.lo.z), (b.hi.x, b.hi.y, b.hi.z)) for b in msg.scene_exempt_box][:64]
        with self.lock:
            self.objects = (pts[np.isfinite(pts).all(1)], boxes)

    def on_rgbd(self, msg, blobs) -> None:
        from resem3d.frames import RgbdView

        from .scene_field import depth_points

        view = RgbdView.from_message(msg, blobs)
        k = msg.intrinsics
        pts = depth_points(view.depth_m, k.fx, k.fy, k.cx, k.cy, view.T_world_camera, self.config.scene_stride)
        t = msg.header.sim_time
        with self.lock:
            hist = list(self.state_history)
            if not hist:                    # no joint state yet: the robot's points could not be left out
                self.counts["frames_without_state"] += 1
                return
            _, q, holding = min(hist, key=lambda h: abs(h[0] - t))
            self.frames[msg.camera or "camera"] = (pts, q, holding, t)
            self.counts["frames"] += 1
        self.event.set()

    # -- the build loop ------------------------------------------------------------
    def _loop(self) -> None:
        import torch

        from resem3d.proto import common_pb2 as cpb

        torch.set_num_threads(self.config.threads)   # per thread in OpenMP: the builder's FK uses this many
        period = 1.0 / self.config.scene_rate_hz
        while not self.stop_event.is_set():
            if not self.event.wait(0.5):
                continue
            self.event.clear()
            t0 = time.monotonic()
            try:
                with self.lock:
                    got, self.frames = self.frames, {}
                    objects, self.objects = self.objects, None
                if objects is not None:
                    self.builder.set_objects(*objects)
                for cam, (pts, q, holding, _) in got.items():
                    self.builder.add_frame(cam, pts, q, holding)
                field = self.builder.build()
                build_ms = (time.monotonic() - t0) * 1e3
                if field is not None:
                    sim_time = max(t for *_, t in got.values()) if got else 0.0
                    msg = field.to_proto(cpb.Header(sim_time=sim_time, wall_time_ns=time.time_ns(), frame_id="base"))
                    msg.robot, msg.build_ms = self.robot, build_ms
                    self.field_pub.put(msg)
                    self.counts["fields"] += 1
                    self.counts["build_ms"] = build_ms
            except Exception:  # a bad frame must not end the loop
                self.counts["build_errors"] += 1
                log.exception("scene field build failed")
            self.stop_event.wait(max(0.0, period - (time.monotonic() - t0)))


def worker_command(config, bus_config) -> list[str]:
    """The command line that runs the worker for a controller's settings and bus settings."""
    import dataclasses

    spec = {"controller": dataclasses.asdict(config), "bus": dataclasses.asdict(bus_config)}
    return [sys.executable, "-m", "resem3d.controller.scene_worker", "--spec", json.dumps(spec),
            "--parent", str(os.getpid())]


def main(argv: list[str] | None = None) -> int:
    from resem3d import logs
    from resem3d.bus import Bus, BusConfig
    from resem3d.config import ConfigError

    from .service import ControllerConfig

    parser = argparse.ArgumentParser(prog="python -m resem3d.controller.scene_worker",
                                     description="The controller's scene distance field builder.")
    parser.add_argument("--spec", required=True, help="JSON: {'controller': settings, 'bus': settings}")
    parser.add_argument("--parent", type=int, default=0, help="exit when this process is no longer the parent")
    parser.add_argument("--log-level", default=os.environ.get("RESEM3D_LOG_LEVEL", "info"))
    args = parser.parse_args(argv)
    logs.setup("controller.scene", args.log_level)
    try:
        spec = json.loads(args.spec)
        config = ControllerConfig(**spec["controller"])
        bus_config = BusConfig(**spec["bus"])
    except (ValueError, TypeError, KeyError, ConfigError) as exc:
        print(f"scene worker: bad --spec: {exc}", file=sys.stderr)
        return 2
    parent = args.parent or os.getppid()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    bus = Bus(bus_config)
    worker = SceneFieldWorker(config, bus)
    try:
        worker.start()
        log.info("scene field worker running for %s (cameras %s)", config.bus_robot, config.scene_cameras)
        while not stop.wait(1.0):
            if os.getppid() != parent:      # the controller is gone (a platform without PDEATHSIG)
                break
    finally:
        worker.stop()
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
