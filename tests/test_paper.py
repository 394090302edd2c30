import numpy as np
from numpy.testing import assert_allclose

from graspilc.paper import (
    PAPER_C_DEN,
    PAPER_C_NUM,
    PAPER_PLANT_DEN,
    PAPER_PLANT_NUM,
    PAPER_Q_DEN,
    printed_learning,
    reproduce,
)


def _c(v):
    return np.array([float(x) for x in v])


def test_printed_c_stabilizes_the_printed_plant_and_printed_q_is_unstable():
    ch = np.polyadd(
        np.polymul(_c(PAPER_PLANT_DEN), _c(PAPER_C_DEN)),
        np.polymul(_c(PAPER_PLANT_NUM), _c(PAPER_C_NUM)),
    )
    assert_allclose(np.max(np.abs(np.roots(ch))), 0.8963, atol=1e-4)
    assert_allclose(np.max(np.abs(np.roots(_c(PAPER_Q_DEN)))), 1.0845, atol=1e-4)
    _, rows = reproduce()
    by = {r.part: r for r in rows}
    assert by["Q"].agrees is False and "|z| = 1.084" in by["Q"].explanation
    assert by["C"].agrees is False and "|z| = 0.896" in by["C"].explanation
    assert by["L"].agrees is False and "0.196 × 1/T_printed" in by["L"].explanation


def test_printed_l_is_a_fifth_of_the_inverse_and_learns_slowly():
    pl = printed_learning()
    assert_allclose(pl.gain_vs_inverse, 0.1957, atol=5e-4)
    assert 0.16 < pl.gain_range[0] < pl.gain_range[1] < 0.22
    assert pl.phase_deg < 6.0
    assert_allclose(pl.spectral_radius, 0.80, atol=0.01)
    # iteration 1 keeps about 81 % of the error; settling takes 14 iterations (5 %)
    assert_allclose(pl.error_norms[1] / pl.error_norms[0], 0.81, atol=0.01)
    assert pl.settle_iterations == 14
    # the same L scaled by 1/0.196 gives the paper's large first drop
    assert pl.scaled_first_ratio < 0.06
    # monotone decrease to the unreachable start (0.2 N at sample 0 of the reference)
    assert np.all(np.diff(pl.error_norms) <= 1e-9)
    assert_allclose(pl.converged_n, 0.2, atol=1e-3)
