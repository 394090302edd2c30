"""The analog hobby servo against the idealised one: identification, holding, dither.

Run ``.venv/bin/python benchmarks/bench_servo.py [--seeds 0,1,2] [--json FILE]`` (about
seven minutes on one core). A measurement, not a test: nothing here asserts on a number.

Three measurements on the MuJoCo hand, each for both servo models
(:data:`graspilc.hands.mujoco.SERVO_MODELS`):

1. The paper's identification experiment (thumb on the spool, :func:`graspilc.calibrate.
   calibrate`) on seeds 0-3: DC gain and time constant over the paper's, and the fit.
2. Holding: the thumb pressed 0.5-5.5 degrees past contact on the spool, 20 periods each
   after 10 of settling, per dither scale: the force per degree of command, the servo's
   torque per radian of position error (the band's tension times the horn radius over
   command minus horn angle), the pad's force over the band's, the horn's travel per
   second (every physics step; the wear a dither costs) and the spread of the force from
   period to period at a steady command (its hunting).
3. The dither: the default campaign (5 runs) on every object, its converged error and
   its floor (40 replays, :func:`graspilc.floor.campaign_floor`), per dither scale
   (times the board's ``DITHER_COUNTS``) and seed; and on the analog servo with the dither
   at the thumb's dead band as :func:`graspilc.deadband.measure_deadband` finds it (what a
   board does with a stored ``graspilc hand deadband``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from common import temporary_campaign
from graspilc import campaign, loop
from graspilc.calibrate import calibrate
from graspilc.config import CampaignConfig
from graspilc.deadband import measure_deadband
from graspilc.floor import campaign_floor
from graspilc.hands.mujoco import DITHER_DEG, FSR_NOISE_STD_N, MujocoHand
from graspilc.hands.servo import BOARD

DITHER_CASES = (("analog", 0.0), ("analog", 0.5), ("analog", 1.0), ("analog", 1.5))
DITHER_CASES += (("ideal", 0.0), ("ideal", 1.0))


def identification(servo: str, seeds: range) -> list[dict[str, float]]:
    """Each seed's identified DC gain and time constant over the paper's, and fit %."""
    out = []
    for seed in seeds:
        cal = calibrate(seed=seed, servo=servo)
        out.append(
            {
                "gain_ratio": cal.dc_gain_n_per_deg / cal.paper_dc_gain_n_per_deg,
                "tau_ratio": cal.time_constant_s / cal.paper_time_constant_s,
                "fit_percent": cal.fit_percent,
            }
        )
    return out


@contextlib.contextmanager
def horn_track(hand: MujocoHand) -> Iterator[list[float]]:
    """The thumb's horn angle after every physics step while inside (degrees)."""
    angles: list[float] = []
    real = mujoco.mj_step
    qpos = hand.model.joint("thumb_servo").qposadr[0]

    def stepped(m: mujoco.MjModel, d: mujoco.MjData, nstep: int = 1) -> None:
        for _ in range(nstep):
            real(m, d)
            angles.append(float(np.degrees(d.qpos[qpos])))

    mujoco.mj_step = stepped
    try:
        yield angles
    finally:
        mujoco.mj_step = real


def holding(servo: str, scale: float) -> dict[str, Any]:
    """The thumb held on the spool at steady commands past contact."""
    hand = MujocoHand("spool", seed=0, servo=servo, dither_deg=scale * np.asarray(DITHER_DEG))
    contact, _ = loop.approach(hand, [0], 0.2, 10.0, hand.reset(0))
    m = hand.model  # the horn radius: the servo's coefficient in the thumb's band
    horn_m = float(m.wrap_prm[m.tendon_adr[m.tendon("thumb_cable").id]])
    rows, travel, spread = [], [], []
    for past in np.arange(0.5, 5.51, 0.5):
        command = np.zeros(5)
        command[0] = contact[0] + past
        for _ in range(10):
            hand.step(command)
        held = []
        with horn_track(hand) as angles:
            for _ in range(20):
                hand.step(command)
                t = hand.cable_tension_n()[0]
                held.append((hand.servo_angle_deg()[0], t, hand.true_force_n()[0]))
        travel.append(np.abs(np.diff(angles)).sum() / (20 * hand.period_s))
        h = np.array(held)
        spread.append(h[:, 2].std())
        horn, tension, force = h.mean(axis=0)
        rows.append((past, command[0] - horn, tension, force))
    r = np.array(rows)
    return {
        "force_per_deg": float(np.polyfit(r[:, 0], r[:, 3], 1)[0]),
        "servo_nm_per_rad": float(np.polyfit(np.radians(r[:, 1]), horn_m * r[:, 2], 1)[0]),
        "pad_over_band": float(np.polyfit(r[:, 2], r[:, 3], 1)[0]),
        "force_at_5p5_deg_n": float(r[-1, 3]),
        "error_at_5p5_deg": float(r[-1, 1]),
        "horn_travel_deg_per_s": float(np.mean(travel)),
        "force_spread_n": float(np.mean(spread)),
    }


def dither_case(servo: str, scale: float, seed: int) -> dict[str, Any]:
    """The default campaign (5 runs) on this servo and dither: converged and floor."""
    dither = np.minimum(scale * np.asarray(DITHER_DEG), 2.0)

    def hand(config: CampaignConfig, object_name: str) -> MujocoHand:
        noise = FSR_NOISE_STD_N if config.noise_n is None else config.noise_n
        return MujocoHand(
            object_name, seed=config.seed, noise_std_n=noise, servo=servo, dither_deg=dither
        )

    config = CampaignConfig(seed=seed, runs=5)
    out: dict[str, Any] = {}
    with temporary_campaign(config, hand_factory=hand) as (store, cid, _):
        summary = campaign.summary(store, cid)
        for obj in config.objects:
            thumb = summary["objects"][obj]["fingers"].get("thumb")
            if not thumb or not thumb["iterations"]:
                out[obj] = None
                continue
            floor = campaign_floor(store, cid, obj, 40, 0, hand_factory=hand)
            f = floor["fingers"]["thumb"]["floor_n"]
            out[obj] = {"converged_n": thumb["converged_n"], "floor_n": f}
    return out


def measured_case(seed: int) -> dict[str, Any]:
    """The analog servo's thumb dead band as ``hand deadband`` measures it (dither off), and
    the default campaign with the board dithering by it (as a stored calibration does)."""
    hand = MujocoHand("spool", seed=seed, servo="analog", dither_deg=0.0)
    thumb_us = float(measure_deadband(hand, ("thumb",), seed=seed).deadband_us[0])
    thumb_dither_us = float(BOARD.dither_us[0])
    return {"thumb_deadband_us": thumb_us} | dither_case("analog", thumb_us / thumb_dither_us, seed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2", help="Seeds of the dither campaigns.")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    t0 = time.perf_counter()
    out: dict[str, Any] = {"identification": {}, "holding": {}, "dither": {}}
    for servo in ("analog", "ideal"):
        out["identification"][servo] = ident = identification(servo, range(4))
        print(servo, "identification:", json.dumps(ident), flush=True)
    for servo, scale in DITHER_CASES:
        key = f"{servo}, dither x{scale:g}"
        out["holding"][key] = held = holding(servo, scale)
        print(key, "holding:", json.dumps(held), flush=True)
    for servo, scale in DITHER_CASES:
        for seed in seeds:
            key = f"{servo}, dither x{scale:g}, seed {seed}"
            out["dither"][key] = case = dither_case(servo, scale, seed)
            print(key, json.dumps(case), flush=True)
    out["measured"] = {}
    for seed in seeds:
        out["measured"][f"seed {seed}"] = case = measured_case(seed)
        print(
            f"analog, dither at the measured dead band, seed {seed}", json.dumps(case), flush=True
        )
    out["seconds"] = time.perf_counter() - t0
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
