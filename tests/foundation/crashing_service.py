"""A test service whose loop fails after a moment (the launcher must notice)."""

import sys
import time
from dataclasses import dataclass

from resem3d.runtime import Service, run


@dataclass(kw_only=True)
class CrashConfig:
    after_s: float = 1.0


class Crashing(Service):
    name = "crashing"
    Config = CrashConfig

    def start(self):
        self.t0 = time.monotonic()

    def tick(self):
        if time.monotonic() - self.t0 > self.config.after_s:
            raise RuntimeError("deliberate failure")
        return 0.05


if __name__ == "__main__":
    sys.exit(run(Crashing))
