"""Export a reconstruction to a folder and load it back into SAPIEN.

Layout of the output folder:
- `meshes/<obj>.obj`: each object's mesh in its own frame (origin = its canonical AABB centre);
- `urdf/<obj>.urdf`: one link, visual and collision = `../meshes/<obj>.obj` (for open
  containers the collision is their convex parts, `collision/<obj>_<k>.obj`), mass from
  the mesh volume at `density` (500 kg/m³), inertia about the centre of mass;
- `scene.glb`: a trimesh Scene of all objects at their poses (z up, metres);
- `scene.json`: {"format", "frame" (up, floor_z, T_scene_input), "objects": [{"name",
  "mesh", "urdf", "collision" (paths relative to the folder; collision lists convex
  parts, empty when the mesh's hull is the collision shape), "position" [x, y, z], "quaternion_wxyz",
  "fixed", "mass"}], "tree" (§2.5 JSON), "metrics", "options"}.
`load_scene_in_sapien(scene_json_path, scene)` adds a ground plane at floor_z and every
object (its convex parts, else its convex hull, as collision shapes; fixed objects
static) to a SAPIEN scene.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import trimesh

from resem3d import rotations

FORMAT = "resem3d.reconstruction/1"


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "object"


def urdf_text(name: str, mesh: trimesh.Trimesh, mesh_rel: str, density: float, collision_rel: list[str] | None = None) -> str:
    m = mesh.copy()
    m.density = density
    mass = float(max(m.mass, 1e-6)) if m.is_volume else float(density * max(m.convex_hull.volume, 1e-9))
    com = m.center_mass if m.is_volume else m.convex_hull.center_mass
    I = m.moment_inertia if m.is_volume else m.convex_hull.moment_inertia * density
    ixx, iyy, izz = (max(float(I[i, i]), 1e-9) for i in range(3))
    coll = "\n    ".join(f'<collision><geometry><mesh filename="{c}"/></geometry></collision>'
                         for c in (collision_rel or [mesh_rel]))
    return f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="{name}">
    <inertial>
      <origin xyz="{com[0]:.6f} {com[1]:.6f} {com[2]:.6f}" rpy="0 0 0"/>
      <mass value="{mass:.6f}"/>
      <inertia ixx="{ixx:.8g}" ixy="{float(I[0, 1]):.8g}" ixz="{float(I[0, 2]):.8g}" iyy="{iyy:.8g}" iyz="{float(I[1, 2]):.8g}" izz="{izz:.8g}"/>
    </inertial>
    <visual><geometry><mesh filename="{mesh_rel}"/></geometry></visual>
    {coll}
  </link>
</robot>
"""


def export_scene(out_dir: Path, objects: list, tree: dict, metrics: dict, options: dict, *,
                 fixed: set[str] = frozenset(), T_scene_input: np.ndarray | None = None, floor_z: float = 0.0,
                 density: float = 500.0) -> dict[str, Path]:
    """Write the folder described above; `objects` have .name, .mesh (local trimesh), .pose (4x4).

    Returns the artifact paths {"scene_json", "scene_glb", "meshes", "urdf"}.
    """
    out = Path(out_dir)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    (out / "urdf").mkdir(parents=True, exist_ok=True)
    glb = trimesh.Scene()
    entries = []
    used: set[str] = set()
    for ob in objects:
        base = safe_name(ob.name)
        fname, k = base, 1
        while fname in used:
            fname, k = f"{base}_{k}", k + 1
        used.add(fname)
        mesh_rel = f"meshes/{fname}.obj"
        ob.mesh.export(out / mesh_rel)
        coll = []
        for k, part in enumerate(getattr(ob, "parts", None) or []):
            (out / "collision").mkdir(exist_ok=True)
            coll.append(f"collision/{fname}_{k}.obj")
            trimesh.convex.convex_hull(part).export(out / coll[-1])
        (out / "urdf" / f"{fname}.urdf").write_text(
            urdf_text(fname, ob.mesh, f"../{mesh_rel}", density, [f"../{c}" for c in coll] or None))
        T = np.asarray(ob.pose, float)
        glb.add_geometry(ob.mesh, node_name=fname, geom_name=fname, transform=T)
        mass = float(density * (ob.mesh.volume if ob.mesh.is_volume else ob.mesh.convex_hull.volume))
        entries.append({"name": ob.name, "mesh": mesh_rel, "urdf": f"urdf/{fname}.urdf", "collision": coll,
                        "position": [float(v) for v in T[:3, 3]],
                        "quaternion_wxyz": [float(v) for v in rotations.matrix_to_quat(T[:3, :3])],
                        "fixed": ob.name in fixed, "mass": mass})
    glb.export(out / "scene.glb")
    doc = {"format": FORMAT,
           "frame": {"up": "+z", "floor_z": floor_z,
                     "T_scene_input": (np.eye(4) if T_scene_input is None else np.asarray(T_scene_input)).tolist()},
           "objects": entries, "tree": tree, "metrics": _jsonable(metrics), "options": _jsonable(options)}
    (out / "scene.json").write_text(json.dumps(doc, indent=1))
    return {"scene_json": out / "scene.json", "scene_glb": out / "scene.glb", "meshes": out / "meshes", "urdf": out / "urdf"}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def read_scene(scene_json_path: Path) -> dict:
    doc = json.loads(Path(scene_json_path).read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{scene_json_path}: format {doc.get('format')!r}, expected {FORMAT!r}")
    return doc


def load_scene_in_sapien(scene_json_path, scene, *, ground: bool = True, params=None) -> dict:
    """Add the exported objects (and a ground plane at floor_z) to a SAPIEN scene; {name: entity}."""
    from resem3d.reconstruction.physics import BodySpec, PhysicsParams, add_body, add_ground

    params = params or PhysicsParams()
    path = Path(scene_json_path)
    doc = read_scene(path)
    if ground:
        add_ground(scene, float(doc["frame"].get("floor_z", 0.0)), params)
    out = {}
    for ob in doc["objects"]:
        mesh = trimesh.load(path.parent / ob["mesh"], force="mesh", process=False)
        hull = np.asarray(mesh.convex_hull.vertices)
        parts = [np.asarray(trimesh.load(path.parent / c, force="mesh").vertices) for c in ob.get("collision", [])]
        T = np.eye(4)
        T[:3, :3] = rotations.quat_to_matrix(ob["quaternion_wxyz"])
        T[:3, 3] = ob["position"]
        ent, _ = add_body(scene, BodySpec(ob["name"], hull, not ob["fixed"], parts or None), T, params)
        out[ob["name"]] = ent
    return out
