"""A device emulator: the hand's board on a pseudo-terminal, with any graspilc Hand behind it.

:class:`BoardLogic` is the Python twin of ``firmware/board.cpp`` (same state, same bytes
out; ``tests/test_firmware.py`` checks both against each other). :class:`Emulator` puts it
on a pseudo-terminal so :class:`graspilc.hands.serial.SerialHand` talks to it exactly as to
the real board.

Pacing is *lockstep*: the emulated sample clock ticks when a COMMAND (or RESET) arrives,
not on wall time. RESET runs ``hand.reset()`` (the hand held open and the object placed:
what the board's settle time after RESET stands for), each COMMAND runs one ``hand.step()``
with the positions the board logic applied, RELEASE runs ``hand.release()``, DITHER sets a
backend's pulse dither where it models one (:class:`Dithered`), and the
telemetry carries the backend's forces as ADC counts
(:func:`graspilc.hands.fsr.force_to_counts`). The tick order is the board's: at a tick the
FSRs are read *before* the command takes effect, so the telemetry answering COMMAND u_k
carries the backend's reading of the step before (the forces u_(k-1) produced; the reset's
reading for the first command) together with the positions u_k was applied at. A run
through the emulator is therefore the run on the backend with one more sample of delay,
exactly (``tests/test_campaign_serial.py``), as fast as the backend computes, whatever the
load of the machine. The board's watchdog runs on wall
time here (there is no clock tick without commands): armed and without a command for
``watchdog_s``, the emulator latches the fault and releases the backend.

Link faults (drops, corruption, duplicates, delays, a disconnect) are injected on the
telemetry frames only, from a seeded generator, so the handshake is never disturbed.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError, HandError, ProtocolError
from graspilc.hands import protocol as p
from graspilc.hands.base import Fault, Hand, Reading
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, force_to_counts
from graspilc.hands.servo import BOARD

__all__ = [
    "M",
    "MIN_PERIOD_US",
    "MAX_PERIOD_US",
    "FIRMWARE_VERSION",
    "BoardLogic",
    "BoardTiming",
    "Dithered",
    "LinkFaults",
    "Emulator",
    "emulated_port",
]

M = p.MsgType
MIN_PERIOD_US = 10_000
MAX_PERIOD_US = 1_000_000
FIRMWARE_VERSION = (p.FIRMWARE_MAJOR, p.DITHER_MINOR, 0)
"""Version the emulator reports; the firmware's is in ``firmware/protocol.h``."""


@runtime_checkable
class Dithered(Protocol):
    """A backend that models the board's pulse dither (the MuJoCo hand): the emulator
    gives it what DITHER set, in degrees of each servo."""

    dither_deg: npt.NDArray[np.float64]


class BoardLogic:
    """The board's logic, mirroring ``firmware/board.cpp`` method for method.

    Parameters
    ----------
    write : callable
        Called with every encoded frame (delimiter included) and its message type.
    hard_min_cdeg, hard_max_cdeg : int
        Hard servo range (centidegrees) that CONFIGURE may narrow but never widen.
    boot_dither : sequence of int, optional
        Each finger's pulse dither at boot (Timer1 counts of 0.5 us); default the pin
        map's ``DITHER_COUNTS`` (:data:`~graspilc.hands.servo.BOARD`).
    """

    def __init__(
        self,
        write: Callable[[bytes, p.MsgType], None],
        hard_min_cdeg: int = 0,
        hard_max_cdeg: int = 18_000,
        boot_dither: Sequence[int] | None = None,
    ) -> None:
        self._write = write
        self.hard_min_cdeg = hard_min_cdeg
        self.hard_max_cdeg = hard_max_cdeg
        counts = BOARD.dither_us * 2.0 if boot_dither is None else boot_dither
        self.boot_dither = tuple(int(round(c)) for c in counts)
        self.begin()

    def begin(self) -> None:
        """Boot state: default configuration, every finger open, disarmed until RESET."""
        # period_us, watchdog_periods, reflex_counts, min_cdeg, max_cdeg, open_cdeg
        self.config: tuple[int, ...] = (
            56_800, 10, 840, self.hard_min_cdeg, self.hard_max_cdeg, self.hard_min_cdeg
        )  # fmt: skip
        self.dither_counts = self.boot_dither
        """Each finger's pulse dither (Timer1 counts of 0.5 us), as DITHER set it."""
        self._rx = bytearray()
        self._rx_overflow = False
        self._rx_errors = 0
        self._rx_error = False
        self._tx_seq = 0
        self._ack_seq = 0
        self._fresh = False
        self.latched = False
        self.missed = 0
        self.tick_count = 0
        self.settle = 0
        """Silent ticks left after RESET before tick 0 (the hand held open)."""
        self.reset_seed: int | None = None
        self.applied = np.full(p.N_FINGERS, self.open_cdeg, dtype=np.int64)
        self._open_all()

    def restarted(self, reset_cause: int) -> None:
        """Tell the host the board has (re)started (FAULT RESTARTED with the reset cause)."""
        self._send(M.FAULT, int(p.FaultCode.RESTARTED), reset_cause)

    @property
    def open_cdeg(self) -> int:
        """Release position of the current configuration (centidegrees)."""
        return self.config[5]

    def receive(self, byte: int) -> p.MsgType | None:
        """One received byte; returns the type of a message it completed and accepted."""
        if byte == 0:
            accepted = None
            if self._rx_overflow:
                self._reject(p.FaultCode.BAD_FRAME, 0)
            elif self._rx:
                accepted = self._process()
            self._rx.clear()
            self._rx_overflow = False
            return accepted
        if len(self._rx) == p.MAX_ENCODED:
            self._rx_overflow = True
        else:
            self._rx.append(byte)
        return None

    def _process(self) -> p.MsgType | None:
        try:
            frame = p.decode_frame(bytes(self._rx))
        except ProtocolError:
            self._reject(p.FaultCode.BAD_FRAME, 0)
            return None
        try:
            if frame.type >= 0x80:
                raise ProtocolError("a board-to-host message sent to the board")
            p.parse(frame)
        except ProtocolError:
            self._reject(p.FaultCode.BAD_MESSAGE, frame.type << 8 | frame.version)
            return None
        return self._dispatch(M(frame.type), frame.seq, frame.body)

    def _dispatch(self, type_: p.MsgType, seq: int, body: bytes) -> p.MsgType | None:
        if type_ is M.HELLO:
            lo, hi = self.hard_min_cdeg, self.hard_max_cdeg
            self._send(M.INFO, p.PROTOCOL_VERSION, *FIRMWARE_VERSION, p.N_FINGERS, 10, lo, hi)
        elif type_ is M.CONFIGURE:
            return self._configure(body)
        elif type_ is M.COMMAND:
            if not p.is_newer(seq, self._ack_seq):  # duplicate or late: never act on it
                self._reject(p.FaultCode.STALE, seq)
                return None
            target_deg = p.BODIES[M.COMMAND].unpack(body)
            target = [p.f64_to_cdeg(v) for v in target_deg]
            if None in target:
                self._reject(p.FaultCode.BAD_MESSAGE, int(M.COMMAND) << 8 | p.PROTOCOL_VERSION)
                return None
            self.target_cdeg = np.array(target, dtype=np.int64)
            self.target_deg = np.array(target_deg)
            self._ack_seq = seq
            self._fresh = True
        elif type_ is M.RESET:
            has_seed, seed = p.BODIES[M.RESET].unpack(body)
            self.reset_seed = seed if has_seed else None
            self._open_all()
            self.latched = False
            self.settle = -(-p.RESET_SETTLE_US // self.config[0])  # ceil: periods held open
            self._rx_error = False
            self.tick_count = 0
            self.missed = 0
            self._ack_seq = seq
            self._fresh = True
        elif type_ is M.RELEASE:
            self._open_all()
            self._send(M.ACK, seq, int(M.RELEASE))
        elif type_ is M.DITHER:
            counts = p.BODIES[M.DITHER].unpack(body)
            over = [i for i, c in enumerate(counts) if c > p.MAX_DITHER_COUNTS]
            if over:
                self._send(M.FAULT, int(p.FaultCode.BAD_DITHER), over[0])
                return None
            self.dither_counts = tuple(counts)
            self._send(M.ACK, seq, int(M.DITHER))
        return type_

    def _configure(self, body: bytes) -> p.MsgType | None:
        c = p.CONFIG_BODY.unpack(body)
        period, wd, reflex, lo, hi, open_ = c
        checks = (
            MIN_PERIOD_US <= period <= MAX_PERIOD_US,
            wd > 0,
            reflex <= 1 << 10,
            lo >= self.hard_min_cdeg,
            lo <= hi <= self.hard_max_cdeg,
            lo <= open_ <= hi,
        )
        if not all(checks):
            self._send(M.FAULT, int(p.FaultCode.BAD_CONFIG), checks.index(False))
            return None
        self.config = tuple(int(v) for v in c)
        self._open_all()
        self._send(M.CONFIG, *c)
        return M.CONFIGURE

    def tick(self, counts: npt.ArrayLike) -> None:
        """One sample: :meth:`apply` with the FSR counts just read, then :meth:`report`.

        After RESET the first ticks only hold the hand open and report nothing, for
        :data:`graspilc.hands.protocol.RESET_SETTLE_US`; then the board arms.
        """
        self.apply(counts)
        if self.settle > 0:
            self.settle -= 1
            if self.settle == 0:  # the next tick is tick 0, with the hand open
                self.target_cdeg = np.full(p.N_FINGERS, self.open_cdeg, dtype=np.int64)
                self.target_deg = self.target_cdeg / p.CENTIDEG_PER_DEG
                self.armed = True
                self._fresh = True
            return
        self.report(counts)

    def apply(self, counts: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Watchdog, force reflex and range limits; returns the positions applied (cdeg)."""
        if self.armed:
            if self._fresh:
                self.missed = 0
            else:
                self.missed += 1
                if self.missed >= self.config[1]:
                    self.trip_watchdog()
        self._fresh = False
        c = np.asarray(counts, dtype=np.int64)
        want = self.target_cdeg.copy() if self.armed else np.full(p.N_FINGERS, self.open_cdeg)
        over = c >= self.config[2]
        want = np.where(over, np.minimum(want, self.applied), want)  # may open, not close
        self.applied = np.clip(want, self.config[3], self.config[4]).astype(np.int64)
        return self.applied.copy()

    def report(
        self,
        counts: npt.ArrayLike,
        extra_faults: int = 0,
        servo_deg: npt.ArrayLike | None = None,
    ) -> None:
        """Send the telemetry frame of this tick and advance the tick counter.

        Emulator only: ``extra_faults`` carries the backend's fault flags and ``servo_deg``
        its servo positions (degrees; they become the positions the reflex holds).
        """
        if servo_deg is not None:
            servo = [float(v) for v in np.asarray(servo_deg, dtype=float)]
            self.applied = np.array([p.f64_to_cdeg(v) or 0 for v in servo], dtype=np.int64)
        else:
            servo = [int(v) / p.CENTIDEG_PER_DEG for v in self.applied]
        # FORCE_LIMIT flags the forces reported here, as the host's force_n > limit would.
        over = np.asarray(counts, dtype=np.int64) >= self.config[2]
        mask = int(np.sum(over.astype(np.int64) << np.arange(p.N_FINGERS)))
        faults = (
            extra_faults
            | (Fault.WATCHDOG if self.latched else 0)
            | (Fault.FORCE_LIMIT if mask else 0)
            | (Fault.LOST_FRAMES if self._rx_error else 0)
        )
        c = [int(v) for v in np.asarray(counts)]
        self._send(M.TELEMETRY, self.tick_count, self._ack_seq, int(faults), mask,
                   *c, *servo)  # fmt: skip
        self._rx_error = False
        self.tick_count += 1

    def trip_watchdog(self) -> None:
        """Latch the watchdog fault, open every finger and tell the host."""
        self.latched = True
        self._open_all()
        self._send(M.FAULT, int(p.FaultCode.WATCHDOG), min(self.missed, 0xFFFF))

    def _send(self, type_: p.MsgType, *fields: float) -> None:
        self._write(p.message(type_, self._tx_seq, *fields), type_)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF

    def _reject(self, code: p.FaultCode, detail: int) -> None:
        self._rx_errors = (self._rx_errors + 1) & 0xFFFF  # a uint16 on the board: it wraps
        self._rx_error = True
        self._send(M.FAULT, int(code), self._rx_errors if code is p.FaultCode.BAD_FRAME else detail)

    def _open_all(self) -> None:
        self.armed = False
        self.settle = 0
        self.target_cdeg = np.full(p.N_FINGERS, self.open_cdeg, dtype=np.int64)
        self.target_deg = self.target_cdeg / p.CENTIDEG_PER_DEG
        self.applied = self.target_cdeg.copy()


class BoardTiming(Hand):
    """A backend as a host sees it through the board: each reading one tick late.

    The board reads its FSRs before a tick's command takes effect, so the reading that
    answers ``step(u_k)`` is the backend's reading of ``step(u_(k-1))`` (of the reset for
    the first step), with the positions ``u_k`` was applied at and the board's tick as
    sequence and time stamp. A run through :class:`Emulator` equals a run on this wrapper,
    bit for bit; the sample of delay it adds is the one a real board has.

    Parameters
    ----------
    hand : Hand
        The backend.
    """

    def __init__(self, hand: Hand) -> None:
        self.hand = hand
        self.period_s = hand.period_s
        self.limits = hand.limits
        self.n_fingers = hand.n_fingers
        self._last: Reading | None = None
        self._tick = 0

    def reset(self, seed: int | None = None) -> Reading:
        """Reset the backend; its reading is tick 0 (and what the first step shows)."""
        self._last = self.hand.reset() if seed is None else self.hand.reset(seed=seed)
        self._tick = 0
        return replace(self._last, time_s=0.0, sequence=0)

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        """Step the backend; return the reading it gave one step earlier."""
        if self._last is None:
            raise HandError("expected reset() before step(), found none; call hand.reset()")
        shown, self._last = self._last, self.hand.step(servo_deg)
        self._tick += 1
        return replace(
            shown,
            time_s=self._tick * self.period_s,
            servo_deg=self._last.servo_deg,
            sequence=self._tick,
        )

    def release(self) -> None:
        """Release the backend."""
        self.hand.release()

    def close(self) -> None:
        """Close the backend."""
        self.hand.close()


@dataclass(frozen=True)
class LinkFaults:
    """Faults the emulator injects on telemetry frames.

    Parameters
    ----------
    drop, corrupt, duplicate, delay : float
        Probability per telemetry frame (0..1) of dropping it, flipping one of its bytes,
        sending it twice, and sending it ``delay_s`` late.
    delay_s : float
        Delay of a delayed frame (s).
    disconnect_after : int, optional
        Cut the link (close the pseudo-terminal) instead of sending this telemetry frame
        (0-based count since the emulator started).
    """

    drop: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.2
    disconnect_after: int | None = None

    def __post_init__(self) -> None:
        rates = (self.drop, self.corrupt, self.duplicate, self.delay)
        if not all(0.0 <= r <= 1.0 for r in rates) or self.delay_s < 0:
            raise DataError(
                f"expected fault rates in 0..1 and delay_s >= 0, found rates {rates} and "
                f"delay_s {self.delay_s}"
            )


class Emulator:
    """The hand's board on a pseudo-terminal, driving ``hand`` in lockstep.

    Parameters
    ----------
    hand : Hand
        Backend that does the physics (a simulated hand, or a test double).
    link : LinkFaults
        Faults to inject; none by default (lossless).
    seed : int
        Seed of the fault-injection generator.
    spec : FsrSpec
        The fingertip sensors' curve, for encoding forces as counts. The datasheet's by
        default, as the host assumes; a part off it (``FsrSpec(conductance_exponent=1.15,
        ...)``) emulates a hand that needs ``graspilc hand calibrate``.
    watchdog_s : float, optional
        Wall time without a command after which the armed board trips its watchdog (s);
        default: the configured ``watchdog_periods`` times the configured period.

    Attributes
    ----------
    path : str
        Pseudo-terminal to open with :class:`graspilc.hands.serial.SerialHand`.
    applied_deg : list of ndarray
        Every set of positions the board applied to the backend (degrees), in order: one
        per tick, and the open position for each release (host's or watchdog's).
    injected : dict of str to int
        How many telemetry frames were dropped, corrupted, duplicated and delayed.
    """

    def __init__(
        self,
        hand: Hand,
        *,
        link: LinkFaults | None = None,
        seed: int = 0,
        spec: FsrSpec = DEFAULT_FSR,
        watchdog_s: float | None = None,
    ) -> None:
        self.hand = hand
        self.link = link or LinkFaults()
        self.spec = spec
        self.watchdog_s = watchdog_s
        self.applied_deg: list[npt.NDArray[np.float64]] = []
        self.error: BaseException | None = None
        self.injected = {"drop": 0, "corrupt": 0, "duplicate": 0, "delay": 0}
        self._rng = np.random.default_rng(seed)
        self._outbox: list[tuple[bytes, p.MsgType]] = []
        self._board = BoardLogic(self._write)
        self._counts = np.zeros(p.N_FINGERS, dtype=np.int64)  # what the next tick reads
        self._faults = 0  # the backend's flags of those counts
        self._ready = False  # the backend has been reset at least once
        self._telemetry_sent = 0
        self._connected = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing before the host sets the port up
        self.path = os.ttyname(self._slave)

    @property
    def connected(self) -> bool:
        """False once an injected disconnect cut the link."""
        return self._connected

    def start(self) -> Emulator:
        """Serve the pseudo-terminal from a background thread."""
        self._thread = threading.Thread(target=self.run, name="graspilc-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, close the pseudo-terminal, and re-raise a backend error if any."""
        self._stop.set()
        self.join(5.0)
        self._cut()
        if self.error is not None:
            raise HandError(f"the emulator's backend failed: {self.error!r}") from self.error

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the serving thread to end (after a disconnect and the watchdog)."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    def run(self) -> None:
        """Serve until :meth:`stop` or, after an injected disconnect, the watchdog opened."""
        last_command = time.monotonic()
        try:
            while not self._stop.is_set():
                timeout = 0.05
                if self._board.armed:
                    timeout = max(0.0, last_command + self._watchdog_s() - time.monotonic())
                    if timeout == 0.0:
                        self._board.missed = round(self._watchdog_s() / self._period_s())
                        self._board.trip_watchdog()
                        self._release()
                        self._flush()
                        continue
                    timeout = min(timeout, 0.05)
                elif not self._connected:
                    return  # cut off, hand open: nothing left to do
                if not self._connected:
                    self._stop.wait(timeout)
                    continue
                ready, _, _ = select.select([self._master], [], [], timeout)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
                for byte in data:
                    accepted = self._board.receive(byte)
                    if accepted in (M.COMMAND, M.RESET):
                        last_command = time.monotonic()
                    if accepted is not None and self._connected:
                        self._handle(accepted)
                    self._flush()
        except BaseException as exc:  # reported by stop(); the host sees a silent link
            self.error = exc
            with contextlib.suppress(Exception):
                self.hand.release()

    def _handle(self, accepted: p.MsgType) -> None:
        board = self._board
        if accepted is M.RESET:
            seed = board.reset_seed
            reading = self.hand.reset() if seed is None else self.hand.reset(seed=seed)
            self._ready = True
            self._counts = force_to_counts(reading.force_n, self.spec)
            self._faults = int(reading.faults)
            while board.settle:  # the board holds the hand open; the backend's reset is that
                board.tick(self._counts)
            board.apply(self._counts)  # tick 0: open, reflex on the placed object
            self._record(reading.servo_deg)
            board.report(self._counts, self._faults, reading.servo_deg)
        elif accepted is M.COMMAND:
            # The tick: the FSRs (the backend's last reading) are read, then u_k applies.
            applied = board.apply(self._counts)
            if not self._ready:  # no backend state before the first reset: report only
                self._record(applied / p.CENTIDEG_PER_DEG)
                board.report(self._counts)
                return
            # Where the board's limits left the command alone, the backend gets the host's
            # binary64 value itself, so a run here equals a run on the backend directly.
            untouched = applied == board.target_cdeg
            command = np.where(untouched, board.target_deg, applied / p.CENTIDEG_PER_DEG)
            reading = self.hand.step(command)
            self._record(command)
            board.report(self._counts, self._faults, reading.servo_deg)
            self._counts = force_to_counts(reading.force_n, self.spec)  # for the next tick
            self._faults = int(reading.faults)
        elif accepted is M.RELEASE:
            self._release()
        elif accepted is M.DITHER and isinstance(self.hand, Dithered):
            self.hand.dither_deg = np.array(board.dither_counts) * 0.5 / BOARD.us_per_deg

    def _release(self) -> None:
        if self._ready:
            self.hand.release()
        self._record(self._board.applied / p.CENTIDEG_PER_DEG)

    def _record(self, servo_deg: npt.ArrayLike) -> None:
        self.applied_deg.append(np.array(servo_deg, dtype=float))

    def _watchdog_s(self) -> float:
        if self.watchdog_s is not None:
            return self.watchdog_s
        return self._board.config[1] * self._period_s()

    def _period_s(self) -> float:
        return self._board.config[0] / 1e6

    def _write(self, frame: bytes, type_: p.MsgType) -> None:
        # Held until the backend has acted on the message, so a reply (an ACK of RELEASE)
        # never reaches the host before the backend did what it confirms.
        self._outbox.append((frame, type_))

    def _flush(self) -> None:
        outbox, self._outbox = self._outbox, []
        for frame, type_ in outbox:
            self._transmit(frame, type_)

    def _transmit(self, frame: bytes, type_: p.MsgType) -> None:
        if not self._connected:
            return
        if type_ is not M.TELEMETRY:
            os.write(self._master, frame)
            return
        if self._telemetry_sent == self.link.disconnect_after:
            self._cut()
            return
        self._telemetry_sent += 1
        # Same number of draws for every frame, so one fault does not shift the others.
        drop, corrupt, duplicate, delay = self._rng.random(4)
        where = int(self._rng.integers(0, len(frame) - 1))
        flip = int(self._rng.integers(1, 256))
        if drop < self.link.drop:
            self.injected["drop"] += 1
            return
        if corrupt < self.link.corrupt:
            self.injected["corrupt"] += 1
            damaged = bytearray(frame)
            damaged[where] ^= flip
            frame = bytes(damaged)
        if delay < self.link.delay:
            self.injected["delay"] += 1
            time.sleep(self.link.delay_s)
        copies = 1
        if duplicate < self.link.duplicate:
            self.injected["duplicate"] += 1
            copies = 2
        os.write(self._master, frame * copies)

    def _cut(self) -> None:
        if self._connected:
            self._connected = False
            for fd in (self._master, self._slave):
                with contextlib.suppress(OSError):
                    os.close(fd)

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


@contextlib.contextmanager
def emulated_port(
    hand: Hand,
    *,
    link: LinkFaults | None = None,
    seed: int = 0,
    watchdog_s: float | None = None,
    spec: FsrSpec = DEFAULT_FSR,
) -> Iterator[str]:
    """Run an :class:`Emulator` around ``hand`` and yield its pseudo-terminal path.

    Examples
    --------
    >>> with emulated_port(hand) as port, SerialHand(port) as serial_hand:  # doctest: +SKIP
    ...     reading = serial_hand.reset()
    """
    with Emulator(hand, link=link, seed=seed, watchdog_s=watchdog_s, spec=spec) as emulator:
        yield emulator.path
