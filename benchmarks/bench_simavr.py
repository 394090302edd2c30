"""The firmware on simavr: emulation speed with and without the harness's fixes, pulse widths.

    .venv/bin/python benchmarks/bench_simavr.py [--seconds 5]

Speed is simulated time per CPU second of the harness process (x real time), so that the
load of the machine (other processes on its 2 cores) does not enter: the harness is
single-threaded and CPU-bound when unpaced (``--speed 0``). Measured while a host drives
the chip with SerialHand (a command per tick, as in a grasp), the model answering the ADC
with constant counts. The harness without its fixes is built with ``-DNO_SPEED_FIXES``
(strict level triggering left on, the watchdog module left last in the I/O list). Pulse
widths: the shortest and longest pulse of each servo per tick over several commands,
against ``pins.h``'s width minus and plus its dither (``DITHER_COUNTS``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from graspilc.hands.serial import SerialHand
from graspilc.hands.simavr import (
    FIRMWARE_DIR,
    Chip,
    ServoCalibration,
    Tick,
    build_firmware,
    build_harness,
)


def drive(harness: Path, elf: Path, seconds: float) -> dict[str, float]:
    """Unpaced chip with a host stepping it for ``seconds``; speed and pulse errors."""
    cal = ServoCalibration.from_pins_h()
    ticks: list[Tick] = []

    def sample(tick: Tick) -> list[int]:
        ticks.append(tick)
        return [100, 200, 300, 400, 500]

    rng = np.random.default_rng(0)
    errors: list[float] = []
    with Chip(sample, elf, speed=0, harness=harness) as chip, SerialHand(chip.port) as hand:
        hand.limits = type(hand.limits)(max_slew_deg_per_s=1e9)
        hand.reset()
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            u = rng.uniform(0, 180, 5)
            for k in range(6):
                reading = hand.step(u)
                if k == 2:
                    start = len(ticks)
            want = cal.intended_us(np.round(reading.servo_deg * 100))
            for t in ticks[start + 1 :]:  # pulses of this command only, +- the dither
                errors += [*(t.shortest_us - want + cal.dither_us)]
                errors += [*(t.longest_us - want - cal.dither_us)]
    assert chip.stats is not None
    cycles, wall_s, cpu_s = chip.stats
    err = np.array(errors)
    return {
        "x_real_time_per_cpu_s": cycles / 16e6 / cpu_s,
        "x_real_time_wall": cycles / 16e6 / wall_s,
        "pulse_error_min_us": float(err.min()),
        "pulse_error_max_us": float(err.max()),
        "pulses_checked": int(err.size),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    elf = build_firmware()
    fixed = build_harness()
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            ["make", "-s", "-C", str(FIRMWARE_DIR / "simavr"), f"OBJDIR={tmp}",
             "CFLAGS=-O2 -DNO_SPEED_FIXES"],
            check=True,
        )  # fmt: skip
        plain = Path(tmp) / "graspilc-simavr"
        out = {
            "with_fixes": drive(fixed, elf, args.seconds),
            "without_fixes": drive(plain, elf, args.seconds),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
