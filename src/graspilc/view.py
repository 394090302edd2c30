"""Film a stored grasp on the MuJoCo hand: the controlled finger on the object, force beside.

:func:`film_grasp` takes one stored iteration of a MuJoCo campaign and plays it again
with what the campaign stored for it (each controlled finger's controller C and
feedforward, the campaign's reference, pre-grasp posture and the grasp's seed), so the
physics repeats the stored grasp; a camera renders every ``every``-th control period.
Each frame of the animated GIF (or MP4 with ffmpeg) shows the camera image and, beside
it, the stored force and reference of every controlled finger with a cursor at the
frame's time. A JSON next to the film holds the arrays drawn, the frame times, the
camera, and how far the replayed force is from the stored one (it should be 0: a
replay that differs is reported, never hidden).

Cameras (:data:`CAMERAS`): ``finger`` (default) looks along the object's axis at the
controlled finger's pad and the object, so the pad, the object and the contact between
them are in view; ``hand`` shows the whole hand.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc import campaign, loop, seeds
from graspilc.atomicfile import check_target, written_together
from graspilc.config import CampaignConfig, make_config
from graspilc.errors import ConfigError, DataError, HandError
from graspilc.hands.base import FINGERS, Hand, Reading
from graspilc.lti import make_tf
from graspilc.readfile import read_json
from graspilc.store import Store

__all__ = ["CAMERAS", "MAX_SIDE_PX", "AZIMUTH_OFFSET_DEG", "Film", "film_grasp"]

Array = npt.NDArray[np.float64]
CAMERAS: tuple[str, ...] = ("finger", "hand")
"""Camera presets of :func:`film_grasp`."""
MAX_SIDE_PX = 1920
"""Largest image side rendered (pixels)."""
SIDECAR_LIMIT_BYTES = 256 << 20
"""Largest film sidecar read back (bytes), to know it is one before it is replaced."""
AZIMUTH_OFFSET_DEG = 180.0
"""The finger camera looks this far round from the object-to-pad direction (degrees):
180 looks back along it, from behind the pad toward the object."""


@dataclass(frozen=True)
class Film:
    """What :func:`film_grasp` wrote and what it showed."""

    path: Path
    sidecar: Path
    frames: int
    replay_max_deviation_n: float
    """Largest difference between the replayed and the stored force (N)."""


class _Camera(Hand):
    """A MuJoCo hand whose every step may also be rendered (the physics is unchanged)."""

    def __init__(
        self, hand: Any, finger: str, camera: str, width: int, height: int, every: int
    ) -> None:
        import mujoco

        self.hand, self.every = hand, every
        self.period_s, self.limits, self.n_fingers = hand.period_s, hand.limits, hand.n_fingers
        m = hand.model
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
        try:
            self.renderer = mujoco.Renderer(m, height, width)
        except Exception as exc:  # mujoco raises plain errors for missing GL back ends
            raise HandError(
                f"cannot open an offscreen OpenGL context ({exc}); install libegl1 or "
                "libosmesa6 and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
            ) from exc
        self.camera = mujoco.MjvCamera()
        self.finger, self.preset = finger, camera
        self.images: list[npt.NDArray[np.uint8]] = []
        self.times: list[float] = []
        self.steps = 0
        self.filming = False

    def pad_position(self) -> Array:
        """World position of the filmed finger's pad now (m)."""
        m, d = self.hand.model, self.hand.data
        return np.array(d.xpos[m.body(f"{self.finger}_pad").id])

    def aim(self, pad: Array) -> dict[str, Any]:
        """Point the camera for the preset; returns its parameters (for the sidecar).

        ``pad`` is the filmed pad's position at contact (m). The ``finger`` preset looks
        at it from beyond the pad, slightly from below, along the line from the object's
        centre to the pad: the finger in front, its FSR pad (the dark block at the tip)
        pressing on the object behind it, in the middle of the image.
        """
        m, d = self.hand.model, self.hand.data
        cam = self.camera
        if self.preset == "hand":
            cam.lookat[:] = [0.0, 0.03, 0.03]
            cam.distance, cam.azimuth, cam.elevation = 0.32, 150.0, -20.0
        else:
            obj = np.array(d.xpos[m.body(self.hand.object.name).id])
            v = pad - obj
            cam.lookat[:] = pad
            cam.distance = 0.10
            cam.azimuth = float(np.degrees(np.arctan2(v[1], v[0]))) + AZIMUTH_OFFSET_DEG
            cam.elevation = 10.0
        return {
            "preset": self.preset,
            "lookat_m": [float(v) for v in cam.lookat],
            "distance_m": float(cam.distance),
            "azimuth_deg": float(cam.azimuth),
            "elevation_deg": float(cam.elevation),
        }

    def segmentation(self) -> npt.NDArray[np.int32]:
        """Geom id of every pixel of the current scene (-1: background)."""
        self.renderer.update_scene(self.hand.data, self.camera)
        self.renderer.enable_segmentation_rendering()
        try:
            seg = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        return np.where(seg[:, :, 1] == 5, seg[:, :, 0], -1)  # 5: mjOBJ_GEOM

    def _shoot(self, reading: Reading) -> None:
        if self.filming and self.steps % self.every == 0:
            self.renderer.update_scene(self.hand.data, self.camera)
            self.images.append(self.renderer.render().copy())
            self.times.append(float(reading.time_s))
        self.steps += 1

    def reset(self, seed: int | None = None) -> Reading:
        reading: Reading = self.hand.reset(seed)
        self.steps = 0
        self._shoot(reading)
        return reading

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        reading: Reading = self.hand.step(servo_deg)
        self._shoot(reading)
        return reading

    def release(self) -> None:
        self.hand.release()

    def close(self) -> None:
        self.renderer.close()
        self.hand.close()


def _stored_grasp(
    store: Store, cid: int, object_name: str, run: int, iteration: int
) -> tuple[CampaignConfig, list[Any], list[Any]]:
    info = store.campaign(cid)
    config = make_config(info.config, f"campaign {cid}")
    if config.backend != "mujoco":
        raise ConfigError(
            f"campaign {cid} ran on the {config.backend} backend; a film replays a MuJoCo "
            "campaign (run one with --backend mujoco)"
        )
    grouped = store.iterations(cid)
    its, designs = [], []
    for finger in config.fingers:
        it = grouped.get((object_name, finger), {}).get(run, {}).get(iteration)
        design = store.design(cid, object_name, finger)
        if it is None or design is None:
            continue  # a finger refused for this object did not grasp
        its.append(it)
        designs.append(design)
    if not its:
        runs = sorted({r for (o, _), rs in grouped.items() if o == object_name for r in rs})
        raise DataError(
            f"campaign {cid} has no stored {object_name} grasp at run {run}, iteration "
            f"{iteration} (runs with grasps: {runs or 'none'}); pick one `graspilc runs "
            "show` lists"
        )
    return config, its, designs


def film_grasp(
    store: Store,
    campaign_id: int,
    out: str | Path,
    object_name: str | None = None,
    run: int = 0,
    iteration: int | None = None,
    finger: str | None = None,
    camera: str = "finger",
    width: int = 480,
    height: int = 360,
    every: int = 2,
) -> Film:
    """Replay one stored grasp on the MuJoCo hand and film it with its force trace.

    Parameters
    ----------
    store : Store
        The store of a MuJoCo campaign.
    campaign_id : int
        Campaign.
    out : str or Path
        ``.gif`` (Pillow) or ``.mp4`` (needs ffmpeg); a ``.json`` of the same name is
        written next to it.
    object_name : str, optional
        Object; default the campaign's first.
    run, iteration : int
        The grasp; iteration defaults to the last stored one of the run.
    finger : str, optional
        Finger the camera looks at; default the campaign's first.
    camera : {"finger", "hand"}
        Camera preset (:data:`CAMERAS`).
    width, height : int
        Camera image (pixels), each 16 to :data:`MAX_SIDE_PX`.
    every : int
        Film every ``every``-th control period (the GIF plays in real time).

    Raises
    ------
    ConfigError
        Bad option, or a campaign that did not run on MuJoCo.
    DataError
        No such stored grasp.
    HandError
        No offscreen OpenGL here.
    """
    out = Path(out)
    if out.suffix not in (".gif", ".mp4"):
        raise ConfigError(f"film: expected a .gif or .mp4 file, found {out.name!r}")
    if camera not in CAMERAS:
        raise ConfigError(f"camera: expected one of {', '.join(CAMERAS)}, found {camera!r}")
    if not (16 <= width <= MAX_SIDE_PX and 16 <= height <= MAX_SIDE_PX) or every < 1:
        raise ConfigError(
            f"expected width and height in 16..{MAX_SIDE_PX} pixels and every >= 1, found "
            f"{width} x {height}, every {every}"
        )
    info = store.campaign(campaign_id)
    obj = object_name or info.config["objects"][0]
    if iteration is None:
        stored = store.iterations(campaign_id)
        done = [j for (o, _), rs in stored.items() if o == obj for j in rs.get(run, {})]
        iteration = max(done) if done else 0
    config, its, designs = _stored_grasp(store, campaign_id, obj, run, iteration)
    fingers = [it.finger for it in its]
    shown = finger or fingers[0]
    if shown not in fingers:
        raise ConfigError(f"finger: expected one of {', '.join(fingers)}, found {shown!r}")
    sidecar = out.with_suffix(".json")
    kept = [] if _is_film_sidecar(sidecar) else [sidecar]  # refused now, before filming
    check_target(out, "film")
    check_target(sidecar, "film sidecar", keep=sidecar in kept)
    hand: Any = campaign.make_hand(config, obj)  # a MujocoHand: the campaign ran on MuJoCo
    cam = _Camera(hand, shown, camera, width, height, every)
    models = [store.model(campaign_id, obj, f) for f in fingers]
    postures = np.array(
        [
            max(m.contact_deg - loop.PREGRASP_MARGIN_DEG, hand.limits.open_deg)
            if m is not None
            else math.nan
            for m in models
        ]
    )

    def replay() -> loop.TrialLog:
        return loop.run_trial(
            cam,
            [FINGERS.index(f) for f in fingers],
            [make_tf(d.C[0], d.C[1], d.dt) for d in designs],
            np.array([it.reference for it in its]),
            np.array([it.feedforward for it in its]),
            config.contact_threshold_n,
            seed=seeds.trial_seed(config.seed, seeds.object_key(obj), run, iteration),
            approach_speed_deg_per_s=config.approach_speed_deg_per_s,
            pregrasp_deg=None if np.any(np.isnan(postures)) else postures,
        )

    try:
        # A first replay finds where the pad touches; the second one is filmed from there.
        at_contact: list[Array] = []
        with loop.observe(lambda k, *_: at_contact.append(cam.pad_position()) if k == 0 else None):
            replay()
        aimed = cam.aim(at_contact[0])
        cam.filming = True
        log = replay()
        cam.filming = False
        contact = cam.segmentation()
    finally:
        cam.close()
    deviation = float(np.max(np.abs(log.force_n - np.array([it.force for it in its]))))
    t0 = float(log.time_s[0])
    trace = {
        f: {"time_s": it.time_s, "reference_n": it.reference, "force_n": it.force}
        for f, it in zip(fingers, its, strict=True)
    }
    frame_s = np.array(cam.times) - t0
    pad, body = hand.model.geom(f"{shown}_pad").id, hand.model.geom(hand.object.name).id
    sidecar_text = json.dumps(
        {
            "campaign": campaign_id,
            "object": obj,
            "run": run,
            "iteration": iteration,
            "finger": shown,
            "camera": aimed | {"width_px": width, "height_px": height},
            "frame_time_s": frame_s.tolist(),
            "trace": {f: {k: v.tolist() for k, v in d.items()} for f, d in trace.items()},
            "replay_force_n": {f: log.force_n[i].tolist() for i, f in enumerate(fingers)},
            "replay_max_deviation_n": deviation,
            "last_frame_pixels": {
                "pad": int(np.count_nonzero(contact == pad)),
                "object": int(np.count_nonzero(contact == body)),
                "pad_touching_object": _touching(contact, pad, body),
            },
        },
        indent=1,
    )
    with written_together([sidecar, out], "film", keep=kept) as (staged_sidecar, staged):
        _write_film(
            staged,
            cam.images,
            frame_s,
            trace,
            shown,
            every * hand.period_s,
            f"{obj}, run {run}, iteration {iteration}",
        )
        staged_sidecar.write_text(sidecar_text, encoding="utf-8")
    return Film(out, sidecar, len(cam.images), deviation)


def _is_film_sidecar(path: Path) -> bool:
    """Whether ``path`` is a regular file holding a sidecar an earlier film wrote.

    Such a file is replaced with its film; any other file of that name is the user's
    (e.g. ``graspilc-calibration.json`` beside ``graspilc-calibration.gif``) and is kept.
    """
    try:
        data = read_json(path, "film sidecar", limit_bytes=SIDECAR_LIMIT_BYTES)
    except (DataError, OSError):
        return False
    return isinstance(data, dict) and {"replay_max_deviation_n", "frame_time_s"} <= set(data)


def _touching(seg: npt.NDArray[np.int32], a: int, b: int) -> int:
    """Pixels of geom ``a`` with a 4-neighbour of geom ``b``: the contact, as seen."""
    ia, ib = seg == a, seg == b
    near = np.zeros_like(ib)
    near[1:, :] |= ib[:-1, :]
    near[:-1, :] |= ib[1:, :]
    near[:, 1:] |= ib[:, :-1]
    near[:, :-1] |= ib[:, 1:]
    return int(np.count_nonzero(ia & near))


def _write_film(
    out: Path,
    images: Sequence[npt.NDArray[np.uint8]],
    frame_s: Array,
    trace: dict[str, dict[str, Array]],
    shown: str,
    frame_period_s: float,
    title: str,
) -> None:
    """Camera image left, stored force and reference right, a cursor at each frame's time."""
    import matplotlib.animation
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h, w = images[0].shape[:2]
    # At least 640 x 300 pixels, so the trace stays readable beside a small image.
    fig = Figure(
        figsize=(max(2 * w, 640) / 100, max(h, 240) / 100 + 0.6), dpi=100, layout="constrained"
    )
    FigureCanvasAgg(fig)
    ax_img, ax = fig.subplots(1, 2)
    shown_img = ax_img.imshow(images[0])
    ax_img.set_axis_off()
    ax_img.set_title(f"{shown} on the {title.split(',')[0]} (MuJoCo)", fontsize=9)
    for k, (f, d) in enumerate(trace.items()):
        lw = 2.0 if f == shown else 1.0
        ax.plot(d["time_s"], d["reference_n"], color=f"C{k}", ls="--", lw=1.0)
        ax.plot(d["time_s"], d["force_n"], color=f"C{k}", lw=lw, label=f"{f}: y (r dashed)")
    ax.set_xlim(min(float(frame_s[0]), 0.0), float(max(d["time_s"][-1] for d in trace.values())))
    ax.set_xlabel("time from force control (s)", fontsize=9)
    ax.set_ylabel("force (N)", fontsize=9)
    ax.set_title(f"stored grasp: {title}", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    ax.tick_params(labelsize=8)
    cursor = ax.axvline(float(frame_s[0]), color="k", lw=1.0)
    ax.axvspan(float(frame_s[0]), 0.0, color="0.9", zorder=0)
    fps = max(1, round(1.0 / frame_period_s))  # whole frames per second: near real time
    if out.suffix == ".mp4":
        if not matplotlib.animation.FFMpegWriter.isAvailable():
            raise ConfigError(
                "an .mp4 film needs ffmpeg, which is not installed (apt-get install ffmpeg); "
                "write a .gif instead"
            )
        writer: Any = matplotlib.animation.FFMpegWriter(fps=fps)
    else:
        writer = matplotlib.animation.PillowWriter(fps=fps)
    try:
        with writer.saving(fig, str(out), dpi=100):
            for image, t in zip(images, frame_s, strict=True):
                shown_img.set_data(image)
                cursor.set_xdata([t, t])
                writer.grab_frame()
    except OSError as exc:
        raise ConfigError(f"cannot write the film {out}: {exc}; pass another --out") from exc
