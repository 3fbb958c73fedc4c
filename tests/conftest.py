"""Shared test settings: no rerun files, few threads (the machine has 2 cores), no leaked camera threads."""

import os
import threading
import time

import pytest

os.environ.setdefault("RESEM3D_RERUN", "0")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# Threads that burn a core while they live: a test that leaves one behind slows every test after
# it (a leaked camera once rendered through the rest of a CI suite and starved a timed test).
HEAVY_THREADS = ("sim-frames", "scene-field")


@pytest.fixture(autouse=True)
def no_leaked_heavy_threads():
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 3.0
    while True:
        left = [t for t in threading.enumerate()
                if t not in before and t.name in HEAVY_THREADS]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not left, f"the test left {[t.name for t in left]} running: stop its services"
