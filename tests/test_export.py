"""Tests of graspilc.export: units in columns, models, designs and MATLAB files read back."""

from __future__ import annotations

import csv
import errno
import json
from pathlib import Path
from typing import IO, Any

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


# --- every export is written whole or not at all ----------------------------------------

KINDS = (  # (format, what, file name): every path export() can take
    ("csv", "iterations", "it.csv"),
    ("parquet", "iterations", "it.parquet"),
    ("csv", "models", "m.csv"),
    ("csv", "designs", "d.csv"),
    ("mat", "iterations", "all.mat"),
)
FULL = OSError(errno.ENOSPC, "No space left on device")


class FillingFile:
    """A text file on a disk that fills up after ``room`` characters."""

    def __init__(self, file: IO[str], room: int, seen: list[dict[str, int]]) -> None:
        self.file, self.room, self.seen = file, room, seen

    def write(self, text: str) -> int:
        if len(text) > self.room:
            self.file.write(text[: self.room])
            self.file.flush()
            folder = Path(self.file.name).parent
            self.seen.append({p.name: p.stat().st_size for p in folder.iterdir()})
            raise FULL
        self.room -= len(text)
        return self.file.write(text)

    def __enter__(self) -> FillingFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.file.close()


def fill_disk_midway(monkeypatch: pytest.MonkeyPatch, format: str) -> list[dict[str, int]]:
    """Make the next export's writer fail with a full disk after writing part of its file.

    Returns the folder's file sizes seen when it failed (a part must be on disk by then).
    """
    seen: list[dict[str, int]] = []

    def truncated(where: str | Path) -> None:  # the real file, cut in half
        where = Path(where)
        with where.open("r+b") as file:
            file.truncate(where.stat().st_size // 2)
        seen.append({p.name: p.stat().st_size for p in where.parent.iterdir()})
        raise FULL

    if format == "csv":
        real_open = Path.open

        def filling_open(self: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            file = real_open(self, mode, *args, **kwargs)
            return FillingFile(file, 200, seen) if mode == "w" else file

        monkeypatch.setattr(Path, "open", filling_open)
    elif format == "parquet":
        import pyarrow.parquet as pq

        real_table = pq.write_table

        def write_table(table: Any, where: str | Path, **kwargs: Any) -> None:
            real_table(table, where, **kwargs)
            truncated(where)

        monkeypatch.setattr(pq, "write_table", write_table)
    else:
        real_savemat = scipy.io.savemat

        def savemat(where: str | Path, data: Any, **kwargs: Any) -> None:
            real_savemat(where, data, **kwargs)
            truncated(where)

        monkeypatch.setattr(scipy.io, "savemat", savemat)
    return seen


@pytest.mark.parametrize(("format", "what", "name"), KINDS)
def test_an_export_that_fails_midway_leaves_no_file_and_the_old_one_untouched(
    stored: tuple[Path, int],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    format: str,
    what: str,
    name: str,
) -> None:
    path, cid = stored
    fresh, old = tmp_path / "fresh" / name, tmp_path / "old" / name
    fresh.parent.mkdir()
    old.parent.mkdir()
    with Store(path) as store:
        before = export(store, cid, old, format, what).read_bytes()
        seen = fill_disk_midway(monkeypatch, format)
        for target in (fresh, old):
            with pytest.raises(StoreError, match=f"cannot write export {target}: No space left"):
                export(store, cid, target, format, what)
    assert len(seen) == 2 and all(sum(sizes.values()) > 0 for sizes in seen)  # a part was written
    assert not fresh.exists()
    assert [p.name for p in fresh.parent.iterdir()] == []  # no temporary file behind
    assert [p.name for p in old.parent.iterdir()] == [name]
    assert old.read_bytes() == before


@pytest.mark.parametrize(("format", "what", "name"), KINDS)
def test_every_export_makes_missing_folders_and_refuses_a_path_that_cannot_hold_a_file(
    stored: tuple[Path, int], tmp_path: Path, format: str, what: str, name: str
) -> None:
    path, cid = stored
    out = tmp_path / "new" / "folder" / name
    blocker = tmp_path / "a-file"
    blocker.write_text("keep")
    with Store(path) as store:
        assert export(store, cid, out, format, what) == out
        assert out.stat().st_size > 0
        with pytest.raises(
            StoreError,
            match=f"expected {blocker} to be a folder .*, found a file; choose another path",
        ):
            export(store, cid, blocker / "sub" / name, format, what)
        with pytest.raises(
            StoreError, match=f"export {out.parent}: expected a file name, found a folder; give"
        ):
            export(store, cid, out.parent, format, what)
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted(["a-file", "new", "folder", name])
    assert blocker.read_text() == "keep"


def test_cli_refuses_an_export_below_a_file_with_exit_2(
    stored: tuple[Path, int], tmp_path: Path
) -> None:
    path, cid = stored
    (tmp_path / "a-file").write_text("keep")
    out = tmp_path / "a-file" / "m.csv"
    args = ["runs", "export", str(cid), "--store", str(path), "--what", "models", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert "found a file; choose another path" in " ".join(result.stderr.split())
