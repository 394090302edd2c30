"""The model a learning run keeps learning: every learning grasp is data on the plant.

The identification experiment is one staircase before learning; the learning grasps that
follow are the same plant, driven at the force the learning works at, and excited by the
feedforward more than by feedback alone. Each good grasp's servo command and force get an
output-error fit of the identified model's structure (:func:`graspilc.sysid.fit_oe`: the
grasp's force offset and initial state free, so neither biases it); fits with a problem
(:func:`graspilc.sysid.model_problems`, a fit below the least a design needs) are passed
over. The fits are fused recursively in information form, ``θ = (Σ I_j)⁻¹ Σ I_j θ_j`` with
``I_j`` the inverse of grasp j's parameter covariance: the paper's recursive least squares
one level up, a grasp at a time.

The design's stated uncertainty is a relative error of ``|P|`` at the bandwidth of T
(:func:`graspilc.tuning.fit_uncertainty`). Once the fused model lies outside it, and a
grasp it was not fitted on (the next one) confirms it, explaining that grasp better than
the law's own model does and by at least :data:`MIN_FIT_PERCENT`, and the identification
staircase does not refute it (explained at least as well as by the law's model), the
learning filter is redesigned for the loop the grasps show, ``T = P C / (1 + P C)`` with
the run's own C (:func:`loop_design`), and the law takes effect with the next update; D
and the gain schedule stay as designed. The two checks keep a finger that does not follow
a linear model (a servo sticking in its dead band, whose grasps show a smaller gain than
its large steps do) from redesigning for it. A fused model no law can be made for (a zero
the law cannot invert) is kept, the law too.
C stays: the feedforward learned so far is learned through this loop, and a grasp has
shown that C holds the real finger; a new C would change the loop under it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
import numpy.typing as npt

from graspilc import sysid, youla
from graspilc.errors import DataError, IdentificationError
from graspilc.lti import freq_response, make_tf, roots

__all__ = ["MIN_FIT_PERCENT", "grasp_fit", "ModelTrack", "loop_design"]

Array = npt.NDArray[np.float64]

MIN_FIT_PERCENT = 50.0
"""A grasp whose own simulation fit is below this is not fused (it did not follow a
linear model: a slip, a grasp at its torque limit), and a fused model must explain a
grasp it was not fitted on at least this well to be designed for."""


def grasp_fit(
    track: ModelTrack, u: npt.ArrayLike, y: npt.ArrayLike, max_zero: float | None
) -> sysid.ArxModel | str:
    """The output-error fit of one learning grasp in the track's structure, or why it is
    not used.

    ``u`` is the servo command relative to contact (degrees), ``y`` the force (N);
    ``max_zero`` as :func:`graspilc.sysid.fit_oe` (the paper's law inverts the model).
    A first-order identified model (what its log supported) is fitted at first order;
    the search starts from the model so far alone.
    """
    u, y = np.asarray(u, dtype=float), np.asarray(y, dtype=float)
    known = track.identified if track.fused is None else track.fused
    shape = sysid.ArxModel(2, known.size - 2, track.nk, track.dt, known)
    try:  # searched from the model so far alone: it is the same plant
        if track.kept.size < known.size:
            m = sysid.first_order(shape, u, y, start=[1.0, known[0]])
        else:
            m = sysid.fit_oe(u, y, 2, shape.nb, track.nk, track.dt, max_zero, np.r_[1.0, known[:2]])
        problems = sysid.model_problems(m, u.size * track.dt)
        fit = m.fit_percent(u, y, "simulation")
    except (IdentificationError, DataError) as exc:  # e.g. a constant force
        return str(exc)
    if problems:
        return "; ".join(problems)
    if not fit >= MIN_FIT_PERCENT:
        return f"fit {fit:.0f} % < {MIN_FIT_PERCENT:.0f} %"
    return m


@dataclass
class ModelTrack:
    """One finger's model from its learning grasps so far (a run's state).

    Attributes
    ----------
    identified : ndarray
        ``θ`` of the identified model, which the run was designed for.
    nk, dt : int, float
        Its input delay (samples) and sample period (s).
    bandwidth_rad_s : float
        Where the design's uncertainty is stated (the -3 dB bandwidth of T).
    gain_error : float
        The stated relative error of ``|P|`` there.
    information, weighted : ndarray
        ``Σ I_j`` and ``Σ I_j θ_j`` of the fused grasps.
    grasps : int
        Grasps fused.
    designed : ndarray or None
        ``θ`` the law was last redesigned for (None: the identified model's law).
    since : int or None
        First iteration whose feedforward the redesigned law computed.
    path : list of [iteration, ratio, redesigned]
        After every grasp fused: ``|P|`` at the bandwidth of the fused model over the
        identified one's, and whether the law was redesigned then.
    """

    identified: Array
    nk: int
    dt: float
    bandwidth_rad_s: float
    gain_error: float
    information: Array = field(default_factory=lambda: np.zeros((0, 0)))
    weighted: Array = field(default_factory=lambda: np.zeros(0))
    grasps: int = 0
    designed: Array | None = None
    since: int | None = None
    path: list[list[Any]] = field(default_factory=list)
    staircase: tuple[Array, Array] | None = field(default=None, repr=False, compare=False)
    """The identification log (servo, force): a model it refutes is not designed for
    (from the plan, never stored with the track)."""

    @property
    def kept(self) -> npt.NDArray[np.intp]:
        """Indices of the parameters the grasps estimate: all, or ``a1, b1`` of a
        first-order identified model (``a2 = b2 = 0``)."""
        th = self.identified
        if th.size == 4 and th[1] == 0.0 and th[3] == 0.0:
            return np.array([0, 2], dtype=np.intp)
        return np.arange(th.size, dtype=np.intp)

    @property
    def fused(self) -> Array | None:
        """``θ`` of the fused grasps (None before any)."""
        if not self.grasps:
            return None
        theta = np.zeros(self.identified.size)
        theta[self.kept] = np.linalg.solve(self.information, self.weighted)
        return theta

    def ratio(self, theta: Array, reference: Array | None = None) -> float:
        """``|P|`` at the bandwidth for ``theta`` over ``reference``'s (default: the
        identified model's)."""
        ref = self.identified if reference is None else reference
        w = np.array([self.bandwidth_rad_s])
        mine, theirs = (abs(complex(freq_response(self._arx(t).tf, w)[0])) for t in (theta, ref))
        return mine / theirs

    def observe(
        self,
        fit: sysid.ArxModel | None,
        u: Array,
        y: Array,
        iteration: int,
        max_zero: float | None = None,
    ) -> Array | None:
        """One good grasp: the fused model to redesign for, or None; then the grasp's fit
        (None: it had a problem) is fused.

        The model returned is the fused model of the grasps before this one, when it has
        left the stated uncertainty of the model the law was designed for, passes the
        checks a fit does (:func:`graspilc.sysid.model_problems`, zeros within
        ``max_zero``: a weighted mean of good fits need not be one), this grasp, which it
        was not fitted on, confirms it (:data:`MIN_FIT_PERCENT`, and better than the law's
        model), and the identification log does not refute it (explained at least as well
        as by the law's model, and to :data:`MIN_FIT_PERCENT`); call :meth:`adopt` once
        its law is made.
        """
        before = self.fused
        confirmed = None
        if before is not None and abs(self.ratio(before, self.designed) - 1.0) > self.gain_error:
            try:
                confirmed = before if self._confirmed(before, u, y, max_zero) else None
            except DataError:  # a grasp whose force is constant scores no model
                confirmed = None
        if fit is not None:
            k = self.kept
            info = np.linalg.inv(fit.covariance[np.ix_(k, k)])
            info = 0.5 * (info + info.T)
            if self.grasps:
                self.information = self.information + info
                self.weighted = self.weighted + info @ fit.theta[k]
            else:
                self.information, self.weighted = info, info @ fit.theta[k]
            self.grasps += 1
        after = self.fused
        if after is not None:
            self.path.append([iteration, self.ratio(after), False])
        return confirmed

    def _confirmed(self, theta: Array, u: Array, y: Array, max_zero: float | None) -> bool:
        """Whether a fused model may be designed for: see :meth:`observe`."""
        model = self._arx(theta)
        zeros = np.abs(roots(model.num))
        if sysid.model_problems(model, u.size * self.dt) or (
            max_zero is not None and np.any(zeros > max_zero)
        ):
            return False
        law = self.identified if self.designed is None else self.designed
        fresh, old = (sysid.validation_fit_percent(self._arx(th), u, y) for th in (theta, law))
        # ... nor refuted by the identification's large steps: it must explain them as
        # well as the law's model does (a servo sticking in its dead band shows the grasps
        # a smaller gain than the staircase has: 0.4-0.9x on a servo with twice the dead
        # band, where designing for it made the spool's error up to 32 % worse)
        if not (fresh >= MIN_FIT_PERCENT and fresh > old):
            return False
        if self.staircase is None:
            return True
        mine, laws = (
            sysid.validation_fit_percent(self._arx(th), *self.staircase) for th in (theta, law)
        )
        return mine >= max(MIN_FIT_PERCENT, laws)

    def _arx(self, theta: Array) -> sysid.ArxModel:
        return sysid.ArxModel(2, theta.size - 2, self.nk, self.dt, theta)

    def adopt(self, theta: Array, iteration: int) -> None:
        """The law was redesigned for ``theta`` after grasp ``iteration`` (whose
        :meth:`observe` returned it, and recorded the path's entry for it)."""
        self.designed, self.since = theta, iteration + 1
        self.path[-1][2] = True

    def model(self, theta: Array) -> control.TransferFunction:
        """The plant of ``theta`` (the identified model's structure)."""
        m = self._arx(theta)
        return make_tf(m.num, m.den, self.dt)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (every float exact: a resume redesigns the same law)."""
        return {
            "identified": self.identified.tolist(),
            "nk": self.nk,
            "dt": self.dt,
            "bandwidth_rad_s": self.bandwidth_rad_s,
            "gain_error": self.gain_error,
            "information": self.information.tolist(),
            "weighted": self.weighted.tolist(),
            "grasps": self.grasps,
            "designed": None if self.designed is None else self.designed.tolist(),
            "since": self.since,
            "path": [list(p) for p in self.path],
        }

    @classmethod
    def from_dict(cls, state: dict[str, Any]) -> ModelTrack:
        """Restore a track saved by :meth:`to_dict`."""
        try:
            designed = state["designed"]
            track = cls(
                np.asarray(state["identified"], dtype=float),
                int(state["nk"]),
                float(state["dt"]),
                float(state["bandwidth_rad_s"]),
                float(state["gain_error"]),
                np.asarray(state["information"], dtype=float),
                np.asarray(state["weighted"], dtype=float),
                int(state["grasps"]),
                None if designed is None else np.asarray(designed, dtype=float),
                None if state["since"] is None else int(state["since"]),
                [[int(j), float(r), bool(d)] for j, r, d in state["path"]],
            )
            flags = [d for _, _, d in state["path"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"expected a model track as written by to_dict, found {state!r} ({exc})"
            ) from exc
        n = track.kept.size
        numbers = [
            track.identified,
            track.information,
            track.weighted,
            *([track.designed] if track.designed is not None else []),
        ]
        damaged = [
            what
            for what, bad in (
                ("identified", track.identified.ndim != 1 or track.identified.size < 3),
                (
                    f"information and weighted of a {n}-parameter track",
                    track.grasps > 0
                    and (track.information.shape != (n, n) or track.weighted.shape != (n,)),
                ),
                (
                    "designed",
                    track.designed is not None and track.designed.shape != track.identified.shape,
                ),
                ("a number that is not finite", not all(np.all(np.isfinite(a)) for a in numbers)),
                ("nk", track.nk < 1),
                ("dt", not (math.isfinite(track.dt) and track.dt > 0)),
                (
                    "bandwidth_rad_s",
                    not (math.isfinite(track.bandwidth_rad_s) and track.bandwidth_rad_s > 0),
                ),
                ("gain_error", not (math.isfinite(track.gain_error) and track.gain_error >= 0)),
                ("grasps", track.grasps < 0),
                ("since", track.since is not None and track.since < 0),
                ("path", not all(isinstance(d, bool) for d in flags)),
            )
            if bad
        ]
        if damaged:
            raise DataError(
                f"expected a model track as written by to_dict, found {state!r} (damaged: "
                f"{', '.join(damaged)}); the run state was altered: start a new campaign"
            )
        return track

    def check_same_model(self, plan: ModelTrack) -> None:
        """A stored track must be of the model the run was planned from (a resume)."""
        if not (
            np.array_equal(self.identified, plan.identified)
            and self.nk == plan.nk
            and self.dt == plan.dt
            and self.bandwidth_rad_s == plan.bandwidth_rad_s
        ):
            raise DataError(
                "expected the stored model track of the identified model "
                f"{plan.identified.tolist()} (delay {plan.nk}, dt {plan.dt} s), found one of "
                f"{self.identified.tolist()} "
                f"(delay {self.nk}, dt {self.dt} s); the run state was altered: start a new "
                "campaign"
            )


def loop_design(d: youla.Design, P: control.TransferFunction) -> youla.Design:
    """``d`` seen through the plant ``P``: the loop its C makes with P as T, and L = 1/T.

    C, Q and the checks stay the design's (the loop the run grasps with); what a law reads
    from the design (T, L, and P for the command map) is the loop the grasps showed.
    """
    num, den = youla.closed_loop_maps(P, d.C)["T"]
    return dataclasses.replace(d, P=P, T=make_tf(num, den, d.dt), L=make_tf(den, num, d.dt))
