"""Shared test settings: no rerun files, few threads (the machine has 2 cores)."""

import os

os.environ.setdefault("RESEM3D_RERUN", "0")
os.environ.setdefault("OMP_NUM_THREADS", "1")
