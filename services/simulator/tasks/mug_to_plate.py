"""mug_to_plate: "Pick up the mug by its handle and put it on the plate."

Task Description:
    A ceramic mug (one colour, handle included) and a plate lie on the
    household table. The robot must grasp the mug (by its handle: that is the
    refinement the task tests) and leave it resting upright on the plate.

Randomizations:
    Mug position x in [0.40, 0.55], y in [-0.25, 0.0]; plate x in [0.42, 0.60],
    y in [0.05, 0.25], at least 20 cm apart; mug yaw (so the handle's side)
    uniform in [-pi, pi]; plate yaw uniform.

Success Conditions:
    The mug's tilt is under 15 deg; its base centre lies within the plate's
    surface region (horizontally) and within 2 cm above the plate's top; the
    mug is not held by the gripper and moves slower than 5 cm/s.
"""

from __future__ import annotations

import math

import numpy as np

from .. import props
from ..scripted import top_down
from .base import Task, register, sample_layout


@register
class MugToPlate(Task):
    name = "mug_to_plate"
    scene = "household"
    instruction = "Pick up the mug by its handle and put it on the plate."
    target = "mug"
    fixtures = ("plate",)
    disturb_region = "handle"

    def build(self):
        return [props.mug(), props.plate()]

    def randomize(self, rng):
        pos = sample_layout(rng, {"mug": ((0.40, 0.55), (-0.25, 0.0), 0.08),
                                  "plate": ((0.42, 0.60), (0.05, 0.25), 0.12)})
        self.place("mug", *pos["mug"], yaw=float(rng.uniform(-math.pi, math.pi)))
        self.place("plate", *pos["plate"], yaw=float(rng.uniform(-math.pi, math.pi)))

    def evaluate(self):
        mug = self.position("mug")
        c, R, h = self.region("plate", "surface")
        local = R.T @ (mug - c)
        on_plate = bool(abs(local[0]) <= h[0] and abs(local[1]) <= h[1] and math.hypot(local[0], local[1]) <= h[0])
        height = float(mug[2] - (c[2] - h[2]))  # above the plate's top surface
        details = {"tilt_deg": self.tilt_deg("mug"), "on_plate": on_plate, "height_above_plate": height,
                   "held": self.sim.grasped == "mug", "speed": self.speed("mug")}
        ok = (details["tilt_deg"] < 15.0 and on_plate and -0.005 <= height <= 0.02
              and not details["held"] and details["speed"] < 0.05)
        return ok, details

    def demo(self, x):
        c, R, _ = self.region("mug", "handle")
        radial = R[:, 0]
        yaw = math.atan2(radial[1], radial[0])
        grasp = c + radial * 0.010 + np.array([0, 0, 0.012])   # the outer bar, upper half
        x.grasp_at(grasp, top_down(yaw))
        tcp, Rg = x.tcp()
        offset = tcp - self.position("mug")
        x.up(0.12)
        pc, _, ph = self.region("plate", "surface")
        goal = np.array([pc[0], pc[1], pc[2] - ph[2] + 0.008]) + offset
        x.goto(goal + [0, 0, 0.10], Rg, symmetric=False, tol=0.01)
        x.goto(goal, Rg, symmetric=False, speed=0.08)
        x.open()
        x.up(0.10, strict=False)
