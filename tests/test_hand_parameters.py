"""Build-to-build variation of the MuJoCo hand: each parameter changes what it names."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from graspilc import loop
from graspilc.config import make_config
from graspilc.errors import ConfigError
from graspilc.hands.mujoco import DEADBAND_DEG, MujocoHand
from graspilc.hands.parameters import PARAMETER_NAMES, HandParameters

MODEL_FIELDS = ("geom_friction", "geom_size", "geom_rbound", "geom_solref", "tendon_stiffness")


def pressed(obj: str, params: HandParameters | None, past_deg: float = 3.0) -> MujocoHand:
    """The thumb closed to contact, then held ``past_deg`` beyond it for 30 periods.

    The hand's ``contact_deg`` is where the thumb touched (degrees).
    """
    hand = MujocoHand(obj, seed=0, noise_std_n=0.0, parameters=params)
    contact, _ = loop.approach(hand, [0], 0.2, 10.0, hand.reset(0))
    command = np.zeros(5)
    command[0] = contact[0] + past_deg
    for _ in range(30):
        hand.step(command)
    hand.contact_deg = float(contact[0])
    return hand


def test_the_nominal_parameters_are_the_nominal_model():
    a, b = MujocoHand("ball"), MujocoHand("ball", parameters=HandParameters())
    for name in (*MODEL_FIELDS, "actuator_dynprm"):
        assert_array_equal(getattr(a.model, name), getattr(b.model, name))
    assert_array_equal(b._deadband, DEADBAND_DEG)
    assert HandParameters().given() == {}
    assert set(PARAMETER_NAMES) >= {"pad_friction", "deadband_scale", "servo_lag_s"}


def test_each_parameter_writes_the_model_field_it_names():
    m0 = MujocoHand("spool").model
    h = MujocoHand(
        "spool",
        parameters=HandParameters(
            pad_friction=0.6,
            servo_lag_s=0.09,
            cable_stiffness_scale=0.5,
            object_diameter_scale=1.1,
            object_stiffness_scale=0.25,
            deadband_scale=2.0,
        ),
    )
    m, spool = h.model, h.model.geom("spool").id
    pads = [m.geom(f"{f}_pad").id for f in ("thumb", "index", "middle", "ring", "little")]
    assert_allclose(m.geom_friction[pads, 0], 0.6)
    assert m.geom_friction[spool, 0] == 0.6  # else MuJoCo's max(pad, object) would be 0.8
    shells = np.setdiff1d(np.flatnonzero(m.geom_contype == 1), pads)
    assert_allclose(m.geom_friction[shells, 0], 0.8)
    assert_allclose(m.actuator_dynprm[h._ideal, 0], 0.09)
    assert_allclose(m.tendon_stiffness[h._cables], 0.5 * m0.tendon_stiffness[h._cables])
    assert m.geom_size[spool, 0] == pytest.approx(1.1 * 0.028575)
    assert m.geom_rbound[spool] == pytest.approx(np.hypot(1.1 * 0.028575, 0.03175))
    assert m.geom_solref[spool, 0] == pytest.approx(0.004 / 0.5)
    assert_allclose(h._deadband, 2 * np.array(DEADBAND_DEG))


def test_a_larger_spool_is_touched_sooner_and_its_surface_still_holds():
    nominal = pressed("spool", None)
    larger = pressed("spool", HandParameters(object_diameter_scale=1.05))
    assert larger.contact_deg < nominal.contact_deg - 0.5
    # The contact is on the new surface (the collision bounds followed it): rigid as before.
    assert larger.penetration_m() < 2 * nominal.penetration_m() < 2e-4


def test_softer_bands_and_softer_balls_press_less_for_the_same_command():
    spool = pressed("spool", None).true_force_n()[0]
    slack = pressed("spool", HandParameters(cable_stiffness_scale=0.5)).true_force_n()[0]
    assert slack < 0.85 * spool
    ball, soft = pressed("ball", None), pressed("ball", HandParameters(object_stiffness_scale=0.3))
    assert soft.true_force_n()[0] < 0.7 * ball.true_force_n()[0]
    assert soft.penetration_m() > ball.penetration_m()


def test_a_slower_servo_and_a_wider_dead_band_follow_commands_later():
    def moved(params: HandParameters | None) -> tuple[float, float]:
        # plain pulses: the board's dither would carry a 2 deg command over the dead band
        hand = MujocoHand("spool", seed=0, noise_std_n=0.0, parameters=params, dither_deg=0.0)
        hand.reset(0)
        hand.step(np.array([2.0, 0, 0, 0, 0]))
        return float(hand.servo_angle_deg()[0]), float(hand._target[0])

    fast, slow = moved(HandParameters(servo_lag_s=0.03)), moved(HandParameters(servo_lag_s=0.12))
    assert slow[0] < 0.8 * fast[0]
    assert moved(HandParameters(deadband_scale=5.0))[1] == 0.0  # 2 deg < 5 x 0.45 deg
    assert moved(None)[1] == 2.0


def test_hand_parameters_in_a_configuration_are_checked():
    cfg = make_config({"hand": {"pad_friction": 0.7}})
    assert cfg.hand == HandParameters(pad_friction=0.7)
    assert make_config(cfg.model_dump()) == cfg  # stored and read back by a resume
    with pytest.raises(ConfigError, match="vary the simulated MuJoCo hand, found backend 'lti'"):
        make_config({"backend": "lti", "hand": {"pad_friction": 0.7}})
    with pytest.raises(ConfigError, match="hand.pad_frction: Extra inputs"):
        make_config({"hand": {"pad_frction": 0.7}})
    with pytest.raises(ConfigError, match="hand.servo_lag_s: Input should be greater than 0"):
        make_config({"hand": {"servo_lag_s": -0.1}})
