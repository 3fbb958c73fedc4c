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
    listen: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])

    def __post_init__(self) -> None:
        cfg.check(bool(self.listen), "router", "listen", self.listen, "at least one endpoint")


class Router(Service):
    name = "router"
    rerun = False                      # nothing of its own to show
    Config = RouterConfig

    @classmethod
    def bus_config(cls, config: RouterConfig, bus: BusConfig) -> BusConfig:
        return BusConfig(mode="router", connect=[], listen=list(config.listen),
                         multicast_scouting=bus.multicast_scouting, shared_memory=bus.shared_memory)


def main(argv: list[str] | None = None) -> int:
    return run(Router, argv)


if __name__ == "__main__":
    sys.exit(main())
