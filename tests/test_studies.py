"""Monte Carlo learning studies on the model-based hand."""

from __future__ import annotations

import json

import numpy as np
from numpy.testing import assert_allclose

from graspilc import studies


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
