"""The scoring protocol and its result records."""

import json

import numpy as np
import pytest

import shiftbench
from baselines.runs import train_run
from leaderboard.protocol import score_reference, score_run
from leaderboard.records import SCHEMA_VERSION, RecordError, read_record
from shiftbench_app.cli import main

SUITE = "PointNav-OOS"


def test_references_anchor_the_table(tmp_path):
    oracle = score_reference("oracle", SUITE, tmp_path)
    searcher = score_reference("scripted-searcher", SUITE, tmp_path, splits=["train", "test-4"])
    assert len(oracle) == len(shiftbench.suite(SUITE).split_names)
    for path in oracle:
        record = read_record(path)
        assert record["schema_version"] == SCHEMA_VERSION and len(record["scores"]) == 100
        assert record["summary"]["success_rate"] == 1.0 and record["summary"]["score_mean"] > 55
    train, far = (read_record(p)["summary"] for p in searcher)
    assert 50 < train["score_mean"] < 60  # about 56 (the figure); it knows only the train disc
    assert far["score_mean"] == 0.0  # a radius-0.3 circle never reaches the 0.65-0.7 ring
    with pytest.raises(ValueError, match="scripted searcher plays PointNav, WheeledNav and ObjectLoc suites only"):
        score_reference("scripted-searcher", "WindNav-OOS", tmp_path)


def test_scoring_twice_refuses_unless_forced(tmp_path):
    score_reference("oracle", SUITE, tmp_path, splits=["test-1"])
    name = "PointNav-OOS-v0__test-1__oracle__seed0.json"
    with pytest.raises(RecordError, match=f"records already exist .*{name}; pass --force NAME"):
        score_reference("oracle", SUITE, tmp_path, splits=["test-1"])
    with pytest.raises(RecordError, match="--force names records this scoring does not write"):
        score_reference("oracle", SUITE, tmp_path, splits=["test-1"], force=["nope.json"])
    before = (tmp_path / name).read_text()
    score_reference("oracle", SUITE, tmp_path, splits=["test-1"], force=[name])
    assert json.loads((tmp_path / name).read_text())["created"] != json.loads(before)["created"]
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_record_file_from_before_versions_is_found_and_replaced_in_place(tmp_path):
    """A store made before suites had versions names version 0's records ``PointNav-OOS__...``: scoring again
    finds that file (and refuses, or with --force replaces it), never writing a second record of the same key."""
    score_reference("oracle", SUITE, tmp_path, splits=["test-1"])
    legacy = "PointNav-OOS__test-1__oracle__seed0.json"
    (tmp_path / "PointNav-OOS-v0__test-1__oracle__seed0.json").rename(tmp_path / legacy)
    with pytest.raises(RecordError, match=f"records already exist .*{legacy}"):
        score_reference("oracle", SUITE, tmp_path, splits=["test-1"])
    score_reference("oracle", SUITE, tmp_path, splits=["test-1"], force=[legacy])
    assert sorted(p.name for p in tmp_path.glob("*.json")) == [legacy]
    assert read_record(tmp_path / legacy)["suite"] == "PointNav-OOS-v0"


def test_a_trained_run_is_scored_with_and_without_adaptation(tmp_path):
    run = tmp_path / "run"
    train_run(SUITE, run, seed=0, budget="smoke", progress=False)
    paths = score_run(run, tmp_path / "results", splits=["train", "test-3"], adapt_iterations=2, adapt_meta_episodes=5)
    records = [read_record(p) for p in paths]
    assert [r["split"] for r in records] == ["train", "test-3"]
    for record in records:
        assert record["method"] == "rl2-sac" and record["budget"] == "smoke"
        assert len(record["scores"]) == 100 and np.asarray(record["inner_returns"]).shape == (100, 2)
        assert record["adaptation"]["iterations"] == 2 and len(record["adaptation"]["curve"]) == 2
        np.testing.assert_allclose(record["summary"]["score_mean"], np.mean(record["scores"]))
        assert record["extra"]["hyperparameters"]["iterations"] == 3  # the run's exact hyperparameters
        assert record["run"] == "run"  # relative to the results' parent: no path of this machine
    plain = score_run(run, tmp_path / "elsewhere" / "plain", splits="test-3", adapt=False)
    assert read_record(plain[0])["adaptation"] is None and read_record(plain[0])["run"] == "../run"


def test_an_unfinished_run_is_not_scored(tmp_path):
    with pytest.raises(ValueError, match="holds no run"):
        score_run(tmp_path / "missing", tmp_path / "results")


def test_cli_score_and_reference(tmp_path, capsys):
    assert main(["reference", "oracle", SUITE, "--splits", "train", "--results", str(tmp_path)]) == 0
    assert main(["reference", "oracle", SUITE, "--splits", "train", "--results", str(tmp_path)]) == 2
    assert "already exist" in capsys.readouterr().err
    assert main(["score", str(tmp_path / "no-run"), "--results", str(tmp_path)]) == 2
    assert "holds no run" in capsys.readouterr().err
    assert main(["reference", "oracle", SUITE, "--splits", "test-9", "--results", str(tmp_path)]) == 2
    assert "split must be one of train, test-0" in capsys.readouterr().err


def _comparable(record):
    """A record without what differs between two writes of the same scores (when it was written)."""
    return {k: v for k, v in record.items() if k != "created"}


@pytest.mark.parametrize("backbone", ["sac", "ppo"])
def test_a_record_depends_on_the_run_split_and_seed_not_on_the_other_splits_of_the_call(tmp_path, backbone):
    run = tmp_path / "run"
    train_run(SUITE, run, seed=3, budget="smoke", backbone=backbone, progress=False)
    budget = {"adapt_iterations": 2, "adapt_meta_episodes": 4}
    alone = score_run(run, tmp_path / "alone", splits=["test-0"], **budget)
    together = score_run(run, tmp_path / "together", splits=["train", "test-2", "test-0"], **budget)
    (one,) = (read_record(p) for p in alone)
    other = read_record(together[2])
    assert one["split"] == other["split"] == "test-0"
    assert _comparable(one) == _comparable(other)  # scores, successes, inner returns, adaptation curve
    # each split adapts on its own stream: test-2's curve is not test-0's
    assert read_record(together[1])["adaptation"]["curve"] != one["adaptation"]["curve"]
