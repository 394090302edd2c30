"""``simulate``'s defaults on plants that are not the paper's: a lightly damped plant, a
slow zero near -1, a high-gain plant near the force reflex and a non-minimum-phase
plant. Learning never ends above iteration 0, never trips the reflex (every update is
projected onto the hand's limits), and ends within 2x the printed prediction or a
warning names why not."""

from __future__ import annotations

import numpy as np
import pytest

from graspilc.studies import study

PAPER_DEN = (1.0, -0.9748, 0.3442)
PLANTS = {
    # poles 0.95 at ±0.5 rad (damping ratio 0.10), the paper's DC gain
    "lightly damped": ((0.5, 0.4), (1.0, -1.6674, 0.9025), "lightly damped pole"),
    "slow zero near -1": ((0.4, 0.38), PAPER_DEN, None),
    # five times the paper's gain: 19 N per degree, one servo step is 1.9 N
    "high gain": ((3.951, 3.104), PAPER_DEN, "one servo step"),
    "zero at 1.8": ((-0.5, 0.9), PAPER_DEN, None),
}


@pytest.mark.parametrize("name", list(PLANTS))
def test_defaults_never_end_above_iteration_0_and_say_why_they_miss(name):
    num, den, cause = PLANTS[name]
    res = study(num, den, runs=6, iterations=8)
    mean = res.error_norms.mean(axis=0)
    assert not res.faulted.any()  # the projection keeps the force below the reflex
    # not above iteration 0 beyond the runs' own noise
    assert mean[-1] <= mean[0] + 3 * np.hypot(*res.error_norms[:, [0, -1]].std(axis=0)) / 6**0.5
    assert not any("ends above iteration 0" in w for w in res.warnings())
    assert not any("end of the servo's range" in c for c in res.causes)  # no wind-up
    measured = float(mean[3:].mean())
    predicted = float(res.predicted_error_norms[3:].mean())
    if cause is None:
        assert measured < 0.25 * mean[0]
        assert measured <= 2.0 * predicted
    else:  # the prediction misses (the warning's threshold: 1.25x), and it says why
        assert measured > 1.25 * predicted
        assert any("rises above the prediction" in w and cause in w for w in res.warnings())
