"""Zenoh's own authentication and access control from the configuration: a router with
a users file refuses unknown and wrongly authenticated sessions, and with access control
only the controller may publish joint commands, only the simulator joint states and the
clock (resem3d.bus.ACCESS_RULES). All on loopback, in one process."""

import time

import pytest

from resem3d import config as cfg
from resem3d.bus import Bus, BusConfig, access_control, read_users
from resem3d.proto import common_pb2, control_pb2, keys, sensors_pb2


@pytest.fixture
def secrets(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("controller:c-secret\nsimulator:s-secret\nreasoner:r-secret\nrogue:x-secret\n")

    def password(name, text):
        p = tmp_path / f"{name}.pw"
        p.write_text(text + "\n")
        return str(p)

    return users, password


def client(endpoint, user, password_file):
    return Bus(BusConfig(mode="client", connect=[endpoint], listen=[], user=user, password_file=password_file))


def test_access_rules_cover_commands_states_and_clock():
    acl = access_control(["controller", "simulator", "rogue"])
    denied = {tuple(r["key_exprs"]): set() for r in acl["rules"]}
    by_id = {r["id"]: tuple(r["key_exprs"]) for r in acl["rules"]}
    for policy in acl["policies"]:
        for rule in policy["rules"]:
            denied[by_id[rule]] |= set(policy["subjects"])
    assert denied[("resem3d/*/cmd/joint_velocity",)] == {"user_simulator", "user_rogue"}
    assert denied[("resem3d/*/joint_state",)] == {"user_controller", "user_rogue"}
    assert denied[("resem3d/sim/clock",)] == {"user_controller", "user_rogue"}
    with pytest.raises(cfg.ConfigError, match="access_control"):
        BusConfig(access_control=True)


def test_a_rogue_client_is_refused(secrets, endpoint):
    users, password = secrets
    assert read_users(str(users)) == ["controller", "simulator", "reasoner", "rogue"]
    router = Bus(BusConfig(mode="router", connect=[], listen=[endpoint], users_file=str(users),
                           access_control=True))
    sessions = []
    try:
        sim = client(endpoint, "simulator", password("sim", "s-secret"))
        reasoner = client(endpoint, "reasoner", password("rea", "r-secret"))
        ctl = client(endpoint, "controller", password("ctl", "c-secret"))
        rogue = client(endpoint, "rogue", password("rogue", "x-secret"))
        sessions += [sim, reasoner, ctl, rogue]
        commands, states, clock = [], [], []
        sim.subscribe(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand, commands.append)
        reasoner.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, states.append)
        reasoner.subscribe(keys.SIM_CLOCK, common_pb2.Header, clock.append)
        time.sleep(0.5)
        ctl.put(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand(robot="controller"))
        sim.put(keys.joint_state("panda"), sensors_pb2.JointState(robot="simulator"))
        sim.put(keys.SIM_CLOCK, common_pb2.Header(sim_time=1.0))
        for _ in range(20):   # the rogue: a stream of commands, forged states and a forged clock
            rogue.put(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand(robot="rogue"))
            rogue.put(keys.joint_state("panda"), sensors_pb2.JointState(robot="rogue"))
            rogue.put(keys.SIM_CLOCK, common_pb2.Header(sim_time=float("inf")))
            ctl.put(keys.joint_state("panda"), sensors_pb2.JointState(robot="controller"))
        time.sleep(0.5)
        assert [c.robot for c in commands] == ["controller"]
        assert [s.robot for s in states] == ["simulator"]
        assert [c.sim_time for c in clock] == [1.0]
        # a wrong password, and no credentials at all, do not even connect
        for user, pw in (("rogue", password("wrong", "guess")), ("", "")):
            with pytest.raises(Exception):
                sessions.append(Bus(BusConfig(mode="client", connect=[endpoint], listen=[], user=user,
                                              password_file=pw)))
    finally:
        for s in sessions:
            s.close()
        router.close()
