"""A divergence guard: stop learning when the error keeps growing, keep the best feedforward.

A learning law that does not converge on the real hand (a plant far from its model)
lets the error grow from grasp to grasp. :class:`DivergenceGuard` watches each trial's
error norm, trips after a few consecutive increases, and keeps the feedforward of the
lowest error seen, which the campaign then uses instead of the law's update. A grasp the
force reflex stopped after an update (the update asked for more than the hand gives)
halves the guard's step: the next grasps go from the last feedforward that
held only part of the way to the law's update (:meth:`DivergenceGuard.back_off`). Its
state is JSON-ready, so a resumed campaign continues with the same guard.
:func:`named_causes` says, from the grasps themselves, where the linear prediction of a
learning run does not hold: the reflex tripped, the command held at a bound, a start
that changes from grasp to grasp, an error that rises again after its minimum.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError

__all__ = ["DivergenceGuard", "named_causes"]

Array = npt.NDArray[np.float64]


class DivergenceGuard:
    """Stop learning when the error norm keeps growing; keep the best feedforward.

    Call :meth:`observe` after every trial with its error norm and the feedforward
    that produced it. When the norm has grown by more than ``growth`` (a fraction)
    over the previous trial ``patience`` times in a row, or has stayed above the first
    trial's (learning made the grasp worse than not learning) ``patience`` times in a row,
    the guard trips: learning should stop and :attr:`best_feedforward` (lowest error norm
    seen) be used. Call :meth:`back_off` after a grasp the force reflex stopped:
    :attr:`step_scale` is the fraction of the law's update the next feedforwards take
    (:meth:`step`).

    Parameters
    ----------
    growth : float
        Relative growth that counts as an increase (0.05 = 5 %).
    patience : int
        Consecutive increases that trip the guard.
    """

    def __init__(self, growth: float = 0.05, patience: int = 2):
        if growth < 0 or patience < 1:
            raise DataError(f"expected growth >= 0 and patience >= 1, found {growth}, {patience}")
        self.growth = float(growth)
        self.patience = int(patience)
        self.streak = 0
        self.above = 0
        self.iterations = 0
        self.first_norm: float | None = None
        self.last_norm: float | None = None
        self.best_norm: float | None = None
        self.best_iteration: int | None = None
        self.best_feedforward: Array | None = None
        self.tripped = False
        self.reason = ""
        self.step_scale = 1.0
        self.backoffs = 0

    def back_off(self) -> None:
        """The reflex stopped a grasp after an update: halve the step of every later update."""
        self.step_scale *= 0.5
        self.backoffs += 1

    def step(self, feedforward: Array, update: Array) -> Array:
        """The next feedforward: :attr:`step_scale` of the way from ``feedforward`` (the
        last one that held) to the law's ``update`` (exactly ``update`` at full step)."""
        if self.step_scale == 1.0:
            return update
        return feedforward + self.step_scale * (update - feedforward)

    def observe(self, error_norm: float, feedforward: npt.ArrayLike) -> bool:
        """Record one trial; True to keep learning, False once the guard has tripped.

        Parameters
        ----------
        error_norm : float
            2-norm of the trial's error ``r - y`` (N).
        feedforward : array_like
            The feedforward that produced that error (N).
        """
        if self.tripped:
            return False
        j = self.iterations
        self.iterations += 1
        norm = float(error_norm)
        if self.best_norm is None or norm < self.best_norm:
            self.best_norm, self.best_iteration = norm, j
            self.best_feedforward = np.array(feedforward, dtype=float)
        if self.last_norm is not None and norm > (1.0 + self.growth) * self.last_norm:
            self.streak += 1
        else:
            self.streak = 0
        if j == 0:
            self.first_norm = norm
        above = self.first_norm is not None and j > 0 and norm > self.first_norm
        self.above = self.above + 1 if above and math.isfinite(self.growth) else 0
        self.last_norm = norm
        if self.streak >= self.patience or self.above >= self.patience:
            self.tripped = True
            why = (
                f"the error norm grew by more than {100 * self.growth:g}% for {self.patience} "
                "consecutive iterations"
                if self.streak >= self.patience
                else f"the error norm stayed above iteration 0's ({self.first_norm:.4g} N) for "
                f"{self.patience} consecutive iterations"
            )
            self.reason = (
                f"{why} (to {norm:.4g} N at iteration {j}); learning stopped, "
                f"keeping the feedforward of iteration {self.best_iteration} "
                f"(error norm {self.best_norm:.4g} N)"
            )
        return not self.tripped

    def to_dict(self, include_feedforward: bool = True) -> dict[str, Any]:
        """JSON-ready state (the best feedforward as a list unless excluded)."""
        out: dict[str, Any] = {
            "growth": self.growth,
            "patience": self.patience,
            "streak": self.streak,
            "above": self.above,
            "iterations": self.iterations,
            "first_norm": self.first_norm,
            "last_norm": self.last_norm,
            "best_norm": self.best_norm,
            "best_iteration": self.best_iteration,
            "tripped": self.tripped,
            "reason": self.reason,
            "step_scale": self.step_scale,
            "backoffs": self.backoffs,
        }
        if include_feedforward and self.best_feedforward is not None:
            out["best_feedforward"] = self.best_feedforward.tolist()
        return out

    @classmethod
    def from_dict(cls, state: dict[str, Any]) -> DivergenceGuard:
        """Restore a guard saved by :meth:`to_dict`."""
        try:
            g = cls(float(state["growth"]), int(state["patience"]))
            g.streak = int(state["streak"])
            g.iterations = int(state["iterations"])
            first = state.get("first_norm")  # states stored before this rule: no first norm
            g.first_norm = None if first is None else float(first)
            g.above = int(state.get("above", 0))
            g.last_norm = None if state["last_norm"] is None else float(state["last_norm"])
            g.best_norm = None if state["best_norm"] is None else float(state["best_norm"])
            best = state["best_iteration"]
            g.best_iteration = None if best is None else int(best)
            g.tripped = bool(state["tripped"])
            g.reason = str(state["reason"])
            # states stored before grasps backed off have neither: full steps
            g.step_scale = float(state.get("step_scale", 1.0))
            g.backoffs = int(state.get("backoffs", 0))
            if not 0.0 < g.step_scale <= 1.0 or g.backoffs < 0:
                raise ValueError("step_scale must be in (0, 1] and backoffs >= 0")
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"expected a divergence-guard state as written by to_dict, found {state!r} ({exc})"
            ) from exc
        ff = state.get("best_feedforward")
        g.best_feedforward = None if ff is None else np.asarray(ff, dtype=float)
        return g


START_SPREAD_N = 0.1
"""A standard deviation of the first force sample over the grasps above this (N) is named:
the start does not repeat, and learning cannot remove what does not repeat."""


def named_causes(
    force_n: Sequence[npt.ArrayLike],
    servo_deg: Sequence[npt.ArrayLike],
    error_norms: Sequence[float],
    faults: Sequence[str],
    command_max_deg: float,
) -> list[str]:
    """Where a run's grasps leave the linear prediction, each cause in words with counts.

    Parameters
    ----------
    force_n, servo_deg : sequence of array_like
        Force (N) and servo command relative to contact (degrees) of each good grasp.
    error_norms : sequence of float
        Mean error norm per iteration over the runs (N), iteration 0 first.
    faults : sequence of str
        The fault note of each failed grasp ("faults: FORCE_LIMIT", ...).
    command_max_deg : float
        End of the servo's range relative to contact (degrees; inf when unknown).
    """
    grasps = len(force_n) + len(faults)
    out = []
    reflex = sum("FORCE_LIMIT" in f for f in faults)
    if reflex:
        out.append(
            f"the force reflex tripped on {reflex} of {grasps} grasps, and nothing is learned "
            "from them: lower --reference-n, or identify again (the plant's gain may be higher "
            "than the model's)"
        )
    # after the first samples (the approach's own start), a command at a bound is a limit
    held = sum(bool(np.any(np.asarray(u)[3:] <= 0.0)) for u in servo_deg)
    if held:
        out.append(
            f"the command was held at the contact position on {held} of {grasps} grasps (a "
            "cable finger cannot push): there the force does not follow the linear model"
        )
    top = sum(bool(np.any(np.asarray(u) >= command_max_deg - 1e-9)) for u in servo_deg)
    if top:
        out.append(
            f"the command reached the end of the servo's range on {top} of {grasps} grasps: "
            "the finger cannot give the force asked for"
        )
    starts = [float(np.asarray(y)[0]) for y in force_n if np.size(y)]
    if len(starts) > 2 and float(np.std(starts)) > START_SPREAD_N:
        out.append(
            f"the force at the start of force control varies from grasp to grasp "
            f"({min(starts):.2g}-{max(starts):.2g} N, std {np.std(starts):.2g} N over "
            f"{len(starts)} grasps: contact detection trips on a noisy sample, and the loop "
            "starts from another state); learning cannot remove what does not repeat"
        )
    e = [float(v) for v in error_norms]
    if len(e) > 2:
        k = int(np.argmin(e))
        if k < len(e) - 1 and e[-1] > 1.2 * e[k]:
            out.append(
                f"the error rises again after its minimum ({e[k]:.3g} N at iteration {k}, "
                f"{e[-1]:.3g} N at iteration {len(e) - 1})"
            )
    return out
