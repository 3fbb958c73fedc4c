"""flask_onto_stirrer: "Pick up the Erlenmeyer flask and place it on the magnetic stirrer."

Task Description:
    A glass Erlenmeyer flask stands on the lab bench next to a magnetic
    stirrer. The robot must grasp the flask (its neck is the positional cue)
    and set it upright on the stirrer's top plate.

Randomizations:
    Flask position x in [0.40, 0.55], y in [-0.25, -0.02]; stirrer x in
    [0.45, 0.60], y in [0.08, 0.25], at least 20 cm apart; flask and stirrer
    yaw uniform in [-pi, pi].

Success Conditions:
    The flask's tilt is under 15 deg; its base centre lies over the top plate
    (within the plate's radius) and within 2 cm above the plate; the flask is
    not held and moves slower than 5 cm/s.
"""

from __future__ import annotations

import math

import numpy as np

from .. import props
from ..scripted import top_down
from .base import Task, register, sample_layout


@register
class FlaskOntoStirrer(Task):
    name = "flask_onto_stirrer"
    scene = "chemistry"
    instruction = "Pick up the Erlenmeyer flask and place it on the magnetic stirrer."
    target = "flask"
    fixtures = ("stirrer",)

    def build(self):
        return [props.erlenmeyer(), props.stirrer()]

    def randomize(self, rng):
        pos = sample_layout(rng, {"flask": ((0.40, 0.55), (-0.25, -0.02), 0.08),
                                  "stirrer": ((0.45, 0.60), (0.08, 0.25), 0.14)})
        self.place("flask", *pos["flask"], yaw=float(rng.uniform(-math.pi, math.pi)))
        self.place("stirrer", *pos["stirrer"], yaw=float(rng.uniform(-math.pi, math.pi)))

    def evaluate(self):
        base = self.position("flask")
        c, R, h = self.region("stirrer", "top_plate")
        local = R.T @ (base - c)
        over = bool(math.hypot(local[0], local[1]) <= h[0])
        height = float(base[2] - (c[2] - h[2]))
        details = {"tilt_deg": self.tilt_deg("flask"), "over_plate": over, "height_above_plate": height,
                   "held": self.sim.grasped == "flask", "speed": self.speed("flask")}
        ok = (details["tilt_deg"] < 15.0 and over and -0.005 <= height <= 0.02
              and not details["held"] and details["speed"] < 0.05)
        return ok, details

    def demo(self, x):
        c, _, _ = self.region("flask", "neck")
        x.grasp_at(c, top_down(0.0))
        tcp, Rg = x.tcp()
        offset = tcp - self.position("flask")
        x.up(0.12)
        pc, _, ph = self.region("stirrer", "top_plate")
        goal = np.array([pc[0], pc[1], pc[2] - ph[2] + 0.006]) + offset
        x.goto(goal + [0, 0, 0.10], Rg, symmetric=False, tol=0.01)
        x.goto(goal, Rg, symmetric=False, speed=0.08)
        x.open()
        x.up(0.10, strict=False)
