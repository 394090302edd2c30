"""A learned feedforward carried to another force reference or another object.

The force of a grasp is ``y = T (r + f) + d``: the closed loop T on the reference r and
the feedforward f, plus what the model does not explain (the contact start, the servo's
dead band, the finger's difference from its model). Two rules carry a feedforward
learned on r to r':

- :func:`scaled` (the default): all of it scales with the force, ``f' = k f`` with
  ``k = (F' - c) / (F - c)`` (held force F, contact threshold c). Right when the part of
  f that does not scale is small, whatever the model.
- :func:`through_model`: the part the learning law finds on the identified loop alone
  scales, the rest is kept, ``f' = f + m(r' - r)``, m the law run on the model loop
  (:func:`model_feedforward`). Better where the model is the hand, worse where it is not.

Measured on the MuJoCo hand (benchmarks/README.md): the two tie at 6 N, through-model is
better at 13 N (1.09-1.30 against 1.51-1.69 N, from 35 N cold), and on a servo twice as
slow with twice the dead band scaling is better at both (6 N: 29 % of cold against 57 %),
so graspilc scales unless told otherwise. Either way a carried feedforward is used only
where the design's own model predicts a first grasp better than from zero
(:func:`predicted_error_n`).
"""

from __future__ import annotations

import control
import numpy as np
import numpy.typing as npt

from graspilc import lti
from graspilc.ilc import Law

__all__ = [
    "CARRY_ITERATIONS",
    "scaled",
    "model_feedforward",
    "through_model",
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


def scaled(
    feedforward: npt.ArrayLike, reference_from: npt.ArrayLike, reference_to: npt.ArrayLike
) -> Array:
    """A feedforward learned on ``reference_from`` scaled to ``reference_to`` (N): by the
    ratio of their rises from the first sample (the contact threshold) to the last."""
    f = np.asarray(feedforward, dtype=float)
    r0, r1 = np.asarray(reference_from, dtype=float), np.asarray(reference_to, dtype=float)
    return f * ((r1[-1] - r1[0]) / (r0[-1] - r0[0]))


def through_model(
    law: Law,
    T: control.TransferFunction,
    feedforward: npt.ArrayLike,
    reference_from: npt.ArrayLike,
    reference_to: npt.ArrayLike,
) -> Array:
    """A feedforward learned on ``reference_from`` carried to ``reference_to`` (N): plus
    what ``law`` learns on the loop ``T`` for the difference of the references."""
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
