"""docker/compose.yaml and the Dockerfile, validated statically (no Docker engine here)."""

import re
import tomllib
from pathlib import Path

import yaml

from resem3d import compose
from resem3d.services import CATALOGUE, ENABLED, SERVICES

ROOT = Path(__file__).resolve().parents[2]


def test_compose_file_is_generated_from_the_service_list():
    assert compose.COMPOSE_PATH.read_text() == compose.generate(), "run `resem3d compose --write`"


def test_compose_and_local_launcher_run_the_same_services():
    doc = yaml.safe_load(compose.COMPOSE_PATH.read_text())
    services = doc["services"]
    assert set(services) == {"zenohd", "viewer", *(s.name for s in SERVICES)}
    for spec in SERVICES:
        entry = services[spec.name]
        assert entry["command"] == ["python", "-m", spec.module]
        assert entry["environment"]["RESEM3D_BUS_CONNECT"] == "tcp/zenohd:7447"
        assert set(entry["depends_on"]) == {"zenohd", "viewer"}
        assert entry["build"]["args"]["EXTRA"] == spec.extra


def test_every_enabled_service_has_an_entry_point_and_an_extra():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(ENABLED) <= {s.name for s in CATALOGUE}
    for spec in SERVICES:
        assert spec.available, f"{spec.module}.__main__ is missing"
        assert spec.extra in extras, f"extra {spec.extra!r} is not in pyproject.toml"


def test_dockerfile_copies_only_what_exists_and_installs_the_extra():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert text.startswith("#") and re.search(r"^FROM python:3\.11", text, re.M)
    for src in re.findall(r"^COPY\s+(\S+)\s+\S+$", text, re.M):
        assert (ROOT / src).exists(), f"Dockerfile copies {src}, which does not exist"
    assert 'pip install ".[$EXTRA]"' in text and "ARG EXTRA" in text and "ARG VULKAN" in text
    assert "torch==2.13.0" in text  # never the CUDA build
    # the Vulkan driver goes where resem3d.simulator.vulkan looks for it
    assert "RESEM3D_VULKAN_DIR=/opt/resem3d-vulkan bash scripts/setup_vulkan.sh" in text
    assert "ENV RESEM3D_VULKAN_DIR=/opt/resem3d-vulkan" in text
    ignore = (ROOT / "docker" / "Dockerfile.dockerignore").read_text()
    assert ".venv" in ignore and "runs" in ignore


def test_every_compose_build_uses_the_dockerfile():
    doc = yaml.safe_load(compose.COMPOSE_PATH.read_text())
    for name, entry in doc["services"].items():
        if "build" in entry:
            assert (compose.COMPOSE_PATH.parent / entry["build"]["context"] / entry["build"]["dockerfile"]).is_file()


def test_ports_are_published_on_loopback_unless_configured():
    assert compose.ENV_PATH.read_text() == compose.generate_env(), "run `resem3d compose --write`"
    assert "COMPOSE_PROJECT_NAME=resem3d" in compose.ENV_PATH.read_text()
    doc = yaml.safe_load(compose.COMPOSE_PATH.read_text())
    assert "name" not in doc               # docker-compose 1.x refuses it; the name is in docker/.env
    ports = [p for entry in doc["services"].values() for p in entry.get("ports", [])]
    assert ports and all(p.startswith("${RESEM3D_PUBLISH_HOST:-127.0.0.1}:") for p in ports), ports


def _compose_config(env_extra):
    import os
    import shutil
    import subprocess

    exe = shutil.which("docker-compose")
    if exe is None:
        import pytest

        pytest.skip("no docker-compose here (Debian: apt-get install docker-compose)")
    env = {k: v for k, v in os.environ.items() if k != "RESEM3D_PUBLISH_HOST"} | env_extra
    proc = subprocess.run([exe, "-f", str(compose.COMPOSE_PATH), "config"], capture_output=True, text=True,
                          env=env, timeout=60, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return yaml.safe_load(proc.stdout)


def test_a_real_compose_implementation_accepts_the_file():
    doc = _compose_config({})
    assert set(doc["services"]) == {"zenohd", "viewer", *(s.name for s in SERVICES)}
    published = [p for entry in doc["services"].values() for p in entry.get("ports", [])]
    assert published and all(str(p).startswith("127.0.0.1:") for p in published), published
    wide = _compose_config({"RESEM3D_PUBLISH_HOST": "0.0.0.0"})
    assert all(str(p).startswith("0.0.0.0:") for e in wide["services"].values() for p in e.get("ports", []))


def test_the_compose_router_authenticates_and_applies_the_access_rules(tmp_path):
    """docker/zenohd.json5, as zenohd would read it (with the secrets `compose --secrets` makes),
    on a free loopback port: the controller's command passes, another service's is dropped."""
    import json
    import time

    import zenoh

    from resem3d.bus import Bus, BusConfig, free_loopback_endpoint
    from resem3d.proto import control_pb2, keys

    assert compose.ZENOHD_PATH.read_text() == compose.generate_zenohd(), "run `resem3d compose --write`"
    made = compose.write_secrets(tmp_path)
    assert {p.name for p in made} == {"users.txt", *(f"{s.name}.password" for s in SERVICES)}
    assert compose.write_secrets(tmp_path) == []              # kept as they are
    doc = yaml.safe_load(compose.COMPOSE_PATH.read_text())
    for spec in SERVICES:
        env = doc["services"][spec.name]["environment"]
        assert env["RESEM3D_BUS_USER"] == spec.name and doc["services"][spec.name]["secrets"] == [f"bus_{spec.name}"]
    text = compose.ZENOHD_PATH.read_text()
    conf = json.loads(text[text.index("{"):])
    endpoint = free_loopback_endpoint()
    conf["listen"]["endpoints"] = [endpoint]
    conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(tmp_path / "users.txt")
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    buses = []
    try:
        def login(name):
            bus = Bus(BusConfig(mode="client", connect=[endpoint], listen=[], user=name,
                                password_file=str(tmp_path / f"{name}.password")))
            buses.append(bus)
            return bus

        sim, ctl, reasoner = login("simulator"), login("controller"), login("reasoner")
        got = []
        sim.subscribe(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand, got.append)
        time.sleep(0.5)
        reasoner.put(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand(robot="reasoner"))
        ctl.put(keys.cmd_joint_velocity("panda"), control_pb2.JointVelocityCommand(robot="controller"))
        time.sleep(0.5)
        assert [m.robot for m in got] == ["controller"]
    finally:
        for b in buses:
            b.close()
        router.close()
