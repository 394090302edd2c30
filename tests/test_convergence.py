"""The lifted and frequency-domain analysis of a learning law against what it iterates."""

from __future__ import annotations

import io

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc import convergence, ilc
from graspilc.errors import ConvergenceError, DesignError
from graspilc.hands.lti import UNLIMITED, LtiHandBatch
from graspilc.lti import freq_response, lifted, make_tf, parts
from graspilc.youla import design, target_from_poles

DT = 0.0568
N = 90
R = np.full(N, 10.0)
IDEAL = {"servo_resolution_deg": 0.0, "limits": UNLIMITED, "sensor": None}


def iterate(law, true_loop, reference, iterations):
    """Errors of trials 0..iterations on the lifted true loop (uf = 0 first)."""
    Tl = lifted(true_loop, reference.size)
    uf = np.zeros_like(reference)
    out = []
    for _ in range(iterations + 1):
        e = reference - Tl @ (reference + uf)
        out.append(e)
        uf = law.update(uf, e)
    return np.array(out)


def plateau_ratio(errors, converged, first=3, last=10):
    """Geometric mean of ||e_{j+1} - e*|| / ||e_j - e*|| over iterations first..last."""
    n = np.linalg.norm(errors - converged, axis=1)
    return float((n[last] / n[first]) ** (1.0 / (last - first)))


def test_nominal_model_removes_the_reachable_error_in_one_iteration(paper_design):
    d = paper_design
    law = ilc.LearningLaw(d.L)
    errors = iterate(law, d.T, R, 1)
    assert np.max(np.abs(errors[1, 2:])) < 1e-6 * 10.0
    assert_allclose(errors[1, :2], errors[0, :2])  # the delay makes these unreachable
    a = convergence.analyze(law, d.T, N)
    assert np.max(np.abs(a.predicted_errors(R, 1)[1, 2:])) < 1e-6 * 10.0


@pytest.mark.parametrize("gain_error", [0.7, 1.3])
def test_contraction_under_plant_gain_error_matches_the_analysis(paper_design, gain_error):
    d = paper_design
    law = ilc.LearningLaw(d.L)
    true_loop = convergence.closed_loop(d.P, d.C, gain_error)
    a = convergence.analyze(law, true_loop, N)
    errors = iterate(law, true_loop, R, 10)
    # the analysis reproduces the iterates of the code it lifted
    assert_allclose(a.predicted_errors(R, 10), errors, rtol=0, atol=1e-8)
    measured = plateau_ratio(errors, a.converged_error(R))
    # The first Markov parameter of L T_true is the gain ratio, so ρ(M) = |1 - g| exactly;
    # over ten iterations of a 90-sample trial the error contracts at the long-trial rate
    # sup|1 - L T_true| instead (ρ is only reached after many more iterations than N).
    assert a.spectral_radius == pytest.approx(abs(1 - gain_error), abs=1e-9)
    assert measured == pytest.approx(a.frequency_bound, rel=0.10)
    assert a.spectral_radius < measured < a.max_singular_value


def test_zero_phase_d_counts_as_its_magnitude_squared(paper_design):
    d = paper_design
    D = ilc.lowpass(1.2, 2, DT)
    law = ilc.LearningLaw(d.L, D)
    true_loop = convergence.closed_loop(d.P, d.C, 1.3)
    n = 1500
    Tl = lifted(true_loop, n)
    f_hz = 1.2  # |D| = 0.707, |D|² = 0.5 here
    w = 2 * np.pi * f_hz
    k = np.arange(n)
    v = np.sin(w * DT * k)
    out = law.update(v, -Tl @ v)  # the uf-iteration map applied to a sinusoid
    mid = slice(500, 1000)
    basis = np.column_stack([np.sin(w * DT * k[mid]), np.cos(w * DT * k[mid])])
    coef = np.linalg.lstsq(basis, out[mid], rcond=None)[0]
    measured_gain = float(np.hypot(*coef))
    one_minus = abs(1 - freq_response(d.L, [w])[0] * freq_response(true_loop, [w])[0])
    d_mag = abs(freq_response(D, [w])[0])
    a = convergence.analyze(law, true_loop, N)
    predicted = float(np.interp(w, a.omega_rad_s, np.abs(a.frequency_map)))
    assert measured_gain == pytest.approx(d_mag**2 * one_minus, rel=0.02)
    assert predicted == pytest.approx(measured_gain, rel=0.02)
    assert measured_gain < 0.75 * d_mag * one_minus  # |D| alone would be 41% too large


def test_low_pass_d_makes_an_unmodelled_sample_of_delay_converge(paper_design):
    d = paper_design
    pn, pd, _ = parts(d.P)
    delayed = convergence.closed_loop(make_tf(pn, np.append(pd, 0.0), DT), d.C)
    bare = ilc.LearningLaw(d.L)
    a_bare = convergence.analyze(bare, delayed, N)
    errors = iterate(bare, delayed, R, 12)
    n = np.linalg.norm(errors, axis=1)
    assert a_bare.frequency_bound > 1.9
    assert (n[12] / n[8]) ** 0.25 == pytest.approx(a_bare.frequency_bound, rel=0.10)
    filtered = ilc.LearningLaw(d.L, ilc.lowpass(1.0, 2, DT))
    a = convergence.analyze(filtered, delayed, N)
    assert a.spectral_radius < 0.5
    errors = iterate(filtered, delayed, R, 12)
    measured = plateau_ratio(errors, a.converged_error(R), first=4, last=12)
    assert measured == pytest.approx(a.spectral_radius, rel=0.10)


@pytest.mark.parametrize("gain_error", [0.7, 1.3])
def test_model_hand_follows_the_lifted_prediction(paper_design, gain_error):
    """The ideal model hand is the linear loop: its errors are the analysis' prediction."""
    d = paper_design
    law = ilc.LearningLaw(d.L, ilc.lowpass(3.0, 2, DT))
    hands = LtiHandBatch(d.P, [0], plant_gain_error=gain_error, **IDEAL)
    uf = np.zeros((1, N))
    errors = []
    for _ in range(6):
        trial = hands.run_trial(d.C, R, uf)
        assert np.min(trial.servo_deg + trial.contact_deg[:, None]) > hands.contact_deg[0]
        errors.append(trial.error_n[0])
        uf = law.update(uf, trial.error_n)
    a = convergence.analyze(law, convergence.closed_loop(d.P, d.C, gain_error), N)
    assert_allclose(
        np.array(errors), a.predicted_errors(R, 5, initial_error=errors[0]), rtol=0, atol=1e-8
    )


def test_noise_amplification_white_and_through_the_loop(paper_design):
    d = paper_design
    a = convergence.analyze(ilc.LearningLaw(d.L), d.T, N)
    # γ = 1, D = 1: e_j = Z n_{j-1} - n_j, Z dropping the 2 unreachable samples
    assert a.noise_amplification_white == pytest.approx(np.sqrt((2 * N - 2) / N), rel=1e-9)
    law = ilc.LearningLaw(d.L, ilc.lowpass(3.0, 2, DT))
    a = convergence.analyze(law, d.T, N)
    sigma = 0.02  # well below the 0.15 N between the first contact force and the threshold
    runs = 400
    clean = LtiHandBatch(d.P, [0], **IDEAL)
    noisy = LtiHandBatch(d.P, list(range(runs)), noise_std_n=sigma, **IDEAL)
    uf_c, uf_n = np.zeros((1, N)), np.zeros((runs, N))
    dev = []
    for j in range(7):
        tc, tn = clean.run_trial(d.C, R, uf_c), noisy.run_trial(d.C, R, uf_n)
        assert np.all(tn.contact_deg == tc.contact_deg)  # same grasp, only the noise differs
        if j >= 2:
            dev.append(tn.error_n - tc.error_n)
        uf_c, uf_n = law.update(uf_c, tc.error_n), law.update(uf_n, tn.error_n)
    measured = np.sqrt(np.mean(np.sum(np.concatenate(dev) ** 2, axis=1))) / (sigma * np.sqrt(N))
    assert measured == pytest.approx(a.noise_amplification, rel=0.05)
    assert a.converged_error_norm(R, sigma) > a.converged_error_norm(R, 0.0)


def test_norm_optimal_error_never_increases_also_non_minimum_phase(paper_design):
    P_nmp = make_tf([-0.3, 0.5], [1.0, -1.2, 0.4], DT)
    with pytest.raises(DesignError, match="norm-optimal"):
        design(P_nmp, target_from_poles([-3, -3], DT, delay=1))
    C = make_tf([0.15, 0.0], [1.0, -1.0], DT)
    T_nmp = convergence.closed_loop(P_nmp, C)
    assert np.max(np.abs(np.roots(parts(T_nmp)[1]))) < 1
    for model in (paper_design.T, T_nmp):
        for rho in (0.0, 1e-3):
            law = ilc.NormOptimalLaw(model, N, input_weight=rho, step_weight=1e-3)
            n = np.linalg.norm(iterate(law, model, R, 30), axis=1)
            assert np.all(np.diff(n) <= 1e-12 * n[0])
            assert n[-1] < 0.9 * n[0]  # and it does learn


def test_no_learning_keeps_the_feedback_error(paper_design):
    a = convergence.analyze(ilc.NoLearning(), paper_design.T, N)
    assert a.spectral_radius == pytest.approx(1.0)
    assert_allclose(a.converged_error(R), R - lifted(paper_design.T, N) @ R, atol=1e-12)


def test_diverging_iteration_has_no_converged_error(paper_design):
    d = paper_design
    a = convergence.analyze(ilc.LearningLaw(d.L), convergence.closed_loop(d.P, d.C, 3.0), N)
    assert a.spectral_radius == pytest.approx(2.0, abs=1e-9)
    with pytest.raises(ConvergenceError, match="does not converge"):
        a.converged_error(R)
    assert np.isnan(a.noise_amplification)


def test_analyze_refuses_a_nonlinear_law(paper_design):
    class Clipped(ilc.LearningLaw):
        def update(self, feedforward, error):
            return np.clip(super().update(feedforward, error), -0.5, 0.5)

    with pytest.raises(ConvergenceError, match="not linear"):
        convergence.analyze(Clipped(paper_design.L), paper_design.T, 30)


def test_plot_returns_figure_and_axes(paper_design):
    a = convergence.analyze(
        ilc.LearningLaw(paper_design.L, ilc.lowpass(2.0, 2, DT)),
        convergence.closed_loop(paper_design.P, paper_design.C, 1.3),
        N,
    )
    fig, ax = a.plot()
    assert len(ax.lines) == 3
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue()[:4] == b"\x89PNG"


def test_schedules_sharing_their_first_updates_predict_as_each_alone() -> None:
    """A decaying schedule predicted after the constant one (whose first updates it shares,
    kept in convergence._STATES) predicts exactly what it predicts cold."""
    dt = 0.0568
    d = design(
        make_tf([0.7902, 0.6208], [1, -0.9748, 0.3442], dt), target_from_poles((-3, -3), dt, 1)
    )
    loops = [convergence.closed_loop(d.P, d.C, g) for g in (0.7, 1.0, 1.3)]
    r = np.minimum(np.arange(90) / 9.0, 1.0) * 10.0
    D = ilc.lowpass(4.0, 2, dt)
    constant = ilc.LearningLaw(d.L, D, 1.0)
    decaying = ilc.LearningLaw(d.L, D, 1.0, decay_from=3)

    def norms(law: ilc.LearningLaw) -> list[list[float]]:
        preds = convergence.predict(law, loops, r, 6, 0.05)
        assert isinstance(preds, list)
        return [p.error_norms.tolist() + p.feedforward_roughness.tolist() for p in preds]

    convergence._LIFTED.clear()
    convergence._STATES.clear()
    cold = norms(decaying)
    convergence._LIFTED.clear()
    convergence._STATES.clear()
    norms(constant)
    shared = len(convergence._STATES._arrays)
    assert shared == 3 * 6  # every state of the constant schedule, per loop
    assert norms(decaying) == cold
    assert len(convergence._STATES._arrays) == shared + 3 * 3  # three updates differ
