"""Tests of graspilc.export: units in columns, models, designs and MATLAB files read back."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from numpy.testing import assert_allclose, assert_array_equal
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.config import CampaignConfig
from graspilc.errors import StoreError
from graspilc.export import export
from graspilc.store import Store
from test_report import N, write_campaign

runner = CliRunner()


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    path = tmp_path_factory.mktemp("export") / "store.sqlite"
    config = CampaignConfig(
        backend="lti", objects=["spool", "dowel"], runs=3, iterations=2, samples=N, cutoff_hz=2.0
    )
    with Store(path) as store:
        cid = write_campaign(
            store, config, stored={"spool": 3, "dowel": 2}, failed=frozenset({("spool", 1, 1)})
        )
    return path, cid


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as file:
        return list(csv.DictReader(file))


def floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def test_iteration_columns_carry_units(stored: tuple[Path, int], tmp_path: Path) -> None:
    path, cid = stored
    with Store(path) as store:
        rows = read_csv(export(store, cid, tmp_path / "it.csv"))
        want = store.iterations(cid)[("spool", "thumb")][2][1]
    assert list(rows[0])[6:12] == [
        "time_s",
        "reference_n",
        "force_n",
        "servo_deg",
        "feedforward_n",
        "error_n",
    ]
    mine = [r for r in rows if (r["object"], r["run"], r["iteration"]) == ("spool", "2", "1")]
    assert len(mine) == N
    assert [float(r["force_n"]) for r in mine] == want.force.tolist()  # exact round trip
    assert [float(r["servo_deg"]) for r in mine] == want.servo.tolist()


def test_models_and_designs_csv_read_back_exactly(stored: tuple[Path, int], tmp_path: Path) -> None:
    path, cid = stored
    with Store(path) as store:
        models = read_csv(export(store, cid, tmp_path / "m.csv", what="models"))
        designs = read_csv(export(store, cid, tmp_path / "d.csv", what="designs"))
        model = store.model(cid, "dowel", "thumb")
        design = store.design(cid, "dowel", "thumb")
    assert model is not None and design is not None
    assert [(m["object"], m["finger"]) for m in models] == [("spool", "thumb"), ("dowel", "thumb")]
    m = models[1]
    assert floats(m["num_desc_z"]) == model.num.tolist()
    assert floats(m["den_desc_z"]) == model.den.tolist()
    assert float(m["dt_s"]) == model.dt
    assert float(m["fit_simulation_percent"]) == model.fit["simulation"]
    assert int(m["identification_samples"]) == model.y.size
    d = designs[1]
    for name in ("Q", "C", "L", "T"):
        num, den = getattr(design, name)
        assert floats(d[f"{name}_num_desc_z"]) == num.tolist()
        assert floats(d[f"{name}_den_desc_z"]) == den.tolist()
    assert float(d["check.phase_margin_deg"]) == design.checks["phase_margin_deg"]
    assert d["check.integral_action"] == "True"


def test_mat_file_holds_models_designs_and_stacked_arrays(
    stored: tuple[Path, int], tmp_path: Path
) -> None:
    path, cid = stored
    with Store(path) as store:
        out = export(store, cid, tmp_path / "all.mat", format="mat")
        grouped = store.iterations(cid)
        model = store.model(cid, "spool", "thumb")
        design = store.design(cid, "spool", "thumb")
    assert model is not None and design is not None
    mat = scipy.io.loadmat(out, simplify_cells=True)
    assert mat["campaign"]["id"] == cid
    assert json.loads(mat["campaign"]["config_json"])["cutoff_hz"] == 2.0
    spool = mat["data"]["spool_thumb"]
    assert spool["force_n"].shape == (3, 3, N)  # runs x iterations x samples
    for run, its in grouped[("spool", "thumb")].items():
        for j, it in its.items():
            assert_array_equal(spool["force_n"][run, j], it.force)
            assert_array_equal(spool["feedforward_n"][run, j], it.feedforward)
            assert spool["status"][run, j] == (1.0 if it.status == "ok" else 0.0)
            assert_allclose(spool["error_norm_n"][run, j], np.linalg.norm(it.error))
    assert spool["status"][1, 1] == 0.0  # the failed grasp is marked
    assert_array_equal(spool["model"]["num"], model.num)
    assert_array_equal(spool["model"]["y_n"], model.y)
    assert_array_equal(spool["design"]["L_num"], design.L[0])
    assert_array_equal(spool["design"]["C_den"], design.C[1])
    dowel = mat["data"]["dowel_thumb"]
    assert dowel["force_n"].shape == (3, 2, N)


def test_bad_export_requests_say_what_to_do(stored: tuple[Path, int], tmp_path: Path) -> None:
    path, cid = stored
    with Store(path) as store:
        with pytest.raises(StoreError, match="expected one of csv, parquet, mat, found 'xlsx'"):
            export(store, cid, tmp_path / "x.xlsx", format="xlsx")
        with pytest.raises(StoreError, match="expected one of iterations, models, designs"):
            export(store, cid, tmp_path / "x.csv", what="plots")
        with pytest.raises(StoreError, match="parquet export holds iterations only"):
            export(store, cid, tmp_path / "x.parquet", format="parquet", what="models")


def test_cli_export_of_models_and_mat(
    stored: tuple[Path, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, cid = stored
    monkeypatch.chdir(tmp_path)
    for args, name in (
        (["--what", "models"], f"campaign-{cid}-models.csv"),
        (["--what", "designs"], f"campaign-{cid}-designs.csv"),
        (["--format", "mat"], f"campaign-{cid}.mat"),
    ):
        result = runner.invoke(app, ["runs", "export", str(cid), "--store", str(path), *args])
        assert result.exit_code == 0, result.output
        assert (tmp_path / name).stat().st_size > 0
    result = runner.invoke(app, ["runs", "export", str(cid), "--store", str(path), "--what", "x"])
    assert result.exit_code == 2 and "expected one of iterations" in result.stderr
