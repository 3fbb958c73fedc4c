"""dropper_over_tube: "Hold the dropper's tip just above the test tube's opening."

Task Description:
    A glass dropper (rubber bulb at its top) lies on the lab bench; a test tube
    stands upright in a stand. The robot must pick the dropper up, hold it tip
    down and keep its tip (the geometric cue) just above the tube's opening
    (the positional cue).

Randomizations:
    Dropper middle x in [0.40, 0.52], y in [-0.22, -0.05], lying
    with yaw uniform in [-pi, pi]; stand and tube x in [0.48, 0.60], y in
    [0.08, 0.22].

Success Conditions:
    For at least 1 s of simulated time without interruption: the tip is
    within 1.5 cm horizontally of the opening's centre and 1-5 cm above the
    rim. (The dropper may be held: holding it there is the task.)
"""

from __future__ import annotations

import math


from .. import props
from .base import Task, register, sample_layout

HOLD_S = 1.0


@register
class DropperOverTube(Task):
    name = "dropper_over_tube"
    scene = "chemistry"
    instruction = "Hold the dropper's tip just above the test tube's opening."
    target = "dropper"
    fixtures = ("stand", "tube")
    disturb_region = "tip"

    def build(self):
        tube = props.test_tube("tube", length=0.12, radius=0.009)
        tube.kind = "static"
        return [props.dropper(), props.tube_stand(), tube]

    def randomize(self, rng):
        pos = sample_layout(rng, {"dropper": ((0.40, 0.52), (-0.22, -0.05), 0.08),
                                  "stand": ((0.48, 0.60), (0.08, 0.22), 0.05)})
        self.place_lying("dropper", *pos["dropper"], yaw=float(rng.uniform(-math.pi, math.pi)), height=0.009, length=0.122)
        self.place("stand", *pos["stand"])
        self.place("tube", *pos["stand"], z=0.02)     # sunk 2 cm into the stand
        self.held_s = 0.0
        self.best_s = 0.0

    def measure(self) -> dict:
        tip = self.point("dropper", [0, 0, 0])
        c, _, h = self.region("tube", "opening")
        rim = c[2] + h[2]
        horizontal = float(math.hypot(*(tip[:2] - c[:2])))
        above = float(tip[2] - rim)
        return {"tip_horizontal_m": horizontal, "tip_above_rim_m": above,
                "in_place": horizontal <= 0.015 and 0.01 <= above <= 0.05}

    def on_step(self):
        if self.measure()["in_place"]:
            self.held_s += self.sim.control_dt
            self.best_s = max(self.best_s, self.held_s)
        else:
            self.held_s = 0.0

    def evaluate(self):
        d = self.measure()
        d.update({"held_s": self.held_s, "best_held_s": self.best_s})
        return self.best_s >= HOLD_S - 1e-9, d

    def demo(self, x):
        s = self.sim.object_scale
        x.grasp_lying("dropper", 0.06 * s)
        x.up(0.2)
        oc, _, oh = self.region("tube", "opening")
        target = oc + [0, 0, oh[2] + 0.03]
        R = x.upright("dropper")
        x.move_object("dropper", R, [0, 0, 0], target + [0, 0, 0.03], tol=0.004, rtol=0.04, free_yaw=True)
        x.move_object("dropper", x.object_pose("dropper")[1], [0, 0, 0], target, speed=0.05, tol=0.003, rtol=0.04)
        x.hold(1.5)
