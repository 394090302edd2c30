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


def test_a_refused_finger_is_identified_again_on_resume_and_learns(tmp_path, monkeypatch):
    """Every attempt fails the fit the design needs: the finger is refused after
    IDENT_ATTEMPTS experiments, each reason named; a resume identifies it again."""
    import pytest

    from graspilc import campaign
    from graspilc.errors import DesignError
    from graspilc.store import Store

    cfg = make_config({"backend": "lti", "objects": ["spool"], "runs": 1, "iterations": 1})
    resets = []

    def counting(c, o):
        hand = campaign.make_hand(c, o)
        reset = hand.reset
        hand.reset = lambda seed=None: resets.append(seed) or reset(seed)  # type: ignore
        return hand

    monkeypatch.setattr(planning, "MIN_FIT_PERCENT", 99.9)  # no real fit is that good
    with Store(tmp_path / "s.sqlite") as db:
        cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
        with pytest.raises(DesignError, match="no finger could learn") as err:
            campaign.execute(db, cid, cfg, hand_factory=counting)
        message = str(err.value)
        for attempt in (1, 2, 3):
            assert f"attempt {attempt}: fit: the model explains a fresh grasp only" in message
        assert "3 identification experiments give no model" in message
        assert len(resets) == 2 * (planning.IDENT_ATTEMPTS + 1)  # approach + steps, per grasp
        (run,) = db.runs(cid)
        assert run.stop_reason is not None and run.stop_reason.startswith(planning.REFUSED)
        monkeypatch.setattr(planning, "MIN_FIT_PERCENT", 20.0)
        resets.clear()
        campaign.execute(db, cid, cfg, hand_factory=counting)
        assert len(resets) == 2 * 2 + 2  # one attempt (two grasps), then two learning grasps
        (run,) = db.runs(cid)
        assert run.stop_reason is None
        model = db.model(cid, "spool", "thumb")
        assert model is not None and model.fit["simulation"] > 90.0
        assert len(db.iterations(cid)[("spool", "thumb")][0]) == 2


def test_the_model_a_campaign_designs_from_is_the_plants(tmp_path):
    """The lti hand is the paper's plant behind the FSR path: the identification experiment
    finds its DC gain (3.82 N/deg) within 5 %, validated on a grasp it was not fitted on."""
    from graspilc import campaign
    from graspilc.hands.base import FINGERS
    from graspilc.lti import make_tf

    cfg = make_config({"backend": "lti", "objects": ["spool"], "noise_n": 0.15})
    hand = campaign.make_hand(cfg, "spool")
    gains = []
    for seed in range(3):
        (m,) = planning.identify(hand, [FINGERS.index("thumb")], cfg, seed, np.array([10.0]))
        assert not isinstance(m, str)
        assert m.fit["simulation"] > 80.0 and m.fit["estimation"] > 80.0  # 0.15 N of noise
        tf = make_tf(m.num, m.den, m.dt)
        gains.append(float(np.real(tf(1.0))))
    np.testing.assert_allclose(gains, 3.8197, rtol=0.05)


def test_a_model_the_papers_inverse_cannot_use_is_identified_again():
    """A zero outside the unit circle is no model for L = 1/T: the experiment is repeated
    and the first model without it kept; on a plant whose zero the data show outside
    (-2.0: the fit keeps it there, where a zero near -1 would be held inside), the model is
    kept after every attempt and its design refused with the advice of norm-optimal."""
    from graspilc.hands.base import Hand
    from graspilc.hands.lti import LtiHand
    from graspilc.lti import make_tf

    den = [1.0, -0.9748, 0.3442]
    nmp, paper = make_tf([0.47, 0.941], den, 0.0568), make_tf([0.7902, 0.6208], den, 0.0568)

    class Swapped(Hand):
        """The plant ``first`` for the first grasp (two resets), then ``then``."""

        def __init__(self, first, then):
            options = {"seed": 0, "noise_std_n": 0.05, "servo_resolution_deg": 0.1}
            self.hands = [LtiHand(first, **options), LtiHand(then, **options)]
            self.limits, self.resets = self.hands[0].limits, 0

        def reset(self, seed=None):
            self.resets += 1
            return self.hands[self.resets > 2].reset(seed)

        def step(self, servo_deg):
            return self.hands[self.resets > 2].step(servo_deg)

        def release(self):
            pass

    cfg = make_config({"backend": "lti", "objects": ["spool"]})
    hand = Swapped(nmp, paper)
    (m,) = planning.identify(hand, [0], cfg, 3, np.array([10.0]))
    assert not isinstance(m, str)
    assert hand.resets == 2 * 3  # grasp 1 gave the zero, grasps 2 and 3 the kept model
    np.testing.assert_allclose(np.roots(m.num), -0.7856, atol=0.05)
    assert not isinstance(planning.design_finger("spool", "thumb", m, cfg), str)

    hand = Swapped(nmp, nmp)
    (m,) = planning.identify(hand, [0], cfg, 3, np.array([10.0]))
    assert not isinstance(m, str) and hand.resets == 2 * (planning.IDENT_ATTEMPTS + 1)
    assert np.abs(np.roots(m.num)).max() > 1.0  # the plant's -2.0, kept
    why = planning.design_finger("spool", "thumb", m, cfg)
    assert isinstance(why, str) and "--law norm-optimal" in why
    optimal = make_config({"backend": "lti", "objects": ["spool"], "law": "norm-optimal"})
    hand = Swapped(nmp, nmp)
    planning.identify(hand, [0], optimal, 3, np.array([10.0]))
    assert hand.resets == 2 * 2  # the norm-optimal law keeps the zero: one attempt
