"""`python -m resem3d.simulator`: run the simulator service."""

import sys

from resem3d.runtime import run

from .service import SimulatorService

sys.exit(run(SimulatorService))
