"""The simulator core, usable in-process (no bus): scene, robot, cameras, tasks.

    from resem3d.simulator.engine import SimEngine, EngineConfig
    sim = SimEngine(EngineConfig(robot="panda", width=640, height=480))
    scene = sim.reset("mug_to_plate", seed=0)          # a SceneInfo (objects, parts, regions)
    sim.step(np.zeros(7))                               # one control period (1/control_hz s)
    sim.set_gripper(close=True)
    frame = sim.capture("front")                        # RGB, depth (m), entity ids
    ok, details = sim.evaluate()

Every reset builds a fresh SAPIEN scene (CPU PhysX, fixed time step), so a
seed gives the same episode whatever ran before. The workcell is the same for
every task of a scene kind: the robot's base at the origin on a table whose top
is z = 0, facing +x; cameras fixed where a workcell's would be (``front``
across the table, ``side`` to the robot's right), never aimed per task.
"""

from __future__ import annotations

import logging
import math
import zlib
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from resem3d import config as cfg

from . import vulkan
from .camera import Camera, CameraSpec, DepthNoise, Frame, apply_depth_noise
from .objects import BuiltObject, build_object, quat_to_matrix

log = logging.getLogger("resem3d.simulator.engine")

TABLE_TOP = 0.0
GRASP_WINDOW_S = 2.0    # s: closing fingers may attach an object this long after the close command

WORKCELL_CAMERAS = {
    # name: (eye, target): fixed for every task
    "front": ((1.05, 0.0, 0.60), (0.45, 0.0, 0.02)),
    "side": ((0.50, -0.95, 0.65), (0.50, 0.0, 0.05)),
}

SCENE_STYLE = {
    "household": {"table": (0.55, 0.40, 0.27, 1.0), "floor": (0.35, 0.33, 0.30, 1.0), "wall": (0.85, 0.82, 0.75, 1.0)},
    "chemistry": {"table": (0.15, 0.17, 0.18, 1.0), "floor": (0.55, 0.57, 0.60, 1.0), "wall": (0.92, 0.94, 0.95, 1.0)},
}


@dataclass(kw_only=True)
class EngineConfig:
    """Simulator settings (the service's Config extends these).

    grasp: 'assisted' attaches an object when the closing fingers both touch
    it (default; see robot.py), 'physical' relies on friction alone.
    robot_visuals: 'full' loads the URDF's visual meshes, 'simple' renders
    its collision meshes instead (coarser, faster), 'none' renders the robot
    invisible (fastest; its links still collide).

    Realism is the default (benchmarks.md; the realistic-conditions issue):
    the arm drawn with its full meshes, the D435i-like depth noise on and
    2-5 seeded distractors from the asset library (``clutter.py``).
    ``robot_visuals="none"``, ``depth_noise=False``, ``distractors=[0, 0]`` is
    the old kind scene, an explicit option.
    distractors: [min, max], inclusive; the count of an episode is drawn from its seed.
    """

    robot: str = "panda"
    physics_hz: float = 240.0
    control_hz: float = 20.0
    render: bool = True
    cameras: list[str] = field(default_factory=lambda: ["front"])
    width: int = 640
    height: int = 480
    grasp: Literal["assisted", "physical"] = "assisted"
    robot_visuals: Literal["full", "simple", "none"] = "full"
    depth_noise: bool = True
    glass_holes: bool = False
    distractors: list[int] = field(default_factory=lambda: [2, 5])

    def __post_init__(self) -> None:
        s = "simulator"
        cfg.check(self.robot in ("panda", "ur5e"), s, "robot", self.robot, "'panda' or 'ur5e'")
        cfg.check(30.0 <= self.physics_hz <= 2000.0, s, "physics_hz", self.physics_hz, "30..2000")
        cfg.check(0.5 <= self.control_hz <= self.physics_hz, s, "control_hz", self.control_hz,
                  "0.5..physics_hz")
        ratio = self.physics_hz / self.control_hz
        cfg.check(abs(ratio - round(ratio)) < 1e-6, s, "control_hz", self.control_hz,
                  "a divisor of physics_hz (an integer number of physics steps per control period)")
        bad = [c for c in self.cameras if c not in WORKCELL_CAMERAS]
        cfg.check(not bad, s, "cameras", self.cameras, f"names from {sorted(WORKCELL_CAMERAS)}")
        cfg.check(16 <= self.width <= 1920 and 16 <= self.height <= 1080, s, "width/height",
                  (self.width, self.height), "16..1920 x 16..1080")
        cfg.check(self.grasp in ("assisted", "physical"), s, "grasp", self.grasp, "'assisted' or 'physical'")
        cfg.check(self.robot_visuals in ("full", "simple", "none"), s, "robot_visuals", self.robot_visuals,
                  "'full', 'simple' or 'none'")
        d = list(self.distractors)
        cfg.check(len(d) == 2 and all(isinstance(v, int) for v in d) and 0 <= d[0] <= d[1] <= 8, s,
                  "distractors", self.distractors, "[min, max] with 0 <= min <= max <= 8")
        self.distractors = d


@dataclass
class Attachment:
    obj: str
    link: str
    drive: object


class SimEngine:
    def __init__(self, config: EngineConfig | None = None) -> None:
        self.config = config or EngineConfig()
        if self.config.render:
            vulkan.configure()
        import sapien  # after the driver is configured

        if self.config.render:
            sapien.render.set_camera_shader_dir("minimal")

        self.physics_dt = 1.0 / self.config.physics_hz
        self.substeps = int(round(self.config.physics_hz / self.config.control_hz))
        self.control_dt = self.substeps * self.physics_dt
        self.task = None
        self.scene = None
        self.objects: dict[str, BuiltObject] = {}
        self.cameras: dict[str, Camera] = {}
        self.robot = None
        self.noise = DepthNoise(enabled=self.config.depth_noise, glass_holes=self.config.glass_holes)

    # -- episode ---------------------------------------------------------------
    def reset(self, task: str, seed: int = 0, *, setting: str = "static", object_scale: float = 1.0,
              options: dict | None = None):
        import sapien

        from .robot import Robot, describe
        from .tasks import make_task

        if setting not in ("static", "disturbance"):
            raise ValueError(f"setting {setting!r} is not valid: expected 'static' or 'disturbance'")
        if not (0.25 <= object_scale <= 2.0):
            raise ValueError(f"object_scale {object_scale!r} is not valid: expected 0.25..2.0")
        new_task = make_task(task, self, options or {})   # an unknown name fails before anything changes
        self.close_scene()
        self.task = new_task
        self.seed = int(seed)
        self.setting = setting
        self.object_scale = float(object_scale)
        self.rng = np.random.default_rng([self.seed, 1])       # layout
        self.noise_rng = np.random.default_rng([self.seed, 2])  # depth noise
        self.disturb_rng = np.random.default_rng([self.seed, 3, zlib.crc32(task.encode())])

        if self.config.render:
            self.scene = sapien.Scene()
        else:
            self.scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        self.scene.set_timestep(self.physics_dt)
        self._build_workcell(self.task.scene)
        desc = describe(self.config.robot)
        base = sapien.Pose([0, 0, TABLE_TOP], [np.cos(desc.base_yaw / 2), 0, 0, np.sin(desc.base_yaw / 2)])
        self.robot = Robot(self.scene, desc, base,
                           physics_dt=self.physics_dt,
                           with_visuals=self.config.render and self.config.robot_visuals != "none",
                           simple_visuals=self.config.robot_visuals == "simple")
        self._ignore_base_table_contacts()
        self.objects = {}
        for spec in self.task.build():
            spec = spec.scaled(self.object_scale) if self.task.scalable(spec.name) else spec
            self.objects[spec.name] = build_object(self.scene, spec, visuals=self.config.render)
        self.task.randomize(self.rng)
        self.clutter: list[str] = []
        self.clutter_contacts: dict[str, int] = {}
        self._clutter_touching: set[str] = set()
        self._clutter_ids = None
        if self.task.clutter:
            from .clutter import add_clutter

            self.clutter = add_clutter(self, np.random.default_rng([self.seed, 4, zlib.crc32(task.encode())]),
                                       tuple(self.config.distractors))
        if self.config.render:
            self.scene.set_ambient_light([0.45, 0.45, 0.45])
            self.scene.add_directional_light([0.3, 0.6, -1.0], [0.8, 0.8, 0.8])
            self.scene.add_directional_light([-0.5, -0.3, -1.0], [0.3, 0.3, 0.3])
            self.cameras = {}
            for name in self.config.cameras:
                eye, target = WORKCELL_CAMERAS[name]
                self.cameras[name] = Camera(self.scene, CameraSpec(name=name, eye=eye, target=target,
                                                                   width=self.config.width,
                                                                   height=self.config.height))
        self.attachment: Attachment | None = None
        self._grasp_until = -math.inf      # sim time until which closing fingers may attach (assisted)
        self.tick = 0
        self.sim_time = 0.0
        self.disturbed = False
        self.disturbance: dict | None = None
        # settle objects (robot held) so that the episode starts at rest
        for _ in range(int(0.3 / self.physics_dt)):
            self.robot.before_physics_step()
            self.scene.step()
        self.task.after_settle()
        self._labels = None
        return self.describe()

    def _ignore_base_table_contacts(self) -> None:
        """The base and the first moving link sit on the table top: no contacts between them
        and the table (a UR's shoulder cylinder reaches below its base frame and would lock it)."""
        import sapien

        bit = 1 << 29
        for comp in [self.table.find_component_by_type(sapien.physx.PhysxRigidBaseComponent),
                     *self.robot.articulation.links[:2]]:
            for shape in comp.collision_shapes:
                g = shape.get_collision_groups()
                shape.set_collision_groups([g[0], g[1], g[2] | bit, g[3]])

    def close_scene(self) -> None:
        self.scene = None
        self.objects = {}
        self.cameras = {}
        self.robot = None
        self.attachment = None

    def _build_workcell(self, kind: str) -> None:
        import sapien

        style = SCENE_STYLE[kind]
        b = self.scene.create_actor_builder()
        half = [0.65, 0.75, 0.025]
        center = [0.35, 0.0, TABLE_TOP - half[2]]
        mat = self.scene.create_physical_material(0.8, 0.8, 0.0)
        b.add_box_collision(sapien.Pose(center), half_size=half, material=mat)
        if self.config.render:
            b.add_box_visual(sapien.Pose(center), half_size=half, material=list(style["table"]))
            b.add_box_visual(sapien.Pose([0.35, 0, -0.76]), half_size=[3, 3, 0.01], material=list(style["floor"]))
            b.add_box_visual(sapien.Pose([-0.6, 0, 0.5]), half_size=[0.01, 3, 1.3], material=list(style["wall"]))
        b.set_physx_body_type("static")
        self.table = b.build(name="table")

    # -- stepping --------------------------------------------------------------
    def step(self, velocity: np.ndarray | None = None, brake_now=None) -> None:
        """Advance one control period with `velocity` (arm joints, rad/s; None = 0).

        The velocity passes the robot's safety check (clamped to limits);
        a NaN or wrong-length command raises ValueError and nothing moves.
        `brake_now`: polled between physics substeps; true brakes the arm there, within the
        period (a dead controller noticed mid-step brakes up to a period sooner).
        """
        if velocity is None:
            velocity = np.zeros(len(self.robot.arm_idx))
        v, reason = self.robot.check_command(velocity)
        if v is None:
            raise ValueError(f"command rejected: {reason}")
        self.robot.set_velocity(v)
        touching: set[str] = set()
        for _ in range(self.substeps):
            if brake_now is not None and not self.robot.braking and brake_now():
                self.robot.brake()
            self.robot.before_physics_step()
            self.scene.step()
            if self.clutter:
                touching |= self._arm_clutter_contacts()
        self.tick += 1
        self.sim_time = self.tick * self.control_dt
        if self.clutter:
            for name in touching - self._clutter_touching:
                self.clutter_contacts[name] = self.clutter_contacts.get(name, 0) + 1
            self._clutter_touching = touching
        self._update_grasp()
        self.task.on_step()
        if self.setting == "disturbance" and not self.disturbed:
            target = self.task.disturb_point()
            if target is not None and np.linalg.norm(self.tcp_position() - target) < 0.15:
                self.disturb()

    def _arm_clutter_contacts(self) -> set[str]:
        """The distractors an arm link touches after this physics step, from PhysX's contact report
        (read every physics step: a knock can last less than a control period). `step()` counts a
        touch once however many periods it lasts: `clutter_contacts` {distractor: touches}. A
        contact is a pair with an impulse or a separation under 2 mm, as for the fingers; the held
        object touching a distractor does not count (it is not the arm)."""
        if self._clutter_ids is None:
            self._clutter_ids = ({id(link) for link in self.robot.articulation.links},
                                 {id(comp): name for name in self.clutter for comp in self.objects[name].links.values()})
        arm, bodies = self._clutter_ids
        now: set[str] = set()
        for c in self.scene.get_contacts():
            b0, b1 = c.bodies
            for a, b in ((b0, b1), (b1, b0)):
                if id(a) in arm and id(b) in bodies:
                    if any(np.linalg.norm(p.impulse) > 0 or p.separation < 0.002 for p in c.points):
                        now.add(bodies[id(b)])
        return now

    def brake(self) -> None:
        """Stop the arm now (Robot.brake); the next non-zero command releases it."""
        self.robot.brake()

    def set_gripper(self, close: bool) -> None:
        if close and not self.robot.gripper_closed:
            self._grasp_until = self.sim_time + GRASP_WINDOW_S
        self.robot.set_gripper(close)
        if not close and self.attachment is not None:
            self._detach()

    def tcp_position(self) -> np.ndarray:
        return np.asarray(self.robot.tcp_pose().p, float)

    # -- grasping ------------------------------------------------------------
    def _body_owner(self, body) -> tuple[str, str] | None:
        for name, obj in self.objects.items():
            for link, comp in obj.links.items():
                if comp is body:
                    return name, link
        return None

    def touching(self) -> dict[str, set[tuple[str, str]]]:
        """Which (object, link) each finger touches now."""
        fingers = {id(f): f.name for f in self.robot.fingers}
        out: dict[str, set] = {n: set() for n in fingers.values()}
        for c in self.scene.get_contacts():
            b0, b1 = c.bodies
            for a, b in ((b0, b1), (b1, b0)):
                if id(a) in fingers:
                    if not any(np.linalg.norm(p.impulse) > 0 or p.separation < 0.002 for p in c.points):
                        continue
                    owner = self._body_owner(b)
                    if owner is not None:
                        out[fingers[id(a)]].add(owner)
        return out

    def _update_grasp(self) -> None:
        """Assisted grasp: attach what both *closing* fingers touch. Only while they close: from the
        close command until they have closed on nothing or `GRASP_WINDOW_S` has passed. A gripper
        closed empty that then presses on a part (a toaster's lever, seed 101: pressing spread the
        fingers 4 mm over the lever's edge) does not grasp it; before this window the lever was
        attached that way, and the hand moving up lifted it back out of its latch."""
        if self.config.grasp != "assisted" or not self.robot.gripper_closed or self.attachment is not None:
            return
        if self.sim_time > self._grasp_until:
            return
        if self.robot.gripper_opening < 2 * self.robot.desc.finger_closed + 0.003:
            self._grasp_until = -math.inf    # the fingers closed on nothing: this close grasps nothing
            return
        touch = list(self.touching().values())
        if len(touch) < 2:
            return
        common = set.intersection(*touch)
        for name, link in sorted(common):
            obj = self.objects[name]
            comp = obj.links[link]
            if obj.spec.kind == "static" and obj.articulation is None:
                continue
            if obj.articulation is not None and link == obj.spec.links[0].name and obj.spec.kind != "dynamic":
                continue
            self._attach(name, link, comp)
            return

    def _attach(self, name: str, link: str, comp) -> None:
        hand = self.robot.hand
        pose_in_hand = hand.entity.pose.inv() * comp.entity.pose
        drive = self.scene.create_drive(hand, pose_in_hand, comp, __import__("sapien").Pose())
        drive.set_limit_x(0, 0)
        drive.set_limit_y(0, 0)
        drive.set_limit_z(0, 0)
        drive.set_limit_twist(0, 0)
        drive.set_limit_cone(0, 0)
        self.attachment = Attachment(name, link, drive)
        # The drive holds the object; fingers that went on closing pushed through its compliance:
        # on a lying pestle's handle they closed from 19.6 mm to under 2 mm while the hand turned it end
        # down, the gripper read as empty, the program's held-check failed and it let the pestle
        # fall (seed 101). A real gripper stops at the object's width: the fingers stay there.
        self.robot.hold_fingers(self.robot.gripper_opening)
        log.debug("assisted grasp: attached %s/%s", name, link)

    def _detach(self) -> None:
        drive = self.attachment.drive
        drive.entity.remove_component(drive)
        self.attachment = None

    @property
    def grasped(self) -> str | None:
        """The object held: attached (assisted) or squeezed by both fingers (physical)."""
        if self.attachment is not None:
            return self.attachment.obj
        if self.robot.gripper_closed:
            touch = list(self.touching().values())
            if len(touch) >= 2:
                common = set.intersection(*touch)
                if common:
                    return sorted(common)[0][0]
        return None

    # -- disturbance --------------------------------------------------------
    def disturb(self, obj: str | None = None, distance: float | None = None,
                direction: float | None = None) -> dict:
        """Move `obj` (default: the task's target) in the table plane.

        Default distance: uniform 5-10 cm, direction uniform (seeded), redrawn
        until the new place stays on the workspace. A held object is released first.
        """
        import sapien

        name = obj or self.task.target
        o = self.objects[name]
        if self.attachment is not None and self.attachment.obj == name:
            self._detach()
        for _ in range(50):
            d = distance if distance is not None else float(self.disturb_rng.uniform(0.05, 0.10))
            a = direction if direction is not None else float(self.disturb_rng.uniform(-math.pi, math.pi))
            delta = np.array([d * math.cos(a), d * math.sin(a), 0.0])
            p = np.asarray(o.pose.p) + delta
            if (0.3 <= p[0] <= 0.75 and -0.35 <= p[1] <= 0.35) or (distance is not None and direction is not None):
                break
        o.set_pose(sapien.Pose(list(p), list(o.pose.q)))
        self.disturbed = True
        self.disturbance = {"object": name, "displacement": delta.tolist(), "sim_time": self.sim_time}
        self._labels = None
        return self.disturbance

    # -- observation ---------------------------------------------------------
    def capture(self, camera: str, *, noise: bool | None = None) -> Frame:
        """Render `camera` now: RGB, depth (metres, 0 = none), entity ids."""
        self.start_capture([camera])
        return self.finish_capture(camera, noise=noise)

    def start_capture(self, cameras: list[str]) -> None:
        """Copy the scene's state to the renderer and submit the cameras' renders.

        finish_capture() may then run on another thread while the physics steps
        on (the service does so); start_capture must not be called again before
        every started camera has been finished."""
        for camera in cameras:
            if camera not in self.cameras:
                raise KeyError(f"no camera {camera!r}; configured: {sorted(self.cameras)}")
        for o in self.objects.values():
            o.sync_visuals()
        self.scene.update_render()
        for camera in cameras:
            self.cameras[camera].start(self.sim_time)

    def finish_capture(self, camera: str, *, noise: bool | None = None) -> Frame:
        frame = self.cameras[camera].finish()
        if self.noise.enabled if noise is None else noise:
            glass = None
            if self.noise.glass_holes:
                glass_ids = [i for i, (obj, _p) in self.label_parts().items()
                             if obj in self.objects and self.objects[obj].spec.material == "glass"]
                glass = np.isin(frame.ids, glass_ids)
            frame.depth = apply_depth_noise(frame.depth, self.noise_rng, self.noise, glass)
        return frame

    def label_parts(self) -> dict[int, tuple[str, str]]:
        """Entity id -> (object, part): objects' parts, robot links as ('panda', link), table."""
        if self._labels is None:
            labels = {}
            for name, obj in self.objects.items():
                for ent, _link, part in obj.visuals:
                    labels[ent.per_scene_id] = (name, part)
            for link in self.robot.articulation.links:
                labels[link.entity.per_scene_id] = (self.robot.desc.name, link.name)
            labels[self.table.per_scene_id] = ("table", "top")
            self._labels = labels
        return self._labels

    def joint_state(self) -> dict:
        pose = self.robot.tcp_pose()
        return {"names": list(self.robot.desc.arm_joints), "position": self.robot.q, "velocity": self.robot.dq,
                "gripper_opening": self.robot.gripper_opening, "gripper_closed": self.robot.gripper_closed,
                "ee_position": np.asarray(pose.p, float), "ee_quat": np.asarray(pose.q, float)}

    def evaluate(self, point=None) -> tuple[bool, dict]:
        """(success, details) from simulator state only; `point` (world, metres) is the
        pipeline's answer for the grounding scenes (ignored by the manipulation tasks)."""
        if point is not None:
            self.task.pointed = np.asarray(point, float)
        ok, details = self.task.evaluate()
        return bool(ok), details

    def describe(self):
        from .tasks import SceneInfo

        return SceneInfo.of(self)

    def region(self, obj: str, region: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.objects[obj].region_world(region)

    def object_rotation(self, obj: str) -> np.ndarray:
        return quat_to_matrix(self.objects[obj].pose.q)
