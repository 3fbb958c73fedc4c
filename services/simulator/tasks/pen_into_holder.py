"""pen_into_holder: "Put the pen into the pen holder."

Task Description:
    A pen lies on the desk next to a cylindrical pen holder. The robot must
    pick the pen up, turn it upright (its end is the geometric cue) and drop it
    into the holder through its opening (the positional cue).

Randomizations:
    Pen middle x in [0.40, 0.52], y in [-0.22, -0.05], lying
    with yaw uniform in [-pi, pi]; holder x in [0.45, 0.60], y in [0.08,
    0.24]; at least 20 cm apart.

Success Conditions:
    The pen's lower end (whichever end is lower) is inside the holder (within
    its inner radius, between its floor and its rim), the pen's axis is
    within 30 deg of vertical, and the pen is not held.
"""

from __future__ import annotations

import math

import numpy as np

from .. import props
from .base import Task, register, sample_layout

PEN_LENGTH = 0.136


@register
class PenIntoHolder(Task):
    name = "pen_into_holder"
    scene = "household"
    instruction = "Put the pen into the pen holder."
    target = "pen"
    fixtures = ("holder",)
    disturb_region = "end"

    def build(self):
        return [props.pen(), props.pen_holder()]

    def randomize(self, rng):
        pos = sample_layout(rng, {"pen": ((0.40, 0.52), (-0.22, -0.05), 0.10),
                                  "holder": ((0.45, 0.60), (0.08, 0.24), 0.06)})
        self.place_lying("pen", *pos["pen"], yaw=float(rng.uniform(-math.pi, math.pi)), height=0.0056, length=0.136)
        self.place("holder", *pos["holder"])

    def lower_end(self) -> np.ndarray:
        s = self.sim.object_scale
        a, b = self.point("pen", [0, 0, 0]), self.point("pen", [0, 0, PEN_LENGTH * s])
        return a if a[2] <= b[2] else b

    def evaluate(self):
        end = self.lower_end()
        c, R, h = self.region("holder", "inside")
        local = R.T @ (end - c)
        inside = bool(math.hypot(local[0], local[1]) <= h[0] and abs(local[2]) <= h[2] + 0.005)
        tilt = math.degrees(math.acos(min(1.0, abs(float(self.axis("pen")[2])))))
        details = {"end_inside": inside, "tilt_deg": tilt, "held": self.sim.grasped == "pen",
                   "end_height_above_floor": float(local[2] + h[2])}
        return inside and tilt < 30.0 and not details["held"], details

    def demo(self, x):
        s = self.sim.object_scale
        x.grasp_lying("pen", 0.105 * s)
        x.up(0.25)
        oc, _, oh = self.region("holder", "opening")
        R = x.upright("pen")
        x.move_object("pen", R, [0, 0, 0], oc + [0, 0, 0.06], tol=0.006, rtol=0.05, free_yaw=True)
        x.move_object("pen", x.object_pose("pen")[1], [0, 0, 0], oc - [0, 0, 0.065], speed=0.06, tol=0.006, rtol=0.05)
        x.open()
        x.up(0.10, strict=False)
