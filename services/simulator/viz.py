"""What the simulator logs to rerun (a thin layer: no engine calls in here).

| entity | what | rate |
|---|---|---|
| world/<robot>/... | the robot's URDF through rerun's URDF loader (meshes, static joints), once per episode | |
| world/robot/base | the URDF root frame in the world (named frames: `tf#/world` -> root link) | per episode |
| world/robot/joints/<joint> | the joint's transform (parent link -> child link frame) | `state_hz` |
| world/robot/tcp | the tool centre point | `state_hz` |
| world/objects/<name> | the object's pose (Transform3D) with its name; its regions as boxes (world) | `state_hz` |
| world/camera/<cam> | the camera's pose and pinhole (OpenCV axes) | `image_hz` |
| world/camera/<cam>/rgb | the rendered colour image (JPEG) | `image_hz` |
| world/camera/<cam>/depth, segmentation | depth (mm) and the segmentation, labelled object/part | `depth_hz` |
| simulator/check/<metric> | the task's success check values (scalars) | `check_hz` |
| simulator/events | resets, disturbances, emergency stops (text log) | as they happen |

URDF meshes: rerun resolves ``package://`` with ROS_PACKAGE_PATH; it is set here
to example-robot-data's share folder when unset.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from resem3d import viz

log = logging.getLogger("resem3d.simulator.viz")


def _ros_package_path() -> None:
    if os.environ.get("ROS_PACKAGE_PATH"):
        return
    try:
        from resem3d.robots import example_robot_data_share

        os.environ["ROS_PACKAGE_PATH"] = str(example_robot_data_share())
    except Exception as exc:  # meshes then fail to resolve; the frames still work
        log.debug("no example-robot-data share folder: %s", exc)


def _xyzw(wxyz) -> list[float]:
    w, x, y, z = (float(v) for v in wxyz)
    return [x, y, z, w]


class SimViz:
    """Rate-limited logging of the simulator's state; every method is a no-op without a stream."""

    def __init__(self, rec, *, state_hz: float = 5.0, image_hz: float = 2.0, depth_hz: float = 1.0,
                 check_hz: float = 1.0, episodes: viz.Episodes = viz.EPISODES) -> None:
        self.rec = rec
        self.episodes = episodes
        self.state_rate = viz.RateLimit(state_hz)
        self.image_rate = viz.RateLimit(image_hz)
        self.depth_rate = viz.RateLimit(depth_hz)
        self.check_rate = viz.RateLimit(check_hz)
        self.tree = None
        self.errors = 0
        self._urdf_logged: str | None = None

    def _guard(self, fn, *args) -> None:
        if self.rec is None:
            return
        try:
            fn(*args)
        except Exception as exc:  # logging must never stop the simulator
            self.errors += 1
            if self.errors in (1, 10, 100):
                log.warning("rerun logging failed (%d so far): %s", self.errors, exc)

    # -- per episode ---------------------------------------------------------------
    def episode(self, info: viz.EpisodeInfo, urdf_path, base_position, base_wxyz, scene, labels: dict) -> None:
        """At each reset: the robot model, its base, the segmentation labels, an event line."""
        self._guard(self._episode, info, urdf_path, base_position, base_wxyz, scene, labels)

    def _episode(self, info, urdf_path, base_position, base_wxyz, scene, labels) -> None:
        import rerun as rr

        rec = self.rec
        viz.set_time(rec, 0.0, info.start_wall_ns, self.episodes)
        if self._urdf_logged != str(urdf_path):
            _ros_package_path()
            self.tree = rr.urdf.UrdfTree.from_file_path(str(urdf_path), "world")
            self.tree.log_urdf_to_recording(rec)
            self._urdf_logged = str(urdf_path)
        root = self.tree.root_link().name
        rec.log("world/robot/base", rr.Transform3D(translation=[float(v) for v in base_position],
                                                   quaternion=_xyzw(base_wxyz), parent_frame="tf#/world",
                                                   child_frame=root))
        ctx = [rr.AnnotationInfo(id=0, label="nothing", color=(0, 0, 0))]
        rng = np.random.default_rng(0)
        for i, (obj, part) in sorted(labels.items()):
            color = tuple(int(c) for c in rng.integers(40, 255, 3))
            ctx.append(rr.AnnotationInfo(id=int(i), label=f"{obj}/{part}" if part else obj, color=color))
        rec.log("world/camera", rr.AnnotationContext(ctx))
        rec.log("simulator/events", rr.TextLog(
            f"episode {info.episode}: reset to {scene.task} seed {scene.seed} ({scene.setting}): "
            f"{scene.instruction}", level="INFO"))

    def event(self, text: str, level: str = "INFO", sim_time: float | None = None) -> None:
        def go():
            import rerun as rr

            if sim_time is not None:
                viz.set_time(self.rec, sim_time, 0, self.episodes)
            self.rec.log("simulator/events", rr.TextLog(text, level=level))
        self._guard(go)

    # -- state ---------------------------------------------------------------------
    def state_due(self) -> bool:
        return self.rec is not None and self.state_rate.ready()

    def state(self, sim_time: float, joint_names, joint_positions, tcp_position, objects) -> None:
        """Joint transforms, the tool and the objects (`objects`: SceneDescription.objects);
        call when `state_due`."""
        self._guard(self._state, sim_time, joint_names, joint_positions, tcp_position, objects)

    def _state(self, sim_time, joint_names, joint_positions, tcp_position, objects) -> None:
        import rerun as rr

        rec = self.rec
        viz.set_time(rec, sim_time, 0, self.episodes)
        if self.tree is not None:
            for name, value in zip(joint_names, joint_positions):
                joint = self.tree.get_joint_by_name(name)
                if joint is not None:
                    rec.log(f"world/robot/joints/{name}", joint.compute_transform(float(value), clamp=False))
        rec.log("world/robot/tcp", rr.Points3D([np.asarray(tcp_position, float)], radii=0.01,
                                                colors=[(255, 200, 0)], labels=["tcp"]))
        for o in objects:
            p, q = o.pose.position, o.pose.orientation
            rec.log(f"world/objects/{o.name}", rr.Transform3D(translation=[p.x, p.y, p.z],
                                                                quaternion=[q.x, q.y, q.z, q.w]))
            rec.log(f"world/objects/{o.name}/origin", rr.Points3D([[0, 0, 0]], radii=0.006, labels=[o.name]))
            if o.regions:
                rec.log(f"world/regions/{o.name}", rr.Boxes3D(
                    centers=[[r.pose.position.x, r.pose.position.y, r.pose.position.z] for r in o.regions],
                    half_sizes=[[r.half_extents.x, r.half_extents.y, r.half_extents.z] for r in o.regions],
                    quaternions=[[r.pose.orientation.x, r.pose.orientation.y, r.pose.orientation.z,
                                  r.pose.orientation.w] if r.pose.orientation.w or r.pose.orientation.x
                                 or r.pose.orientation.y or r.pose.orientation.z else [0, 0, 0, 1]
                                 for r in o.regions],
                    labels=[r.name for r in o.regions], colors=[(120, 200, 255)] * len(o.regions)))

    # -- cameras -------------------------------------------------------------------
    def frame_due(self, camera: str) -> bool:
        return self.rec is not None and self.image_rate.ready(camera)

    def frame(self, camera: str, rgb, depth_m, ids, intrinsics: dict, position, rotation, sim_time: float,
              wall_ns: int = 0) -> None:
        """One camera's images with its pose and pinhole (call when `frame_due`)."""
        self._guard(self._frame, camera, rgb, depth_m, ids, intrinsics, position, rotation, sim_time, wall_ns)

    def _frame(self, camera, rgb, depth_m, ids, k, position, rotation, sim_time, wall_ns) -> None:
        import rerun as rr

        rec = self.rec
        viz.set_time(rec, sim_time, wall_ns, self.episodes)
        base = f"world/camera/{camera}"
        rec.log(base, rr.Transform3D(translation=np.asarray(position, float),
                                     mat3x3=np.asarray(rotation, float)))
        rec.log(base, rr.Pinhole(focal_length=[k["fx"], k["fy"]], principal_point=[k["cx"], k["cy"]],
                                 width=int(k["width"]), height=int(k["height"]),
                                 camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.2))
        rec.log(f"{base}/rgb", rr.Image(np.ascontiguousarray(rgb)).compress(jpeg_quality=80))
        if not self.depth_rate.ready(camera):
            return
        if depth_m is not None:   # millimetres as uint16: half the bytes of float metres
            mm = np.clip(np.nan_to_num(np.asarray(depth_m, np.float32) * 1000.0), 0, 65535).astype(np.uint16)
            rec.log(f"{base}/depth", rr.DepthImage(mm, meter=1000.0))
        if ids is not None:
            rec.log(f"{base}/segmentation", rr.SegmentationImage(np.asarray(ids).astype(np.uint16)))

    # -- the success check -----------------------------------------------------------
    def check_due(self) -> bool:
        return self.rec is not None and self.check_rate.ready()

    def check(self, sim_time: float, success: bool, metrics: dict[str, float], verdict: bool = False) -> None:
        """The task's success check (`verdict`: it was asked for, also written to the log)."""
        def go():
            import rerun as rr

            viz.set_time(self.rec, sim_time, 0, self.episodes)
            self.rec.log("simulator/check/success", rr.Scalars(float(bool(success))))
            for name, value in metrics.items():
                if np.isfinite(value):
                    self.rec.log(f"simulator/check/{name}", rr.Scalars(float(value)))
            if verdict:
                details = ", ".join(f"{k}={v:g}" for k, v in sorted(metrics.items()))
                self.rec.log("simulator/events", rr.TextLog(
                    f"success check: {'PASS' if success else 'fail'} ({details})",
                    level="INFO" if success else "WARN"))
        self._guard(go)
