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


def test_zero_phase_inverse_learns_a_real_positive_fraction_at_every_frequency(paper_design):
    """L T = |e^jω - z0|² / (1 - z0)² for T's sampling zero z0 ≈ -0.893: 1 at DC, real and
    positive, (1 + z0)²/(1 - z0)² at Nyquist; T without such zeros is inverted exactly."""
    T = paper_design.T
    Lz = ilc.zero_phase_inverse(T)
    z0 = np.roots(np.trim_zeros(parts(T)[0], "f"))[0]
    assert z0 == pytest.approx(-0.8926, abs=1e-3)
    w = np.linspace(0.0, np.pi / DT, 50)
    lt = freq_response(Lz, w) * freq_response(T, w)
    expect = np.abs(np.exp(1j * w * DT) - z0) ** 2 / (1 - z0) ** 2
    assert_allclose(lt, expect, atol=1e-9)
    slow = make_tf([0.2], [1.0, -0.8], DT)  # no zero: 1/T itself
    assert_allclose(
        freq_response(ilc.zero_phase_inverse(slow), w), 1 / freq_response(slow, w), rtol=1e-9
    )
    # a non-minimum-phase T (zero at 1.5) gets a stable, smooth L
    nmp = make_tf([-0.1, 0.15], [1.0, -1.2, 0.36], DT)
    lt = freq_response(ilc.zero_phase_inverse(nmp), w) * freq_response(nmp, w)
    assert_allclose(lt.imag, 0.0, atol=1e-9)
    assert lt.real[0] == pytest.approx(1.0) and np.all(lt.real > 0)
    ilc.LearningLaw(ilc.zero_phase_inverse(nmp))  # L = 1/T would be refused as unstable


def test_project_is_the_nearest_feasible_point():
    A = np.vstack([np.eye(3), -np.eye(3), [[1.0, 1.0, 0.0]]])
    b = np.r_[np.ones(6), 0.5]
    x = ilc.project(np.array([2.0, 0.5, -3.0]), A, b)
    # the box clips x3 to -1; x1 + x2 <= 0.5 moves (2, 0.5) along -(1, 1) to (1, -0.5),
    # which is inside the box (clipping first, to (1, 0.5), would not be the nearest)
    assert_allclose(x, [1.0, -0.5, -1.0], atol=1e-9)
    assert_allclose(ilc.project(np.array([0.1, 0.2, 0.3]), A, b), [0.1, 0.2, 0.3])
    with pytest.raises(Exception, match="cannot all be met"):
        ilc.project(np.zeros(1), np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]))


def test_constrained_law_never_asks_past_a_limit_and_never_winds_up(paper_design):
    """A reference with a short pulse above the force limit, which feedback alone does not
    reach (9.8 N): the unconstrained law learns to follow it to 12 N, the constrained one
    stops the force at the limit and holds the command above contact, within its slew."""
    from graspilc import lti, tuning

    d = paper_design
    r = np.full(N, 8.0)
    r[30:38] = 12.0
    limits = ilc.GraspLimits(0.0, 40.0, 5.0, force_max_n=10.0)
    inner = ilc.LearningLaw(d.L)
    law = ilc.ConstrainedLaw(inner, d.T, d.C, tuning.command_map(d.P, d.C), r, limits)
    Tl = lti.lifted(d.T, N)
    uf, free = np.zeros(N), np.zeros(N)
    for _ in range(6):
        uf = law.update(uf, r - Tl @ (r + uf))
        free = inner.update(free, r - Tl @ (r + free))
    y = Tl @ (r + uf)
    assert np.max(y) <= 10.0 + 1e-6  # the model's force stays at the limit
    assert np.max(Tl @ r) < 10.0 and np.max(Tl @ (r + free)) > 11.9  # unconstrained: past it
    assert law.met["force limit"] == 6
    u = lti.lifted(tuning.command_map(d.P, d.C), N) @ (r + uf)
    assert np.min(u) >= -1e-6 and np.max(np.abs(np.diff(u))) <= 5.0 + 1e-6
    # no wind-up: once at the limit, more updates change nothing
    again = law.update(uf, r - Tl @ (r + uf))
    assert_allclose(again, uf, atol=1e-6)
