"""pour_beaker_into_flask: "Pour the liquid from the beaker into the flask."

Task Description:
    A glass beaker holding a liquid (30 spheres of 4 mm radius stand in for
    it) and an Erlenmeyer flask stand on the lab bench. The robot must pick
    the beaker up, bring its rim over the flask's opening (the positional cue)
    and tilt it so that the liquid runs into the flask.

Randomizations:
    Beaker x in [0.40, 0.50], y in [-0.22, -0.08]; flask x in [0.45, 0.58],
    y in [0.05, 0.20], at least 18 cm apart; flask yaw uniform. The particles
    fill the beaker in the same packing every episode.

Success Conditions:
    At least 60% of the particles are inside the flask (inside its conical
    body or neck, from the flask's own geometry).
"""

from __future__ import annotations

import math

import numpy as np

from .. import props
from ..scripted import horizontal, top_down
from .base import Task, register, sample_layout

N_PARTICLES = 30
PARTICLE_R = 0.004
BEAKER_R, BEAKER_H = 0.03, 0.09
FLASK = {"r0": 0.05, "r1": 0.03, "h_body": 0.09, "h_neck": 0.03, "t": 0.003}


def packing(n: int, inner_r: float, r: float) -> list[tuple[float, float, float]]:
    """Particle centres in the beaker's frame: square grid layers, bottom up."""
    spacing = 2 * r + 0.0012
    grid = [(i * spacing, j * spacing) for i in range(-3, 4) for j in range(-3, 4)
            if math.hypot(i * spacing, j * spacing) <= inner_r - r - 0.001]
    out = []
    layer = 0
    while len(out) < n:
        z = 0.004 + r + 0.0005 + layer * spacing
        out += [(x, y, z) for x, y in grid][: n - len(out)]
        layer += 1
    return out


@register
class PourBeakerIntoFlask(Task):
    name = "pour_beaker_into_flask"
    scene = "chemistry"
    instruction = "Pour the liquid from the beaker into the flask."
    target = "beaker"
    fixtures = ("flask",)

    def particle_names(self) -> list[str]:
        return [f"liquid_{i:02d}" for i in range(N_PARTICLES)]

    def build(self):
        specs = [props.beaker(radius=BEAKER_R, height=BEAKER_H), props.wide_flask(**FLASK)]
        specs += [props.particle(n, PARTICLE_R) for n in self.particle_names()]
        return specs

    def scalable(self, obj: str) -> bool:
        return obj == "beaker"

    def randomize(self, rng):
        pos = sample_layout(rng, {"beaker": ((0.40, 0.50), (-0.22, -0.08), 0.07),
                                  "flask": ((0.45, 0.58), (0.05, 0.20), 0.11)})
        self.place("beaker", *pos["beaker"])
        self.place("flask", *pos["flask"], yaw=float(rng.uniform(-math.pi, math.pi)))
        bx, by = pos["beaker"]
        inner = BEAKER_R * self.sim.object_scale - 0.003
        for name, (x, y, z) in zip(self.particle_names(), packing(N_PARTICLES, inner, PARTICLE_R)):
            self.place(name, bx + x, by + y, z=z)

    def inside_flask(self, p: np.ndarray) -> bool:
        R = self.rotation("flask")
        local = R.T @ (p - self.position("flask"))
        f = FLASK
        z = local[2]
        if z < 0.005 or z > f["h_body"] + f["h_neck"]:
            return False
        if z <= f["h_body"]:
            radius = f["r0"] + (f["r1"] - f["r0"]) * (z - 0.005) / (f["h_body"] - 0.005)
        else:
            radius = f["r1"]
        return math.hypot(local[0], local[1]) <= radius - f["t"]

    def evaluate(self):
        inside = sum(self.inside_flask(self.position(n)) for n in self.particle_names())
        frac = inside / N_PARTICLES
        return frac >= 0.6, {"particles_in_flask": inside, "fraction": frac}

    def demo(self, x):
        from scipy.spatial.transform import Rotation

        s = self.sim.object_scale
        b = self.position("beaker")
        oc, _, _ = self.region("flask", "opening")
        d = np.array([oc[0] - b[0], oc[1] - b[1], 0.0])
        d /= np.linalg.norm(d)
        if self.sim.robot.desc.name == "ur5e":
            # from the side, the pour a turn about the approach axis (the UR's last wrist joint)
            a = np.array([b[0], b[1], 0.0]) / math.hypot(b[0], b[1])
            u = a if float(np.dot(np.cross(a, [0.0, 0.0, 1.0]), d)) > 0 else -a
            d = np.cross(u, [0.0, 0.0, 1.0])
            x.grasp_at(b + [0, 0, 0.05 * s], horizontal(math.atan2(a[1], a[0])), pre=0.06)
        else:
            u = np.cross([0.0, 0.0, 1.0], d)      # tilt axis: the beaker's top turns towards the flask
            # from above, the fingers closing along the tilt axis (the pour is then a turn about them)
            x.grasp_at(b + [0, 0, 0.055 * s], top_down(math.atan2(u[0], -u[1])), pre=0.10)
        x.up(0.15)
        _, R0 = x.object_pose("beaker")
        lip_local = R0.T @ (d * BEAKER_R * s) + [0, 0, BEAKER_H * s]
        # the lip over the near half of the opening; high enough at first that the beaker clears the neck
        steps = [(0, 0.11), (30, 0.08), (60, 0.045), (80, 0.025), (90, 0.015)]
        steps += [(deg, 0.012) for deg in range(95, 145, 5)]      # a slow tilt: a thin stream
        for deg, lift in steps:
            Rt = Rotation.from_rotvec(u * math.radians(deg)).as_matrix() @ R0
            x.move_object("beaker", Rt, lip_local, oc + [0, 0, lift] - d * 0.015, speed=0.06, tol=0.005,
                          rtol=0.05, max_s=3.0, strict=False, joint_space=deg > 0)
            x.hold(0.3 if deg >= 90 else 0.1)
        x.hold(1.5)
