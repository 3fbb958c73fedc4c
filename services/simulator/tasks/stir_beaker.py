"""stir_beaker: "Stir the solution in the beaker with the glass rod."

Task Description:
    A glass stirring rod lies on the lab bench next to a beaker. The robot
    must pick the rod up, dip its end (the geometric cue) into the beaker
    through its opening (the positional cue) and stir.

Randomizations:
    Rod middle x in [0.40, 0.50], y in [-0.22, -0.06], lying
    with yaw uniform in [-pi, pi]; beaker x in [0.48, 0.60], y in [0.06, 0.22].

Success Conditions:
    The rod's tip is below the beaker's rim (and within its inner radius),
    and, while it was so, it has swept at least 720 deg around the beaker's
    axis (angle accumulated from the tip's horizontal position about the
    axis, counted only while the tip is at least 5 mm off the axis).
"""

from __future__ import annotations

import math


from .. import props
from .base import Task, register, sample_layout


@register
class StirBeaker(Task):
    name = "stir_beaker"
    scene = "chemistry"
    instruction = "Stir the solution in the beaker with the glass rod."
    target = "rod"
    fixtures = ("beaker",)
    disturb_region = "end"

    def build(self):
        b = props.beaker(radius=0.04, height=0.10)
        b.kind = "static"      # a filled beaker stands firm; the rod moves inside it
        return [props.glass_rod(radius=0.0065), b]

    def randomize(self, rng):
        pos = sample_layout(rng, {"rod": ((0.40, 0.50), (-0.22, -0.06), 0.12),
                                  "beaker": ((0.48, 0.60), (0.06, 0.22), 0.06)})
        self.place_lying("rod", *pos["rod"], yaw=float(rng.uniform(-math.pi, math.pi)), height=0.0065, length=0.22)
        self.place("beaker", *pos["beaker"])
        self.swept = 0.0
        self.last_angle = None

    def tip_state(self):
        tip = self.point("rod", [0, 0, 0])
        c, R, h = self.region("beaker", "inside")
        local = R.T @ (tip - c)
        r = math.hypot(local[0], local[1])
        inside = bool(r <= h[0] and local[2] <= h[2] and local[2] >= -h[2] - 0.005)
        return inside, r, math.atan2(local[1], local[0])

    def on_step(self):
        inside, r, angle = self.tip_state()
        if inside and r >= 0.005:
            if self.last_angle is not None:
                d = (angle - self.last_angle + math.pi) % (2 * math.pi) - math.pi
                self.swept += abs(d)
            self.last_angle = angle
        else:
            self.last_angle = None

    def evaluate(self):
        inside, r, _ = self.tip_state()
        swept = math.degrees(self.swept)
        return inside and swept >= 720.0, {"tip_inside": inside, "swept_deg": swept, "tip_radius_m": r}

    def demo(self, x):
        s = self.sim.object_scale
        x.grasp_lying("rod", 0.16 * s, min_z=0.010)
        x.up(0.22)
        oc, _, _ = self.region("beaker", "opening")
        c, _, h = self.region("beaker", "inside")
        R = x.upright("rod")
        x.move_object("rod", R, [0, 0, 0], oc + [0, 0, 0.04], tol=0.004, rtol=0.04, free_yaw=True)
        Rh = x.object_pose("rod")[1]
        bottom = c[2] - h[2]
        x.move_object("rod", Rh, [0, 0, 0], [c[0] + 0.015, c[1], bottom + 0.02], speed=0.05, tol=0.004, rtol=0.04)
        for k in range(1, 2 * 12 + 4):
            a = 2 * math.pi * k / 12
            x.move_object("rod", Rh, [0, 0, 0], [c[0] + 0.015 * math.cos(a), c[1] + 0.015 * math.sin(a),
                                                 bottom + 0.02], speed=0.06, tol=0.004, rtol=0.05, max_s=2.0,
                          strict=False)
