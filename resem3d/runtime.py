"""The service runtime: what every service does the same way.

A service is a class with a name, a configuration dataclass and three hooks:

    class Controller(Service):
        name = "controller"
        Config = ControllerConfig
        def start(self): ...            # declare subscriptions, queryables
        def tick(self) -> float | None: # periodic work; seconds until the next call
        def stop(self): ...

`run(Controller)` validates the configuration (exit status 2 with a message that
names the bad value), opens the bus, announces the service with a liveliness
token on ``resem3d/health/<name>`` (and answers Health queries there), runs
until SIGTERM or SIGINT, and shuts down within 2 s (force-exiting otherwise).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import ClassVar

from resem3d import config as cfg
from resem3d import logs, viz
from resem3d.bus import Bus, BusConfig
from resem3d.proto import common_pb2, health_pb2, keys

SHUTDOWN_GRACE_S = 2.0


class Service:
    name: ClassVar[str]
    Config: ClassVar[type]
    rerun: ClassVar[bool] = True       # log into the shared rerun recording (resem3d.viz)

    def __init__(self, config, bus: Bus) -> None:
        self.config = config
        self.bus = bus
        self.log = logging.getLogger(f"resem3d.{self.name}")
        self.started_wall_ns = time.time_ns()
        self.state = "starting"

    def start(self) -> None:
        """Declare subscriptions and queryables."""

    def tick(self) -> float | None:
        """Periodic work; return the seconds until the next call, or None to idle."""
        return None

    def stop(self) -> None:
        """Release what start() took. Must return quickly."""

    @classmethod
    def bus_config(cls, config, bus: BusConfig) -> BusConfig:
        """The bus settings this service opens with; the router overrides it."""
        return bus

    def counters(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.bus.counters.items()}

    def health(self) -> health_pb2.Health:
        return health_pb2.Health(
            header=common_pb2.Header(wall_time_ns=time.time_ns()),
            service=self.name, state=self.state, pid=os.getpid(), host=socket.gethostname(),
            started_wall_ns=self.started_wall_ns, counters=self.counters())


def _parser(name: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"resem3d run {name}", description=f"Run the {name} service.")
    parser.add_argument("--config", help="TOML file (default: $RESEM3D_CONFIG)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting of this service (repeatable)")
    parser.add_argument("--log-level", default=os.environ.get("RESEM3D_LOG_LEVEL", "info"))
    parser.add_argument("--host", help="HTTP address of a job service (same as --set host=H)")
    parser.add_argument("--port", help="HTTP port of a job service (same as --set port=P)")
    return parser


def load_configs(service_cls: type[Service], config_path: str | None, sets: list[str]):
    toml = cfg.read_toml(config_path or os.environ.get("RESEM3D_CONFIG"))
    service_config = cfg.load(service_cls.Config, service_cls.name, toml=toml,
                              overrides=cfg.parse_overrides(sets))
    bus_config = cfg.load(BusConfig, "bus", toml=toml)
    return service_config, bus_config


def run(service_cls: type[Service], argv: list[str] | None = None) -> int:
    args = _parser(service_cls.name).parse_args(argv)
    logs.setup(service_cls.name, args.log_level)
    log = logging.getLogger(f"resem3d.{service_cls.name}")
    # First of all, so that a stop asked for during start-up is a clean stop, not a kill.
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        sets = list(args.set)
        sets += [f"host={args.host}"] if args.host is not None else []
        sets += [f"port={args.port}"] if args.port is not None else []
        service_config, bus_config = load_configs(service_cls, args.config, sets)
        bus_config = service_cls.bus_config(service_config, bus_config)
    except cfg.ConfigError as exc:
        print(f"{service_cls.name}: bad configuration: {exc}", file=sys.stderr)
        return 2

    try:
        if service_cls.rerun:
            viz.init(service_cls.name)   # the one stream of this process (services use viz.stream())
    except Exception as exc:  # rerun is an aid: never a reason not to run
        log.warning("rerun logging is off: %s", exc)

    try:
        bus = Bus(bus_config)
    except Exception as exc:  # e.g. the port is taken
        print(f"{service_cls.name}: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 3
    viz.follow_episodes(bus)             # the simulator's episodes: rerun timelines, task status
    service = service_cls(service_config, bus)
    try:
        service.start()
    except cfg.ConfigError as exc:
        print(f"{service_cls.name}: bad configuration: {exc}", file=sys.stderr)
        bus.close()
        return 2
    health_key = keys.health(service_cls.name)
    bus.queryable(health_key, common_pb2.Header, health_pb2.Health, lambda _req: service.health())
    bus.announce(health_key)
    service.state = "running"
    log.info("running", extra={"config": repr(service_config)})

    status = 0
    try:
        while not stop.is_set():
            delay = service.tick()
            stop.wait(1.0 if delay is None else max(0.0, delay))
    except Exception:
        log.exception("service loop failed")
        status = 1
    service.state = "stopping"
    timer = _force_exit_after(SHUTDOWN_GRACE_S, log)
    try:
        service.stop()
    finally:
        bus.close()
    try:  # close the recording file now (its footer), not in an exit handler the timer may cut short
        viz.shutdown()
    except Exception as exc:
        log.warning("closing the rerun recording failed: %s", exc)
    timer.cancel()
    log.info("stopped")
    return status


def _force_exit_after(seconds: float, log: logging.Logger) -> threading.Timer:
    def force() -> None:
        log.error("shutdown took longer than %.1f s; exiting", seconds)
        os._exit(1)

    timer = threading.Timer(seconds, force)
    timer.daemon = True
    timer.start()
    return timer


def spawn_dying_with_parent(cmd: list[str], **kw) -> subprocess.Popen:
    """Popen whose child gets SIGTERM when the thread that started it exits (Linux PR_SET_PDEATHSIG), so a
    parent killed with SIGKILL leaves no child behind: the task episode's controller (the benchmark kills
    an overrunning episode), the controller's scene worker. The child runs only a call resolved here
    before the fork, then execs."""
    import ctypes

    try:
        prctl = ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return subprocess.Popen(cmd, **kw)
    sig = int(signal.SIGTERM)
    return subprocess.Popen(cmd, preexec_fn=lambda: prctl(1, sig), **kw)
