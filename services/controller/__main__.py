"""Run the controller service: ``python -m resem3d.controller``."""

import sys

from resem3d.runtime import run

from .service import ControllerService

if __name__ == "__main__":
    sys.exit(run(ControllerService))
