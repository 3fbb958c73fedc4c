"""The ten tasks of benchmarks.md, one module each, registered by name."""

from __future__ import annotations

import importlib

from .base import TASKS, SceneInfo, Task, make_task, register

MODULES = ["mug_to_plate", "open_drawer", "pen_into_holder", "press_toaster_lever",
           "pour_beaker_into_flask", "tube_into_rack", "stir_beaker", "grind_in_mortar",
           "flask_onto_stirrer", "dropper_over_tube", "grounding"]

__all__ = ["TASKS", "SceneInfo", "Task", "make_task", "register", "load_all", "task_names"]


def load_all() -> None:
    for name in MODULES:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise


def task_names() -> list[str]:
    load_all()
    return sorted(TASKS)
