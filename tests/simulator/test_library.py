"""Assets of resem3d.simulator.assets built in a SAPIEN scene through library.from_asset."""

import numpy as np
import pytest

pytest.importorskip("sapien")
assets = pytest.importorskip("resem3d.simulator.assets")

from resem3d.simulator.library import from_asset  # noqa: E402
from resem3d.simulator.objects import build_object  # noqa: E402


def test_every_asset_builds_settles_and_keeps_its_regions():
    import sapien

    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(1 / 240)
    ground = scene.create_actor_builder()
    ground.add_box_collision(sapien.Pose([0, 0, -0.05]), half_size=[5, 5, 0.05])
    ground.set_physx_body_type("static")
    ground.build(name="ground")
    built = {}
    for i, name in enumerate(assets.list_assets()):
        spec = from_asset(name)
        obj = build_object(scene, spec, visuals=False)
        obj.set_pose(sapien.Pose([0.4 * (i % 4), 0.4 * (i // 4), 0.01]))
        built[name] = (spec, obj)
    for _ in range(240):
        scene.step()
    for name, (spec, obj) in built.items():
        assert spec.regions, name
        p = np.asarray(obj.pose.p)
        assert np.all(np.isfinite(p)) and -0.05 < p[2] < 0.5, (name, p)   # did not fall through or fly off
        for r in spec.regions:
            c, _, h = obj.region_world(r.name)
            assert np.linalg.norm(c[:2] - p[:2]) < 0.5, (name, r.name)
    # a region of the mug lies where the asset says, relative to the mug
    spec, mug = built["mug"]
    handle = next(r for r in assets.get_asset("mug").regions if r.name == "mug_handle")
    c, _, _ = mug.region_world("mug_handle")
    R = np.asarray(mug.pose.to_transformation_matrix())[:3, :3]
    np.testing.assert_allclose(R.T @ (c - np.asarray(mug.pose.p)), handle.center, atol=1e-6)
