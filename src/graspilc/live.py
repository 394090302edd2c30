"""A live terminal view of the grasp in progress: force against reference, per finger.

:class:`GraspView` is a :data:`graspilc.loop.Observer`: the grasp loop hands it every
force-control sample (one function call that stores two numbers per finger), and it is a
rich renderable that draws the current grasp as a character plot. :func:`live_display`
puts it under the progress bar in one :class:`rich.live.Live`, which redraws from its own
thread a few times a second, so the grasp loop never waits for the terminal
(``benchmarks/bench_live.py`` measures what it costs a simulated campaign).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import numpy.typing as npt
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from graspilc import loop
from graspilc.hands.base import FINGERS

__all__ = ["REFRESH_PER_S", "cells", "GraspView", "live_display"]

Array = npt.NDArray[np.float64]
REFRESH_PER_S = 4.0
"""Redraws per second of the live view (throttled: the grasp loop never draws)."""
WIDTH, HEIGHT = 60, 10
"""Plot size of one finger (characters)."""
_STYLES = {"·": "dim", "●": "cyan", "◉": "green"}


def cells(
    values: Array, n: int, y_max: float, width: int = WIDTH, height: int = HEIGHT
) -> list[tuple[int, int]]:
    """(row, column) of each drawn point: sample k of N to column ``k * width // N``.

    Row 0 is the top (``y_max``), row ``height - 1`` is 0 N; NaN (not yet sampled) and
    samples that share a column with a later one are not drawn.
    """
    out: dict[int, int] = {}
    for k, v in enumerate(values):
        if np.isfinite(v):
            frac = min(max(v / y_max, 0.0), 1.0) if y_max > 0 else 0.0
            out[k * width // n] = int(round((1.0 - frac) * (height - 1)))
    return [(row, col) for col, row in sorted(out.items())]


class GraspView:
    """The current grasp's reference and force per controlled finger, drawn in text.

    Attributes
    ----------
    fingers : tuple of int
        Controlled fingers of the current grasp.
    reference_n, force_n : ndarray, shape (fingers, N)
        Samples of the current grasp so far (NaN after the latest one).
    sample : int
        Latest sample index (-1 before the first grasp).
    grasps : int
        Grasps seen.
    """

    def __init__(self, width: int = WIDTH, height: int = HEIGHT) -> None:
        self.width, self.height = width, height
        self.fingers: tuple[int, ...] = ()
        self.reference_n = np.empty((0, 0))
        self.force_n = np.empty((0, 0))
        self.sample = -1
        self.grasps = 0
        self._lock = threading.Lock()

    def __call__(
        self, k: int, n: int, fingers: tuple[int, ...], reference_n: Array, force_n: Array
    ) -> None:
        """Record sample k of N (the :data:`graspilc.loop.Observer` interface)."""
        if k == 0 or self.force_n.shape != (len(fingers), n) or fingers != self.fingers:
            with self._lock:  # a new grasp: fresh arrays, the renderer keeps the old ones
                self.fingers = fingers
                self.reference_n = np.full((len(fingers), n), np.nan)
                self.force_n = np.full((len(fingers), n), np.nan)
                self.grasps += 1
        self.reference_n[:, k] = reference_n
        self.force_n[:, k] = force_n
        self.sample = k

    def __rich__(self) -> Any:
        with self._lock:
            fingers, ref, force, k = self.fingers, self.reference_n, self.force_n, self.sample
        if not fingers:
            return Text("waiting for the first grasp under force control ...", style="dim")
        grid = Table.grid(padding=(0, 2))
        for i, f in enumerate(fingers):
            grid.add_row(self.plot(FINGERS[f], ref[i], force[i], k))
        return grid

    def plot(self, name: str, reference_n: Array, force_n: Array, k: int) -> Text:
        """One finger's plot: reference ``·``, force ``●`` (``◉`` where they meet)."""
        n = reference_n.size
        finite = np.concatenate(
            [reference_n[np.isfinite(reference_n)], force_n[np.isfinite(force_n)]]
        )
        y_max = 1.25 * float(finite.max()) if finite.size and finite.max() > 0 else 1.0
        canvas = [[" "] * self.width for _ in range(self.height)]
        for row, col in cells(reference_n, n, y_max, self.width, self.height):
            canvas[row][col] = "·"
        for row, col in cells(force_n, n, y_max, self.width, self.height):
            canvas[row][col] = "◉" if canvas[row][col] == "·" else "●"
        r, y = reference_n[max(k, 0)], force_n[max(k, 0)]
        text = Text(f"{name}: sample {k + 1}/{n}, r = {r:.2f} N, y = {y:.2f} N\n", style="bold")
        for row, chars in enumerate(canvas):
            label = (
                f"{y_max:5.1f} N │"
                if row == 0
                else ("  0.0 N │" if row == self.height - 1 else "        │")
            )
            text.append(label, style="dim")
            line = "".join(chars)
            start = 0
            for end in range(1, len(line) + 1):  # one styled run per stretch of one glyph
                if end == len(line) or line[end] != line[start]:
                    text.append(line[start:end], style=_STYLES.get(line[start], ""))
                    start = end
            text.append("\n")
        text.append("        └" + "─" * self.width + " time\n", style="dim")
        return text


@contextmanager
def live_display(
    progress: Any, console: Console, refresh_per_s: float = REFRESH_PER_S
) -> Iterator[GraspView]:
    """Show ``progress`` with the live grasp view under it while the block runs.

    Every grasp run in this thread inside the block is observed
    (:func:`graspilc.loop.observe`); the view redraws ``refresh_per_s`` times a second.
    """
    view = GraspView()
    with (
        Live(Group(progress, view), console=console, refresh_per_second=refresh_per_s),
        loop.observe(view),
    ):
        yield view
