"""``shiftbench reproduce`` on the smoke budget: every stage, every split, the table and the page; a rerun reuses."""

import json
import pathlib

import pytest

from leaderboard.store import read_store
from shiftbench_app.cli import main
from shiftbench_app.reproduce import reproduce


@pytest.mark.slow
def test_reproduce_runs_every_stage_and_a_rerun_reuses_them(tmp_path, capsys):
    out = tmp_path / "repro"
    result = reproduce("PointNav-OOS", out, budget="smoke", seeds=[0], workers=1, reps=50, progress=False)
    records = read_store(out / "results")
    methods = {r["method"] for r in records}
    assert methods == {
        "rl2-sac", "diametr-adapt", "diametr-mid", "diametr-conservative", "varibad", "hyperx", "oracle",
        "scripted-searcher",
    }  # fmt: skip
    assert len(records) == 8 * 6  # every method on every split
    adapt = [r for r in records if r["method"] == "diametr-adapt"]
    assert all(r["selection"]["epsilons"] == [0.0, 0.4] for r in adapt)
    table = result["table"].read_text()
    assert "| diametr-adapt | 1 |" in table and "| rl2-sac | 1 |" in table and "| hyperx | 1 |" in table
    page = result["site"].read_text()
    assert "PointNav-OOS-v0-epsilon.png" in page and "family-visitation" in page
    timings = json.loads((out / "reproduce.json").read_text())
    stages = {"rl2_training_seed0", "diametr_task_model_seed0", "diametr_member_seed0_eps0.4", "rl2_scoring_seed0"}
    stages |= {"diametr_scoring_seed0", "varibad_training_seed0", "hyperx_training_seed0", "hyperx_scoring_seed0"}
    stages |= {"diametr_family_seed0", "scoring_references"}
    assert stages | {"publishing", "total_this_call"} <= set(timings)
    assert all(timings[stage]["node"] == "driver" and timings[stage]["seconds"] >= 0 for stage in stages)

    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "results").iterdir()}
    assert main(["reproduce", "PointNav-OOS", "--budget", "smoke", "--seeds", "0", "--out", str(out)]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "results").iterdir()} == stamps  # nothing re-scored
    again = json.loads((out / "reproduce.json").read_text())
    assert all(again[stage] == timings[stage] for stage in stages)  # reused stages keep the time they took

    # a variant next to it reuses the RL2 run and adds its own rows: Adapt-RS, members one after another
    rl2 = out / "runs" / "rl2-sac-PointNav-OOS-v0-seed0"
    family_dir = out / "runs" / "diametr-PointNav-OOS-v0-seed0"
    stamp = (rl2 / "checkpoints" / "latest.json").stat().st_mtime_ns
    reproduce(
        "PointNav-OOS", out, budget="smoke", seeds=[0], workers=2, reps=50, progress=False, rejection_sampling=True
    )
    assert (rl2 / "checkpoints" / "latest.json").stat().st_mtime_ns == stamp  # not retrained
    methods = {r["method"] for r in read_store(out / "results")}
    assert {"diametr-adapt-rs", "diametr-mid-rs", "diametr-conservative-rs"} <= methods and "rl2-sac" in methods
    family = json.loads((out / "runs" / "diametr-rs-PointNav-OOS-v0-seed0" / "family.json").read_text())
    assert family["rejection_sampling"] and family["members"][1]["iterations"] > 0
    rs_timings = json.loads((out / "reproduce-rs.json").read_text())
    assert "diametr-rs_member_seed0_eps0.4" in rs_timings
    # its epsilon = 0 member is the structured family's, copied: it never sees a task model or an adversary
    assert "diametr-rs_member_seed0_eps0" not in rs_timings
    zero = out / "runs" / "diametr-rs-PointNav-OOS-v0-seed0" / "members" / "eps-0"
    assert json.loads((zero / "member.json").read_text())["copied_from"] == str(family_dir.resolve())
    assert (zero / "actor.json").read_bytes() == (family_dir / "members" / "eps-0" / "actor.json").read_bytes()


@pytest.mark.slow
def test_reproduce_trains_and_scores_only_the_methods_asked_for(tmp_path, capsys):
    out = tmp_path / "repro"
    argv = ["reproduce", "PointNav-OOS", "--budget", "smoke", "--seeds", "0", "--out", str(out), "--methods"]
    assert main([*argv, "varibad"]) == 0
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["varibad-PointNav-OOS-v0-seed0"]
    assert {r["method"] for r in read_store(out / "results")} == {"varibad", "oracle", "scripted-searcher"}
    assert main([*argv, "diametr"]) == 2
    assert "diametr needs rl2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*argv, "varibad,maml"])
    assert (
        "methods must be distinct names of rl2, diametr, varibad, hyperx, got 'varibad,maml'" in capsys.readouterr().err
    )


def test_reproduce_refuses_bad_seeds(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "PointNav-OOS", "--seeds", "0,0"])
    assert "seeds must be distinct, got '0,0'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["reproduce", "PointNav-XL"])


def test_reproduce_refuses_a_variant_that_does_not_apply_before_training(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "WindNav-OOS", "--task-model", "vanilla", "--out", str(out)]) == 2
    assert "task model for WindNav-OOS-v1 must be one of dynamics, got 'vanilla'" in capsys.readouterr().err
    assert main(["reproduce", "PointNav-IS", "--rejection-sampling", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Adapt-RS" in err and "not PointNav-IS" in err
    assert not (out / "runs").exists()  # nothing trained


def test_a_reproduce_directory_from_before_versions_resumes_its_version_0_runs(tmp_path):
    """Runs a reproduce wrote before suites had versions (``runs/rl2-sac-PointNav-OOS-seed0``) are the version 0
    runs it resumes; a suite whose current version is not 0 never picks up those of its v0."""
    from shiftbench_app.reproduce import Plan

    def dirs(suite):
        p = Plan(suite, tmp_path, "smoke", [0, 1], ("rl2", "diametr"))
        return {key: path.name for key, path in p.run_dirs.items()}, {s: path.name for s, path in p.families.items()}

    (tmp_path / "runs" / "rl2-sac-PointNav-OOS-seed0").mkdir(parents=True)
    (tmp_path / "runs" / "rl2-sac-WindNav-OOS-seed0").mkdir()
    (tmp_path / "runs" / "diametr-PointNav-OOS-seed1").mkdir()
    runs, families = dirs("PointNav-OOS-v0")
    assert runs == {("rl2", 0): "rl2-sac-PointNav-OOS-seed0", ("rl2", 1): "rl2-sac-PointNav-OOS-v0-seed1"}
    assert families == {0: "diametr-PointNav-OOS-v0-seed0", 1: "diametr-PointNav-OOS-seed1"}
    runs, _ = dirs("WindNav-OOS-v1")
    assert runs[("rl2", 0)] == "rl2-sac-WindNav-OOS-v1-seed0"
    runs, _ = dirs("WindNav-OOS-v0")
    assert runs[("rl2", 0)] == "rl2-sac-WindNav-OOS-seed0"


def test_every_stage_names_its_files_by_absolute_paths(tmp_path, monkeypatch):
    """A task may run in another directory (a cluster node's worker): a relative --out must not reach it."""
    from baselines.scheduler import Scheduler
    from shiftbench_app.reproduce import Plan

    monkeypatch.chdir(tmp_path)
    scheduler = Scheduler("test", workers=2)
    Plan("PointNav-OOS", "rel", "smoke", [0, 1], ("rl2", "diametr", "varibad")).add_to(scheduler)

    def paths(value):
        if isinstance(value, dict):
            return [p for v in value.values() for p in paths(v)]
        if isinstance(value, (tuple, list)):
            return [p for v in value for p in paths(v)]
        return [value] if isinstance(value, str) and ("/" in value or value.startswith("rel")) else []

    found = [p for stage in scheduler.stages.values() for p in paths(stage.arg)]
    assert found and all(pathlib.Path(p).is_absolute() and p.startswith(str(tmp_path / "rel")) for p in found)
    assert {s.func.__name__ for s in scheduler.stages.values()} >= {"_train_stage", "member_stage", "_family_stage"}


def test_a_suite_without_references_plans_none(tmp_path):
    """The Ant families have no oracle (no gait is scripted) and no searcher: their plan trains and scores the
    methods alone. WheeledNav has both."""
    from baselines.scheduler import Scheduler
    from shiftbench_app.reproduce import Plan, references

    assert references("PointNav-OOS") == ["oracle", "scripted-searcher"] and references("WindNav-IS") == ["oracle"]
    assert references("WheeledNav-OOS") == ["oracle", "scripted-searcher"]
    assert references("AntNav-OOS") == []
    scheduler = Scheduler("test", workers=2)
    Plan("AntNav-OOS", tmp_path, "smoke", [0], ("rl2",)).add_to(scheduler)
    assert list(scheduler.stages) == ["rl2_training_seed0", "rl2_scoring_seed0"]
