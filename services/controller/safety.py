"""Safety of the commands the controller sends: pure functions and a watchdog.

- `safe_command(q, u, dt, lower, upper, v_max)`: a non-finite command or state
  gives zero velocity; otherwise u is scaled uniformly (direction kept) so that
  no joint exceeds its velocity limit, then each joint is clamped so that
  q + u·dt stays within [lower, upper]. A joint already outside its range may
  only move back towards it (or stay). Together: if q is within limits, so is
  q + u·dt, and |u| <= v_max, always.
- `Watchdog`: no fresh joint state within `timeout_s` -> stale (command zero).
- `EStop`: latched emergency stop; only an explicit release clears it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def check_state(q, n: int) -> str | None:
    """Why a joint state is unusable, or None when it is fine."""
    q = np.asarray(q, dtype=float)
    if q.shape != (n,):
        return f"joint state has {q.size} positions, expected {n}"
    if not np.isfinite(q).all():
        return f"joint state is not finite: {q.tolist()}"
    return None


def safe_command(q, u, dt: float, lower, upper, v_max) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    u = np.asarray(u, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    v_max = np.broadcast_to(np.asarray(v_max, dtype=float), u.shape)
    if not (np.isfinite(u).all() and np.isfinite(q).all()) or not (dt > 0 and math.isfinite(dt)):
        return np.zeros_like(u)
    over = np.max(np.abs(u) / v_max) if u.size else 0.0
    if over > 1.0:
        u = u / over
    lo = np.minimum((lower - q) / dt, 0.0)
    hi = np.maximum((upper - q) / dt, 0.0)
    u = np.clip(u, lo, hi)
    return np.clip(u, -v_max, v_max)


@dataclass
class Watchdog:
    """Fresh when fed within `timeout_s` (times in seconds of one monotonic clock)."""
    timeout_s: float = 0.1
    last_s: float | None = None

    def feed(self, now_s: float) -> None:
        self.last_s = now_s

    def fresh(self, now_s: float) -> bool:
        return self.last_s is not None and (now_s - self.last_s) <= self.timeout_s

    def age(self, now_s: float) -> float:
        return math.inf if self.last_s is None else now_s - self.last_s


@dataclass
class EStop:
    engaged: bool = False
    reason: str = ""

    def engage(self, reason: str = "") -> None:
        self.engaged = True
        self.reason = reason or "emergency stop"

    def release(self) -> None:
        self.engaged = False
        self.reason = ""
