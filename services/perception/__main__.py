"""`python -m resem3d.perception`: run the perception service."""

import sys

from resem3d.runtime import run

from .service import PerceptionService

sys.exit(run(PerceptionService))
