"""pick: grasp the object from above and lift it."""

from __future__ import annotations

from resem3d.reasoner.instructions import Intent
from resem3d.reasoner.motions import Builder
from resem3d.reasoner.templates.registry import register
from resem3d.reasoner.vocabulary import OBJECTS


@register("pick")
def pick(b: Builder, intent: Intent) -> None:
    info = OBJECTS[intent.obj]
    grasp = intent.grasp or info.grasp
    b.pick(intent.obj, grasp, along=b.along_of(intent.obj, grasp))
