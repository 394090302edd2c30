"""The real firmware on an emulated ATmega328P (simavr), with a hand model behind its pins.

``firmware/simavr/graspilc_simavr.c`` (the harness, built with ``make -C firmware/simavr``
against Debian's ``libsimavr-dev``) loads the unmodified AVR build of ``firmware/``, serves
its UART on a pseudo-terminal, measures the five servo pulses on D3, D5, D6, D9 and D10 and
asks, each time the firmware starts reading its FSRs, for the voltages on A0..A4.
:class:`Chip` runs the harness and answers those questions with a callback;
:class:`FirmwareEmulator` answers them with a :class:`~graspilc.hands.base.Hand`: the
measured pulse widths become servo positions (the calibration of ``firmware/pins.h``), one
``hand.step`` runs per board tick, and the hand's pad forces become ADC voltages through the
FSR divider (:mod:`graspilc.hands.fsr`). A host then drives the whole stack, firmware
included, with :class:`graspilc.hands.serial.SerialHand` on :attr:`Chip.port`.

Timing is the board's: a reading is sampled at the start of the tick that applies the
command it answers, so it shows the commands up to the previous one, and the physics
between two ticks runs with the pulses the firmware really sent. The chip waits (in
simulated time) while the model computes, so the model's speed never changes what the
firmware sees; the firmware's clock runs at ``speed`` times real time against the host.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from graspilc.closing import Closing
from graspilc.errors import HandError
from graspilc.hands.base import Hand, Reading
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, force_to_counts
from graspilc.hands.servo import ServoCalibration

__all__ = [
    "FIRMWARE_DIR",
    "VREF_MV",
    "START_TIMEOUT_S",
    "build_firmware",
    "build_harness",
    "ServoCalibration",
    "counts_to_millivolts",
    "Tick",
    "Sampler",
    "Chip",
    "FirmwareEmulator",
]

FIRMWARE_DIR = Path(__file__).resolve().parents[3] / "firmware"
"""The firmware sources of this checkout (``firmware/`` next to ``src/``)."""
VREF_MV = 5000
"""The Uno's ADC reference (AVcc, mV)."""
START_TIMEOUT_S = 10.0
"""Longest wait for the harness to load the firmware and announce its port (s)."""


def _make(directory: Path, *args: str) -> None:
    if shutil.which("make") is None:
        raise HandError("expected `make` to build the firmware, found none; apt-get install make")
    if not directory.is_dir():
        raise HandError(
            f"expected the firmware sources at {directory}, found nothing there; run from a "
            "graspilc checkout (the firmware is not part of the Python package)"
        )
    # One build at a time per directory: emulators started together would otherwise race
    # on the same build files (one links an ELF another is still writing).
    lock = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = subprocess.run(
            ["make", "-s", "-C", str(directory), *args], capture_output=True, text=True, check=False
        )
    finally:
        os.close(lock)  # closing releases the lock
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-5:]
        raise HandError(
            f"expected `make -C {directory}` to build, found it failed: {' | '.join(tail)}; "
            "install gcc-avr avr-libc arduino-mk (the firmware) and simavr libsimavr-dev "
            "libelf-dev (the emulated chip), see firmware/README.md"
        )


def build_firmware() -> Path:
    """Build the AVR firmware (``make -C firmware``) and return its ELF."""
    _make(FIRMWARE_DIR)
    return FIRMWARE_DIR / "build-uno" / "graspilc_hand.elf"


def build_harness() -> Path:
    """Build the simavr harness (``make -C firmware/simavr``) and return the executable."""
    _make(FIRMWARE_DIR / "simavr")
    return FIRMWARE_DIR / "simavr" / "build" / "graspilc-simavr"


def counts_to_millivolts(counts: npt.ArrayLike) -> list[int]:
    """Voltage on an analog pin (mV) that the 10-bit ADC reads back as exactly ``counts``.

    simavr converts ``floor(mV * 1023 / 5000)``, so ``ceil(counts * 5000 / 1023)`` mV
    reads back exactly, for every count 0..1023.
    """
    return [math.ceil(int(c) * VREF_MV / 1023) for c in np.asarray(counts).ravel()]


@dataclass(frozen=True)
class Tick:
    """One sample of the firmware, as the harness saw it.

    Attributes
    ----------
    time_us : float
        Simulated time at which the firmware started reading its FSRs (us since power-on).
    width_us, shortest_us, longest_us : ndarray, shape (5,)
        Last servo pulse width on D3, D5, D6, D9, D10, and the shortest and longest since
        the previous tick (us); 0 before the first pulse.
    pulses : int
        Pulses measured since the previous tick (all five pins).
    log : ndarray, shape (P, 3)
        Each of those pulses in order (the first 32): pin (0..4, D3 ... D10), rise time
        (us since power-on) and width (us).
    """

    time_us: float
    width_us: npt.NDArray[np.float64]
    shortest_us: npt.NDArray[np.float64]
    longest_us: npt.NDArray[np.float64]
    pulses: int
    log: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))


Sampler = Callable[[Tick], npt.ArrayLike]
"""Answers a tick with the five ADC counts the firmware is about to read."""


class Chip(Closing):
    """The firmware ELF on simavr's ATmega328P, its UART on :attr:`port`.

    Parameters
    ----------
    sample : callable
        Called from the chip's thread at every tick with a :class:`Tick`; returns the five
        ADC counts (0..1023) of A0..A4 for that sample.
    elf : path, optional
        Firmware to run; default: built from ``firmware/`` (``make -C firmware``).
    speed : float
        Firmware clock against real time (1: a real board's; 0: as fast as simavr can).
    harness : path, optional
        The harness executable; default: built from ``firmware/simavr``.

    Attributes
    ----------
    port : str
        Pseudo-terminal of UART0; opening it resets the chip, as an Uno's DTR does.
    ticks : int
        Ticks answered so far.
    events : list of tuple
        ``(kind, time_us, detail)`` for every ``reset`` (power, host, watchdog), ``host``
        (open, closed) and ``hang`` the harness reported, in order.
    """

    def __init__(
        self,
        sample: Sampler,
        elf: str | Path | None = None,
        speed: float = 1.0,
        harness: str | Path | None = None,
    ):
        if speed < 0:
            raise HandError(f"expected a speed >= 0 (0: unpaced), found {speed}")
        self.elf = Path(elf) if elf is not None else build_firmware()
        if not self.elf.is_file():
            raise HandError(
                f"expected a firmware ELF at {self.elf}, found none; build it with "
                "`make -C firmware` (build-uno/graspilc_hand.elf)"
            )
        self.sample = sample
        self.ticks = 0
        self.events: list[tuple[str, float, str]] = []
        self.error: BaseException | None = None
        self.stats: tuple[int, float, float] | None = None
        self._quitting = False
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        # A file, not a pipe: a pipe nobody reads could fill and stall the chip; closed by close().
        self._stderr = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115
        self._proc = subprocess.Popen(
            [str(harness or build_harness()), "--speed", repr(float(speed)), str(self.elf)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
            bufsize=1,
        )
        self.port = self._read_port()
        self._thread = threading.Thread(target=self._serve, name="graspilc-simavr", daemon=True)
        self._thread.start()

    def _read_port(self) -> str:
        assert self._proc.stdout is not None
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            line = self._proc.stdout.readline()
            if not line:
                break
            words = line.split()
            if words[:1] == ["reset"]:
                self.events.append(("reset", float(words[1]), words[2]))
            elif words[:1] == ["port"]:
                return words[1]
        self._proc.kill()
        self._proc.wait()
        self._stderr.seek(0)
        err = self._stderr.read().strip()
        self._stderr.close()
        raise HandError(
            f"expected the simavr harness to load {self.elf} and announce its port, found "
            f"{err or 'nothing'}; check the ELF (make -C firmware) and simavr"
        )

    def _serve(self) -> None:
        assert self._proc.stdout is not None and self._proc.stdin is not None
        try:
            for line in self._proc.stdout:
                words = line.split()
                if not words:
                    continue
                if words[0] == "tick":
                    v = [float(w) for w in words[1:]]
                    tick = Tick(v[0], np.array(v[1:6]), np.array(v[6:11]), np.array(v[11:16]),
                                int(v[16]), np.array(v[17:]).reshape(-1, 3))  # fmt: skip
                    counts = np.asarray(self.sample(tick), dtype=np.int64)
                    if counts.shape != (5,) or np.any((counts < 0) | (counts > 1023)):
                        raise HandError(f"expected five ADC counts in 0..1023, found {counts}")
                    mv = counts_to_millivolts(counts)
                    try:
                        self._proc.stdin.write("adc " + " ".join(map(str, mv)) + "\n")
                        self._proc.stdin.flush()
                    except BrokenPipeError:
                        if not self._quitting:
                            raise
                        continue  # a tick answered after quit: read on to the harness's stats
                    with self._changed:
                        self.ticks += 1
                        self._changed.notify_all()
                elif words[0] in ("reset", "host", "hang"):
                    with self._changed:
                        detail = words[2] if len(words) > 2 else ""
                        self.events.append((words[0], float(words[1]), detail))
                        self._changed.notify_all()
                elif words[0] == "stats":
                    self.stats = (int(words[1]), float(words[2]), float(words[3]))
        except BaseException as exc:  # reported by close(); the chip then stops
            self._fail(exc)
        finally:
            with self._changed:
                self._changed.notify_all()

    def _fail(self, exc: BaseException) -> None:
        self.error = exc
        with contextlib.suppress(OSError, ValueError):
            self._proc.kill()

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` holds (checked at every tick and event) or the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or not self.running:
                    return predicate()
                self._changed.wait(min(left, 0.1))
        return True

    @property
    def running(self) -> bool:
        """True while the harness process runs."""
        return self._proc.poll() is None

    def hang(self) -> None:
        """Freeze the CPU as firmware stuck with interrupts off; only a reset ends it."""
        self._send("hang")

    def _send(self, line: str) -> None:
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
        except (BrokenPipeError, ValueError) as exc:
            raise HandError(f"the simavr harness has stopped ({exc})") from exc

    @property
    def speed(self) -> float | None:
        """Simulated time per CPU second of the harness (x real time), once closed."""
        if self.stats is None or self.stats[2] <= 0:
            return None
        cycles, _, cpu_s = self.stats
        return cycles / 16e6 / cpu_s

    def close(self) -> None:
        """Stop the chip; re-raise an error of the sampler if there was one."""
        if self.running:
            self._quitting = True
            with contextlib.suppress(HandError):
                self._send("quit")
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._thread.join(5.0)
        for stream in (self._proc.stdin, self._proc.stdout, self._stderr):
            if stream is not None:
                with contextlib.suppress(OSError, ValueError):
                    stream.close()
        if self.error is not None:
            raise HandError(f"the emulated chip's inputs failed: {self.error!r}") from self.error


@runtime_checkable
class PulseDriven(Protocol):
    """A hand whose servo model reads pulses frame by frame
    (:meth:`graspilc.hands.mujoco.MujocoHand.step_pulses`)."""

    def step_pulses(self, frames: Sequence[tuple[float, npt.ArrayLike]]) -> Reading:
        """One period driven by these frames: (start after the period's, pulses in deg)."""
        ...


class FirmwareEmulator(Closing):
    """The firmware on simavr with ``hand`` behind its pins: what ``emulate --firmware`` runs.

    At every board tick the pulses the firmware sent since the previous one drive one
    period of the hand: frame by frame, as the chip emitted them (widths and times), for a
    hand that models servo frames (:class:`PulseDriven`, the MuJoCo hand), else as one
    ``hand.step`` of their mid-width (degrees, through ``pins.h``'s calibration); the
    hand's forces become the ADC voltages of that tick. The hand is reset once, when the
    emulator starts (the object placed); the board's RESET only opens the fingers, as on
    the real hand.

    Parameters
    ----------
    hand : Hand
        The physics: a model-based or MuJoCo hand.
    elf : path, optional
        Firmware ELF; default: built from ``firmware/``.
    speed : float
        Firmware clock against real time (0: as fast as possible).
    spec : FsrSpec
        FSR divider that turns the hand's forces into ADC counts; must match the host's.
    seed : int, optional
        Passed to the hand's first reset.

    Attributes
    ----------
    applied_deg : list of ndarray
        The servo positions (degrees) of every ``hand.step``, in order.
    """

    def __init__(
        self,
        hand: Hand,
        elf: str | Path | None = None,
        *,
        speed: float = 1.0,
        spec: FsrSpec = DEFAULT_FSR,
        seed: int | None = None,
    ) -> None:
        self.hand = hand
        self.spec = spec
        self.calibration = ServoCalibration.from_pins_h()
        self.applied_deg: list[npt.NDArray[np.float64]] = []
        self._last_tick_us: float | None = None
        reading = hand.reset() if seed is None else hand.reset(seed=seed)
        self._counts = force_to_counts(reading.force_n, spec)
        self.chip = Chip(self._sample, elf, speed)
        self.port = self.chip.port

    def _sample(self, tick: Tick) -> npt.ArrayLike:
        frames = self._frames(tick)
        if frames is not None and isinstance(self.hand, PulseDriven):
            # A hand that models the servo frames gets the pulses the firmware sent.
            reading = self.hand.step_pulses(frames)
            deg = frames[0][1]
        else:  # one command per tick: the frames' mid-width, the command without its dither
            deg = self.calibration.to_deg(0.5 * (tick.shortest_us + tick.longest_us))
            reading = self.hand.step(deg)
        self._last_tick_us = tick.time_us
        self.applied_deg.append(deg)
        self._counts = force_to_counts(reading.force_n, self.spec)
        return self._counts

    def _frames(self, tick: Tick) -> list[tuple[float, npt.NDArray[np.float64]]] | None:
        """The servo frames since the previous tick, from the pulses the harness logged:
        each frame's start (its thumb pulse's rise) after that tick (s) and its five pulses
        as positions (degrees). None at the first tick or without a full frame."""
        log = tick.log
        if self._last_tick_us is None or log.shape[0] < 5 or int(log[0, 0]) != 0:
            return None
        period_s = float(getattr(self.hand, "period_s", 0.0568))
        frames = []
        starts = np.flatnonzero(log[:, 0] == 0)
        for a, b in zip(starts, [*starts[1:], log.shape[0]], strict=True):
            pins, widths = log[a:b, 0].astype(int), log[a:b, 2]
            if sorted(pins.tolist()) != list(range(5)):
                continue  # a frame cut by the tick: its pulses come with the next one
            width = np.zeros(5)
            width[pins] = widths
            offset_s = (log[a, 1] - self._last_tick_us) * 1e-6
            frames.append((min(max(offset_s, 0.0), period_s), self.calibration.to_deg(width)))
        return frames or None

    def close(self) -> None:
        """Stop the chip and release the hand."""
        try:
            self.chip.close()
        finally:
            self.hand.close()
