"""On-policy RL2 (sb3-contrib RecurrentPPO behind the learner interface): trains, resumes, scores."""

import json

import pytest
import torch

from baselines.runs import RunError, load_learner, load_run, run_status, train_run

SUITE = "PointNav-OOS"


def params_ppo(learner):
    return [p.detach() for p in learner.model.policy.parameters()]


def test_the_recurrent_ppo_backbone_trains_resumes_and_scores(tmp_path):
    from leaderboard.protocol import score_run
    from leaderboard.records import read_record

    run = tmp_path / "ppo"
    model = train_run(SUITE, run, seed=0, budget="smoke", backbone="ppo", progress=False)
    assert model.progress == 960 and run_status(run) == {
        "suite": "PointNav-OOS-v0",
        "method": "rl2",
        "backbone": "ppo",
        "progress": 960,
        "total": 960,
        "finished": True,
    }
    assert json.loads((run / "config.json").read_text())["backbone"] == "ppo"
    resumed = train_run(SUITE, run, resume=True, progress=False)  # already at its budget: nothing more to do
    assert resumed.progress == 960
    (path,) = score_run(run, tmp_path / "results", splits="test-0", adapt_iterations=2, adapt_meta_episodes=4)
    record = read_record(path)
    assert record["method"] == "rl2-ppo" and len(record["adaptation"]["curve"]) == 2
    loaded, finished = load_learner(run, load_run(run))  # the same weights come back
    assert finished and all(torch.equal(a, b) for a, b in zip(params_ppo(loaded), params_ppo(model), strict=True))
    (checkpoint,) = (run / "checkpoints").glob("latest.*.pt")
    checkpoint.write_bytes(b"PK\x03\x04 not a checkpoint")
    with pytest.raises(RunError, match="is corrupt"):
        train_run(SUITE, run, resume=True, progress=False)
