"""The one definition of the system's processes.

Both launchers come from this list: `resem3d up` starts each entry as a local
process, and `docker/compose.yaml` is generated from it (`resem3d compose
--write`; a test fails when the committed file differs).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field


@dataclass(frozen=True, kw_only=True)
class ServiceSpec:
    name: str
    module: str                      # run as `python -m <module>`
    extra: str                       # the pyproject extra its image installs
    description: str
    http_port: int | None = None     # HTTP job API, if any
    needs_vulkan: bool = False       # renders with SAPIEN (software Vulkan)
    env: dict[str, str] = field(default_factory=dict)

    @property
    def available(self) -> bool:
        """Whether this checkout has the service's entry point."""
        try:
            return importlib.util.find_spec(f"{self.module}.__main__") is not None
        except ModuleNotFoundError:
            return False


# The controller's process runs with these. After a kill -9 its Zenoh links (and so its liveliness
# token, on which the simulator brakes the arm) close only once the kernel has unmapped all of its
# memory: 49-70 ms for its 436 MB (235 MB anonymous, in 4 kB pages) on the 2-core machine, idle (in
# the full stack the simulator heard of a kill 75-113 ms after it). Python's objects from the system
# allocator, and that allocator's memory in transparent huge pages (glibc >= 2.35, where the kernel
# allows them), free in 2 MB pages: 22-31 ms. The MPPI step was the same within the noise (p50 8.8
# vs 8.3 ms, six alternating runs each). Measured with the controller alone on a router; in the full
# stack `resem3d bench brake` measures both: gone 25 ms (p50) after the SIGKILL with these, 50 without.
QUICK_EXIT_ENV: dict[str, str] = {"PYTHONMALLOC": "malloc", "GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"}

# The local Zenoh router that peers meet at (`eclipse/zenoh` in compose).
ROUTER = ServiceSpec(name="router", module="resem3d.router", extra="",
                     description="Zenoh router on loopback that the local peers meet at")

CATALOGUE: list[ServiceSpec] = [
    ServiceSpec(name="simulator", module="resem3d.simulator", extra="simulator", needs_vulkan=True,
                description="SAPIEN robot and scenes: RGB-D frames, joint states, task checks"),
    ServiceSpec(name="perception", module="resem3d.perception", extra="perception",
                description="part masks, numbered prompts, refinement, 3D lifting, tracking"),
    ServiceSpec(name="controller", module="resem3d.controller", extra="controller", env=QUICK_EXIT_ENV,
                description="joint-space MPPI on a Pinocchio model, limits and watchdog"),
    ServiceSpec(name="reasoner", module="resem3d.reasoner", extra="reasoner",
                description="the seven-module task program, MLLM backends, sandbox"),
    ServiceSpec(name="reconstruction", module="resem3d.reconstruction", extra="reconstruction",
                http_port=8101, needs_vulkan=True,
                description="REST3D physically stable scene reconstruction (HTTP jobs)"),
    ServiceSpec(name="trainer", module="resem3d.trainer", extra="trainer", http_port=8102,
                description="3DResT semi-supervised 3D referring segmentation (HTTP jobs)"),
]

# The services this checkout ships, in start order: both launchers run exactly these.
ENABLED: tuple[str, ...] = ("simulator", "perception", "controller", "reasoner", "reconstruction", "trainer")
SERVICES: list[ServiceSpec] = [s for s in CATALOGUE if s.name in ENABLED]
# What a manipulation task needs (`resem3d demo`, `resem3d task run` start only these).
LOOP: tuple[str, ...] = ("simulator", "perception", "controller", "reasoner")
LOOP_SERVICES: list[ServiceSpec] = [s for s in SERVICES if s.name in LOOP]


def by_name(name: str) -> ServiceSpec:
    for spec in [ROUTER, *CATALOGUE]:
        if spec.name == name:
            return spec
    known = ", ".join(s.name for s in [ROUTER, *CATALOGUE])
    raise KeyError(f"unknown service {name!r}; known: {known}")
