"""`graspilc view --film`: a stored MuJoCo grasp replayed exactly, filmed with its force trace."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from PIL import Image
from typer.testing import CliRunner

from graspilc import campaign
from graspilc.cli import app
from graspilc.config import make_config
from graspilc.errors import ConfigError
from graspilc.store import Store
from graspilc.view import film_grasp

runner = CliRunner()
W, H = 320, 240


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    path = tmp_path_factory.mktemp("film") / "s.sqlite"
    config = make_config(
        {"backend": "mujoco", "objects": ["spool"], "runs": 1, "iterations": 1, "samples": 40}
    )
    with Store(path) as store:
        cid = campaign.start(config, store)
    return path, cid


def film_cli(args: list[str]) -> subprocess.CompletedProcess[str]:
    """`graspilc view --film ...` in its own process: MuJoCo picks its GL back end when it
    is first imported, which in this test process may have happened without MUJOCO_GL."""
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run(
        [sys.executable, "-m", "graspilc", "view", "--film", *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    if out.returncode == 2 and "OpenGL" in out.stderr and not os.environ.get("CI"):
        pytest.skip("no offscreen OpenGL here (CI installs libegl1 libosmesa6)")
    return out


@pytest.fixture(scope="module")
def filmed(stored: tuple[Path, int], tmp_path_factory: pytest.TempPathFactory) -> dict:
    path, cid = stored
    gif = tmp_path_factory.mktemp("gif") / "grasp.gif"
    size = ["--width", str(W), "--height", str(H), "--every", "3"]
    out = film_cli([str(gif), "--campaign", str(cid), "--store", str(path), *size])
    assert out.returncode == 0, out.stderr
    with Store(path) as store:
        last = store.iterations(cid)[("spool", "thumb")][0][1]
    data = json.loads(gif.with_suffix(".json").read_text())
    return {"gif": gif, "last": last, "data": data, "stdout": out.stdout}


def test_the_replay_is_the_stored_grasp_and_the_trace_is_the_stored_data(filmed: dict) -> None:
    last, data = filmed["last"], filmed["data"]
    assert data["replay_max_deviation_n"] == 0.0  # same seed, commands, physics: same grasp
    assert "replayed force within 0 N of the stored grasp" in filmed["stdout"]
    assert (data["run"], data["iteration"], data["finger"]) == (0, 1, "thumb")
    trace = data["trace"]["thumb"]
    assert_array_equal(trace["force_n"], last.force)
    assert_array_equal(trace["reference_n"], last.reference)
    assert_array_equal(trace["time_s"], last.time_s)
    assert_array_equal(data["replay_force_n"]["thumb"], last.force)


def test_the_gif_has_a_frame_per_filmed_period_and_the_finger_moves(filmed: dict) -> None:
    data = filmed["data"]
    times = np.array(data["frame_time_s"])
    assert times.size > 10
    assert times[0] < 0.0 < times[-1]  # the approach, then force control
    assert np.allclose(np.diff(times), 3 * 0.0568)
    with Image.open(filmed["gif"]) as gif:
        assert gif.n_frames == times.size
        assert gif.size == (2 * W, H + 60)  # camera and trace side by side, 100 dpi
        first = np.asarray(gif.convert("RGB"), dtype=float)
        gif.seek(gif.n_frames - 1)
        final = np.asarray(gif.convert("RGB"), dtype=float)
    camera = (slice(30, H), slice(0, W))
    assert np.abs(first[camera] - final[camera]).mean() > 2.0  # the thumb closed


def test_the_finger_camera_sees_the_pad_on_the_object(filmed: dict) -> None:
    seen = filmed["data"]["last_frame_pixels"]
    # Geom ids per pixel of the last frame: the thumb's pad and the spool are both in
    # view, and pad pixels border spool pixels: the contact is visible.
    assert seen["pad"] > 50 and seen["object"] > 1000 and seen["pad_touching_object"] > 5
    assert filmed["data"]["camera"]["preset"] == "finger"


def test_bad_film_requests_are_refused(stored: tuple[Path, int], tmp_path: Path) -> None:
    path, cid = stored
    with Store(path) as store:
        with pytest.raises(ConfigError, match=r"expected a \.gif or \.mp4 file"):
            film_grasp(store, cid, tmp_path / "x.avi")
        with pytest.raises(ConfigError, match="camera: expected one of finger, hand"):
            film_grasp(store, cid, tmp_path / "x.gif", camera="top")
        with pytest.raises(ConfigError, match="width and height in 16..1920"):
            film_grasp(store, cid, tmp_path / "x.gif", width=4000)
        with pytest.raises(Exception, match="no stored spool grasp at run 3"):
            film_grasp(store, cid, tmp_path / "x.gif", run=3, iteration=0)


def test_cli_small_film_and_refusal(stored: tuple[Path, int], tmp_path: Path) -> None:
    path, cid = stored
    out = tmp_path / "cli.gif"
    where = ["--campaign", str(cid), "--store", str(path)]
    result = film_cli([str(out), *where, "--width", "64", "--height", "48", "--every", "8"])
    assert result.returncode == 0, result.stderr
    with Image.open(out) as gif:
        assert gif.size == (640, 300)  # the smallest film: the trace stays readable
    result = runner.invoke(app, ["view", "--film", str(tmp_path / "x.png"), *where])
    assert result.exit_code == 2 and "expected a .gif or .mp4 file" in result.stderr
