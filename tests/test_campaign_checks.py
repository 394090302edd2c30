"""Campaign checks: refusals write nothing, numbers depend only on what was asked."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

from graspilc import campaign
from graspilc.cli import app
from graspilc.cli.campaigns import percent_change
from graspilc.config import load_config, make_config
from graspilc.errors import ConfigError
from graspilc.hands.base import FINGERS, Reading
from graspilc.store import Store

runner = CliRunner()
LTI = ["--backend", "lti", "--runs", "1", "--iterations", "1"]


def files(folder: Path) -> dict[str, tuple[int, bytes]]:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.iterdir()}


def refused(args: list[str], *expected: str) -> str:
    """Run the command; it must exit 2 with every expected phrase on stderr, no traceback."""
    result = runner.invoke(app, args)
    assert result.exit_code == 2, (result.output, result.exception)
    assert "Traceback" not in result.output
    assert "grasps" not in result.stderr  # no progress bar before a refusal
    for phrase in expected:
        assert phrase in result.stderr, result.stderr
    return result.stderr


BAD_RUNS = [
    (["--object", "cup"], "expected an object among ['ball', 'dowel', 'spool'], found 'cup'"),
    (["--object", "spool", "--cutoff-hz", "20"], "Nyquist"),
    (["--backend", "serial"], "--port PORT, found none"),
    (["--runs", "0"], "runs: Input should be greater than or equal to 1"),
    (["--runs", "1000000000"], "runs: Input should be less than or equal to 1000"),
    (["--port", "/dev/ttyACM0"], "is for the serial backend"),
    (["--object", "spool,spool"], "each object once"),
    (["--fingers", "thumb", "--fingers", "thumb"], "each finger once"),
    (["--seed", "99999999999999999999999"], "seed: Input should be less than or equal to"),
    (["--gain", "1e300"], "gain: Input should be less than or equal to 10"),
    (["--gain", "0.5", "--law", "none"], "norm-optimal and none have no gain"),
    (["--cutoff-hz", "nan"], "Input should be a finite number (found nan)"),
    (["--no-filter", "--cutoff-hz", "1"], "--cutoff-hz or --no-filter, not both"),
    (["--resume", "3"], "no store at graspilc.sqlite"),
]


@pytest.mark.parametrize(("args", "message"), BAD_RUNS)
def test_a_refused_run_creates_no_store(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    refused(["run", *args], message)
    assert list(tmp_path.iterdir()) == []


def test_a_refused_run_leaves_an_existing_store_unchanged(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(app, ["run", *LTI, "--object", "spool", "--json"])
    assert out.exit_code == 0, out.output
    before = files(tmp_path)
    assert set(before) == {"graspilc.sqlite"}  # no -wal or -shm left beside it
    for args, message in BAD_RUNS[:-1]:
        refused(["run", *args], message)
    refused(["run", "--resume", "7"], "no campaign 7", "stored campaigns are [1]")
    refused(["run", "--resume", "1", "--iterations", "0"], "give a larger last iteration")
    refused(["run", "--resume", "1", "--port", "/dev/ttyACM1"], "has no port")
    assert files(tmp_path) == before
    with Store("graspilc.sqlite", create=False) as db:
        assert [c.status for c in db.campaigns()] == ["finished"]


def test_mujoco_pads_are_checked_for_every_object_before_the_first_grasp(tmp_path):
    store = tmp_path / "s.sqlite"
    refused(
        ["run", "--fingers", "thumb,little", "--store", str(store)],
        "the pad of little does not touch the dowel",
    )
    assert not store.exists()


def test_config_types_are_strict_and_counts_bounded(tmp_path):
    cases = {
        "runs = true": "runs: Input should be a valid integer",
        'runs = "2"': "runs: Input should be a valid integer",
        'objects = ["spool", "spool"]': "each object once",
        "gain = 1e300": "gain: Input should be less than or equal to 10",
        "runs = 1000000000": "less than or equal to 1000",
        "samples = 200000": "samples: Input should be less than or equal to 2000",
        "delay = 100000": "delay: Input should be less than or equal to 20",
        "poles = [nan]": "poles.0: Input should be a finite number",
        'law = "p-type"\ngain = 20.0': "ptype_gain: Input should be less than or equal to 10",
        'law = "p-type"\nptype_gain = 0.2\ngain = 2.0': "the p-type law's gain is ptype_gain",
        "ptype_gain = 0.2": "ptype_gain is the p-type law's gain",
    }
    for text, message in cases.items():
        path = tmp_path / "c.toml"
        path.write_text(text + "\n")
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
            load_config(path)
    path.write_bytes(b'backend = "lti"\n# caf\xe9\n')
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_config(path)
    assert make_config({"gain": 2, "samples": 100}).gain == 2.0  # an integer is a number
    path.write_text('law = "p-type"\ngain = 0.3\n')  # as --gain: the chosen law's gain
    p_type = load_config(path)
    assert (p_type.ptype_gain, p_type.gain) == (0.3, 1.0)


def test_gain_is_the_gain_of_the_chosen_law_and_lists_accept_both_forms(tmp_path):
    store = tmp_path / "s.sqlite"
    args = ["run", *LTI, "--object", "spool", "--store", str(store), "--json"]
    result = runner.invoke(app, [*args, "--law", "p-type", "--gain", "0.3"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(
        app, [*args, "--fingers", "thumb,index", "--fingers", "middle", "--gain", "0.8"]
    )
    assert result.exit_code == 0, result.output
    with Store(store, create=False) as db:
        first, second = db.campaign(1).config, db.campaign(2).config
    assert (first["law"], first["ptype_gain"], first["gain"]) == ("p-type", 0.3, 1.0)
    assert second["fingers"] == ["thumb", "index", "middle"] and second["gain"] == 0.8


def lti_arrays(path: Path, cid: int, obj: str) -> dict:
    with Store(path, create=False) as db:
        model = db.model(cid, obj, "thumb")
        runs = db.iterations(cid)[(obj, "thumb")]
    assert model is not None
    out = {"model": (model.num, model.den, model.u, model.y)}
    for run, its in runs.items():
        for j, it in its.items():
            out[(run, j)] = (it.time_s, it.force, it.servo, it.feedforward, it.error)
    return out


def test_an_objects_numbers_do_not_depend_on_the_other_objects(tmp_path):
    stores = {}
    for name, objects in {"alone": "ball", "second": "spool,ball", "first": "ball,dowel"}.items():
        stores[name] = tmp_path / f"{name}.sqlite"
        result = runner.invoke(
            app,
            ["run", "--backend", "lti", "--object", objects, "--runs", "2", "--iterations", "2"]
            + ["--store", str(stores[name]), "--json"],
        )
        assert result.exit_code == 0, result.output
    alone = lti_arrays(stores["alone"], 1, "ball")
    for name in ("second", "first"):
        other = lti_arrays(stores[name], 1, "ball")
        assert other.keys() == alone.keys()
        for key in alone:
            for x, y in zip(alone[key], other[key], strict=True):
                assert_array_equal(x, y)


def test_a_resumed_lti_campaign_stores_the_same_times(tmp_path):
    a, b = tmp_path / "a.sqlite", tmp_path / "b.sqlite"
    fields = {"backend": "lti", "objects": ["spool"], "runs": 2, "iterations": 3}
    with Store(a) as db:
        campaign.start(make_config(fields), db)
    with Store(b) as db:
        campaign.start(make_config(fields | {"iterations": 1}), db)
        campaign.resume(db, 1, iterations=3)
    whole, resumed = lti_arrays(a, 1, "spool"), lti_arrays(b, 1, "spool")
    for key in whole:
        for x, y in zip(whole[key], resumed[key], strict=True):
            assert_array_equal(x, y)


class DeadFinger:
    """A model-based hand whose index finger reads a force that ignores its servo."""

    def __init__(self, hand, finger: int = 1):
        self.hand, self.finger = hand, finger

    def __getattr__(self, name):
        return getattr(self.hand, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.hand.close()

    def _dead(self, r: Reading) -> Reading:
        force = r.force_n.copy()
        force[self.finger] = 3.0 + 0.05 * np.sin(r.sequence)
        return dataclasses.replace(r, force_n=force)

    def reset(self, seed=None):
        return self._dead(self.hand.reset(seed))

    def step(self, servo_deg):
        return self._dead(self.hand.step(servo_deg))


def test_a_finger_refused_on_a_later_object_leaves_the_campaign_going(tmp_path):
    cfg = make_config(
        {
            "backend": "lti",
            "objects": ["spool", "ball"],
            "fingers": ["thumb", "index"],
            "runs": 2,
            "iterations": 2,
            "reference_n": 8.0,
        }
    )

    def factory(c, obj):
        hand = campaign.make_hand(c, obj)
        return DeadFinger(hand) if obj == "ball" else hand

    path = tmp_path / "s.sqlite"
    with Store(path) as db:
        cid = campaign.start(cfg, db, hand_factory=factory)
        out = campaign.summary(db, cid)
        runs = {(r.object, r.finger, r.run): r for r in db.runs(cid)}
        assert db.design(cid, "ball", "index") is None
    assert out["status"] == "finished"
    assert set(out["objects"]["spool"]["fingers"]) == {"thumb", "index"}
    assert set(out["objects"]["ball"]["fingers"]) == {"thumb"}
    why = out["objects"]["ball"]["refused"]["index"]
    # every experiment was tried before the refusal, and each attempt says what was wrong
    assert "identification experiments give no model a design can use" in why
    assert "attempt 1:" in why and "attempt 3:" in why
    assert out["objects"]["spool"]["refused"] == {}
    assert [runs[("ball", "index", r)].iterations for r in (0, 1)] == [0, 0]
    assert runs[("ball", "index", 1)].stop_reason == "refused: " + why
    assert runs[("ball", "thumb", 1)].iterations == 3
    # A resume identifies the refused finger again (new experiments, new seeds); still
    # dead, it is refused again, and no learning grasp is added.
    with Store(path) as db:
        before = len(db.done(cid))
        campaign.resume(db, cid, hand_factory=factory)
        assert len(db.done(cid)) == before
        again = campaign.summary(db, cid)["objects"]["ball"]["refused"]["index"]
        assert "identification experiments give no model a design can use" in again
    shown = runner.invoke(app, ["runs", "show", str(cid), "--store", str(path)])
    assert shown.exit_code == 0 and "refused: ball, index" in shown.stdout


def test_percent_change_never_prints_minus_zero():
    assert percent_change(28.61, 28.61) == "0 %"
    assert percent_change(0.999, 1.0) == "0 %"
    assert percent_change(5.72, 28.61) == "-80 %"
    assert percent_change(1.03, 1.0) == "+3 %"
    assert percent_change(float("nan"), 1.0) == "-"


def test_run_help_lists_objects_and_fingers():
    result = runner.invoke(app, ["run", "--help"])
    assert result.exit_code == 0
    text = " ".join(re.sub("[\u2500-\u257f]", " ", result.stdout).split())  # no box lines
    assert "spool, ball, dowel" in text and "thumb, index, middle, ring, little" in text


def test_refused_finger_is_warned_on_the_command_line(tmp_path, monkeypatch):
    from graspilc import planning

    identify = planning.identify

    def index_refused(hand, fingers, *args):  # the model hand identifies every finger
        records = identify(hand, fingers, *args)
        return [
            "its FSR reads nothing (test)" if f == FINGERS.index("index") else r
            for f, r in zip(fingers, records, strict=True)
        ]

    monkeypatch.setattr(planning, "identify", index_refused)
    result = runner.invoke(
        app,
        ["run", *LTI, "--object", "spool", "--fingers", "thumb,index", "--json"]
        + ["--workers", "1", "--store", str(tmp_path / "s.sqlite")],
    )
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert "index" in out["objects"]["spool"]["refused"]
    assert "warning: index refused on the spool" in " ".join(result.stderr.split())


def test_tests_run_outside_the_repository():
    root = Path(__file__).resolve().parents[1]
    assert root not in [Path.cwd(), *Path.cwd().parents]
