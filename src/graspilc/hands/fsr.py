"""The fingertip force sensor path, shared by every backend.

A force-sensitive resistor (FSR) in each fingertip sits in a voltage divider read by
the Arduino's 10-bit ADC. Every backend produces ADC counts the way the real hand
does, and every backend converts counts to newtons with :func:`counts_to_force`, so the
simulated hands see the same saturation and quantization as the real one.

Model: FSR conductance is close to proportional to force over its useful range
(Interlink FSR 402 integration guide), ``R_fsr = k / F``. In the divider the FSR is on
the supply side and the fixed resistor to ground, so
``V = Vref * R_m / (R_m + R_fsr)`` and ``counts = round((2**bits - 1) * V / Vref)``.

A real FSR departs from the datasheet line: part-to-part spread of its resistance and a
conductance that grows a little faster or slower than the force. ``FsrSpec`` describes
such a part with ``conductance_exponent`` (``G = (F / F_fs)**α / R_fs``, α = 1 being the
datasheet's line) so a simulated hand can carry a sensor that needs calibrating
(:mod:`graspilc.hands.calibration`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError

__all__ = ["FsrSpec", "DEFAULT_FSR", "force_to_counts", "counts_to_force", "read_force"]


@dataclass(frozen=True)
class FsrSpec:
    """Electrical description of one fingertip sensor channel.

    Parameters
    ----------
    full_scale_n : float
        Largest force the sensor reports (N); 19.62 N is 2 kgf over the 40 mm² pad.
    divider_ohm : float
        Fixed divider resistor to ground (ohm).
    resistance_at_full_scale_ohm : float
        FSR resistance at ``full_scale_n`` (ohm); sets ``k = R * F``.
    adc_bits : int
        ADC resolution (the ATmega328P has 10 bits).
    pad_area_mm2 : float
        Active area of the pad (mm²), used by simulations that compute pressure.
    conductance_exponent : float
        α in ``G = (F / full_scale_n)**α / resistance_at_full_scale_ohm``; 1 is the
        datasheet's conductance proportional to force.
    """

    full_scale_n: float = 19.62
    divider_ohm: float = 10_000.0
    resistance_at_full_scale_ohm: float = 2_000.0
    adc_bits: int = 10
    pad_area_mm2: float = 40.0
    conductance_exponent: float = 1.0

    def __post_init__(self) -> None:
        if not 0.2 <= self.conductance_exponent <= 5.0:
            raise DataError(
                f"conductance_exponent: expected 0.2..5 (1 for the datasheet's FSR), found "
                f"{self.conductance_exponent}"
            )

    @property
    def max_counts(self) -> int:
        """Largest ADC reading (1023 for 10 bits)."""
        return int(2**self.adc_bits - 1)

    @property
    def k_ohm_n(self) -> float:
        """Resistance-force product of the FSR (ohm·N)."""
        return self.resistance_at_full_scale_ohm * self.full_scale_n


DEFAULT_FSR = FsrSpec()


def force_to_counts(force_n: npt.ArrayLike, spec: FsrSpec = DEFAULT_FSR) -> npt.NDArray[np.int64]:
    """ADC counts that a true force produces (saturating at 0 and full scale).

    Parameters
    ----------
    force_n : array_like
        True normal force on the pad (N); negative values read as no contact.
    spec : FsrSpec
        Sensor channel.

    Returns
    -------
    ndarray of int
        Counts in ``0 .. spec.max_counts``, same shape as ``force_n``.
    """
    # minimum/maximum rather than np.clip: the same numbers, a fraction of the call cost
    # on a hand's five channels, read every sample.
    f = np.minimum(np.maximum(np.asarray(force_n, dtype=float), 0.0), spec.full_scale_n)
    if spec.conductance_exponent != 1.0:  # a part off the datasheet's line
        f = spec.full_scale_n * (f / spec.full_scale_n) ** spec.conductance_exponent
    # V/Vref = Rm/(Rm + k/F) = F Rm/(F Rm + k): well defined at F = 0 (no contact).
    ratio = f * spec.divider_ohm / (f * spec.divider_ohm + spec.k_ohm_n)
    return np.rint(ratio * spec.max_counts).astype(np.int64)


def counts_to_force(counts: npt.ArrayLike, spec: FsrSpec = DEFAULT_FSR) -> npt.NDArray[np.float64]:
    """Force in newtons from ADC counts: the conversion the host applies to every hand.

    Parameters
    ----------
    counts : array_like of int
        Raw ADC readings.
    spec : FsrSpec
        Sensor channel.

    Returns
    -------
    ndarray of float
        Force (N) in ``[0, spec.full_scale_n]``.
    """
    c = np.asarray(counts)
    if c.size and (c.min() < 0 or c.max() > spec.max_counts):
        raise DataError(
            f"expected ADC counts in 0..{spec.max_counts}, found {c.min()}..{c.max()}; "
            "check adc_bits of the FSR spec against the board"
        )
    c = c.astype(float)
    # Invert V/Vref = F Rm/(F Rm + k): F = k c / (Rm (cmax - c)); a saturated divider
    # (c = cmax) reads full scale, and is never divided by zero.
    f = np.divide(
        spec.k_ohm_n * c,
        spec.divider_ohm * (spec.max_counts - c),
        out=np.full(c.shape, spec.full_scale_n),
        where=c < spec.max_counts,
    )
    f = np.minimum(np.maximum(f, 0.0), spec.full_scale_n)
    if spec.conductance_exponent != 1.0:
        f = spec.full_scale_n * (f / spec.full_scale_n) ** (1.0 / spec.conductance_exponent)
    return f


def read_force(
    force_n: npt.ArrayLike,
    rng: np.random.Generator | None = None,
    noise_std_n: float = 0.0,
    spec: FsrSpec = DEFAULT_FSR,
) -> npt.NDArray[np.float64]:
    """What the host reads for a true force: noise, saturation, ADC, conversion.

    Parameters
    ----------
    force_n : array_like
        True pad force (N).
    rng : numpy.random.Generator, optional
        Source of the sensor noise; required when ``noise_std_n > 0``.
    noise_std_n : float
        Standard deviation of Gaussian noise on the force before the ADC (N).
    spec : FsrSpec
        Sensor channel.
    """
    f = np.asarray(force_n, dtype=float)
    noise = None
    if noise_std_n > 0.0:
        if rng is None:
            raise DataError("noise_std_n > 0 needs a seeded numpy.random.Generator as rng")
        noise = rng.normal(0.0, noise_std_n, size=f.shape)
    if f.ndim == 1 and f.size <= FEW_CHANNELS and spec.conductance_exponent == 1.0:
        return _read_few(f, noise, spec)
    if noise is not None:  # only where the pad is loaded: an unloaded FSR is an open circuit
        f = np.where(f > 0.0, f + noise, 0.0)
    return counts_to_force(force_to_counts(f, spec), spec)


FEW_CHANNELS = 8
"""Up to this many channels (one hand, read every sample), :func:`read_force` works on
Python floats: a numpy call costs more than the arithmetic of five channels."""


def _read_few(
    f: npt.NDArray[np.float64], noise: npt.NDArray[np.float64] | None, spec: FsrSpec
) -> npt.NDArray[np.float64]:
    """:func:`read_force`'s noise, ADC and conversion on a few channels.

    The same IEEE operations in the same order (``round`` is ``np.rint``'s half-to-even),
    so the same numbers bit for bit; NaN falls back to the array path and its error.
    """
    fs, rm, k, top = spec.full_scale_n, spec.divider_ohm, spec.k_ohm_n, spec.max_counts
    values = f.tolist()
    if noise is not None:
        values = [x + n if x > 0.0 else 0.0 for x, n in zip(values, noise.tolist(), strict=True)]
    out = []
    for x in values:
        if x != x:  # NaN: the array path raises the counts error
            return counts_to_force(force_to_counts(np.array(values), spec), spec)
        x = min(max(x, 0.0), fs)
        c = float(round(x * rm / (x * rm + k) * top))
        out.append(min(max(k * c / (rm * (top - c)), 0.0), fs) if c < top else fs)
    return np.array(out)
