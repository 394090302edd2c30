"""Learning laws, their lifted and frequency-domain analysis, the guard and the study."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc import ilc, loop, studies
from graspilc.errors import ConvergenceError, DataError, DesignError
from graspilc.hands.base import SafetyLimits
from graspilc.hands.lti import UNLIMITED, LtiHand, LtiHandBatch
from graspilc.lti import dc_gain, freq_response, lifted, make_tf, parts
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


# ------------------------------------------------------------------ filters and laws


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


# ------------------------------------------------------------------ convergence


def test_nominal_model_removes_the_reachable_error_in_one_iteration(paper_design):
    d = paper_design
    law = ilc.LearningLaw(d.L)
    errors = iterate(law, d.T, R, 1)
    assert np.max(np.abs(errors[1, 2:])) < 1e-6 * 10.0
    assert_allclose(errors[1, :2], errors[0, :2])  # the delay makes these unreachable
    a = ilc.analyze(law, d.T, N)
    assert np.max(np.abs(a.predicted_errors(R, 1)[1, 2:])) < 1e-6 * 10.0


@pytest.mark.parametrize("gain_error", [0.7, 1.3])
def test_contraction_under_plant_gain_error_matches_the_analysis(paper_design, gain_error):
    d = paper_design
    law = ilc.LearningLaw(d.L)
    true_loop = ilc.closed_loop(d.P, d.C, gain_error)
    a = ilc.analyze(law, true_loop, N)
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
    true_loop = ilc.closed_loop(d.P, d.C, 1.3)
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
    a = ilc.analyze(law, true_loop, N)
    predicted = float(np.interp(w, a.omega_rad_s, np.abs(a.frequency_map)))
    assert measured_gain == pytest.approx(d_mag**2 * one_minus, rel=0.02)
    assert predicted == pytest.approx(measured_gain, rel=0.02)
    assert measured_gain < 0.75 * d_mag * one_minus  # |D| alone would be 41% too large


def test_low_pass_d_makes_an_unmodelled_sample_of_delay_converge(paper_design):
    d = paper_design
    pn, pd, _ = parts(d.P)
    delayed = ilc.closed_loop(make_tf(pn, np.append(pd, 0.0), DT), d.C)
    bare = ilc.LearningLaw(d.L)
    a_bare = ilc.analyze(bare, delayed, N)
    errors = iterate(bare, delayed, R, 12)
    n = np.linalg.norm(errors, axis=1)
    assert a_bare.frequency_bound > 1.9
    assert (n[12] / n[8]) ** 0.25 == pytest.approx(a_bare.frequency_bound, rel=0.10)
    filtered = ilc.LearningLaw(d.L, ilc.lowpass(1.0, 2, DT))
    a = ilc.analyze(filtered, delayed, N)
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
    a = ilc.analyze(law, ilc.closed_loop(d.P, d.C, gain_error), N)
    assert_allclose(
        np.array(errors), a.predicted_errors(R, 5, initial_error=errors[0]), rtol=0, atol=1e-8
    )


def test_noise_amplification_white_and_through_the_loop(paper_design):
    d = paper_design
    a = ilc.analyze(ilc.LearningLaw(d.L), d.T, N)
    # γ = 1, D = 1: e_j = Z n_{j-1} - n_j, Z dropping the 2 unreachable samples
    assert a.noise_amplification_white == pytest.approx(np.sqrt((2 * N - 2) / N), rel=1e-9)
    law = ilc.LearningLaw(d.L, ilc.lowpass(3.0, 2, DT))
    a = ilc.analyze(law, d.T, N)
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
    T_nmp = ilc.closed_loop(P_nmp, C)
    assert np.max(np.abs(np.roots(parts(T_nmp)[1]))) < 1
    for model in (paper_design.T, T_nmp):
        for rho in (0.0, 1e-3):
            law = ilc.NormOptimalLaw(model, N, input_weight=rho, step_weight=1e-3)
            n = np.linalg.norm(iterate(law, model, R, 30), axis=1)
            assert np.all(np.diff(n) <= 1e-12 * n[0])
            assert n[-1] < 0.9 * n[0]  # and it does learn


def test_no_learning_keeps_the_feedback_error(paper_design):
    a = ilc.analyze(ilc.NoLearning(), paper_design.T, N)
    assert a.spectral_radius == pytest.approx(1.0)
    assert_allclose(a.converged_error(R), R - lifted(paper_design.T, N) @ R, atol=1e-12)


def test_diverging_iteration_has_no_converged_error(paper_design):
    d = paper_design
    a = ilc.analyze(ilc.LearningLaw(d.L), ilc.closed_loop(d.P, d.C, 3.0), N)
    assert a.spectral_radius == pytest.approx(2.0, abs=1e-9)
    with pytest.raises(ConvergenceError, match="does not converge"):
        a.converged_error(R)
    assert np.isnan(a.noise_amplification)


def test_analyze_refuses_a_nonlinear_law(paper_design):
    class Clipped(ilc.LearningLaw):
        def update(self, feedforward, error):
            return np.clip(super().update(feedforward, error), -0.5, 0.5)

    with pytest.raises(ConvergenceError, match="not linear"):
        ilc.analyze(Clipped(paper_design.L), paper_design.T, 30)


def test_plot_returns_figure_and_axes(paper_design):
    a = ilc.analyze(
        ilc.LearningLaw(paper_design.L, ilc.lowpass(2.0, 2, DT)),
        ilc.closed_loop(paper_design.P, paper_design.C, 1.3),
        N,
    )
    fig, ax = a.plot()
    assert len(ax.lines) == 3
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue()[:4] == b"\x89PNG"


# ------------------------------------------------------------------ guard


def test_guard_trips_on_three_times_the_plant_gain_and_keeps_the_best(paper_design):
    d = paper_design
    law = ilc.LearningLaw(d.L)
    # the rig's realism; the reflex is set above the FSR's full scale so that no trial
    # faults and the guard is the only protection
    hand = LtiHand(
        d.P, seed=1, noise_std_n=0.05, plant_gain_error=3.0, limits=SafetyLimits(force_limit_n=25.0)
    )
    guard = ilc.DivergenceGuard(growth=0.05, patience=2)
    uf = np.zeros(N)
    seen = []
    for _ in range(10):
        log = loop.run_trial(hand, [0], [d.C], R, uf)
        assert log.ok
        norm = float(np.linalg.norm(log.error_n[0]))
        seen.append((norm, uf.copy()))
        if not guard.observe(norm, uf):
            break
        uf = law.update(uf, log.error_n[0])
    assert guard.tripped
    assert len(seen) == 3  # two consecutive increases after the first trial
    best = min(range(len(seen)), key=lambda j: seen[j][0])
    assert guard.best_iteration == best == 0
    assert_allclose(guard.best_feedforward, seen[best][1], atol=0)
    assert "grew by more than 5% for 2 consecutive iterations" in guard.reason
    assert "keeping the feedforward of iteration 0" in guard.reason
    assert not guard.observe(0.0, np.zeros(N))  # stays tripped


def test_guard_state_round_trips_through_json_and_resumes():
    norms = [10.0, 6.0, 7.0, 6.5, 7.0, 7.5, 9.0]
    ffs = [np.full(3, float(j)) for j in range(len(norms))]
    straight = ilc.DivergenceGuard()
    for n, f in zip(norms, ffs, strict=True):
        straight.observe(n, f)
    resumed = ilc.DivergenceGuard()
    for n, f in zip(norms[:4], ffs[:4], strict=True):
        resumed.observe(n, f)
    resumed = ilc.DivergenceGuard.from_dict(json.loads(json.dumps(resumed.to_dict())))
    for n, f in zip(norms[4:], ffs[4:], strict=True):
        resumed.observe(n, f)
    assert straight.tripped and resumed.tripped
    assert resumed.to_dict() == straight.to_dict()
    assert straight.best_iteration == 1
    with pytest.raises(DataError, match="to_dict"):
        ilc.DivergenceGuard.from_dict({"growth": 0.05})


# ------------------------------------------------------------------ study


def test_study_is_reproducible_and_reports_the_json_form():
    kw = {
        "runs": 20,
        "iterations": 3,
        "seed": 4,
        "noise_std_n": 0.05,
        "plant_error": 0.3,
        "law": "norm-optimal",
        "servo_resolution_deg": 0.1,
    }
    a, b = studies.study(**kw), studies.study(**kw)
    assert_allclose(a.error_norms, b.error_norms, atol=0)
    out = a.as_dict()
    assert [it["index"] for it in out["iterations"]] == [0, 1, 2, 3]
    assert set(out["analysis"]) >= {"spectral_radius", "max_singular_value", "frequency_bound"}
    assert np.all((a.plant_gains >= 0.7) & (a.plant_gains <= 1.3))
    # learning lowers the mean error norm on the realistic hand
    assert out["iterations"][3]["error_norm_mean"] < 0.75 * out["iterations"][0]["error_norm_mean"]
    json.dumps(out)


def test_make_law_names_every_law(paper_design):
    d = paper_design
    assert isinstance(ilc.make_law("p-type", d.L, d.T, N), ilc.PTypeLaw)
    assert ilc.make_law("p-type", d.L, d.T, N).delay == 2  # type: ignore[attr-defined]
    with pytest.raises(DataError, match="paper, p-type"):
        ilc.make_law("fast", d.L, d.T, N)  # type: ignore[arg-type]
