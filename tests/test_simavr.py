"""The AVR firmware itself on simavr's ATmega328P: its UART on a pty, its pins measured.

With CI=true a missing simavr fails these tests instead of skipping them.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import serial
from numpy.testing import assert_allclose, assert_array_equal

from graspilc.hands import protocol as p
from graspilc.hands.base import Fault, Hand, Reading, SafetyLimits
from graspilc.hands.emulator import emulated_port
from graspilc.hands.fsr import counts_to_force, force_to_counts, read_force
from graspilc.hands.serial import SerialHand
from graspilc.hands.simavr import (
    Chip,
    FirmwareEmulator,
    ServoCalibration,
    Tick,
    build_firmware,
    build_harness,
)

M = p.MsgType
PERIOD_US = 56_800
SETTLE_TICKS = -(-p.RESET_SETTLE_US // PERIOD_US)
CAL = ServoCalibration.from_pins_h()
IN_CI = os.environ.get("CI", "").lower() == "true"


@pytest.fixture(scope="module")
def elf() -> Path:
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        message = "simavr not installed (apt-get install simavr libsimavr-dev libelf-dev)"
        if IN_CI:
            pytest.fail(message)
        pytest.skip(message)
    build_harness()
    return build_firmware()


class Pins:
    """The analog side of the board: what A0..A4 read, and what the harness saw per tick."""

    def __init__(self) -> None:
        self.counts = np.zeros(5, dtype=np.int64)
        self.ticks: list[Tick] = []
        self.sampled: list[np.ndarray] = []
        self.lock = threading.Lock()

    def __call__(self, tick: Tick) -> np.ndarray:
        with self.lock:
            counts = self.counts_for(len(self.ticks), tick)
            self.ticks.append(tick)
            self.sampled.append(counts)
            return counts

    def counts_for(self, n: int, tick: Tick) -> np.ndarray:
        return self.counts.copy()


class Numbered(Pins):
    """Each tick's counts name the tick: A0 + 512 A1 is its index, A2..A4 are seeded noise."""

    def __init__(self, seed: int = 0, high: int = 1024) -> None:
        super().__init__()
        self.rng = np.random.default_rng(seed)
        self.high = high

    def counts_for(self, n: int, tick: Tick) -> np.ndarray:
        return np.array([n % 512, n // 512, *self.rng.integers(0, self.high, 3)])


def index_of(reading_force: np.ndarray) -> int:
    c = force_to_counts(reading_force)
    return int(c[0] + 512 * c[1])


@pytest.fixture
def numbered(elf: Path) -> Iterator[tuple[Chip, Numbered]]:
    pins = Numbered(high=800)  # below the reflex
    with Chip(pins, elf, speed=0) as chip:
        yield chip, pins


def test_handshake_and_telemetry_counts_equal_the_adc_inputs_bit_for_bit(elf: Path) -> None:
    pins = Numbered()
    chip = Chip(pins, elf, speed=0)
    with chip, SerialHand(chip.port) as hand:
        assert (hand.info.protocol, hand.info.firmware[0]) == (1, p.FIRMWARE_MAJOR)
        readings = [hand.reset()] + [hand.step(np.full(5, 20.0)) for _ in range(40)]
    for r in readings:
        n = index_of(r.force_n)
        assert_array_equal(r.force_n, counts_to_force(pins.sampled[n]))  # bit for bit
        assert r.faults & ~Fault.FORCE_LIMIT == Fault.NONE  # A2..A4 go past the reflex
    seen = np.array([pins.sampled[index_of(r.force_n)][2:] for r in readings])
    assert seen.min() < 30 and seen.max() > 990  # the whole range went through
    assert [r.sequence for r in readings] == list(range(41))
    assert [e[2] for e in chip.events if e[0] == "reset"] == ["power", "host"]  # DTR on open


def test_tick_order_adc_first_then_the_command_then_its_pulses(elf: Path) -> None:
    """A reading is sampled before its tick applies the command it answers."""
    pins = Numbered(high=800)  # below the reflex, so every command acts
    chip = Chip(pins, elf, speed=0)
    commands = [np.full(5, 10.0 * k) + np.arange(5) for k in range(1, 9)]
    with chip, SerialHand(chip.port) as hand:
        before = chip.ticks
        first = hand.reset()
        readings = [hand.step(u) for u in commands]
        last = index_of(readings[-1].force_n)
        assert chip.wait(lambda: len(pins.ticks) > last + 1, 5.0)
    n0 = index_of(first.force_n)
    # RESET: an immediate tick, SETTLE_TICKS - 1 more holding the hand open, then tick 0.
    assert n0 - before in (SETTLE_TICKS, SETTLE_TICKS + 1)
    settle_us = pins.ticks[n0].time_us - pins.ticks[n0 - SETTLE_TICKS].time_us
    assert_allclose(settle_us, SETTLE_TICKS * PERIOD_US, atol=50)
    assert first.time_s == 0 and first.sequence == 0
    ticks = [index_of(r.force_n) for r in readings]
    assert ticks == list(range(n0 + 1, n0 + 1 + len(commands)))  # one tick per command
    for k, (u, n) in enumerate(zip(commands, ticks, strict=True)):
        want = CAL.intended_us(np.round(u * 100))
        previous = CAL.intended_us(np.round(commands[k - 1] * 100)) if k else CAL.min_us
        # At its own tick the pins still carry the previous command (the last frame of a
        # period carries +dither) ...
        assert_allclose(pins.ticks[n].width_us, previous + CAL.dither_us, atol=2.0)
        # ... and by the next tick's reading they carry this one (from the frame the tick
        # starts): every frame of the period, +, -, + the dither.
        assert_allclose(pins.ticks[n + 1].width_us, want + CAL.dither_us, atol=2.0)
        assert_allclose(pins.ticks[n + 1].shortest_us, want - CAL.dither_us, atol=2.0)
        assert_allclose(readings[k].servo_deg, u)


def test_every_servo_pulse_is_within_2_us_of_pins_h(elf: Path) -> None:
    pins = Pins()
    rng = np.random.default_rng(3)
    targets = [np.zeros(5), np.full(5, 180.0), rng.uniform(0, 180, 5), rng.uniform(0, 180, 5)]
    errors = []
    with Chip(pins, elf, speed=0) as chip, SerialHand(chip.port) as hand:
        hand.limits = hand.limits.__class__(max_slew_deg_per_s=1e6)
        hand.reset()
        for u in targets:
            for _ in range(3):  # the first tick after a change mixes old and new pulses
                reading = hand.step(u)
            n = len(pins.ticks)
            hand.step(u)
            hand.step(u)
            want = CAL.intended_us(np.round(reading.servo_deg * 100))
            for t in pins.ticks[n:]:
                errors += [t.shortest_us - (want - CAL.dither_us)]
                errors += [t.longest_us - (want + CAL.dither_us)]
                assert t.pulses >= 10
    err = np.array(errors)
    print(f"pulse width error {err.min():+.3f} .. {err.max():+.3f} us")
    assert np.all(np.abs(err) <= 2.0)


def test_servo_frames_restart_at_every_tick_with_the_dither(elf: Path) -> None:
    """Three frames per 56.8 ms tick (15 pulses), never the 2-3 of free-running 20 ms
    frames, so a command always takes effect at the same point of the period; each
    finger's pulses alternate the dither around the command."""
    pins = Pins()
    u = np.array([40.0, 30.0, 20.0, 50.0, 60.0])
    with Chip(pins, elf, speed=0) as chip, SerialHand(chip.port) as hand:
        hand.limits = hand.limits.__class__(max_slew_deg_per_s=1e6)
        hand.reset()
        for _ in range(3):
            hand.step(u)
        n = len(pins.ticks)
        for _ in range(12):
            hand.step(u)
        assert chip.wait(lambda: len(pins.ticks) > n + 12, 5.0)
    want = CAL.intended_us(np.round(u * 100))
    for t in pins.ticks[n : n + 12]:
        assert t.pulses == 15
        assert_allclose(t.longest_us - t.shortest_us, 2 * CAL.dither_us, atol=1.0)
        assert_allclose(0.5 * (t.longest_us + t.shortest_us), want, atol=1.0)


def test_command_watchdog_opens_the_hand_and_latches(numbered) -> None:
    chip, pins = numbered
    with SerialHand(chip.port, watchdog_periods=3) as hand:
        hand.reset()
        closed = hand.step(np.full(5, 30.0))
        n = index_of(closed.force_n)
        assert chip.wait(lambda: len(pins.ticks) > n + 6, 5.0)
        want_closed = CAL.intended_us(np.full(5, 3000))
        assert_allclose(pins.ticks[n + 1].width_us, want_closed + CAL.dither_us, atol=2.0)
        # Three periods without a command: the hand is open by the next tick's pulses.
        assert_allclose(pins.ticks[n + 5].width_us, CAL.min_us + CAL.dither_us, atol=2.0)
        late = hand.step(np.full(5, 30.0))
        assert Fault.WATCHDOG in late.faults
        assert_allclose(late.servo_deg, 0.0)  # latched: the command did not move the hand
        assert not Fault.WATCHDOG & hand.reset().faults  # RESET clears the latch


def test_the_avr_watchdog_resets_a_hung_chip_which_boots_open(numbered) -> None:
    chip, pins = numbered
    with SerialHand(chip.port, watchdog_periods=50) as hand:
        hand.reset()
        for _ in range(3):
            hand.step(np.full(5, 30.0))
        chip.hang()
        assert chip.wait(lambda: chip.events[-1][0] == "reset", 5.0), chip.events
        # The rebooted board says so (FAULT RESTARTED): the trial is spoiled, the hand open
        # (a command sent while it boots may be lost, as on a real board).
        late = hand.step(np.full(5, 30.0))
        assert Fault.WATCHDOG in late.faults
        assert_allclose(hand.step(np.full(5, 30.0)).servo_deg, 0.0)
        n = len(pins.ticks)
        assert chip.wait(lambda: len(pins.ticks) > n + 2, 5.0)
        assert_allclose(pins.ticks[-1].width_us, CAL.min_us + CAL.dither_us, atol=2.0)
        # The next trial configures the board again before arming it.
        again = hand.reset()
        assert (again.sequence, again.faults) == (0, Fault.NONE)
        hand.step(np.full(5, 30.0))
        assert chip.wait(lambda: len(pins.ticks) > n + 60, 10.0)  # 50 periods: no trip
        assert Fault.WATCHDOG not in hand.step(np.full(5, 30.0)).faults
    (_, hung_us, _), (kind, reset_us, cause) = [e for e in chip.events if e[0] != "host"][-2:]
    assert (kind, cause) == ("reset", "watchdog")
    assert 240_000 < reset_us - hung_us <= 256_100  # WDTO_250MS: 256 ms since the last WDR


class RawHost:
    """Frames straight onto the emulated UART, bypassing SerialHand's own checks."""

    def __init__(self, port: str) -> None:
        self.port = serial.serial_for_url(port, baudrate=115_200, timeout=0.02)
        self.reader = p.FrameReader()
        self.frames: list[p.Frame | p.ProtocolError] = []
        self.found_at = -1  # index in frames of what until() last returned

    def send(self, data: bytes) -> None:
        self.port.write(data)

    def read(self, seconds: float) -> list[p.Frame | p.ProtocolError]:
        deadline = time.monotonic() + seconds
        got = []
        while time.monotonic() < deadline:
            got += self.reader.feed(self.port.read(max(1, self.port.in_waiting)))
        self.frames += got
        return got

    def until(self, type_: M, ack: int | None = None, seconds: float = 3.0) -> tuple:
        """Fields of the next frame of this type (telemetry: acknowledging ``ack``)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            got = self.read(0.02)
            for i, f in enumerate(got):
                if isinstance(f, p.Frame) and f.type == type_:
                    fields = p.parse(f)
                    if ack is None or fields[1] == ack:
                        # One read can bring later frames too: remember where this one is.
                        self.found_at = len(self.frames) - len(got) + i
                        return fields
        raise AssertionError(f"no {type_.name} within {seconds} s")


def test_force_reflex_on_the_chip_lets_a_finger_open_but_not_close(elf: Path) -> None:
    pins = Pins()
    with Chip(pins, elf, speed=0) as chip:
        host = RawHost(chip.port)
        host.send(p.message(M.HELLO, 0))
        host.until(M.INFO)
        # A long command watchdog: the test waits on wall time while the chip runs faster.
        host.send(p.message(M.CONFIGURE, 0, 56_800, 1000, 840, 0, 18000, 0))
        host.until(M.CONFIG)
        host.send(p.message(M.RESET, 1, 0, 0))
        host.until(M.TELEMETRY, ack=1)
        host.send(p.message(M.COMMAND, 2, *[50.0] * 5))
        host.until(M.TELEMETRY, ack=2)
        pins.counts[:] = [839, 840, 900, 0, 1023]
        n = len(pins.ticks)  # the counts are read at the next tick: wait for it, not for time
        assert chip.wait(lambda: len(pins.ticks) > n + 1, 5.0)
        host.send(p.message(M.COMMAND, 3, 60.0, 60.0, 40.0, 60.0, 60.0))
        t = host.until(M.TELEMETRY, ack=3)
        n = len(pins.ticks)
        assert chip.wait(lambda: len(pins.ticks) > n + 1, 5.0)
    tick, ack, faults, mask, *counts = t[:9]
    assert (ack, faults, mask) == (3, Fault.FORCE_LIMIT, 0b10110)
    assert_array_equal(counts, [839, 840, 900, 0, 1023])
    assert_allclose(t[9:], [60.0, 50.0, 40.0, 60.0, 50.0])
    want = CAL.intended_us(np.array([6000, 5000, 4000, 6000, 5000]))
    assert_allclose(pins.ticks[-1].width_us, want + CAL.dither_us, atol=2.0)


def test_damaged_frames_never_hang_the_board_nor_act(elf: Path) -> None:
    """A fuzz of damaged, truncated, overlong and random frames among valid commands."""
    pins = Pins()
    rng = np.random.default_rng(11)
    valid: dict[int, list[float]] = {}
    with Chip(pins, elf, speed=0) as chip:
        host = RawHost(chip.port)
        host.send(p.message(M.HELLO, 0))
        host.until(M.INFO)
        host.send(p.message(M.CONFIGURE, 1, 56_800, 1000, 840, 0, 18000, 0))
        host.until(M.CONFIG)
        host.send(p.message(M.RESET, 2, 0, 0))
        host.until(M.TELEMETRY, ack=2)
        start = host.found_at  # tick 0 of the trial
        seq = 3
        for _ in range(150):
            u = [round(float(v), 2) for v in rng.uniform(0, 180, 5)]
            frame = bytearray(p.message(M.COMMAND, seq, *u))
            kind = rng.integers(0, 5)
            if kind == 0:
                valid[seq] = u
            elif kind == 1:  # one byte flipped (the delimiter kept)
                frame[int(rng.integers(0, len(frame) - 1))] ^= int(rng.integers(1, 256))
            elif kind == 2:  # truncated
                frame = frame[: int(rng.integers(1, len(frame) - 1))] + b"\x00"
            elif kind == 3:  # random bytes, some long enough to overflow the receiver
                frame = bytearray(rng.integers(1, 256, int(rng.integers(1, 120)), dtype=np.uint8))
                frame += b"\x00"
            else:  # a host message the board must refuse: wrong version, then stale seq
                frame = bytearray(p.encode_frame(p.Frame(type=M.COMMAND, seq=seq, version=9,
                                                         body=bytes(40))))  # fmt: skip
            host.send(bytes(frame))
            host.read(0.005)
            seq += 1
        host.read(0.3)
        host.send(p.message(M.COMMAND, seq, *[33.0] * 5))
        valid[seq] = [33.0] * 5
        host.until(M.TELEMETRY, ack=seq, seconds=10.0)  # however slow a loaded machine is
        events = list(chip.events)
    assert all(e[0] != "reset" or e[2] != "watchdog" for e in events), events  # never hung
    assert all(isinstance(f, p.Frame) for f in host.frames)  # the board sends valid frames only
    frames = [f for f in host.frames[start:] if isinstance(f, p.Frame)]
    telemetry = [p.parse(f) for f in frames if f.type == M.TELEMETRY]
    faults = [p.parse(f) for f in frames if f.type == M.FAULT]
    assert {t[1] for t in telemetry} <= set(valid) | {2}  # only valid commands acknowledged
    for t in telemetry:
        if t[1] in valid:
            assert_allclose(t[9:], valid[t[1]])
    assert telemetry[-1][1] == seq and telemetry[-1][0] == len(telemetry) - 1  # no tick lost
    codes = {f[0] for f in faults}
    assert p.FaultCode.BAD_FRAME in codes and p.FaultCode.BAD_MESSAGE in codes
    assert max(f[1] for f in faults if f[0] == p.FaultCode.BAD_FRAME) >= 40


def test_cli_emulate_firmware_serves_a_model_hand_until_sigterm(elf: Path) -> None:
    import json
    import signal
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "graspilc", "emulate", "--firmware", str(elf), "--backend",
           "lti", "--speed", "0", "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        info = json.loads(proc.stdout.readline())
        assert info["board"] == "firmware" and info["backend"] == "lti"
        with SerialHand(info["port"]) as hand:
            assert hand.reset().force_n.max() == 0.0
            forces = [hand.step(np.full(5, 60.0)).force_n for _ in range(15)]
        assert forces[0].max() == 0.0  # the first reading is still of the open period
        assert np.all(np.array(forces[-5:]) > 1.0)  # the model pushes back through the ADC
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err


class ThresholdHand(Hand):
    """Memoryless pads: 10 N on every finger whose servo was beyond 30 degrees this period."""

    def reset(self, seed: int | None = None) -> Reading:
        return Reading(0.0, np.zeros(5), np.zeros(5))

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        u = np.asarray(servo_deg, dtype=float)
        return Reading(0.0, read_force(np.where(u > 30.0, 10.0, 0.0)), u)

    def release(self) -> None:
        pass


def test_the_python_emulator_has_the_tick_order_of_the_firmware(elf: Path) -> None:
    """Same host session through the firmware on simavr and through the Python twin."""
    script = [0, 60, 60, 0, 0, 60, 60, 60]  # then a RESET while pressed
    runs = []
    # At a real board's pace: unpaced, the chip outruns a host that a loaded machine
    # delays, and a late command changes the ticks the test compares.
    fw = FirmwareEmulator(ThresholdHand(), elf, speed=1.0)
    for port in (fw.port, None):
        with contextlib.ExitStack() as stack:
            if port is None:
                port = stack.enter_context(emulated_port(ThresholdHand()))
            hand = stack.enter_context(SerialHand(port))
            hand.limits = SafetyLimits(max_slew_deg_per_s=1e6)
            readings = [hand.reset()] + [hand.step(np.full(5, float(u))) for u in script]
            readings.append(hand.reset())  # the last grasp pressed: does tick 0 show it?
            runs.append(readings)
    fw.close()
    firmware, twin = runs
    force = [r.force_n[0] for r in firmware]
    # A reading shows the command before the one it answers; tick 0 is of an open hand.
    assert_allclose(force, [0, 0, 0, 10, 10, 0, 0, 10, 10, 0], atol=0.02)  # 10 N in counts
    for a, b in zip(firmware, twin, strict=True):
        assert_array_equal(a.force_n, b.force_n)
        assert_array_equal(a.servo_deg, b.servo_deg)
        assert (a.sequence, a.faults) == (b.sequence, b.faults)


def test_a_campaign_through_the_firmware_learns(elf: Path, tmp_path: Path) -> None:
    """spool, one run, iterations 0-2, on the model hand behind the emulated chip."""
    from graspilc import campaign
    from graspilc.config import make_config
    from graspilc.store import Store

    fields = {"objects": ["spool"], "runs": 1, "iterations": 2, "seed": 5}
    model = campaign.make_hand(make_config({"backend": "lti", **fields}), "spool")

    def patient_host(config, obj):
        # A chip emulated on a loaded machine can fall behind the real board's pace:
        # the host waits a second for a tick instead of three periods.
        return SerialHand(config.port, frame_timeout_s=1.0)

    # At a real board's pace (speed 1), so that a loaded machine never makes the host late.
    with FirmwareEmulator(model, elf, speed=1.0) as fw, Store(tmp_path / "fw.sqlite") as db:
        config = make_config({"backend": "serial", "port": fw.port, **fields})
        cid = campaign.start(config, db, hand_factory=patient_host)
        thumb = campaign.summary(db, cid)["objects"]["spool"]["fingers"]["thumb"]
    norms = [it["error_norm_mean"] for it in thumb["iterations"]]
    print(f"delay {thumb['delay_samples']}, fit {thumb['fit_percent']:.0f} %, error norms", norms)
    assert thumb["delay_samples"] == 2  # the plant's sample and the board's
    assert [it["failed"] for it in thumb["iterations"]] == [0, 0, 0]
    assert norms[2] <= 0.5 * norms[0]


@pytest.mark.parametrize("dither_us", [None, [0.0, 2.5, 5.0, 10.0, 20.0]])
def test_the_mujoco_hand_behind_the_chip_is_driven_by_the_firmwares_own_pulses(
    elf: Path, dither_us: list[float] | None
) -> None:
    """No re-dither: each period the MuJoCo servos read the three frames the chip emitted,
    +, -, + the dither around the command (DITHER_COUNTS, or what the host set with
    DITHER), 20 ms apart, when the chip sent them."""
    from graspilc.hands.mujoco import MujocoHand

    class Recording(MujocoHand):
        def __init__(self) -> None:
            super().__init__("spool", noise_std_n=0.0)
            self.frames: list = []

        def step_pulses(self, frames):  # type: ignore[no-untyped-def]
            self.frames.append(frames)
            return super().step_pulses(frames)

    hand = Recording()
    u = np.array([40.0, 30.0, 20.0, 50.0, 60.0])
    with FirmwareEmulator(hand, elf, speed=0) as fw, SerialHand(fw.port) as host:
        host.limits = SafetyLimits(max_slew_deg_per_s=1e6)
        if dither_us is not None:
            host.set_dither(dither_us)
        host.reset()
        for _ in range(6):
            host.step(u)
        n = len(hand.frames)
        for _ in range(4):
            host.step(u)
        assert fw.chip.wait(lambda: len(hand.frames) > n + 4, 5.0)
    want_us = CAL.intended_us(np.round(u * 100))
    for frames in hand.frames[n : n + 4]:
        assert len(frames) == 3
        starts = np.array([f[0] for f in frames])
        # the first frame 4 ms after the tick's ADC read (the read and the tick's work)
        assert 0.0 < starts[0] < 0.005
        assert_allclose(np.diff(starts), 0.020, atol=1e-4)
        widths = np.array([CAL.min_us + f[1] * (CAL.max_us - CAL.min_us) / 180 for f in frames])
        sign = np.array([[1.0], [-1.0], [1.0]])
        dither = CAL.dither_us if dither_us is None else np.array(dither_us)
        assert_allclose(widths, want_us + sign * dither, atol=1.0)


def test_hand_deadband_through_the_chip_finds_the_modelled_band_with_the_dither_off(
    elf: Path,
) -> None:
    """The firmware's own pulses, the host's DITHER 0: the MuJoCo servos' 5 / 10 us dead
    band shows in the force; with the pin map's dither back it is hidden."""
    from graspilc.deadband import measure_deadband
    from graspilc.hands.mujoco import MujocoHand

    hand = MujocoHand("spool", seed=0, servo="ideal")
    with (
        FirmwareEmulator(hand, elf, speed=0) as fw,
        SerialHand(fw.port, frame_timeout_s=1.0) as host,
    ):
        host.set_dither(0.0)
        # four reversals, their median: through the chip the index's first one sometimes
        # reads twice the band (19-20 us in 2 of 3 tries, then 9-10 us), two read 14 us
        plain = measure_deadband(host, ("thumb", "index"), reversals=4)
        host.set_dither(CAL.dither_us)
        dithered = measure_deadband(host, ("thumb",), reversals=2)
    assert_allclose(plain.deadband_us, [5.0, 10.0], rtol=0.2)
    assert dithered.deadband_us[0] < 0.3 * 5.0


def test_emulators_started_together_build_the_firmware_one_at_a_time(elf: Path) -> None:
    """Five builds at once after a source changed (five `emulate --firmware` started
    together): without the build lock two or three of five failed, linking an object file
    another make was still writing."""
    sources = [elf.parents[1] / "board.cpp", elf.parents[1] / "graspilc_hand.ino"]
    for source in sources:
        source.touch()
    errors: list[BaseException] = []

    def build() -> None:
        try:
            assert build_firmware().stat().st_size > 0
        except BaseException as exc:  # collected for the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=build) for _ in range(5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
