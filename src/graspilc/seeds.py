"""Seeds of grasps: derived from the campaign seed and the grasp's place, never drawn.

Every grasp's randomness (sensor noise, grasp-to-grasp variation) comes from a seed
derived from (campaign seed, object, run, iteration, ...), so a campaign killed at any
moment resumes with the same numbers as an uninterrupted one, any number of workers
store the same, and an object's numbers do not depend on which other objects the
campaign grasps.
"""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["trial_seed", "object_key"]


def trial_seed(seed: int, *keys: int) -> int:
    """A 32-bit seed for one grasp, derived from the campaign seed and its position."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0])


def object_key(name: str) -> int:
    """A 64-bit seed key from an object's name (the first 8 bytes of its SHA-256).

    Seeds come from the name, never from the object's place in the list, so
    ``--object ball`` alone grasps exactly as the ball does in the default campaign.
    """
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")
