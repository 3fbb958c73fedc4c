"""grind_in_mortar: "Grind in the mortar with the pestle."

Task Description:
    A pestle lies on the lab bench beside a mortar. The robot must pick the
    pestle up by its handle, put its head (the geometric cue) into the
    mortar's bowl (the positional cue) and grind with strokes.

Randomizations:
    Pestle middle x in [0.40, 0.50], y in [-0.22, -0.06],
    lying with yaw uniform in [-pi, pi]; mortar x in [0.48, 0.60], y in
    [0.06, 0.22].

Success Conditions:
    The pestle's head is inside the bowl (its centre within the bowl's inner
    radius and below the rim) and it has made at least 3 strokes there. A
    stroke is a there-and-back: the head, inside the bowl, turns when it comes
    back by at least 1 cm (horizontally) from its farthest point since the last
    turn; a half stroke is a run of at least 2 cm between two turns; 2 half
    strokes make a stroke.
"""

from __future__ import annotations

import math

import numpy as np

from .. import props
from .base import Task, register, sample_layout

STROKE_M = 0.02
TURN_M = 0.01


@register
class GrindInMortar(Task):
    name = "grind_in_mortar"
    scene = "chemistry"
    instruction = "Grind in the mortar with the pestle."
    target = "pestle"
    fixtures = ("mortar",)
    disturb_region = "head"

    def build(self):
        return [props.pestle(), props.mortar()]

    def randomize(self, rng):
        pos = sample_layout(rng, {"pestle": ((0.40, 0.50), (-0.22, -0.06), 0.09),
                                  "mortar": ((0.48, 0.60), (0.06, 0.22), 0.08)})
        self.place_lying("pestle", *pos["pestle"], yaw=float(rng.uniform(-math.pi, math.pi)), height=0.016, length=0.162)
        self.place("mortar", *pos["mortar"])
        self.half_strokes = 0
        self.turn = None
        self.far = None

    def head(self) -> np.ndarray:
        return self.region("pestle", "head")[0]

    def head_inside(self) -> bool:
        c, R, h = self.region("mortar", "bowl")
        local = R.T @ (self.head() - c)
        return bool(math.hypot(local[0], local[1]) <= h[0] and abs(local[2]) <= h[2] + 0.005)

    def on_step(self):
        if not self.head_inside():
            self.turn = self.far = None
            return
        p = self.head()[:2]
        if self.turn is None:
            self.turn = self.far = p
            return
        if np.linalg.norm(p - self.turn) > np.linalg.norm(self.far - self.turn):
            self.far = p
        out = self.far - self.turn
        if np.linalg.norm(p - self.far) >= TURN_M and float(np.dot(p - self.far, out)) < 0:   # turned back
            if np.linalg.norm(out) >= STROKE_M:
                self.half_strokes += 1
            self.turn, self.far = self.far, p

    def evaluate(self):
        inside = self.head_inside()
        strokes = self.half_strokes // 2
        return inside and strokes >= 3, {"head_inside": inside, "strokes": strokes}

    def demo(self, x):
        s = self.sim.object_scale
        x.grasp_lying("pestle", 0.12 * s)
        x.up(0.2)
        c, _, h = self.region("mortar", "bowl")
        top = c + [0, 0, h[2]]
        R = x.upright("pestle")
        x.move_object("pestle", R, [0, 0, 0], top + [0, 0, 0.04], tol=0.004, rtol=0.04, free_yaw=True)
        Rh = x.object_pose("pestle")[1]
        low = c[2] - h[2] + 0.004
        x.move_object("pestle", Rh, [0, 0, 0], [c[0], c[1], low], speed=0.05, tol=0.005, rtol=0.05, strict=False)
        for k in range(10):
            dy = 0.02 if k % 2 == 0 else -0.02
            x.move_object("pestle", Rh, [0, 0, 0], [c[0], c[1] + dy, low], speed=0.06, tol=0.005, rtol=0.05,
                          max_s=2.0, strict=False)
