"""The launcher's configuration checks (misspelt RESEM3D_* variables, bad TOML: exit 2)
and its stop: the arm is held still before the simulator stops (real processes)."""

import io
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from resem3d import config as cfg
from resem3d import launcher
from resem3d.bus import Bus, BusConfig
from resem3d.proto import keys, sensors_pb2
from resem3d.services import ServiceSpec, by_name

HERE = Path(__file__).parent
SIM_TESTS = HERE.parent / "simulator"


def test_a_misspelt_variable_names_the_nearest_valid_one():
    with pytest.raises(cfg.ConfigError, match="RESEM3D_BUS_CONECT is not a known setting; did you mean "
                                              "RESEM3D_BUS_CONNECT"):
        cfg.load(BusConfig, "bus", toml={}, env={"RESEM3D_BUS_CONECT": "tcp/127.0.0.1:1"})
    with pytest.raises(cfg.ConfigError, match="did you mean RESEM3D_CONTROLLER_RATE_HZ"):
        cfg.check_environment({"RESEM3D_CONTROLER_RATE_HZ": "3"})
    with pytest.raises(cfg.ConfigError, match="did you mean RESEM3D_RECORDING_ID"):
        cfg.check_environment({"RESEM3D_RECORDNG_ID": "x"})
    cfg.check_environment({"RESEM3D_CONTROLLER_RATE_HZ": "3", "RESEM3D_RERUN": "0", "HOME": "/"})
    cfg.load(BusConfig, "bus", toml={}, env={"RESEM3D_BUS_MODE": "client"})


def test_up_exits_2_on_bad_toml_and_misspelt_variables(monkeypatch, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\nmode = 1\n")
    monkeypatch.setenv("RESEM3D_CONFIG", str(bad))
    assert launcher.up(out=io.StringIO()) == 2
    assert "is not valid TOML" in capsys.readouterr().err
    monkeypatch.delenv("RESEM3D_CONFIG")
    monkeypatch.setenv("RESEM3D_SIMULATR_SEED", "3")
    assert launcher.up(out=io.StringIO()) == 2
    assert "did you mean RESEM3D_SIMULATOR_SEED" in capsys.readouterr().err


def test_stop_holds_the_arm_still_before_the_simulator_stops(monkeypatch, tmp_path, endpoint):
    pytest.importorskip("sapien")
    monkeypatch.setenv("PYTHONPATH", f"{SIM_TESTS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    monkeypatch.setenv("RESEM3D_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("RESEM3D_RECORDING_ID", "test")
    monkeypatch.setenv("RESEM3D_RERUN", "0")
    monkeypatch.delenv("RESEM3D_CONFIG", raising=False)
    controller = ServiceSpec(name="controller", module="fake_controller", extra="", description="test driver")
    stack = launcher.Stack([by_name("simulator"), controller], router_endpoint=endpoint,
                           extra_env={"RESEM3D_SIMULATOR_RENDER": "false"})
    stack.start()
    states = []
    lock = threading.Lock()

    def on_state(m):
        with lock:
            states.append((m.header.sim_time, float(np.abs(np.asarray(m.velocity)).max())))

    try:
        assert stack.wait_ready(timeout_s=60) == [], stack.first_exited() and stack.first_exited().tail()
        with Bus(BusConfig(connect=[endpoint])) as bus:
            bus.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, on_state)
            end = time.monotonic() + 20
            while time.monotonic() < end and not (states and states[-1][1] > 0.5):
                time.sleep(0.02)
            assert states and states[-1][1] > 0.5, "the arm never moved"
            stack.stop()
            time.sleep(0.3)
    finally:
        stack.stop()
    sim = next(c for c in stack.children if c.name == "simulator")
    assert sim.exited == 0
    with lock:
        last_t, last_v = states[-1]
    assert last_v < 0.01, states[-10:]
    print(f"\nlast joint state before the simulator stopped: {last_v:.4f} rad/s at {last_t:.2f} s")


@pytest.mark.parametrize("command", [["status"], ["monitor", "--seconds", "0.1"],
                                     ["task", "run", "x", "--no-start", "--request-timeout", "0.5"]])
def test_every_command_exits_2_on_bad_toml(monkeypatch, tmp_path, capsys, command):
    from resem3d import cli

    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\n")
    monkeypatch.setenv("RESEM3D_CONFIG", str(bad))
    assert cli.main(command) == 2
    assert "is not valid TOML" in capsys.readouterr().err
