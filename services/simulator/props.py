"""Procedural props built from primitives (boxes, cylinders, spheres, capsules).

These are the simulator's own fallback objects, with named parts and named
regions, used until ``resem3d.simulator.assets`` (written in parallel) provides
meshes; their physics stays primitive-based either way (cheap, exact contacts).
Every object's frame has its origin at the bottom centre, z up. One colour
per material (benchmarks.md's realism rules). Dimensions in metres.
"""

from __future__ import annotations

from .objects import Geom, Link, ObjectSpec, Region, cone_shell, disc, ring

CERAMIC = (0.86, 0.30, 0.22, 1.0)
WHITE_CERAMIC = (0.93, 0.93, 0.90, 1.0)
GLASS = (0.78, 0.88, 0.90, 1.0)
GLASS_AMBER = (0.80, 0.72, 0.55, 1.0)
STEEL = (0.62, 0.64, 0.66, 1.0)
PLASTIC_WHITE = (0.90, 0.90, 0.88, 1.0)
WOOD = (0.60, 0.42, 0.25, 1.0)


def mug(name: str = "mug", color=CERAMIC) -> ObjectSpec:
    R, H, wall = 0.04, 0.09, 0.006
    geoms = [disc("body", R, 0.0, 0.008), *ring("body", R, 0.008, H, wall, n=14)]
    geoms += [
        Geom("box", (0.019, 0.007, 0.005), "handle", (R + 0.015, 0.0, 0.072)),
        Geom("box", (0.019, 0.007, 0.005), "handle", (R + 0.015, 0.0, 0.028)),
        Geom("box", (0.005, 0.007, 0.027), "handle", (R + 0.030, 0.0, 0.050)),
    ]
    regions = [Region("handle", "body", (R + 0.020, 0.0, 0.05), (0.016, 0.008, 0.028), "handle"),
               Region("opening", "body", (0.0, 0.0, H), (R - wall, R - wall, 0.01), "body"),
               Region("body", "body", (0.0, 0.0, H / 2), (R, R, H / 2), "body")]
    return ObjectSpec(name, [Link("body", geoms, density=1800.0)], {"body": color, "handle": color},
                      regions, material="ceramic")


def plate(name: str = "plate", color=WHITE_CERAMIC) -> ObjectSpec:
    R = 0.10
    geoms = [disc("plate", R, 0.0, 0.012), *ring("plate", R, 0.012, 0.02, 0.012, n=16)]
    regions = [Region("surface", "body", (0.0, 0.0, 0.017), (R - 0.012, R - 0.012, 0.005), "plate")]
    return ObjectSpec(name, [Link("body", geoms, density=2000.0)], {"plate": color}, regions,
                      material="ceramic")


def erlenmeyer(name: str = "flask", color=GLASS) -> ObjectSpec:
    r0, r1, h_body, h_neck, t = 0.045, 0.019, 0.10, 0.045, 0.004
    geoms = [disc("body", r0, 0.0, 0.005), *cone_shell("body", r0, r1, 0.005, h_body, t, n=14),
             *ring("neck", r1, h_body, h_body + h_neck, t, n=12)]
    top = h_body + h_neck
    regions = [Region("neck", "body", (0.0, 0.0, h_body + h_neck / 2), (r1, r1, h_neck / 2), "neck"),
               Region("opening", "body", (0.0, 0.0, top), (r1 - t, r1 - t, 0.005), "neck"),
               Region("body", "body", (0.0, 0.0, h_body / 2), (r0, r0, h_body / 2), "body")]
    return ObjectSpec(name, [Link("body", geoms, density=2500.0)], {"body": color, "neck": color}, regions,
                      material="glass")


def stirrer(name: str = "stirrer") -> ObjectSpec:
    hx, hy, hz = 0.085, 0.085, 0.03
    geoms = [Geom("box", (hx, hy, hz), "base", (0.0, 0.0, hz)),
             disc("top_plate", 0.07, 2 * hz, 2 * hz + 0.008),
             Geom("cylinder", (0.012, 0.008), "knob", (hx + 0.008, 0.0, hz), (0.7071068, 0.0, 0.7071068, 0.0))]
    top = 2 * hz + 0.008
    regions = [Region("top_plate", "body", (0.0, 0.0, top + 0.005), (0.07, 0.07, 0.005), "top_plate")]
    colors = {"base": PLASTIC_WHITE, "top_plate": STEEL, "knob": (0.2, 0.2, 0.22, 1.0)}
    return ObjectSpec(name, [Link("body", geoms)], colors, regions, kind="static", material="plastic")
