"""Per-link geometry for a physics engine, and export to mesh files + URDF.

Pure trimesh/numpy (no SAPIEN import), so it is testable anywhere.

Two ways to get an asset into SAPIEN 3:

1. In memory (no files): ``link_specs(asset)`` gives, per link (root first),
   the link-frame visual meshes with colours and the convex collision pieces
   with density and friction, plus mass, centre of mass and inertia. Build
   each convex piece with
   ``sapien.physx.PhysxCollisionShapeConvexMesh(vertices=piece.mesh.vertices,
   scale=[1, 1, 1], material=physx_material)`` (or, where ``piece.primitive``
   is set, a ``PhysxCollisionShapeBox(half_size, material)`` at
   ``piece.primitive_pose``), call ``set_density(piece.density)``; the visual
   as ``sapien.render.RenderShapeTriangleMesh(vertices, faces, normals, uvs,
   RenderMaterial(base_color=color))``. For articulated assets, use the
   articulation builder with ``joint.frame_quat_wxyz()``: pose_in_parent =
   Pose(joint.origin, q), pose_in_child = Pose([0, 0, 0], q).
2. Files: ``export_asset(asset)`` writes one OBJ per visual part and per
   convex piece and a URDF into a content-addressed cache folder and returns
   the URDF path; SAPIEN's ``URDFLoader`` loads it (each collision file is
   one convex hull, boxes are URDF boxes; ``loader.fix_root_link =
   asset.fixed_base``). For a physics-only scene drop the visual records, as
   for the robots.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import trimesh

from .model import Asset, JointSpec

RGBA = tuple[float, float, float, float]


CREASE_ANGLE = 0.6  # rad: edges sharper than this are shaded flat (rims, box edges)


@dataclass
class VisualSpec:
    part: str
    mesh: trimesh.Trimesh  # link frame
    color: RGBA
    material: str
    file: str | None = None  # set by export_asset (absolute path)

    def shaded(self, crease_angle: float = CREASE_ANGLE) -> trimesh.Trimesh:
        """The mesh with vertices split along sharp edges, so that vertex
        normals are smooth on curved surfaces and crisp at rims and edges."""
        return trimesh.graph.smooth_shade(self.mesh, angle=crease_angle, facet_minarea=None)

    def render_arrays(self, crease_angle: float = CREASE_ANGLE):
        """(vertices float32 (n,3), triangles uint32 (m,3), normals float32
        (n,3), uvs float32 (n,2) zeros) for
        ``sapien.render.RenderShapeTriangleMesh``."""
        m = self.shaded(crease_angle)
        v = np.asarray(m.vertices, np.float32)
        return (v, np.asarray(m.faces, np.uint32), np.asarray(m.vertex_normals, np.float32),
                np.zeros((len(v), 2), np.float32))


@dataclass
class CollisionSpec:
    part: str
    mesh: trimesh.Trimesh  # convex, link frame
    density: float
    friction: tuple[float, float]
    primitive: dict | None = None  # {"type": "box", "half_size": [..]} or None
    primitive_pose: np.ndarray | None = None  # 4x4 box pose in the link frame
    file: str | None = None


@dataclass
class LinkSpec:
    """One rigid link.

    name, parent (None for the root), joint (the JointSpec that moves it),
    origin (link frame origin in the asset frame at q = 0), visuals,
    collisions, mass (kg), com (3,) in the link frame, inertia (3, 3) about
    the centre of mass in link-frame axes.
    """

    name: str
    parent: str | None
    joint: JointSpec | None
    origin: np.ndarray
    visuals: list[VisualSpec] = field(default_factory=list)
    collisions: list[CollisionSpec] = field(default_factory=list)
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))


def _mass_properties(cols: list[CollisionSpec]):
    tot = 0.0
    acc = np.zeros(3)
    items = []
    for c in cols:
        m = c.mesh
        vol = abs(m.volume)
        mass = vol * c.density
        com = m.center_mass
        # trimesh's moment_inertia is about the centre of mass for unit density
        I = np.asarray(m.moment_inertia) * c.density
        if m.volume < 0:
            I = -I
        items.append((mass, com, I))
        tot += mass
        acc += mass * com
    if tot <= 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com = acc / tot
    inertia = np.zeros((3, 3))
    for mass, c, I in items:
        d = c - com
        inertia += I + mass * (d @ d * np.eye(3) - np.outer(d, d))
    return tot, com, inertia


def link_specs(asset: Asset) -> list[LinkSpec]:
    """Per-link, link-frame geometry and inertia, root first."""
    out = []
    for name in asset.links:
        o = asset.link_origin(name)
        j = asset.parent_joint(name)
        ls = LinkSpec(name=name, parent=j.parent if j else None, joint=j, origin=o)
        for p in asset.parts:
            if p.link != name:
                continue
            v = p.visual.copy()
            v.apply_translation(-o)
            ls.visuals.append(VisualSpec(p.name, v, tuple(p.color), p.material))
            for c in p.collision:
                m = c.copy()
                m.apply_translation(-o)
                prim = c.metadata.get("primitive")
                pose = None
                if prim:
                    pose = np.array(prim["transform"], float)
                    pose[:3, 3] -= o
                    prim = {"type": prim["type"], "half_size": list(prim["half_size"])}
                ls.collisions.append(CollisionSpec(p.name, m, p.density, tuple(p.friction), prim, pose))
        mass, ls.com, ls.inertia = _mass_properties(ls.collisions)
        ls.mass = float(mass)
        out.append(ls)
    return out


def _digest(asset: Asset) -> str:
    h = hashlib.sha1()
    h.update(f"{asset.name}|{asset.scale!r}|v3".encode())
    for p in asset.parts:
        h.update(f"{p.name}|{p.link}|{p.color}|{p.density}|{p.friction}".encode())
        for m in [p.visual, *p.collision]:
            h.update(np.ascontiguousarray(m.vertices, np.float64).tobytes())
            h.update(np.ascontiguousarray(m.faces, np.int64).tobytes())
    for j in asset.joints:
        h.update(f"{j.name}|{j.type}|{j.parent}|{j.child}|{j.axis.tolist()}|{j.origin.tolist()}|"
                 f"{j.limits}|{j.friction}|{j.damping}".encode())
    return h.hexdigest()[:12]


def default_cache_dir() -> Path:
    """``$RESEM3D_ASSET_CACHE`` or ``<tmp>/resem3d_assets``."""
    return Path(os.environ.get("RESEM3D_ASSET_CACHE", Path(tempfile.gettempdir()) / "resem3d_assets"))


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
    pitch = float(np.arcsin(-np.clip(R[2, 0], -1, 1)))
    if abs(np.cos(pitch)) > 1e-9:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    else:
        roll, yaw = float(np.arctan2(-R[1, 2], R[1, 1])), 0.0
    return roll, pitch, yaw


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def urdf_text(asset: Asset, links: list[LinkSpec], visuals: bool = True) -> str:
    """URDF of the asset; mesh filenames are taken from the specs' ``file``
    (relative to the URDF's folder). ``visuals=False`` leaves the visual
    elements out (a physics-only scene: SAPIEN's loader needs a render
    device as soon as a visual has a material)."""
    lines = [f'<?xml version="1.0"?>', f"<robot name={quoteattr(asset.name)}>"]
    for ls in links:
        lines.append(f"  <link name={quoteattr(ls.name)}>")
        if ls.mass > 0:
            I = ls.inertia
            lines += ["    <inertial>", f'      <origin xyz="{_f(ls.com)}" rpy="0 0 0"/>',
                      f'      <mass value="{ls.mass:.9g}"/>',
                      f'      <inertia ixx="{I[0,0]:.9g}" ixy="{I[0,1]:.9g}" ixz="{I[0,2]:.9g}" '
                      f'iyy="{I[1,1]:.9g}" iyz="{I[1,2]:.9g}" izz="{I[2,2]:.9g}"/>', "    </inertial>"]
        for v in ls.visuals if visuals else []:
            lines += [f"    <visual name={quoteattr(v.part)}>", '      <origin xyz="0 0 0" rpy="0 0 0"/>',
                      f"      <geometry><mesh filename={quoteattr(os.path.basename(v.file or ''))}/></geometry>",
                      f'      <material name={quoteattr(v.material)}><color rgba="{_f(v.color)}"/></material>',
                      "    </visual>"]
        for k, c in enumerate(ls.collisions):
            lines.append(f"    <collision name={quoteattr(f'{c.part}_{k}')}>")
            if c.primitive and c.primitive["type"] == "box":
                T = c.primitive_pose
                lines += [f'      <origin xyz="{_f(T[:3, 3])}" rpy="{_f(_rpy(T[:3, :3]))}"/>',
                          f'      <geometry><box size="{_f(2 * np.asarray(c.primitive["half_size"]))}"/></geometry>']
            else:
                lines += ['      <origin xyz="0 0 0" rpy="0 0 0"/>',
                          f"      <geometry><mesh filename={quoteattr(os.path.basename(c.file or ''))}/></geometry>"]
            lines.append("    </collision>")
        lines.append("  </link>")
    for ls in links:
        j = ls.joint
        if j is None:
            continue
        lines += [f"  <joint name={quoteattr(j.name)} type={quoteattr(j.type)}>",
                  f"    <parent link={quoteattr(j.parent)}/>", f"    <child link={quoteattr(j.child)}/>",
                  f'    <origin xyz="{_f(j.origin)}" rpy="0 0 0"/>', f'    <axis xyz="{_f(j.axis)}"/>']
        if j.type != "fixed":
            lines.append(f'    <limit lower="{j.limits[0]:.9g}" upper="{j.limits[1]:.9g}" effort="100" velocity="1"/>')
            lines.append(f'    <dynamics damping="{j.damping:.9g}" friction="{j.friction:.9g}"/>')
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


@dataclass
class ExportedAsset:
    """urdf: full URDF (visuals with colours); urdf_physics: the same without
    visuals (physics-only scenes); folder: where the files are; links: the
    link specs with ``file`` set."""

    urdf: Path
    urdf_physics: Path
    folder: Path
    links: list[LinkSpec]


def export_asset(asset: Asset, cache_dir: str | os.PathLike | None = None) -> ExportedAsset:
    """Write the asset's meshes (OBJ) and URDF into
    ``<cache_dir>/<name>_s<scale>_<content hash>/`` (reused when it already
    exists) and return the URDF path and the link specs with ``file`` set."""
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    folder = root / f"{asset.name}_s{asset.scale:g}_{_digest(asset)}"
    links = link_specs(asset)
    for ls in links:
        for v in ls.visuals:
            v.file = str(folder / f"{ls.name}__{v.part}.obj")
        for k, c in enumerate(ls.collisions):
            c.file = str(folder / f"{ls.name}__{c.part}__c{k}.obj")
    urdf = folder / f"{asset.name}.urdf"
    urdf_physics = folder / f"{asset.name}_physics.urdf"
    if not urdf.exists():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=root))
        for ls in links:
            for v in ls.visuals:
                v.shaded().export(tmp / Path(v.file).name, file_type="obj")
            for c in ls.collisions:
                c.mesh.export(tmp / Path(c.file).name, file_type="obj", include_normals=False)
        (tmp / urdf.name).write_text(urdf_text(asset, links))
        (tmp / urdf_physics.name).write_text(urdf_text(asset, links, visuals=False))
        try:
            tmp.rename(folder)
        except OSError:  # another process won the race: keep its folder
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()
    return ExportedAsset(urdf=urdf, urdf_physics=urdf_physics, folder=folder, links=links)
