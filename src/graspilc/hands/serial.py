"""The real hand over a serial port (or the emulator's pseudo-terminal), behind the Hand API.

:class:`SerialHand` opens the port with :func:`serial.serial_for_url` (so ``loop://`` and
pseudo-terminals work too), waits for the board to boot, checks protocol and firmware
versions, sends the configuration, then drives the board one sample at a time. Nothing
that goes wrong on the link is hidden: lost, damaged, duplicated or out-of-sequence frames,
a command that missed its tick, and the board's own faults all set flags in
:attr:`graspilc.hands.base.Reading.faults`. A link that stays silent raises
:class:`~graspilc.errors.HandError` after trying to release the hand; timeouts bound
every wait.

On the board, the telemetry that answers command ``u_k`` is sampled at the tick that
applies ``u_k``: its forces show the commands up to ``u_{k-1}``. That sample of transport
delay is part of the plant identified on the real hand.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt
import serial
import serial.tools.list_ports

from graspilc.errors import HandError, ProtocolError
from graspilc.hands import protocol as p
from graspilc.hands.base import SAMPLE_PERIOD_S, Fault, Hand, Reading, SafetyLimits
from graspilc.hands.calibration import Calibration
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, counts_to_force, force_to_counts
from graspilc.hands.servo import BOARD

__all__ = [
    "M",
    "BAUDRATE",
    "POLL_S",
    "HELLO_INTERVAL_S",
    "BoardInfo",
    "reflex_counts",
    "SerialHand",
    "list_ports",
    "check_hand",
]

M = p.MsgType
BAUDRATE = 115_200
POLL_S = 0.02
"""Longest single blocking read (s); every wait loops on it up to its own deadline."""
HELLO_INTERVAL_S = 0.25
"""HELLO is repeated this often until the board (which resets when the port opens) answers."""
_FAULT_CODES = {
    p.FaultCode.WATCHDOG: Fault.WATCHDOG,
    p.FaultCode.BAD_FRAME: Fault.LOST_FRAMES,
    p.FaultCode.BAD_MESSAGE: Fault.LOST_FRAMES,
    p.FaultCode.STALE: Fault.LOST_FRAMES,
    p.FaultCode.RESTARTED: Fault.WATCHDOG,  # e.g. its hardware watchdog: the hand opened
}
_CONFIG_FIELDS = ("period_us", "watchdog_periods", "reflex_counts", "min_cdeg", "max_cdeg",
                  "open_cdeg")  # fmt: skip


@dataclass(frozen=True)
class BoardInfo:
    """What the board reported in the handshake.

    Attributes
    ----------
    protocol : int
        Protocol version.
    firmware : tuple of int
        Firmware version (major, minor, patch).
    n_fingers, adc_bits : int
        Fingers and ADC resolution (bits) of the board.
    hard_min_deg, hard_max_deg : float
        Servo range the firmware enforces whatever it is sent (degrees).
    """

    protocol: int
    firmware: tuple[int, int, int]
    n_fingers: int
    adc_bits: int
    hard_min_deg: float
    hard_max_deg: float

    @property
    def firmware_text(self) -> str:
        """Firmware version as ``major.minor.patch``."""
        return ".".join(str(v) for v in self.firmware)


def reflex_counts(force_limit_n: float, spec: FsrSpec = DEFAULT_FSR) -> int:
    """Smallest ADC reading whose force exceeds ``force_limit_n`` (counts).

    The board holds a finger at ``counts >= reflex_counts``, which is then the same test as
    the host's ``force_n > force_limit_n`` on every reading the host can decode.
    """
    c = int(force_to_counts(force_limit_n, spec))
    return c + 1 if counts_to_force(c, spec) <= force_limit_n else c


class SerialHand(Hand):
    """A hand on a serial port speaking :mod:`graspilc.hands.protocol`.

    Parameters
    ----------
    port : str
        Device or pyserial URL (``/dev/ttyACM0``, a pseudo-terminal, ``loop://``).
    limits : SafetyLimits
        Clamped on the host before sending; range, open position and force reflex are
        also sent to the board, which enforces them on its own.
    period_s : float
        Sample period of the board's clock (s).
    watchdog_periods : int
        Periods without a command after which the board opens the hand and latches a fault.
    spec : FsrSpec
        Sensor channel for converting counts to newtons.
    calibration : Calibration, optional
        Per-finger curves from ``graspilc hand calibrate``
        (:mod:`graspilc.hands.calibration`); they replace the datasheet's ``spec`` curve
        for the fingers they cover. The raw counts of the latest reading are in
        :attr:`counts`. Where it holds the servos' dead bands (``graspilc hand
        deadband``), the board dithers by them (:meth:`set_dither`).
    baud : int
        Serial speed (baud); the firmware uses 115200.
    frame_timeout_s : float, optional
        Longest wait for the telemetry of one command (s); default three periods.
    handshake_timeout_s : float
        Longest wait for the board to answer after the port opens (s); an Uno resets on
        open and boots in about 2 s.
    max_missed_frames : int
        Consecutive commands without telemetry after which the link counts as lost.

    Raises
    ------
    HandError
        If the port cannot be opened, the board does not answer, or it refuses the
        configuration. :class:`~graspilc.errors.ProtocolError` (a HandError) if the
        protocol or firmware major version differs.
    """

    def __init__(
        self,
        port: str,
        *,
        limits: SafetyLimits | None = None,
        period_s: float = SAMPLE_PERIOD_S,
        watchdog_periods: int = 10,
        spec: FsrSpec = DEFAULT_FSR,
        calibration: Calibration | None = None,
        baud: int = BAUDRATE,
        frame_timeout_s: float | None = None,
        handshake_timeout_s: float = 4.0,
        max_missed_frames: int = 3,
    ) -> None:
        self.port_name = port
        self.limits = limits or SafetyLimits()
        self.period_s = period_s
        self.spec = spec
        self.calibration = calibration
        self.counts = np.zeros(self.n_fingers, dtype=np.int64)
        """Raw ADC counts of the latest reading."""
        self.frame_timeout_s = 3 * period_s if frame_timeout_s is None else frame_timeout_s
        self.max_missed_frames = max_missed_frames
        self.trial_faults = Fault.NONE
        """Union of the faults of every reading since :meth:`reset`, plus DISCONNECTED."""
        self._reader = p.FrameReader()
        self._tx_seq = 0
        self._rx_seq: int | None = None
        self._pending = Fault.NONE
        self._missed = 0
        self._last: Reading | None = None
        self._queue: list[p.Frame | ProtocolError] = []
        self._releasing = False
        self._armed = False  # reset() since the last confirmed release
        self._restarted = False  # the board rebooted since it was configured
        self._watchdog_periods = watchdog_periods
        self._dither: tuple[int, ...] | None = None  # what set_dither set (counts of 0.5 us)
        try:
            self._port: serial.SerialBase | None = serial.serial_for_url(
                port, baudrate=baud, timeout=POLL_S, write_timeout=self.frame_timeout_s
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HandError(
                f"expected a serial port at {port!r}, found none that opens ({exc}); "
                "list the ports with `graspilc ports`"
            ) from exc
        try:
            self.info = self._handshake(handshake_timeout_s)
            self._configure(watchdog_periods)
            if calibration is not None and calibration.deadband_us:
                self.set_dither(calibration.dither_us(BOARD.dither_us))
        except BaseException:
            self._close_port()
            raise

    # --- the Hand interface ---

    def reset(self, seed: int | None = None) -> Reading:
        """Clear the board's fault latch, arm it, and return the reading of tick 0.

        The board opens every finger and holds them open for
        :data:`~graspilc.hands.protocol.RESET_SETTLE_US` before it reads tick 0, so the
        reading is of an open hand, not of the force the last grasp left on the pads;
        placing the object is up to the operator (or the emulator's backend).

        Parameters
        ----------
        seed : int, optional
            Sent along (0 .. 2**64 - 1); the board ignores it, the emulator reseeds its
            backend with it.
        """
        port = self._require_port()
        if seed is not None and not 0 <= seed < 1 << 64:
            raise HandError(
                f"expected a trial seed in 0..2**64-1, found {seed}; pass a smaller one"
            )
        try:
            if self._restarted:  # a rebooted board runs its defaults: configure it again
                self._configure(self._watchdog_periods)
                if self._dither is not None:
                    self.set_dither(np.array(self._dither) / 2.0)
            port.reset_input_buffer()
            self._reader.clear()
            for attempt in range(self.max_missed_frames):
                seq = self._send(M.RESET, seed is not None, seed or 0)
                # Each RESET restarts the board's hold: wait twice as long each time, so a
                # board emulated far slower than real time (a loaded machine) still arms.
                reading = self._await_telemetry(seq, resync=True, patience=2**attempt)
                if reading is not None:
                    self._armed = True
                    self._missed = 0
                    self.trial_faults = reading.faults
                    self._last = reading
                    return reading
            raise self._link_lost(f"no telemetry after {self.max_missed_frames} RESET messages")
        except BaseException:
            self._try_release()
            raise

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        """Send one command per finger (degrees) and return the telemetry of its tick.

        The command is clamped by ``limits``; the board rounds it to 0.01 degree for its own
        limits and the servo pulses, and reports what it applied. If no telemetry
        for it arrives within ``frame_timeout_s``, the returned reading repeats the last
        forces with ``Fault.LOST_FRAMES`` set.

        Raises
        ------
        HandError
            If the link is lost (after trying to release the hand) or :meth:`reset` was
            not called. Any exception, Ctrl+C included, releases the hand first.
        """
        self._require_port()
        last = self._last
        if last is None:
            raise HandError("expected reset() before step(), found none; call hand.reset()")
        try:
            cmd = self.limits.clamp(servo_deg, last.servo_deg, self.period_s, last.force_n)
            seq = self._send(M.COMMAND, *cmd)
            reading = self._await_telemetry(seq)
            if reading is None:
                self._missed += 1
                if self._missed >= self.max_missed_frames:
                    raise self._link_lost(
                        f"no telemetry for {self._missed} consecutive commands within "
                        f"{self.frame_timeout_s:.3f} s each"
                    )
                reading = replace(
                    last,
                    time_s=last.time_s + self.period_s,
                    servo_deg=cmd,
                    faults=self._take_pending() | Fault.LOST_FRAMES,
                    sequence=last.sequence + 1,
                )
            else:
                self._missed = 0
            self.trial_faults |= reading.faults
            self._last = reading
            return reading
        except BaseException:
            self._try_release()
            raise

    def release(self) -> None:
        """Open every finger and disarm the board (it ignores commands until reset).

        Raises
        ------
        HandError
            If the board does not confirm within ``max_missed_frames`` attempts.
        """
        self._require_port()
        self._acknowledged(M.RELEASE)
        self._armed = False

    def _acknowledged(
        self, type_: p.MsgType, *fields: int, refused: p.FaultCode | None = None
    ) -> None:
        """Send ``type_`` until the board's ACK of it arrives (``max_missed_frames`` tries).

        Raises
        ------
        HandError
            The board answered FAULT ``refused`` (its detail in the message), or no ACK came.
        """
        for _ in range(self.max_missed_frames):
            seq = self._send(type_, *fields)
            deadline = time.monotonic() + self.frame_timeout_s
            while (got := self._next(deadline)) is not None:
                frame, echo = got
                if frame.type == M.ACK and echo == (seq, int(type_)):
                    return
                if refused is not None and frame.type == M.FAULT and echo[0] == refused:
                    raise HandError(
                        f"the board refused {type_.name}: {refused.name}, detail {echo[1]}"
                    )
        raise self._link_lost(
            f"the board did not acknowledge {self.max_missed_frames} {type_.name}"
        )

    def set_dither(self, dither_us: npt.ArrayLike) -> None:
        """Set the pulse dither the board adds to each finger's servo pulses.

        The board's frames of a period carry +, -, + this around the command; it holds
        until the board reboots (then the pin map's ``DITHER_COUNTS`` again), and a reboot
        this host notices is answered by setting it again. 0 for plain pulses (what
        ``graspilc hand deadband`` measures with; an analog servo learns better without
        it: ``benchmarks/README.md``).

        Parameters
        ----------
        dither_us : array_like
            One value per finger, or one for all (us, 0 to 20 in steps of 0.5).

        Raises
        ------
        HandError
            If a value is out of range or not a multiple of 0.5 us, the firmware is older
            than 2.1 (it has no DITHER), or the board does not acknowledge it.
        """
        us = np.broadcast_to(np.asarray(dither_us, dtype=float), (self.n_fingers,))
        counts = 2.0 * us
        limit = p.MAX_DITHER_COUNTS / 2
        if not np.all((counts >= 0) & (counts <= p.MAX_DITHER_COUNTS) & (counts == counts.round())):
            raise HandError(
                f"expected a dither of 0 to {limit:g} us in steps of 0.5 us per finger, found "
                f"{us.tolist()}"
            )
        if self.info.firmware[1] < p.DITHER_MINOR:
            raise HandError(
                f"expected firmware {p.FIRMWARE_MAJOR}.{p.DITHER_MINOR} or later on "
                f"{self.port_name} to set the dither, found {self.info.firmware_text}; flash "
                "the firmware of this graspilc version (make -C firmware upload), or set "
                "DITHER_COUNTS in firmware/pins.h"
            )
        self._require_port()
        fields = tuple(int(c) for c in counts)
        try:
            self._acknowledged(M.DITHER, *fields, refused=p.FaultCode.BAD_DITHER)
        except HandError as exc:
            raise HandError(
                f"expected the board to take a dither of {us.tolist()} us: {exc}"
            ) from exc
        self._dither = fields

    def close(self) -> None:
        """Release the hand (unless already released) and close the port.

        Raises
        ------
        HandError
            If the board did not confirm the release.
        """
        if self._port is None:
            return
        try:
            if self._armed:
                self.release()
        finally:
            self._close_port()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:  # do not replace the error in flight with one from releasing
            if self._armed:
                self._try_release()
            self._close_port()

    # --- link ---

    def _handshake(self, timeout_s: float) -> BoardInfo:
        deadline = time.monotonic() + timeout_s
        next_hello = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_hello:
                self._send(M.HELLO)
                next_hello = now + HELLO_INTERVAL_S
            got = self._next(min(deadline, next_hello), check_version=False)
            if got is None:
                continue
            frame, _ = got
            if frame.type != M.INFO:
                continue
            if frame.version != p.PROTOCOL_VERSION:
                raise ProtocolError(
                    f"expected protocol version {p.PROTOCOL_VERSION} on {self.port_name}, found "
                    f"{frame.version}; flash the firmware of this graspilc version "
                    "(make -C firmware upload)"
                )
            fields = p.parse(frame)
            info = BoardInfo(
                protocol=fields[0],
                firmware=(fields[1], fields[2], fields[3]),
                n_fingers=fields[4],
                adc_bits=fields[5],
                hard_min_deg=fields[6] / p.CENTIDEG_PER_DEG,
                hard_max_deg=fields[7] / p.CENTIDEG_PER_DEG,
            )
            if info.firmware[0] != p.FIRMWARE_MAJOR or info.n_fingers != self.n_fingers:
                raise ProtocolError(
                    f"expected firmware {p.FIRMWARE_MAJOR}.x with {self.n_fingers} fingers on "
                    f"{self.port_name}, found {info.firmware_text} with {info.n_fingers}; flash "
                    "the firmware of this graspilc version (make -C firmware upload)"
                )
            return info
        damaged = bool(self._take_pending())
        raise HandError(
            f"expected the board on {self.port_name} to answer HELLO within {timeout_s} s, "
            f"found {'only damaged frames' if damaged else 'no answer'}; check the port, the "
            "baud rate, and that the graspilc firmware is flashed (make -C firmware upload)"
        )

    def _configure(self, watchdog_periods: int) -> None:
        lim = self.limits
        if lim.min_deg < self.info.hard_min_deg or lim.max_deg > self.info.hard_max_deg:
            raise HandError(
                f"expected a servo range within the board's {self.info.hard_min_deg}.."
                f"{self.info.hard_max_deg} degrees, found {lim.min_deg}..{lim.max_deg}; "
                "narrow SafetyLimits"
            )
        cdeg = p.to_centideg([lim.min_deg, lim.max_deg, lim.open_deg])
        fields = (round(self.period_s * 1e6), watchdog_periods,
                  reflex_counts(lim.force_limit_n, self.spec), *(int(c) for c in cdeg))  # fmt: skip
        for _ in range(self.max_missed_frames):
            self._send(M.CONFIGURE, *fields)
            deadline = time.monotonic() + self.frame_timeout_s
            while (got := self._next(deadline)) is not None:
                frame, echo = got
                if frame.type == M.CONFIG and echo == fields:
                    self._take_pending()  # noise from before the handshake is not a fault
                    self._restarted = False
                    return
                if frame.type == M.FAULT and echo[0] == p.FaultCode.BAD_CONFIG:
                    name = _CONFIG_FIELDS[echo[1]] if echo[1] < len(_CONFIG_FIELDS) else echo[1]
                    sent = dict(zip(_CONFIG_FIELDS, fields, strict=True))
                    raise HandError(
                        f"expected the board to accept the configuration {sent}, found "
                        f"{name} refused; change period_s, watchdog_periods or limits"
                    )
        raise HandError(
            f"expected a CONFIG reply from the board on {self.port_name} within "
            f"{self.frame_timeout_s:.3f} s, found none after {self.max_missed_frames} tries; "
            "check the cable and the firmware version"
        )

    def _await_telemetry(
        self, seq: int, resync: bool = False, patience: float = 1.0
    ) -> Reading | None:
        """The telemetry frame that acknowledges message ``seq``, or None at the deadline.

        ``resync``: the answer to RESET, which comes after the board held the hand open for
        :data:`~graspilc.hands.protocol.RESET_SETTLE_US` (waited for ``2 * patience`` times
        that, for a board emulated slower than real time).
        """
        timeout = self.frame_timeout_s
        if resync:
            self._rx_seq = None
            timeout += 2 * patience * p.RESET_SETTLE_US / 1e6
        deadline = time.monotonic() + timeout
        while (got := self._next(deadline)) is not None:
            frame, fields = got
            if frame.type != M.TELEMETRY:
                continue
            tick, ack, faults, _mask = fields[:4]
            if ack != seq:
                # A tick that did not apply this command: it was late, lost or refused.
                self._pending |= Fault.LOST_FRAMES | Fault(faults)
                continue
            if resync:
                self._take_pending()  # frames from before the reset are not this trial's
            counts = np.asarray(fields[4:9])
            flags = Fault(faults) | self._take_pending()
            if np.any(counts > self.spec.max_counts):
                flags |= Fault.SENSOR
                counts = np.minimum(counts, self.spec.max_counts)
            self.counts = counts
            return Reading(
                time_s=tick * self.period_s,
                force_n=(
                    counts_to_force(counts, self.spec)
                    if self.calibration is None
                    else self.calibration.force_n(counts)
                ),
                servo_deg=np.asarray(fields[9:14], dtype=float),
                faults=flags,
                sequence=tick,
            )
        return None

    def _next(
        self, deadline: float, check_version: bool = True
    ) -> tuple[p.Frame, tuple[int, ...]] | None:
        """Next good, in-sequence frame from the board, or None at the deadline.

        Damaged, duplicated and out-of-sequence frames are dropped and flag LOST_FRAMES;
        FAULT messages are folded into the pending flags and also returned.
        """
        port = self._require_port()
        while True:
            while self._queue:
                item = self._queue.pop(0)
                if isinstance(item, ProtocolError):
                    self._pending |= Fault.LOST_FRAMES
                    continue
                if item.type == M.FAULT and item.body[:1] == bytes([p.FaultCode.RESTARTED]):
                    self._rx_seq = None  # it counts its frames from 0 again
                    self._restarted = True
                if self._rx_seq is not None and item.seq != (self._rx_seq + 1) & 0xFFFF:
                    self._pending |= Fault.LOST_FRAMES
                    if not p.is_newer(item.seq, self._rx_seq):
                        continue  # a duplicate or a frame overtaken by a later one
                self._rx_seq = item.seq
                try:
                    fields = () if not check_version else p.parse(item)
                except ProtocolError:
                    self._pending |= Fault.LOST_FRAMES
                    continue
                if item.type == M.FAULT and fields:
                    self._pending |= _FAULT_CODES.get(fields[0], Fault.NONE)
                return item, fields
            if time.monotonic() >= deadline:
                return None
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise self._link_lost(f"reading failed ({exc})") from exc
            self._queue.extend(self._reader.feed(data))

    def _send(self, type_: p.MsgType, *fields: float) -> int:
        port = self._require_port()
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        try:
            port.write(p.message(type_, seq, *fields))
        except (serial.SerialException, OSError) as exc:
            raise self._link_lost(f"writing failed ({exc})") from exc
        return seq

    def _take_pending(self) -> Fault:
        pending, self._pending = self._pending, Fault.NONE
        return pending

    def _require_port(self) -> serial.SerialBase:
        if self._port is None:
            lost = getattr(self, "_lost", None)
            if lost is not None:  # say why it closed, not only that it is closed
                raise HandError(lost)
            raise HandError(
                f"expected an open link to the hand on {self.port_name}, found it closed; "
                "open a new SerialHand"
            )
        return self._port

    def _link_lost(self, reason: str) -> HandError:
        """Mark the link lost, try once to release, close the port; the error to raise."""
        self.trial_faults |= Fault.DISCONNECTED
        released = self._try_release()
        self._close_port()
        state = "released" if released else (
            "NOT confirmed released (the board's watchdog opens it within its timeout)"
        )  # fmt: skip
        self._lost = (
            f"expected telemetry from the hand on {self.port_name}, found the link lost: "
            f"{reason}; the hand was {state}. Check the cable and power, then run "
            f"`graspilc hand check --port {self.port_name}`"
        )
        return HandError(self._lost)

    def _try_release(self) -> bool:
        """One quick attempt to release, never raising: for the error paths."""
        if self._port is None or self._releasing:
            return False
        self._releasing = True  # a failing release must not recurse through _link_lost
        saved, self.max_missed_frames = self.max_missed_frames, 1
        try:
            self.release()
            return True
        except (HandError, serial.SerialException, OSError):
            return False
        finally:
            self.max_missed_frames = saved
            self._releasing = False

    def _close_port(self) -> None:
        if self._port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._port.close()
            self._port = None


def list_ports() -> list[dict[str, Any]]:
    """Serial ports of this machine: device, description and hardware id of each."""
    return [
        {"device": info.device, "description": info.description, "hwid": info.hwid}
        for info in sorted(serial.tools.list_ports.comports(), key=lambda i: i.device)
    ]


def check_hand(port: str, **kwargs: Any) -> dict[str, Any]:
    """Handshake, one reading, release: what ``graspilc hand check`` prints.

    Parameters
    ----------
    port : str
        Device or pyserial URL.
    **kwargs
        Passed to :class:`SerialHand`.

    Returns
    -------
    dict
        ``port``, ``protocol``, ``firmware``, ``force_n`` (five values, N) and ``faults``.
    """
    hand = SerialHand(port, **kwargs)
    with hand:
        reading = hand.reset()
        return {
            "port": port,
            "protocol": hand.info.protocol,
            "firmware": hand.info.firmware_text,
            "force_n": [round(float(f), 3) for f in reading.force_n],
            "faults": reading.faults.names,
        }
