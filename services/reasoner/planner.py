"""The offline planner: task templates that turn a free-text instruction into
what an LLM would write for the seven modules (subtasks, constraint queries,
refinement modes, pre/post-condition and cost programs, execution code).

It is split into:

* `resem3d.reasoner.instructions`: the instruction parser (free text -> `Intent`);
* `resem3d.reasoner.templates`: one registered template per intent (pick, place,
  insert, open, press, pour, stir, grind, hold), `build()`, and the templates'
  validated configuration `TemplateParams` (``[templates]``);
* `resem3d.reasoner.motions`: the motion helpers the templates put together
  (approach, descend, close, lift, point a tool's end down, carry, lower,
  release and retreat, circle) and the plan's pieces.

This module keeps `TemplateBackend` (the templates as a backend of the seven
modules) and re-exports the names it always had. Assumptions (said here because
the spec leaves them open): the tool frame's z axis is the approach direction; a
drawer opens along its front's (horizontal) normal; a place is finished when the
carried object's anchor is at its nominal height above the target or the arm
stalls on contact.
"""

from __future__ import annotations

from typing import Any

from resem3d.reasoner.instructions import Intent, Mention, PlanningError, parse
from resem3d.reasoner.mllm.base import MLLMError, Request, check_answer
from resem3d.reasoner.modules import GOAL_SUBTASK
from resem3d.reasoner.motions import DOWN, Action, Builder, ConstraintSpec, SubtaskSpec, TaskTemplate
from resem3d.reasoner.templates import TEMPLATES, build
from resem3d.reasoner.templates.params import TemplateParams, load_params

__all__ = ["DOWN", "TEMPLATES", "Action", "Builder", "ConstraintSpec", "Intent", "Mention", "PlanningError",
           "SubtaskSpec", "TaskTemplate", "TemplateBackend", "TemplateParams", "build", "load_params", "parse"]


# ---------------------------------------------------------------------------
# The template planner as a backend of the seven modules
# ---------------------------------------------------------------------------
class TemplateBackend:
    """Answers the seven modules' requests from the task templates (offline).

    It reads the structured `Request.inputs` (instruction, subtask index), not
    the prompt, and cannot answer vision requests (extract, refine): pair it
    with the oracle or an MLLM for those (`OracleBackend` does).
    """

    name = "template"

    def __init__(self, params: TemplateParams | None = None) -> None:
        self.params = params or load_params()
        self._cache: dict[str, TaskTemplate] = {}

    def template(self, instruction: str) -> TaskTemplate:
        if instruction not in self._cache:
            self._cache[instruction] = build(instruction, self.params)
        return self._cache[instruction]

    def ask(self, request: Request) -> dict[str, Any]:
        kind = request.kind
        inputs = request.inputs
        if kind in ("extract", "refine"):
            raise MLLMError(f"the template planner cannot answer {kind!r} (a vision question): use the oracle "
                            "or an MLLM backend for extraction and refinement")
        try:
            t = self.template(str(inputs.get("instruction", "")))
        except PlanningError as exc:
            raise MLLMError(f"template planner: {exc}") from None
        if kind == "task_planner":
            objs = []
            for m in t.intent.mentions:
                if m.obj not in objs:
                    objs.append(m.obj)
            answer: dict[str, Any] = {"subtasks": [s.description for s in t.subtasks], "objects": objs}
        elif kind == "constraint_extraction":
            answer = {"constraints": [{"object": c.object, "part": c.part, "region": c.region,
                                       "subtasks": c.subtasks} for c in t.constraints]}
        elif kind == "constraint_refinement":
            answer = {"refinements": [{"id": c.id, "mode": c.mode, "region": c.region} for c in t.constraints]}
        elif (kind == "postconditions_building" and int(inputs.get("subtask_index", -1)) == len(t.subtasks)
              and inputs.get("subtask") == GOAL_SUBTASK):
            answer = {"code": t.goal or "ret_val = True"}
        else:
            i = int(inputs.get("subtask_index", -1))
            if not 0 <= i < len(t.subtasks) or inputs.get("subtask") != t.subtasks[i].description:
                raise MLLMError(f"template planner: {kind} asked for subtask {i} "
                                f"{inputs.get('subtask')!r}, which is not one of its own subtasks")
            s = t.subtasks[i]
            if kind == "subtask_execution":
                answer = {"code": s.execution, "timeout_s": s.timeout_s}
            elif kind == "preconditions_building":
                answer = {"code": s.precondition}
            elif kind == "postconditions_building":
                answer = {"code": s.postcondition}
            elif kind == "cost_function_building":
                if not s.cost:
                    raise MLLMError(f"template planner: subtask {i} is a gripper command and has no cost")
                answer = {"code": s.cost}
            else:
                raise MLLMError(f"template planner: unknown request kind {kind!r}")
        return check_answer(request, answer)
