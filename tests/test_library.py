"""The grasp library and warm starts: what is kept, what a warm start begins from, and when
it is refused; carrying a feedforward to another force through the model loop."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from graspilc import campaign, carryover, ilc, library, youla
from graspilc.cli import app
from graspilc.config import WarmStart, make_config
from graspilc.errors import ConfigError
from graspilc.lti import make_tf
from graspilc.objects import force_reference
from graspilc.store import Store

runner = CliRunner()
FIELDS = {"backend": "lti", "objects": ["spool"], "runs": 2, "iterations": 3}


def start(path: Path, **changes: object) -> int:
    with Store(path) as db:
        return campaign.start(make_config(FIELDS | changes), db)


def first_grasps(path: Path, cid: int) -> list[float]:
    """Iteration 0's error norm of every run, in run order."""
    with sqlite3.connect(path) as conn:
        rows = conn.execute(
            "SELECT error_norm FROM iterations WHERE campaign_id = ? AND iteration = 0 "
            "ORDER BY run",
            (cid,),
        )
        return [norm for (norm,) in rows]


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store holding one cold lti campaign on the spool (campaign 1)."""
    path = tmp_path_factory.mktemp("library") / "source.sqlite"
    start(path)
    return path


def test_the_library_keeps_the_feedforward_of_the_best_stored_grasp(source):
    with Store(source, readonly=True) as db:
        (entry,) = library.entries(db)
        grouped = db.iterations(1)[("spool", "thumb")]
    grasps = [it for run in grouped.values() for it in run.values() if it.status == "ok"]
    best = min(grasps, key=lambda it: it.error_norm)
    assert entry.source.endswith(f"campaign 1, run {best.run}, iteration {best.iteration}")
    assert entry.error_norm == best.error_norm > 0
    assert np.array_equal(entry.feedforward, best.feedforward) and np.any(entry.feedforward)
    assert entry.reference[-1] == 10.0 and (entry.object, entry.finger) == ("spool", "thumb")


def test_a_warm_start_at_the_same_force_begins_near_where_the_source_ended(source, tmp_path):
    cold = first_grasps(source, 1)
    with Store(source, readonly=True) as db:
        ws = library.warm_start(db, make_config(FIELDS), None)
    warm_path = tmp_path / "warm.sqlite"
    cid = start(warm_path, warm_start=ws)
    warm = first_grasps(warm_path, cid)
    # measured: cold 23.5 N, warm 1.1 N (the source's best grasp 0.99 N)
    assert max(warm) < 0.1 * min(cold)
    with Store(warm_path, readonly=True) as db:
        record = campaign.summary(db, cid)["objects"]["spool"]["fingers"]["thumb"]["warm_start"]
    assert record["used"] is True and record["force_n"] == [10.0, 10.0]
    predicted = record["predicted_first_error_n"]
    assert predicted["warm"] < 0.3 * predicted["cold"]


def test_a_feedforward_the_model_says_is_worse_than_zero_is_not_used(source, tmp_path):
    with Store(source, readonly=True) as db:
        (entry,) = library.entries(db)
    harmful = entry.model_copy(update={"feedforward": [-3 * x for x in entry.feedforward]})
    path = tmp_path / "harmful.sqlite"
    cid = start(path, warm_start=WarmStart(entries=[harmful]))
    assert first_grasps(path, cid) == first_grasps(source, 1)  # the cold start, seed for seed
    with Store(path, readonly=True) as db:
        thumb = campaign.summary(db, cid)["objects"]["spool"]["fingers"]["thumb"]
    assert thumb["warm_start"]["used"] is False
    assert any(w.startswith("cold start: not used: this design's model predicts") for w in
               thumb["warnings"])  # fmt: skip


def test_a_warm_started_campaign_resumes_to_the_uninterrupted_store(source, tmp_path):
    from test_parallel import store_rows

    with Store(source, readonly=True) as db:
        ws = library.warm_start(db, make_config(FIELDS), 1)
    whole, cut = tmp_path / "whole.sqlite", tmp_path / "cut.sqlite"
    start(whole, warm_start=ws)

    def stop_after_three(obj: str, run: int, iteration: int, done: int, total: int) -> None:
        if done == 3:
            raise KeyboardInterrupt

    with Store(cut) as db, pytest.raises(KeyboardInterrupt):
        campaign.start(make_config(FIELDS | {"warm_start": ws}), db, stop_after_three)
    with Store(cut) as db:
        assert db.campaign(1).status == "interrupted"
        campaign.resume(db, 1)
    assert store_rows(cut) == store_rows(whole)


def test_a_new_object_starts_from_the_object_whose_model_is_nearest(source, tmp_path):
    other = tmp_path / "other.sqlite"
    start(other, objects=["ball"])
    with Store(source, readonly=True) as a, Store(other, readonly=True) as b:
        both = WarmStart(entries=library.entries(a) + library.entries(b))
        dowel = make_tf(*_model(b, 1, "ball"))
        spool = make_tf(*_model(a, 1, "spool"))
    path = tmp_path / "dowel.sqlite"
    cid = start(path, objects=["dowel"], warm_start=both)
    with Store(path, readonly=True) as db:
        m = db.model(cid, "dowel", "thumb")
        record = campaign.summary(db, cid)["objects"]["dowel"]["fingers"]["thumb"]["warm_start"]
    mine = make_tf(m.num, m.den, m.dt)
    distances = {
        "ball": carryover.plant_distance(dowel, mine),
        "spool": carryover.plant_distance(spool, mine),
    }
    assert record["object"] == min(distances, key=distances.__getitem__)
    assert record["plant_distance"] == pytest.approx(distances[record["object"]], rel=1e-12)


def _model(db: Store, cid: int, obj: str) -> tuple[np.ndarray, np.ndarray, float]:
    m = db.model(cid, obj, "thumb")
    assert m is not None
    return m.num, m.den, m.dt


def test_carrying_through_the_model_loop_is_what_the_law_learns_at_the_new_force(
    paper_plant,
):
    """On the model itself, a feedforward learned at 10 N and carried to 6 N through the
    loop equals the one learned at 6 N (the law is linear), and its first grasp beats the
    copied one; scaling is exact where the learned part scales (a zero-start reference)."""
    T = youla.target_from_poles([-3.0, -3.0], 0.0568, 1)
    d = youla.design(paper_plant, T)
    law = ilc.LearningLaw(d.L, ilc.lowpass(1.5, 2, 0.0568), gain=0.5)
    r10, r6 = (force_reference(f, 90, 0.0568, 0.5, 0.2) for f in (10.0, 6.0))
    learned = carryover.model_feedforward(law, d.T, r10)
    carried = carryover.through_model(law, d.T, learned, r10, r6)
    np.testing.assert_allclose(carried, carryover.model_feedforward(law, d.T, r6), atol=1e-9)
    at_6 = carryover.predicted_error_n(d.T, r6, carried)
    assert at_6 < 0.5 * carryover.predicted_error_n(d.T, r6, learned)
    # 4.6 N against 16.4 N from zero: what this law (γ 0.5, D at 1.5 Hz) reaches on the model
    assert at_6 < 0.35 * carryover.predicted_error_n(d.T, r6, np.zeros(90))
    z10, z6 = (force_reference(f, 90, 0.0568, 0.5, 0.0) for f in (10.0, 6.0))
    np.testing.assert_allclose(
        carryover.scaled(carryover.model_feedforward(law, d.T, z10), z10, z6),
        carryover.model_feedforward(law, d.T, z6),
        atol=1e-9,
    )
    assert np.array_equal(carryover.scaled(learned, r10, r10), learned)


def test_the_carry_to_another_force_is_the_configured_rule(source, tmp_path):
    with Store(source, readonly=True) as db:
        ws = library.warm_start(db, make_config(FIELDS), 1)
    first = {}
    for carry in ("scaled", "through-model"):
        path = tmp_path / f"{carry}.sqlite"
        cid = start(path, warm_start=ws, warm_carry=carry, reference_n=13.0, runs=1,
                    iterations=0)  # fmt: skip
        with Store(path, readonly=True) as db:
            thumb = campaign.summary(db, cid)["objects"]["spool"]["fingers"]["thumb"]
            first[carry] = db.iterations(cid)[("spool", "thumb")][0][0].feedforward
        assert thumb["warm_start"]["carry"] == carry and thumb["warm_start"]["force_n"] == [
            10.0,
            13.0,
        ]
    np.testing.assert_allclose(first["scaled"], np.array(ws.entries[0].feedforward) * 12.8 / 9.8)
    assert not np.allclose(first["through-model"], first["scaled"])
    with pytest.raises(ConfigError, match="warm_carry says how a warm start"):
        make_config(FIELDS | {"warm_carry": "through-model"})


def test_a_warm_start_from_another_hand_or_trial_length_is_refused(source):
    with Store(source, readonly=True) as db:
        for changes, found in (
            ({"backend": "mujoco"}, "no learned feedforward for the mujoco backend"),
            ({"samples": 60}, "60 samples"),
            ({"fingers": ["index"]}, "fingers ['index']"),
        ):
            with pytest.raises(
                ConfigError, match="warm-start from a campaign on the same hand"
            ) as e:
                library.warm_start(db, make_config(FIELDS | changes), 1)
            assert found in str(e.value)


def test_the_command_line_lists_shows_exports_and_warm_starts(source, tmp_path):
    listed = runner.invoke(app, ["library", "list", "--store", str(source), "--json"])
    assert listed.exit_code == 0, listed.output
    (row,) = json.loads(listed.output)
    assert (row["entry"], row["object"], row["force_n"], row["samples"]) == (0, "spool", 10.0, 90)
    shown = runner.invoke(app, ["library", "show", "0", "--store", str(source)])
    assert json.loads(shown.output)["error_norm"] == row["error_norm_n"]
    bad = runner.invoke(app, ["library", "show", "1", "--store", str(source)])
    assert bad.exit_code == 2 and "expected an entry of 0..0" in bad.output
    out = tmp_path / "lib.json"
    assert (
        runner.invoke(app, ["library", "export", str(out), "--store", str(source)]).exit_code == 0
    )
    assert json.loads(out.read_text())[0]["feedforward"] == json.loads(shown.output)["feedforward"]
    again = runner.invoke(app, ["library", "export", str(out), "--store", str(source)])
    assert again.exit_code == 2 and "exists" in again.output  # never replaced
    store = tmp_path / "new.sqlite"
    common = ["run", "--backend", "lti", "--object", "spool", "--runs", "1", "--iterations", "1"]
    warm = [*common, "--store", str(store), "--warm-start", "library", "--warm-store", str(source)]
    done = runner.invoke(app, [*warm, "--json"])
    assert done.exit_code == 0, done.output
    thumb = json.loads(done.stdout)["objects"]["spool"]["fingers"]["thumb"]
    assert thumb["warm_start"]["used"] is True
    told = " ".join(done.stderr.split())
    assert f"spool, thumb: warm start from spool at 10 N ({thumb['warm_start']['source']})" in told
    for extra, message in (
        (["--warm-start", "first"], "takes a campaign ID or 'library'"),
        (["--warm-store", str(source)], "give --warm-start too"),
        (["--warm-start", "1"], "which is no store file"),
    ):
        refused = runner.invoke(app, [*common, "--store", str(tmp_path / "x.sqlite"), *extra])
        assert refused.exit_code == 2 and message in refused.output, refused.output
    assert not (tmp_path / "x.sqlite").exists()
    resumed = runner.invoke(
        app, ["run", "--resume", "1", "--store", str(store), "--warm-start", "1"]
    )
    assert resumed.exit_code == 2 and "--resume continues a campaign" in resumed.output


def test_compare_and_the_report_show_a_warm_start_by_its_source(source, tmp_path):
    with Store(source, readonly=True) as db:
        ws = library.warm_start(db, make_config(FIELDS), 1)
    warm = tmp_path / "warm.sqlite"
    start(warm, warm_start=ws, runs=1, iterations=1)
    shown = f"spool, thumb: {ws.entries[0].source}"
    compared = runner.invoke(app, ["compare", "1", f"{warm}:1", "--store", str(source), "--json"])
    assert compared.exit_code == 0, compared.output
    differing = json.loads(compared.output)["differing_settings"]
    assert differing == {"warm_start": [None, shown], "runs": [2, 1], "iterations": [3, 1]}
    out = tmp_path / "report"
    reported = runner.invoke(app, ["report", "1", "--store", str(warm), "--out", str(out)])
    assert reported.exit_code == 0, reported.output
    page = (out / "index.html").read_text()
    assert shown in page and "feedforward" not in page.split('id="config"')[1]
    assert 'id="library"' in page
