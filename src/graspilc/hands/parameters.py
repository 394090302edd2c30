"""Build-to-build variation of the simulated hand: the parameters a tolerance study varies.

A printed hand is not the model's nominal hand: its pads grip differently, its servos
have their own dead band and lag, its PLA bands stretch more or less, and the objects in
a lab differ in size and softness. :class:`HandParameters` names those six quantities;
each left at None keeps the model's value (``assets/ifrh.xml``, ``assets/README.md``), so
``HandParameters()`` is the nominal hand. :func:`apply_parameters` writes them into a
compiled MuJoCo model before the first step.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from graspilc.hands.base import FINGERS

__all__ = ["HandParameters", "PARAMETER_NAMES", "apply_parameters"]


class HandParameters(BaseModel):
    """Deviations of one hand (and its objects) from the nominal model.

    Attributes
    ----------
    pad_friction : float or None
        Sliding friction coefficient between a fingertip pad and the object (nominal 1.0,
        silicone on thread or wood). The finger's printed shell keeps its 0.8.
    deadband_scale : float or None
        Factor on every servo's dead band (nominal 0.45 degrees MG995, 0.9 degrees SG90:
        5 and 10 us of pulse width); 0 is a servo that follows every command change.
    servo_lag_s : float or None
        Time constant of every servo's first-order set-point lag (s; nominal 0.06, the
        calibrated parameter that sets the plant's time constant).
    cable_stiffness_scale : float or None
        Factor on every PLA band's axial stiffness (nominal 80 kN/m thumb, 23 kN/m fingers).
    object_diameter_scale : float or None
        Factor on the object's diameter (spool 57.15 mm, ball 63.5 mm, dowel 12.7 mm),
        its centre kept where the hand holds it.
    object_stiffness_scale : float or None
        Factor on the object's contact stiffness: its solref time constant becomes
        ``timeconst / sqrt(scale)`` (MuJoCo's contact stiffness goes as 1/timeconst²).
        MuJoCo never makes a contact stiffer than two time steps allow (4.1 ms here), and
        the spool's and the dowel's contacts already are, so for them only a factor
        below 1 (softer) changes anything; the ball can be made up to about 9 times stiffer.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    pad_friction: float | None = Field(default=None, gt=0, le=3)
    deadband_scale: float | None = Field(default=None, ge=0, le=10)
    servo_lag_s: float | None = Field(default=None, gt=0, le=1)
    cable_stiffness_scale: float | None = Field(default=None, gt=0, le=10)
    object_diameter_scale: float | None = Field(default=None, ge=0.5, le=1.5)
    object_stiffness_scale: float | None = Field(default=None, gt=0, le=100)

    def given(self) -> dict[str, float]:
        """The parameters that differ from the nominal model, by name."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


PARAMETER_NAMES: tuple[str, ...] = tuple(HandParameters.model_fields)
"""Names of the varied hand parameters, in declaration order."""


def apply_parameters(
    model: mujoco.MjModel, object_name: str, params: HandParameters, deadband_deg: Sequence[float]
) -> npt.NDArray[np.float64]:
    """Write ``params`` into a compiled model holding ``object_name``; return the dead band.

    Parameters
    ----------
    model : mujoco.MjModel
        The hand's model, before its first step (changed in place).
    object_name : str
        The object in the hand (its geom has that name).
    params : HandParameters
        What to change; None fields are left as they are.
    deadband_deg : sequence of float
        The nominal dead band of each finger's servo (degrees), in FINGERS order.

    Returns
    -------
    ndarray, shape (5,)
        The dead band of each servo after ``deadband_scale`` (degrees).
    """
    obj = model.geom(object_name).id
    pads = [model.geom(f"{f}_pad").id for f in FINGERS]
    if params.pad_friction is not None:
        # MuJoCo takes the larger of two geoms' friction: the object may not exceed the
        # pad's, and stays at its own (0.8, against the finger's shell) otherwise.
        model.geom_friction[pads, 0] = params.pad_friction
        model.geom_friction[obj, 0] = min(model.geom_friction[obj, 0], params.pad_friction)
    if params.servo_lag_s is not None:
        servos = [model.actuator(f).id for f in FINGERS]
        model.actuator_dynprm[servos, 0] = params.servo_lag_s
    if params.cable_stiffness_scale is not None:
        cables = [model.tendon(f"{f}_cable").id for f in FINGERS]
        model.tendon_stiffness[cables] *= params.cable_stiffness_scale
    if params.object_diameter_scale is not None:
        s = params.object_diameter_scale
        model.geom_size[obj, 0] *= s  # the radius of a sphere or a cylinder
        # The collision bounds must follow, or the broad phase misses the new surface.
        size = model.geom_size[obj]
        if model.geom_type[obj] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            model.geom_rbound[obj] = float(np.hypot(size[0], size[1]))
            model.geom_aabb[obj, 3:5] = size[0]
        else:
            model.geom_rbound[obj] = size[0]
            model.geom_aabb[obj, 3:] = size[0]
    if params.object_stiffness_scale is not None:
        model.geom_solref[obj, 0] /= np.sqrt(params.object_stiffness_scale)
    scale = 1.0 if params.deadband_scale is None else params.deadband_scale
    return scale * np.asarray(deadband_deg, dtype=float)
