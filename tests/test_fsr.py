"""The FSR path's few-channel shortcut reads exactly what the array path reads."""

from __future__ import annotations

import numpy as np
import pytest

from graspilc.errors import DataError
from graspilc.hands import fsr


def array_path(f: np.ndarray, rng: np.random.Generator | None, std: float) -> np.ndarray:
    """read_force as the vectorized functions compute it (no shortcut)."""
    if std > 0:
        assert rng is not None
        f = np.where(f > 0.0, f + rng.normal(0.0, std, size=f.shape), 0.0)
    return fsr.counts_to_force(fsr.force_to_counts(f))


def test_a_hand_reads_bit_for_bit_what_the_array_path_reads():
    rng = np.random.default_rng(5)
    for scale in (0.01, 1.0, 10.0, 40.0):
        for _ in range(2000):
            f = rng.normal(scale / 2, scale, size=int(rng.integers(1, fsr.FEW_CHANNELS + 1)))
            f[rng.random(f.size) < 0.3] = 0.0
            for std in (0.0, 0.05):
                seed = int(rng.integers(1 << 30))
                a = array_path(f, np.random.default_rng(seed), std)
                b = fsr.read_force(f, np.random.default_rng(seed), std)
                assert a.tobytes() == b.tobytes()
    # Every count's force, and the floats next to it, round to the same count both ways.
    edges = fsr.counts_to_force(np.arange(1024))
    for f in (edges, np.nextafter(edges, 0.0), np.nextafter(edges, 99.0)):
        for i in range(0, 1024, 5):
            chunk = f[i : i + 5]
            assert array_path(chunk, None, 0.0).tobytes() == fsr.read_force(chunk).tobytes()
    with (
        np.errstate(invalid="ignore"),  # NaN to an integer count
        pytest.raises(DataError, match="expected ADC counts in 0..1023"),
    ):
        fsr.read_force(np.array([np.nan, 1.0]))
