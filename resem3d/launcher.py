"""`resem3d up`: the whole stack as local processes.

The router starts first, then every enabled service, each with a log file
under ``runs/<recording id>/logs/``. The launcher waits until each service has
announced itself on the bus, then watches them: when one exits on its own, the
rest are stopped and the exit status is 1. Ctrl-C or SIGTERM stops them all
(SIGTERM, then SIGKILL after a grace period). Children are asked by the kernel
to terminate if the launcher itself dies, so no process is orphaned.

Rerun: every service saves ``runs/<recording id>/<service>.rrd``; with the viewer
(``resem3d up --viewer``, ``resem3d demo --serve``) a ``rerun --serve-web`` child
also receives the live streams, and the printed link (`Stack.viewer_link`)
opens the web viewer on them (``?url=`` the gRPC proxy). The launcher sends the
layout (`resem3d.viz.blueprint`) into the recording, saved as ``launcher.rrd``.
"""

from __future__ import annotations

import math
import os
import socket
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from resem3d import config as cfg
from resem3d import viz
from resem3d.bus import DEFAULT_ROUTER, Bus, BusConfig
from resem3d.proto import keys
from resem3d.runtime import spawn_dying_with_parent
from resem3d.services import ROUTER, SERVICES, ServiceSpec, by_name

# A service that exits is noticed at once (wait_ready returns), so this only bounds a slow start:
# the seven services on a loaded 2-core machine took over 60 s (SAPIEN's first render, torch and
# the language model loading); RESEM3D_READY_TIMEOUT_S overrides it.
READY_TIMEOUT_S = 180.0
STOP_GRACE_S = 3.0
# A service stopped while it is still starting exits when its start() returns (SAPIEN's first render,
# model loading): it gets this long before SIGKILL, so that it closes its rerun recording (a killed
# process leaves the .rrd without its footer).
STARTING_STOP_GRACE_S = 20.0
MOVERS = ("reasoner", "controller")     # stopped before the arm is held still and the simulator stops
VIEWER_GRPC_PORT = 9876
VIEWER_WEB_PORT = 9090


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen | None = None
    log_file: object = None

    def start(self, env: dict[str, str]) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_file = open(self.log_path, "ab")
        # SIGTERM when the launcher dies; a process group of its own (stopped and killed as a group)
        self.process = spawn_dying_with_parent(self.argv, stdout=self.log_file, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL, env=env, process_group=0)

    @property
    def exited(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class Stack:
    """The running processes of one `resem3d up`."""

    services: list[ServiceSpec]
    viewer: bool = False
    run_dir: Path = field(default_factory=lambda: viz.runs_dir() / viz.recording_id())
    router_endpoint: str = DEFAULT_ROUTER
    extra_env: dict[str, str] = field(default_factory=dict)
    children: list[Child] = field(default_factory=list)
    ready: set = field(default_factory=set)   # names that announced themselves
    grpc_port: int = 0                   # the viewer's ports; 0 = the defaults when free, else free ones
    web_port: int = 0
    rerun_stream: object = None

    def __post_init__(self) -> None:
        if self.viewer:
            self.grpc_port = self.grpc_port or _port(VIEWER_GRPC_PORT)
            self.web_port = self.web_port or _port(VIEWER_WEB_PORT, avoid=self.grpc_port)

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def viewer_link(self) -> str:
        """The web viewer's address, opening on this stack's live recording."""
        return viz.viewer_url(self.web_port, self.grpc_url)

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env.update(self.extra_env)
        env["RESEM3D_RECORDING_ID"] = viz.recording_id()
        env["RESEM3D_BUS_CONNECT"] = self.router_endpoint
        env.setdefault("PYTHONUNBUFFERED", "1")
        if self.viewer:
            env["RESEM3D_RERUN_URL"] = self.grpc_url
        return env

    def start(self) -> None:
        env = self.env()
        logs = self.run_dir / "logs"
        if self.viewer:
            rerun_bin = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
            viewer = Child("viewer", [rerun_bin, "--serve-web", "--bind", "127.0.0.1",
                                      "--port", str(self.grpc_port), "--web-viewer-port",
                                      str(self.web_port)], logs / "viewer.log")
            viewer.start(env)
            self.children.append(viewer)
            _wait_port(self.grpc_port, 15.0)
        self._send_blueprint(env)
        router = Child("router", [sys.executable, "-m", ROUTER.module, "--set",
                                  f"listen={self.router_endpoint}"], logs / "router.log")
        router.start(env)
        self.children.append(router)
        for spec in self.services:
            child = Child(spec.name, [sys.executable, "-m", spec.module], logs / f"{spec.name}.log")
            child.start(env | spec.env)
            self.children.append(child)

    def wait_ready(self, timeout_s: float | None = None) -> list[str]:
        """Block until every service announced itself; return those that did not."""
        timeout_s = ready_timeout_s() if timeout_s is None else timeout_s
        wanted = {"router", *(s.name for s in self.services)}
        deadline = time.monotonic() + timeout_s
        with Bus(BusConfig(connect=[self.router_endpoint])) as bus:
            while time.monotonic() < deadline:
                alive = {key.rsplit("/", 1)[-1] for key in bus.alive(keys.HEALTH_ALL, timeout_s=0.5)}
                self.ready |= alive & wanted
                missing = sorted(wanted - alive)
                if not missing:
                    return []
                dead = [c for c in self.children if c.exited is not None]
                if dead:
                    return missing
                time.sleep(0.2)
        return missing

    def restart(self, name: str, env: dict[str, str] | None = None) -> Child:
        """Start service `name` again, stopping it first if it still runs: with the stack's environment
        and the service's own (`env` instead, when given), its log appended to. The caller waits for it."""
        old = next(c for c in reversed(self.children) if c.name == name)
        self._terminate([old])
        self._reap([old])
        spec = by_name(name)
        new = Child(name, [sys.executable, "-m", spec.module], old.log_path)
        new.start(self.env() | spec.env if env is None else env)
        self.children[self.children.index(old)] = new
        return new

    def first_exited(self) -> Child | None:
        return next((c for c in self.children if c.exited is not None), None)

    def _send_blueprint(self, env: dict[str, str]) -> None:
        """The viewer layout into the recording (launcher.rrd, and the live viewer)."""
        if env.get("RESEM3D_RERUN", "1") in ("0", "false", "off"):
            return
        try:
            bp = viz.blueprint(_cameras())
            self.rerun_stream = viz.open_stream("launcher", url=self.grpc_url if self.viewer else None,
                                                folder=self.run_dir, blueprint=bp)
            self.rerun_stream.send_blueprint(bp, make_active=True, make_default=True)
            self.rerun_stream.flush()
        except Exception as exc:  # the layout is an aid: never a reason not to start
            print(f"resem3d: no rerun layout: {exc}", file=sys.stderr)
            self.rerun_stream = None

    def stop(self) -> None:
        """Stop every child. When the simulator runs, those that move the arm (reasoner,
        controller) stop first, then the arm gets zero velocity (`_hold_still`), and only then
        do the others and the simulator stop: the arm is never left with a live command."""
        if self.rerun_stream is not None:
            try:
                self.rerun_stream.flush()
                self.rerun_stream.disconnect()
            except Exception:
                pass
            self.rerun_stream = None
        # the viewer goes last: the services flush their streams into it as they stop
        services = [c for c in self.children if c.name != "viewer"]
        sim = next((c for c in services if c.name == "simulator" and c.exited is None), None)
        if sim is not None:
            movers = [c for c in services if c.name in MOVERS]
            self._terminate(movers)
            self._reap(movers)
            self._hold_still()
        self._terminate(reversed(services))
        self._reap(services)
        viewers = [c for c in self.children if c.name == "viewer"]
        self._terminate(viewers)
        self._reap(viewers)

    def _hold_still(self, timeout_s: float = 2.0) -> bool:
        """Send the simulator's arm zero joint velocity (a few times, once it listens); True if sent."""
        from resem3d.proto import common_pb2, control_pb2

        try:
            with Bus(BusConfig(connect=[self.router_endpoint], listen=[])) as bus:
                from resem3d.robots import get_robot

                robot = _robot()
                joints = get_robot(robot).dof
                pub = bus.publisher(keys.cmd_joint_velocity(robot), control_pb2.JointVelocityCommand)
                deadline = time.monotonic() + timeout_s
                while not pub.has_subscribers and time.monotonic() < deadline:
                    time.sleep(0.02)
                for _ in range(3):
                    pub.put(control_pb2.JointVelocityCommand(
                        header=common_pb2.Header(wall_time_ns=time.time_ns()), robot=robot, velocity=[0.0] * joints))
                    time.sleep(0.02)
                return pub.has_subscribers
        except Exception as exc:  # a stop goes on regardless
            print(f"resem3d: could not send the arm zero velocity: {exc}", file=sys.stderr)
            return False

    @staticmethod
    def _terminate(children) -> None:
        for child in children:
            if child.exited is None:
                try:
                    os.killpg(child.process.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass

    def _reap(self, children) -> None:
        t0 = time.monotonic()
        for child in children:
            if child.process is None:
                continue
            starting = child.name not in self.ready and child.name != "viewer"
            deadline = t0 + (STARTING_STOP_GRACE_S if starting else STOP_GRACE_S)
            try:
                child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(child.process.pid, signal.SIGKILL)
                child.process.wait()
            if child.log_file:
                child.log_file.close()


def _port_free(port: int) -> bool:
    with socket.socket() as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _port(preferred: int, avoid: int = 0) -> int:
    """`preferred` when it is free, else a free port."""
    if preferred != avoid and _port_free(preferred):
        return preferred
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def ready_timeout_s() -> float:
    """How long a stack may take to start: READY_TIMEOUT_S, or $RESEM3D_READY_TIMEOUT_S (seconds > 0)."""
    raw = os.environ.get("RESEM3D_READY_TIMEOUT_S")
    if raw is None:
        return READY_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise cfg.ConfigError(f"RESEM3D_READY_TIMEOUT_S={raw!r}: expected seconds > 0")
    return value


def _wait_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            sock.settimeout(0.2)
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def _robot() -> str:
    """The simulator's robot: RESEM3D_SIMULATOR_ROBOT, else $RESEM3D_CONFIG's [simulator] robot, else
    the default (the order of precedence of the configuration)."""
    try:
        from resem3d import config as cfg

        robot = cfg.read_toml(os.environ.get("RESEM3D_CONFIG")).get("simulator", {}).get("robot")
        return str(os.environ.get("RESEM3D_SIMULATOR_ROBOT") or robot or "panda")
    except Exception:
        return "panda"


def _cameras() -> tuple[str, ...]:
    """The simulator's cameras from $RESEM3D_CONFIG ([simulator] cameras), else the default."""
    try:
        from resem3d import config as cfg

        cams = cfg.read_toml(os.environ.get("RESEM3D_CONFIG")).get("simulator", {}).get("cameras")
        if cams:
            return tuple(str(c) for c in cams)
    except Exception:
        pass
    return ("front",)


def select(only: list[str] | None) -> list[ServiceSpec]:
    if not only:
        return list(SERVICES)
    chosen = []
    for name in only:
        spec = by_name(name)
        if spec.name == "router":
            continue
        if spec not in SERVICES:
            raise KeyError(f"service {name!r} is not enabled in this checkout "
                           f"(enabled: {', '.join(s.name for s in SERVICES) or 'none'})")
        chosen.append(spec)
    return chosen


def check_configuration(service_names: list[str]) -> None:
    """What can be checked before any process starts (ConfigError): the TOML file parses, the
    bus settings are valid, no RESEM3D_* variable is misspelt. A service's own settings are
    checked when it starts (it exits 2, and so does `up`)."""
    toml = cfg.read_toml(os.environ.get("RESEM3D_CONFIG"))
    cfg.check_environment(sections=(*cfg.SECTIONS, *service_names))
    cfg.load(BusConfig, "bus", toml=toml)
    ready_timeout_s()


def up(only: list[str] | None = None, *, viewer: bool = False, duration_s: float | None = None,
       router_endpoint: str = DEFAULT_ROUTER, extra_env: dict[str, str] | None = None, out=sys.stdout) -> int:
    """Run the stack until Ctrl-C/SIGTERM (or `duration_s`); 0 on a clean stop."""
    try:
        services = select(only)
    except KeyError as exc:
        print(f"resem3d up: {exc.args[0]}", file=sys.stderr)
        return 2
    try:
        check_configuration([s.name for s in services])
    except cfg.ConfigError as exc:
        print(f"resem3d up: bad configuration: {exc}", file=sys.stderr)
        return 2
    stack = Stack(services, viewer=viewer, router_endpoint=router_endpoint, extra_env=extra_env or {})
    stopping = False

    def on_signal(signum, _frame) -> None:
        nonlocal stopping
        stopping = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = 0
    try:
        stack.start()
        print(f"starting {', '.join(['router', *(s.name for s in services)])}; logs in {stack.run_dir / 'logs'}",
              file=out, flush=True)
        print(f"router: {stack.router_endpoint} (resem3d status --connect {stack.router_endpoint})", file=out,
              flush=True)
        missing = stack.wait_ready()
        if missing:
            dead = stack.first_exited()
            culprit = dead.name if dead else missing[0]
            print(f"resem3d up: {', '.join(missing)} did not start"
              + ("" if stack.first_exited() else f" within {ready_timeout_s():g} s"), file=sys.stderr)
            if dead:
                print(f"resem3d up: {dead.name} exited with status {dead.exited} before it was ready",
                      file=sys.stderr)
                print(f"--- last lines of {dead.log_path} ---\n{dead.tail()}", file=sys.stderr)
            print(f"resem3d up: stopping (first failure: {culprit})", file=sys.stderr)
            return 2 if dead is not None and dead.exited == 2 else 1   # 2: a bad configuration
        print("all services are up", file=out, flush=True)
        if viewer:
            print(f"rerun viewer (live): {stack.viewer_link}", file=out, flush=True)
        print(f"rerun recording (saved while it runs): {stack.run_dir}/*.rrd", file=out, flush=True)
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stopping and (deadline is None or time.monotonic() < deadline):
            dead = stack.first_exited()
            if dead is not None:
                print(f"resem3d up: {dead.name} exited with status {dead.exited}; stopping the rest\n"
                      f"--- last lines of {dead.log_path} ---\n{dead.tail()}", file=sys.stderr)
                status = 1
                break
            time.sleep(0.2)
    finally:
        stack.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if status == 0:
        print("stopped", file=out, flush=True)
    return status
