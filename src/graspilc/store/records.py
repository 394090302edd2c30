"""The records of the experiment store and their array encoding, without any SQL.

What :class:`graspilc.store.Store` writes and returns: an iteration with its arrays, a
model, a design, a campaign's and a run's description, a run's learning memory, the
statistics of an iteration and the samples of a tolerance study. Arrays are stored as
little-endian float64 bytes (:func:`encode_array`, :func:`decode_array`) and round-trip
bit for bit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError, StoreError

__all__ = [
    "ITERATION_STATUSES",
    "ARRAY_FIELDS",
    "encode_array",
    "decode_array",
    "IterationKey",
    "Iteration",
    "ModelRecord",
    "DesignRecord",
    "CampaignInfo",
    "RunInfo",
    "RunState",
    "IterationStats",
    "StudySample",
    "StudyInfo",
    "Grouped",
]

ITERATION_STATUSES: tuple[str, ...] = ("ok", "failed")
"""Allowed iteration statuses; a ``failed`` iteration carries its fault reason as note."""

ARRAY_FIELDS: tuple[str, ...] = ("time_s", "reference", "force", "servo", "feedforward", "error")
"""The per-sample arrays of an iteration, in storage and export order."""

Float64Array = npt.NDArray[np.float64]


def encode_array(values: npt.ArrayLike) -> bytes:
    """Encode a 1-D array as little-endian float64 bytes (8 bytes per sample).

    Parameters
    ----------
    values : array_like
        One-dimensional numbers.

    Returns
    -------
    bytes
        ``len(values) * 8`` bytes.
    """
    return np.ascontiguousarray(values, dtype="<f8").tobytes()


def decode_array(blob: bytes, n: int | None = None) -> Float64Array:
    """Decode bytes written by :func:`encode_array` into a float64 array.

    Parameters
    ----------
    blob : bytes
        Little-endian float64 bytes.
    n : int, optional
        Expected number of samples; checked when given.

    Returns
    -------
    numpy.ndarray
        A new, writable float64 array of ``len(blob) // 8`` samples.

    Raises
    ------
    StoreError
        If the length is not a whole number of samples, or not ``n`` samples.
    """
    if len(blob) % 8 or (n is not None and len(blob) != 8 * n):
        expected = f"{8 * n} bytes ({n} samples)" if n is not None else "a multiple of 8 bytes"
        raise StoreError(
            f"stored array is damaged: expected {expected}, found {len(blob)} bytes; "
            "restore the store from a backup or export what is still readable"
        )
    return np.frombuffer(blob, dtype="<f8").astype(np.float64)


def _samples(name: str, values: npt.ArrayLike) -> Float64Array:
    """Return ``values`` as a 1-D float64 array or raise a DataError naming it."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1:
        raise DataError(
            f"{name}: expected a 1-D array of samples, found shape {array.shape}; "
            "store one finger's trial at a time"
        )
    return array


class IterationKey(NamedTuple):
    """Position of an iteration inside a campaign."""

    object: str
    finger: str
    run: int
    iteration: int


@dataclass(frozen=True, eq=False)
class Iteration:
    """One grasp of one learning run, for one finger: N samples of each array.

    Parameters
    ----------
    object, finger : str
        Object grasped and finger controlled (a name of ``graspilc.hands.base.FINGERS``).
    run, iteration : int
        Learning run (0-based) and iteration (0 = first grasp, before any learning).
    time_s : array_like
        Time stamp of each sample from the start of force control (s).
    reference, force : array_like
        Reference and measured fingertip force (N).
    servo : array_like
        Servo command relative to contact, as the controller computed it (degrees).
    feedforward : array_like
        Learned feedforward added at the controller's input (N).
    error : array_like
        Tracking error ``reference - force`` (N).
    status : str
        One of :data:`ITERATION_STATUSES`.
    note : str
        Free text; for a ``failed`` iteration, the fault reason (required).
    saved : str
        UTC time (ISO 8601) the store committed it; empty before saving.
    """

    object: str
    finger: str
    run: int
    iteration: int
    time_s: Float64Array
    reference: Float64Array
    force: Float64Array
    servo: Float64Array
    feedforward: Float64Array
    error: Float64Array
    status: str = "ok"
    note: str = ""
    saved: str = ""

    def __post_init__(self) -> None:
        for name in ARRAY_FIELDS:
            object.__setattr__(self, name, _samples(name, getattr(self, name)))
        lengths = {name: len(getattr(self, name)) for name in ARRAY_FIELDS}
        if len(set(lengths.values())) != 1:
            raise DataError(
                f"{self}: expected arrays of one length N, found lengths "
                f"{lengths}; cut every array to the samples of the trial"
            )
        if self.status not in ITERATION_STATUSES:
            raise DataError(
                f"{self}: expected status in {ITERATION_STATUSES}, found {self.status!r}"
            )
        if self.status == "failed" and not self.note:
            raise DataError(
                f"{self}: a failed iteration needs its fault reason as note, found an empty note"
            )

    def __str__(self) -> str:
        return f"{self.object}/{self.finger} run {self.run} iteration {self.iteration}"

    @property
    def key(self) -> IterationKey:
        """(object, finger, run, iteration) of this iteration."""
        return IterationKey(self.object, self.finger, self.run, self.iteration)

    @property
    def n_samples(self) -> int:
        """Number of samples N of every array."""
        return len(self.error)

    @property
    def error_norm(self) -> float:
        """Euclidean 2-norm of the error array (N)."""
        return float(np.linalg.norm(self.error))


@dataclass(frozen=True, eq=False)
class ModelRecord:
    """An identified plant ``num(z)/den(z)`` and the log it was fitted on.

    Parameters
    ----------
    num, den : array_like
        Coefficients in descending powers of z.
    dt : float
        Sample period (s).
    theta : array_like
        Estimated parameter vector of the ARX model.
    fit : Mapping[str, float]
        Fit metrics in percent, by name (e.g. one-step and simulation fit).
    u, y : array_like
        Identification log: servo command (degrees) and force (N), same length.
    contact_deg : float
        Servo position at contact in the identification grasp (degrees); later grasps
        pre-shape the finger just short of it. NaN when unknown.
    """

    num: Float64Array
    den: Float64Array
    dt: float
    theta: Float64Array
    fit: Mapping[str, float]
    u: Float64Array
    y: Float64Array
    contact_deg: float = float("nan")

    def __post_init__(self) -> None:
        for name in ("num", "den", "theta", "u", "y"):
            object.__setattr__(self, name, _samples(name, getattr(self, name)))
        if len(self.u) != len(self.y):
            raise DataError(
                f"identification log: expected u and y of one length, found {len(self.u)} "
                f"and {len(self.y)} samples"
            )


@dataclass(frozen=True, eq=False)
class DesignRecord:
    """The Youla design of one finger: Q, C, L and T as (num, den) in descending z.

    Parameters
    ----------
    Q, C, L, T : tuple of array_like
        Youla parameter, feedback controller, learning filter and closed loop, each as
        ``(num, den)`` coefficients in descending powers of z.
    dt : float
        Sample period (s).
    checks : Mapping[str, Any]
        Results of the design checks (JSON-serializable).
    """

    Q: tuple[Float64Array, Float64Array]
    C: tuple[Float64Array, Float64Array]
    L: tuple[Float64Array, Float64Array]
    T: tuple[Float64Array, Float64Array]
    dt: float
    checks: Mapping[str, Any]

    def __post_init__(self) -> None:
        for name in ("Q", "C", "L", "T"):
            num, den = getattr(self, name)
            tf = (_samples(f"{name} num", num), _samples(f"{name} den", den))
            object.__setattr__(self, name, tf)


@dataclass(frozen=True)
class CampaignInfo:
    """A stored campaign.

    Parameters
    ----------
    id : int
        Campaign id, as shown by ``graspilc runs list``.
    created : str
        UTC creation time, ISO 8601.
    status : str
        One of :data:`CAMPAIGN_STATUSES`.
    config : dict
        The campaign's configuration.
    seed : int or None
        Seed of the campaign's random generator.
    version : str
        graspilc version that created it.
    objects : tuple of str
        Objects with a stored model or run, in the order they were first stored.
    iterations_done : int
        Number of stored iterations (all objects, fingers and runs: one per finger and
        grasp).
    grasps_done, grasps_planned : int
        Grasps stored (one per object, run and iteration, whatever the fingers) and
        grasps the configuration plans (objects x runs x (last iteration + 1)).
    """

    id: int
    created: str
    status: str
    config: dict[str, Any]
    seed: int | None
    version: str
    objects: tuple[str, ...]
    iterations_done: int
    grasps_done: int = 0
    grasps_planned: int = 0


@dataclass(frozen=True)
class RunInfo:
    """A learning run: how many iterations are stored and why it stopped, if it did."""

    object: str
    finger: str
    run: int
    iterations: int
    stop_reason: str | None


@dataclass(frozen=True, eq=False)
class RunState:
    """What a resume needs to continue a learning run.

    Parameters
    ----------
    last_iteration : int
        Last stored iteration of the run (continue with ``last_iteration + 1``).
    memory_iteration : int or None
        Iteration whose feedforward and error are the learning memory: the last one with
        status ``ok``; None if no iteration succeeded yet.
    feedforward, error : numpy.ndarray or None
        Arrays of ``memory_iteration`` (N), or None.
    guard : dict
        Guard state last handed to :meth:`Store.save_iteration`.
    stop_reason : str or None
        Why the run stopped early; None if it may continue.
    """

    last_iteration: int
    memory_iteration: int | None
    feedforward: Float64Array | None
    error: Float64Array | None
    guard: dict[str, Any]
    stop_reason: str | None


@dataclass(frozen=True)
class IterationStats:
    """Error norms (N) of one iteration over the ``ok`` runs of one object and finger."""

    object: str
    finger: str
    iteration: int
    runs: int
    failed: int
    mean: float
    min: float
    max: float
    std: float
    """Population standard deviation over the ``ok`` runs (N)."""


@dataclass(frozen=True)
class StudySample:
    """One sample of a tolerance study: a campaign and the parameters it was run with."""

    sample: int
    campaign_id: int
    parameters: dict[str, Any]
    note: str
    """Why the sample's campaign failed; empty when it did not."""


@dataclass(frozen=True)
class StudyInfo:
    """A stored tolerance study: its specification and its samples, in order."""

    id: int
    created: str
    name: str
    spec: dict[str, Any]
    version: str
    samples: tuple[StudySample, ...]


Grouped = dict[tuple[str, str], dict[int, dict[int, Iteration]]]
"""Iterations by (object, finger), then run, then iteration."""
