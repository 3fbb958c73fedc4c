"""Helpers the test suite shares (kept in the package so that every test directory can import them)."""

from __future__ import annotations

import time
from typing import Callable


def wait_for(predicate: Callable[[], object], timeout: float = 10.0, poll: float = 0.01) -> bool:
    """Poll `predicate` until it is true (-> True) or `timeout` seconds pass (-> False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return False
