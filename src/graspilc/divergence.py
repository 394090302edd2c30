"""A divergence guard: stop learning when the error keeps growing, keep the best feedforward.

A learning law that does not converge on the real hand (a plant far from its model)
lets the error grow from grasp to grasp. :class:`DivergenceGuard` watches each trial's
error norm, trips after a few consecutive increases, and keeps the feedforward of the
lowest error seen, which the campaign then uses instead of the law's update. Its state
is JSON-ready, so a resumed campaign continues with the same guard.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError

__all__ = ["DivergenceGuard"]

Array = npt.NDArray[np.float64]


class DivergenceGuard:
    """Stop learning when the error norm keeps growing; keep the best feedforward.

    Call :meth:`observe` after every trial with its error norm and the feedforward
    that produced it. When the norm has grown by more than ``growth`` (a fraction)
    over the previous trial ``patience`` times in a row, the guard trips: learning
    should stop and :attr:`best_feedforward` (lowest error norm seen) be used.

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
        self.iterations = 0
        self.last_norm: float | None = None
        self.best_norm: float | None = None
        self.best_iteration: int | None = None
        self.best_feedforward: Array | None = None
        self.tripped = False
        self.reason = ""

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
        self.last_norm = norm
        if self.streak >= self.patience:
            self.tripped = True
            self.reason = (
                f"the error norm grew by more than {100 * self.growth:g}% for {self.patience} "
                f"consecutive iterations (to {norm:.4g} N at iteration {j}); learning stopped, "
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
            "iterations": self.iterations,
            "last_norm": self.last_norm,
            "best_norm": self.best_norm,
            "best_iteration": self.best_iteration,
            "tripped": self.tripped,
            "reason": self.reason,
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
            g.last_norm = None if state["last_norm"] is None else float(state["last_norm"])
            g.best_norm = None if state["best_norm"] is None else float(state["best_norm"])
            best = state["best_iteration"]
            g.best_iteration = None if best is None else int(best)
            g.tripped = bool(state["tripped"])
            g.reason = str(state["reason"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"expected a divergence-guard state as written by to_dict, found {state!r} ({exc})"
            ) from exc
        ff = state.get("best_feedforward")
        g.best_feedforward = None if ff is None else np.asarray(ff, dtype=float)
        return g
