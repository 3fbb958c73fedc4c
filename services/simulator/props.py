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


def _lying_note() -> None:
    """Long objects (pen, tube, rod, pestle, dropper) have their length along local z with
    the origin at their lower (working) end; tasks lay them on the table."""


def pen(name: str = "pen", color=(0.15, 0.30, 0.75, 1.0)) -> ObjectSpec:
    geoms = [Geom("cylinder", (0.0035, 0.008), "tip", (0.0, 0.0, 0.008)),
             Geom("box", (0.0055, 0.0055, 0.06), "barrel", (0.0, 0.0, 0.076)),
             Geom("cylinder", (0.0075, 0.018), "cap", (0.0, 0.0, 0.118)),
             Geom("box", (0.002, 0.003, 0.016), "cap", (0.0095, 0.0, 0.118))]
    regions = [Region("end", "body", (0.0, 0.0, 0.008), (0.006, 0.006, 0.01), "tip"),
               Region("cap", "body", (0.0, 0.0, 0.118), (0.008, 0.008, 0.018), "cap")]
    colors = {"tip": STEEL, "barrel": color, "cap": color}
    return ObjectSpec(name, [Link("body", geoms, density=900.0)], colors, regions, material="plastic")


def pen_holder(name: str = "holder", color=(0.25, 0.25, 0.28, 1.0)) -> ObjectSpec:
    R, H = 0.03, 0.10
    geoms = [disc("holder", R, 0.0, 0.006), *ring("holder", R, 0.006, H, 0.004, n=14)]
    regions = [Region("opening", "body", (0.0, 0.0, H), (R - 0.004, R - 0.004, 0.005), "holder"),
               Region("inside", "body", (0.0, 0.0, (0.006 + H) / 2), (R - 0.004, R - 0.004, (H - 0.006) / 2),
                      "holder")]
    return ObjectSpec(name, [Link("body", geoms, density=2500.0)], {"holder": color}, regions, material="metal")


def toaster(name: str = "toaster", travel: float = 0.06) -> ObjectSpec:
    """Body (fixed) with a lever link sliding down its front face (local -x) by `travel`."""
    hx, hy, hz = 0.08, 0.13, 0.09
    body = [Geom("box", (hx, hy, 0.01), "body", (0.0, 0.0, 0.01)),                 # floor
            Geom("box", (hx, 0.01, hz - 0.01), "body", (0.0, -hy + 0.01, hz + 0.01)),
            Geom("box", (hx, 0.01, hz - 0.01), "body", (0.0, hy - 0.01, hz + 0.01)),
            Geom("box", (0.01, hy - 0.02, hz - 0.01), "body", (-hx + 0.01, 0.0, hz + 0.01)),
            Geom("box", (0.01, hy - 0.02, hz - 0.01), "body", (hx - 0.01, 0.0, hz + 0.01)),
            Geom("box", (hx - 0.02, 0.04, 0.005), "body", (0.0, 0.0, 2 * hz - 0.005)),  # top between slots
            Geom("box", (hx - 0.02, 0.015, 0.005), "body", (0.0, -hy + 0.035, 2 * hz - 0.005)),
            Geom("box", (hx - 0.02, 0.015, 0.005), "body", (0.0, hy - 0.035, 2 * hz - 0.005)),
            Geom("box", (0.003, 0.01, 0.05), "body", (-hx - 0.003, 0.05, 0.11))]       # lever guide
    lever = [Geom("box", (0.025, 0.015, 0.006), "lever", (-0.025, 0.0, 0.0))]
    top_z = 0.16
    links = [Link("body", body, density=600.0),
             Link("lever", lever, parent="body", joint="prismatic", joint_pos=(-hx - 0.006, 0.05, top_z),
                  joint_axis=(0.0, 0.0, -1.0), limits=(0.0, travel), damping=2.0, density=400.0)]
    regions = [Region("lever_top", "lever", (-0.025, 0.0, 0.006), (0.025, 0.015, 0.004), "lever"),
               Region("slot", "body", (0.0, 0.0, 2 * hz), (hx - 0.02, 0.03, 0.01), "body")]
    colors = {"body": (0.75, 0.76, 0.78, 1.0), "lever": (0.12, 0.12, 0.12, 1.0)}
    return ObjectSpec(name, links, colors, regions, kind="static", material="metal")


def cabinet(name: str = "cabinet", travel: float = 0.20) -> ObjectSpec:
    """A carcass (fixed) facing local -x with a drawer sliding out along -x by `travel`."""
    dx, dy, h = 0.18, 0.20, 0.30
    t = 0.012
    carcass = [Geom("box", (dx, dy, t), "body", (0.0, 0.0, t)),                      # bottom
               Geom("box", (dx, dy, t), "body", (0.0, 0.0, h - t)),                  # top
               Geom("box", (dx, t, h / 2), "body", (0.0, -dy + t, h / 2)),
               Geom("box", (dx, t, h / 2), "body", (0.0, dy - t, h / 2)),
               Geom("box", (t, dy, h / 2), "body", (dx - t, 0.0, h / 2)),            # back
               Geom("box", (dx, dy - 2 * t, t / 2), "body", (0.0, 0.0, 0.155))]     # shelf under the drawer
    ddx, ddy = dx - 0.02, dy - 0.025
    drawer = [Geom("box", (0.01, ddy + 0.012, 0.055), "drawer", (-ddx - 0.01, 0.0, 0.0)),   # front panel
              Geom("box", (ddx, ddy, 0.005), "drawer", (0.0, 0.0, -0.045)),               # floor
              Geom("box", (ddx, 0.005, 0.04), "drawer", (0.0, -ddy, -0.005)),
              Geom("box", (ddx, 0.005, 0.04), "drawer", (0.0, ddy, -0.005)),
              Geom("box", (0.005, ddy, 0.04), "drawer", (ddx, 0.0, -0.005)),
              Geom("box", (0.006, 0.006, 0.04), "handle", (-ddx - 0.062, 0.0, 0.0)),      # vertical bar
              Geom("box", (0.02, 0.005, 0.005), "handle", (-ddx - 0.038, 0.0, -0.035)),
              Geom("box", (0.02, 0.005, 0.005), "handle", (-ddx - 0.038, 0.0, 0.035))]
    links = [Link("body", carcass, density=500.0),
             Link("drawer", drawer, parent="body", joint="prismatic", joint_pos=(0.0, 0.0, 0.225),
                  joint_axis=(-1.0, 0.0, 0.0), limits=(0.0, travel), damping=5.0, friction=0.2, density=400.0)]
    regions = [Region("handle", "drawer", (-ddx - 0.062, 0.0, 0.0), (0.008, 0.008, 0.04), "handle"),
               Region("drawer_front", "drawer", (-ddx - 0.01, 0.0, 0.0), (0.01, ddy, 0.055), "drawer")]
    colors = {"body": (0.85, 0.82, 0.74, 1.0), "drawer": (0.85, 0.82, 0.74, 1.0), "handle": STEEL}
    return ObjectSpec(name, links, colors, regions, kind="static", material="wood")


def beaker(name: str = "beaker", radius: float = 0.03, height: float = 0.09, color=GLASS) -> ObjectSpec:
    geoms = [disc("body", radius, 0.0, 0.004), *ring("body", radius, 0.004, height, 0.003, n=16)]
    regions = [Region("opening", "body", (0.0, 0.0, height), (radius - 0.003, radius - 0.003, 0.005), "body"),
               Region("inside", "body", (0.0, 0.0, height / 2), (radius - 0.003, radius - 0.003, height / 2 - 0.002),
                      "body"),
               Region("body", "body", (0.0, 0.0, height / 2), (radius, radius, height / 2), "body")]
    return ObjectSpec(name, [Link("body", geoms, density=2500.0)], {"body": color}, regions, material="glass")


def wide_flask(name: str = "flask", color=GLASS, *, r0: float = 0.05, r1: float = 0.026, h_body: float = 0.09,
               h_neck: float = 0.03, t: float = 0.003) -> ObjectSpec:
    """An Erlenmeyer flask with a wide neck (for pouring)."""
    geoms = [disc("body", r0, 0.0, 0.005), *cone_shell("body", r0, r1, 0.005, h_body, t, n=16),
             *ring("neck", r1, h_body, h_body + h_neck, t, n=14)]
    top = h_body + h_neck
    regions = [Region("neck", "body", (0.0, 0.0, h_body + h_neck / 2), (r1, r1, h_neck / 2), "neck"),
               Region("opening", "body", (0.0, 0.0, top), (r1 - t, r1 - t, 0.005), "neck"),
               Region("body", "body", (0.0, 0.0, h_body / 2), (r0, r0, h_body / 2), "body")]
    return ObjectSpec(name, [Link("body", geoms, density=2500.0)], {"body": color, "neck": color}, regions,
                      material="glass")


def particle(name: str, radius: float = 0.005) -> ObjectSpec:
    return ObjectSpec(name, [Link("body", [Geom("sphere", (radius,), "liquid")], density=1000.0)],
                      {"liquid": (0.35, 0.55, 0.85, 1.0)}, [], material="liquid", friction=0.05)


def test_tube(name: str = "tube", length: float = 0.12, radius: float = 0.008, color=GLASS) -> ObjectSpec:
    geoms = [Geom("cylinder", (radius, length / 2), "tube", (0.0, 0.0, length / 2)),
             Geom("cylinder", (radius + 0.0015, 0.003), "rim", (0.0, 0.0, length - 0.003))]
    regions = [Region("opening", "body", (0.0, 0.0, length), (radius - 0.001, radius - 0.001, 0.003), "rim"),
               Region("bottom", "body", (0.0, 0.0, 0.01), (radius, radius, 0.01), "tube"),
               Region("body", "body", (0.0, 0.0, length / 2), (radius, radius, length / 2), "tube")]
    return ObjectSpec(name, [Link("body", geoms, density=1200.0)], {"tube": color, "rim": color}, regions,
                      material="glass")


def tube_rack(name: str = "rack", holes: int = 3, pitch: float = 0.04, hole: float = 0.024) -> ObjectSpec:
    """Base plate and a top plate at 7 cm with `holes` square holes along local y."""
    top_z, t = 0.07, 0.006
    width = holes * pitch
    hx = 0.03
    geoms = [Geom("box", (hx, width / 2 + 0.01, 0.006), "base", (0.0, 0.0, 0.006)),
             Geom("box", (0.006, 0.006, top_z / 2), "frame", (0.0, -width / 2 - 0.004, top_z / 2)),
             Geom("box", (0.006, 0.006, top_z / 2), "frame", (0.0, width / 2 + 0.004, top_z / 2))]
    # top plate: strips along x on both sides of the holes, bars between holes
    side = (2 * hx - hole) / 4
    geoms += [Geom("box", (side, width / 2 + 0.01, t / 2), "top_plate", (-hx + side, 0.0, top_z)),
              Geom("box", (side, width / 2 + 0.01, t / 2), "top_plate", (hx - side, 0.0, top_z))]
    regions = []
    ys = [(-width / 2 + pitch / 2) + i * pitch for i in range(holes)]
    bounds = [-width / 2 - 0.01] + [v for y in ys for v in (y - hole / 2, y + hole / 2)] + [width / 2 + 0.01]
    for lo, hi in zip(bounds[0::2], bounds[1::2]):       # the middle band between the holes
        geoms.append(Geom("box", (hole / 2, (hi - lo) / 2, t / 2), "top_plate", (0.0, (lo + hi) / 2, top_z)))
    for i, y in enumerate(ys):
        regions.append(Region(f"hole_{i}", "body", (0.0, y, top_z), (hole / 2, hole / 2, t / 2), "top_plate"))
    colors = {"base": (0.2, 0.45, 0.75, 1.0), "frame": (0.2, 0.45, 0.75, 1.0), "top_plate": (0.2, 0.45, 0.75, 1.0)}
    return ObjectSpec(name, [Link("body", geoms, density=900.0)], colors, regions, kind="static", material="plastic")


def glass_rod(name: str = "rod", length: float = 0.22, radius: float = 0.004) -> ObjectSpec:
    geoms = [Geom("cylinder", (radius, length / 2), "rod", (0.0, 0.0, length / 2))]
    regions = [Region("end", "body", (0.0, 0.0, 0.01), (radius, radius, 0.01), "rod")]
    return ObjectSpec(name, [Link("body", geoms, density=2500.0)], {"rod": GLASS}, regions, material="glass")


def mortar(name: str = "mortar", radius: float = 0.06, height: float = 0.05) -> ObjectSpec:
    color = (0.55, 0.53, 0.50, 1.0)
    geoms = [disc("bowl", radius, 0.0, 0.012), *ring("bowl", radius, 0.012, height, 0.01, n=16)]
    regions = [Region("bowl", "body", (0.0, 0.0, (0.012 + height) / 2), (radius - 0.01, radius - 0.01, (height - 0.012) / 2),
                      "bowl")]
    return ObjectSpec(name, [Link("body", geoms, density=2400.0)], {"bowl": color}, regions, kind="static",
                      material="stone")


def pestle(name: str = "pestle", head_radius: float = 0.016, length: float = 0.13) -> ObjectSpec:
    color = (0.55, 0.53, 0.50, 1.0)
    geoms = [Geom("sphere", (head_radius,), "head", (0.0, 0.0, head_radius)),
             Geom("cylinder", (head_radius * 0.9, 0.012), "head", (0.0, 0.0, head_radius + 0.008)),
             Geom("cylinder", (0.008, length / 2), "handle", (0.0, 0.0, 2 * head_radius + length / 2))]
    regions = [Region("head", "body", (0.0, 0.0, head_radius), (head_radius, head_radius, head_radius), "head")]
    return ObjectSpec(name, [Link("body", geoms, density=1500.0)], {"head": color, "handle": color}, regions,
                      material="stone")


def dropper(name: str = "dropper") -> ObjectSpec:
    geoms = [Geom("cylinder", (0.0035, 0.01), "tip", (0.0, 0.0, 0.01)),
             Geom("cylinder", (0.006, 0.035), "barrel", (0.0, 0.0, 0.055)),
             Geom("cylinder", (0.009, 0.016), "bulb", (0.0, 0.0, 0.106))]
    regions = [Region("tip", "body", (0.0, 0.0, 0.002), (0.004, 0.004, 0.004), "tip"),
               Region("bulb", "body", (0.0, 0.0, 0.106), (0.009, 0.009, 0.016), "bulb")]
    colors = {"tip": GLASS, "barrel": GLASS, "bulb": (0.75, 0.15, 0.12, 1.0)}
    return ObjectSpec(name, [Link("body", geoms, density=1200.0)], colors, regions, material="glass")


def tube_stand(name: str = "stand") -> ObjectSpec:
    """A block holding a test tube upright (the tube is a separate, fixed object)."""
    color = (0.2, 0.45, 0.75, 1.0)
    geoms = [Geom("box", (0.03, 0.03, 0.02), "stand", (0.0, 0.0, 0.02))]
    return ObjectSpec(name, [Link("body", geoms)], {"stand": color}, [], kind="static", material="plastic")
