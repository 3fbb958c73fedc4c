"""Procedural assets of the simulator (trimesh only, no downloads, no SAPIEN).

    from resem3d.simulator.assets import get_asset, list_assets, export_asset
    mug = get_asset("mug", scale=1.0)
    mug.parts            # Part: name, visual, collision (convex pieces), color, density, link
    mug.region("mug_handle").contains(p, tol=0.01)
    get_asset("beaker").cavity().contains(points)   # liquid-in-container checks
    fill_particles(get_asset("beaker").cavity(), 80, radius=0.004)
    export_asset(get_asset("cabinet")).urdf         # URDF + OBJ files for SAPIEN's loader
    link_specs(get_asset("toaster"))                # the same, in memory, per link

Conventions (frames, units, joint signs): see ``model``'s module docstring.
"""

from .export import CollisionSpec, ExportedAsset, LinkSpec, VisualSpec, export_asset, link_specs, urdf_text
from .liquid import LIQUID_COLOR, WATER_DENSITY, fill_particles, particle_mass
from .materials import MATERIALS, Material, material
from .model import Asset, Cavity, JointSpec, Part, Region
from .registry import SCALE_STUDY_SCALES, SCALE_STUDY_TARGETS, TASK_TARGETS, get_asset, list_assets

__all__ = [
    "Asset", "Part", "JointSpec", "Region", "Cavity", "Material", "MATERIALS", "material",
    "get_asset", "list_assets", "TASK_TARGETS", "SCALE_STUDY_TARGETS", "SCALE_STUDY_SCALES", "fill_particles", "particle_mass", "LIQUID_COLOR", "WATER_DENSITY",
    "export_asset", "link_specs", "urdf_text", "LinkSpec", "VisualSpec", "CollisionSpec", "ExportedAsset",
]
