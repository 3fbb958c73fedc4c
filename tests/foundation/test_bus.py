"""The bus across processes and against bad input."""

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from resem3d import frames
from resem3d.bus import Bus, BusConfig
from resem3d.proto import common_pb2, health_pb2, sensors_pb2
from resem3d.testing import wait_for

HERE = Path(__file__).parent


def test_two_processes_exchange_frames_over_loopback(endpoint):
    received = []
    with Bus(BusConfig(connect=[], listen=[endpoint])) as bus:
        bus.subscribe("resem3d/bench/camera/transport/rgbd", sensors_pb2.RgbdFrame,
                      lambda m, b: received.append(frames.RgbdView.from_message(m, b)), blobs=frames.RGBD_BLOBS)
        proc = subprocess.run([sys.executable, "-m", "resem3d.bench.transport", "--role", "publisher",
                               "--mode", "typed", "--endpoint", endpoint, "--rate", "50", "--count", "25",
                               "--width", "64", "--height", "48"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert wait_for(lambda: len(received) == 25)
    seqs = [v.msg.header.seq for v in received]
    assert seqs == list(range(25))
    assert received[0].color.shape == (48, 64, 3) and received[0].depth_m.shape == (48, 64)


def test_bad_payloads_are_counted_and_the_subscriber_keeps_going(endpoint):
    good = []
    with Bus(BusConfig(connect=[], listen=[endpoint])) as sub_bus, \
            Bus(BusConfig(connect=[endpoint], listen=[])) as pub_bus:
        sub_bus.subscribe("t/header", common_pb2.Header, good.append)
        pub = pub_bus.publisher("t/header", common_pb2.Header)
        assert wait_for(lambda: pub.has_subscribers)
        raw = pub_bus.session.declare_publisher("t/header")
        raw.put(b"\xff\xff\xff", encoding=zenoh.Encoding.APPLICATION_PROTOBUF.with_schema("resem3d.Header"))
        raw.put(common_pb2.Header(seq=1).SerializeToString())  # no/other encoding: wrong type
        pub_bus.session.put("t/header", health_pb2.Health(service="x").SerializeToString(),
                            encoding=zenoh.Encoding.APPLICATION_PROTOBUF.with_schema("resem3d.Health"))
        pub.put(common_pb2.Header(seq=42))
        assert wait_for(lambda: len(good) == 1)
        assert wait_for(lambda: sub_bus.counters["decode_errors"] == 3)
    assert good[0].seq == 42


def test_callback_errors_do_not_stop_the_subscriber(endpoint):
    seen = []

    def callback(msg):
        seen.append(msg.seq)
        if msg.seq == 0:
            raise RuntimeError("boom")

    with Bus(BusConfig(connect=[], listen=[endpoint])) as a, Bus(BusConfig(connect=[endpoint], listen=[])) as b:
        a.subscribe("t/cb", common_pb2.Header, callback)
        pub = b.publisher("t/cb", common_pb2.Header)
        assert wait_for(lambda: pub.has_subscribers)
        pub.put(common_pb2.Header(seq=0))
        pub.put(common_pb2.Header(seq=1))
        assert wait_for(lambda: seen == [0, 1])
        assert a.counters["callback_errors"] == 1


def test_queryable_answers_and_survives_bad_requests(endpoint):
    def handler(req: common_pb2.Header) -> health_pb2.Ack:
        if req.frame_id == "fail":
            raise ValueError("frame_id 'fail' is not allowed")
        return health_pb2.Ack(ok=True)

    with Bus(BusConfig(connect=[], listen=[endpoint])) as server, \
            Bus(BusConfig(connect=[endpoint], listen=[])) as client:
        server.queryable("t/q", common_pb2.Header, health_pb2.Ack, handler,
                         on_error=lambda text: health_pb2.Ack(ok=False, error=text))
        assert wait_for(lambda: _answers(client, "t/q"))
        start = time.monotonic()
        failed = client.request("t/q", common_pb2.Header(frame_id="fail"), health_pb2.Ack)
        assert not failed.ok and "frame_id 'fail' is not allowed" in failed.error
        assert time.monotonic() - start < 2.0  # answered at once, not at the request's timeout
        bad = client.request("t/q", sensors_pb2.JointState(robot="x"), health_pb2.Ack)
        assert not bad.ok and "bad request" in bad.error and "resem3d.Header" in bad.error
        assert client.request("t/q", common_pb2.Header(), health_pb2.Ack).ok


def _answers(bus, key):
    try:
        return bus.request(key, common_pb2.Header(), health_pb2.Ack, timeout_s=0.5).ok
    except TimeoutError:
        return False


def test_request_without_a_queryable_times_out_clearly(endpoint):
    with Bus(BusConfig(connect=[], listen=[endpoint])) as bus:
        start = time.monotonic()
        try:
            bus.request("t/nobody", common_pb2.Header(), health_pb2.Ack, timeout_s=0.3)
        except TimeoutError as exc:
            assert "is the service running" in str(exc)
        else:
            raise AssertionError("expected a TimeoutError")
        assert time.monotonic() - start < 5


def test_liveliness(endpoint):
    with Bus(BusConfig(connect=[], listen=[endpoint])) as a, Bus(BusConfig(connect=[endpoint], listen=[])) as b:
        a.announce("resem3d/health/alpha")
        assert wait_for(lambda: b.alive("resem3d/health/*", timeout_s=0.3) == ["resem3d/health/alpha"])
