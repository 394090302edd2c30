"""Tests of graspilc.report.compare: campaigns of several stores on shared axes, read back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.config import CampaignConfig
from graspilc.errors import DataError, StoreError
from graspilc.report.compare import compare, parse_ref, write_comparison
from graspilc.store import Store
from test_report import N, read_page, write_campaign

runner = CliRunner()


@pytest.fixture(scope="module")
def two_stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Store A: gain 1, no D; store B: gain 0.5 with D at 2 Hz, and a second campaign."""
    folder = tmp_path_factory.mktemp("compare")
    a, b = folder / "a.sqlite", folder / "b.sqlite"
    base = {"backend": "lti", "runs": 3, "iterations": 3, "samples": N}
    with Store(a) as store:
        write_campaign(
            store,
            CampaignConfig(objects=["spool", "dowel"], gain=1.0, cutoff_hz=None, **base),
            stored={"spool": 4, "dowel": 4},
        )
    with Store(b) as store:
        write_campaign(
            store,
            CampaignConfig(objects=["spool"], gain=0.5, cutoff_hz=2.0, **base),
            stored={"spool": 4},
        )
        write_campaign(
            store,
            CampaignConfig(objects=["spool"], gain=0.5, cutoff_hz=1.0, **base),
            stored={"spool": 2},
        )
    return a, b


def stats_of(path: Path, cid: int) -> dict:
    with Store(path) as store:
        return {(s.object, s.iteration): s for s in store.iteration_stats(cid)}


def test_numbers_are_each_stores_statistics(two_stores: tuple[Path, Path]) -> None:
    a, b = two_stores
    c = compare([parse_ref(f"{a}:1"), parse_ref("1", b), parse_ref(f"{b}:2")])
    out = c.as_dict()
    assert [x["name"] for x in out["campaigns"]] == ["A", "B", "C"]
    assert out["differing_settings"] == {
        "objects": [["spool", "dowel"], ["spool"], ["spool"]],
        "gain": [1.0, 0.5, 0.5],
        "cutoff_hz": [None, 2.0, 1.0],
    }
    pairs = {(p["object"], p["finger"]): p["campaigns"] for p in out["pairs"]}
    assert list(pairs) == [("spool", "thumb"), ("dowel", "thumb")]
    for name, path, cid in (("A", a, 1), ("B", b, 1), ("C", b, 2)):
        want = stats_of(path, cid)
        got = pairs[("spool", "thumb")][name]
        assert [s["mean"] for s in got["error_norm"]] == [
            want["spool", j].mean for j in range(len(got["error_norm"]))
        ]
        last = max(j for (o, j) in want if o == "spool")
        window = range(max(1, last - 3), last + 1)  # the last four, as run and floor say
        assert got["converged"]["iterations"] == [window[0], last]
        assert got["converged"]["mean"] == pytest.approx(
            np.mean([want["spool", j].mean for j in window])
        )
        assert got["converged"]["max"] == pytest.approx(
            np.mean([want["spool", j].max for j in window])
        )
    # Only A has the dowel.
    assert pairs[("dowel", "thumb")]["B"] == {"error_norm": [], "converged": None}
    # B (half the gain, with D) removes less of the error at iteration 1 than A.
    a1 = pairs[("spool", "thumb")]["A"]["error_norm"][1]["mean"]
    b1 = pairs[("spool", "thumb")]["B"]["error_norm"][1]["mean"]
    assert b1 > 1.2 * a1


def test_figures_draw_the_numbers_on_shared_axes(
    two_stores: tuple[Path, Path], tmp_path: Path
) -> None:
    a, b = two_stores
    c = compare([parse_ref(f"{a}:1"), parse_ref(f"{b}:1")])
    page = write_comparison(c, tmp_path / "cmp")
    numbers = c.as_dict()["pairs"][0]["campaigns"]
    data = json.loads((tmp_path / "cmp" / "compare_error_norm_spool_thumb.json").read_text())
    for name in ("A", "B"):
        series = numbers[name]["error_norm"]
        assert data[f"{name}_mean_n"]["y"] == [s["mean"] for s in series]
        assert data[f"{name}_band_n"]["low"] == [s["min"] for s in series]
        assert data[f"{name}_band_n"]["high"] == [s["max"] for s in series]
    bars = json.loads((tmp_path / "cmp" / "compare_converged.json").read_text())
    assert bars["A_converged_n"]["y"][0] == numbers["A"]["converged"]["mean"]
    assert bars["B_converged_n"]["y"][1] is None  # B has no dowel
    parsed = read_page(page)
    differing = {row[0]: row[1:] for row in parsed.tables["differing-table"][1:]}
    assert differing["gain"] == ["1.0", "0.5"] and "runs" not in differing
    assert "compare_converged.png" in parsed.images


def test_bad_comparisons_say_what_is_wrong(two_stores: tuple[Path, Path], tmp_path: Path) -> None:
    a, _ = two_stores
    with pytest.raises(DataError, match="at least two campaigns"):
        compare([parse_ref("1", a)])
    with pytest.raises(DataError, match="expected ID or PATH:ID"):
        parse_ref("x.sqlite:one")
    with pytest.raises(StoreError, match="no campaign 9"):
        compare([parse_ref("1", a), parse_ref("9", a)])
    with pytest.raises(StoreError):
        compare([parse_ref("1", a), parse_ref(f"{tmp_path / 'none.sqlite'}:1")])


def test_cli_compare_with_two_stores_json_and_figures(
    two_stores: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    a, b = two_stores
    monkeypatch.chdir(tmp_path)
    args = ["compare", "1", "1", "--store", str(a), "--store", str(b)]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert [c["store"] for c in out["campaigns"]] == [str(a), str(b)]
    assert out["pairs"][1]["campaigns"]["B"]["converged"] is None  # strict JSON
    result = runner.invoke(app, args)
    assert result.exit_code == 0 and (tmp_path / "compare-1-1" / "index.html").is_file()
    result = runner.invoke(app, ["compare", "1", "2", "3", "--store", str(a), "--store", str(b)])
    assert result.exit_code == 2 and "one store for every plain ID" in result.stderr
    result = runner.invoke(app, ["compare", f"{a}:1"])
    assert result.exit_code == 2 and "at least two campaigns" in result.stderr
