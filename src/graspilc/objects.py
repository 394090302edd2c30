"""What a grasp is, as data every layer reads: the hand's fingers and sample period, the
paper's objects with their forces and fingers, the approach and the force reference.

Nothing here runs a hand or a loop; the hands, the loop, the campaigns and the reports
all read it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspilc.errors import ConfigError

__all__ = [
    "FINGERS",
    "SAMPLE_PERIOD_S",
    "PREGRASP_SETTLE",
    "APPROACH_SPEED_DEG_PER_S",
    "RISE_S",
    "force_reference",
    "ObjectSpec",
    "OBJECTS",
    "object_spec",
]

Array = npt.NDArray[np.float64]

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
"""Finger names in the order of every per-finger array."""

SAMPLE_PERIOD_S = 0.0568
"""The Arduino's sample period in the paper (s)."""

PREGRASP_SETTLE = 6
"""Control periods the fingers rest at the pre-grasp posture before closing (0.34 s)."""
APPROACH_SPEED_DEG_PER_S = 10.0
"""Closing speed before contact (degrees per second): slow, because a hobby servo's lag
carries a faster approach past the contact position."""

RISE_S = 0.5
"""Default rise time of the force reference (s): about 9 samples, faster than the
closed loop's own rise (about 1.5 s for poles at -3 rad/s), slow enough for the servo."""


def force_reference(
    target_n: float, n_samples: int, dt: float, rise_s: float = RISE_S, start_n: float = 0.2
) -> Array:
    """The force reference of a grasp: a half-cosine rise from ``start_n`` to the target.

    A step is no reference for learning: its first samples are unreachable through
    the plant's delay, and following it exactly would need an unbounded servo command,
    so the learned feedforward would only drive the finger into the sensor's
    saturation and the force reflex.

    Parameters
    ----------
    target_n : float
        Force held after the rise (N).
    n_samples : int
        Samples of force control N.
    dt : float
        Sample period (s).
    rise_s : float
        Rise time (s); 0 gives a step at sample 0.
    start_n : float
        Force at sample 0 (N), the contact threshold.
    """
    t = np.arange(n_samples) * dt
    frac = np.ones(n_samples) if rise_s <= 0 else np.clip(t / rise_s, 0.0, 1.0)
    return start_n + (target_n - start_n) * (0.5 - 0.5 * np.cos(np.pi * frac))


@dataclass(frozen=True)
class ObjectSpec:
    """An object of the paper as placed in the simulated hand.

    Attributes
    ----------
    name : str
        Key in :data:`OBJECTS`, also the body and geom name in the MJCF.
    default_reference_n : float
        Fingertip force the grasp holds unless told otherwise (N).
    position_m : tuple of float
        Centre of the object in the palm frame (m): x across the palm, y out of the
        palm face, z along the fingers. Chosen so that the thumb's pad is the first
        part of the thumb to touch.
    pad_fingers : tuple of str
        Fingers whose FSR pad, not another part of the finger, touches the object first
        when the hand closes and stays on it under load: only these can hold a force.
    soft : bool
        Whether the object is compliant (soft contact) rather than rigid.
    description : str
        What it is, its size, and how it is modelled.
    finger_reference_n : float
        Force the four 9 g fingers hold (N): their SG90 servos stall at about 4 N at the
        pad (``assets/README.md``, finger force capacity), so they hold about 60 % of
        that, whatever the thumb holds; the identification grasp goes to 1.2 times it,
        still clear of the stall where the force stops following the servo.
    """

    name: str
    default_reference_n: float
    position_m: tuple[float, float, float]
    pad_fingers: tuple[str, ...]
    soft: bool
    description: str
    finger_reference_n: float = 2.5

    def reference_n(self, finger: str) -> float:
        """Default force reference of one finger on this object (N)."""
        if finger == "thumb":
            return self.default_reference_n
        return min(self.default_reference_n, self.finger_reference_n)

    def check_pads(self, fingers: Sequence[str]) -> None:
        """Refuse fingers whose pad does not touch this object in the simulated hand."""
        bad = [f for f in fingers if f not in self.pad_fingers]
        if bad:
            raise ConfigError(
                f"the pad of {', '.join(bad)} does not touch the {self.name} in the simulated "
                f"hand (pads that do: {', '.join(self.pad_fingers)}); leave "
                f"{'it' if len(bad) == 1 else 'them'} out of --fingers"
            )


OBJECTS: dict[str, ObjectSpec] = {
    "spool": ObjectSpec(
        "spool",
        10.0,
        (0.0, 0.05, 0.035),
        FINGERS,
        False,
        "spool of thread, rigid cylinder 57.15 mm (2.25 in) across, 63.5 mm long",
    ),
    "ball": ObjectSpec(
        "ball",
        4.5,
        (0.0, 0.05, 0.035),
        FINGERS,
        True,
        "stress ball, 63.5 mm foam sphere, soft contact (solref/solimp)",
        2.0,
    ),
    "dowel": ObjectSpec(
        "dowel",
        7.0,
        (0.0, 0.05, 0.03),
        ("thumb", "index", "middle", "ring"),
        False,
        "wooden dowel, rigid cylinder 12.7 mm (0.5 in) across, 300 mm long",
    ),
}
"""The paper's three objects. The ball's reference is lower (a foam ball squeezed to
10 N flattens by well over a centimetre); the dowel's 7 N: rigid like the spool but a
line contact on a 12.7 mm rod over a 7 mm pad, so less force for the same hold."""


def object_spec(object_name: str) -> ObjectSpec:
    """The :class:`ObjectSpec` of a named object, with a clear error for unknown names."""
    try:
        return OBJECTS[object_name]
    except KeyError:
        raise ConfigError(
            f"expected an object among {sorted(OBJECTS)}, found {object_name!r}; "
            "pass one of those names"
        ) from None
