"""Learning campaigns end to end: CLI summary, crash and resume, guards, bad stores."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from typer.testing import CliRunner

from graspilc import campaign
from graspilc.cli import app
from graspilc.config import load_config, make_config
from graspilc.errors import ConfigError
from graspilc.hands.base import Fault, Reading
from graspilc.store import Store

runner = CliRunner()
SMALL = ["--object", "spool", "--runs", "2", "--iterations", "3"]


def run_cli(*args: str) -> dict:
    result = runner.invoke(app, ["run", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def norms_from_store(path: Path, cid: int) -> dict[str, list[list[float]]]:
    """Per object, per iteration: error norms recomputed from the stored error arrays."""
    with Store(path, create=False) as db:
        out: dict[str, list[list[float]]] = {}
        for (obj, _finger), runs in db.iterations(cid).items():
            table: dict[int, list[float]] = {}
            for its in runs.values():
                for j, it in its.items():
                    if it.status == "ok":
                        table.setdefault(j, []).append(float(np.linalg.norm(it.error)))
            out[obj] = [table[j] for j in sorted(table)]
    return out


@pytest.mark.parametrize("backend", ["lti", "mujoco"])
def test_small_campaign_summary_is_reproduced_by_the_stored_arrays(tmp_path, backend):
    store = tmp_path / "s.sqlite"
    out = run_cli("--backend", backend, *SMALL, "--store", str(store))
    stored = norms_from_store(store, out["campaign"])
    its = out["objects"]["spool"]["iterations"]
    assert [it["index"] for it in its] == [0, 1, 2, 3]
    for it, norms in zip(its, stored["spool"], strict=True):
        assert it["error_norm_mean"] == float(np.mean(norms))
        assert it["error_norm_min"] == float(np.min(norms))
        assert it["error_norm_max"] == float(np.max(norms))
    # Learning works on both backends: iteration 2 is well below feedback alone.
    assert its[2]["error_norm_mean"] < 0.5 * its[0]["error_norm_mean"]


def test_runs_are_independent_and_repeatable(tmp_path):
    a = run_cli("--backend", "lti", *SMALL, "--store", str(tmp_path / "a.sqlite"))
    b = run_cli("--backend", "lti", *SMALL, "--store", str(tmp_path / "b.sqlite"))
    c = run_cli("--backend", "lti", *SMALL, "--seed", "7", "--store", str(tmp_path / "c.sqlite"))
    assert a["objects"] == b["objects"]
    first = a["objects"]["spool"]["iterations"][0]
    assert first["error_norm_min"] < first["error_norm_max"]  # noise differs between runs
    assert c["objects"] != a["objects"]


def stored_arrays(path: Path, cid: int) -> dict:
    with Store(path, create=False) as db:
        grouped = db.iterations(cid)
        models = {k: db.model(cid, *k) for k in grouped}
    arrays = {}
    for key, runs in grouped.items():
        for run, its in runs.items():
            for j, it in its.items():
                arrays[(*key, run, j)] = (it.status, it.force, it.servo, it.feedforward, it.error)
    return {"arrays": arrays, "models": {k: (m.num, m.den) for k, m in models.items() if m}}


def _parents() -> dict[int, int]:
    """Every live (not zombie) process and its parent (Linux /proc)."""
    found = {}
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            state, ppid = (entry / "stat").read_text().rsplit(")", 1)[1].split()[:2]
        except (OSError, ValueError):
            continue
        if state != "Z":
            found[int(entry.name)] = int(ppid)
    return found


def descendants(pid: int) -> set[int]:
    """Live processes started by ``pid``, directly or through others (a forkserver)."""
    parents, found, todo = _parents(), set(), [pid]
    while todo:
        children = [c for c, p in parents.items() if p == todo[-1]]
        todo.pop()
        found.update(children)
        todo += children
    return found


def test_sigkill_mid_campaign_then_resume_equals_uninterrupted_run(tmp_path):
    args = ["--object", "spool", "--runs", "3", "--iterations", "3", "--seed", "3"]
    whole = tmp_path / "whole.sqlite"
    cut = tmp_path / "cut.sqlite"
    ref = run_cli(*args, "--store", str(whole))
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "graspilc", "run", *args, "--workers", "2", "--store", str(cut)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # kill once some, not all, grasps are stored
            if cut.exists():
                try:
                    with Store(cut, create=False) as db:
                        if len(db.done(1)) >= 5:
                            break
                except Exception:  # the child may be creating the file right now
                    pass
            if proc.poll() is not None:
                pytest.fail("the campaign finished before it could be killed; make it longer")
            time.sleep(0.02)
        workers = descendants(proc.pid)
        assert len(workers) >= 2  # two workers (and, on Linux, their forkserver)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        # they leave with the campaign, instead of waiting forever for tasks
        deadline = time.monotonic() + 10
        while workers & set(_parents()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert workers & set(_parents()) == set()
    finally:
        if proc.poll() is None:
            proc.kill()
    with Store(cut, create=False) as db:
        partial = len(db.done(1))
        assert db.campaign(1).status == "running"  # killed: nobody could mark it
    assert 5 <= partial < 12
    resumed = run_cli("--resume", "1", "--store", str(cut))
    assert resumed["objects"] == ref["objects"]
    a, b = stored_arrays(whole, ref["campaign"]), stored_arrays(cut, 1)
    assert a["arrays"].keys() == b["arrays"].keys()  # nothing missing, nothing duplicated
    assert len(a["arrays"]) == 3 * 4
    for key in a["arrays"]:
        for x, y in zip(a["arrays"][key], b["arrays"][key], strict=True):
            assert_array_equal(x, y)
    with Store(cut, create=False) as db:
        assert db.campaign(1).status == "finished"


def test_foreign_or_corrupted_store_is_refused_and_left_unchanged(tmp_path):
    for name, content in [
        ("notes.txt", b"grasp notes\n" * 50),
        ("broken.sqlite", b"SQLite format 3\x00" + b"\xff" * 2000),
    ]:
        path = tmp_path / name
        path.write_bytes(content)
        before = path.stat().st_mtime_ns
        result = runner.invoke(app, ["run", "--backend", "lti", *SMALL, "--store", str(path)])
        assert result.exit_code == 2
        assert "store" in result.stderr.lower()
        assert path.read_bytes() == content
        assert path.stat().st_mtime_ns == before


def test_config_file_fields_mirror_options_and_bad_fields_are_named(tmp_path):
    good = tmp_path / "c.toml"
    good.write_text('backend = "lti"\nobjects = ["spool"]\nruns = 1\niterations = 1\n')
    cfg = load_config(good, {"runs": 2})
    assert (cfg.backend, cfg.objects, cfg.runs, cfg.iterations) == ("lti", ["spool"], 2, 1)
    bad = tmp_path / "bad.toml"
    bad.write_text('runs = 0\nfinger = ["thumb"]\nlaw = "magic"\n')
    with pytest.raises(ConfigError) as info:
        load_config(bad)
    text = str(info.value)
    assert "runs:" in text and "greater than or equal to 1" in text
    assert "finger:" in text and "Extra inputs are not permitted" in text
    assert "law:" in text and "'magic'" in text
    with pytest.raises(ConfigError, match=r"fingers: .*unknown finger\(s\) \['pinky'\]"):
        make_config({"fingers": ["pinky"]})
    result = runner.invoke(app, ["run", "--config", str(bad)])
    assert result.exit_code == 2 and "runs:" in result.stderr


def test_convergence_criterion_stops_runs_and_records_why(tmp_path):
    cfg = make_config(
        {"backend": "lti", "objects": ["spool"], "runs": 2, "iterations": 8, "converge_tol": 0.2}
    )
    with Store(tmp_path / "s.sqlite") as db:
        cid = campaign.start(cfg, db)
        runs = db.runs(cid)
    assert all(
        r.stop_reason and r.stop_reason.startswith("converged: error norm improved") for r in runs
    )
    assert all(r.iterations < 9 for r in runs)


def test_a_gain_that_learns_too_hard_is_held_by_the_limits_and_warned(tmp_path):
    # γ = 2.6 on a near-exact model: 1 - γ L T = -1.6, the unconstrained error grows until
    # the force reflex spoils every grasp. Projected onto the hand's limits, no grasp trips
    # the reflex and the error stays bounded (nothing winds up), and the summary says it
    # ends above iteration 0 (without the divergence guard, which would stop it: below).
    cfg = make_config(TOO_HARD | {"divergence_growth": None})
    with Store(tmp_path / "s.sqlite") as db:
        cid = campaign.start(cfg, db)
        out = campaign.summary(db, cid)
        reference = db.iterations(cid)["spool", "thumb"][0][0].reference
    its = out["objects"]["spool"]["iterations"]
    assert all(it["runs"] == 1 and it["failed"] == 0 for it in its)
    means = [it["error_norm_mean"] for it in its]
    # Unconstrained, the error would grow 1.6x per grasp (43x over 8 grasps); held by the
    # limits it overshoots once, then recovers (nothing wound up) and stops growing, below
    # the error of no force at all.
    assert means[-1] < min(0.5 * max(means), np.linalg.norm(reference))
    assert means[-1] <= 1.05 * means[-3]
    warnings = out["objects"]["spool"]["fingers"]["thumb"]["warnings"]
    assert any("the error ends above iteration 0" in w for w in warnings)


TOO_HARD = {
    "backend": "lti",
    "objects": ["spool"],
    "runs": 1,
    "iterations": 8,
    "gain": 2.6,
    "cutoff_hz": None,
    "reference_n": 4.0,
    "inverse": "exact",
}


def test_the_guard_stops_learning_that_stays_worse_than_none(tmp_path):
    # The same γ = 2.6 with the default guard: two grasps above iteration 0's error stop
    # the run, which keeps iteration 0's feedforward (zero) as its best.
    with Store(tmp_path / "s.sqlite") as db:
        cid = campaign.start(make_config(TOO_HARD), db)
        (run,) = db.runs(cid)
        its = db.iterations(cid)["spool", "thumb"][0]
        state = db.run_state(cid, "spool", "thumb", 0)
    norms = [float(np.linalg.norm(its[j].error)) for j in sorted(its)]
    assert len(norms) == 3 and min(norms[1:]) > norms[0]
    assert run.stop_reason is not None
    assert "stayed above iteration 0's" in run.stop_reason
    assert "keeping the feedforward of iteration 0" in run.stop_reason
    assert state is not None and state.guard["best_iteration"] == 0


class FaultOnce:
    """A model-based hand that reports a fault (a lost frame unless told) during one
    chosen grasp (or, with ``every_later``, during it and every later one)."""

    def __init__(self, hand, bad_trial: int, every_later: bool = False, fault=Fault.LOST_FRAMES):
        self.hand, self.bad_trial, self.trials = hand, bad_trial, 0
        self.every_later, self.fault = every_later, fault

    def __getattr__(self, name):
        return getattr(self.hand, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.hand.close()

    def reset(self, seed=None):
        self.trials += 1
        return self.hand.reset(seed)

    def step(self, servo_deg) -> Reading:
        r = self.hand.step(servo_deg)
        if self.trials == self.bad_trial or (self.every_later and self.trials > self.bad_trial):
            return Reading(r.time_s, r.force_n, r.servo_deg, r.faults | self.fault, r.sequence)
        return r


def test_a_damaged_grasp_is_stored_as_failed_and_never_learned_from(tmp_path):
    cfg = make_config({"backend": "lti", "objects": ["spool"], "runs": 1, "iterations": 3})
    # The identification experiment (two grasps) resets the hand four times; trial 6 is
    # learning iteration 1.
    factory = lambda c, o: FaultOnce(campaign.make_hand(c, o), bad_trial=6)  # noqa: E731
    with Store(tmp_path / "s.sqlite") as db:
        cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
        campaign.execute(db, cid, cfg, hand_factory=factory)
        its = db.iterations(cid)[("spool", "thumb")][0]
    assert [its[j].status for j in range(4)] == ["ok", "failed", "ok", "ok"]
    assert "LOST_FRAMES" in its[1].note
    # Iteration 2 reuses the feedforward iteration 1 had, learned from iteration 0 only: a
    # lost frame is the link's doing, so the step is not shortened.
    assert_array_equal(its[2].feedforward, its[1].feedforward)
    assert np.any(its[1].feedforward != 0)
    with Store(tmp_path / "s.sqlite", create=False) as db:
        state = db.run_state(cid, "spool", "thumb", 0)
    assert state is not None and state.guard["step_scale"] == 1.0


def test_a_grasp_that_trips_the_reflex_is_followed_by_a_shorter_step(tmp_path):
    # γ = 3 unconstrained overshoots into the force reflex at iteration 1; iteration 2
    # goes half as far from iteration 0's feedforward (γ 1.5 in effect) and holds, and
    # learning goes on from there at that step.
    cfg = make_config(
        {
            "backend": "lti",
            "objects": ["spool"],
            "runs": 1,
            "iterations": 4,
            "gain": 3.0,
            "cutoff_hz": None,
            "inverse": "exact",
            "constrained": False,
        }
    )
    with Store(tmp_path / "s.sqlite") as db:
        cid = campaign.start(cfg, db)
        its = db.iterations(cid)[("spool", "thumb")][0]
    assert [its[j].status for j in range(5)] == ["ok", "failed", "ok", "ok", "ok"]
    assert its[1].note == "faults: FORCE_LIMIT"
    assert_allclose(its[2].feedforward, 0.5 * its[1].feedforward, rtol=0, atol=1e-12)
    norms = [float(np.linalg.norm(its[j].error)) for j in (0, 2, 3, 4)]
    assert norms[-1] < 0.5 * norms[0]


def _always_failing(c, o):
    # the identification's four resets, then iteration 0 ok and every later grasp stopped
    # by the reflex
    return FaultOnce(
        campaign.make_hand(c, o), bad_trial=6, every_later=True, fault=Fault.FORCE_LIMIT
    )


FAILING = {"backend": "lti", "objects": ["spool"], "runs": 1}


def test_a_run_stops_after_three_failed_grasps_in_a_row(tmp_path):
    # each failed grasp halves the next step from iteration 0's feedforward: 1, 1/2, 1/4
    cfg = make_config(FAILING | {"iterations": 8})
    with Store(tmp_path / "s.sqlite") as db:
        cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
        campaign.execute(db, cid, cfg, hand_factory=_always_failing)
        (run,) = db.runs(cid)
        its = list(db.iterations(cid)[("spool", "thumb")][0].values())
    assert [it.status for it in its] == ["ok", "failed", "failed", "failed"]
    assert all(it.note == "faults: FORCE_LIMIT" for it in its[1:])
    for k in (2, 3):
        assert_allclose(its[k].feedforward, 0.5 ** (k - 1) * its[1].feedforward, atol=1e-12)
    assert run.stop_reason is not None
    assert run.stop_reason.startswith("aborted: 3 grasps in a row failed")


def test_resume_after_three_failed_grasps_ends_as_the_uninterrupted_run(tmp_path):
    # Learn to iteration 3 (three failed grasps, the last one at K: no stop yet), then on
    # to 8: the resumed run must stop where a campaign planned to 8 stopped, with the same
    # shortened steps.
    with Store(tmp_path / "a.sqlite") as db:
        cfg = make_config(FAILING | {"iterations": 3})
        cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
        campaign.execute(db, cid, cfg, hand_factory=_always_failing)
        assert db.runs(cid)[0].stop_reason is None
        campaign.resume(
            db,
            cid,
            iterations=8,
            hand_factory=lambda c, o: FaultOnce(
                campaign.make_hand(c, o), bad_trial=0, every_later=True, fault=Fault.FORCE_LIMIT
            ),
        )
        (resumed,) = db.runs(cid)
        n_resumed = len(db.done(cid))
        a = [it.feedforward for it in db.iterations(cid)[("spool", "thumb")][0].values()]
    with Store(tmp_path / "b.sqlite") as db:
        cfg = make_config(FAILING | {"iterations": 8})
        cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
        campaign.execute(db, cid, cfg, hand_factory=_always_failing)
        (whole,) = db.runs(cid)
        n_whole = len(db.done(cid))
        b = [it.feedforward for it in db.iterations(cid)[("spool", "thumb")][0].values()]
    assert resumed.stop_reason == whole.stop_reason
    assert resumed.stop_reason is not None and resumed.stop_reason.startswith("aborted")
    assert n_resumed == n_whole == 4
    for x, y in zip(a, b, strict=True):
        assert_array_equal(x, y)


def test_a_resume_after_a_reflex_trip_takes_the_stored_shorter_step(tmp_path):
    # the reflex at iteration 1 only; stopped there and resumed to 4, the run takes the
    # half step stored with grasp 1's guard, as the uninterrupted run does
    def tripping(c, o):
        return FaultOnce(campaign.make_hand(c, o), bad_trial=6, fault=Fault.FORCE_LIMIT)

    fields = {"backend": "lti", "objects": ["spool"], "runs": 1}
    stores = {}
    for name, first in (("split", 1), ("whole", 4)):
        with Store(tmp_path / f"{name}.sqlite") as db:
            cfg = make_config(fields | {"iterations": first})
            cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
            campaign.execute(db, cid, cfg, hand_factory=tripping)
            if first < 4:
                campaign.resume(db, cid, iterations=4, hand_factory=tripping)
            stores[name] = db.iterations(cid)[("spool", "thumb")][0]
    split, whole = stores["split"], stores["whole"]
    assert [whole[j].status for j in range(5)] == ["ok", "failed", "ok", "ok", "ok"]
    assert_allclose(whole[2].feedforward, 0.5 * whole[1].feedforward, rtol=0, atol=1e-12)
    for j in range(5):
        assert split[j].status == whole[j].status
        assert_array_equal(split[j].feedforward, whole[j].feedforward)


def test_learning_continues_another_day_from_the_stored_memory(tmp_path):
    # Learn 0..2, stop, learn on to 0..4 later: the same grasps as 0..4 in one go.
    short, whole = tmp_path / "short.sqlite", tmp_path / "whole.sqlite"
    first = run_cli(
        "--backend",
        "lti",
        "--object",
        "spool",
        "--runs",
        "2",
        "--iterations",
        "2",
        "--store",
        str(short),
    )
    assert [it["index"] for it in first["objects"]["spool"]["iterations"]] == [0, 1, 2]
    later = run_cli("--resume", "1", "--iterations", "4", "--store", str(short))
    ref = run_cli(
        "--backend",
        "lti",
        "--object",
        "spool",
        "--runs",
        "2",
        "--iterations",
        "4",
        "--store",
        str(whole),
    )
    assert later["objects"] == ref["objects"]
    a, b = stored_arrays(short, 1), stored_arrays(whole, 1)
    assert a["arrays"].keys() == b["arrays"].keys()
    for key in a["arrays"]:
        for x, y in zip(a["arrays"][key], b["arrays"][key], strict=True):
            assert_array_equal(x, y)
    result = runner.invoke(
        app, ["run", "--resume", "1", "--iterations", "3", "--store", str(short)]
    )
    assert result.exit_code == 2 and "give a larger last iteration" in result.stderr


def test_json_is_strict_when_every_run_of_an_iteration_failed(tmp_path):
    result = runner.invoke(
        app,
        [
            "run",
            "--backend",
            "lti",
            "--object",
            "spool",
            "--runs",
            "1",
            "--iterations",
            "2",
            "--gain",
            "3",
            "--no-filter",
            "--inverse",
            "exact",
            "--no-constraints",
            "--store",
            str(tmp_path / "s.sqlite"),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output

    def refuse(name):
        raise AssertionError(f"{name} in --json output")

    out = json.loads(result.stdout, parse_constant=refuse)
    its = out["objects"]["spool"]["iterations"]
    # γ = 3 trips the reflex at iteration 1; iteration 2's half step holds
    assert [it["runs"] for it in its] == [1, 0, 1]
    assert its[1]["error_norm_mean"] is None and its[0]["error_norm_mean"] > 0
