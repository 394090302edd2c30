"""The learning filter designed from the model (graspilc.tuning) and the prediction it
rests on (graspilc.convergence.predict), against what the code measures."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc import convergence, ilc, lti, tuning, youla
from graspilc.errors import DesignError
from graspilc.loop import force_reference
from graspilc.paper import paper_design

N = 90
NEW_USER = ((0.35, 0.12), (1.0, -1.2, 0.45), 0.02, (-5.0, -8.0))
"""The plant a new user tried: a fixed 2 Hz D left 11.5-13.8 N there."""


def _design(num, den, dt, poles):
    return youla.design(lti.make_tf(num, den, dt), youla.target_from_poles(poles, dt, 1))


def test_decaying_gain_schedule():
    d = paper_design()
    law = ilc.LearningLaw(d.L, gain=0.8, decay_from=2)
    assert [law.gain_at(j) for j in range(5)] == pytest.approx([0.8, 0.8, 0.4, 0.8 / 3, 0.2])
    e = np.linspace(0, 1, N)
    # the update after trial j is the constant-gain update with γ_j
    assert_allclose(
        law.update(np.zeros(N), e, 3), ilc.LearningLaw(d.L, gain=0.8 / 3).update(np.zeros(N), e)
    )
    with pytest.raises(DesignError, match="decay_from >= 0"):
        ilc.LearningLaw(d.L, decay_from=-1)


def test_prediction_equals_the_mean_and_spread_of_simulated_learning():
    """Mean and RMS of the error norm over 400 noisy runs of the code's own updates on the
    lifted loop (true gain 0.8, decaying γ, 3 Hz D) equal predict()'s within 3 %."""
    d = paper_design()
    r = force_reference(10.0, N, d.dt)
    D = ilc.lowpass(3.0, 2, d.dt)
    law = ilc.LearningLaw(d.L, D, 1.0, decay_from=2)
    true = convergence.closed_loop(d.P, d.C, 0.8)
    sigma, runs, K = 0.1, 400, 6
    pred = convergence.predict(law, true, r, K, sigma)
    Tl = lti.lifted(true, N)
    W = np.eye(N) - Tl
    rng = np.random.default_rng(0)
    uf = np.zeros((runs, N))
    rms = []
    for j in range(K + 1):
        e = (r - Tl @ r) - uf @ Tl.T - rng.standard_normal((runs, N)) * sigma @ W.T
        rms.append(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        uf = law.update(uf, e, j)
    assert_allclose(rms, pred.error_norms, rtol=0.03)
    assert pred.noise_free_norms[-1] < pred.error_norms[-1]


def test_design_chooses_no_fixed_2hz_d_on_the_new_users_plant():
    d = _design(*NEW_USER)
    r = force_reference(10.0, N, d.dt)
    ld = tuning.design_learning(
        d.P,
        d.C,
        d.L,
        r,
        noise_std_n=0.05,
        uncertainty=tuning.stated_uncertainty(0.3),
        iterations=10,
    )
    assert ld.acceptable and ld.warning() is None
    by = {(c.inverse, c.cutoff_hz, c.decay_from): c for c in ld.candidates}
    fixed = by[("exact", 2.0, None)]  # the old default: a predicted converged error of 10 N
    assert fixed.converged_n > 8.0
    assert ld.choice.converged_n < 1.0 and ld.choice.margin > 0.5
    # the default trade-off: the zero-phase inverse, the smoothest within 10 % of its best
    smooth = [c for c in ld.candidates if c.acceptable and c.inverse == "zero-phase"]
    least = min(c.converged_n for c in smooth)
    near = [c for c in smooth if c.converged_n <= 1.1 * least]
    assert ld.choice.inverse == "zero-phase" and ld.choice.converged_n <= 1.1 * least
    assert ld.choice.feedforward_roughness_n == min(c.feedforward_roughness_n for c in near)
    best = min(c.converged_n for c in ld.candidates if c.acceptable)
    alone = ld.error_alone if ld.error_alone is not None else ld.choice
    assert alone.converged_n == best


def test_design_says_when_nothing_is_acceptable_and_when_a_forced_setting_fails():
    d = paper_design()
    r = force_reference(10.0, N, d.dt)
    # a plant up to 2.5x the model's gain: the exact inverse overshoots everywhere
    bad = tuning.Uncertainty(
        0.0, [lti.make_tf(2.5 * np.array([0.7902, 0.6208]), [1, -0.9748, 0.3442], d.dt)], "test"
    )
    ld = tuning.design_learning(
        d.P, d.C, d.L, r, noise_std_n=0.05, uncertainty=bad, iterations=4, gain=1.0
    )
    assert not ld.acceptable
    assert "no candidate passes" in (ld.warning() or "")
    assert ld.choice.margin == max(c.margin for c in ld.candidates)
    forced = tuning.design_learning(
        d.P,
        d.C,
        d.L,
        r,
        noise_std_n=0.05,
        uncertainty=tuning.stated_uncertainty(0.3),
        iterations=6,
        cutoff_hz=0.3,
        decay_from=None,
        inverse="exact",
    )
    assert forced.forced and forced.candidates == []
    assert forced.choice.cutoff_hz == 0.3
    # a 0.3 Hz D removes most of what is learned: its bias is many newtons
    assert forced.choice.bias_n > 5.0


def test_fit_uncertainty_from_an_identification_log():
    """From a noisy log of a known ARX plant: the residual std is the noise, the true
    plant lies within the stated gain error, and the draws are stable plants."""
    rng = np.random.default_rng(4)
    a, b, sigma = [-0.9748, 0.3442], [0.7902, 0.6208], 0.05
    u = np.repeat(np.cumsum(rng.uniform(0.3, 1.0, 40)), 4)[:150]
    y = np.zeros_like(u)
    for k in range(2, u.size):
        y[k] = -a[0] * y[k - 1] - a[1] * y[k - 2] + b[0] * u[k - 1] + b[1] * u[k - 2]
    y = y + sigma * rng.standard_normal(u.size)
    from graspilc.sysid import fit_arx

    m = fit_arx(u, y, 2, 2, 1, 0.0568, method="batch")
    T = youla.target_from_poles([-3, -3], 0.0568, 1)
    unc, s = tuning.fit_uncertainty(u, y, m.theta, 2, 1, 0.0568, T)
    assert_allclose(s, sigma, rtol=0.2)
    assert tuning.MIN_GAIN_ERROR <= unc.gain_error < 0.5
    assert len(unc.plants) == tuning.COVARIANCE_DRAWS
    w = np.array([2 * np.pi * 0.3])
    true = abs(lti.freq_response(lti.make_tf(b, [1, *a], 0.0568), w)[0])
    est = abs(lti.freq_response(m.tf, w)[0])
    assert abs(true / est - 1) <= unc.gain_error


def _cli_json(*args):
    import json

    from typer.testing import CliRunner

    from graspilc.cli import app

    res = CliRunner().invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _simulate(num, den, dt, poles, *extra):
    """``graspilc simulate --json`` on the plant num/den (dt) with the closed-loop poles."""
    return _cli_json(
        "simulate",
        "--plant-num",
        ",".join(map(str, num)),
        "--plant-den",
        ",".join(map(str, den)),
        "--dt",
        str(dt),
        f"--poles={poles[0]},{poles[1]}",
        *extra,
    )


def test_simulate_defaults_reach_the_noise_floor_on_the_new_users_plant():
    """Default learning settings on P = (0.35z + 0.12)/(z² - 1.2z + 0.45), dt 0.02, poles
    -5, -8 (a fixed 2 Hz D ended at 11.5-13.8 N): at most 2 N, and within 1.5x of
    √2 σ √N plus the unreachable start; never above iteration 0."""
    (num, den, dt, poles) = NEW_USER
    out = _simulate(num, den, dt, poles)
    means = [it["error_norm_mean"] for it in out["iterations"]]
    sigma, n = 0.05, 90
    d = _design(num, den, dt, poles)
    r = force_reference(10.0, n, dt)
    start = float(np.linalg.norm((r - lti.lifted(d.T, n) @ r)[:2]))
    floor = np.sqrt(2) * sigma * np.sqrt(n) + start
    assert max(means[3:]) <= 2.0
    assert np.mean(means[3:]) <= 1.5 * floor
    assert means[-1] < means[0]
    # no 2 Hz D on this fast loop (25 Hz Nyquist): at most one that trims what T cannot follow
    assert out["learning"]["choice"]["cutoff_hz"] in (None, 8.0, 6.0)
    # the command held at contact (a cable finger cannot push) puts the last iterations up
    # to 2x above the linear prediction, which simulate says
    predicted = [it["predicted_error_norm"] for it in out["iterations"]]
    assert all(m <= 2.0 * p for m, p in zip(means, predicted, strict=True))
    assert all(
        w.startswith("the measured error rises above the prediction") for w in out["warnings"]
    )


@pytest.mark.parametrize(
    "plant",
    [
        ((0.7902, 0.6208), (1.0, -0.9748, 0.3442), 0.0568, (-3.0, -3.0)),
        ((1.5, -0.86), (1.0, -0.99, 0.26), 0.0568, (-3.0, -3.0)),
    ],
)
def test_simulate_defaults_never_end_above_iteration_0(plant):
    num, den, dt, poles = plant
    out = _simulate(num, den, dt, poles, "--runs", "3", "--iterations", "6", "--plant-error", "0.3")
    assert out["learning"]["acceptable"]
    means = [it["error_norm_mean"] for it in out["iterations"]]
    assert max(means[1:]) < means[0]
    assert means[-1] < 0.2 * means[0]


def test_design_reports_the_learning_filter_choice():
    out = _cli_json(
        "design",
        "--plant-num",
        "0.35,0.12",
        "--plant-den",
        "1,-1.2,0.45",
        "--dt",
        "0.02",
        "--poles=-5,-8",
    )
    lrn = out["learning"]
    assert lrn["choice"]["cutoff_hz"] in (None, 8.0, 6.0) and lrn["acceptable"]
    assert len(lrn["candidates"]) == len(tuning.INVERSES) * 3 * (1 + len(tuning.CUTOFFS_HZ))
    forced = _cli_json("design", "--cutoff-hz", "2", "--constant-gain", "--inverse", "exact")
    assert forced["learning"]["forced"] and forced["learning"]["choice"]["cutoff_hz"] == 2.0
    # on the paper's plant a fixed 2 Hz D leaves a bias of about 3-4 N on an ideal hand
    assert forced["learning"]["choice"]["predicted_bias_n"] > 3.0


def test_simulate_names_what_the_linear_prediction_leaves_out():
    """A plant four times the paper's gain: one 0.1-degree servo step is 1.5 N; a plant
    zero at -0.96: C rings there. Both are named; the paper's plant names nothing."""
    from graspilc.studies import plant_causes

    dt = 0.0568

    def causes(num):
        return plant_causes(_design(num, (1.0, -0.9748, 0.3442), dt, (-3.0, -3.0)), 0.1)

    assert causes((0.7902, 0.6208)) == []
    (step,) = causes((3.16, 2.48))
    assert "one servo step (0.1 degrees) is 1.5 N" in step
    (ring,) = causes((0.5, 0.48))
    assert "C has a pole at z = (-0.96" in ring


PAPER_CHOICE = {
    "margin": 0.3969244821631891,
    "predicted_initial_n": 32.195197161712926,
    "predicted_converged_n": 1.148610959573478,
    "predicted_bias_n": 0.8961678071669329,
    "noise_amplification": 1.205982705198647,
    "predicted_feedforward_roughness_n": 4.802697287145835,
    "predicted_command_roughness_ratio": 2.517989467892858,
}
"""`graspilc design` with its defaults, as main computed it before the prediction kept its
lifted matrices and traced the covariance through Gram matrices (same numbers to 1e-12)."""
PAPER_CANDIDATES = {  # index: (margin, initial, converged, noise amp., ff and cmd roughness)
    0: (
        0.603152801215937,
        32.195197161712926,
        1.0845575715068587,
        1.4328402248559378,
        72.02581289961438,
        10.539448518418983,
    ),
    13: (
        0.6066232497108138,
        32.195197161712926,
        3.8552319021378167,
        1.2075600315031234,
        2.681694434998045,
        2.5021585474760077,
    ),
    41: (
        0.6480010245983527,
        32.195197161712926,
        6.268040691902248,
        1.0600633848455965,
        1.3885882520924415,
        2.124912531136389,
    ),
}


def test_design_of_the_paper_plant_keeps_its_numbers():
    dt = 0.0568
    plant = lti.make_tf((0.7902, 0.6208), (1.0, -0.9748, 0.3442), dt)
    d = youla.design(plant, youla.target_from_poles((-3.0, -3.0), dt, 1))
    r = force_reference(10.0, N, dt, 0.5)
    for _ in range(2):  # the second design reuses what the first one lifted
        ld = tuning.design_learning(
            d.P, d.C, d.L, r, noise_std_n=0.05, uncertainty=tuning.stated_uncertainty(0.3)
        )
        out = ld.as_dict()
        assert out["choice"]["describe"] == "zero-phase inverse of T, D 6 Hz, constant γ"
        assert out["error_alone"]["describe"] == "L = 1/T, no D, γ decaying from update 3"
        assert_allclose(out["error_alone"]["predicted_converged_n"], 0.9473130322575823, 1e-9)
        for key, value in PAPER_CHOICE.items():
            assert_allclose(out["choice"][key], value, rtol=1e-9, err_msg=key)
        assert len(out["candidates"]) == 42
        for i, pinned in PAPER_CANDIDATES.items():
            c = out["candidates"][i]
            got = [
                c[k]
                for k in (
                    *list(PAPER_CHOICE)[:2],
                    "predicted_converged_n",
                    "noise_amplification",
                    "predicted_feedforward_roughness_n",
                    "predicted_command_roughness_ratio",
                )
            ]
            assert_allclose(got, pinned, rtol=1e-9, err_msg=str(i))


PTYPE_NORMS = [
    30.31833124196237,
    24.80302337800164,
    22.442453279877583,
    21.546440850289663,
    21.365313941746745,
]
INPUT_NOISE_NORMS = [
    30.38537066917621,
    5.251197633479613,
    2.9498707993309865,
    2.6840357667387083,
    2.5681084736228343,
]
INPUT_NOISE_ROUGHNESS = [
    0.0,
    4.480455171952974,
    4.942848861224468,
    4.051583840772685,
    3.643487808416637,
]


def test_prediction_of_other_laws_and_input_noise_as_before():
    """The laws that are not the paper's are lifted at every update, and the servo's input
    noise still enters the covariance (numbers of main, before the prediction kept its
    lifted matrices)."""
    d = paper_design()
    r = force_reference(10.0, N, d.dt)
    true = convergence.closed_loop(d.P, d.C, 0.8)
    p = convergence.predict(ilc.PTypeLaw(0.5, 1), true, r, 4, 0.05)
    assert_allclose(p.error_norms, PTYPE_NORMS, rtol=1e-9)
    law = ilc.LearningLaw(d.L, ilc.lowpass(3.0, 2, d.dt), 1.0, decay_from=2)
    ps = lti.make_tf(*youla.closed_loop_maps(d.P, d.C)["PS"], d.dt)
    q = convergence.predict(law, true, r, 4, 0.05, input_noise=([ps], 0.1))
    assert_allclose(q.error_norms, INPUT_NOISE_NORMS, rtol=1e-9)
    assert_allclose(q.feedforward_roughness, INPUT_NOISE_ROUGHNESS, rtol=1e-9)
