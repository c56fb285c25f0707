"""One family member (Algorithm 3, steps 5-9): warm start from RL2, imagined tasks, the snapshot kept, its job."""

import dataclasses
import json
import pickle

import numpy as np
import pytest
import torch

from baselines.checkpoint import load_checkpoint
from baselines.runs import CHECKPOINT, hyperparameters, load_run
from diametr.build import FamilyBuild
from diametr.config import diametr_config
from diametr.family import member_dir
from diametr.member import MemberJob
from shiftbench.provenance import PROVENANCE


def test_members_with_epsilon_start_from_rl2_and_train_on_imagined_tasks(family_dir):
    logs = member_dir(family_dir, 0.4) / "logs" / "0" / "progress.csv"
    header = logs.read_text().splitlines()[0].split(",")
    assert {"adversary/kl", "adversary/lambda", "rollout/score", "member/imagined_copies"} <= set(header)
    zero = (member_dir(family_dir, 0.0) / "logs" / "0" / "progress.csv").read_text().splitlines()
    assert "adversary/kl" not in zero[0].split(",")  # no adversary at epsilon 0
    imagined = zero[0].split(",").index("member/imagined_copies")
    assert all(float(row.split(",")[imagined]) == 0 for row in zero[1:])  # real train tasks only
    provenance = json.loads((logs.parent / PROVENANCE).read_text())  # the session's code and machine
    assert provenance["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()


def test_every_member_starts_from_rl2_and_then_trains(rl2_run, family_dir):
    rl2 = load_checkpoint(rl2_run / CHECKPOINT)["actor"]
    for epsilon in (0.0, 0.4):
        member = load_checkpoint(member_dir(family_dir, epsilon) / "actor.json")["actor"]
        assert member.keys() == rl2.keys()
        moved = max(float((member[k] - rl2[k]).abs().max()) for k in rl2)
        assert 0 < moved < 0.01  # RL2's weights, then a few Adam steps (lr 3e-4) of its own training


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
    from baselines.registry import make_learner
    from baselines.runs import hyperparameters, load_run
    from diametr.member import _keep_best_snapshot, _scores

    checkpoint = load_checkpoint(rl2_run / CHECKPOINT)
    learner = make_learner("sac", "PointNav-OOS", hyperparameters(load_run(rl2_run, "PointNav-OOS")), seed=0)
    actor = learner.actor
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
        first, second = (_scores(env, learner.agent(), seed=5) for env in envs)
        for env in envs:
            env.close()
        assert np.array_equal(first, second)  # the same tasks for every snapshot
        means.append(float(first.mean()))
    kept = _keep_best_snapshot(learner, [(7, noisy), (8, trained)], make_env, seed=5)
    assert kept["scores"] == means and kept["kept"] == (7 if means[0] > means[1] else 8)
    best = noisy if kept["kept"] == 7 else trained
    assert all(torch.equal(actor.state_dict()[k], best[k]) for k in best)
    tie = _keep_best_snapshot(learner, [(3, trained), (4, trained)], make_env, seed=5)
    assert tie["kept"] == 4 and tie["scores"][0] == tie["scores"][1]
    alone = _keep_best_snapshot(learner, [(9, noisy)], make_env, seed=5)
    assert alone == {"iterations": [9], "scores": [], "kept": 9, "tasks": 0}  # nothing to compare: not played
    assert all(torch.equal(actor.state_dict()[k], noisy[k]) for k in noisy)


def test_a_member_job_is_a_frozen_picklable_record_of_its_training(rl2_run, tmp_path):
    """It crosses to a worker process; its seed and its Adapt-RS switch follow from its fields."""
    build = FamilyBuild("PointNav-OOS", rl2_run, tmp_path / "fam", "smoke", seed=3)
    build.prepare()
    zero, robust = build.member_job(0.0), build.member_job(0.4)
    assert isinstance(robust, MemberJob) and pickle.loads(pickle.dumps(robust)) == robust
    assert (zero.epsilon, robust.epsilon) == (0.0, 0.4) and robust.family_dir == str(tmp_path / "fam")
    assert zero.member_seed == 3000 and robust.member_seed == 3040  # 1000 seed + 100 epsilon
    assert robust.config == diametr_config("PointNav-OOS", "smoke") and robust.backbone == "sac"
    assert robust.rl2 == hyperparameters(load_run(rl2_run))  # the members train with their RL2 run's settings
    assert not robust.in_support and not robust.adapt_rs and robust.previous_q is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        robust.epsilon = 0.2
    assert dataclasses.replace(robust, rejection_sampling=True).adapt_rs
    assert not dataclasses.replace(zero, rejection_sampling=True).adapt_rs  # epsilon = 0: RL2 continued, no RS
