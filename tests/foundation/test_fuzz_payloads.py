"""The fuzzed payloads the reliability tests send: reproducible, and each kind of damage present."""

import numpy as np

from resem3d.fuzz import mutations


def test_mutations_are_reproducible_and_mix_garbage_truncations_and_bit_flips():
    good = [bytes(range(40)), b"\x08\x01\x12\x03abc"]
    a = mutations(np.random.default_rng(7), good, 300)
    assert a == mutations(np.random.default_rng(7), good, 300) and len(a) == 300
    garbage, cut, flipped = a[0::3], a[1::3], a[2::3]
    assert all(len(p) < 64 for p in garbage)
    assert all(any(g.startswith(p) for g in good) for p in cut) and any(len(p) < 40 for p in cut)
    changed = 0
    for p in flipped:   # at most three bits differ from a good payload of the same length (two flips may cancel)
        diffs = [sum(bin(x ^ y).count("1") for x, y in zip(p, g)) for g in good if len(g) == len(p)]
        assert diffs and min(diffs) <= 3
        changed += min(diffs) > 0
    assert changed >= 0.9 * len(flipped)
