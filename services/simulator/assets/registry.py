"""Registry of the procedural assets: ``get_asset(name, scale)``, ``list_assets()``.

Generation is deterministic (no seeds): the same name and scale always give
the same meshes. Built assets are cached per (name, scale) in the process and
every call returns an independent deep copy, so callers may mutate it.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable

from . import household, lab
from .model import Asset

_GENERATORS: dict[str, Callable[[], Asset]] = {
    "mug": household.mug,
    "plate": household.plate,
    "pen": household.pen,
    "pen_holder": household.pen_holder,
    "cabinet": household.cabinet,
    "toaster": household.toaster,
    "vase": household.vase,
    "beaker": lab.beaker,
    "erlenmeyer_flask": lab.erlenmeyer_flask,
    "test_tube": lab.test_tube,
    "test_tube_rack": lab.test_tube_rack,
    "glass_rod": lab.glass_rod,
    "mortar": lab.mortar,
    "pestle": lab.pestle,
    "magnetic_stirrer": lab.magnetic_stirrer,
    "dropper": lab.dropper,
}

_CACHE: dict[tuple[str, float], Asset] = {}


def list_assets() -> list[str]:
    """Names accepted by ``get_asset``, in a fixed order."""
    return list(_GENERATORS)


def get_asset(name: str, scale: float = 1.0) -> Asset:
    """The asset ``name`` uniformly scaled by ``scale`` (1.0 = real size)."""
    if name not in _GENERATORS:
        raise KeyError(f"unknown asset {name!r}; known: {list_assets()}")
    if isinstance(scale, bool) or not (isinstance(scale, numbers.Real) and scale > 0):
        raise ValueError(f"scale: must be a positive number, got {scale!r}")
    key = (name, float(scale))
    if key not in _CACHE:
        base = _CACHE.get((name, 1.0))
        if base is None:
            base = _GENERATORS[name]()
            base.scale = 1.0
            _CACHE[(name, 1.0)] = base
        if key not in _CACHE:
            _CACHE[key] = base.scaled(float(scale))
    return _CACHE[key].copy()


# The regions each benchmark task refers to (benchmarks.md, "refinement the
# task needs"): task -> list of (asset, region). A convenience for the task
# definitions and the scoring; "rack_hole_*" means any of the rack's holes.
TASK_TARGETS: dict[str, list[tuple[str, str]]] = {
    "mug_to_plate": [("mug", "mug_handle"), ("plate", "plate_top")],
    "open_drawer": [("cabinet", "drawer_handle")],
    "pen_into_holder": [("pen", "pen_end"), ("pen_holder", "holder_opening")],
    "press_toaster_lever": [("toaster", "lever_top")],
    "pour_beaker_into_flask": [("erlenmeyer_flask", "flask_opening"), ("beaker", "beaker_spout")],
    "tube_into_rack": [("test_tube_rack", "rack_hole_*"), ("test_tube", "tube_body")],
    "stir_beaker": [("glass_rod", "rod_end"), ("beaker", "beaker_opening")],
    "grind_in_mortar": [("pestle", "pestle_head"), ("mortar", "mortar_bowl")],
    "flask_onto_stirrer": [("erlenmeyer_flask", "flask_neck"), ("magnetic_stirrer", "stirrer_top_plate")],
    "dropper_over_tube": [("dropper", "dropper_tip"), ("test_tube", "tube_opening")],
}

# The scale study's objects and target regions, at scales 0.5, 1.0, 1.5.
SCALE_STUDY_TARGETS: dict[str, str] = {"vase": "vase_neck", "toaster": "lever_top", "pestle": "pestle_head"}
SCALE_STUDY_SCALES: tuple[float, ...] = (0.5, 1.0, 1.5)
