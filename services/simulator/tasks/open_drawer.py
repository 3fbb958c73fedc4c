"""open_drawer: "Open the drawer."

Task Description:
    A cabinet stands on the table to the robot's left, its drawer facing the
    workcell camera (diagonally away from the robot, towards +x and -y, so that
    the fixed front camera sees the handle; facing the robot it saw only the
    cabinet's back and top). The robot must grasp the drawer's handle (the
    geometric cue) and pull the drawer out.

Randomizations:
    Cabinet centre x in [0.42, 0.48], y in [0.30, 0.36], the drawer facing
    yaw uniform in [-55, -35] deg (0 = +x); the drawer starts closed.

Success Conditions:
    The drawer's joint is at least 70% of its travel.
"""

from __future__ import annotations

import math


from .. import props
from ..scripted import top_down
from .base import Task, register

TRAVEL = 0.20


@register
class OpenDrawer(Task):
    name = "open_drawer"
    scene = "household"
    instruction = "Open the drawer."
    target = "cabinet"
    fixtures = ()
    disturb_region = "handle"

    def build(self):
        return [props.cabinet(travel=TRAVEL)]

    def randomize(self, rng):
        facing = math.radians(float(rng.uniform(-55, -35)))
        # the cabinet's front is its local -x: turn it so that -x points along `facing`
        self.place("cabinet", float(rng.uniform(0.42, 0.48)), float(rng.uniform(0.30, 0.36)), yaw=facing + math.pi)

    def fraction(self) -> float:
        (pos, lo, hi), = [v for v in self._joints().values()]
        return (pos - lo) / (hi - lo)

    def _joints(self):
        art = self.obj("cabinet").articulation
        return {j.name: (float(q), float(j.limits[0][0]), float(j.limits[0][1]))
                for j, q in zip(art.active_joints, art.qpos)}

    def evaluate(self):
        f = self.fraction()
        return f >= 0.7, {"open_fraction": f, "held": self.sim.grasped == "cabinet"}

    def demo(self, x):
        c, R, _ = self.region("cabinet", "handle")
        out = -R[:, 0]                       # the drawer opens along the cabinet's -x
        # from above, on the vertical bar's upper part, the fingers closing across it
        # (the hand's long side parallel to the cabinet's front, clear of its top)
        yaw = math.atan2(R[0, 1], -R[1, 1])
        x.grasp_at(c + [0, 0, 0.025 * self.sim.object_scale], top_down(yaw))
        travel = TRAVEL * self.sim.object_scale
        p, Rg = x.tcp()
        x.goto(p + out * travel * 0.9, Rg, symmetric=False, speed=0.08, tol=0.01, strict=False)
        x.open()
        p, Rg = x.tcp()
        x.goto(p + out * 0.06, Rg, symmetric=False, strict=False, max_s=3.0)   # back off the handle
        x.up(0.08, strict=False)
