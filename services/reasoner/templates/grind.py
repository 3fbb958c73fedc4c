"""grind: the stir template with the grinding numbers (depth, radius, sweep, speed)."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.templates.stir import circle_in


@register("grind")
def grind(b: Builder, intent: Intent) -> None:
    circle_in(b, intent, "grind")
