"""Geometric refinement of an object the segmenter split: the grid spans every piece the vision
backend named, and falls back to the best piece when the united grid has no cell."""

from __future__ import annotations

import numpy as np
import pytest

from resem3d.reasoner.grounding import Grounder
from resem3d.reasoner.interfaces import GridAffine, GridLabels, PartLabel, PartLabels
from resem3d.reasoner.modules import ConstraintQuery

QUERY = ConstraintQuery("dropper/tip", "dropper", "", "tip", "geometric", "the tip of the dropper")


class Perception:
    def __init__(self, united_has_cells: bool):
        self.united_has_cells = united_has_cells
        self.grids, self.points = [], []

    def extract_labels(self):
        labels = {n: PartLabel(n, (10.0 * n, 10.0), np.array([0.1 * n, 0.0, 0.02])) for n in (1, 2, 3)}
        return PartLabels("f1", labels)

    def geometric_grid(self, frame_id, label, more=()):
        self.grids.append((label, tuple(more)))
        cells = {1: (80.0, 80.0), 2: (240.0, 80.0)} if (self.united_has_cells or not more) else {}
        return GridLabels(frame_id, label, cells, 1, GridAffine(0, 0, 1, 1, 0, 0))

    def grid_point(self, frame_id, label, cells, more=()):
        self.points.append((label, tuple(cells), tuple(more)))
        return np.array([0.3, 0.0, 0.01]) if more else np.array([0.1, 0.0, 0.02])


class Vision:
    name = "stub"

    def __init__(self):
        self.refine_inputs = []

    def ask(self, request):
        if request.kind == "extract":
            return {"dropper/tip": [1, 2]}              # the bulb and the glass tube
        self.refine_inputs.append(request.inputs)
        return {"label": [2], "explanation": "the tube's far end"}


@pytest.mark.parametrize("united_has_cells", [True, False])
def test_the_grid_spans_every_piece_or_falls_back_to_the_best_one(united_has_cells):
    perception, vision = Perception(united_has_cells), Vision()
    [c] = Grounder(perception, vision).ground("hold the dropper over the tube", [QUERY])
    if united_has_cells:
        assert perception.grids == [(1, (2,))]
        assert perception.points == [(1, (2,), (2,))]
        assert vision.refine_inputs[0]["more_labels"] == [2]
        assert np.allclose(c.position, [0.3, 0.0, 0.01])
    else:
        assert perception.grids == [(1, (2,)), (1, ())]
        assert perception.points == [(1, (2,), ())]
        assert np.allclose(c.position, [0.1, 0.0, 0.02])
    assert c.kind == "region" and c.label == 1
