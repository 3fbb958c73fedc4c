"""tube_into_rack: "Put the test tube into the rack."

Task Description:
    A glass test tube lies on the lab bench in front of a test-tube rack with
    three holes. The robot must pick the tube up, turn it upright and lower it
    through one of the rack's holes (the positional cue).

Randomizations:
    Tube middle x in [0.40, 0.52], y in [-0.22, -0.05], lying with
    yaw uniform in [-pi, pi]; rack x in [0.48, 0.60], y in [0.10, 0.22], yaw
    uniform in [-pi/6, pi/6].

Success Conditions:
    The tube's bottom lies inside one of the rack's holes horizontally (within
    the hole's square) and below the rack's top plate; its axis is within
    20 deg of vertical; it is not held.
"""

from __future__ import annotations

import math


from .. import props
from .base import Task, register, sample_layout


@register
class TubeIntoRack(Task):
    name = "tube_into_rack"
    scene = "chemistry"
    instruction = "Put the test tube into the rack."
    target = "tube"
    fixtures = ("rack",)

    def build(self):
        return [props.test_tube(), props.tube_rack()]

    def randomize(self, rng):
        pos = sample_layout(rng, {"tube": ((0.40, 0.52), (-0.22, -0.05), 0.09),
                                  "rack": ((0.48, 0.60), (0.10, 0.22), 0.09)})
        self.place_lying("tube", *pos["tube"], yaw=float(rng.uniform(-math.pi, math.pi)), height=0.0095, length=0.12)
        self.place("rack", *pos["rack"], yaw=float(rng.uniform(-math.pi / 6, math.pi / 6)))

    def holes(self) -> list[str]:
        return [r.name for r in self.obj("rack").spec.regions if r.name.startswith("hole_")]

    def evaluate(self):
        bottom = self.point("tube", [0, 0, 0])
        hole_in = ""
        for name in self.holes():
            c, R, h = self.region("rack", name)
            local = R.T @ (bottom - c)
            if abs(local[0]) <= h[0] and abs(local[1]) <= h[1] and local[2] <= 0.0:
                hole_in = name
        tilt = self.tilt_deg("tube")
        details = {"in_hole": bool(hole_in), "hole": hole_in or "none", "tilt_deg": tilt,
                   "held": self.sim.grasped == "tube"}
        return bool(hole_in) and tilt < 20.0 and not details["held"], details

    def demo(self, x):
        s = self.sim.object_scale
        x.grasp_lying("tube", 0.095 * s)
        x.up(0.25)
        hc, _, _ = self.region("rack", "hole_1")
        R = x.upright("tube")
        x.move_object("tube", R, [0, 0, 0], hc + [0, 0, 0.06], tol=0.005, rtol=0.05, free_yaw=True)
        x.move_object("tube", x.object_pose("tube")[1], [0, 0, 0], hc - [0, 0, 0.05], speed=0.05, tol=0.005, rtol=0.05)
        x.open()
        x.up(0.10, strict=False)
