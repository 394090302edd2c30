"""The serial protocol between graspilc and the hand's board: framing and messages, no I/O.

Mirrored by ``firmware/protocol.h``; ``docs/protocol.md`` has the byte layouts. A frame
on the wire is ``COBS(header | body | crc16) 0x00``:

- header: protocol version (u8), message type (u8), sequence number (u16), each
  sender counting its own frames;
- CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF) over header and body;
- all multi-byte fields little-endian (the AVR's byte order).

Servo positions travel as IEEE 754 binary64 degrees, so a command reaches an emulated
backend bit for bit; the board converts them to int16 centidegrees (:func:`f64_to_cdeg`)
for its limits and its servo pulses. Limits in CONFIGURE are int16 centidegrees. Forces
travel as raw 10-bit ADC counts, converted on the host by
:func:`graspilc.hands.fsr.counts_to_force`.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc.errors import ProtocolError

__all__ = [
    "PROTOCOL_VERSION",
    "FIRMWARE_MAJOR",
    "RESET_SETTLE_US",
    "N_FINGERS",
    "HEADER",
    "CRC_LEN",
    "CENTIDEG_PER_DEG",
    "MAX_PAYLOAD",
    "MAX_ENCODED",
    "MAX_DITHER_COUNTS",
    "DITHER_MINOR",
    "MsgType",
    "FaultCode",
    "CONFIG_BODY",
    "BODIES",
    "crc16",
    "cobs_encode",
    "cobs_decode",
    "Frame",
    "encode_frame",
    "decode_frame",
    "parse",
    "message",
    "FrameReader",
    "to_centideg",
    "is_newer",
    "f64_to_cdeg",
]

PROTOCOL_VERSION = 1
"""Version byte of every frame; the board and the host must agree."""

FIRMWARE_MAJOR = 2
"""Firmware major version this host speaks to; minor and patch may differ."""

RESET_SETTLE_US = 500_000
"""After RESET the board holds every finger open this long (us) before its first telemetry,
so that a trial never starts from the force the last grasp left on the pads."""

N_FINGERS = 5
HEADER = struct.Struct("<BBH")
CRC_LEN = 2
CENTIDEG_PER_DEG = 100
MAX_PAYLOAD = HEADER.size + 58 + CRC_LEN
"""Longest header + body + CRC (bytes); the telemetry body (58 bytes) is the longest."""
MAX_ENCODED = MAX_PAYLOAD + 1
"""Longest COBS-encoded frame without its delimiter (bytes)."""
MAX_DITHER_COUNTS = 40
"""Largest pulse dither DITHER accepts (Timer1 counts of 0.5 us): 20 us."""
DITHER_MINOR = 1
"""The firmware's minor version from which it takes DITHER (2.1)."""


class MsgType(enum.IntEnum):
    """Message types; host to board below 0x80, board to host from 0x80."""

    HELLO = 0x01
    CONFIGURE = 0x02
    COMMAND = 0x03
    RESET = 0x04
    RELEASE = 0x05
    DITHER = 0x06
    INFO = 0x81
    CONFIG = 0x82
    TELEMETRY = 0x83
    FAULT = 0x84
    ACK = 0x85


class FaultCode(enum.IntEnum):
    """Codes of a FAULT message from the board."""

    WATCHDOG = 1  # no valid command for watchdog_periods; hand opened, fault latched
    BAD_FRAME = 2  # a received frame failed COBS, length or CRC checks
    BAD_MESSAGE = 3  # valid frame, but unknown type, wrong version, wrong body or stale seq
    BAD_CONFIG = 4  # CONFIGURE refused; detail is the index of the first bad field
    STALE = 5  # a COMMAND whose seq is not newer than the last accepted; detail is its seq
    RESTARTED = 6  # sent once at boot; detail is the AVR's reset cause (MCUSR: 8 = watchdog)
    BAD_DITHER = 7  # DITHER refused (above MAX_DITHER_COUNTS); detail is the finger


CONFIG_BODY = struct.Struct("<IHHhhh")
BODIES: dict[MsgType, struct.Struct] = {
    MsgType.HELLO: struct.Struct("<"),
    MsgType.CONFIGURE: CONFIG_BODY,
    MsgType.COMMAND: struct.Struct("<5d"),
    MsgType.RESET: struct.Struct("<BQ"),
    MsgType.RELEASE: struct.Struct("<"),
    MsgType.DITHER: struct.Struct("<5B"),
    MsgType.INFO: struct.Struct("<6Bhh"),
    MsgType.CONFIG: CONFIG_BODY,
    MsgType.TELEMETRY: struct.Struct("<IHBB5H5d"),
    MsgType.FAULT: struct.Struct("<BH"),
    MsgType.ACK: struct.Struct("<HB"),
}
"""Body layout of every message type (``struct`` format, little-endian)."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value of b"123456789" is 0x29B1)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent overhead byte stuffing: the result contains no zero byte."""
    out = bytearray()
    block = bytearray()
    for i, byte in enumerate(data):
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
                if i == len(data) - 1:
                    # A full block at the very end needs no empty block after it.
                    return bytes(out)
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`.

    Raises
    ------
    ProtocolError
        If ``data`` holds a zero byte or a block runs past its end.
    """
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        end = i + code
        if code == 0 or end > len(data) or 0 in data[i + 1 : end]:
            raise ProtocolError(
                f"expected a COBS block of {code} bytes at offset {i}, found "
                f"{len(data) - i} bytes or a zero inside; the frame is damaged, drop it"
            )
        out += data[i + 1 : end]
        i = end
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


@dataclass(frozen=True)
class Frame:
    """One decoded frame: header fields and raw body (CRC already checked)."""

    type: int
    seq: int
    body: bytes = b""
    version: int = PROTOCOL_VERSION


def encode_frame(frame: Frame) -> bytes:
    """Bytes on the wire for ``frame``, including the trailing 0x00 delimiter."""
    payload = HEADER.pack(frame.version, frame.type, frame.seq & 0xFFFF) + frame.body
    return cobs_encode(payload + struct.pack("<H", crc16(payload))) + b"\x00"


def decode_frame(encoded: bytes) -> Frame:
    """Frame from the bytes between two delimiters (without the 0x00).

    Only the framing is checked here (COBS, length, CRC); :func:`parse` checks the
    version, type and body.

    Raises
    ------
    ProtocolError
        For any damaged frame; nothing else is raised.
    """
    if len(encoded) > MAX_ENCODED:
        raise ProtocolError(
            f"expected at most {MAX_ENCODED} encoded bytes per frame, found {len(encoded)}; "
            "the link lost a delimiter or speaks another protocol"
        )
    payload = cobs_decode(encoded)
    if len(payload) < HEADER.size + CRC_LEN:
        raise ProtocolError(
            f"expected at least {HEADER.size + CRC_LEN} bytes of header and CRC, found "
            f"{len(payload)}; the frame is truncated, drop it"
        )
    (crc,) = struct.unpack_from("<H", payload, len(payload) - CRC_LEN)
    if crc != crc16(payload[:-CRC_LEN]):
        raise ProtocolError(
            f"expected CRC 0x{crc16(payload[:-CRC_LEN]):04x}, found 0x{crc:04x}; "
            "the frame is damaged, drop it"
        )
    version, type_, seq = HEADER.unpack_from(payload)
    return Frame(type=type_, seq=seq, body=payload[HEADER.size : -CRC_LEN], version=version)


def parse(frame: Frame) -> tuple[Any, ...]:
    """Fields of a frame's body, after checking version, type and length.

    Raises
    ------
    ProtocolError
        If the version is not :data:`PROTOCOL_VERSION`, the type is unknown, or the
        body does not have the type's length.
    """
    if frame.version != PROTOCOL_VERSION:
        raise ProtocolError(
            f"expected protocol version {PROTOCOL_VERSION}, found {frame.version}; flash the "
            "firmware under firmware/ of this graspilc version"
        )
    try:
        layout = BODIES[MsgType(frame.type)]
    except ValueError:
        raise ProtocolError(
            f"expected a message type in {[hex(t) for t in MsgType]}, found 0x{frame.type:02x}"
        ) from None
    if len(frame.body) != layout.size:
        raise ProtocolError(
            f"expected a {MsgType(frame.type).name} body of {layout.size} bytes, found "
            f"{len(frame.body)}; board and host disagree on the protocol"
        )
    return tuple(layout.unpack(frame.body))


def message(type_: MsgType, seq: int, *fields: float) -> bytes:
    """Encoded frame of message ``type_`` with body ``fields`` (see :data:`BODIES`)."""
    return encode_frame(Frame(type=type_, seq=seq, body=BODIES[type_].pack(*fields)))


class FrameReader:
    """Splits a byte stream into frames at 0x00 delimiters.

    :meth:`feed` returns, in arrival order, a :class:`Frame` for every good frame and a
    :class:`~graspilc.errors.ProtocolError` instance (not raised) for every damaged one,
    so the caller can count losses without losing the frames that follow.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    def clear(self) -> None:
        """Drop a partial frame (after the input buffer was flushed)."""
        self._buffer.clear()

    def feed(self, data: bytes) -> list[Frame | ProtocolError]:
        """Frames and framing errors completed by ``data``."""
        out: list[Frame | ProtocolError] = []
        for chunk_end in range(len(data)):
            byte = data[chunk_end]
            if byte != 0:
                self._buffer.append(byte)
                continue
            if self._buffer:
                try:
                    out.append(decode_frame(bytes(self._buffer)))
                except ProtocolError as exc:
                    out.append(exc)
                self._buffer.clear()
        if len(self._buffer) > 4 * MAX_ENCODED:
            # No delimiter for this long: noise, not a frame; the next 0x00 resyncs.
            out.append(ProtocolError(f"expected a 0x00 delimiter within {MAX_ENCODED} bytes"))
            self._buffer.clear()
        return out


def to_centideg(angle_deg: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Servo limits in degrees as int16 centidegrees (for CONFIGURE), rounded to nearest.

    Raises
    ------
    ProtocolError
        If a position does not fit in int16 centidegrees (|angle| > 327.67 degrees).
    """
    c = np.rint(np.asarray(angle_deg, dtype=float) * CENTIDEG_PER_DEG)
    if not np.all(np.abs(c) <= 32767):
        raise ProtocolError(
            f"expected servo positions within +-327.67 degrees, found {angle_deg!r}; "
            "clamp commands to the SafetyLimits first"
        )
    return c.astype(np.int64)


def is_newer(seq: int, last: int) -> bool:
    """Whether 16-bit sequence number ``seq`` comes after ``last`` (wrap-around aware)."""
    return 0 < ((seq - last) & 0xFFFF) < 0x8000


def f64_to_cdeg(angle_deg: float) -> int | None:
    """Centidegrees of a binary64 angle exactly as the board computes them.

    The exact value times 100, rounded half away from zero, saturated to int16; None for
    NaN and infinity (the board refuses such a command). Integer-only, like the firmware's
    ``gp::f64_to_cdeg``.
    """
    (bits,) = struct.unpack("<Q", struct.pack("<d", angle_deg))
    negative = bool(bits >> 63)
    exponent = (bits >> 52) & 0x7FF
    if exponent == 0x7FF:
        return None
    magnitude = 0
    if exponent:
        scaled = ((bits & (1 << 52) - 1) | 1 << 52) * 100
        shift = 1075 - exponent
        if shift <= 0:
            magnitude = 0xFFFFFFFF
        elif shift < 64:
            magnitude = min((scaled + (1 << (shift - 1))) >> shift, 0xFFFFFFFF)
    magnitude = min(magnitude, 32768 if negative else 32767)
    return -magnitude if negative else magnitude
