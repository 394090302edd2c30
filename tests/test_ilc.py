"""Learning laws: the low-pass D, each law's update and edge policies, laws by name."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc import ilc
from graspilc.errors import DataError, DesignError
from graspilc.lti import dc_gain, freq_response, make_tf, parts

DT = 0.0568
N = 90


@pytest.fixture(scope="module")
def laws(paper_design):
    d = paper_design
    return {
        "paper": ilc.LearningLaw(d.L),
        "paper-d": ilc.LearningLaw(d.L, ilc.lowpass(2.0, 2, DT), gain=0.7),
        "p-type": ilc.PTypeLaw(0.5, 2),
        "norm-optimal": ilc.NormOptimalLaw(d.T, N, input_weight=0.01, step_weight=1e-3),
        "none": ilc.NoLearning(),
    }


def test_lowpass_is_a_unity_gain_butterworth():
    D = ilc.lowpass(2.0, 3, DT)
    assert dc_gain(D) == pytest.approx(1.0, abs=1e-12)
    assert abs(freq_response(D, [2 * np.pi * 2.0])[0]) == pytest.approx(2**-0.5, rel=1e-9)
    with pytest.raises(DesignError, match="Nyquist"):
        ilc.lowpass(9.0, 2, DT)


def test_zero_phase_keeps_constants_and_has_no_phase():
    D = ilc.lowpass(1.5, 2, DT)
    assert_allclose(ilc.zero_phase(D, np.full(50, 3.0)), 3.0, atol=1e-12)
    k = np.arange(1200)
    w = 2 * np.pi * 1.5 * DT
    y = ilc.zero_phase(D, np.sin(w * k))
    mid = slice(400, 800)
    # |D|² = 1/2 at the cutoff, in phase with the input
    assert_allclose(y[mid], 0.5 * np.sin(w * k[mid]), atol=1e-6)


@pytest.mark.parametrize("name", ["paper", "paper-d", "p-type", "norm-optimal", "none"])
def test_update_on_a_batch_equals_update_row_by_row(laws, name):
    rng = np.random.default_rng(3)
    uf, e = rng.normal(size=(2, 4, N))
    batch = laws[name].update(uf, e)
    assert_allclose(
        batch,
        np.array([laws[name].update(u, x) for u, x in zip(uf, e, strict=True)]),
        rtol=0,
        atol=1e-12,
    )


def test_update_refuses_mismatched_arrays(laws):
    with pytest.raises(DataError, match="same trial"):
        laws["paper"].update(np.zeros(N), np.zeros(N - 1))
    with pytest.raises(DataError, match="expected trials of 90 samples"):
        laws["norm-optimal"].update(np.zeros(80), np.zeros(80))


def test_unreachable_start_of_the_error_is_not_learned(laws):
    e = np.zeros(N)
    e[:2] = [7.0, -3.0]  # the feedforward cannot change y[0], y[1]
    assert_allclose(laws["paper"].update(np.zeros(N), e), 0.0, atol=0)
    assert_allclose(laws["p-type"].update(np.zeros(N), e), 0.0, atol=0)


def test_p_type_shifts_by_the_delay_and_holds_the_end():
    law = ilc.PTypeLaw(0.5, 2)
    e = np.arange(10.0)
    out = law.update(np.ones(10), e)
    assert_allclose(out[:8], 1.0 + 0.5 * e[2:])
    assert_allclose(out[8:], out[7])


def test_paper_law_refuses_a_non_minimum_phase_loop():
    T = make_tf([-0.3, 0.5], [1.0, -1.2, 0.4], DT)  # zero at z = 1.67
    num, den, _ = parts(T)
    with pytest.raises(DesignError, match="NormOptimalLaw"):
        ilc.LearningLaw(make_tf(den, num, DT))


def test_make_law_names_every_law(paper_design):
    d = paper_design
    assert isinstance(ilc.make_law("p-type", d.L, d.T, N), ilc.PTypeLaw)
    assert ilc.make_law("p-type", d.L, d.T, N).delay == 2  # type: ignore[attr-defined]
    with pytest.raises(DataError, match="paper, p-type"):
        ilc.make_law("fast", d.L, d.T, N)  # type: ignore[arg-type]
