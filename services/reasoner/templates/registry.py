"""The intent -> template registry of the template planner."""

from __future__ import annotations

from typing import Callable

from resem3d.reasoner.instructions import Intent, PlanningError
from resem3d.reasoner.motions import Builder

Template = Callable[[Builder, Intent], None]
TEMPLATES: dict[str, Template] = {}


def register(kind: str) -> Callable[[Template], Template]:
    """Register the template of intent `kind` (one per intent; a second is an error)."""

    def deco(fn: Template) -> Template:
        if kind in TEMPLATES:
            raise ValueError(f"a template for intent {kind!r} is already registered ({TEMPLATES[kind].__module__})")
        TEMPLATES[kind] = fn
        return fn

    return deco


def template_for(kind: str) -> Template:
    try:
        return TEMPLATES[kind]
    except KeyError:
        raise PlanningError(f"no template for intent {kind!r} (templates: {sorted(TEMPLATES)})") from None
