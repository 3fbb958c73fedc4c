"""Fuzzed payloads for a bus key: what the reliability tests send at every subscription.

`mutations` makes a reproducible mix (from a seeded numpy Generator) of the three
kinds of damage a message meets: random bytes (no message at all), truncations
(a message cut short) and one to three flipped bits (a corrupted message).
"""

from __future__ import annotations

import numpy as np


def mutations(rng: np.random.Generator, good: list[bytes], n: int) -> list[bytes]:
    """n payloads, in turn random bytes (0-63), a truncation and a bit flip of one of `good`."""
    out = []
    for k in range(n):
        src = good[int(rng.integers(len(good)))]
        if k % 3 == 0:
            out.append(rng.bytes(int(rng.integers(0, 64))))
        elif k % 3 == 1:
            out.append(src[:int(rng.integers(0, len(src) + 1))])
        else:
            b = bytearray(src or rng.bytes(1))
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(len(b)))
                b[i] ^= 1 << int(rng.integers(8))
            out.append(bytes(b))
    return out
