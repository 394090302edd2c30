"""SerialHand against the emulator on a pseudo-terminal: equality, faults, release."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
import pytest
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.errors import DataError, HandError
from graspilc.hands.base import Fault, Hand, Reading, SafetyLimits
from graspilc.hands.emulator import BoardTiming, Emulator, LinkFaults, emulated_port
from graspilc.hands.fsr import read_force
from graspilc.hands.serial import SerialHand

FAST = {"frame_timeout_s": 0.05, "handshake_timeout_s": 2.0}


class ToyHand(Hand):
    """Deterministic first-order finger force with seeded sensor noise, behind the limits."""

    def __init__(self, gain: float = 0.3, noise_std_n: float = 0.05) -> None:
        self.gain = gain
        self.noise_std_n = noise_std_n
        self.rng = np.random.default_rng(0)
        self.released = 0

    def reset(self, seed: int | None = None) -> Reading:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.k = 0
        self.servo = np.full(5, self.limits.open_deg)
        self.true = np.zeros(5)
        self.force = read_force(self.true)
        return Reading(0.0, self.force, self.servo.copy(), sequence=0)

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        self.servo = self.limits.clamp(servo_deg, self.servo, self.period_s, self.force)
        self.true = 0.6 * self.true + 0.4 * self.gain * np.maximum(self.servo - 10.0, 0.0)
        self.force = read_force(self.true, self.rng, self.noise_std_n)
        self.k += 1
        faults = Fault.FORCE_LIMIT if np.any(self.force > self.limits.force_limit_n) else Fault.NONE
        return Reading(self.k * self.period_s, self.force, self.servo.copy(), faults, self.k)

    def release(self) -> None:
        self.released += 1
        self.servo = np.full(5, self.limits.open_deg)


def run_trial(hand: Hand, seed: int, n: int = 40, target_n: float = 8.0) -> list[Reading]:
    """A crude force loop whose commands are off any grid and depend on the readings."""
    readings = [hand.reset(seed=seed)]
    u = np.full(5, 5.0)
    for _ in range(n):
        u = u + 0.7 * (target_n - readings[-1].force_n) + 0.0123456789
        readings.append(hand.step(u))
    return readings


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    with Emulator(ToyHand(), watchdog_s=5.0) as emu:
        yield emu


def assert_same(a: list[Reading], b: list[Reading]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.force_n, y.force_n)
        np.testing.assert_array_equal(x.servo_deg, y.servo_deg)
        assert (x.faults, x.sequence, x.time_s) == (y.faults, y.sequence, y.time_s)


def test_trials_through_the_emulator_equal_trials_on_the_backend_a_tick_late() -> None:
    direct = BoardTiming(ToyHand())
    expected = [run_trial(direct, seed) for seed in (11, 12)]
    start = time.monotonic()
    with emulated_port(ToyHand()) as port, SerialHand(port, **FAST) as hand:
        assert (hand.info.protocol, hand.info.firmware_text) == (1, "2.1.0")
        got = [run_trial(hand, seed) for seed in (11, 12)]
        assert hand.trial_faults == Fault.NONE
    assert time.monotonic() - start < 5.0
    for e, g in zip(expected, got, strict=True):
        assert_same(e, g)
    assert max(r.force_n.max() for r in got[0]) > 7.0  # the loop did grasp


def test_release_on_close_reaches_the_backend(emulator: Emulator) -> None:
    with SerialHand(emulator.path, **FAST) as hand:
        run_trial(hand, 1, n=5)
    assert emulator.hand.released == 1  # type: ignore[attr-defined]
    np.testing.assert_array_equal(emulator.applied_deg[-1], np.zeros(5))


@pytest.mark.parametrize(
    ("kind", "link"),
    [
        ("drop", LinkFaults(drop=0.15)),
        ("corrupt", LinkFaults(corrupt=0.15)),
        ("duplicate", LinkFaults(duplicate=0.15)),
        ("delay", LinkFaults(delay=0.15, delay_s=0.08)),
    ],
)
def test_link_faults_are_reported_never_hidden(kind: str, link: LinkFaults) -> None:
    with Emulator(ToyHand(), link=link, seed=3, watchdog_s=5.0) as emu:
        with SerialHand(emu.path, max_missed_frames=10, **FAST) as hand:
            readings = run_trial(hand, 2, n=60)
            assert Fault.LOST_FRAMES in hand.trial_faults
        n_injected = emu.injected[kind]
        np.testing.assert_array_equal(emu.applied_deg[-1], np.zeros(5))
    assert n_injected >= 3
    flagged = [r for r in readings if Fault.LOST_FRAMES in r.faults]
    # Each injected fault spoils its own reading; a late or duplicated frame also the next.
    assert n_injected <= len(flagged) <= 2 * n_injected
    assert all(np.all(np.isfinite(r.force_n)) for r in readings)


def test_small_delays_within_the_timeout_are_lossless() -> None:
    link = LinkFaults(delay=0.3, delay_s=0.005)
    direct = run_trial(BoardTiming(ToyHand()), 4)
    with Emulator(ToyHand(), link=link, seed=1) as emu, SerialHand(emu.path, **FAST) as hand:
        got = run_trial(hand, 4)
        assert emu.injected["delay"] > 5
    assert_same(direct, got)


def test_disconnect_mid_trial_raises_and_the_board_opens_the_hand() -> None:
    link = LinkFaults(disconnect_after=10)
    with Emulator(ToyHand(), link=link, watchdog_s=0.2) as emu:
        hand = SerialHand(emu.path, **FAST)
        start = time.monotonic()
        with pytest.raises(HandError, match=r"found the link lost: .*graspilc hand check"):
            run_trial(hand, 1)
        assert time.monotonic() - start < 2.0
        assert Fault.DISCONNECTED in hand.trial_faults
        assert not emu.connected
        assert emu.join(2.0)  # the emulated board's watchdog opened the hand and it stopped
        np.testing.assert_array_equal(emu.applied_deg[-1], np.zeros(5))
        assert emu.hand.released == 1  # type: ignore[attr-defined]
        # Later calls say why the link is gone, not only that it is closed.
        with pytest.raises(HandError, match=r"found the link lost: .*graspilc hand check"):
            hand.step(np.zeros(5))


def test_ctrl_c_during_a_step_releases_the_hand(
    emulator: Emulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    with SerialHand(emulator.path, **FAST) as hand:
        run_trial(hand, 1, n=5)

        def interrupted(seq: int, resync: bool = False) -> Reading | None:
            raise KeyboardInterrupt

        monkeypatch.setattr(hand, "_await_telemetry", interrupted)
        with pytest.raises(KeyboardInterrupt):
            hand.step(np.full(5, 30.0))
        assert emulator.hand.released == 1  # type: ignore[attr-defined]
    assert emulator.hand.released == 1  # type: ignore[attr-defined]
    np.testing.assert_array_equal(emulator.applied_deg[-1], np.zeros(5))


def test_any_exception_in_a_trial_releases_the_hand(emulator: Emulator) -> None:
    with SerialHand(emulator.path, **FAST) as hand:
        hand.reset()
        hand.step(np.full(5, 20.0))
        with pytest.raises(DataError, match="expected finite servo commands"):
            hand.step(np.full(5, np.nan))
        np.testing.assert_array_equal(emulator.applied_deg[-1], np.zeros(5))
        hand.reset()
        with pytest.raises(ZeroDivisionError), hand:
            hand.step(np.full(5, 20.0))
            _ = 1 / 0
    assert emulator.hand.released == 2  # type: ignore[attr-defined]


def test_a_stalled_host_trips_the_board_watchdog_until_reset() -> None:
    with Emulator(ToyHand(), watchdog_s=0.1) as emu, SerialHand(emu.path, **FAST) as hand:
        hand.reset()
        hand.step(np.full(5, 30.0))
        time.sleep(0.3)
        reading = hand.step(np.full(5, 30.0))
        assert Fault.WATCHDOG in reading.faults
        np.testing.assert_array_equal(reading.servo_deg, np.zeros(5))
        assert Fault.WATCHDOG in hand.trial_faults
        assert hand.reset().faults == Fault.NONE
        assert hand.step(np.full(5, 1.0)).faults == Fault.NONE


def test_force_reflex_and_range_are_enforced_and_flagged(emulator: Emulator) -> None:
    limits = SafetyLimits(max_deg=120.0, force_limit_n=6.0)
    with SerialHand(emulator.path, limits=limits, **FAST) as hand:
        hand.reset()
        servo = [hand.step(np.full(5, 500.0)).servo_deg for _ in range(4)]
        np.testing.assert_allclose(servo[0], 600.0 * hand.period_s)  # slew limit
        assert np.all(servo[-1] <= 120.0)
        readings = [hand.step(np.full(5, 500.0)) for _ in range(10)]
        assert any(Fault.FORCE_LIMIT in r.faults for r in readings)
        held = [r for r in readings if np.all(r.force_n > 6.0)]
        assert held and all(np.all(r.servo_deg <= servo[-1]) for r in held)


def test_refusals_say_what_to_do(emulator: Emulator) -> None:
    with pytest.raises(HandError, match=r"within the board's 0.0..180.0 degrees.*narrow"):
        SerialHand(emulator.path, limits=SafetyLimits(max_deg=200.0), **FAST)
    with pytest.raises(HandError, match="period_us refused"):
        SerialHand(emulator.path, period_s=2.0, **FAST)
    refused = pytest.raises(HandError, match=r"expected reset\(\) before step\(\)")
    with SerialHand(emulator.path, **FAST) as hand, refused:
        hand.step(np.zeros(5))
    with pytest.raises(HandError, match="expected a serial port at '/dev/nonexistent"):
        SerialHand("/dev/nonexistent-graspilc")


def test_a_port_without_the_board_times_out() -> None:
    start = time.monotonic()
    with pytest.raises(HandError, match=r"answer HELLO within 0.3 s, found no answer"):
        SerialHand("loop://", handshake_timeout_s=0.3)  # loop:// echoes the host's own frames
    assert time.monotonic() - start < 1.0


def test_cli_hand_check_prints_versions_and_forces(emulator: Emulator) -> None:
    result = CliRunner().invoke(app, ["hand", "check", "--port", emulator.path])
    assert result.exit_code == 0, result.output
    assert "protocol 1, firmware 2.1.0" in result.output
    assert "0.000 0.000 0.000 0.000 0.000" in result.output
    assert "datasheet's curve: graspilc-calibration.json is not in" in result.output


def test_cli_ports_runs() -> None:
    result = CliRunner().invoke(app, ["ports", "--json"])
    assert result.exit_code == 0, result.output
    assert result.output.lstrip().startswith("[")


def test_the_campaign_lti_hand_through_the_emulator_is_bit_identical_a_tick_late() -> None:
    from graspilc.campaign import make_hand
    from graspilc.config import make_config

    config = make_config({"backend": "lti", "objects": ["spool"], "seed": 3})
    direct = BoardTiming(make_hand(config, "spool"))
    expected = [run_trial(direct, seed, n=80) for seed in (1, 2)]
    with emulated_port(make_hand(config, "spool")) as port, SerialHand(port, **FAST) as hand:
        got = [run_trial(hand, seed, n=80) for seed in (1, 2)]
    for e, g in zip(expected, got, strict=True):
        assert_same(e, g)
    assert any(Fault.FORCE_LIMIT in r.faults for r in got[0])  # the reflex path was exercised


def test_the_dither_is_set_on_the_board_and_bad_values_are_refused() -> None:
    import dataclasses

    with Emulator(ToyHand(), watchdog_s=5.0) as emu, SerialHand(emu.path, **FAST) as hand:
        board = emu._board
        assert board.dither_counts == (10, 20, 20, 20, 20)  # pins.h's at boot
        hand.set_dither([0.0, 1.0, 2.5, 10.0, 20.0])
        assert board.dither_counts == (0, 2, 5, 20, 40)
        hand.set_dither(0)
        assert board.dither_counts == (0,) * 5
        for bad in (20.5, -1.0, 0.3):
            with pytest.raises(HandError, match=r"0 to 20 us in steps of 0.5 us"):
                hand.set_dither(bad)
        assert board.dither_counts == (0,) * 5
        hand.info = dataclasses.replace(hand.info, firmware=(2, 0, 0))
        with pytest.raises(HandError, match=r"expected firmware 2.1 or later .* found 2.0.0"):
            hand.set_dither(5.0)
