import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc.errors import DesignError
from graspilc.lti import freq_response, make_tf, nyquist_grid, parts, poly_add, relative_degree
from graspilc.youla import design, internal_stability, reduce_controller, target_from_poles

DT = 0.0568
W = nyquist_grid(DT, 3000)


def closed_loop(P, C):
    pn, pd, _ = parts(P)
    cn, cd, _ = parts(C)
    return make_tf(np.polymul(pn, cn), poly_add(np.polymul(pd, cd), np.polymul(pn, cn)), DT)


def test_target_is_zoh_of_unity_gain_poles_with_delay():
    T = target_from_poles([-3, -3], DT, delay=1)
    num, den, _ = parts(T)
    a = np.exp(-3 * DT)
    assert_allclose(den, [1, -2 * a, a * a, 0], atol=1e-12)
    assert np.polyval(num, 1) / np.polyval(den, 1) == pytest.approx(1.0, abs=1e-12)
    assert relative_degree(T) == 2


def test_feedback_of_c_and_p_equals_the_target(paper_design):
    d = paper_design
    loop = freq_response(closed_loop(d.P, d.C), W)
    target = freq_response(d.T, W)
    assert np.max(np.abs(loop / target - 1)) < 1e-8


def test_learning_filter_is_the_inverse_of_the_target(paper_design):
    d = paper_design
    assert np.max(np.abs(freq_response(d.L, W) * freq_response(d.T, W) - 1)) < 1e-10
    assert relative_degree(d.L) == -2


def test_youla_parameter_satisfies_its_definition(paper_design):
    d = paper_design
    q = freq_response(d.Q, W)
    assert_allclose(q, freq_response(d.T, W) / freq_response(d.P, W), rtol=1e-9)
    c = freq_response(d.C, W)
    assert_allclose(c, q / (1 - freq_response(d.P, W) * q), rtol=1e-8)


def test_paper_design_structure(paper_design):
    d = paper_design
    cn, cd, _ = parts(d.C)
    poles = np.roots(cd)
    assert cd.size - 1 == 4
    assert np.min(np.abs(poles - 1)) < 1e-9  # integral action
    assert np.min(np.abs(poles + 0.7856)) < 1e-3  # the plant's zero
    assert d.integral_action and d.internally_stable
    assert_allclose(parts(d.Q)[0] / 1.0, [0.01641, -0.001349, -0.008632, 0.005043], rtol=2e-3)
    assert d.margins.gain_margin > 2 and 30 < d.margins.phase_margin_deg < 90


def test_design_with_a_stabilizing_baseline_gives_the_same_controller(paper_plant):
    T = target_from_poles([-3, -3], DT, 1)
    with_co = design(paper_plant, T, make_tf([0.05], [1, -0.5], DT))
    without = design(paper_plant, T)
    assert_allclose(freq_response(with_co.C, W), freq_response(without.C, W), rtol=1e-8)
    q = freq_response(with_co.Q, W)
    p, co, t = (freq_response(G, W) for G in (paper_plant, with_co.Co, T))
    assert_allclose(q, t * (1 + p * co) / p - co, rtol=1e-8)


def test_reduced_controller_keeps_integrator_and_stability(paper_design):
    red = reduce_controller(paper_design, 2)
    _, den, _ = parts(red.C)
    assert den.size - 1 == 2
    assert np.min(np.abs(np.roots(den) - 1)) < 1e-9
    assert red.internally_stable
    assert 0 < red.closed_loop_max_deviation < 0.05


def test_refuses_improper_q_and_states_minimum_delay():
    P = make_tf([0.5], [1, -0.5, 0], DT)  # two samples of delay
    with pytest.raises(DesignError, match="add at least 1 more sample"):
        design(P, target_from_poles([-3, -3], DT, delay=0))


def test_refuses_nonminimum_phase_plant_and_suggests_norm_optimal():
    P = make_tf([0.5, 0.9], [1, -0.9748, 0.3442], DT)  # zero at -1.8
    with pytest.raises(
        DesignError, match=r"zero on or outside the unit circle at z = -1.8.*norm-optimal"
    ):
        design(P, target_from_poles([-3, -3], DT, 1))


def test_refuses_unstable_plant_without_baseline():
    P = make_tf([0.5], [1, -1.1], DT)
    with pytest.raises(DesignError, match=r"plant is unstable \(pole at z = 1.1\) and Co = 0"):
        design(P, target_from_poles([-3, -3], DT, 1))


def test_refuses_baseline_that_does_not_stabilize():
    P = make_tf([0.5], [1, -1.1], DT)
    with pytest.raises(
        DesignError, match="does not stabilize the plant: closed-loop poles at z = 1.09"
    ):
        design(P, target_from_poles([-3, -3], DT, 1), make_tf([0.02], [1], DT))


def test_refuses_unstable_youla_parameter(paper_plant):
    Co = make_tf([0.1], [1, -1.05], DT)  # stabilizes P but is itself unstable
    with pytest.raises(DesignError, match=r"Youla parameter Q is unstable \(pole at z = 1.05\)"):
        design(paper_plant, target_from_poles([-3, -3], DT, 1), Co)


def test_refuses_loop_that_is_not_internally_stable():
    # Co stabilizes the unstable plant, but the target does not keep 1 - T = 0 at the
    # plant's pole: C cancels the unstable pole and the four maps expose it.
    P = make_tf([0.5], [1, -1.1], DT)
    with pytest.raises(DesignError, match=r"not internally stable: largest pole magnitudes .*1.1"):
        design(P, target_from_poles([-3, -3], DT, 1), make_tf([1.0], [1], DT))


def test_internal_stability_sees_hidden_unstable_cancellation():
    P = make_tf([0.5], [1, -1.1], DT)
    C = make_tf([1, -1.1], [1, 0.2], DT)  # cancels the plant's unstable pole
    stab = internal_stability(P, C)
    assert stab["PS"] == pytest.approx(1.1, rel=1e-9)
    assert stab["T"] < 1


def test_refuses_mismatched_sample_periods(paper_plant):
    with pytest.raises(DesignError, match="one sample period for every system"):
        design(paper_plant, target_from_poles([-3, -3], 0.01, 1))


def test_refuses_unstable_target(paper_plant):
    with pytest.raises(DesignError, match="target closed loop has poles on or outside"):
        design(paper_plant, make_tf([0.2], [1, -1.2, 0], DT))


def test_refuses_a_target_whose_sampling_zero_is_outside_the_unit_circle(paper_plant):
    # Three poles: the ZOH adds a sampling zero near -3.3, so L = 1/T would be unstable.
    with pytest.raises(DesignError, match=r"target closed loop has a zero .* z = -3.28"):
        design(paper_plant, target_from_poles([-3, -3, -3], DT, delay=0))


def test_refuses_systems_without_a_sample_period():
    P = make_tf([0.7902, 0.6208], [1, -0.9748, 0.3442], DT)
    T = target_from_poles([-3, -3], DT, 1)
    unspecified = control.TransferFunction([0.7902, 0.6208], [1, -0.9748, 0.3442], True)
    with pytest.raises(DesignError, match=r"sample period in seconds, found dt \{'P': True\}"):
        design(unspecified, T)
    continuous = control.TransferFunction([1.0], [1.0, 1.0])
    with pytest.raises(DesignError, match="sample period in seconds"):
        design(P, continuous)


def test_reduced_order_must_be_between_one_and_the_order_of_c(paper_design):
    for order in (0, -1, 5):
        with pytest.raises(DesignError, match=r"reduced order in 1\.\.4"):
            reduce_controller(paper_design, order)


def test_without_the_inverse_a_nonminimum_phase_plant_is_designed_keeping_its_zero():
    """What the norm-optimal law needs: T keeps the plant's zero, the loop stays stable."""
    P = make_tf([0.5, 0.9], [1, -0.9748, 0.3442], DT)  # zero at -1.8
    T0 = target_from_poles([-3, -3], DT, 1)
    d = design(P, T0, invert=False)
    assert_allclose(d.kept_zeros, [-1.8])
    assert d.internally_stable
    tn, td, _ = parts(d.T)
    assert_allclose(np.polyval(tn, 1) / np.polyval(td, 1), 1.0)  # unity DC gain
    assert relative_degree(d.T) == relative_degree(T0)
    assert_allclose(np.roots(tn), [-1.8, *np.roots(parts(T0)[0])], atol=1e-9)
    assert_allclose(freq_response(closed_loop(P, d.C), W), freq_response(d.T, W), atol=1e-8)


def test_a_plant_zero_at_one_cannot_hold_a_force():
    P = make_tf([0.5, -0.5], [1, -0.9748, 0.3442], DT)
    with pytest.raises(DesignError, match="zero at z = 1.*no static gain"):
        design(P, target_from_poles([-3, -3], DT, 1), invert=False)
