"""Physical simulation of the IFRH in MuJoCo, with the paper's three objects.

The model (``assets/ifrh.xml``, documented in ``assets/README.md``) has five cable-driven
fingers with elastic knuckles, hobby-servo actuators and a viscoelastic fingertip pad
over each FSR. :class:`MujocoHand` drives it one control period at a time behind the
:class:`~graspilc.hands.base.Hand` interface; the pad's contact normal force goes
through the FSR path every backend shares (:func:`graspilc.hands.fsr.read_force`).

The objects are data (:mod:`graspilc.objects`); the paper's identification of this
hand is :func:`graspilc.calibrate.calibrate`; :func:`render_grasp` draws a grasp
offscreen.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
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
from graspilc.hands.servo import BOARD, HAND_SERVOS, SERVO_FRAME_S, ServoSpec, drive_fraction
from graspilc.objects import OBJECTS, ObjectSpec, object_spec

__all__ = [
    "MODEL_FILE",
    "DEFAULT_SUBSTEPS",
    "DEADBAND_DEG",
    "PULSE_US_PER_DEG",
    "DITHER_DEG",
    "SERVO_FRAME_S",
    "SERVO_MODELS",
    "UNSTABLE_WARNINGS",
    "FSR_NOISE_STD_N",
    "ObjectSpec",
    "OBJECTS",
    "model_path",
    "object_spec",
    "MujocoHand",
    "render_grasp",
]

Array = npt.NDArray[np.float64]

MODEL_FILE = "ifrh.xml"
"""MJCF file of the hand and its objects, under ``graspilc/hands/assets``."""

DEFAULT_SUBSTEPS = 28
"""Physics steps per control period: 0.0568 s / 28 = 2.03 ms (see ``assets/README.md``)."""

SERVO_MODELS = ("analog", "ideal")
"""Servo models: ``analog``, the hobby servo of :mod:`graspilc.hands.servo` (the pulse
compared with the potentiometer each frame, a dead band on that error, a pulse-stretched
motor drive, backlash and pot noise); ``ideal`` (the default), a dead band on the command,
a 60 ms set-point lag and a stiff position loop, no backlash, no noise. The ideal servo
stays the default while the analog one cannot be calibrated to the paper's plant: on the
thumb and spool it identifies at 0.24-0.27 of the paper's DC gain (README, "What we
found")."""

PULSE_US_PER_DEG: float = float(BOARD.us_per_deg[0])
"""Pulse width per degree of the board's servo calibration (``firmware/pins.h``, us)."""

DEADBAND_DEG: tuple[float, ...] = tuple(
    float(s.deadband_us / u) for s, u in zip(HAND_SERVOS, BOARD.us_per_deg, strict=True)
)
"""Servo dead band per finger (degrees): the datasheets' 5 us (MG995) and 10 us (SG90) of
pulse width through the board's calibration (``firmware/pins.h``)."""

DITHER_DEG: tuple[float, ...] = tuple(float(d) for d in BOARD.dither_deg)
"""The board's pulse dither per finger (degrees): ``DITHER_COUNTS`` of ``firmware/pins.h``
(Timer1 counts of 0.5 us), read from the shipped pin map, so the model dithers with
exactly what the firmware emits."""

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


def model_path() -> Path:
    """Path of the MJCF file shipped with graspilc."""
    return Path(str(resources.files("graspilc.hands") / "assets" / MODEL_FILE))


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
    servo : {"analog", "ideal"}
        The servo model (:data:`SERVO_MODELS`); ``ideal`` by default.
    servos : sequence of ServoSpec
        Each finger's servo (default :data:`~graspilc.hands.servo.HAND_SERVOS`: the
        MG995-class thumb, SG90 fingers); their datasheet figures are written into the
        model (motor torque, no-load speed, rotor inertia, gear backlash).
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
        servo: str = "ideal",
        servos: Sequence[ServoSpec] = HAND_SERVOS,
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
        if servo not in SERVO_MODELS:
            raise ConfigError(f"expected a servo model among {SERVO_MODELS}, found {servo!r}")
        if len(servos) != len(FINGERS):
            raise ConfigError(
                f"expected one servo per finger ({len(FINGERS)}), found {len(servos)}"
            )
        self.servo = servo
        self.servos = tuple(servos)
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
        self._motor_dof = np.array([m.joint(f"{f}_motor").dofadr[0] for f in FINGERS])
        self._motors = np.array([m.actuator(f"{f}_motor").id for f in FINGERS])
        self._ideal = np.array([m.actuator(f).id for f in FINGERS])
        self._write_servos()
        deadband = np.array([s.deadband_us for s in self.servos]) / BOARD.us_per_deg
        self._deadband = deadband
        self.parameters = parameters or HandParameters()
        if parameters is not None:
            self._deadband = apply_parameters(m, self.object.name, parameters, deadband)
        self._full_drive = np.array([s.full_drive_deg for s in self.servos])
        self._pot_noise = np.array([s.pot_noise_deg for s in self.servos])
        self._on_steps = np.zeros(len(FINGERS))  # drive time left in this frame (steps)
        self._drive = np.zeros(len(FINGERS))  # its sign
        self.dither_deg = dither.copy()
        self.frame_sync = bool(frame_sync)
        # the board restarts its frames at every tick: every synced period has these
        self._synced_frames = self._frames_from(0, 0)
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
        self._on_steps[:] = 0.0
        d.ctrl[:] = 0.0
        d.ctrl[self._ideal] = np.radians(self._target)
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

    def _write_servos(self) -> None:
        """Write the servos' figures into the model and switch on the chosen servo model."""
        m = self.model
        gears = [m.tendon(f"{f}_gear").id for f in FINGERS]
        for i, spec in enumerate(self.servos):
            b = spec.back_emf_damping_nms
            if self.servo == "ideal":  # the horn alone, as earlier versions had it
                m.dof_armature[self._servo_dof[i]] = spec.rotor_inertia_kgm2
                m.dof_damping[self._servo_dof[i]] = b
                m.tendon_stiffness[gears[i]] = 0.0
                m.actuator_gear[self._motors[i], 0] = 0.0
                continue
            # The rotor's inertia reflected through the gears is the motor's; the horn and
            # output gear (assets/ifrh.xml) take 30 % of the back-EMF damping, so that the
            # horn, stiff against the band and the contact, is damped where MuJoCo
            # integrates damping implicitly, and the no-load speed stays the datasheet's.
            m.dof_armature[self._motor_dof[i]] = spec.rotor_inertia_kgm2
            m.dof_damping[self._motor_dof[i]] = 0.7 * b
            m.dof_damping[self._servo_dof[i]] = 0.3 * b
            m.dof_frictionloss[self._motor_dof[i]] = spec.gear_friction_nm
            # the teeth in mesh: full stall torque over 2 degrees of gear deflection, slack
            # within the backlash
            m.tendon_stiffness[gears[i]] = spec.stall_torque_nm / np.radians(2.0)
            half = 0.5 * np.radians(spec.backlash_deg)
            m.tendon_lengthspring[gears[i]] = (-half, half)
            m.actuator_gear[self._motors[i], 0] = spec.stall_torque_nm
        if self.servo == "analog":  # the idealised position loops exert nothing
            m.actuator_gainprm[self._ideal, 0] = 0.0
            m.actuator_biasprm[self._ideal, 1] = 0.0

    def _run_frames(self, command: Array) -> None:
        """One control period of physics with the board's pulses: the command plus the
        dither, +, -, + on the frames of the period (``firmware/graspilc_hand.ino``)."""
        if self.frame_sync:
            self._substep = self._frame = 0
            schedule = self._synced_frames
        else:
            schedule = self._frames_from(self._frame, self._substep)
        self._advance({at: command + sign * self.dither_deg for at, sign in schedule})
        self._frame += len(schedule)
        self._substep += self.substeps

    def _frames_from(self, frame: int, substep: int) -> tuple[tuple[int, float], ...]:
        """The servo frames that start in the period from physics step ``substep`` on,
        counting frames from ``frame``: each (step within the period, dither sign)."""
        h = self.model.opt.timestep
        out = []
        while (at := int(np.ceil(frame * SERVO_FRAME_S / h - 1e-9)) - substep) < self.substeps:
            out.append((max(at, 0), 1.0 if frame % 2 == 0 else -1.0))
            frame += 1
        return tuple(out)

    def step_pulses(self, frames: Sequence[tuple[float, npt.ArrayLike]]) -> Reading:
        """One period driven by given servo pulses instead of the board's dithered ones.

        What :class:`~graspilc.hands.simavr.FirmwareEmulator` uses: the pulses the
        firmware emitted, as measured on the emulated chip.

        Parameters
        ----------
        frames : sequence of (float, array_like)
            Each frame's start after the period's start (s, within the period) and its
            five pulse widths as positions (degrees).

        Returns
        -------
        Reading
            As :meth:`step`, with the first frame's pulses as the commands.
        """
        h = self.model.opt.timestep
        schedule: dict[int, Array] = {}
        for offset_s, pulse in frames:
            p = np.asarray(pulse, dtype=float)
            if p.shape != (self.n_fingers,) or not 0.0 <= offset_s < self.period_s + h:
                raise HandError(
                    f"expected frames of (offset 0..{self.period_s} s, {self.n_fingers} "
                    f"pulses in degrees), found ({offset_s}, shape {p.shape})"
                )
            schedule[min(int(round(offset_s / h)), self.substeps - 1)] = p
        if schedule:
            self._command = schedule[min(schedule)].copy()
        self._advance(schedule)
        self._sequence += 1
        return self._read(Fault.NONE)

    def _advance(self, frames: dict[int, Array]) -> None:
        """Step the physics one period; the servos read a pulse at each frame's step.

        Analog servo: the pulse is compared with the potentiometer (shaft angle plus its
        noise); an error beyond the dead band drives the motor at full voltage for
        ``|error| / full_drive_deg`` of a 20 ms frame (all of it from there on). Ideal
        servo: a pulse a dead band or more away from the set point becomes the new set
        point of the lagged position loop.
        """
        m, d = self.model, self.data
        frame_steps = SERVO_FRAME_S / m.opt.timestep
        starts = sorted(k for k in frames if 0 <= k < self.substeps)
        bounds = [0, *(k for k in starts if k > 0), self.substeps]
        for k, end in zip(bounds, bounds[1:], strict=False):
            pulse = frames.get(k)
            if pulse is not None and self.servo == "analog":
                pot = np.degrees(d.qpos[self._servo_qpos])
                pot = pot + self._pot_noise * self.rng.standard_normal(self.n_fingers)
                drive = drive_fraction(pulse - pot, self._deadband, self._full_drive)
                self._drive = np.sign(drive)
                self._on_steps = np.abs(drive) * frame_steps
            elif pulse is not None:
                np.copyto(self._target, pulse, where=np.abs(pulse - self._target) >= self._deadband)
                d.ctrl[self._ideal] = np.radians(self._target)
            if self.servo != "analog":  # the set point holds until the next frame
                mujoco.mj_step(m, d, nstep=end - k)
                continue
            # The motor is on for the first on_steps steps of a frame (the last one in
            # part) and off after: one mj_step call for each run of equal controls.
            span = end - k
            on = self._on_steps[:, None] - np.arange(span)
            ctrl = self._drive[:, None] * np.clip(on, 0.0, 1.0)
            changes = [0, *np.flatnonzero(np.any(np.diff(ctrl, axis=1) != 0, axis=0)) + 1, span]
            for a, b in zip(changes, changes[1:], strict=False):
                d.ctrl[self._motors] = ctrl[:, a]
                mujoco.mj_step(m, d, nstep=b - a)
            self._on_steps = self._on_steps - span

    def release(self) -> None:
        """Command every servo open and run one period so the fingers leave the object."""
        self._command[:] = self.limits.open_deg
        self._run_frames(self._command)

    # --- physical quantities (for tests, calibration and views) ----------------------

    def true_force_n(self) -> Array:
        """Normal contact force on each FSR pad now (N), before the sensor path."""
        m, d = self.model, self.data
        force = [0.0] * self.n_fingers
        if d.ncon:
            wrench = np.zeros(6)
            # Pads never touch each other, so a contact loads at most one of them: find the
            # pad contacts with one array lookup (this runs every sample), in contact order.
            fingers = self._finger_of_geom[d.contact.geom].tolist()
            for i, (first, second) in enumerate(fingers):
                finger = first if first >= 0 else second
                if finger >= 0:
                    mujoco.mj_contactForce(m, d, i, wrench)
                    force[finger] += float(wrench[0])
        return np.array(force)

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
        """Tension in each PLA band now (N): its stiffness times its stretch.

        The one-sided spring makes it zero when slack.
        """
        m, d = self.model, self.data
        stretch = d.ten_length[self._cables] - m.tendon_lengthspring[self._cables, 1]
        return m.tendon_stiffness[self._cables] * np.maximum(stretch, 0.0)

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
