"""Liquid particles and the URDF / per-link export (plus a SAPIEN check when installed)."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from resem3d.simulator.assets import (export_asset, fill_particles, get_asset, link_specs, list_assets,
                                      particle_mass)


@pytest.mark.parametrize("name", ["beaker", "erlenmeyer_flask", "mug"])
def test_fill_particles_inside_and_apart(name):
    cav = get_asset(name).cavity()
    r = 0.004
    P = fill_particles(cav, 80, radius=r)
    assert P.shape == (80, 3)
    assert cav.contains(P, margin=r).all()
    d = np.linalg.norm(P[:, None] - P[None], axis=-1) + np.eye(len(P))
    assert d.min() >= 2 * r - 1e-12
    np.testing.assert_array_equal(P, fill_particles(cav, 80, radius=r))
    # filled from the bottom
    assert P[:, 2].min() == pytest.approx(cav.bottom_z + r + 0.0005)


def test_fill_particles_limits():
    cav = get_asset("test_tube").cavity()
    with pytest.raises(ValueError):
        fill_particles(cav, 10_000, radius=0.004)
    with pytest.raises(ValueError):
        fill_particles(cav, 0)
    assert particle_mass(0.004) == pytest.approx(4 / 3 * np.pi * 0.004**3 * 1000)


@pytest.mark.parametrize("scale", [1.0, 1.5])
@pytest.mark.parametrize("name", list_assets())
def test_link_specs_mass_and_inertia(name, scale):
    a = get_asset(name, scale)
    links = link_specs(a)
    assert [ls.name for ls in links] == a.links
    assert sum(ls.mass for ls in links) == pytest.approx(a.mass, rel=1e-9)
    for ls in links:
        assert ls.mass > 0
        assert np.all(np.linalg.eigvalsh(ls.inertia) > 0)
        np.testing.assert_allclose(ls.inertia, ls.inertia.T, atol=1e-15)
        for c in ls.collisions:
            if c.primitive:
                hs = np.array(c.primitive["half_size"])
                local = (c.mesh.vertices - c.primitive_pose[:3, 3]) @ c.primitive_pose[:3, :3]
                np.testing.assert_allclose(np.abs(local).max(axis=0), hs, atol=1e-12)


def test_link_frames_of_articulated_assets():
    cab = get_asset("cabinet")
    links = {ls.name: ls for ls in link_specs(cab)}
    o = cab.link_origin("drawer")
    np.testing.assert_allclose(links["drawer"].origin, o)
    handle = next(v for v in links["drawer"].visuals if v.part == "drawer_handle")
    np.testing.assert_allclose(handle.mesh.bounds, cab.part("drawer_handle").visual.bounds - o)
    assert links["drawer"].joint.name == "drawer_joint" and links["drawer"].parent == "base"


def test_export_writes_urdf_and_meshes(tmp_path):
    for name in ("cabinet", "toaster", "mug", "test_tube_rack"):
        a = get_asset(name)
        ex = export_asset(a, tmp_path)
        assert ex.urdf.exists() and ex.urdf_physics.exists()
        root = ET.parse(ex.urdf).getroot()
        assert root.tag == "robot" and root.get("name") == name
        assert [l.get("name") for l in root.findall("link")] == a.links
        joints = root.findall("joint")
        assert len(joints) == len(a.joints)
        for j, spec in zip(joints, a.joints):
            lim = j.find("limit")
            assert float(lim.get("upper")) == pytest.approx(spec.limits[1])
        n_col = sum(len(ls.collisions) for ls in ex.links)
        assert len(root.findall("link/collision")) == n_col
        assert len(ET.parse(ex.urdf_physics).getroot().findall("link/visual")) == 0
        for mesh in root.iter("mesh"):
            assert (ex.folder / mesh.get("filename")).exists()
        # the files are reused on a second export
        mtime = ex.urdf.stat().st_mtime_ns
        ex2 = export_asset(get_asset(name), tmp_path)
        assert ex2.folder == ex.folder and ex2.urdf.stat().st_mtime_ns == mtime
    # a different scale gives a different folder
    assert export_asset(get_asset("mug", 1.5), tmp_path).folder != export_asset(get_asset("mug"), tmp_path).folder


def test_exported_collision_obj_roundtrip(tmp_path):
    import trimesh

    ex = export_asset(get_asset("beaker"), tmp_path)
    c = ex.links[0].collisions[3]
    m = trimesh.load(c.file, force="mesh")
    assert m.is_convex
    np.testing.assert_allclose(m.bounds, c.mesh.bounds, atol=1e-7)


def test_in_sapien_physics(tmp_path):
    """Liquid stays in the beaker, the mug stands, the drawer and the lever move."""
    sapien = pytest.importorskip("sapien")
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(1 / 240)
    scene.add_ground(0, render=False)
    mat = sapien.physx.PhysxMaterial(0.8, 0.6, 0.0)

    def build(asset, p):
        ls = link_specs(asset)[0]
        comp = sapien.physx.PhysxRigidDynamicComponent()
        for c in ls.collisions:
            s = sapien.physx.PhysxCollisionShapeConvexMesh(
                vertices=np.asarray(c.mesh.vertices, np.float32), scale=[1, 1, 1], material=mat)
            s.set_density(c.density)
            comp.attach(s)
        e = sapien.Entity()
        e.add_component(comp)
        e.pose = sapien.Pose(p)
        scene.add_entity(e)
        return e

    beaker = get_asset("beaker")
    build(beaker, [0, 0, 0])
    mug = build(get_asset("mug"), [0.3, 0, 0])
    drops = []
    liquid = sapien.physx.PhysxMaterial(0.05, 0.05, 0.0)
    for p in fill_particles(beaker.cavity(), 60, radius=0.004):
        comp = sapien.physx.PhysxRigidDynamicComponent()
        s = sapien.physx.PhysxCollisionShapeSphere(radius=0.004, material=liquid)
        s.set_density(1000)
        comp.attach(s)
        e = sapien.Entity()
        e.add_component(comp)
        e.pose = sapien.Pose(p)
        scene.add_entity(e)
        drops.append(e)
    arts = []
    for k, (name, joint) in enumerate([("cabinet", "drawer_joint"), ("toaster", "lever_joint")]):
        a = get_asset(name)
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        art = loader.load(str(export_asset(a, tmp_path).urdf_physics))
        art.set_root_pose(sapien.Pose([0, 1 + k, 0]))
        j = art.active_joints[0]
        j.set_drive_property(1000, 100)
        j.set_drive_target(a.joint(joint).limits[1])
        arts.append((art, a.joint(joint)))
    for _ in range(360):
        scene.step()
    P = np.array([d.pose.p for d in drops])
    assert beaker.cavity().contains(P, margin=-0.0005).all()
    assert np.linalg.norm(mug.pose.p - [0.3, 0, 0]) < 1e-3 and mug.pose.q[0] > 0.999
    for art, spec in arts:
        assert art.qpos[0] >= spec.limits[0] + 0.8 * spec.travel


def test_render_arrays_keep_the_shape():
    for name in ("mug", "cabinet", "vase"):
        for ls in link_specs(get_asset(name)):
            for v in ls.visuals:
                verts, tris, normals, uvs = v.render_arrays()
                assert verts.dtype == np.float32 and tris.dtype == np.uint32 and uvs.shape == (len(verts), 2)
                np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-5)
                np.testing.assert_allclose(verts.min(0), v.mesh.bounds[0], atol=1e-6)
                assert len(tris) == len(v.mesh.faces)
                # at a box edge the normals are the faces' (flat), not averaged
                if name == "cabinet" and v.part == "body":
                    corner = np.all(np.isclose(verts, v.mesh.bounds[1], atol=1e-6), axis=1)
                    assert corner.sum() >= 3  # one copy of the corner per face direction


def test_revolute_joint_export_in_sapien(tmp_path):
    """A hinged door: the URDF joint origin is the hinge, link geometry is
    expressed about it, and q = pi/2 swings the door about +z."""
    sapien = pytest.importorskip("sapien")
    from resem3d.simulator.assets import Asset, JointSpec, Part
    from resem3d.simulator.assets import geometry as g

    frame = g.box_between([-0.1, -0.1, 0], [0.1, 0.1, 0.02])
    door = g.box_between([0.1, 0.0, 0.03], [0.2, 0.01, 0.1])
    hinge = np.array([0.1, 0.0, 0.0])
    a = Asset("hinged", [Part("frame", frame.copy(), [frame], (1, 1, 1, 1), 500.0),
                         Part("door", door.copy(), [door], (1, 0, 0, 1), 500.0, link="door")],
              joints=[JointSpec("hinge", "revolute", "base", "door", (0, 0, 1), hinge, (0.0, np.pi))])
    ls = {l.name: l for l in link_specs(a)}
    np.testing.assert_allclose(ls["door"].collisions[0].mesh.bounds[0], [0.0, 0.0, 0.03], atol=1e-12)
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    art = loader.load(str(export_asset(a, tmp_path).urdf_physics))
    art.set_qpos(np.array([np.pi / 2]))
    door_link = next(l for l in art.links if l.name == "door")
    pose = door_link.entity_pose
    np.testing.assert_allclose(pose.p, hinge, atol=1e-6)
    R = pose.to_transformation_matrix()[:3, :3]
    far = R @ np.array([0.1, 0.0, 0.0]) + pose.p  # the door's free edge
    np.testing.assert_allclose(far, [0.1, 0.1, 0.0], atol=1e-6)
