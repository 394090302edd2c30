import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from graspilc.errors import DataError, IdentificationError
from graspilc.sysid import (
    ArxModel,
    fit_arx,
    fit_arx_delay,
    fit_oe,
    fit_oe_delay,
    load_csv,
    model_problems,
    trim_to_contact,
    validation_fit_percent,
)

DT = 0.0568
TRUE_A = np.array([-1.2, 0.5])  # poles 0.6 ± 0.37j: a stable, underdamped force response
TRUE_B = np.array([0.4, 0.25])


def arx_data(n: int, noise: float, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """ARX data with white equation noise, for which least squares is unbiased."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.choice([-1.0, 1.0], size=n // 4), 4)  # PRBS held 4 samples
    e = rng.normal(0.0, noise, size=u.size)
    y = scipy.signal.lfilter(np.concatenate([[0], TRUE_B]), np.concatenate([[1], TRUE_A]), u)
    y += scipy.signal.lfilter([1], np.concatenate([[1], TRUE_A]), e)
    return u, y


@pytest.mark.parametrize("method", ["batch", "rls"])
def test_recovers_known_arx_system_from_noisy_data(method):
    # Noise std 0.02 on N = 2000 samples with unit-power input: the LS parameter standard
    # deviation is about 0.02/sqrt(2000) ~ 5e-4, so 5e-3 is a 10-sigma tolerance.
    u, y = arx_data(2000, 0.02)
    model = fit_arx(u, y, 2, 2, 1, DT, method=method)
    assert_allclose(model.theta, np.concatenate([TRUE_A, TRUE_B]), atol=5e-3)
    assert model.fit_percent(u, y, "simulation") > 95
    assert model.fit_percent(u, y, "one_step") > 95


def test_rls_with_large_initial_covariance_converges_to_batch():
    u, y = arx_data(1000, 0.05, seed=3)
    rls = fit_arx(u, y, method="rls", initial_covariance=1e6)
    batch = fit_arx(u, y, method="batch")
    assert_allclose(rls.theta, batch.theta, atol=1e-4)
    assert rls.history.shape == (len(y) - 2, 4)
    assert_allclose(rls.history[-1], rls.theta)


def test_forgetting_tracks_a_gain_change():
    u1, y1 = arx_data(800, 0.0, seed=4)
    u2, y2 = arx_data(800, 0.0, seed=5)
    y2 = 2.0 * y2  # the plant gain doubles halfway
    u, y = np.concatenate([u1, u2]), np.concatenate([y1, y2])
    slow = fit_arx(u, y, method="rls", forgetting=1.0)
    fast = fit_arx(u, y, method="rls", forgetting=0.97)
    assert_allclose(fast.theta[2:], 2 * TRUE_B, rtol=0.02)
    assert abs(slow.theta[2] - 2 * TRUE_B[0]) > 0.05


def test_transfer_function_has_descending_coefficients_and_period():
    model = ArxModel(2, 2, 1, DT, np.array([-0.9748, 0.3442, 0.7902, 0.6208]))
    assert_allclose(model.num, [0.7902, 0.6208])
    assert_allclose(model.den, [1, -0.9748, 0.3442])
    assert model.tf.dt == DT


def test_trim_to_contact_starts_at_first_sample_above_threshold():
    u = np.array([10.0, 11.0, 12.0, 13.0, 14.0])
    y = np.array([0.0, 0.1, 0.25, 1.0, 2.0])
    ur, yr, k = trim_to_contact(u, y, 0.2)
    assert k == 2
    assert_allclose(ur, [0.0, 1.0, 2.0])
    assert_allclose(yr, [0.25, 1.0, 2.0])
    with pytest.raises(DataError, match="no sample has a force above the contact threshold 5"):
        trim_to_contact(u, y, 5.0)


def test_too_short_and_constant_input_are_refused():
    with pytest.raises(IdentificationError, match="needs at least 10 samples"):
        fit_arx(np.arange(5.0), np.arange(5.0))
    with pytest.raises(IdentificationError, match="servo position is constant"):
        fit_arx(np.ones(50), np.arange(50.0))
    with pytest.raises(DataError, match="NaN or infinite value at sample 3"):
        fit_arx(np.array([0, 1, 2, np.nan, 4.0] * 4), np.arange(20.0))


def write(tmp_path, text: str):
    p = tmp_path / "log.csv"
    p.write_text(text)
    return p


def test_load_csv_reads_time_servo_force(tmp_path):
    rows = "\n".join(f"{k * DT:.4f},{k},{0.5 * k}" for k in range(10))
    log = load_csv(write(tmp_path, "time_s,servo_deg,force_n\n" + rows))
    assert log.dt == pytest.approx(DT, rel=1e-3)
    assert_allclose(log.servo_deg, np.arange(10.0))


def test_load_csv_with_sample_index_uses_given_period(tmp_path):
    log = load_csv(write(tmp_path, "sample,u,y\n0,1,2\n1,2,3\n2,3,4\n"), dt=0.01)
    assert log.dt == 0.01


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "time_s,angle,force_n\n0,1,2\n",
            r"expected a servo column.*found columns \['time_s', 'angle', 'force_n'\]",
        ),
        ("servo,force\n1,2\n", r"expected a time column"),
        ("time_s,servo,force\n0,1,2\n0.0568,abc,3\n", r"line 3: expected three numbers"),
        ("time_s,servo,force\n0,1,2\n0.0568,nan,3\n", r"line 3: NaN or infinite"),
        (
            "time_s,servo,force\n0,1,2\n0.0568,1,2\n0.2,1,2\n0.2568,1,2\n",
            r"expected uniform sampling",
        ),
        ("sample,servo,force\n0,1,2\n2,1,2\n", r"consecutive sample indices"),
    ],
)
def test_bad_csv_is_refused_with_its_reason(tmp_path, text, message):
    with pytest.raises(DataError, match=message):
        load_csv(write(tmp_path, text))


def test_csv_messages_name_the_file_lines_and_refuse_contradictions(tmp_path):
    text = "time_s,servo,force\n0,1,2\n0.0568,1,2\n\n0.1136,1,2\n0.2,1,2\n0.2568,1,2\n"
    with pytest.raises(DataError, match="worst between lines 5 and 6"):
        load_csv(write(tmp_path, text))
    good = "time_s,servo,force\n" + "\n".join(f"{k * DT:.4f},1,2" for k in range(5))
    with pytest.raises(DataError, match="time column gives a period of 0.0568 s, but dt = 0.01"):
        load_csv(write(tmp_path, good), dt=0.01)
    with pytest.raises(DataError, match="positive sample period"):
        load_csv(write(tmp_path, "sample,u,y\n0,1,2\n1,2,3\n"), dt=-1)
    binary = tmp_path / "log.bin"
    binary.write_bytes(b"time_s,servo,force\n\xff\xfe\x00")
    with pytest.raises(DataError, match="not UTF-8 text"):
        load_csv(binary)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_the_input_delay_is_identified_by_fit_despite_a_force_offset(delay):
    """A staircase that stops rising, as the identification grasp's, plus a force offset."""
    rng = np.random.default_rng(delay)
    u = np.concatenate([np.repeat(np.cumsum(rng.uniform(0.3, 1.0, 6)), 5), np.full(100, 4.0)])
    b = np.concatenate([np.zeros(delay), TRUE_B])
    y = scipy.signal.lfilter(b, np.concatenate([[1], TRUE_A]), u) + 1.5
    y += rng.normal(0.0, 0.02, u.size)
    model, fits = fit_arx_delay(u, y, 2, 2, dt=DT)
    assert model.nk == delay
    assert max(fits, key=fits.__getitem__) == delay
    assert fits[delay] > 95.0
    assert_allclose(model.num.size + delay, model.den.size)  # P = z^-nk B/A


def test_delays_below_one_sample_are_refused():
    u, y = arx_data(200, 0.01)
    with pytest.raises(IdentificationError, match="delays of 1 sample or more"):
        fit_arx_delay(u, y, delays=range(0, 2))


PAPER_A = np.array([1.0, -0.9748, 0.3442])
PAPER_B = np.array([0.7902, 0.6208])
PAPER_DC = PAPER_B.sum() / PAPER_A.sum()  # 3.82 N/deg


def contact_log(seed: int, offset_n: float = 1.5, noise_n: float = 0.15):
    """The paper's plant behind a rise and steps up and down, a contact offset and noise."""
    rng = np.random.default_rng(seed)
    levels, level = [], 0.0
    while len(levels) < 150:
        if len(levels) < 40:
            level = min(level + rng.uniform(0.4, 0.8), 3.1)
        else:
            level = float(np.clip(level + rng.choice([-1, 1]) * rng.uniform(0.3, 0.8), 1.5, 3.1))
        levels += [level] * int(rng.integers(3, 8))
    u = np.array(levels[:150])
    y = scipy.signal.lfilter(np.concatenate([[0.0], PAPER_B]), PAPER_A, u) + offset_n
    return u, y + rng.normal(0.0, noise_n, u.size)


def pole_error(model) -> float:
    got = np.sort_complex(np.roots(model.den[: model.na + 1]))
    return float(np.max(np.abs(got - np.sort_complex(np.roots(PAPER_A)))))


@pytest.mark.parametrize("seed", range(5))
def test_output_error_fit_is_unbiased_by_a_contact_offset_and_sensor_noise(seed):
    """1.5 N offset, 0.15 N noise on the reading: the paper's RLS is 10-20 % high in gain,
    the output-error fit within 5 % and its poles within 0.05."""
    u, y = contact_log(seed)
    rls = fit_arx(u, y, 2, 2, 1, DT, method="rls")
    assert rls.dc_gain / PAPER_DC - 1 > 0.08
    oe = fit_oe(u, y, 2, 2, 1, DT)
    assert_allclose(oe.dc_gain, PAPER_DC, rtol=0.05)
    assert pole_error(oe) < 0.05
    assert_allclose(oe.offset_n, 1.5, atol=0.15)
    picked, fits, problems = fit_oe_delay(u, y, dt=DT)
    assert picked.nk == 1 and not problems[1]
    u2, y2 = contact_log(seed + 100, offset_n=0.7)  # another grasp, another offset
    true = ArxModel(2, 2, 1, DT, np.concatenate([PAPER_A[1:], PAPER_B]))
    limit = validation_fit_percent(true, u2, y2)  # what the noise leaves of a perfect model
    assert validation_fit_percent(oe, u2, y2) > limit - 1.0
    assert validation_fit_percent(rls, u2, y2) < validation_fit_percent(oe, u2, y2)


@pytest.mark.parametrize("seed", range(3))
def test_output_error_fit_is_a_minimum_of_the_simulated_error(seed):
    """The search's Jacobian is the analytic one (variable projection): where it stops, no
    step of a pole coefficient with the numerator held (offset and initial state refitted:
    validation_fit_percent) explains the log better."""
    u, y = contact_log(seed)
    oe = fit_oe(u, y, 2, 2, 1, DT)
    best = validation_fit_percent(oe, u, y)
    for i in range(2):
        for step in (-1e-3, 1e-3, -1e-2, 1e-2):
            theta = oe.theta.copy()
            theta[i] += step
            moved = ArxModel(2, 2, 1, DT, theta)
            assert validation_fit_percent(moved, u, y) < best + 1e-9


def test_output_error_covariance_matches_the_spread_over_seeds():
    thetas, stds = [], []
    for seed in range(12):
        m = fit_oe(*contact_log(seed), 2, 2, 1, DT)
        thetas.append(m.theta)
        stds.append(np.sqrt(np.diag(m.covariance)))
    spread, predicted = np.std(thetas, axis=0), np.median(stds, axis=0)
    assert_allclose(spread, predicted, rtol=0.6)  # 12 seeds: the spread is itself +-20 %


def test_model_problems_are_named_in_plain_words():
    dt = DT
    unstable = ArxModel(2, 2, 1, dt, np.array([-2.1, 1.15, 0.5, 0.2]))
    assert model_problems(unstable, 8.0)[0].startswith("unstable: a pole at 1.")
    wrong_way = ArxModel(2, 2, 1, dt, np.array([-0.9748, 0.3442, -0.1, 1.5]))  # zero at 15
    assert any("sign-inconsistent delay" in p for p in model_problems(wrong_way, 8.0))
    falling = ArxModel(2, 2, 1, dt, np.array([-0.9748, 0.3442, -0.79, -0.62]))
    assert any(p.startswith("sign: the DC gain is -3.82") for p in model_problems(falling, 8.0))
    cancelled = ArxModel(2, 2, 1, dt, np.array([-1.3, 0.36, 0.5, -0.44]))  # poles .9, .4; zero .88
    assert any("nearly cancel" in p for p in model_problems(cancelled, 8.0))
    slow = ArxModel(2, 2, 1, dt, np.array([-1.39, 0.3960, 0.5, 0.2]))  # pole 0.99: tau 5.6 s
    assert any("time constant of 5.6" in p for p in model_problems(slow, 8.0))
    paper = ArxModel(2, 2, 1, dt, np.concatenate([PAPER_A[1:], PAPER_B]))
    assert model_problems(paper, 8.0) == []


def test_a_delay_whose_model_the_data_cannot_support_is_refused_by_name():
    u, y = contact_log(0)
    y = 12.0 - y  # the force falls as the servo closes: a finger slipping off
    with pytest.raises(IdentificationError, match=r"delay 1: sign: the DC gain is -3\.\d"):
        fit_oe_delay(u, y, dt=DT)
