"""The live grasp view: it shows exactly the samples the campaign stores, drawn where they are."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from numpy.testing import assert_array_equal
from rich.console import Console
from typer.testing import CliRunner

from graspilc import campaign, loop
from graspilc.cli import app
from graspilc.config import make_config
from graspilc.live import HEIGHT, WIDTH, GraspView, cells
from graspilc.store import Store

runner = CliRunner()


def rendered(view: GraspView) -> list[str]:
    console = Console(file=io.StringIO(), width=120, color_system=None)
    console.print(view)
    return console.file.getvalue().splitlines()  # type: ignore[attr-defined]


def test_points_are_drawn_at_their_cells() -> None:
    view = GraspView()
    n = 90
    r = np.full(n, 8.0)
    y = np.linspace(0.0, 10.0, n)
    for k in range(50):
        view(k, n, (0,), r[k : k + 1], y[k : k + 1])
    lines = rendered(view)
    assert lines[0].startswith("thumb: sample 50/90, r = 8.00 N, y = 5.51 N")
    plot = [line.split("│", 1)[1] for line in lines[1 : 1 + HEIGHT]]
    y_max = 1.25 * 8.0
    force = {(row, col) for row, col in cells(view.force_n[0], n, y_max)}
    ref = {(row, col) for row, col in cells(view.reference_n[0], n, y_max)}
    drawn = {
        (row, col): ch for row, text in enumerate(plot) for col, ch in enumerate(text) if ch != " "
    }
    assert {p for p, ch in drawn.items() if ch in "●◉"} == force
    assert {p for p, ch in drawn.items() if ch in "·◉"} == ref
    assert max(col for _, col in force) == 49 * WIDTH // n  # nothing after the latest sample
    assert (HEIGHT - 1, 0) in force  # 0 N at the bottom row
    assert lines[0 + HEIGHT].split("│")[0].strip() == "0.0 N"


def test_the_view_shows_what_the_campaign_stores(tmp_path: Path) -> None:
    view = GraspView()
    calls = []

    def watch(k: int, n: int, fingers: tuple[int, ...], r: np.ndarray, y: np.ndarray) -> None:
        calls.append(k)
        view(k, n, fingers, r, y)

    config = make_config(
        {
            "backend": "lti",
            "objects": ["spool"],
            "fingers": ["thumb", "index"],
            "runs": 1,
            "iterations": 1,
            "reference_n": 6.0,  # the index's staircase reaches it on the model hand
            "seed": 0,
        }
    )
    with Store(tmp_path / "s.sqlite") as store, loop.observe(watch):
        cid = campaign.start(config, store)
        stored = store.iterations(cid)
    assert view.grasps == 2 and calls == list(range(config.samples)) * 2
    assert view.fingers == (0, 1)
    for i, finger in enumerate(("thumb", "index")):
        last = stored[("spool", finger)][0][1]
        assert_array_equal(view.force_n[i], last.force)
        assert_array_equal(view.reference_n[i], last.reference)
    assert rendered(view)[0].startswith("thumb: sample 90/90")
    # Outside the block nothing is observed.
    assert loop._OBSERVER.get() is None


def test_cli_run_live(tmp_path: Path) -> None:
    store = tmp_path / "s.sqlite"
    args = ["run", "--backend", "lti", "--object", "spool", "--runs", "1", "--iterations", "1"]
    result = runner.invoke(app, [*args, "--store", str(store), "--live"])
    assert result.exit_code == 0, result.output
    assert "thumb: sample 90/90" in result.stderr and "●" in result.stderr
    assert "error norm per iteration" in result.stdout


def test_cli_live_during_a_serial_campaign_on_the_emulator(tmp_path: Path) -> None:
    from graspilc.hands.emulator import emulated_port

    lti = make_config({"backend": "lti", "objects": ["spool"], "seed": 5})
    with emulated_port(campaign.make_hand(lti, "spool"), watchdog_s=5.0) as port:
        args = ["run", "--backend", "serial", "--port", port, "--object", "spool", "--runs", "1"]
        result = runner.invoke(
            app, [*args, "--iterations", "1", "--store", str(tmp_path / "s"), "--live"]
        )
    assert result.exit_code == 0, result.output
    assert "thumb: sample 90/90" in result.stderr


def test_live_refuses_worker_processes(tmp_path: Path) -> None:
    result = runner.invoke(app, ["run", "--live", "--workers", "2", "--store", str(tmp_path / "s")])
    assert result.exit_code == 2 and "--live draws the grasps this process runs" in result.stderr
