import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from resem3d.robots import get_robot
from resem3d.robots import _ur5e_urdf


def test_panda_spec_from_example_robot_data():
    s = get_robot("panda")
    assert s.urdf_path.is_file() and s.srdf_path.is_file()
    assert s.dof == 7 and s.tool_frame == "panda_hand_tcp"
    np.testing.assert_allclose(s.home_q, [0, -0.785398, 0, -2.35619, 0, 1.5707, 0.785398])
    assert (s.lower < s.home_q).all() and (s.home_q < s.upper).all()
    np.testing.assert_allclose(s.velocity_limit, [2.175] * 4 + [2.61] * 3)
    assert (s.package_dirs[0] / "example-robot-data" / "robots" / "panda_description" / "meshes").is_dir()


def test_ur5e_urdf_is_generated_file():
    assert _ur5e_urdf.main(["--check"]) == 0


def test_ur5e_kinematics_match_published_dh():
    s = get_robot("ur5e")
    model = pin.buildModelFromUrdf(str(s.urdf_path))
    data = model.createData()
    assert model.nq == 8  # 6 arm + 2 finger joints
    rng = np.random.default_rng(0)
    fid = model.getFrameId("tool0")
    for _ in range(20):
        q = np.zeros(model.nq)
        q[:6] = rng.uniform(-np.pi, np.pi, 6)
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(data.oMf[fid].homogeneous, _ur5e_urdf.dh_forward(q[:6]), atol=1e-9)
    # published masses, and the home pose points the tool down
    links = {l.get("name"): float(l.find("inertial/mass").get("value"))
             for l in ET.parse(s.urdf_path).getroot().iter("link")}
    np.testing.assert_allclose([links[n] for n in _ur5e_urdf.LINKS], _ur5e_urdf.MASSES)
    q = np.zeros(model.nq)
    q[:6] = s.home_q
    pin.framesForwardKinematics(model, data, q)
    tcp = data.oMf[model.getFrameId(s.tool_frame)]
    assert tcp.rotation[2, 2] == pytest.approx(-1.0, abs=1e-4)
    assert tcp.translation[2] > 0.2


def test_unknown_robot():
    with pytest.raises(ValueError, match="unknown robot"):
        get_robot("kuka")
