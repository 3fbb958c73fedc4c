"""`python -m resem3d.reasoner` (or `resem3d run reasoner`): run the reasoner service."""

import sys

from resem3d.reasoner.service import ReasonerService
from resem3d.runtime import run

if __name__ == "__main__":
    sys.exit(run(ReasonerService))
