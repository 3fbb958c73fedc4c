"""Run the trainer service: ``python -m resem3d.trainer`` (or ``resem3d run trainer``)."""

import sys

from resem3d.runtime import run

from .service import TrainerService

if __name__ == "__main__":
    sys.exit(run(TrainerService))
