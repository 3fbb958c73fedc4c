"""A job service around the test handlers, runnable as its own process (the kill -9 test)."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from resem3d.jobs.api import Submission  # noqa: E402
from resem3d.jobs.service import JobService, JobServiceConfig  # noqa: E402
from resem3d.runtime import run  # noqa: E402


@dataclass(kw_only=True)
class EchoConfig(JobServiceConfig):
    handler: str = "slow"


class EchoService(JobService):
    name = "echo"
    Config = EchoConfig

    @property
    def handler(self) -> str:  # type: ignore[override]
        return f"jobs_handlers:{self.config.handler}"

    async def parse_submission(self, request) -> Submission:
        return Submission(params=json.loads(await request.body() or b"{}"))


if __name__ == "__main__":
    sys.exit(run(EchoService))
