"""Grounding constraint queries into 3-D points: part-level extraction (the
numbered visual prompt + the vision question "which label"), then region-level
refinement (geometric: "which grid cell(s)"; positional: geometry only).

Failures carry the paper's classes: ``SEGMENTATION`` when the answer is that
no label covers the part, ``EXTRACTION`` when the answer names a label that
does not exist or has no 3-D point, ``REFINEMENT`` when refinement gives no
point.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from resem3d.reasoner.interfaces import GroundedConstraint, PartLabels, PerceptionClient
from resem3d.reasoner.mllm import schemas
from resem3d.reasoner.mllm.base import MLLM, MLLMError, Request
from resem3d.reasoner.modules import ConstraintQuery, load_prompt


log = logging.getLogger("resem3d.reasoner.grounding")


@dataclass
class GroundingFailure:
    id: str
    cause: str            # SEGMENTATION, EXTRACTION, REFINEMENT
    message: str


class GroundingError(RuntimeError):
    def __init__(self, failures: list[GroundingFailure]) -> None:
        self.failures = failures
        self.cause = failures[0].cause
        super().__init__("; ".join(f"{f.id}: {f.cause.lower()}: {f.message}" for f in failures))


class Grounder:
    def __init__(self, perception: PerceptionClient, vision: MLLM) -> None:
        self.perception = perception
        self.vision = vision
        self.extract_prompt = load_prompt("extraction")
        self.refine_prompt = load_prompt("refinement")
        self.frames = 0

    def ground(self, instruction: str, queries: Sequence[ConstraintQuery]) -> list[GroundedConstraint]:
        """Ground every query on the latest frame; raise GroundingError listing the failures."""
        if not queries:
            return []
        try:
            labels = self.perception.extract_labels()
        except RuntimeError as exc:       # perception answered ok = false (no frame, no depth, ...)
            raise GroundingError([GroundingFailure(q.id, "SEGMENTATION", str(exc)) for q in queries]) from None
        self.frames += 1
        answer = self._extract(instruction, queries, labels)
        out: list[GroundedConstraint] = []
        failures: list[GroundingFailure] = []
        for q in queries:
            try:
                out.append(self._one(instruction, q, labels, answer.get(q.id, [])))
            except _Fail as f:
                failures.append(GroundingFailure(q.id, f.cause, f.message))
            except RuntimeError as exc:   # a refinement perception refused: this constraint failed
                failures.append(GroundingFailure(q.id, "REFINEMENT", str(exc)))
        if failures:
            raise GroundingError(failures)
        return out

    def _extract(self, instruction: str, queries: Sequence[ConstraintQuery], labels: PartLabels) -> dict:
        ids = [q.id for q in queries]
        listing = "\n".join(f"- {q.id}: {q.description or q.id}" for q in queries)
        prompt = self.extract_prompt.safe_substitute(instruction=instruction, queries=listing, ids=", ".join(ids))
        attachments = {f"label_mask/{n}": m for n, m in (labels.masks or {}).items()}
        req = Request(kind="extract", prompt=prompt, schema=schemas.extraction(ids),
                      images=[labels.image] if labels.image is not None else [],
                      inputs={"frame_id": labels.frame_id, "instruction": instruction,
                              "queries": [{"id": q.id, "object": q.object, "part": q.part, "region": q.region,
                                           "mode": q.mode, "text": q.description} for q in queries],
                              "labels": {str(n): [float(l.pixel[0]), float(l.pixel[1])]
                                         for n, l in sorted(labels.labels.items())}},
                      attachments=attachments)
        try:
            answer = self.vision.ask(req)
        except MLLMError as exc:
            raise GroundingError([GroundingFailure(q.id, "EXTRACTION", f"vision backend: {exc}") for q in queries])
        log.info("frame %s: %d labels; extraction answer %s", labels.frame_id, len(labels.labels), answer)
        return answer

    def _one(self, instruction: str, q: ConstraintQuery, labels: PartLabels, numbers: list[int]) -> GroundedConstraint:
        if not numbers:
            raise _Fail("SEGMENTATION", f"no label covers {q.description or q.id}")
        unknown = [n for n in numbers if n not in labels.labels]
        if unknown:
            raise _Fail("EXTRACTION", f"label(s) {unknown} do not exist (labels: {sorted(labels.labels)})")
        n = numbers[0]
        pts = [labels.labels[k].point for k in numbers if labels.labels[k].point is not None]
        if not pts:
            raise _Fail("EXTRACTION", f"label {n} has no 3-D point (no depth)")
        part_point = np.mean(np.asarray(pts, dtype=float), axis=0)
        pixel = labels.labels[n].pixel
        kind, point, cells = "part", part_point, ()
        if q.mode == "geometric":
            point, cells = self._geometric(instruction, q, labels.frame_id, n, numbers[1:])
            kind = "region"
        elif q.mode == "positional":
            # a hole through a plate (a rack's) has no rim of its own: perception's hole method
            method = "hole" if "hole" in (q.part, q.region) else ""
            point = self.perception.positional_point(labels.frame_id, n, numbers[1:], method=method)
            if point is None:
                raise _Fail("REFINEMENT", f"positional refinement of label {n} found no opening")
            kind = "region"
        point = np.asarray(point, dtype=float).reshape(3)
        if not np.all(np.isfinite(point)):
            raise _Fail("REFINEMENT" if kind == "region" else "EXTRACTION", f"non-finite point {point}")
        log.info("%s grounded (%s, label %d) at %s", q.id, q.mode if kind == "region" else "part", n,
                 np.round(point, 4).tolist())
        normal = labels.labels[n].normal
        boxes = [labels.labels[k].box for k in numbers if labels.labels[k].box is not None]
        box = (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)) if boxes else None
        return GroundedConstraint(id=q.id, object=q.object, part=q.part, region=q.region, kind=kind, label=n,
                                  frame_id=labels.frame_id, position=point, pixel=pixel, grid_labels=tuple(cells),
                                  normal=None if normal is None else np.asarray(normal, dtype=float), box=box)

    def _geometric(self, instruction: str, q: ConstraintQuery, frame_id: str, n: int, more: Sequence[int] = ()):
        grid = self.perception.geometric_grid(frame_id, n, more)
        if not grid.cells and more:
            # pieces far apart (a thin lever and its face) spread the grid so that no cell is 10% filled
            log.info("%s: the grid over labels %d and %s has no cells; the grid over label %d alone",
                     q.id, n, list(more), n)
            more = ()
            grid = self.perception.geometric_grid(frame_id, n)
        if not grid.cells:
            raise _Fail("REFINEMENT", f"label {n} has no grid cells")
        region = (q.region or q.part or q.object).replace("_", " ")
        prompt = self.refine_prompt.safe_substitute(label=n, description=q.description, cell=grid.extracted_cell,
                                                    region=f"the {region}")
        aff = grid.affine
        req = Request(kind="refine", prompt=prompt, schema=schemas.REFINEMENT,
                      images=[img for img in [*grid.images, grid.image] if img is not None],
                      inputs={"frame_id": frame_id, "instruction": instruction, "id": q.id, "object": q.object,
                              "part": q.part, "region": q.region, "source_label": n,
                              "more_labels": list(more), "extracted_cell": grid.extracted_cell,
                              "cells": {str(k): [float(v[0]), float(v[1])] for k, v in sorted(grid.cells.items())},
                              "affine": None if aff is None else {
                                  "left": aff.left, "top": aff.top, "scale_x": aff.scale_x, "scale_y": aff.scale_y,
                                  "offset_x": aff.offset_x, "offset_y": aff.offset_y},
                              "cell_size": 160})
        try:
            answer = self.vision.ask(req)
        except MLLMError as exc:
            raise _Fail("REFINEMENT", f"vision backend: {exc}")
        cells = [c for c in answer["label"] if c in grid.cells]
        if not cells:
            raise _Fail("REFINEMENT", f"no valid grid label chosen for the {region} ({answer['label']}, "
                                      f"valid: {sorted(grid.cells)}): {answer.get('explanation', '')}")
        point = self.perception.grid_point(frame_id, n, cells, more)
        log.info("%s: label %d, grid %s (extracted cell %s), chose %s (%s) -> %s", q.id, n, sorted(grid.cells),
                 grid.extracted_cell, cells, answer.get("explanation", ""), point)
        if point is None:
            raise _Fail("REFINEMENT", f"grid cells {cells} of label {n} have no 3-D point")
        return point, cells


class _Fail(Exception):
    def __init__(self, cause: str, message: str) -> None:
        super().__init__(message)
        self.cause = cause
        self.message = message
