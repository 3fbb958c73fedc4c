"""A Zenoh router in a Python process: where the local peers meet.

`resem3d up` starts it first; in containers the `eclipse/zenoh` image plays
this part. It listens on loopback by default (``[router] listen``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

from resem3d import config as cfg
from resem3d.bus import DEFAULT_ROUTER, BusConfig
from resem3d.runtime import Service, run


@dataclass(kw_only=True)
class RouterConfig:
    """``users_file`` ("user:password" lines, Zenoh usrpwd): every session must log in as one of
    them; ``access_control`` (needs users_file): only the controller may publish joint commands,
    only the simulator joint states and the clock (resem3d.bus.ACCESS_RULES)."""

    listen: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    users_file: str = ""
    access_control: bool = False

    def __post_init__(self) -> None:
        cfg.check(bool(self.listen), "router", "listen", self.listen, "at least one endpoint")
        cfg.check(not self.access_control or bool(self.users_file), "router", "access_control",
                  self.access_control, "only with a users_file")


class Router(Service):
    name = "router"
    rerun = False                      # nothing of its own to show
    Config = RouterConfig

    @classmethod
    def bus_config(cls, config: RouterConfig, bus: BusConfig) -> BusConfig:
        return BusConfig(mode="router", connect=[], listen=list(config.listen),
                         multicast_scouting=bus.multicast_scouting, shared_memory=bus.shared_memory,
                         user=bus.user, password_file=bus.password_file, users_file=config.users_file,
                         access_control=config.access_control)


def main(argv: list[str] | None = None) -> int:
    return run(Router, argv)


if __name__ == "__main__":
    sys.exit(main())
