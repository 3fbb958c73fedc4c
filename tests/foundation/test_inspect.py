"""A stack you can inspect (issue #15): `status` and `monitor` join a given router with --connect,
`monitor` shows the rate of every key, and the viewer link opens on the live stream."""

import threading
import time
from urllib.parse import parse_qs, urlparse

from resem3d import cli, launcher
from resem3d.bus import Bus, BusConfig
from resem3d.proto import common_pb2, constraints_pb2, control_pb2, health_pb2, keys, sensors_pb2, tasks_pb2


def test_status_and_monitor_connect_to_a_given_router(endpoint, capsys):
    stop = threading.Event()
    with Bus(BusConfig(mode="router", connect=[], listen=[endpoint])) as bus:
        bus.queryable(keys.health("fake"), common_pb2.Header, health_pb2.Health,
                      lambda _r: health_pb2.Health(service="fake", state="running", pid=1234,
                                                   started_wall_ns=time.time_ns(), counters={"frames_out": 3}))
        bus.announce(keys.health("fake"))
        pubs = [(bus.publisher(keys.joint_state("panda"), sensors_pb2.JointState), sensors_pb2.JointState(), 50),
                (bus.publisher(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand),
                 control_pb2.JointVelocityCommand(), 20),
                (bus.publisher(keys.constraints("panda", "t1"), constraints_pb2.ConstraintSet),
                 constraints_pb2.ConstraintSet(), 10),
                (bus.publisher(keys.task_status("panda"), tasks_pb2.TaskStatus), tasks_pb2.TaskStatus(), 2)]

        def publish():
            t0 = time.monotonic()
            sent = [0] * len(pubs)
            while not stop.is_set():
                now = time.monotonic() - t0
                for i, (pub, msg, hz) in enumerate(pubs):
                    if sent[i] < now * hz:
                        pub.put(msg)
                        sent[i] += 1
                time.sleep(0.005)

        thread = threading.Thread(target=publish, daemon=True)
        thread.start()
        try:
            assert cli.main(["status", "--connect", endpoint]) == 0
            out = capsys.readouterr().out
            assert "fake" in out and "1234" in out and "frames_out=3" in out
            assert cli.main(["monitor", "--connect", endpoint, "--seconds", "2"]) == 0
            out = capsys.readouterr().out
        finally:
            stop.set()
            thread.join(2)
    rates = {}
    for line in out.splitlines():
        parts = line.split()
        if parts and parts[-3].isdigit():
            rates[" ".join(parts[:-4])] = float(parts[-2])
    assert set(rates) >= {"states", "commands", "constraints", "task statuses"}, out
    assert 35 <= rates["states"] <= 60 and 12 <= rates["commands"] <= 25 and 5 <= rates["constraints"] <= 14
    # no frames came: --min-frames says so
    with Bus(BusConfig(mode="router", connect=[], listen=[endpoint])):
        assert cli.main(["monitor", "--connect", endpoint, "--seconds", "0.3", "--min-frames", "1"]) == 1


def test_the_viewer_link_opens_on_the_stream():
    stack = launcher.Stack([], viewer=True, grpc_port=9999, web_port=9998)
    link = urlparse(stack.viewer_link)
    assert (link.hostname, link.port) == ("127.0.0.1", 9998)
    assert parse_qs(link.query)["url"] == ["rerun+http://127.0.0.1:9999/proxy"]
    assert stack.env()["RESEM3D_RERUN_URL"] == "rerun+http://127.0.0.1:9999/proxy"
