"""press_toaster_lever: "Push the toaster lever down."

Task Description:
    A toaster stands on the kitchen table, its lever on the face towards the
    robot. The robot must push the lever's top (the geometric cue) down. The
    lever is spring-loaded upwards and latches once pushed past 85% of its
    travel, as a toaster's does.

Randomizations:
    Toaster centre x in [0.55, 0.62], y in [-0.15, 0.15], yaw uniform in
    [-25, 25] deg (lever facing the robot).

Success Conditions:
    The lever's joint is at least 80% of its travel (down).
"""

from __future__ import annotations

import math


from .. import props
from ..scripted import top_down
from .base import Task, register

TRAVEL = 0.06
LATCH = 0.85


@register
class PressToasterLever(Task):
    name = "press_toaster_lever"
    scene = "household"
    instruction = "Push the toaster lever down."
    target = "toaster"
    disturb_region = "lever_top"

    def build(self):
        return [props.toaster(travel=TRAVEL)]

    def randomize(self, rng):
        yaw = math.radians(float(rng.uniform(-25, 25)))
        self.place("toaster", float(rng.uniform(0.55, 0.62)), float(rng.uniform(-0.15, 0.15)), yaw=yaw)
        self.latched = False
        self._spring(stiffness=40.0, target=0.0)

    def _joint(self):
        return self.obj("toaster").articulation.active_joints[0]

    def _spring(self, stiffness: float, target: float) -> None:
        j = self._joint()
        j.set_drive_properties(stiffness, 2.0, force_limit=20.0)
        j.set_drive_target(target)

    def fraction(self) -> float:
        art = self.obj("toaster").articulation
        lo, hi = art.active_joints[0].limits[0]
        return float((art.qpos[0] - lo) / (hi - lo))

    def on_step(self):
        if not self.latched and self.fraction() >= LATCH:
            self.latched = True
            lo, hi = self._joint().limits[0]
            self._spring(stiffness=400.0, target=float(hi))

    def evaluate(self):
        f = self.fraction()
        return f >= 0.8, {"lever_fraction": f, "latched": self.latched}

    def demo(self, x):
        c, R, h = self.region("toaster", "lever_top")
        yaw = math.atan2(R[1, 0], R[0, 0])
        c = c - R[:, 0] * 0.012 * self.sim.object_scale     # the lever's outer part, away from the body
        x.sim.set_gripper(True)
        x.hold(0.4)
        Rd = top_down(yaw)                                   # the hand's long side along the toaster's face
        x.goto(c + [0, 0, 0.08], Rd, tol=0.006)
        x.goto(c + [0, 0, 0.01], Rd, speed=0.08, tol=0.006)
        x.goto(c - [0, 0, TRAVEL * self.sim.object_scale * 0.95], speed=0.05, tol=0.01, strict=False)
        x.up(0.10, strict=False)
