"""The runtime and the local launcher: start, announce, stop cleanly, notice failures."""

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from resem3d import launcher
from resem3d.bus import Bus, BusConfig
from resem3d.proto import common_pb2, health_pb2, keys
from resem3d.services import ServiceSpec

HERE = Path(__file__).parent
FRAME_SOURCE = ServiceSpec(name="frame_source", module="frame_source", extra="", description="test frames")
CRASHING = ServiceSpec(name="crashing", module="crashing_service", extra="", description="fails")


@pytest.fixture
def test_env(monkeypatch, tmp_path):
    monkeypatch.setenv("PYTHONPATH", f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    monkeypatch.setenv("RESEM3D_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("RESEM3D_RECORDING_ID", "test")


def pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_stack_starts_announces_and_stops_cleanly(test_env, endpoint):
    stack = launcher.Stack([FRAME_SOURCE], router_endpoint=endpoint)
    stack.start()
    try:
        assert stack.wait_ready(timeout_s=30) == []
        with Bus(BusConfig(connect=[endpoint])) as bus:
            for _ in range(5):
                assert bus.alive(keys.HEALTH_ALL) == [keys.health("frame_source"), keys.health("router")]
            health = bus.request(keys.health("frame_source"), common_pb2.Header(), health_pb2.Health)
            assert health.state == "running" and health.service == "frame_source"
        pids = [c.process.pid for c in stack.children]
    finally:
        start = time.monotonic()
        stack.stop()
    assert time.monotonic() - start < launcher.STOP_GRACE_S + 1
    assert [c.exited for c in stack.children] == [0, 0]  # clean exits, not kills
    assert not any(pid_alive(p) for p in pids)
    log = (stack.run_dir / "logs" / "frame_source.log").read_text()
    assert '"msg": "received SIGTERM, stopping"' in log and '"msg": "stopped"' in log


def test_up_reports_a_failing_service_and_stops_the_rest(test_env, endpoint, monkeypatch, capsys):
    monkeypatch.setattr(launcher, "SERVICES", [FRAME_SOURCE, CRASHING])
    monkeypatch.setenv("RESEM3D_CRASHING_AFTER_S", "4")  # after start-up, even on a loaded machine
    status = launcher.up(duration_s=60, router_endpoint=endpoint, out=io.StringIO())
    err = capsys.readouterr().err
    assert status == 1
    assert "crashing exited with status 1" in err and "deliberate failure" in err


def test_up_runs_for_a_duration_and_exits_zero(test_env, endpoint, monkeypatch):
    monkeypatch.setattr(launcher, "SERVICES", [FRAME_SOURCE])
    out = io.StringIO()
    assert launcher.up(duration_s=1.0, router_endpoint=endpoint, out=out) == 0
    assert "all services are up" in out.getvalue() and "stopped" in out.getvalue()


def test_unknown_service_is_refused():
    assert launcher.up(["nonsense"], out=io.StringIO()) == 2


def test_service_exits_on_sigterm_within_two_seconds(test_env, endpoint):
    env = dict(os.environ, RESEM3D_BUS_CONNECT=endpoint, RESEM3D_BUS_LISTEN="tcp/127.0.0.1:0")
    proc = subprocess.Popen([sys.executable, "-m", "frame_source"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60  # start-up takes longer on a loaded machine: wait until it runs
        for line in proc.stdout:
            if b'"msg": "running"' in line or time.monotonic() > deadline:
                break
        assert proc.poll() is None
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - start < 2.0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_bad_configuration_exits_2_with_a_clear_message(test_env):
    proc = subprocess.run([sys.executable, "-m", "frame_source", "--set", "rate_hz=-3"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "[frame_source] rate_hz = -3.0 is not valid: expected a positive rate" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "frame_source", "--set", "speed=3"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown setting(s) ['speed']" in proc.stderr


def test_the_router_port_taken_is_a_clear_error(test_env, endpoint):
    with Bus(BusConfig(mode="router", connect=[], listen=[endpoint])):
        proc = subprocess.run([sys.executable, "-m", "resem3d.router", "--set", f"listen={endpoint}"],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3 and "cannot open the Zenoh session" in proc.stderr


def test_ready_timeout_from_the_environment(monkeypatch):
    from resem3d import config as cfg
    from resem3d.launcher import READY_TIMEOUT_S, ready_timeout_s, up

    monkeypatch.delenv("RESEM3D_READY_TIMEOUT_S", raising=False)
    assert ready_timeout_s() == READY_TIMEOUT_S
    monkeypatch.setenv("RESEM3D_READY_TIMEOUT_S", "300")
    assert ready_timeout_s() == 300.0
    cfg.check_environment(sections=cfg.SECTIONS)        # a known variable, not a misspelling
    for bad in ("-1", "nan", "soon"):
        monkeypatch.setenv("RESEM3D_READY_TIMEOUT_S", bad)
        with pytest.raises(cfg.ConfigError, match="RESEM3D_READY_TIMEOUT_S"):
            ready_timeout_s()
    assert up(duration_s=0.1) == 2   # refused before anything starts


def test_the_controller_runs_with_the_quick_exit_allocator(tmp_path):
    """QUICK_EXIT_ENV puts the controller's Python objects in transparent huge pages, which its
    death frees in 2 MB pages (its liveliness token, the simulator's brake, goes only then)."""
    from resem3d.services import QUICK_EXIT_ENV, by_name

    assert by_name("controller").env == QUICK_EXIT_ENV
    thp = Path("/sys/kernel/mm/transparent_hugepage/enabled")
    if not thp.exists() or "[never]" in thp.read_text():
        pytest.skip("transparent huge pages are off on this kernel")
    code = ("objs = [bytes(100) for _ in range(1_000_000)]\n"        # ~130 MB of small Python objects
            "print(sum(int(l.split()[1]) for l in open('/proc/self/smaps_rollup') if l.startswith('AnonHugePages')))")

    def huge_kb(env):
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
        return int(out.stdout.strip())

    base = {k: v for k, v in os.environ.items() if k not in QUICK_EXIT_ENV}
    assert huge_kb(base | QUICK_EXIT_ENV) > 32 * 1024 > huge_kb(base)
