"""One side of the access-control test across network namespaces (tests only).

    acl_node.py router ENDPOINT USERS_FILE SIM_PASSWORD_FILE SECONDS
        a router with access control on ENDPOINT, and a simulator-user session that prints
        "got <robot>" for every joint command it receives
    acl_node.py clients ENDPOINT DIR
        the controller (DIR/controller.pw) and a rogue (DIR/rogue.pw) each publish commands;
        a session with a wrong password prints "refused" or "connected"
"""

import sys
import time

from resem3d.bus import Bus, BusConfig
from resem3d.proto import control_pb2, keys


def router(endpoint, users, sim_pw, seconds):
    r = Bus(BusConfig(mode="router", connect=[], listen=[endpoint], users_file=users, access_control=True))
    sim = Bus(BusConfig(mode="client", connect=[endpoint], listen=[], user="simulator", password_file=sim_pw))
    sim.subscribe(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand,
                  lambda m: print(f"got {m.robot}", flush=True))
    print("ready", flush=True)
    time.sleep(float(seconds))
    sim.close()
    r.close()


def clients(endpoint, folder):
    def login(user, pw):
        return Bus(BusConfig(mode="client", connect=[endpoint], listen=[], user=user, password_file=f"{folder}/{pw}"))

    try:
        login("rogue", "wrong.pw").close()
        print("connected", flush=True)
    except Exception:
        print("refused", flush=True)
    ctl, rogue = login("controller", "controller.pw"), login("rogue", "rogue.pw")
    time.sleep(0.5)
    for _ in range(10):
        rogue.put(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand(robot="rogue"))
        ctl.put(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand(robot="controller"))
        time.sleep(0.02)
    time.sleep(0.5)
    ctl.close()
    rogue.close()
    print("done", flush=True)


if __name__ == "__main__":
    {"router": router, "clients": clients}[sys.argv[1]](*sys.argv[2:])
