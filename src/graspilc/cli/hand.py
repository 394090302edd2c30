"""Commands for the real hand and its emulators: ``ports``, ``hand``, ``emulate``.

``hand check`` and ``hand calibrate`` talk to the board over a serial port; ``emulate``
puts a Python twin of the firmware, or the AVR build on simavr, on a pseudo-terminal.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Callable
from typing import Any

import typer
from rich.markup import escape

from graspilc.cli.options import floats
from graspilc.cli.output import console, err_console, fail, print_json, run_or_fail

__all__ = ["emulate", "hand_calibrate", "hand_check", "hand_deadband", "ports"]


def ports(as_json: bool = typer.Option(False, "--json", help="Print JSON.")) -> None:
    """List the serial ports of this machine (the hand's board is usually /dev/ttyACM0)."""
    from graspilc.hands.serial import list_ports

    found = list_ports()
    if as_json:
        print_json(found)
    elif not found:
        console.print("no serial ports found; is the board plugged in?")
    for info in [] if as_json else found:
        console.print(f"{info['device']}  {escape(info['description'])}", highlight=False)


def hand_check(
    port: str = typer.Option(..., "--port", help="Serial port or pyserial URL of the board."),
) -> None:
    """Handshake with the board and read the five fingertip forces once."""
    from graspilc.hands.base import FINGERS
    from graspilc.hands.calibration import default_calibration
    from graspilc.hands.serial import check_hand

    calibration = run_or_fail(default_calibration)
    result = run_or_fail(lambda: check_hand(port, calibration=calibration))
    console.print(
        f"{result['port']}: protocol {result['protocol']}, firmware {result['firmware']}",
        highlight=False,
    )
    console.print(" ".join(FINGERS) + " (N)", highlight=False)
    console.print(" ".join(f"{f:.3f}" for f in result["force_n"]), highlight=False)
    if calibration is None or not calibration.curves:
        where = "holds no force curves" if calibration else "is not in this folder"
        console.print(
            f"forces from the FSR datasheet's curve: graspilc-calibration.json {where} "
            f"(`graspilc hand calibrate --port {port}` writes them)",
            highlight=False,
            soft_wrap=True,
        )
    else:
        made = calibration.created or "at an unknown time"
        console.print(
            f"forces from graspilc-calibration.json (made {made} on "
            f"{calibration.source or 'an unnamed port'})",
            highlight=False,
            soft_wrap=True,
        )
    if calibration is not None and calibration.deadband_us:
        bands = ", ".join(f"{f} {us:g} us" for f, us in calibration.deadband_us.items())
        console.print(
            f"servo pulse dither from the dead bands stored there: {bands}",
            highlight=False,
            soft_wrap=True,
        )
    if result["faults"]:
        console.print(f"faults: {', '.join(result['faults'])}", highlight=False)


def hand_calibrate(
    port: str = typer.Option(..., "--port", help="Serial port or pyserial URL of the board."),
    weights: str = typer.Option(
        "0,0.98,1.96,4.9,9.81,14.7",
        "--weights",
        help="Forces of the known weights (N; 100 g = 0.98 N), 0 for an unloaded pad.",
    ),
    fingers: str = typer.Option(
        "thumb,index,middle,ring,little", "--fingers", help="Comma-separated fingers."
    ),
    samples: int = typer.Option(20, "--samples", min=1, help="Readings averaged per weight."),
    out: str | None = typer.Option(
        None, "--out", help="Calibration file (default: graspilc-calibration.json here)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the calibration as JSON."),
) -> None:
    """Known weights on each fingertip: record raw counts, fit a force curve per finger.

    The curve is F = a G^b in the FSR's conductance G (the datasheet's log-log line;
    b = 1 is conductance proportional to force). The file it writes is used by the serial
    backend (`graspilc run --backend serial`, `graspilc hand check`) from then on.
    """
    import os
    from pathlib import Path

    from rich.table import Table

    from graspilc.errors import DataError
    from graspilc.hands.calibration import DEFAULT_CALIBRATION_PATH, calibrate, load_calibration
    from graspilc.hands.serial import SerialHand

    forces = floats(weights, "--weights")
    names = [f.strip() for f in fingers.split(",") if f.strip()]

    def place(finger: str, force_n: float) -> None:
        what = "nothing" if force_n == 0 else f"{force_n:g} N ({force_n / 9.80665 * 1e3:.0f} g)"
        err_console.print(f"put {what} on the {finger}'s pad alone, then press Enter", end="")
        sys.stdin.readline()

    def job() -> Any:
        path = Path(out or DEFAULT_CALIBRATION_PATH)
        with SerialHand(port) as hand:
            cal = calibrate(hand, place, forces, names, samples, source=port)
        try:  # the servos' dead bands stored there before stay with the new curves
            bands = load_calibration(path).deadband_us if os.path.lexists(path) else {}
        except DataError:
            bands = {}
        return cal, dataclasses.replace(cal, deadband_us=bands).save(path)

    cal, path = run_or_fail(job)
    if as_json:
        print_json(cal.as_dict() | {"path": str(path)})
        return
    for name, curve in cal.curves.items():
        table = Table(
            "weight (N)",
            "counts (mean ± std)",
            "calibrated (N)",
            "residual (N)",
            "datasheet (N)",
            title=f"{name}: F = {curve.a_n:.4g} G^{curve.b:.4f} (G in µS)",
        )
        for pt in curve.points:
            table.add_row(
                f"{pt.force_n:g}",
                f"{pt.counts_mean:.1f} ± {pt.counts_std:.1f}",
                f"{pt.fitted_n:.3f}",
                f"{pt.residual_n:+.3f}",
                f"{pt.datasheet_n:.3f}",
            )
        console.print(table)
        console.print(
            f"RMS residual {curve.rms_residual_n:.3f} N (best line F = a G: "
            f"{curve.linear_rms_n:.3f} N)",
            highlight=False,
        )
    console.print(f"wrote {path}; the serial backend uses it from now on", highlight=False)


def hand_deadband(
    port: str | None = typer.Option(
        None, "--port", help="Serial port or pyserial URL of the board (or an emulator's)."
    ),
    backend: str | None = typer.Option(
        None, "--backend", help="mujoco: measure the simulated hand instead of a board."
    ),
    object_name: str = typer.Option("spool", "--object", help="Object, with --backend."),
    servo: str = typer.Option(
        "ideal", "--servo", help="Servo model, with --backend: ideal or analog."
    ),
    dither: bool = typer.Option(
        False,
        "--dither/--no-dither",
        help="Measure with the pulse dither on (by default a board's is set to 0 while "
        "measuring, and the dead bands found are stored; with it on, nothing is stored).",
    ),
    fingers: str = typer.Option(
        "thumb,index,middle,ring,little", "--fingers", help="Comma-separated fingers."
    ),
    preload: float = typer.Option(1.0, "--preload", help="Command past contact (degrees)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the hand's reset."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Measure each finger's servo dead band from its force, a finger in contact.

    Closes the fingers on the object in the hand, then steps each command down and up
    in 1 us pulse increments, reversing after every move; the smallest reversing step
    that changes the force is the dead band. The board's pulse dither hides the dead band,
    so a board (firmware 2.1 or later) measures with it set to 0; the dead bands are stored
    with the calibration (graspilc-calibration.json here), and the board dithers by them
    from then on. With --dither the result is the dead band the dither leaves (not stored).
    """
    from graspilc.deadband import measure_deadband
    from graspilc.errors import HandError
    from graspilc.hands.base import Hand

    if (port is None) == (backend is None):
        fail("give either --port (a board or an emulator) or --backend mujoco")
    if backend is not None and backend != "mujoco":
        fail(f"--backend: expected mujoco, found {backend!r}")
    names = tuple(f.strip() for f in fingers.split(",") if f.strip())

    def job() -> tuple[Any, Any]:
        """The measurement, and where its dead bands were stored (None: not stored)."""
        hand: Hand
        if port is not None:
            from graspilc.hands.calibration import Calibration, default_calibration
            from graspilc.hands.serial import SerialHand
            from graspilc.hands.servo import BOARD

            known = default_calibration()
            board = SerialHand(port, calibration=known)
            with board:
                if dither:
                    return measure_deadband(board, names, seed=seed, preload_deg=preload), None
                try:
                    board.set_dither(0.0)
                except HandError as exc:
                    raise HandError(f"{exc}; or measure with --dither") from exc
                stored = known or Calibration({})
                try:
                    result = measure_deadband(board, names, seed=seed, preload_deg=preload)
                    measured = {
                        f: float(us)
                        for f, us in zip(result.fingers, result.deadband_us, strict=True)
                        if math.isfinite(us)
                    }
                    bands = {**stored.deadband_us, **measured}
                    stored = dataclasses.replace(stored, deadband_us=bands)
                    return result, stored.save()
                finally:  # the dither of the dead bands known now, the pin map's elsewhere
                    board.set_dither(stored.dither_us(BOARD.dither_us))
        else:
            from graspilc.hands.mujoco import DITHER_DEG, MujocoHand

            hand = MujocoHand(
                object_name, seed=seed, servo=servo, dither_deg=DITHER_DEG if dither else 0.0
            )
        with hand:
            return measure_deadband(hand, names, seed=seed, preload_deg=preload), None

    result, saved = run_or_fail(job)
    rows = [
        {
            "finger": f,
            "deadband_us": float(us),
            "deadband_deg": float(deg),
            "reversals_us": [float(v) for v in rev],
        }
        for f, us, deg, rev in zip(
            result.fingers,
            result.deadband_us,
            result.deadband_deg,
            result.reversals_us,
            strict=True,
        )
    ]
    if as_json:
        print_json(rows)
        return
    for row in rows:
        steps = ", ".join(f"{v:g}" for v in row["reversals_us"])
        console.print(
            f"{row['finger']}: dead band {row['deadband_us']:.1f} us "
            f"({row['deadband_deg']:.3f} deg; reversing steps {steps} us)",
            highlight=False,
        )
    if saved is not None:
        console.print(
            f"stored in {saved}: the board dithers by these dead bands from now on",
            highlight=False,
        )


BENCH_WEIGHTS = "0,0.98,1.96,4.9,9.81,14.7"
BENCH_FINGERS = "thumb,index,middle,ring,little"
MAX_WEIGHT_N = 19.62
"""The FSR's full scale (N): a heavier weight only saturates it."""


def emulate(
    firmware: bool = typer.Option(
        False,
        "--firmware",
        help="Run the real AVR firmware on simavr's ATmega328P (ELF given after it, or built "
        "with make -C firmware).",
    ),
    elf: str | None = typer.Argument(None, help="Firmware ELF for --firmware.", show_default=False),
    backend: str = typer.Option(
        "lti", "--backend", help="Backend behind the board: lti, mujoco, bench (weights)."
    ),
    object_name: str = typer.Option("spool", "--object", help="Object in the hand."),
    seed: int = typer.Option(0, "--seed", help="Seed of the backend."),
    fsr_exponent: float = typer.Option(
        1.0, "--fsr-exponent", help="FSR conductance ~ force^this (1: the datasheet's)."
    ),
    fsr_ohm: float = typer.Option(
        2000.0, "--fsr-ohm", help="FSR resistance at full scale (ohm; datasheet 2000)."
    ),
    weights: str = typer.Option(
        BENCH_WEIGHTS, "--weights", help="bench: the weights, as calibrate asks."
    ),
    fingers: str = typer.Option(
        BENCH_FINGERS, "--fingers", help="bench: fingers, as calibrate asks."
    ),
    speed: float = typer.Option(
        1.0, "--speed", help="--firmware: chip clock against real time (0: as fast as possible)."
    ),
    as_json: bool = typer.Option(
        False, "--json", help="First stdout line: one JSON object with the port."
    ),
) -> None:
    """Emulate the hand's board on a pseudo-terminal until Ctrl+C or SIGTERM.

    Without --firmware the board is graspilc's Python twin of the firmware, stepped in
    lockstep with the host's commands; with --firmware it is the AVR build itself on an
    emulated chip, its servo pulses driving the backend and the backend's forces its ADC.
    --backend bench is the calibration bench: an open hand whose pads carry the weights in
    the order `graspilc hand calibrate` asks for them; with --fsr-exponent/--fsr-ohm its
    sensors are off the datasheet's curve, as a real part is.
    """
    import signal
    import time

    if backend not in ("lti", "mujoco", "bench"):
        fail(f"--backend: expected lti, mujoco or bench, found {backend!r}")
    from graspilc.objects import OBJECTS

    if object_name not in OBJECTS:
        fail(f"--object: expected one of {', '.join(OBJECTS)}, found {object_name!r}")
    bench_only = {"--weights": weights != BENCH_WEIGHTS, "--fingers": fingers != BENCH_FINGERS}
    given = [name for name, changed in bench_only.items() if changed]
    if backend != "bench" and given:
        fail(
            f"{' and '.join(given)}: the weights and fingers of the calibration bench, found "
            f"with --backend {backend}; add --backend bench, or leave them out"
        )
    if elf is not None and not firmware:
        fail(f"expected --firmware before the ELF {elf!r}, found it alone; add --firmware")
    from graspilc.campaign import make_hand
    from graspilc.config import make_config
    from graspilc.hands.base import Hand
    from graspilc.hands.calibration import WeightBench
    from graspilc.hands.emulator import Emulator
    from graspilc.hands.fsr import FsrSpec
    from graspilc.hands.simavr import FirmwareEmulator

    spec = run_or_fail(
        lambda: FsrSpec(resistance_at_full_scale_ohm=fsr_ohm, conductance_exponent=fsr_exponent)
    )
    hand: Hand
    if backend == "bench":
        from graspilc.hands.base import FINGERS

        names = [f.strip() for f in fingers.split(",") if f.strip()]
        if not names or set(names) - set(FINGERS):
            fail(f"--fingers: expected names among {', '.join(FINGERS)}, found {fingers!r}")
        loads = floats(weights, "--weights")
        if not all(math.isfinite(w) and 0.0 <= w <= MAX_WEIGHT_N for w in loads):
            fail(f"--weights: expected forces of 0 to {MAX_WEIGHT_N:g} N, found {weights!r}")
        hand = WeightBench(loads, names, seed=seed)
    else:
        config = run_or_fail(
            lambda: make_config({"backend": backend, "objects": [object_name], "seed": seed})
        )
        hand = run_or_fail(lambda: make_hand(config, object_name))

    def stop(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    running: Callable[[], bool]
    close: Callable[[], None]
    if firmware:
        chip = run_or_fail(lambda: FirmwareEmulator(hand, elf, speed=speed, spec=spec, seed=seed))
        running, close = (lambda: chip.chip.running), chip.close
        info: dict[str, Any] = {"port": chip.port, "board": "firmware", "elf": str(chip.chip.elf)}
    else:
        twin = Emulator(hand, spec=spec).start()
        running, close = (lambda: not twin.join(0.0)), twin.stop
        info = {"port": twin.path, "board": "python"}
    info |= {"backend": backend, "object": object_name, "seed": seed}
    if as_json:
        sys.stdout.write(json.dumps(info) + "\n")
    else:
        console.print(f"emulating the hand ({info['board']} board, {backend}, {object_name}) on",
                      highlight=False)  # fmt: skip
        sys.stdout.write(info["port"] + "\n")
    sys.stdout.flush()
    try:
        while running():
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        run_or_fail(close)
    if not as_json:
        console.print("stopped")
