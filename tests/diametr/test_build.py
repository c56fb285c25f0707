"""Building a DiAMetR family on the smoke budget: stages, metadata, resume, settings, variants, refusals."""

import json
import os

import numpy as np
import pytest
import torch

from baselines.checkpoint import load_checkpoint
from baselines.runs import train_run
from diametr.build import train_family
from diametr.config import diametr_config
from diametr.family import FamilyError, load_family, member_dir
from diametr.task_fit import make_task_model
from leaderboard.records import read_record
from shiftbench_app.cli import main


def test_the_family_is_one_artifact_with_its_metadata(family_dir):
    meta = json.loads((family_dir / "family.json").read_text())
    assert meta["suite"] == "PointNav-OOS-v0" and meta["epsilons"] == [0.0, 0.4]
    zero, robust = meta["members"]
    budget = diametr_config("PointNav-OOS", "smoke").member_iterations
    # every member has the same budget; epsilon 0 is RL2 continued on the real train tasks, q_phi = p_train
    assert zero["iterations"] == robust["iterations"] == budget
    assert zero["kl"] == 0.0 and zero["q_phi"] is None and zero["lambda"] is None
    assert robust["kl"] >= 0 and len(robust["q_phi"]["mu"]) == 16 and robust["lambda"] >= 0
    active = load_checkpoint(family_dir / "task_model.json")["active_dims"]
    assert active and set(active) <= set(range(16)) and robust["q_phi"]["dims"] == active  # q_phi moves only those
    others = [j for j in range(16) if j not in active]
    assert all(robust["q_phi"]["mu"][j] == 0.0 and robust["q_phi"]["sigma"][j] == 1.0 for j in others)
    member = json.loads((member_dir(family_dir, 0.4) / "member.json").read_text())
    assert len(member["trace"]["lambda"]) == len(member["trace"]["kl"]) == robust["iterations"]
    assert {"dataset_s", "task_model_s", "members_s"} <= set(meta["wall_s"])  # each stage's wall time, once
    with np.load(family_dir / "dataset.npz") as data:
        assert data["obs"].shape[1:] == (121, 6) and len(data["obs"]) <= 64
    family = load_family(family_dir, "PointNav-OOS")
    assert len(family) == 2 and family.epsilons == [0.0, 0.4]


def test_resume_reuses_finished_stages_and_continues_a_member(rl2_run, family_dir, tmp_path):
    stamp = (member_dir(family_dir, 0.4) / "member.json").stat().st_mtime_ns
    train_family("PointNav-OOS", rl2_run, family_dir, budget="smoke", resume=True, progress=False)
    assert (member_dir(family_dir, 0.4) / "member.json").stat().st_mtime_ns == stamp  # nothing retrained

    # a member killed after its checkpoint: only checkpoint.json is left; resume finishes it from there
    for path in [member_dir(family_dir, 0.4) / "member.json", *member_dir(family_dir, 0.4).glob("actor.*")]:
        path.unlink()
    os.remove(family_dir / "family.json")
    with pytest.raises(FamilyError, match="holds no family .* resume it"):
        load_family(family_dir)
    train_family("PointNav-OOS", rl2_run, family_dir, budget="smoke", resume=True, progress=False)
    member = json.loads((member_dir(family_dir, 0.4) / "member.json").read_text())
    assert member["iterations"] == diametr_config("PointNav-OOS", "smoke").member_iterations
    assert len(load_family(family_dir)) == 2


def test_a_family_resumes_with_the_settings_it_started_with_and_refuses_others(rl2_run, family_dir, tmp_path):
    import shutil

    from diametr.adversary import AdversaryConfig

    copy = tmp_path / "copy"
    shutil.copytree(family_dir, copy)
    stamp = (member_dir(copy, 0.4) / "member.json").stat().st_mtime_ns
    train_family("PointNav-OOS", rl2_run, copy, budget="smoke", resume=True, progress=False)
    assert (member_dir(copy, 0.4) / "member.json").stat().st_mtime_ns == stamp  # resumed, nothing retrained
    meta = json.loads((copy / "run.json").read_text())
    del meta["config"]["imagined_prior"]  # a family written before the field: it resumes at the field's default
    (copy / "run.json").write_text(json.dumps(meta))
    train_family("PointNav-OOS", rl2_run, copy, budget="smoke", resume=True, progress=False)
    with pytest.raises(FamilyError, match="started with other settings"):
        train_family(
            "PointNav-OOS", rl2_run, copy, budget="smoke", resume=True, progress=False, imagined_prior="aggregate"
        )
    del meta["config"]["adversary"]["penalty"]  # a setting of q_phi missing from run.json is another setting
    (copy / "run.json").write_text(json.dumps(meta))
    for adversary in (None, AdversaryConfig(iterations=1, trajectories=4, epochs=2, penalty=1.0)):
        overrides = {} if adversary is None else {"adversary": adversary}
        with pytest.raises(FamilyError, match="started with other settings"):
            train_family("PointNav-OOS", rl2_run, copy, budget="smoke", resume=True, progress=False, **overrides)


def test_refusals_name_what_is_wrong(rl2_run, family_dir, tmp_path):
    with pytest.raises(FamilyError, match="already holds a family run; pass --resume"):
        train_family("PointNav-OOS", rl2_run, family_dir, budget="smoke", progress=False)
    with pytest.raises(FamilyError, match="holds no family run .* drop --resume"):
        train_family("PointNav-OOS", rl2_run, tmp_path / "new", budget="smoke", resume=True, progress=False)
    with pytest.raises(FamilyError, match="started with other settings"):
        train_family("PointNav-OOS", rl2_run, family_dir, budget="smoke", resume=True, epsilons=(0.0, 0.3))
    with pytest.raises(ValueError, match="holds no run"):
        train_family("PointNav-OOS", tmp_path, tmp_path / "x", budget="smoke")


def test_cli_train_diametr_refuses_bad_input(rl2_run, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["train", "diametr", "PointNav-OOS", "--rl2", str(rl2_run), "--epsilons", "0,0.5,0.2"])
    assert "strictly increasing" in capsys.readouterr().err
    assert main(["train", "diametr", "WindNav-OOS", "--rl2", str(rl2_run), "--out", str(tmp_path / "w")]) == 2
    assert "is a run of PointNav-OOS" in capsys.readouterr().err
    assert main(["train", "diametr", "BlockPush-OOS-v0", "--rl2", str(rl2_run), "--out", str(tmp_path / "o")]) == 2
    assert "BlockPush-OOS-v0 has none yet" in capsys.readouterr().err
    args = ["train", "diametr", "PointNav-OOS", "--rl2", str(rl2_run), "--task-model", "dynamics"]
    assert main([*args, "--out", str(tmp_path / "d")]) == 2
    assert (
        "task model for PointNav-OOS-v0 must be one of structured, vanilla, got 'dynamics'" in capsys.readouterr().err
    )
    assert main(["train", "rl2", "PointNav-OOS", "--epsilons", "0,0.2", "--out", str(tmp_path / "r")]) == 2


def test_an_in_support_family_reweights_the_empirical_train_tasks(rl2_run, tmp_path, capsys):
    """PointNav-IS (appendix B, eq. 13): no task model; members train on train tasks drawn from q_phi."""
    import shiftbench

    rl2_is = tmp_path / "rl2-is"
    train_run("PointNav-IS", rl2_is, seed=0, budget="smoke", progress=False)
    with pytest.raises(FamilyError, match="in-support suite: .* task model 'vanilla' does not apply"):
        train_family("PointNav-IS", rl2_is, tmp_path / "v", budget="smoke", task_model="vanilla")
    with pytest.raises(ValueError, match="is a run of PointNav-OOS"):
        train_family("PointNav-IS", rl2_run, tmp_path / "x", budget="smoke")
    out = tmp_path / "fam-is"
    train_family("PointNav-IS", rl2_is, out, budget="smoke", progress=False)
    assert not (out / "task_model.json").exists() and not (out / "dataset.npz").exists()
    tasks = np.load(out / "train_tasks.npy")
    n = diametr_config("PointNav-IS", "smoke").n_train_tasks
    assert tasks == pytest.approx(shiftbench.suite("PointNav-IS").empirical_train_tasks(n))
    meta = json.loads((out / "family.json").read_text())
    assert meta["task_model"] == "reweighting" and meta["epsilons"] == [0.0, 0.4]
    weights = meta["members"][1]["q_phi"]["weights"]
    assert len(weights) == n and sum(weights) == pytest.approx(1.0) and meta["members"][1]["kl"] >= 0
    header = (member_dir(out, 0.4) / "logs" / "0" / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"adversary/kl", "adversary/lambda"} <= set(header)
    results = tmp_path / "results"
    assert main(["adapt", str(out), "--split", "test-4", "--selector", "mid", "--results", str(results)]) == 0
    assert read_record(results / "PointNav-IS-v0__test-4__diametr-mid__seed0.json")["suite"] == "PointNav-IS-v0"


def test_a_dynamics_family_imagines_winds_with_the_dynamics_vae(tmp_path):
    """WindNav-OOS (appendix A.2, eq. 12): the task model is the structured dynamics VAE; members train on copies
    that the VAE moves (``s' = p_dyn(s, a) + W z``) and the real reward pays."""
    rl2 = tmp_path / "rl2-wind"
    train_run("WindNav-OOS", rl2, seed=0, budget="smoke", progress=False)
    with pytest.raises(FamilyError, match="must be one of dynamics, got 'structured'"):
        train_family("WindNav-OOS", rl2, tmp_path / "s", budget="smoke", task_model="structured")
    out = tmp_path / "fam-wind"
    train_family("WindNav-OOS", rl2, out, budget="smoke", progress=False)
    saved = load_checkpoint(out / "task_model.json")
    assert saved["kind"] == "dynamics" and np.isfinite(saved["losses"]).all()
    model = make_task_model("dynamics", "WindNav-OOS", diametr_config("WindNav-OOS", "smoke"))
    model.load_state_dict(saved["state"])  # a StructuredDynamicsVAE: W z is the imagined wind
    meta = json.loads((out / "family.json").read_text())
    assert meta["task_model"] == "dynamics" and len(meta["members"][1]["q_phi"]["mu"]) == 16
    header = (member_dir(out, 0.4) / "logs" / "0" / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"adversary/kl", "member/imagined_copies"} <= set(header)
    assert len(load_family(out, "WindNav-OOS")) == 2


def test_a_variant_copies_the_epsilon_0_member_of_a_family_with_the_same_settings(rl2_run, family_dir, tmp_path):
    """The vanilla-VAE ablation's epsilon = 0 member trains exactly as the structured family's: it is copied."""
    out = tmp_path / "vanilla"
    train_family(
        "PointNav-OOS", rl2_run, out, budget="smoke", task_model="vanilla", reuse_from=family_dir, progress=False
    )
    zero = json.loads((member_dir(out, 0.0) / "member.json").read_text())
    assert zero["copied_from"] == str(family_dir.resolve())
    copied, source = (load_checkpoint(member_dir(d, 0.0) / "actor.json")["actor"] for d in (out, family_dir))
    assert all(torch.equal(copied[k], source[k]) for k in source)
    assert "copied_from" not in json.loads((member_dir(out, 0.4) / "member.json").read_text())  # trained here
    assert len(load_family(out)) == 2
    # other settings (here another member budget): trained, not copied
    other = tmp_path / "other"
    train_family(
        "PointNav-OOS",
        rl2_run,
        other,
        budget="smoke",
        task_model="vanilla",
        reuse_from=family_dir,
        progress=False,
        member_iterations=1,
    )
    assert "copied_from" not in json.loads((member_dir(other, 0.0) / "member.json").read_text())


def test_a_family_trains_on_its_recurrent_ppo_run_and_scores(tmp_path, capsys):
    """The members train on the backbone of the RL2 run they start from: here sb3-contrib's RecurrentPPO."""
    from leaderboard.protocol import score_family

    run = tmp_path / "rl2-ppo"
    train_run("PointNav-OOS", run, seed=0, budget="smoke", backbone="ppo", progress=False)
    assert main(["train", "diametr", "PointNav-OOS", "--rl2", str(run), "--out", str(tmp_path / "f")]) == 2
    assert "is an RL2 run of the ppo backbone: pass --backbone ppo" in capsys.readouterr().err
    out = tmp_path / "fam"
    args = ["train", "diametr", "PointNav-OOS", "--budget", "smoke", "--backbone", "ppo", "--rl2", str(run)]
    assert main([*args, "--out", str(out)]) == 0
    meta = json.loads((out / "family.json").read_text())
    assert meta["backbone"] == "ppo" and meta["rl2_config"]["lstm_hidden_size"] == 8
    for epsilon in meta["epsilons"]:  # each member kept a RecurrentPPO policy, not a recurrent-SAC actor
        state = load_checkpoint(member_dir(out, epsilon) / "actor.json")["actor"]
        assert any(key.startswith("lstm_actor.") for key in state)
    assert main(["score", str(out)]) == 2  # a family is scored by `adapt`, and the refusal says so
    assert "is a DiAMetR family: score it with shiftbench adapt" in capsys.readouterr().err
    family = load_family(out)
    paths = score_family(out, tmp_path / "results", splits=["test-3"])
    record = read_record(paths[0])
    assert record["method"] == "diametr-ppo-adapt" and len(record["scores"]) == 100
    member = family.agents[-1]
    member.reset(1)
    assert member.act(np.zeros((1, member.policy.observation_space.shape[0]), dtype=np.float32)).shape == (1, 2)


def test_a_build_rebuilds_from_settings_with_absolute_paths(rl2_run, tmp_path, monkeypatch):
    """A member's task rebuilds its family from :attr:`FamilyBuild.settings` in another process, maybe in another
    directory: the settings name every file absolutely, and the rebuilt family hands out the same member job."""
    from diametr.build import FamilyBuild

    monkeypatch.chdir(tmp_path)
    relative = os.path.relpath(rl2_run, tmp_path)
    build = FamilyBuild("PointNav-OOS", relative, "fam", "smoke", epsilons=(0.0, 0.4))
    build.prepare()
    settings = build.settings
    assert all(os.path.isabs(settings[k]) for k in ("rl2_run", "out"))
    assert settings["out"] == str(tmp_path / "fam") and settings["overrides"] == {"epsilons": (0.0, 0.4)}
    monkeypatch.chdir("/")
    again = FamilyBuild.from_settings(settings, resume=True)
    assert again.member_job(0.4).epsilon == 0.4 and again.member_job(0.4).family_dir == str(tmp_path / "fam")
    with pytest.raises(ValueError, match=r"epsilon must be one of the family's \[0.0, 0.4\], got 0.2"):
        again.member_job(0.2)


@pytest.mark.slow
def test_members_train_as_ray_tasks_side_by_side(rl2_run, tmp_path, monkeypatch):
    """With two workers the members are tasks of a local Ray cluster, started from a relative --out."""
    import ray

    monkeypatch.chdir(tmp_path)
    path = train_family("PointNav-OOS", rl2_run, "fam", budget="smoke", workers=2, epsilons=(0.0, 0.4), progress=False)
    family = load_family(path.parent)
    assert list(family.epsilons) == [0.0, 0.4] and path.absolute() == tmp_path / "fam" / "family.json"
    assert all((member_dir(tmp_path / "fam", e) / "member.json").is_file() for e in (0.0, 0.4))
    assert not ray.is_initialized()  # the cluster it started is stopped
