"""Physical simulation of the IFRH in MuJoCo, with the paper's three objects.

The model (``assets/ifrh.xml``, documented in ``assets/README.md``) has five cable-driven
fingers with elastic knuckles, hobby-servo actuators and a viscoelastic fingertip pad
over each FSR. :class:`MujocoHand` drives it one control period at a time behind the
:class:`~graspilc.hands.base.Hand` interface; the pad's contact normal force goes
through the FSR path every backend shares (:func:`graspilc.hands.fsr.read_force`).

:func:`calibrate` runs the paper's identification grasp (thumb on the spool, position
command relative to contact) and fits the ARX model; :func:`render_grasp` draws a grasp
offscreen.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

from graspilc.errors import ConfigError, HandError

try:  # MuJoCo loads the OpenGL back end MUJOCO_GL names when it is imported
    import mujoco
except (ImportError, AttributeError, RuntimeError, OSError) as _exc:
    raise HandError(
        f"cannot load MuJoCo with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} ({_exc}); "
        "unset MUJOCO_GL, or set MUJOCO_GL=egl or MUJOCO_GL=osmesa with libegl1 or "
        "libosmesa6 installed"
    ) from _exc
from graspilc.hands.base import FINGERS, SAMPLE_PERIOD_S, Fault, Hand, Reading, SafetyLimits
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, read_force
from graspilc.hands.parameters import HandParameters, apply_parameters
from graspilc.loop import identification_grasp as loop_identification_grasp
from graspilc.paper import PAPER_PLANT_DEN, PAPER_PLANT_NUM
from graspilc.sysid import ArxModel, fit_arx

__all__ = [
    "MODEL_FILE",
    "DEFAULT_SUBSTEPS",
    "DEADBAND_DEG",
    "PULSE_US_PER_DEG",
    "DITHER_DEG",
    "SERVO_FRAME_S",
    "UNSTABLE_WARNINGS",
    "FSR_NOISE_STD_N",
    "ObjectSpec",
    "OBJECTS",
    "model_path",
    "object_spec",
    "MujocoHand",
    "Calibration",
    "dc_gain_and_time_constant",
    "identification_grasp",
    "calibrate",
    "render_grasp",
]

Array = npt.NDArray[np.float64]

MODEL_FILE = "ifrh.xml"
"""MJCF file of the hand and its objects, under ``graspilc/hands/assets``."""

DEFAULT_SUBSTEPS = 28
"""Physics steps per control period: 0.0568 s / 28 = 2.03 ms (see ``assets/README.md``)."""

DEADBAND_DEG: tuple[float, ...] = (0.45, 0.9, 0.9, 0.9, 0.9)
"""Servo dead band per finger (degrees): 5 us (MG995) and 10 us (SG90) of pulse width
over about 2000 us for 180 degrees. The servo ignores command changes smaller than this."""

PULSE_US_PER_DEG = (2400 - 544) / 180.0
"""Pulse width per degree of the firmware's servo calibration (``firmware/pins.h``)."""

DITHER_DEG: tuple[float, ...] = tuple(us / PULSE_US_PER_DEG for us in (3.5, 7.0, 7.0, 7.0, 7.0))
"""The firmware's pulse dither per finger (``DITHER_COUNTS`` in ``firmware/pins.h``, in
0.5 us Timer1 counts: 10 for the thumb, 20 for the 9 g fingers): at least each servo's
dead band, so every frame moves the servo whatever the command does (at half the dead
band a command step between 0.1 and 1 dead band can leave the set point stuck)."""

SERVO_FRAME_S = 0.020
"""Servo pulse frame (s): a hobby servo reads one pulse width every 20 ms (50 Hz), so a
command change takes effect at the next frame, and its dead band compares pulse widths
frame by frame."""

UNSTABLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)
"""MuJoCo warnings that mean the simulation diverged (it then resets the state)."""
_UNSTABLE = np.array([int(w) for w in UNSTABLE_WARNINGS])

FSR_NOISE_STD_N = 0.05
"""Default FSR noise (N): about 0.25 % of the 19.62 N range, the spread of a real FSR
channel read through a 10-bit ADC at rest."""


@dataclass(frozen=True)
class ObjectSpec:
    """An object of the paper as placed in the simulated hand.

    Attributes
    ----------
    name : str
        Key in :data:`OBJECTS`, also the body and geom name in the MJCF.
    default_reference_n : float
        Fingertip force the grasp holds unless told otherwise (N).
    position_m : tuple of float
        Centre of the object in the palm frame (m): x across the palm, y out of the
        palm face, z along the fingers. Chosen so that the thumb's pad is the first
        part of the thumb to touch.
    pad_fingers : tuple of str
        Fingers whose FSR pad, not another part of the finger, touches the object first
        when the hand closes and stays on it under load: only these can hold a force.
    soft : bool
        Whether the object is compliant (soft contact) rather than rigid.
    description : str
        What it is, its size, and how it is modelled.
    finger_reference_n : float
        Force the four 9 g fingers hold (N): their SG90 servos stall at about 4 N at the
        pad (``assets/README.md``, finger force capacity), so they hold about 60 % of
        that, whatever the thumb holds; the identification grasp goes to 1.2 times it,
        still clear of the stall where the force stops following the servo.
    """

    name: str
    default_reference_n: float
    position_m: tuple[float, float, float]
    pad_fingers: tuple[str, ...]
    soft: bool
    description: str
    finger_reference_n: float = 2.5

    def reference_n(self, finger: str) -> float:
        """Default force reference of one finger on this object (N)."""
        if finger == "thumb":
            return self.default_reference_n
        return min(self.default_reference_n, self.finger_reference_n)

    def check_pads(self, fingers: Sequence[str]) -> None:
        """Refuse fingers whose pad does not touch this object in the simulated hand."""
        bad = [f for f in fingers if f not in self.pad_fingers]
        if bad:
            raise ConfigError(
                f"the pad of {', '.join(bad)} does not touch the {self.name} in the simulated "
                f"hand (pads that do: {', '.join(self.pad_fingers)}); leave "
                f"{'it' if len(bad) == 1 else 'them'} out of --fingers"
            )


OBJECTS: dict[str, ObjectSpec] = {
    "spool": ObjectSpec(
        "spool",
        10.0,
        (0.0, 0.05, 0.035),
        FINGERS,
        False,
        "spool of thread, rigid cylinder 57.15 mm (2.25 in) across, 63.5 mm long",
    ),
    "ball": ObjectSpec(
        "ball",
        4.5,
        (0.0, 0.05, 0.035),
        FINGERS,
        True,
        "stress ball, 63.5 mm foam sphere, soft contact (solref/solimp)",
        2.0,
    ),
    "dowel": ObjectSpec(
        "dowel",
        7.0,
        (0.0, 0.05, 0.03),
        ("thumb", "index", "middle", "ring"),
        False,
        "wooden dowel, rigid cylinder 12.7 mm (0.5 in) across, 300 mm long",
    ),
}
"""The paper's three objects. The ball's reference is lower (a foam ball squeezed to
10 N flattens by well over a centimetre); the dowel's 7 N: rigid like the spool but a
line contact on a 12.7 mm rod over a 7 mm pad, so less force for the same hold."""


def model_path() -> Path:
    """Path of the MJCF file shipped with graspilc."""
    return Path(str(resources.files("graspilc.hands") / "assets" / MODEL_FILE))


def object_spec(object_name: str) -> ObjectSpec:
    """The :class:`ObjectSpec` of a named object, with a clear error for unknown names."""
    try:
        return OBJECTS[object_name]
    except KeyError:
        raise ConfigError(
            f"expected an object among {sorted(OBJECTS)}, found {object_name!r}; "
            "pass one of those names"
        ) from None


class MujocoHand(Hand):
    """The IFRH simulated in MuJoCo, holding one of :data:`OBJECTS`.

    The object is a static body: it stays in place whatever pushes on it, so the thumb
    alone can press on it, and contact forces are those of the real solver.

    Parameters
    ----------
    object_name : str
        Key of :data:`OBJECTS`.
    seed : int or numpy.random.Generator, optional
        Seed or generator of the FSR noise.
    noise_std_n : float
        FSR noise standard deviation (N); 0 for noise-free readings.
    substeps : int
        Physics steps per control period; the time step is ``period_s / substeps``.
    limits : SafetyLimits
        Command limits applied at every step.
    fsr : FsrSpec
        Sensor channel of every fingertip.
    parameters : HandParameters, optional
        This hand's deviations from the nominal model (a tolerance study's sample).
    dither_deg : float or sequence of float
        Amplitude of the board's pulse dither per finger (degrees, >= 0): the pulse
        width of each servo frame is the command plus ``+dither_deg`` and ``-dither_deg``
        on alternate frames (the firmware's pulse generator, ``graspilc_hand.ino``).
        With ``2 dither_deg`` above the dead band every frame moves the servo, so its
        set point follows the command's average instead of sticking within the dead
        band; the 25 Hz ripple is filtered by the servo's lag. Default
        :data:`DITHER_DEG`; 0 for plain pulses.
    frame_sync : bool
        The board starts a servo frame at every sample tick (frames of 20, 20 and
        16.8 ms in a 56.8 ms period, the dither's sign restarting with +), so a command
        always takes effect at the same point of the period; False for free-running
        20 ms frames, whose phase against the sample clock differs from grasp to grasp.
    """

    def __init__(
        self,
        object_name: str = "spool",
        seed: int | np.random.Generator | None = None,
        noise_std_n: float = FSR_NOISE_STD_N,
        substeps: int = DEFAULT_SUBSTEPS,
        limits: SafetyLimits | None = None,
        fsr: FsrSpec = DEFAULT_FSR,
        parameters: HandParameters | None = None,
        dither_deg: float | Sequence[float] = DITHER_DEG,
        frame_sync: bool = True,
    ) -> None:
        if substeps < 1:
            raise ConfigError(f"expected substeps >= 1 per control period, found {substeps}")
        if noise_std_n < 0:
            raise ConfigError(f"expected noise_std_n >= 0 (N), found {noise_std_n}")
        dither = np.broadcast_to(np.asarray(dither_deg, dtype=float), (len(FINGERS),))
        if not np.all((dither >= 0.0) & (dither <= 2.0)):
            raise ConfigError(
                f"expected a pulse dither of 0 to 2 degrees per finger, found {dither_deg}"
            )
        self.object = object_spec(object_name)
        self.limits = limits if limits is not None else SafetyLimits()
        self.period_s = SAMPLE_PERIOD_S
        self.substeps = substeps
        self.noise_std_n = noise_std_n
        self.fsr = fsr
        self.rng = np.random.default_rng(seed)
        self.model = mujoco.MjModel.from_xml_path(str(model_path()))
        self.model.opt.timestep = self.period_s / substeps
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._object_geom = m.geom(self.object.name).id
        for name in OBJECTS:
            if name != self.object.name:
                g = m.geom(name).id
                m.geom_contype[g] = m.geom_conaffinity[g] = 0
                m.geom_rgba[g, 3] = 0.0
        m.body_pos[m.body(self.object.name).id] = self.object.position_m
        self._pad_geoms = np.array([m.geom(f"{f}_pad").id for f in FINGERS])
        self._finger_of_geom = np.full(m.ngeom, -1)
        self._finger_of_geom[self._pad_geoms] = np.arange(len(FINGERS))
        self._servo_qpos = np.array([m.joint(f"{f}_servo").qposadr[0] for f in FINGERS])
        self._servo_dof = np.array([m.joint(f"{f}_servo").dofadr[0] for f in FINGERS])
        self._cables = np.array([m.tendon(f"{f}_cable").id for f in FINGERS])
        self._deadband = np.array(DEADBAND_DEG)
        self.parameters = parameters or HandParameters()
        if parameters is not None:
            self._deadband = apply_parameters(m, self.object.name, parameters, DEADBAND_DEG)
        self.dither_deg = dither.copy()
        self.frame_sync = bool(frame_sync)
        self._substep = 0  # physics steps since reset: the servo frame clock
        self._frame = 0  # frames started since reset (the dither's sign alternates)
        self._command = np.full(self.n_fingers, self.limits.open_deg)
        self._target = self._command.copy()
        self._force = np.zeros(self.n_fingers)
        self._sequence = 0

    # --- Hand interface -------------------------------------------------------------

    def reset(self, seed: int | None = None) -> Reading:
        """Open the hand at rest around the placed object and return the first reading.

        Parameters
        ----------
        seed : int, optional
            Reseed the FSR noise for the trial that follows.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = m.qpos_spring  # knuckles at their rest angles, pads uncompressed
        self._command[:] = self.limits.open_deg
        self._target[:] = self.limits.open_deg
        d.ctrl[:] = np.radians(self._target)
        mujoco.mj_step(m, d, nstep=10 * self.substeps)  # settle under gravity
        d.time = 0.0
        self._sequence = 0
        self._substep = self._frame = 0  # the board restarts its pulse frames on RESET
        return self._read(Fault.NONE)

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        """Apply one command per finger (degrees) for one period and read the hand.

        Parameters
        ----------
        servo_deg : array_like, shape (5,)
            Servo commands (degrees, 0 = open), in :data:`FINGERS` order.

        Returns
        -------
        Reading
            Forces through the FSR path (N) at the end of the period, the commands
            applied after the limits (degrees), the simulated time (s) and faults
            (``FORCE_LIMIT`` when the force reflex held a finger).
        """
        requested = np.asarray(servo_deg, dtype=float)
        if requested.shape != (self.n_fingers,):
            raise HandError(
                f"expected {self.n_fingers} servo commands in degrees ({', '.join(FINGERS)}), "
                f"found shape {requested.shape}"
            )
        applied = self.limits.clamp(requested, self._command, self.period_s, self._force)
        held = (self._force > self.limits.force_limit_n) & (requested > self._command)
        self._command = applied
        self._run_frames(applied)
        self._sequence += 1
        return self._read(Fault.FORCE_LIMIT if held.any() else Fault.NONE)

    def _run_frames(self, command: Array) -> None:
        """One control period of physics; the servos read the pulse at each 20 ms frame.

        At a frame start the pulse width is the command plus the frame's dither; a servo
        whose pulse differs from its set point by its dead band or more takes it as its
        new set point, otherwise it ignores it (the dead band).
        """
        h = self.model.opt.timestep
        if self.frame_sync:
            self._substep = self._frame = 0
        done = 0
        while done < self.substeps:
            next_frame = int(np.ceil(self._frame * SERVO_FRAME_S / h - 1e-9))
            if next_frame <= self._substep:
                sign = 1.0 if self._frame % 2 == 0 else -1.0
                pulse = command + sign * self.dither_deg
                moved = np.abs(pulse - self._target) >= self._deadband
                self._target = np.where(moved, pulse, self._target)
                self.data.ctrl[:] = np.radians(self._target)
                self._frame += 1
                continue
            n = min(self.substeps - done, next_frame - self._substep)
            mujoco.mj_step(self.model, self.data, nstep=n)
            done += n
            self._substep += n

    def release(self) -> None:
        """Command every servo open and run one period so the fingers leave the object."""
        self._command[:] = self.limits.open_deg
        self._target[:] = self.limits.open_deg
        self.data.ctrl[:] = np.radians(self._target)
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)

    # --- physical quantities (for tests, calibration and views) ----------------------

    def true_force_n(self) -> Array:
        """Normal contact force on each FSR pad now (N), before the sensor path."""
        m, d = self.model, self.data
        force = np.zeros(self.n_fingers)
        if not d.ncon:
            return force
        wrench = np.zeros(6)
        # Pads never touch each other, so a contact loads at most one of them; find the
        # pad contacts with array lookups (this runs every sample), in contact order.
        g1, g2 = d.contact.geom1, d.contact.geom2
        finger = np.where(
            self._finger_of_geom[g1] >= 0, self._finger_of_geom[g1], self._finger_of_geom[g2]
        )
        for i in np.flatnonzero(finger >= 0):
            mujoco.mj_contactForce(m, d, int(i), wrench)
            force[finger[i]] += wrench[0]
        return force

    def penetration_m(self) -> float:
        """Deepest interpenetration of any hand geom into the object now (m, >= 0)."""
        d = self.data
        depth = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if self._object_geom in (c.geom1, c.geom2):
                depth = max(depth, -float(c.dist))
        return depth

    def cable_tension_n(self) -> Array:
        """Tension in each PLA band now (N), from the tendon's force on its servo.

        Positive is pulling. The band's passive force on the servo shaft divided by the
        pulley radius; the one-sided spring makes it zero when slack.
        """
        m, d = self.model, self.data
        radius = np.array([m.wrap_prm[m.tendon_adr[t]] for t in self._cables])
        return -d.qfrc_spring[self._servo_dof] / radius

    def servo_angle_deg(self) -> Array:
        """Actual servo shaft angles now (degrees), as opposed to the commands."""
        return np.degrees(self.data.qpos[self._servo_qpos])

    def _read(self, faults: Fault) -> Reading:
        # MuJoCo resets a diverged simulation and only counts a warning: a reading after
        # that is not physics, so it must not pass for one (mj_resetData clears the counts).
        if self.data.warning.number[_UNSTABLE].any():
            faults |= Fault.SENSOR
        self._force = read_force(self.true_force_n(), self.rng, self.noise_std_n, self.fsr)
        return Reading(
            time_s=float(self.data.time),
            force_n=self._force.copy(),
            servo_deg=self._command.copy(),
            faults=faults,
            sequence=self._sequence,
        )


# --- calibration against the paper -----------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate`: the identified plant and how it compares to the paper.

    Attributes
    ----------
    model : ArxModel
        ARX(2, 2, 1) from servo position relative to contact (degrees) to force (N).
    dc_gain_n_per_deg, time_constant_s : float
        DC gain (N per degree) and dominant time constant ``-Ts / ln max|pole|`` (s).
    fit_percent : float
        Simulation fit of the model on a fresh grasp (another seed and input) (%).
    paper_dc_gain_n_per_deg, paper_time_constant_s : float
        The same two numbers for the published thumb-on-spool plant.
    """

    model: ArxModel
    dc_gain_n_per_deg: float
    time_constant_s: float
    fit_percent: float
    paper_dc_gain_n_per_deg: float
    paper_time_constant_s: float


def dc_gain_and_time_constant(
    num: npt.ArrayLike, den: npt.ArrayLike, dt: float
) -> tuple[float, float]:
    """DC gain and dominant time constant (s) of a discrete ``num/den`` (descending z)."""
    b, a = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    radius = float(np.max(np.abs(np.roots(a)))) if a.size > 1 else 0.0
    tau = -dt / np.log(radius) if 0.0 < radius < 1.0 else float("inf")
    return float(b.sum() / a.sum()), float(tau)


def identification_grasp(
    object_name: str = "spool",
    finger: str = "thumb",
    seed: int = 0,
    n_samples: int = 90,
    threshold_n: float = 0.2,
    noise_std_n: float = FSR_NOISE_STD_N,
) -> tuple[Array, Array]:
    """The paper's identification grasp (:func:`graspilc.loop.identification_grasp`) in
    simulation, for one finger on one object.

    Returns
    -------
    u : ndarray
        Servo command relative to the contact position (degrees).
    y : ndarray
        Fingertip force through the FSR path (N).
    """
    if finger not in FINGERS:
        raise ConfigError(f"expected a finger among {FINGERS}, found {finger!r}")
    hand = MujocoHand(object_name, seed=seed, noise_std_n=noise_std_n)
    u, y, _ = loop_identification_grasp(hand, [FINGERS.index(finger)], seed, n_samples, threshold_n)
    return u[0], y[0]


def calibrate(
    object_name: str = "spool", finger: str = "thumb", seed: int = 0, n_samples: int = 90
) -> Calibration:
    """Identify the simulated plant as the paper did and compare it with the paper's.

    Fits ARX(2, 2, 1) by recursive least squares to one identification grasp (seed
    ``seed``) and measures its simulation fit on a fresh one (seed ``seed + 1``, its
    own input).

    Parameters
    ----------
    object_name, finger : str
        Object of :data:`OBJECTS` and finger of :data:`FINGERS`.
    seed : int
        Seed of the first grasp (noise and input).
    n_samples : int
        Samples of the command after contact.
    """
    u, y = identification_grasp(object_name, finger, seed, n_samples)
    model = fit_arx(u, y, na=2, nb=2, nk=1, dt=SAMPLE_PERIOD_S, method="rls")
    u2, y2 = identification_grasp(object_name, finger, seed + 1, n_samples)
    gain, tau = dc_gain_and_time_constant(model.num, model.den, SAMPLE_PERIOD_S)
    p_gain, p_tau = dc_gain_and_time_constant(
        [float(v) for v in PAPER_PLANT_NUM], [float(v) for v in PAPER_PLANT_DEN], SAMPLE_PERIOD_S
    )
    fit = model.fit_percent(u2, y2, mode="simulation")
    return Calibration(model, gain, tau, fit, p_gain, p_tau)


# --- offscreen view ---------------------------------------------------------------------


def render_grasp(
    out_dir: str | Path,
    object_name: str = "spool",
    n_frames: int = 12,
    close_deg: float = 70.0,
    width: int = 640,
    height: int = 480,
) -> list[Path]:
    """Render a five-finger grasp to PNG frames, offscreen.

    The hand closes every finger toward ``close_deg`` at 60 deg/s; one frame is saved
    every few control periods. Set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing
    mujoco on a machine without a display.

    Parameters
    ----------
    out_dir : str or Path
        Folder for ``frame_000.png`` ...; created if missing.
    object_name : str
        Object of :data:`OBJECTS`.
    n_frames : int
        Frames to save.
    close_deg : float
        Final servo command of every finger (degrees).
    width, height : int
        Image size (pixels), at most 640 x 480 (the model's offscreen buffer).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    HandError
        No OpenGL context can be made here.
    """
    import matplotlib.image

    hand = MujocoHand(object_name, noise_std_n=0.0)
    hand.reset()
    try:
        renderer = mujoco.Renderer(hand.model, height, width)
    except Exception as exc:  # mujoco raises plain errors for missing GL back ends
        raise HandError(
            f"cannot open an offscreen OpenGL context ({exc}); install libegl1 or "
            "libosmesa6 and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
        ) from exc
    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.0, 0.03, 0.03]
    camera.distance, camera.azimuth, camera.elevation = 0.32, 150.0, -20.0
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    periods = max(1, int(np.ceil(close_deg / (60.0 * hand.period_s) * 1.5 / n_frames)))
    files = []
    command = np.zeros(hand.n_fingers)
    for frame in range(n_frames):
        for _ in range(periods):
            command = np.minimum(command + 60.0 * hand.period_s, close_deg)
            hand.step(command)
        renderer.update_scene(hand.data, camera)
        path = out / f"frame_{frame:03d}.png"
        matplotlib.image.imsave(path, renderer.render())
        files.append(path)
    renderer.close()
    return files
