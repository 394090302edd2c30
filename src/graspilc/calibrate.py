"""The simulated hand identified as the paper did, and compared with the paper's plant.

:func:`calibrate` runs the paper's identification grasp (thumb on the spool, position
command relative to contact) on :class:`~graspilc.hands.mujoco.MujocoHand` and fits the
ARX model; it sits above the hands and the loop because it drives a grasp and fits a
model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspilc.errors import ConfigError
from graspilc.hands.mujoco import FSR_NOISE_STD_N, MujocoHand
from graspilc.loop import identification_grasp as loop_identification_grasp
from graspilc.objects import FINGERS, SAMPLE_PERIOD_S
from graspilc.paper import PAPER_PLANT_DEN, PAPER_PLANT_NUM
from graspilc.sysid import ArxModel, fit_oe_delay, model_problems, validation_fit_percent

__all__ = ["Calibration", "dc_gain_and_time_constant", "identification_grasp", "calibrate"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate`: the identified plant and how it compares to the paper.

    Attributes
    ----------
    model : ArxModel
        ARX(2, 2, 1) from servo position relative to contact (degrees) to force (N).
    dc_gain_n_per_deg, time_constant_s : float
        DC gain (N per degree) and dominant time constant ``-Ts / ln max|pole|`` (s).
    fit_percent : float
        Simulation fit of the model on a fresh grasp (another seed and input) (%).
    paper_dc_gain_n_per_deg, paper_time_constant_s : float
        The same two numbers for the published thumb-on-spool plant.
    """

    model: ArxModel
    dc_gain_n_per_deg: float
    time_constant_s: float
    fit_percent: float
    paper_dc_gain_n_per_deg: float
    paper_time_constant_s: float
    problems: list[str]
    """What :func:`graspilc.sysid.model_problems` finds with the model (empty: none)."""


def dc_gain_and_time_constant(
    num: npt.ArrayLike, den: npt.ArrayLike, dt: float
) -> tuple[float, float]:
    """DC gain and dominant time constant (s) of a discrete ``num/den`` (descending z)."""
    b, a = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    radius = float(np.max(np.abs(np.roots(a)))) if a.size > 1 else 0.0
    tau = -dt / np.log(radius) if 0.0 < radius < 1.0 else float("inf")
    return float(b.sum() / a.sum()), float(tau)


def identification_grasp(
    object_name: str = "spool",
    finger: str = "thumb",
    seed: int = 0,
    n_samples: int = 90,
    threshold_n: float = 0.2,
    noise_std_n: float = FSR_NOISE_STD_N,
    servo: str = "ideal",
) -> tuple[Array, Array]:
    """The paper's identification grasp (:func:`graspilc.loop.identification_grasp`) in
    simulation, for one finger on one object.

    Returns
    -------
    u : ndarray
        Servo command relative to the contact position (degrees).
    y : ndarray
        Fingertip force through the FSR path (N).
    """
    if finger not in FINGERS:
        raise ConfigError(f"expected a finger among {FINGERS}, found {finger!r}")
    hand = MujocoHand(object_name, seed=seed, noise_std_n=noise_std_n, servo=servo)
    u, y, _ = loop_identification_grasp(hand, [FINGERS.index(finger)], seed, n_samples, threshold_n)
    return u[0], y[0]


def calibrate(
    object_name: str = "spool",
    finger: str = "thumb",
    seed: int = 0,
    n_samples: int = 90,
    servo: str = "ideal",
) -> Calibration:
    """Identify the simulated plant as the paper did and compare it with the paper's.

    Fits ARX(2, 2, nk) by output error (:func:`graspilc.sysid.fit_oe_delay`, the
    campaign's estimator) to one identification grasp (seed ``seed``) and measures its
    simulation fit on a fresh one (seed ``seed + 1``, its own input, its own offset).

    Parameters
    ----------
    object_name, finger : str
        Object of :data:`OBJECTS` and finger of :data:`FINGERS`.
    seed : int
        Seed of the first grasp (noise and input).
    n_samples : int
        Samples of the command after contact.
    servo : {"ideal", "analog"}
        The MuJoCo hand's servo model (:data:`~graspilc.hands.mujoco.SERVO_MODELS`).
    """
    u, y = identification_grasp(object_name, finger, seed, n_samples, servo=servo)
    model = fit_oe_delay(u, y, 2, 2, dt=SAMPLE_PERIOD_S)[0]
    u2, y2 = identification_grasp(object_name, finger, seed + 1, n_samples, servo=servo)
    gain, tau = dc_gain_and_time_constant(model.num, model.den, SAMPLE_PERIOD_S)
    p_gain, p_tau = dc_gain_and_time_constant(
        [float(v) for v in PAPER_PLANT_NUM], [float(v) for v in PAPER_PLANT_DEN], SAMPLE_PERIOD_S
    )
    fit = validation_fit_percent(model, u2, y2)
    problems = model_problems(model, u.size * SAMPLE_PERIOD_S)
    return Calibration(model, gain, tau, fit, p_gain, p_tau, problems)
