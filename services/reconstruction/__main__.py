"""Run the reconstruction service: ``python -m resem3d.reconstruction`` (or ``resem3d run reconstruction``)."""

import sys

from resem3d.runtime import run

from .service import ReconstructionService

if __name__ == "__main__":
    sys.exit(run(ReconstructionService))
