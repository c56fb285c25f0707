"""Result records: the versioned schema and every refusal of the validator, with its message."""

import copy
import json
import os
import pathlib

import numpy as np
import pytest

from leaderboard.records import RecordError, make_record, read_record, validate_record
from leaderboard.store import validate_files, write_record
from shiftbench.provenance import PACKAGES
from shiftbench.suites import PINNED_FINGERPRINTS
from shiftbench_app.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture
def record():
    rng = np.random.default_rng(0)
    inner = rng.integers(0, 60, (100, 2)).astype(float)
    return make_record(
        suite="PointNav-OOS",
        split="test-2",
        method="my-agent",
        seed=1,
        scores=inner.mean(axis=1),
        successes=inner[:, 1] > 10,
        inner_returns=inner,
        budget="default",
        adaptation_curve=[1.0, 2.0],
        adaptation_budget=(2, 25),
    )


def test_a_made_record_is_valid_and_round_trips(record, tmp_path):
    assert validate_record(record) is record
    path = write_record(record, tmp_path)
    assert read_record(path) == json.loads(json.dumps(record))
    assert validate_files([path]) == []


def selection(**changes):
    return {
        "selector": "adapt",
        "epsilons": [0.0, 0.4, 0.8],
        "arms": [0, 1, 2],
        "scores": [1.0, 2.0, 0.5],
        "chosen": 1,
        **changes,
    }


def test_any_method_name_stays_inside_the_results_directory(record, tmp_path):
    for method in ("../evil", "<script>alert(1)</script>", "a/b"):
        path = write_record(record | {"method": method}, tmp_path / "results")
        assert path.parent == tmp_path / "results" and read_record(path)["method"] == method
    assert len(list((tmp_path / "results").iterdir())) == 3


def test_a_family_record_keeps_what_the_selector_did(tmp_path):
    rec = make_record(
        suite="PointNav-OOS",
        split="test-3",
        method="diametr-adapt",
        seed=0,
        scores=[1.0, 2.0] * 50,
        successes=[True, False] * 50,
        inner_returns=[[1.0, 1.0], [2.0, 2.0]] * 50,
        budget="smoke",
        selection=selection(),
    )
    assert read_record(write_record(rec, tmp_path))["selection"]["chosen"] == 1


@pytest.mark.parametrize("version", [1, 2, 3, 4, 5])
def test_an_older_schema_record_is_read_and_upgraded(record, tmp_path, version):
    dropped = {"machine"} | ({"suite_fingerprint"} if version < 4 else set())
    dropped |= {"code_commit", "code_dirty"} if version < 3 else set()
    dropped |= {"selection"} if version == 1 else set()
    old = {k: v for k, v in record.items() if k not in dropped} | {"schema_version": version}
    if version < 5:  # before schema 5 the suite was named without its version
        old["suite"] = "PointNav-OOS"
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    upgraded = read_record(path)
    assert upgraded["schema_version"] == 6 and upgraded["selection"] == record["selection"]
    assert upgraded["scores"] == record["scores"] and upgraded["machine"] is None  # its machine is not known
    with pytest.raises(RecordError, match=f"field 'machine' is not a field of schema {version}"):
        validate_record(old | {"machine": None})
    if version == 5:
        assert upgraded["suite"] == "PointNav-OOS-v0"
        return
    # measured before suites had versions, on version 0: its name and fingerprint are those of v0
    assert upgraded["suite"] == "PointNav-OOS-v0"
    assert upgraded["suite_fingerprint"] == PINNED_FINGERPRINTS["ShiftBench/PointNav-OOS-v0"]
    with pytest.raises(RecordError, match="field 'suite' must be the suite's name .*'PointNav-OOS', got 'Po"):
        validate_record(old | {"suite": "PointNav-OOS-v0"})  # a versioned name in a schema that had none
    if version == 4:
        return
    with pytest.raises(RecordError, match=f"field 'suite_fingerprint' is not a field of schema {version}"):
        validate_record(old | {"suite_fingerprint": record["suite_fingerprint"]})
    if version == 3:
        return
    assert upgraded["code_commit"] is None and upgraded["code_dirty"] is None
    with pytest.raises(RecordError, match=f"field 'code_commit' is not a field of schema {version}"):
        validate_record(old | {"code_commit": None})
    if version == 1:
        with pytest.raises(RecordError, match="field 'selection' is not a field of schema 1"):
            validate_record(old | {"selection": None})


def test_a_record_names_the_git_commit_every_package_and_the_machine_it_was_made_with(record):
    import subprocess

    import torch

    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    assert record["code_commit"] == head and isinstance(record["code_dirty"], bool)  # tests run from a checkout
    assert set(record["packages"]) == set(PACKAGES) and {"mujoco", "sb3-contrib"} <= set(record["packages"])
    found = record["machine"]
    assert found["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and found["cpu"]
    assert found["processors"] == str(os.cpu_count()) and found["mkl_cbwr"] == os.environ.get("MKL_CBWR", "unset")


def mutated(record, change):
    bad = copy.deepcopy(record)
    change(bad)
    return bad


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda r: r.pop("scores"), "field 'scores' is missing"),
        (lambda r: r.update(bonus=1), "field 'bonus' is not a field of schema 6"),
        (lambda r: r.update(schema_version=7), "field 'schema_version' must be one of 1, 2, 3, 4, 5, 6 .* got 7"),
        (lambda r: r.update(schema_version="2"), "field 'schema_version' must be one of 1, 2, 3, 4, 5, 6 .* got '2'"),
        (lambda r: r.update(machine={"cpu": 3}), "field 'machine' must be an object of strings .* got {'cpu': 3}"),
        (lambda r: r.update(machine="AMD"), "field 'machine' must be an object of strings .* got 'AMD'"),
        (lambda r: r.update(code_commit="abc"), "field 'code_commit' must be a 40-digit hexadecimal git commit"),
        (lambda r: r.update(code_dirty="no"), "field 'code_dirty' must be a boolean or null"),
        (lambda r: r.pop("selection"), "field 'selection' is missing"),
        (lambda r: r.update(seed="1"), "field 'seed' must be an integer, got '1'"),
        (lambda r: r.update(suite=3), "field 'suite' must be a string"),
        (lambda r: r["scores"].__setitem__(0, "high"), "field 'scores' must be a list of finite numbers"),
        (lambda r: r["scores"].__setitem__(0, float("nan")), "field 'scores' must be a list of finite numbers"),
        (lambda r: r["successes"].__setitem__(0, 1), "field 'successes' must be a list of booleans"),
        (lambda r: r["successes"].pop(), "field 'successes' and inner_returns must have one entry per score"),
        (lambda r: r["inner_returns"].__setitem__(0, [1.0]), "field 'inner_returns' rows must have k = 2"),
        (lambda r: r["summary"].update(score_mean=99.0), "field 'summary' score_mean = 99.0 disagrees with the raw"),
        (lambda r: r["summary"].update(success_rate=1.0), "field 'summary' success_rate = 1.0 disagrees"),
        (lambda r: r.update(split="test-9"), "field 'split' must be a split of PointNav-OOS"),
        (lambda r: r.update(suite="PointNav-XL"), "field 'suite' suite must be one of"),
        (lambda r: r.update(method=""), "field 'method' method must be 1 to 100 printable characters"),
        (lambda r: r.update(method="a\nb"), "field 'method' method must be 1 to 100 printable"),
        (lambda r: r.update(created="yesterday"), "field 'created' must be an ISO-8601 time string"),
        (lambda r: r["adaptation"].update(curve=[1.0]), "field 'adaptation' curve must hold one number in"),
        (
            lambda r: r["adaptation"].update(curve=[1.0, 61.0]),
            r"field 'adaptation' curve must hold one number in \[0, 60\]",
        ),
        (lambda r: r["adaptation"].update(iterations=-2), "field 'adaptation' iterations .* must be integers >= 1"),
        (
            lambda r: r.update(suite="ShiftBench/PointNav-OOS-v0"),
            "field 'suite' must be the suite version's name 'PointNav-OOS-v0'",
        ),
        (lambda r: r.update(suite="PointNav-OOS"), "field 'suite' must be the suite version's name 'PointNav-OOS-v0'"),
        (lambda r: r.update(suite="PointNav-OOS-v3"), "field 'suite' suite PointNav-OOS has versions v0"),
        (lambda r: r["scores"].__setitem__(0, 1e300), r"field 'scores' must lie in \[0, 60\] on PointNav-OOS"),
        (lambda r: r["scores"].__setitem__(0, -1.0), r"field 'scores' must lie in \[0, 60\]"),
        (lambda r: r["inner_returns"][0].__setitem__(1, 61.0), r"field 'inner_returns' must lie in \[0, 60\]"),
        (
            lambda r: r.update(
                scores=r["scores"][:1], successes=r["successes"][:1], inner_returns=r["inner_returns"][:1]
            ),
            r"field 'scores' must hold one score per held-out task of test-2 \(100\), got 1",
        ),
        (
            lambda r: r.update(
                scores=r["scores"] * 2000, successes=r["successes"] * 2000, inner_returns=r["inner_returns"] * 2000
            ),
            r"field 'scores' must hold one score per held-out task of test-2 \(100\), got 200000",
        ),
        (lambda r: r.update(packages=[]), "field 'packages' must be an object of strings"),
        (lambda r: r.update(selection={"selector": "adapt"}), "field 'selection' must be an object with"),
        (lambda r: r.update(selection=selection(arms=[0, 3])), "field 'selection' arms must be a list of member"),
        (lambda r: r.update(selection=selection(epsilons=[])), "field 'selection' epsilons must be a non-empty"),
        (lambda r: r.update(selection=selection(epsilons=[0.0, -0.1, 0.2])), "epsilons must be .* >= 0"),
        (lambda r: r.update(selection=selection(scores=[1.0])), "field 'selection' scores must hold one number in"),
        (lambda r: r.update(selection=selection(scores=[1.0, 2.0, 1e9])), r"scores must hold one number in \[0, 60\]"),
        (lambda r: r.update(selection=selection(chosen=3)), "field 'selection' chosen must be a member index"),
    ],
)
def test_the_validator_refuses_naming_the_field(record, change, message):
    with pytest.raises(RecordError, match=message):
        validate_record(mutated(record, change))


def test_files_that_are_not_records_and_duplicates_are_refused(record, tmp_path):
    store = tmp_path / "store"
    write_record(record, store)
    incoming = tmp_path / "incoming"
    path = write_record(record, incoming)
    (incoming / "broken.json").write_text("{not json")
    (incoming / "list.json").write_text("[1, 2]")
    problems = validate_files([path, incoming / "broken.json", incoming / "list.json"], store=store)
    assert "is already in the store (PointNav-OOS-v0__test-2__my-agent__seed1.json)" in problems[0]
    renamed = incoming / "renamed.json"  # a duplicate is found by what it records, not by its file name
    renamed.write_text(path.read_text())
    assert "already in the store" in validate_files([renamed], store=store)[0]
    assert problems[1].startswith("broken.json: not a readable JSON file")
    assert problems[2] == "list.json: a record must be a JSON object, got list"
    (twice,) = validate_files([path, path])  # the same record twice in one submission
    assert "appears twice in these files" in twice


def test_cli_validate(record, tmp_path, capsys):
    good = write_record(record, tmp_path / "good")
    assert main(["leaderboard", "validate", str(good)]) == 0
    assert "1 record(s) valid" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutated(record, lambda r: r["summary"].update(score_mean=0.0))))
    assert main(["leaderboard", "validate", str(good), str(bad)]) == 1
    assert "bad.json: field 'summary' score_mean = 0.0 disagrees" in capsys.readouterr().err
    assert main(["leaderboard", "validate", str(good), "--store", str(tmp_path / "good")]) == 1


def test_a_selection_by_the_rules_old_name_reads_back_under_its_method_name(record, tmp_path):
    """DiAMetR (Adapt)'s rule was called ``thompson`` in records before it took its method's name."""
    selection = {"selector": "thompson", "epsilons": [0.0, 0.4], "arms": [0, 1], "scores": [3.0, 4.0], "chosen": 1}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(record | {"selection": selection}))
    assert read_record(path)["selection"] == {**selection, "selector": "adapt"}
