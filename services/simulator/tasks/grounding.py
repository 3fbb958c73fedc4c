"""The scale study's scenes (benchmarks.md, "scale study"): a vase (neck), a
toaster (lever) and a pestle (head), from the procedural asset library, at the
object scale given at reset (0.5, 1.0, 1.5 in the study).

Task Description:
    One object stands on the table; the pipeline must ground the named part
    and give its refined 3-D point. Nothing has to move.

Randomizations:
    Object position x in [0.45, 0.55], y in [-0.10, 0.10]; yaw uniform in
    [-pi, pi]; the toaster's in [-30, 30] deg, so its lever face (the
    asset's +x face) turns towards the workcell's ``front`` camera, as a
    person setting up the experiment would stand it (the cameras are fixed
    for the scene, never aimed per task; the layout is the task's choice).

Success Conditions:
    The point given to evaluate (EvaluateRequest.point, or
    ``SimEngine.evaluate(point=...)``) lies within the target region plus
    1 cm. Without a point the check fails.
"""

from __future__ import annotations

import math

import numpy as np

from ..library import from_asset
from .base import Task, register

TOLERANCE = 0.01


class GroundingScene(Task):
    asset: str
    region_name: str
    yaw_range = (-math.pi, math.pi)

    def build(self):
        return [from_asset(self.asset, spec_name=self.target)]

    def randomize(self, rng):
        lo, hi = self.yaw_range
        self.place(self.target, float(rng.uniform(0.45, 0.55)), float(rng.uniform(-0.10, 0.10)),
                   yaw=float(rng.uniform(lo, hi)), z=0.002)
        self.pointed = None

    def disturb_point(self):
        return self.region(self.target, self.region_name)[0]

    def evaluate(self):
        c, R, h = self.region(self.target, self.region_name)
        if self.pointed is None:
            return False, {"point_given": False}
        local = R.T @ (np.asarray(self.pointed, float) - c)
        outside = np.maximum(np.abs(local) - np.asarray(h), 0.0)
        distance = float(np.linalg.norm(outside))
        return distance <= TOLERANCE, {"point_given": True, "distance_to_region_m": distance}

    def demo(self, x):
        """The ground-truth answer: the region's centre."""
        self.pointed = self.region(self.target, self.region_name)[0]
        x.hold(0.1)


@register
class GroundVaseNeck(GroundingScene):
    name = "ground_vase_neck"
    scene = "household"
    instruction = "Point to the neck of the vase."
    target = "vase"
    asset = "vase"
    region_name = "vase_neck"


@register
class GroundToasterLever(GroundingScene):
    name = "ground_toaster_lever"
    scene = "household"
    instruction = "Point to the lever of the toaster."
    target = "toaster"
    asset = "toaster"
    region_name = "lever_top"
    # lever face (+x) towards the front camera (it sits at +x across the table)
    yaw_range = (math.radians(-30), math.radians(30))


@register
class GroundPestleHead(GroundingScene):
    name = "ground_pestle_head"
    scene = "chemistry"
    instruction = "Point to the head of the pestle."
    target = "pestle"
    asset = "pestle"
    region_name = "pestle_head"
