"""Registry of the procedural assets: ``get_asset(name, scale)``, ``list_assets()``.

Generation is deterministic (no seeds): the same name and scale always give
the same meshes. Built assets are cached per (name, scale) in the process and
every call returns an independent deep copy, so callers may mutate it.
"""

from __future__ import annotations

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
    if not (isinstance(scale, (int, float)) and scale > 0):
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
