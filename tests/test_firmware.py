"""Firmware logic compiled natively from firmware/*.cpp, and the AVR build itself.

With CI=true a missing toolchain fails these tests instead of skipping them.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from graspilc.hands import protocol as p
from graspilc.hands.base import Fault
from graspilc.hands.emulator import BoardLogic

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"
VECTORS = json.loads((Path(__file__).parent / "data" / "protocol_vectors.json").read_text())
M = p.MsgType
IN_CI = os.environ.get("CI", "").lower() == "true"


def need(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        message = f"{tool} not found; install it (see .ci/run)"
        if IN_CI:
            pytest.fail(message)
        pytest.skip(message)
    return path


class CBoard:
    """ctypes view of firmware/test/capi.cpp."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self.lib = lib
        lib.gl_crc16.restype = ctypes.c_uint
        lib.gl_cobs_encode.restype = ctypes.c_size_t
        lib.gl_cobs_decode.restype = ctypes.c_long
        lib.gl_take_tx.restype = ctypes.c_size_t
        lib.gl_due.argtypes = [ctypes.c_uint32]
        lib.gl_begin()

    def receive(self, data: bytes) -> None:
        self.lib.gl_receive(data, ctypes.c_size_t(len(data)))

    def tick(self, counts: list[int]) -> None:
        self.lib.gl_tick((ctypes.c_uint16 * 5)(*counts))

    def take(self) -> bytes:
        buf = ctypes.create_string_buffer(1 << 16)
        n = self.lib.gl_take_tx(buf, ctypes.c_size_t(len(buf)))
        return buf.raw[:n]

    def settle(self, counts: list[int] | None = None) -> int:
        """The silent ticks after RESET (the hand held open); returns how many."""
        n = 0
        while self.lib.gl_settling():
            self.tick(counts or [0] * 5)
            n += 1
        return n

    def servo(self) -> list[int]:
        out = (ctypes.c_int16 * 5)()
        self.lib.gl_servo(out)
        return list(out)

    def messages(self) -> list[tuple[int, tuple[int, ...]]]:
        frames = p.FrameReader().feed(self.take())
        assert all(isinstance(f, p.Frame) for f in frames)
        return [(f.type, p.parse(f)) for f in frames if isinstance(f, p.Frame)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    gxx = need("g++")
    out = tmp_path_factory.mktemp("fw") / "libgraspilc_board.so"
    sources = [FIRMWARE / "protocol.cpp", FIRMWARE / "board.cpp", FIRMWARE / "test" / "capi.cpp"]
    subprocess.run(
        [gxx, "-std=c++11", "-O1", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared",
         "-o", str(out), *map(str, sources)],
        check=True,
    )  # fmt: skip
    return ctypes.CDLL(str(out))


@pytest.fixture
def board(lib: ctypes.CDLL) -> CBoard:
    return CBoard(lib)


def test_crc_vectors_in_cpp(lib: ctypes.CDLL) -> None:
    lib.gl_crc16.restype = ctypes.c_uint
    for v in VECTORS["crc16"]:
        data = bytes.fromhex(v["data"])
        assert lib.gl_crc16(data, ctypes.c_size_t(len(data))) == v["crc"]


def test_cobs_vectors_in_cpp(lib: ctypes.CDLL) -> None:
    lib.gl_cobs_encode.restype = ctypes.c_size_t
    lib.gl_cobs_decode.restype = ctypes.c_long
    for v in VECTORS["cobs"]:
        raw, enc = bytes.fromhex(v["raw"]), bytes.fromhex(v["encoded"])
        out = ctypes.create_string_buffer(len(raw) + len(raw) // 254 + 2)
        n = lib.gl_cobs_encode(raw, ctypes.c_size_t(len(raw)), out)
        assert out.raw[:n] == enc
        back = ctypes.create_string_buffer(len(enc) + 1)
        m = lib.gl_cobs_decode(enc, ctypes.c_size_t(len(enc)), back)
        assert back.raw[:m] == raw
    bad = bytes([5, 1, 2])  # block runs past the end
    assert lib.gl_cobs_decode(bad, ctypes.c_size_t(3), ctypes.create_string_buffer(8)) == -1


def test_binary64_to_centidegrees_in_cpp(lib: ctypes.CDLL) -> None:
    for v in VECTORS["f64_to_cdeg"]:
        c = ctypes.c_int16()
        assert lib.gl_f64_to_cdeg(struct.pack("<d", v["deg"]), ctypes.byref(c)) == 1
        assert c.value == v["cdeg"], v
    assert lib.gl_f64_to_cdeg(struct.pack("<d", float("nan")), ctypes.byref(c)) == 0


def test_board_answers_hello_and_every_vector_frame_is_accepted(board: CBoard) -> None:
    board.receive(p.message(M.HELLO, 0))
    info = (1, p.FIRMWARE_MAJOR, p.DITHER_MINOR, 0, 5, 10, 0, 18000)
    assert board.messages() == [(M.INFO, info)]
    host_frames = [v for v in VECTORS["frames"] if M[v["type"]] < 0x80]
    for v in host_frames:
        board.receive(bytes.fromhex(v["frame"]))
    # HELLO -> INFO, CONFIGURE -> CONFIG, RELEASE and DITHER -> ACK; RESET answers with the
    # next tick; the COMMAND's seq 0xFFFF comes before the boot's seq 0, so it is refused as
    # stale.
    assert [(t, f[0]) for t, f in board.messages()] == [
        (M.INFO, 1), (M.CONFIG, 56_800), (M.FAULT, p.FaultCode.STALE), (M.ACK, 7), (M.ACK, 9)
    ]  # fmt: skip


def test_dither_is_set_until_the_next_boot_and_refused_above_20_us(board: CBoard) -> None:
    def dither() -> list[int]:
        out = (ctypes.c_uint8 * 5)()
        board.lib.gl_dither(out)
        return list(out)

    assert dither() == [10, 20, 20, 20, 20]  # pins.h's DITHER_COUNTS at boot
    board.receive(p.message(M.DITHER, 1, 0, 3, 40, 0, 7))
    board.receive(p.message(M.DITHER, 2, 0, 0, 0, 41, 0))  # 20.5 us: refused, nothing set
    assert board.messages() == [
        (M.ACK, (1, M.DITHER)), (M.FAULT, (p.FaultCode.BAD_DITHER, 3))
    ]  # fmt: skip
    assert dither() == [0, 3, 40, 0, 7]
    board.receive(p.message(M.RESET, 3, 0, 0))  # a trial keeps it
    board.settle()
    assert dither() == [0, 3, 40, 0, 7]
    board.lib.gl_begin()  # a boot does not
    assert dither() == [10, 20, 20, 20, 20]


def test_damaged_frames_are_refused_and_reported(board: CBoard) -> None:
    frame = bytearray(p.message(M.COMMAND, 1, *[10.0] * 5))
    frame[5] ^= 0x40
    board.receive(bytes(frame))
    board.receive(b"\x07" * 100 + b"\x00")  # no delimiter for too long: overflow
    board.receive(p.encode_frame(p.Frame(type=M.HELLO, seq=2, version=2)))
    board.receive(p.encode_frame(p.Frame(type=0x42, seq=3)))
    msgs = board.messages()
    assert msgs == [
        (M.FAULT, (p.FaultCode.BAD_FRAME, 1)),
        (M.FAULT, (p.FaultCode.BAD_FRAME, 2)),
        (M.FAULT, (p.FaultCode.BAD_MESSAGE, M.HELLO << 8 | 2)),
        (M.FAULT, (p.FaultCode.BAD_MESSAGE, 0x42 << 8 | 1)),
    ]
    board.tick([0] * 5)
    (_, telemetry), = board.messages()  # fmt: skip
    assert telemetry[2] == Fault.LOST_FRAMES


def test_commands_are_clamped_to_the_configured_range(board: CBoard) -> None:
    board.receive(p.message(M.CONFIGURE, 0, 56_800, 10, 840, 1000, 9000, 2000))
    board.receive(p.message(M.RESET, 1, 0, 0))
    board.settle()
    board.tick([0] * 5)
    assert board.servo() == [2000] * 5
    board.receive(p.message(M.COMMAND, 2, -50.0, 5.0, 45.004, 89.996, 400.0))
    board.tick([0] * 5)
    assert board.servo() == [1000, 1000, 4500, 9000, 9000]
    msgs = board.messages()
    assert msgs[0] == (M.CONFIG, (56_800, 10, 840, 1000, 9000, 2000))
    tick, ack, faults, mask, *rest = msgs[-1][1]
    assert (tick, ack, faults, mask) == (1, 2, 0, 0)
    assert rest[5:] == [10.0, 10.0, 45.0, 90.0, 90.0]


def test_configuration_outside_the_hard_range_is_refused(board: CBoard) -> None:
    board.receive(p.message(M.CONFIGURE, 0, 56_800, 10, 840, -100, 18000, 0))
    board.receive(p.message(M.CONFIGURE, 1, 5_000, 10, 840, 0, 18000, 0))
    board.receive(p.message(M.CONFIGURE, 2, 56_800, 10, 840, 0, 18000, 18001))
    assert board.messages() == [
        (M.FAULT, (p.FaultCode.BAD_CONFIG, 3)),
        (M.FAULT, (p.FaultCode.BAD_CONFIG, 0)),
        (M.FAULT, (p.FaultCode.BAD_CONFIG, 5)),
    ]


def test_watchdog_opens_the_hand_and_latches_until_reset(board: CBoard) -> None:
    board.receive(p.message(M.CONFIGURE, 0, 56_800, 3, 840, 0, 18000, 0))
    board.receive(p.message(M.RESET, 1, 0, 0))
    board.settle()
    board.tick([0] * 5)
    board.receive(p.message(M.COMMAND, 2, *[30.0] * 5))
    board.tick([0] * 5)
    assert board.servo() == [3000] * 5
    board.tick([0] * 5)
    board.tick([0] * 5)
    assert board.servo() == [3000] * 5 and not board.lib.gl_latched()
    board.tick([0] * 5)  # third period without a command
    assert board.servo() == [0] * 5 and board.lib.gl_latched() and not board.lib.gl_armed()
    board.receive(p.message(M.COMMAND, 3, *[40.0] * 5))
    board.tick([0] * 5)
    assert board.servo() == [0] * 5  # latched: commands do not move the hand
    msgs = board.messages()
    assert (M.FAULT, (p.FaultCode.WATCHDOG, 3)) in msgs
    assert msgs[-1][1][2] & 1 and msgs[-1][1][1] == 3  # WATCHDOG bit, command acknowledged
    board.receive(p.message(M.RESET, 4, 0, 0))
    board.settle()
    board.tick([0] * 5)
    assert board.messages()[-1][1][:3] == (0, 4, 0)  # tick 0, reset acknowledged, no fault
    assert not board.lib.gl_latched()


def test_force_reflex_lets_a_finger_open_but_not_close(board: CBoard) -> None:
    board.receive(p.message(M.RESET, 1, 0, 0))
    board.settle()
    board.tick([0] * 5)
    board.receive(p.message(M.COMMAND, 2, *[50.0] * 5))
    board.tick([0] * 5)
    board.receive(p.message(M.COMMAND, 3, 60.0, 60.0, 40.0, 60.0, 60.0))
    board.tick([839, 840, 900, 0, 1023])
    assert board.servo() == [6000, 5000, 4000, 6000, 5000]
    _, telemetry = board.messages()[-1]
    assert telemetry[2] == Fault.FORCE_LIMIT and telemetry[3] == 0b10110


def test_stale_and_duplicate_commands_never_act(board: CBoard) -> None:
    board.receive(p.message(M.RESET, 10, 0, 0))
    board.settle()
    board.tick([0] * 5)
    board.receive(p.message(M.COMMAND, 12, *[20.0] * 5))
    board.receive(p.message(M.COMMAND, 11, *[90.0] * 5))  # overtaken
    board.receive(p.message(M.COMMAND, 12, *[90.0] * 5))  # duplicate
    board.tick([0] * 5)
    assert board.servo() == [2000] * 5
    msgs = board.messages()
    assert msgs[1:3] == [(M.FAULT, (p.FaultCode.STALE, 11)), (M.FAULT, (p.FaultCode.STALE, 12))]
    assert msgs[-1][1][1:3] == (12, 4)


def test_sample_clock_is_drift_free_and_wraps(lib: ctypes.CDLL, board: CBoard) -> None:
    start = 2**32 - 100_000  # micros() wraps every 71 minutes
    assert lib.gl_due(start)  # first tick at once after boot
    ticks = [t for t in range(start, start + 10 * 56_800 + 1, 400) if lib.gl_due(t % 2**32)]
    assert len(ticks) == 10
    assert np.diff(ticks).tolist() == [56_800] * 9
    assert lib.gl_due((start + 11 * 56_800 + 10 * 56_800) % 2**32)  # far behind: one tick
    assert not lib.gl_due((start + 21 * 56_800 + 56_799) % 2**32)


def test_python_twin_sends_the_same_bytes_as_the_firmware(board: CBoard) -> None:
    """graspilc.hands.emulator.BoardLogic against board.cpp on one long random session."""
    rng = np.random.default_rng(7)
    out: list[bytes] = []
    twin = BoardLogic(lambda data, _type: out.append(data))
    board.lib.gl_restarted(8)
    twin.restarted(8)
    script = [
        p.message(M.HELLO, 0),
        p.message(M.CONFIGURE, 1, 56_800, 4, 700, 0, 15_000, 500),
        p.message(M.RESET, 2, 1, 99),
    ]
    seq = 3
    for k in range(400):
        r = rng.random()
        if r < 0.6:
            script.append(p.message(M.COMMAND, seq, *rng.uniform(-20, 200, 5)))
        elif r < 0.7:
            script.append(p.message(M.COMMAND, seq - 2, *rng.uniform(0, 90, 5)))
        elif r < 0.75:
            frame = bytearray(p.message(M.COMMAND, seq, *rng.uniform(0, 90, 5)))
            frame[int(rng.integers(0, len(frame) - 1))] ^= int(rng.integers(1, 256))
            script.append(bytes(frame))
        elif r < 0.78:
            script.append(p.message(M.RESET, seq, 0, 0))
        elif r < 0.8:
            script.append(p.message(M.RELEASE, seq))
        elif r < 0.81:
            script.append(p.message(M.DITHER, seq, *rng.integers(0, 44, 5)))
        elif r < 0.82:
            script.append(bytes(rng.integers(0, 256, int(rng.integers(1, 90)), dtype=np.uint8)))
        else:
            script.append(b"")
        seq += 1
        script.append(b"TICK%d" % k)
    for item in script:
        if item.startswith(b"TICK"):
            counts = [int(c) for c in rng.integers(600, 1024, 5)]
            board.tick(counts)
            twin.tick(counts)
            assert board.servo() == twin.applied.tolist()
            dither = (ctypes.c_uint8 * 5)()
            board.lib.gl_dither(dither)
            assert list(dither) == list(twin.dither_counts)
        else:
            board.receive(item)
            for byte in item:
                twin.receive(byte)
    cpp = board.take()
    assert cpp == b"".join(out)
    assert len(cpp) > 10_000


def test_firmware_builds_and_fits_the_uno(tmp_path: Path) -> None:
    need("avr-gcc")
    size = need("avr-size")
    if not Path("/usr/share/arduino/Arduino.mk").exists():
        message = "arduino-mk not installed (apt-get install arduino-mk)"
        if IN_CI:
            pytest.fail(message)
        pytest.skip(message)
    subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE), f"OBJDIR={tmp_path}"],
        check=True,
        capture_output=True,
    )
    sections = subprocess.run(
        [size, "-A", str(tmp_path / "graspilc_hand.elf")], check=True, capture_output=True,
        text=True,
    ).stdout  # fmt: skip
    sizes = {m[1]: int(m[2]) for m in re.finditer(r"^(\.\w+)\s+(\d+)", sections, re.M)}
    flash = sizes[".text"] + sizes[".data"]
    ram = sizes[".data"] + sizes[".bss"]
    print(f"flash {flash} of 32256 bytes, static RAM {ram} of 2048 bytes")
    assert 1000 < flash < 32256  # 32 KiB minus the 512-byte Optiboot bootloader
    assert 100 < ram < 2048 - 512  # leave the stack at least 512 bytes
