"""Split assignments of synthetic clips, from a hash of (seed, index) so they never depend on
the order or the process in which clips are generated.

- ``split_random``: "train" / "val" / "test" with probabilities 0.8 / 0.1 / 0.1.
- ``split_phrasing``: "test" for 10% of clips; those captions use only the reserved templates
  (``captions.RESERVED_TEMPLATES``) and "train" clips never use them.
- ``split_param``: "test" when any segment's parameters fall in its family's held-out range
  (``families.HELD_OUT_RULES``), decided by the motion itself, not by the hash.
"""

from __future__ import annotations

import hashlib

RANDOM_FRACTIONS = (("train", 0.8), ("val", 0.1), ("test", 0.1))
PHRASING_TEST_FRACTION = 0.1


def unit_hash(seed: int, index: int, salt: str) -> float:
    """A uniform number in [0, 1) from (seed, index, salt)."""
    h = hashlib.blake2b(f"{salt}:{seed}:{index}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") / 2.0**64


def split_of(u: float, fractions=RANDOM_FRACTIONS) -> str:
    """The split whose share of [0, 1) holds ``u``, shares in the order of ``fractions``."""
    acc = 0.0
    for name, frac in fractions:
        acc += frac
        if u < acc:
            return name
    return fractions[-1][0]


def split_random(seed: int, index: int) -> str:
    return split_of(unit_hash(seed, index, "split_random"))


def split_phrasing(seed: int, index: int) -> str:
    return "test" if unit_hash(seed, index, "split_phrasing") < PHRASING_TEST_FRACTION else "train"
