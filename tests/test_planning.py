"""The identification and design step of a campaign: refusals, targets and laws."""

import numpy as np

from graspilc import ilc, planning
from graspilc.config import make_config
from graspilc.lti import relative_degree
from graspilc.store.records import ModelRecord


def test_the_advice_of_a_failed_design_works_and_the_target_has_the_plants_delay():
    """A plant zero outside the unit circle: the paper's L is refused, norm-optimal runs."""
    log = np.linspace(0.0, 1.0, 50)
    nmp = ModelRecord(
        np.array([0.5, 0.9]), np.array([1.0, -0.9748, 0.3442, 0.0]), 0.0568,
        np.zeros(4), {"simulation": 90.0}, log, log, 20.0,
    )  # fmt: skip
    paper = make_config({"backend": "lti", "objects": ["spool"]})
    why = planning.design_finger("spool", "thumb", nmp, paper)
    assert isinstance(why, str) and "--law norm-optimal" in why
    optimal = make_config({"backend": "lti", "objects": ["spool"], "law": "norm-optimal"})
    d = planning.design_finger("spool", "thumb", nmp, optimal)
    assert not isinstance(d, str) and d.internally_stable
    assert planning.plant_delay(nmp) == 2
    assert relative_degree(d.T) == 3  # the plant's two samples and the one of --delay
    law = planning.make_law(optimal, d.L, d.T)
    assert isinstance(law, ilc.NormOptimalLaw)
    e = np.ones(optimal.samples)
    assert np.linalg.norm(law.update(np.zeros_like(e), e)) > 0
