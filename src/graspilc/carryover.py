"""A learned feedforward carried to another force reference or another object.

The force of a grasp is ``y = T (r + f) + d``: the closed loop T on the reference r and
the feedforward f, plus what the model does not explain (the repeating disturbance of
the contact start, the servo's dead band, the finger's difference from its model). A
feedforward learned on r cancels two parts of the error: the loop's lag on r, which
the learning law finds on the identified loop alone and which scales with r, and the
rest, which does not. Carried to r', the first part is recomputed through the loop and
the second kept: ``f' = f + m(r' - r)``, with ``m`` the law run on the model loop
(:func:`model_feedforward`). A carried feedforward is used only where the design's own
model predicts a first grasp better than from zero (:func:`predicted_error_n`).
"""

from __future__ import annotations

import control
import numpy as np
import numpy.typing as npt

from graspilc import lti
from graspilc.ilc import Law

__all__ = [
    "CARRY_ITERATIONS",
    "model_feedforward",
    "carried",
    "predicted_error_n",
    "plant_distance",
]

Array = npt.NDArray[np.float64]

CARRY_ITERATIONS = 30
"""Updates of the law on the model loop: its error norm has settled long before."""


def model_feedforward(
    law: Law,
    T: control.TransferFunction,
    reference: npt.ArrayLike,
    iterations: int = CARRY_ITERATIONS,
) -> Array:
    """What ``law`` learns from zero on the noise-free loop ``T`` for ``reference`` (N).

    Each update sees the loop's error ``e = (I - T) r - T f`` of a trial from rest, as
    :func:`graspilc.convergence.predict` does.
    """
    r = np.asarray(reference, dtype=float)
    f = np.zeros_like(r)
    for j in range(iterations):
        f = law.update(f, r - lti.apply(T, r + f), j)
    return f


def carried(
    law: Law,
    T: control.TransferFunction,
    feedforward: npt.ArrayLike,
    reference_from: npt.ArrayLike,
    reference_to: npt.ArrayLike,
) -> Array:
    """A feedforward learned on ``reference_from`` carried to ``reference_to`` (N)."""
    f = np.asarray(feedforward, dtype=float)
    delta = np.asarray(reference_to, dtype=float) - np.asarray(reference_from, dtype=float)
    if not np.any(delta):
        return f.copy()
    return f + model_feedforward(law, T, delta)


def predicted_error_n(
    T: control.TransferFunction, reference: npt.ArrayLike, feedforward: npt.ArrayLike
) -> float:
    """Noise-free error norm ``|(I - T) r - T f|`` of a grasp on the model loop (N)."""
    r = np.asarray(reference, dtype=float)
    f = np.asarray(feedforward, dtype=float)
    return float(np.linalg.norm(r - lti.apply(T, r + f)))


def plant_distance(P: control.TransferFunction, Q: control.TransferFunction) -> float:
    """Relative distance of two plants: ``max |P - Q| / max |Q|`` up to Nyquist."""
    w = lti.nyquist_grid(float(Q.dt))
    p, q = lti.freq_response(P, w), lti.freq_response(Q, w)
    return float(np.max(np.abs(p - q)) / np.max(np.abs(q)))
