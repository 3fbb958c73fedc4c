"""`resem3d task run --robot`: the stack it starts runs that robot in every service, or it fails at once."""

import pytest

from resem3d.reasoner import cli_task


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    # setenv first, so that monkeypatch restores the variables' absence after the test: the code
    # under test sets them in os.environ (they leaked into the later demo test, which ran the UR5e)
    for svc in cli_task.SERVICES_WITH_A_ROBOT:
        monkeypatch.setenv(f"RESEM3D_{svc.upper()}_ROBOT", "unset")
        monkeypatch.delenv(f"RESEM3D_{svc.upper()}_ROBOT")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[simulator]\nrobot = "panda"\n')
    monkeypatch.setenv("RESEM3D_CONFIG", str(cfg))
    return monkeypatch


def test_the_robot_goes_to_every_service(clean_env):
    import os

    assert cli_task._select_robot("ur5e") == "ur5e"
    assert {os.environ[f"RESEM3D_{s.upper()}_ROBOT"] for s in cli_task.SERVICES_WITH_A_ROBOT} == {"ur5e"}


def test_without_the_flag_the_configuration_names_the_robot(clean_env):
    assert cli_task._select_robot(None) == "panda"
    for svc in cli_task.SERVICES_WITH_A_ROBOT:
        clean_env.delenv(f"RESEM3D_{svc.upper()}_ROBOT")
    clean_env.setenv("RESEM3D_SIMULATOR_ROBOT", "ur5e")
    assert cli_task._select_robot(None) == "ur5e"          # the environment over the file


def test_two_robots_are_refused_at_once(clean_env):
    clean_env.setenv("RESEM3D_CONTROLLER_ROBOT", "panda")
    with pytest.raises(RuntimeError, match="two robots"):
        cli_task._select_robot("ur5e")
    with pytest.raises(RuntimeError, match="not valid"):
        cli_task._select_robot("kuka")


def test_the_variables_do_not_outlive_a_test():
    import os

    assert not [k for k in os.environ if k.startswith("RESEM3D_") and k.endswith("_ROBOT")]
