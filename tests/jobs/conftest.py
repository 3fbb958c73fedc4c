import sys
from pathlib import Path

# The spawned job processes import the test handlers by name: spawn passes sys.path on.
sys.path.insert(0, str(Path(__file__).parent))
