"""A stand-in controller process (tests only): announces resem3d/health/controller like
a service and answers every joint state with a fixed joint velocity, stamped, with
a deadline and a lease as the real controller sends them, and renews the newest command's
lease every 5 ms from a thread of its own, as the real one does (`CommandLease`; this one renews
until it dies, with no stop at the deadline).
Prints "ready" after its first command."""

import sys
import threading
import time

import numpy as np

from resem3d.bus import Bus, BusConfig
from resem3d.proto import common_pb2, control_pb2, keys, sensors_pb2

VELOCITY = [0.8, -0.6, 0.6, 0.7, -0.8, 0.8, 1.2]
LEASE_S = 0.03
RENEW_S = 0.005


def main(endpoint: str, deadline_s: float = 0.12) -> None:
    bus = Bus(BusConfig(connect=[endpoint]))
    pub = bus.publisher(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand)
    lock = threading.Lock()
    last = [None]
    sent = [0]

    def on_state(m: sensors_pb2.JointState) -> None:
        # alternate the direction every second of simulated time: the arm keeps moving in its limits
        sign = 1.0 if int(m.header.sim_time) % 2 == 0 else -1.0
        msg = control_pb2.JointVelocityCommand(
            header=common_pb2.Header(sim_time=m.header.sim_time, wall_time_ns=time.time_ns()), robot="panda",
            velocity=list(sign * np.asarray(VELOCITY)), deadline_sim_time=m.header.sim_time + deadline_s,
            tick=m.header.seq, lease_s=LEASE_S)
        with lock:
            pub.put(msg)
            last[0] = msg
        sent[0] += 1
        if sent[0] == 1:
            print("ready", flush=True)

    def renew() -> None:
        while True:
            time.sleep(RENEW_S)
            with lock:
                if last[0] is not None:
                    pub.put(last[0])

    bus.subscribe(keys.joint_state("panda"), sensors_pb2.JointState, on_state)
    bus.announce(keys.health("controller"))
    threading.Thread(target=renew, daemon=True).start()
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    import os

    main(sys.argv[1] if len(sys.argv) > 1 else os.environ["RESEM3D_BUS_CONNECT"])
