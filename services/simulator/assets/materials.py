"""Materials: one colour per material, real densities and friction.

Colours follow the realism rule of the benchmark spec: a ceramic mug is one
colour, handle included; lab glass is pale, slightly tinted and translucent
(alpha < 1). Densities are the bulk materials' (kg/m^3).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Material:
    name: str
    color: tuple[float, float, float, float]
    density: float
    friction: tuple[float, float] = (0.8, 0.6)  # static, dynamic


MATERIALS: dict[str, Material] = {m.name: m for m in [
    # household
    Material("ceramic_mug", (0.80, 0.22, 0.18, 1.0), 2400.0, (0.9, 0.7)),     # red glazed stoneware
    Material("ceramic_plate", (0.94, 0.93, 0.89, 1.0), 2400.0, (0.8, 0.6)),   # off-white porcelain
    Material("ceramic_vase", (0.42, 0.62, 0.56, 1.0), 2400.0, (0.8, 0.6)),    # celadon glaze
    Material("pen_plastic", (0.12, 0.26, 0.72, 1.0), 1050.0, (0.6, 0.5)),     # blue polystyrene barrel
    Material("pen_tip", (0.86, 0.86, 0.84, 1.0), 1200.0, (0.6, 0.5)),         # white/grey tip cone
    Material("holder_plastic", (0.16, 0.36, 0.26, 1.0), 1100.0, (0.8, 0.6)),  # dark green ABS
    Material("wood", (0.71, 0.55, 0.37, 1.0), 700.0, (0.9, 0.7)),             # light oak veneer
    Material("brushed_steel", (0.66, 0.67, 0.69, 1.0), 7850.0, (0.6, 0.5)),
    Material("toaster_steel", (0.78, 0.79, 0.80, 1.0), 7850.0, (0.6, 0.5)),   # polished shell
    Material("black_plastic", (0.07, 0.07, 0.08, 1.0), 1100.0, (0.8, 0.6)),
    # lab
    Material("glass", (0.86, 0.93, 0.95, 0.35), 2230.0, (0.7, 0.55)),         # borosilicate, faint blue-green
    Material("porcelain", (0.96, 0.96, 0.94, 1.0), 2400.0, (0.9, 0.7)),       # unglazed lab porcelain
    Material("rack_plastic", (0.20, 0.55, 0.85, 1.0), 900.0, (0.7, 0.55)),    # blue polypropylene
    Material("stirrer_housing", (0.90, 0.90, 0.88, 1.0), 1100.0, (0.8, 0.6)), # white ABS housing
    Material("stirrer_plate", (0.72, 0.73, 0.75, 1.0), 2700.0, (0.7, 0.55)),  # aluminium top plate
    Material("rubber_red", (0.72, 0.10, 0.10, 1.0), 1100.0, (1.0, 0.9)),      # dropper bulb
    Material("liquid", (0.25, 0.55, 0.90, 0.75), 1000.0, (0.1, 0.05)),        # tinted water
]}


def material(name: str) -> Material:
    try:
        return MATERIALS[name]
    except KeyError:
        raise KeyError(f"unknown material {name!r}; known: {sorted(MATERIALS)}") from None
