"""The benchmark harness runs end to end (``benchmarks/run.py --quick``); no timing asserted."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("machine", "speed", "learning", "robustness")
FIGURES = ("speed.png", "learning.png", "robustness.png")


def _numbers(x: Any) -> list[float]:
    """Every number in a JSON tree (booleans excluded)."""
    if isinstance(x, dict):
        return [v for item in x.values() for v in _numbers(item)]
    if isinstance(x, list):
        return [v for item in x for v in _numbers(item)]
    if isinstance(x, int | float) and not isinstance(x, bool):
        return [float(x)]
    return []


def _bench(script: str, out: Path, *options: str) -> None:
    """Run ``benchmarks/<script> --quick --out <out>``; it must succeed."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), "--quick", "--out", str(out), *options],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of one ``benchmarks/run.py --quick``."""
    out = tmp_path_factory.mktemp("bench")
    _bench("run.py", out)
    return out


@pytest.mark.slow
def test_quick_benchmark_writes_every_section(quick_run: Path) -> None:
    tmp_path = quick_run
    results = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert results["plan"] == "quick"
    for section in SECTIONS:
        assert results.get(section), f"section {section} missing or empty"
    for section in ("speed", "learning", "robustness"):
        values = _numbers(results[section])
        assert values, f"section {section} has no numbers"
        assert all(math.isfinite(v) for v in values), f"non-finite number in {section}"

    speed = results["speed"]
    for key in ("1_finger", "5_finger"):
        assert speed["mujoco_grasp"][key]["real_time_factor_median"] > 0
    assert speed["default_campaign"]["samples_stepped"] > 0
    assert speed["latency"]["discrete_filter_step_us"]["p99"] > 0
    assert speed["model_hand"]["simulate_trials"]

    learning = results["learning"]
    assert learning["noise_floor_n"] > 0
    assert set(learning["laws"]) == {"paper", "p-type", "norm-optimal", "none"}
    for law in learning["laws"].values():
        assert set(law["objects"]) == {"spool", "ball", "dowel"}
        for obj in law["objects"].values():
            assert len(obj["mean"]) == learning["iterations"]
            for mean, runs in zip(obj["mean"], obj["runs"], strict=True):
                assert (mean is not None) == (runs > 0)
            ratio = obj["converged_over_noise_floor"]
            assert ratio is None or ratio > 0

    robustness = results["robustness"]
    assert robustness["settings"]
    for setting in robustness["settings"]:
        assert len(setting["points"]) == len(robustness["gains"]) * len(robustness["pole_radii"])
        for p in setting["points"]:
            assert p["predicted"]["spectral_radius"] is not None
            assert p["measured"]["error_ratio_first"] is not None

    for name in FIGURES:
        figure = tmp_path / "figures" / name
        assert figure.exists() and figure.stat().st_size > 1000, name
    assert (tmp_path / "summary.md").exists()


def _without_timings(x: Any) -> Any:
    """A results tree without its wall times (the only numbers a rerun may change)."""
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if "wall" not in k}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


@pytest.mark.slow
def test_one_section_alone_keeps_the_others(quick_run: Path, tmp_path: Path) -> None:
    for name in ("results.json", "summary.md"):
        (tmp_path / name).write_bytes((quick_run / name).read_bytes())
    before = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    _bench("bench_robustness.py", tmp_path)  # the same as run.py --only robustness
    after = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert after["kept_from"] == {
        "date_utc": before["machine"]["date_utc"],
        "git_commit": before["machine"]["git_commit"],
        "sections": ["speed", "learning", "floor"],
    }
    assert list(after) == [*list(before)[:3], "kept_from", *list(before)[3:]]
    for section in ("speed", "learning", "floor"):
        assert after[section] == before[section], section
    # the model-hand sweep is deterministic: measured again, the same numbers
    assert _without_timings(after["robustness"]) == _without_timings(before["robustness"])
    summary = (tmp_path / "summary.md").read_text(encoding="utf-8")
    assert "Sections speed, learning, floor kept from the run of" in summary
    for title in ("### 1. Speed", "### 2. Learning", "### 3. Robustness", "### 4. Achievable"):
        assert title in summary, title
