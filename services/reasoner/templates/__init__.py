"""The task templates: one registered template per intent (`registry.TEMPLATES`).

`build(instruction)` parses the instruction (`resem3d.reasoner.instructions.parse`), then runs the
intent's template on a `motions.Builder`, which collects the plan's constraints and subtasks.
A template is a function ``(builder, intent) -> None`` registered with ``@register("<intent>")``
in a module of this package; it reads its numbers from ``builder.p`` (`TemplateParams`).
"""

from __future__ import annotations

from resem3d.reasoner.instructions import parse
from resem3d.reasoner.motions import Builder, TaskTemplate
from resem3d.reasoner.templates.params import TemplateParams, load_params
from resem3d.reasoner.templates.registry import TEMPLATES, register, template_for
from resem3d.reasoner.templates import grind, hold, insert, open, pick, place, pour, press, stir  # noqa: F401  (register)

__all__ = ["TEMPLATES", "TemplateParams", "build", "load_params", "register"]


def build(instruction: str, params: TemplateParams | None = None) -> TaskTemplate:
    """The whole plan for `instruction` (raises PlanningError)."""
    intent = parse(instruction)
    b = Builder(params or TemplateParams())
    template_for(intent.kind)(b, intent)
    return TaskTemplate(instruction, intent, list(b.constraints.values()), b.subtasks, b.goal)
