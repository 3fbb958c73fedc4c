"""Access control across two network namespaces of this machine (root only, else skipped):
the router and the simulator's session in one, the controller and a rogue client in the
other, joined by a veth pair. Only the controller's commands reach the simulator."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


@pytest.fixture
def namespaces():
    tag = f"r3d{os.getpid() % 100000}"
    a, b = f"{tag}a", f"{tag}b"
    try:
        ip("netns", "add", a)
    except (FileNotFoundError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot make network namespaces here: {getattr(exc, 'stderr', exc)}")
    subnet = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
    try:
        ip("netns", "add", b)
        ip("link", "add", f"{tag}x", "type", "veth", "peer", "name", f"{tag}y")
        ip("link", "set", f"{tag}x", "netns", a)
        ip("link", "set", f"{tag}y", "netns", b)
        ip("-n", a, "addr", "add", f"{subnet}.1/24", "dev", f"{tag}x")
        ip("-n", b, "addr", "add", f"{subnet}.2/24", "dev", f"{tag}y")
        for ns, dev in ((a, f"{tag}x"), (b, f"{tag}y")):
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield a, b, f"{subnet}.1"
    finally:
        ip("netns", "del", a, check=False)
        ip("netns", "del", b, check=False)


def test_a_rogue_client_in_another_namespace_is_refused(namespaces, tmp_path):
    a, b, address = namespaces
    (tmp_path / "users.txt").write_text("controller:c-pw\nsimulator:s-pw\nrogue:r-pw\n")
    for name, pw in (("controller", "c-pw"), ("simulator", "s-pw"), ("rogue", "r-pw"), ("wrong", "guess")):
        (tmp_path / f"{name}.pw").write_text(pw + "\n")
    endpoint = f"tcp/{address}:7447"
    env = dict(os.environ, PYTHONPATH=f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    node = [sys.executable, str(HERE / "acl_node.py")]
    router = subprocess.Popen(["ip", "netns", "exec", a, *node, "router", endpoint, str(tmp_path / "users.txt"),
                               str(tmp_path / "simulator.pw"), "20"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert router.stdout.readline().strip() == "ready"
        clients = subprocess.run(["ip", "netns", "exec", b, *node, "clients", endpoint, str(tmp_path)],
                                 capture_output=True, text=True, timeout=60, env=env)
        assert clients.returncode == 0, clients.stderr[-2000:]
        assert clients.stdout.split() == ["refused", "done"], clients.stdout
    finally:
        router.terminate()
        out, _ = router.communicate(timeout=30)
    got = [line.split(" ", 1)[1] for line in out.splitlines() if line.startswith("got ")]
    assert got and set(got) == {"controller"}, out
