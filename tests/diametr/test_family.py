"""The DiAMetR family end to end on the smoke budget: stages, resume, loading, test-time rules, refusals."""

import json
import os

import numpy as np
import pytest
import torch

from baselines.checkpoint import load_checkpoint
from baselines.rl2.train import CHECKPOINT, train_rl2
from diametr.config import check_epsilons, diametr_config
from diametr.family import FamilyAgent, FamilyError, load_family, member_dir, train_family
from leaderboard.cli import main
from leaderboard.protocol import score_family
from leaderboard.records import read_record


@pytest.fixture(scope="module")
def rl2_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("rl2") / "run"
    train_rl2("PointNav-OOS", run, seed=0, budget="smoke", progress=False)
    return run


@pytest.fixture(scope="module")
def family_dir(rl2_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("family") / "fam"
    train_family("PointNav-OOS", rl2_run, out, budget="smoke", progress=False)
    return out


def test_the_family_is_one_artifact_with_its_metadata(family_dir):
    meta = json.loads((family_dir / "family.json").read_text())
    assert meta["suite"] == "PointNav-OOS" and meta["epsilons"] == [0.0, 0.4]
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


def test_members_with_epsilon_start_from_rl2_and_train_on_imagined_tasks(family_dir):
    logs = member_dir(family_dir, 0.4) / "logs" / "0" / "progress.csv"
    header = logs.read_text().splitlines()[0].split(",")
    assert {"adversary/kl", "adversary/lambda", "rollout/score", "member/imagined_copies"} <= set(header)
    zero = (member_dir(family_dir, 0.0) / "logs" / "0" / "progress.csv").read_text().splitlines()
    assert "adversary/kl" not in zero[0].split(",")  # no adversary at epsilon 0
    imagined = zero[0].split(",").index("member/imagined_copies")
    assert all(float(row.split(",")[imagined]) == 0 for row in zero[1:])  # real train tasks only


def test_every_member_starts_from_rl2_and_then_trains(rl2_run, family_dir):
    rl2 = load_checkpoint(rl2_run / CHECKPOINT)["actor"]
    for epsilon in (0.0, 0.4):
        member = load_checkpoint(member_dir(family_dir, epsilon) / "actor.json")["actor"]
        assert member.keys() == rl2.keys()
        moved = max(float((member[k] - rl2[k]).abs().max()) for k in rl2)
        assert 0 < moved < 0.01  # RL2's weights, then a few Adam steps (lr 3e-4) of its own training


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


def test_a_family_from_before_a_setting_existed_resumes_as_if_it_had_its_earlier_value(rl2_run, family_dir, tmp_path):
    """``run.json`` written before ``AdversaryConfig.penalty`` existed: that code ran without a penalty (0)."""
    import shutil

    from diametr.adversary import AdversaryConfig

    old = tmp_path / "old"
    shutil.copytree(family_dir, old)
    meta = json.loads((old / "run.json").read_text())
    del meta["config"]["adversary"]["penalty"]
    (old / "run.json").write_text(json.dumps(meta))
    stamp = (member_dir(old, 0.4) / "member.json").stat().st_mtime_ns
    train_family("PointNav-OOS", rl2_run, old, budget="smoke", resume=True, progress=False)
    assert (member_dir(old, 0.4) / "member.json").stat().st_mtime_ns == stamp  # resumed, nothing retrained
    with pytest.raises(FamilyError, match="started with other settings"):
        train_family(
            "PointNav-OOS",
            rl2_run,
            old,
            budget="smoke",
            resume=True,
            progress=False,
            adversary=AdversaryConfig(iterations=1, trajectories=4, epochs=2, penalty=1.0),
        )


def test_refusals_name_what_is_wrong(rl2_run, family_dir, tmp_path):
    with pytest.raises(FamilyError, match="already holds a family run; pass --resume"):
        train_family("PointNav-OOS", rl2_run, family_dir, budget="smoke", progress=False)
    with pytest.raises(FamilyError, match="holds no family run .* drop --resume"):
        train_family("PointNav-OOS", rl2_run, tmp_path / "new", budget="smoke", resume=True, progress=False)
    with pytest.raises(FamilyError, match="started with other settings"):
        train_family("PointNav-OOS", rl2_run, family_dir, budget="smoke", resume=True, epsilons=(0.0, 0.3))
    with pytest.raises(ValueError, match="holds no run"):
        train_family("PointNav-OOS", tmp_path, tmp_path / "x", budget="smoke")
    with pytest.raises(FamilyError, match="is a family of PointNav-OOS, not of WindNav-OOS"):
        load_family(family_dir, "WindNav-OOS")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "family.json").write_text((family_dir / "family.json").read_text())
    with pytest.raises(FamilyError, match="is incomplete: member epsilon = 0 has no actor.json"):
        load_family(broken)
    with pytest.raises(FamilyError, match="selector must be one of"):
        FamilyAgent(load_family(family_dir), "greedy")
    with pytest.raises(FamilyError, match="chooses its member at test time: adapt first"):
        FamilyAgent(load_family(family_dir), "thompson").reset(3)


@pytest.mark.parametrize(
    ("epsilons", "message"),
    [
        ([0.0, -0.1], "finite numbers >= 0, got -0.1"),
        ([0.0, float("nan")], "finite numbers >= 0, got nan"),
        ([0.0, 0.4, 0.2], "strictly increasing"),
        ([0.1, 0.2], "must start at 0"),
        ([], "must not be empty"),
    ],
)
def test_bad_epsilons_are_refused(epsilons, message):
    with pytest.raises(ValueError, match=message):
        check_epsilons(epsilons)


def test_members_train_on_imagined_tasks_only_except_where_dynamics_differ():
    assert diametr_config("PointNav-OOS", "default").imagined_fraction == 1.0  # Algorithm 3's step 7
    assert diametr_config("WindNav-OOS", "default").imagined_fraction == 0.5  # half on real train tasks
    assert diametr_config("WindNav-OOS", "default", imagined_fraction=0.8).imagined_fraction == 0.8  # an override wins


def test_a_bad_adversary_dims_is_refused():
    with pytest.raises(ValueError, match="adversary_dims must be one of active, all, got 'some'"):
        diametr_config("PointNav-OOS", "smoke", adversary_dims="some")


def test_test_time_rules_write_records_with_the_selection(family_dir, tmp_path, capsys):
    results = tmp_path / "results"
    (path,) = score_family(family_dir, results, splits=["test-3"], adapt_iterations=2, adapt_meta_episodes=4)
    record = read_record(path)
    assert record["method"] == "diametr-adapt" and len(record["scores"]) == 100
    selection = record["selection"]
    assert selection["epsilons"] == [0.0, 0.4] and len(selection["arms"]) == 8 and selection["chosen"] in (0, 1)
    assert len(record["adaptation"]["curve"]) == 2
    assert (
        main(["adapt", str(family_dir), "--split", "test-3", "--selector", "conservative", "--results", str(results)])
        == 0
    )
    conservative = read_record(results / "PointNav-OOS__test-3__diametr-conservative__seed0.json")
    assert conservative["selection"] is None and conservative["adaptation"] is None
    assert main(["adapt", str(family_dir), "--split", "test-3", "--results", str(results)]) == 2
    assert "already exist" in capsys.readouterr().err  # never overwritten
    assert main(["adapt", str(tmp_path), "--split", "test-3"]) == 2
    assert "holds no family" in capsys.readouterr().err


def test_cli_train_diametr_refuses_bad_input(rl2_run, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["train", "diametr", "PointNav-OOS", "--rl2", str(rl2_run), "--epsilons", "0,0.5,0.2"])
    assert "strictly increasing" in capsys.readouterr().err
    assert main(["train", "diametr", "WindNav-OOS", "--rl2", str(rl2_run), "--out", str(tmp_path / "w")]) == 2
    assert "is a run of PointNav-OOS" in capsys.readouterr().err
    assert main(["train", "diametr", "ObjectLoc-OOS", "--rl2", str(rl2_run), "--out", str(tmp_path / "o")]) == 2
    assert "ObjectLoc-OOS has none to train members on yet" in capsys.readouterr().err
    args = ["train", "diametr", "PointNav-OOS", "--rl2", str(rl2_run), "--task-model", "dynamics"]
    assert main([*args, "--out", str(tmp_path / "d")]) == 2
    assert "task model for PointNav-OOS must be one of structured, vanilla, got 'dynamics'" in capsys.readouterr().err
    assert main(["train", "rl2", "PointNav-OOS", "--epsilons", "0,0.2", "--out", str(tmp_path / "r")]) == 2


def test_an_in_support_family_reweights_the_empirical_train_tasks(rl2_run, tmp_path, capsys):
    """PointNav-IS (appendix B, eq. 13): no task model; members train on train tasks drawn from q_phi."""
    import shiftbench

    rl2_is = tmp_path / "rl2-is"
    train_rl2("PointNav-IS", rl2_is, seed=0, budget="smoke", progress=False)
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
    assert read_record(results / "PointNav-IS__test-4__diametr-mid__seed0.json")["suite"] == "PointNav-IS"


def test_a_dynamics_family_imagines_winds_with_the_dynamics_vae(tmp_path):
    """WindNav-OOS (appendix A.2, eq. 12): the task model is the structured dynamics VAE; members train on copies
    that the VAE moves (``s' = p_dyn(s, a) + W z``) and the real reward pays."""

    from diametr.family import make_task_model

    rl2 = tmp_path / "rl2-wind"
    train_rl2("WindNav-OOS", rl2, seed=0, budget="smoke", progress=False)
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


def test_adapt_rs_trains_members_one_after_another_with_the_previous_q_phi(rl2_run, tmp_path):
    """Appendix I: member i's adversary keeps KL in (eps_{i-1}, eps_i) and its imagined tasks are rejection-sampled
    against member i-1's q_phi; the records are DiAMetR (Adapt-RS)."""
    from diametr.family import FamilyBuild

    out = tmp_path / "fam-rs"
    build = FamilyBuild("PointNav-OOS", rl2_run, out, "smoke", rejection_sampling=True, epsilons=(0.0, 0.2, 0.4))
    zero, first = build.prepare()  # epsilon 0 and the member after it (it needs only the prior); not 0.4
    assert zero["epsilon"] == 0.0 and "previous_q" not in zero
    assert first["epsilon"] == 0.2 and first["previous_epsilon"] == 0.0
    assert first["previous_q"] == {"mu": [0.0] * 16, "sigma": [1.0] * 16}  # after RL2: the prior
    assert build.ready_jobs() == []  # handed out already, not finished
    from diametr.family import train_member

    summary = train_member(first)
    assert {"lambda_lower", "acceptance"} <= set(summary["trace"])
    (second,) = build.ready_jobs()
    assert second["epsilon"] == 0.4 and second["previous_epsilon"] == 0.2
    assert second["previous_q"] == summary["q_phi"]
    train_member(second)
    with pytest.raises(FamilyError, match=r"members \[0.0\] have not finished"):
        build.finish()
    train_member(zero)
    build.finish()
    meta = json.loads((out / "family.json").read_text())
    assert meta["rejection_sampling"] is True and meta["epsilons"] == [0.0, 0.2, 0.4]
    assert FamilyAgent(load_family(out), "thompson").method == "diametr-adapt-rs"
    assert FamilyAgent(load_family(out), "conservative").method == "diametr-conservative-rs"
    with pytest.raises(FamilyError, match="Adapt-RS .* not PointNav-IS"):
        FamilyBuild("PointNav-IS", rl2_run, tmp_path / "x", "smoke", rejection_sampling=True)


def test_a_member_keeps_its_best_snapshot_on_its_own_training_distribution(family_dir):
    """The member saved is the best of its last ``snapshots`` policies, all scored on the same fresh tasks."""
    snapshots = diametr_config("PointNav-OOS", "smoke").snapshots
    iterations = diametr_config("PointNav-OOS", "smoke").member_iterations
    for epsilon in (0.0, 0.4):
        member = json.loads((member_dir(family_dir, epsilon) / "member.json").read_text())
        kept = member["snapshots"]
        assert kept["iterations"] == list(range(iterations - snapshots + 1, iterations + 1))
        assert (
            len(kept["scores"]) == snapshots and kept["tasks"] == diametr_config("PointNav-OOS", "smoke").snapshot_tasks
        )
        best = max(kept["scores"])
        assert kept["kept"] == max(i for i, s in zip(kept["iterations"], kept["scores"], strict=True) if s == best)
        saved = load_checkpoint(member_dir(family_dir, epsilon) / "checkpoint.json")["snapshots"]
        actor = load_checkpoint(member_dir(family_dir, epsilon) / "actor.json")["actor"]
        (state,) = [s for i, s in saved if i == kept["kept"]]
        assert all(torch.equal(actor[k], state[k]) for k in actor)  # the actor saved is that snapshot
    meta = json.loads((family_dir / "family.json").read_text())
    assert meta["members"][1]["snapshots"] == member["snapshots"]


def test_the_best_snapshot_is_chosen_on_paired_tasks_and_ties_go_to_the_later(rl2_run):
    import gymnasium as gym

    import shiftbench
    from baselines.rl2.recurrent_sac import RecurrentSAC, SACConfig
    from baselines.rl2.train import load_run
    from diametr.family import _keep_best_snapshot, _scores

    checkpoint = load_checkpoint(rl2_run / CHECKPOINT)
    run = load_run(rl2_run, "PointNav-OOS")
    sac = SACConfig(**{**run["sac"], "layers": tuple(run["sac"]["layers"])})
    actor = RecurrentSAC("PointNav-OOS", sac, seed=0).actor
    trained = checkpoint["actor"]
    generator = torch.Generator().manual_seed(0)
    noisy = {k: v + 3 * torch.randn(v.shape, generator=generator) for k, v in trained.items()}

    def make_env():
        return gym.make_vec(
            shiftbench.suite("PointNav-OOS").env_id, num_envs=6, vectorization_mode="vector_entry_point", split="train"
        )

    means = []
    for state in (noisy, trained):
        actor.load_state_dict(state)
        envs = make_env(), make_env()
        first, second = (_scores(env, actor, seed=5) for env in envs)
        for env in envs:
            env.close()
        assert np.array_equal(first, second)  # the same tasks for every snapshot
        means.append(float(first.mean()))
    kept = _keep_best_snapshot(actor, [(7, noisy), (8, trained)], make_env, seed=5)
    assert kept["scores"] == means and kept["kept"] == (7 if means[0] > means[1] else 8)
    best = noisy if kept["kept"] == 7 else trained
    assert all(torch.equal(actor.state_dict()[k], best[k]) for k in best)
    tie = _keep_best_snapshot(actor, [(3, trained), (4, trained)], make_env, seed=5)
    assert tie["kept"] == 4 and tie["scores"][0] == tie["scores"][1]
    alone = _keep_best_snapshot(actor, [(9, noisy)], make_env, seed=5)
    assert alone == {"iterations": [9], "scores": [], "kept": 9, "tasks": 0}  # nothing to compare: not played
    assert all(torch.equal(actor.state_dict()[k], noisy[k]) for k in noisy)


@pytest.mark.parametrize("name", ["member_iterations", "snapshots", "snapshot_tasks"])
@pytest.mark.parametrize("value", [0, -1, 2.5, True])
def test_a_bad_member_budget_or_snapshot_setting_is_refused(name, value):
    with pytest.raises(ValueError, match=f"{name} must be an integer >= 1, got {value!r}"):
        diametr_config("PointNav-OOS", "smoke", **{name: value})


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
