"""In-memory fakes of the reasoner's Protocols (tests only).

FakeScene is a kinematic world: the tool moves straight towards the cost's
position target at `speed`, and turns by a small random search that lowers the
cost's orientation terms; a closed gripper within 2 cm of a point of an object
carries the whole object rigidly. Perception reports part-level points offset
from the true region points (so refinement matters), and the vision backend
answers with the label of the asked constraint.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from resem3d.reasoner.costs import CostSpec
from resem3d.reasoner.geometry import quat_from_axis_angle, quat_mul, quat_normalize, quat_to_matrix
from resem3d.reasoner.interfaces import (ConstraintObservation, GridAffine, GridLabels, PartLabel, PartLabels,
                                         Pose)
from resem3d.reasoner.mllm.base import Request, check_answer
from resem3d.reasoner.planner import TemplateBackend

TOP_DOWN = np.array([0.0, 1.0, 0.0, 0.0])     # 180 deg about x: tool z points down
PART_OFFSET = np.array([0.015, -0.01, 0.0])   # part-level points are off by this much


class FakeScene:
    def __init__(self, points, *, ee=(0.3, 0.0, 0.4), speed=0.5, base=(0.0, 0.0, 0.0), seed=0):
        self.points = {k: np.asarray(v, float) for k, v in points.items()}
        # the fake cabinet and toaster face the robot
        self.normals = {"drawer/front": np.array([-1.0, 0.0, 0.0]), "toaster/body": np.array([-1.0, 0.0, 0.0])}
        self.t = 0.0
        self.ee = np.asarray(ee, float)
        self.quat = TOP_DOWN.copy()
        self.closed = False
        self.attached = None
        self.spec = None
        self.speed = speed
        self.base = np.asarray(base, float)
        self.moving = True
        self.tracked = set()
        self.lost = set()
        self.fail_grasps = 0
        self.grasp_other = 0             # closes that catch something else: grasped, the object stays
        self.bias = {}                   # cid -> offset of the tracker's reports (the groundings are exact)
        self.stays = set()               # points of a held object that stay put (it pivots in the grasp)
        self.holding_other = False
        self.slip_at = None              # sim time at which a held object slips out
        self.lose_at = None              # (sim time, constraint id) the tracker loses
        self.disturb = None              # (object, radius, displacement): moved once the tool comes near
        self.hidden_while_held = False   # the tracker loses a carried object's points (gripper occlusion)
        self.rng = np.random.default_rng(seed)
        self.ticks = 0
        self.trace = []                  # (t, ee, points) after every wait

    # WorldView -----------------------------------------------------------------
    def time(self):
        return self.t

    def wait(self, dt):
        self.ticks += 1
        if self.spec is not None and self.moving:
            self._step(dt)
        self.t += dt
        self.trace.append((self.t, self.ee.copy(), {k: v.copy() for k, v in self.points.items()}))
        if self.disturb is not None:
            obj, radius, delta = self.disturb
            near = [k for k in self.points if k.split("/")[0] == obj
                    and np.linalg.norm(self.points[k] - self.ee) < radius]
            if near and self.attached != obj:
                for k in self.points:
                    if k.split("/")[0] == obj:
                        self.points[k] = self.points[k] + np.asarray(delta, float)
                self.disturb = None
        if self.lose_at is not None and self.t >= self.lose_at[0]:
            self.lost.add(self.lose_at[1])
            self.lose_at = None
        if self.slip_at is not None and self.t >= self.slip_at and self.attached:
            self.attached = None
            self.slip_at = None

    def ee_pose(self):
        return Pose(self.ee.copy(), self.quat.copy())

    def gripper_closed(self):
        return self.closed

    def grasped(self):
        return (self.attached is not None or self.holding_other) if self.closed else None

    def base_position(self):
        return self.base.copy()

    def table_height(self):
        return 0.0

    def constraint(self, cid):
        if cid not in self.tracked:
            return None
        if self.hidden_while_held and self.attached == cid.split("/")[0]:
            return ConstraintObservation(cid, self.points[cid] + 0.05, "lost")   # a stale, wrong position
        return ConstraintObservation(cid, self.points[cid] + self.bias.get(cid, 0.0),
                                     "lost" if cid in self.lost else "tracked")

    # motion --------------------------------------------------------------------
    def _orientation_cost(self, q):
        terms = [t for t in self.spec.terms if t.kind != "position"]
        return CostSpec(tuple(terms)).evaluate(self.ee, q) if terms else 0.0

    def _step(self, dt):
        old_ee, old_q = self.ee.copy(), self.quat.copy()
        target = self.spec.position_target()
        if target is not None:
            d = target - self.ee
            n = np.linalg.norm(d)
            step = min(n, self.speed * dt)
            if n > 1e-12:
                self.ee = self.ee + d / n * step
        best, best_cost = self.quat, self._orientation_cost(self.quat)
        if best_cost > 0:
            for _ in range(48):
                axis = self.rng.normal(size=3)
                cand = quat_normalize(quat_mul(quat_from_axis_angle(axis, self.rng.uniform(0.02, 0.2)), self.quat))
                c = self._orientation_cost(cand)
                if c < best_cost:
                    best, best_cost = cand, c
        self.quat = best
        lever = self.points.get("toaster/lever_top")
        if (lever is not None and self.closed and not self.attached and self.ee[2] < lever[2]
                and np.hypot(*(self.ee[:2] - lever[:2])) < 0.03):
            self.points["toaster/lever_top"] = np.array([lever[0], lever[1], self.ee[2]])   # pressed; it latches
        if self.attached:
            r = quat_to_matrix(self.quat) @ quat_to_matrix(old_q).T
            for k in self.points:
                if k.split("/")[0] == self.attached and k not in self.stays:
                    self.points[k] = self.ee + r @ (self.points[k] - old_ee)

    def close_gripper(self):
        self.closed = True
        if self.fail_grasps > 0:
            self.fail_grasps -= 1
            return
        if self.grasp_other > 0:
            self.grasp_other -= 1
            self.holding_other = True
            return
        for k, p in self.points.items():
            if np.linalg.norm(p - self.ee) < 0.02:
                self.attached = k.split("/")[0]
                return


class FakeController:
    def __init__(self, scene):
        self.scene = scene
        self.specs = []
        self.exempt = []
        self.boxes = []
        self.gripper_calls = []

    def track(self, spec, exempt=(), boxes=()):
        assert isinstance(spec, CostSpec)
        self.scene.spec = spec
        self.specs.append(spec)
        self.exempt.append([np.asarray(p, dtype=float) for p in exempt])
        self.boxes.append(list(boxes))

    def hold(self):
        self.scene.spec = None

    def gripper(self, action, timeout_s):
        self.gripper_calls.append(action)
        if action == "close":
            self.scene.close_gripper()
        else:
            self.scene.closed = False
            self.scene.attached = None
            self.scene.holding_other = False
        self.scene.t += 0.3
        return True

    def home(self, timeout_s):
        return True


class FakePerception:
    """Labels 1..n, one per constraint id of the scene, in sorted order."""

    def __init__(self, scene):
        self.scene = scene
        self.ids = sorted(scene.points)
        self.label_of = {cid: i + 1 for i, cid in enumerate(self.ids)}
        self.extractions = 0
        self.track_calls = []

    def extract_labels(self):
        self.extractions += 1
        self.scene.lost.clear()            # re-grounding finds the object again
        labels = {n: PartLabel(n, (10.0 * n, 5.0 * n), self.scene.points[cid] + PART_OFFSET,
                               normal=self.scene.normals.get(cid),
                               box=(self.scene.points[cid] + PART_OFFSET - 0.03, self.scene.points[cid] + PART_OFFSET + 0.03))
                  for cid, n in self.label_of.items()}
        return PartLabels(f"frame{self.extractions}", labels, image=np.zeros((8, 8, 3), np.uint8))

    def _cid(self, label):
        return self.ids[label - 1]

    def geometric_grid(self, frame_id, label, more=()):
        return GridLabels(frame_id, label, {1: (80.0, 80.0), 2: (240.0, 80.0)}, 1,
                          GridAffine(0, 0, 1, 1, 0, 0))

    def grid_point(self, frame_id, label, cells, more=()):
        return self.scene.points[self._cid(label)].copy()

    def positional_point(self, frame_id, label, more=(), method=""):
        return self.scene.points[self._cid(label)].copy()

    def track(self, constraints):
        self.track_calls.append([c.id for c in constraints])
        self.scene.tracked = {c.id for c in constraints}


class FakeVision:
    """Vision answers from the fake perception's label table; planning from the templates."""

    name = "fake-vision"

    def __init__(self, perception, planner=None, missing=()):
        self.perception = perception
        self.planner = planner or TemplateBackend()
        self.missing = set(missing)
        self.requests = []

    def ask(self, request: Request):
        self.requests.append(request)
        if request.kind == "extract":
            answer = {q["id"]: ([] if q["id"] in self.missing or q["id"] not in self.perception.label_of
                                else [self.perception.label_of[q["id"]]]) for q in request.inputs["queries"]}
            return check_answer(request, answer)
        if request.kind == "refine":
            return check_answer(request, {"label": [1], "explanation": "cell 1"})
        return self.planner.ask(request)


SCENES = {
    "mug_to_plate": ("Pick up the mug by its handle and put it on the plate.",
                     {"mug/handle": (0.45, 0.1, 0.06), "mug/body": (0.40, 0.1, 0.05), "plate/body": (0.3, -0.2, 0.01)}),
    "open_drawer": ("Open the drawer.", {"drawer/handle": (0.6, 0.0, 0.2), "drawer/front": (0.66, 0.0, 0.2)}),
    "pen_into_holder": ("Put the pen into the pen holder.",
                        {"pen/body": (0.4, 0.2, 0.08), "pen/end": (0.4, 0.2, 0.02),
                         "pen_holder/opening": (0.3, -0.1, 0.1)}),
    "pen_lying": ("Put the pen into the pen holder.",
                  {"pen/body": (0.4, 0.2, 0.01), "pen/end": (0.4, 0.27, 0.01), "pen_holder/opening": (0.3, -0.1, 0.1)}),
    "press_toaster_lever": ("Push the toaster lever down.", {"toaster/lever_top": (0.5, -0.2, 0.15),
                                                              "toaster/body": (0.6, -0.2, 0.1)}),
    "pour_beaker_into_flask": ("Pour the liquid from the beaker into the flask.",
                               {"beaker/body": (0.45, 0.15, 0.06), "beaker/opening": (0.45, 0.15, 0.11),
                                "flask/opening": (0.35, -0.15, 0.15)}),
    "tube_into_rack": ("Put the test tube into the rack.",
                       {"test_tube/body": (0.4, 0.1, 0.05), "test_tube/bottom": (0.4, 0.15, 0.05), "rack/hole": (0.3, -0.2, 0.08)}),
    "stir_beaker": ("Stir the solution in the beaker with the glass rod.",
                    {"glass_rod/body": (0.4, 0.25, 0.1), "glass_rod/end": (0.4, 0.25, 0.02),
                     "beaker/opening": (0.35, -0.1, 0.1)}),
    "grind_in_mortar": ("Grind in the mortar with the pestle.",
                        {"pestle/handle": (0.45, 0.22, 0.08), "pestle/body": (0.45, 0.2, 0.08), "pestle/head": (0.45, 0.2, 0.03),
                         "mortar/bowl": (0.35, -0.15, 0.06)}),
    "flask_onto_stirrer": ("Pick up the Erlenmeyer flask and place it on the magnetic stirrer.",
                           {"erlenmeyer_flask/neck": (0.45, 0.1, 0.15), "erlenmeyer_flask/body": (0.45, 0.1, 0.06),
                            "magnetic_stirrer/top_plate": (0.3, -0.2, 0.08)}),
    "dropper_over_tube": ("Hold the dropper's tip just above the test tube's opening.",
                          {"dropper/body": (0.4, 0.2, 0.1), "dropper/tip": (0.4, 0.2, 0.04),
                           "test_tube/opening": (0.3, -0.15, 0.1)}),
}


@pytest.fixture
def fakes():
    def make(task, **scene_kw):
        instruction, points = SCENES[task]
        scene = FakeScene(points, **scene_kw)
        perception = FakePerception(scene)
        return SimpleNamespace(instruction=instruction, scene=scene, perception=perception,
                               controller=FakeController(scene), vision=FakeVision(perception))

    return SimpleNamespace(make=make, SCENES=SCENES, PART_OFFSET=PART_OFFSET, FakeVision=FakeVision)
