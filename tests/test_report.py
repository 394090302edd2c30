"""Tests of graspilc.report: figure files, a self-contained page, its numbers, partial data, CLI."""

from __future__ import annotations

import json
import math
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc import campaign, convergence, ilc, reidentify, youla
from graspilc.cli import app
from graspilc.config import CampaignConfig
from graspilc.errors import DataError, StoreError
from graspilc.lti import apply, make_tf, parts
from graspilc.report import FIGURE_KINDS, write_report
from graspilc.store import Store
from graspilc.store.records import DesignRecord, Iteration, ModelRecord
from graspilc.sysid import ArxModel
from graspilc.tuning import bandwidth_rad_s

DT = 0.0568
N = 90
P_NUM, P_DEN = [0.7902, 0.6208], [1.0, -0.9748, 0.3442]
THETA = [-0.9748, 0.3442, 0.7902, 0.6208]
REFERENCE_N = 10.0
NOISE_N = 0.05
PLANT_GAINS = (0.85, 1.0, 1.15)  # the true plant of each learning run, relative to P
runner = CliRunner()


def write_campaign(
    store: Store,
    config: CampaignConfig,
    *,
    stored: dict[str, int],
    failed: frozenset[tuple[str, int, int]] = frozenset(),
    status: str = "finished",
) -> int:
    """Store a campaign on the paper's plant: model, design and learning iterations.

    ``stored[object]`` is the number of iterations stored per run (objects left out have
    nothing stored); ``failed`` holds (object, run, iteration) keys saved as failed.
    Each run learns with the campaign's law on ``gain * P`` closed by the designed C.
    """
    cid = store.create_campaign(config.model_dump(), seed=config.seed, status=status)
    P = make_tf(P_NUM, P_DEN, DT)
    d = youla.design(P, youla.target_from_poles([-3, -3], DT, 1))
    D = ilc.lowpass(config.cutoff_hz, config.filter_order, DT) if config.cutoff_hz else None
    law = ilc.LearningLaw(d.L, D=D, gain=config.gain)
    r = np.full(N, REFERENCE_N)
    for oi, obj in enumerate(config.objects):
        if obj not in stored:
            continue
        rng = np.random.default_rng(oi)
        u = np.repeat(rng.integers(1, 4, size=20).astype(float), 8)
        y = apply(P, u) + rng.normal(0.0, NOISE_N, u.size)
        arx = ArxModel(2, 2, 1, DT, np.array(THETA))
        fit = {"simulation": arx.fit_percent(u, y), "one_step": arx.fit_percent(u, y, "one_step")}
        store.save_model(cid, obj, "thumb", ModelRecord(P_NUM, P_DEN, DT, THETA, fit, u, y))
        store.save_design(
            cid,
            obj,
            "thumb",
            DesignRecord(
                parts(d.Q)[:2],
                parts(d.C)[:2],
                parts(d.L)[:2],
                parts(d.T)[:2],
                DT,
                d.as_dict()["checks"],
            ),
        )
        for run, plant_gain in enumerate(PLANT_GAINS[: config.runs]):
            true_loop = convergence.closed_loop(P, d.C, plant_gain * (1.0 + 0.05 * oi))
            # the model the run fits to its grasps (the servo command to the noiseless
            # force: the plant times its gain)
            track = reidentify.ModelTrack(np.array(THETA), 1, DT, bandwidth_rad_s(d.T), 0.1)
            uf = np.zeros(N)
            for j in range(stored[obj]):
                clean = apply(true_loop, r + uf)
                force = clean + rng.normal(0.0, NOISE_N, N)
                error = r - force
                bad = (obj, run, j) in failed
                servo = apply(d.C, r + uf - clean)
                fit = reidentify.grasp_fit(track, servo, force, 0.95)
                if not bad:
                    theta = track.observe(None if isinstance(fit, str) else fit, servo, force, j)
                    if theta is not None:  # as a run does once the redesigned law is made
                        track.adopt(theta, j)
                store.save_iteration(
                    cid,
                    Iteration(
                        obj,
                        "thumb",
                        run,
                        j,
                        DT * np.arange(N),
                        r,
                        force,
                        servo,
                        uf,
                        error,
                        status="failed" if bad else "ok",
                        note="faults: FORCE_LIMIT" if bad else "",
                    ),
                    guard={"model": track.to_dict()},
                )
                if not bad:
                    uf = law.update(uf, error)
    return cid


class Page(HTMLParser):
    """The parts of the page the tests read: links, images, tables, list items."""

    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.images: list[str] = []
        self.tables: dict[str, list[list[str]]] = {}
        self.items: list[str] = []
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._item: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "a" and a.get("href"):
            self.links.append(a["href"] or "")
        elif tag == "img":
            self.images.append(a.get("src") or "")
        elif tag in ("link", "script", "iframe", "object"):
            pytest.fail(f"the page must be self-contained, found <{tag} {a}>")
        elif tag == "table":
            self._table = a.get("id") or ""
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "li":
            self._item = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None
        elif tag == "li" and self._item is not None:
            self.items.append("".join(self._item))
            self._item = None

    def handle_data(self, data: str) -> None:
        for buffer in (self._cell, self._item):
            if buffer is not None:
                buffer.append(data)


def read_page(index: Path) -> Page:
    page = Page()
    page.feed(index.read_text(encoding="utf-8"))
    page.close()
    return page


def number(cell: str) -> float:
    return math.nan if cell == "—" else float(cell)


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> tuple[Store, int, Path]:
    folder = tmp_path_factory.mktemp("full")
    config = CampaignConfig(
        backend="lti",
        objects=["spool", "dowel"],
        runs=3,
        iterations=4,
        samples=N,
        gain=1.0,
        cutoff_hz=None,
    )
    store = Store(folder / "store.sqlite")
    cid = write_campaign(store, config, stored={"spool": 5, "dowel": 5})
    return store, cid, write_report(store, cid, folder / "report")


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, Path]:
    folder = tmp_path_factory.mktemp("partial")
    config = CampaignConfig(
        backend="lti",
        objects=["spool", "stress_ball"],
        runs=3,
        iterations=4,
        samples=N,
        gain=1.0,
        cutoff_hz=2.0,
    )
    with Store(folder / "store.sqlite") as store:
        failed = frozenset({("spool", 1, 1), *(("spool", run, 2) for run in range(3))})
        cid = write_campaign(
            store, config, stored={"spool": 3}, status="interrupted", failed=failed
        )
        index = write_report(store, cid, folder / "report")
    return folder / "store.sqlite", cid, index


def test_every_link_is_a_file_the_report_wrote(full: tuple[Store, int, Path]) -> None:
    _, _, index = full
    page = read_page(index)
    written = {p.name for p in index.parent.iterdir()}
    targets = [t for t in page.images + page.links if not t.startswith("#")]
    assert targets and page.images
    for target in targets:
        assert "/" not in target and ":" not in target, target  # relative, in the folder
        assert target in written, target
    assert "http" not in index.read_text(encoding="utf-8")


def test_every_figure_is_written_as_png_and_svg_and_shown(full: tuple[Store, int, Path]) -> None:
    _, _, index = full
    page = read_page(index)
    for obj in ("spool", "dowel"):
        for kind in FIGURE_KINDS:
            stem = f"{kind}_{obj}_thumb"
            png, svg = index.parent / f"{stem}.png", index.parent / f"{stem}.svg"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", stem
            assert b"<svg" in svg.read_bytes()[:1000], stem
            assert f"{stem}.png" in page.images and f"{stem}.svg" in page.links
    assert len(list(index.parent.glob("*.png"))) == 2 * len(FIGURE_KINDS)


def test_the_model_path_figure_finds_each_runs_plant_gain(full: tuple[Store, int, Path]) -> None:
    _, _, index = full
    data = json.loads((index.parent / "model_path_spool_thumb.json").read_text(encoding="utf-8"))
    # runs on 0.85, 1.0 and 1.15 x the identified plant: after two grasps the lowest and
    # the highest fused models find those gains (grasps whose fit has a problem are
    # passed over, so not every run has fused each grasp)
    band = data["ratio_band"]
    assert band["x"][1] == 1
    assert_allclose([band["low"][1], band["high"][1]], [0.85, 1.15], rtol=0.03)
    # without D the grasps near the reference explain too little (fits 18-39 %) to confirm
    # a moved model: no run redesigned
    assert "redesigned" not in data


def test_the_model_path_figure_marks_the_redesigns(tmp_path: Path) -> None:
    """With D 2 Hz the grasps of the runs on 0.85 and 1.15 x the plant confirm their
    fused models (a redesign after iteration 1 or 2); the run on the true plant never."""
    config = CampaignConfig(
        backend="lti",
        objects=["spool"],
        runs=3,
        iterations=4,
        samples=N,
        gain=1.0,
        cutoff_hz=2.0,
    )
    store = Store(tmp_path / "store.sqlite")
    cid = write_campaign(store, config, stored={"spool": 5})
    index = write_report(store, cid, tmp_path / "report")
    data = json.loads((index.parent / "model_path_spool_thumb.json").read_text(encoding="utf-8"))
    assert data["redesign_runs"] == {"iteration": [1, 2], "runs": [1, 1]}
    path = campaign.summary(store, cid)["objects"]["spool"]["fingers"]["thumb"]["model_path"]
    assert sorted(run for run, _ in path["redesigned"]) == [0, 2]  # 0.85 and 1.15, not 1.0


def test_error_norm_table_equals_the_store_statistics(full: tuple[Store, int, Path]) -> None:
    store, cid, index = full
    header, *rows = read_page(index).tables["error-norm-table"]
    assert header[:3] == ["object", "finger", "iteration"]
    stats = store.iteration_stats(cid)
    assert len(rows) == len(stats) == 2 * 5
    first = {s.object: s.mean for s in stats if s.iteration == 0}
    for row, s in zip(rows, stats, strict=True):
        assert row[:5] == [s.object, s.finger, str(s.iteration), str(s.runs), str(s.failed)]
        assert_allclose([number(c) for c in row[5:8]], [s.mean, s.min, s.max], rtol=5e-4)
        assert_allclose(number(row[8]), 100 * (1 - s.mean / first[s.object]), atol=0.06)
    # The data learn: from iteration 1 on, the error is near its floor, the 10 N step of
    # the two samples that T's delay makes unreachable: 10 N * sqrt(2).
    spool = [s.mean for s in stats if s.object == "spool"]
    assert spool[0] > 28.0
    assert_allclose(spool[1:], REFERENCE_N * math.sqrt(2), rtol=0.05)


def test_page_has_models_checks_and_configuration(full: tuple[Store, int, Path]) -> None:
    _, _, index = full
    page = read_page(index)
    models = page.tables["model-table"][1:]
    assert [m[:2] for m in models] == [["spool", "thumb"], ["dowel", "thumb"]]
    assert models[0][2] == "[0.7902, 0.6208]" and models[0][3] == "[1, -0.9748, 0.3442]"
    checks = {(c[0], c[2]): c[3] for c in page.tables["check-table"][1:]}
    assert checks["spool", "integral_action"] == "True"
    assert checks["spool", "internally_stable"] == "True"
    assert checks["spool", "gain_margin"].endswith(" dB)")
    assert float(checks["spool", "closed_loop_max_pole_magnitude.T"]) < 1.0
    config = dict(page.tables["config-table"][1:])
    assert config["law"] == "paper" and config["cutoff_hz"] == "None" and config["runs"] == "3"
    assert config["gain"] == "1.0" and config["poles"] == "-3.0, -3.0"
    assert page.tables["failed-table"][1:] == [["none"]]  # an empty table says so
    assert page.items == [] and "Nothing: every configured iteration" in index.read_text()


def test_partial_campaign_says_what_is_missing(partial: tuple[Path, int, Path]) -> None:
    _, _, index = partial
    page = read_page(index)
    missing = "\n".join(page.items)
    assert "campaign status is 'interrupted'" in missing
    assert "stress_ball / thumb: no identified model" in missing
    assert "stress_ball / thumb: no learning iterations stored" in missing
    assert (
        "spool / thumb: 9 of 15 configured iterations stored; missing run 0: "
        "iteration(s) 3-4; run 1: iteration(s) 3-4; run 2: iteration(s) 3-4" in missing
    )
    assert "spool / thumb: no ok iteration 2 stored" in missing
    assert "4 failed iteration(s)" in missing
    written = {p.name for p in index.parent.iterdir()}
    for kind in FIGURE_KINDS:
        assert f"{kind}_spool_thumb.png" in written and f"{kind}_spool_thumb.png" in page.images
    assert not any("stress_ball" in name for name in written)
    failed = page.tables["failed-table"][1:]
    assert [f[2:4] for f in failed] == [["0", "2"], ["1", "1"], ["1", "2"], ["2", "2"]]
    assert {f[4] for f in failed} == {"faults: FORCE_LIMIT"}
    _, iteration_0, iteration_1, iteration_2 = page.tables["error-norm-table"]
    assert iteration_1[2:5] == ["1", "2", "1"]  # two ok runs, one failed
    assert iteration_2[2:] == ["2", "0", "3", "—", "—", "—", "—"]  # every run failed
    assert "Iteration(s) 2 have no ok run (gap)." in index.read_text(encoding="utf-8")


def test_unknown_and_empty_campaigns_are_errors(tmp_path: Path) -> None:
    with Store(tmp_path / "store.sqlite") as store:
        cid = store.create_campaign(CampaignConfig().model_dump(), seed=0)
        with pytest.raises(StoreError, match=r"no campaign 7 .*stored campaigns are \[1\]"):
            write_report(store, 7, tmp_path / "out")
        with pytest.raises(DataError, match="has nothing to report: expected an identified"):
            write_report(store, cid, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_report_prints_the_page_and_exits_2_on_unknown_id(
    partial: tuple[Path, int, Path], tmp_path: Path
) -> None:
    store, cid, _ = partial
    out = tmp_path / "cli-report"
    result = runner.invoke(app, ["report", str(cid), "--store", str(store), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert str(out / "index.html") in result.stdout.replace("\n", "")
    assert (out / "index.html").is_file()
    result = runner.invoke(app, ["report", "99", "--store", str(store), "--out", str(out)])
    assert result.exit_code == 2
    assert "no campaign 99" in result.stderr


# --- the figures' data, read back --------------------------------------------------


def sidecar(index: Path, stem: str) -> dict:
    import json

    return json.loads((index.parent / f"{stem}.json").read_text(encoding="utf-8"))


def test_force_figure_draws_iterations_0_1_2_and_last_from_the_store(
    full: tuple[Store, int, Path],
) -> None:
    store, cid, index = full
    data = sidecar(index, "force_time_spool_thumb")
    runs = store.iterations(cid)[("spool", "thumb")]
    for j in (0, 1, 2, 4):
        force = np.array([runs[r][j].force for r in runs])
        assert_allclose(data[f"iteration_{j}_force_mean_n"]["y"], force.mean(axis=0), rtol=1e-12)
        assert_allclose(data[f"iteration_{j}_force_band_n"]["low"], force.min(axis=0))
        assert_allclose(data[f"iteration_{j}_force_band_n"]["high"], force.max(axis=0))
        assert_allclose(data[f"iteration_{j}_reference_n"]["y"], REFERENCE_N)
        assert_allclose(data[f"iteration_{j}_force_mean_n"]["x"], DT * np.arange(N))
    assert "iteration_3_force_mean_n" not in data


def test_feedforward_figure_is_the_stored_feedforward(full: tuple[Store, int, Path]) -> None:
    store, cid, index = full
    data = sidecar(index, "feedforward_dowel_thumb")
    runs = store.iterations(cid)[("dowel", "thumb")]
    for j in range(5):
        uf = np.array([runs[r][j].feedforward for r in runs])
        assert_allclose(data[f"iteration_{j}_mean_n"]["y"], uf.mean(axis=0), rtol=1e-12)
    assert_allclose(data["iteration_0_mean_n"]["y"], 0.0)
    assert np.max(np.abs(data["iteration_1_mean_n"]["y"])) > 1.0  # it learned something


def test_loop_figure_shows_s_t_loop_gain_and_the_design_margins(
    full: tuple[Store, int, Path],
) -> None:
    store, cid, index = full
    data = sidecar(index, "loop_spool_thumb")
    design = store.design(cid, "spool", "thumb")
    assert design is not None
    f = np.array(data["loop_gain_db"]["x"])
    z = np.exp(2j * np.pi * f * DT)
    P = np.polyval(P_NUM, z) / np.polyval(P_DEN, z)
    C = np.polyval(design.C[0], z) / np.polyval(design.C[1], z)
    assert_allclose(data["loop_gain_db"]["y"], 20 * np.log10(np.abs(P * C)), atol=1e-9)
    assert_allclose(data["S_db"]["y"], 20 * np.log10(np.abs(1 / (1 + P * C))), atol=1e-9)
    assert_allclose(data["T_db"]["y"], 20 * np.log10(np.abs(P * C / (1 + P * C))), atol=1e-9)
    margins = data["margins"]
    checks = design.checks
    assert_allclose(margins["phase_margin_deg"], checks["phase_margin_deg"], rtol=1e-9)
    assert_allclose(margins["gain_margin_db"], 20 * np.log10(checks["gain_margin"]), rtol=1e-9)
    assert_allclose(margins["gain_crossover_hz"], checks["gain_crossover_rad_s"] / (2 * np.pi))
    # The loop gain crosses 0 dB where the phase margin is marked.
    assert_allclose(
        np.interp(margins["gain_crossover_hz"], f, data["loop_gain_db"]["y"]), 0.0, atol=0.05
    )
    assert margins["peak_sensitivity"] == pytest.approx(
        np.max(10 ** (np.array(data["S_db"]["y"]) / 20))
    )


def test_error_norm_figure_has_the_prediction_and_they_agree(
    full: tuple[Store, int, Path],
) -> None:
    store, cid, index = full
    data = sidecar(index, "error_norm_spool_thumb")
    stats = [s for s in store.iteration_stats(cid) if s.object == "spool"]
    assert_allclose(data["measured_mean_n"]["y"], [s.mean for s in stats])
    # Iteration 0 is predicted from its own measured mean error, plus the noise.
    e0 = np.array([r[0].error for r in store.iterations(cid)[("spool", "thumb")].values()])
    predicted = data["predicted_n"]["y"]
    assert predicted[0] > np.linalg.norm(e0.mean(axis=0))
    assert_allclose(predicted[0], np.linalg.norm(e0.mean(axis=0)), rtol=0.01)
    # From iteration 1 the prediction is the unreachable 10 N step of T's delay.
    assert_allclose(predicted[1:], REFERENCE_N * math.sqrt(2), rtol=0.03)
    assert data["last"]["agree"] and data["noise_floor_n"] == pytest.approx(NOISE_N * math.sqrt(N))
    assert "Measurement and analysis disagree" not in index.read_text(encoding="utf-8")


def test_a_disagreeing_prediction_is_said_on_the_figure_and_the_page(tmp_path: Path) -> None:
    """Grasps whose feedforward never reaches the force (a hand that ignores it)."""
    config = CampaignConfig(
        backend="lti", objects=["spool"], runs=2, iterations=3, samples=N, gain=1.0, cutoff_hz=None
    )
    with Store(tmp_path / "s.sqlite") as store:
        cid = write_campaign(store, config, stored={"spool": 1})
        first = store.iterations(cid)[("spool", "thumb")]
        for run, its in first.items():
            for j in (1, 2, 3):
                it = its[0]
                store.save_iteration(
                    cid,
                    Iteration(
                        "spool",
                        "thumb",
                        run,
                        j,
                        it.time_s,
                        it.reference,
                        it.force,
                        it.servo,
                        it.feedforward,
                        it.error,
                    ),
                )
        index = write_report(store, cid, tmp_path / "report")
    data = sidecar(index, "error_norm_spool_thumb")
    assert not data["last"]["agree"] and data["last"]["ratio"] > 1.5
    page = read_page(index)
    assert any("the linear analysis does not explain" in item for item in page.items)
    assert "Measurement and analysis disagree" in index.read_text(encoding="utf-8")


def test_sidecar_is_what_the_figure_draws(full: tuple[Store, int, Path]) -> None:
    from graspilc.report import FIGURE_MAKERS
    from graspilc.report.data import collect

    store, cid, _ = full
    collected = collect(store, cid)
    for kind in ("force_time", "loop", "error_norm"):
        data: dict = {}
        fig, _ = FIGURE_MAKERS[kind](collected.pairs[0], collected, data)
        drawn = [(line.get_xdata(), line.get_ydata()) for ax in fig.axes for line in ax.lines]
        series = [v for v in data.values() if isinstance(v, dict) and "y" in v]
        assert series
        for s in series:
            assert any(np.array_equal(x, s["x"]) and np.array_equal(y, s["y"]) for x, y in drawn), (
                kind
            )


def test_the_report_package_loads_its_figures_on_first_use() -> None:
    import subprocess
    import sys

    code = (
        "import sys, graspilc.report, graspilc.export\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib loaded by the package'\n"
        "from graspilc.report.page import write_report\n"
        "assert graspilc.report.write_report is write_report\n"
        "try:\n"
        "    graspilc.report.no_such_name\n"
        "except AttributeError as e:\n"
        "    print(e)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "'graspilc.report' has no attribute 'no_such_name'" in result.stdout
    assert "write_report" in result.stdout


def test_learning_candidates_are_a_table_not_raw_records(tmp_path: Path) -> None:
    """A campaign's design judged many learning filters: each is a row with its fields as
    columns, and no cell of the checks table shows a record as Python text."""
    path = tmp_path / "s.sqlite"
    options = ["--backend", "lti", "--object", "spool", "--runs", "1", "--iterations", "1"]
    done = runner.invoke(app, ["run", *options, "--store", str(path), "--workers", "1"])
    assert done.exit_code == 0, done.output
    with Store(path) as store:
        candidates = store.design(1, "spool", "thumb").checks["learning"]["candidates"]
        write_report(store, 1, tmp_path / "report")
    page = read_page(tmp_path / "report" / "index.html")
    assert not [c for c in page.tables["check-table"][1:] if "{" in c[3]]
    header, *rows = page.tables["candidate-table"]
    assert len(rows) == len(candidates) > 1
    assert header[:2] == ["object", "finger"] and "predicted_converged_n" in header
    column = header.index("predicted_converged_n")
    assert_allclose(
        [float(r[column]) for r in rows],
        [c["predicted_converged_n"] for c in candidates],
        rtol=1e-3,
    )
