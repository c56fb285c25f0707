"""HyperX's learner: bonuses on top of VariBAD's rewards, annealed to zero at the end of the budget."""

import pytest
import torch

from baselines.registry import learner_config, make_learner

SUITE = "PointNav-OOS"


def test_the_bonus_weight_anneals_to_zero_at_the_end_of_the_budget_and_fine_tuning_adds_none():
    config = learner_config("hyperx", SUITE, "smoke", iterations=4)
    learner = make_learner("hyperx", SUITE, config, seed=0)
    weights = []
    while not learner.finished:
        weights.append(learner.train_iteration()["bonus/weight"])
    assert weights == [1.0, 0.75, 0.5, 0.25] and learner.bonus_weight() == 0.0
    tuned, curve = learner.fine_tune("test-3", 2, 4, seed=0)
    assert tuned.bonus_weight() == 0.0 and len(curve) == 2
    assert learner.iteration == 4  # the trained learner is left as it was


def test_the_bonuses_reach_the_policy_rewards_and_vanish_with_zero_weights():
    config = learner_config("hyperx", SUITE, "smoke")
    learner = make_learner("hyperx", SUITE, config, seed=0)
    episodes, _ = learner.collect()
    batch = {k: torch.from_numpy(v) for k, v in episodes.items()}
    with torch.no_grad():
        mu, logvar = learner.encoder(batch["obs"])
    novelty, vae_error = learner.bonuses(batch, mu, logvar)
    assert novelty.shape == vae_error.shape == batch["rewards"].shape
    assert bool((novelty[batch["mask"] > 0] > 0).all()) and bool((novelty[batch["mask"] == 0] == 0).all())
    with_bonus, logs = learner.policy_rewards(batch, mu, logvar)
    assert logs["bonus/added"] > 0
    plain = make_learner("varibad", SUITE, learner_config("varibad", SUITE, "smoke"), seed=0)
    without, _ = plain.policy_rewards(batch, mu, logvar)
    assert not torch.allclose(with_bonus, without)
    silent = make_learner(
        "hyperx",
        SUITE,
        learner_config("hyperx", SUITE, "smoke", anneal=False, hyperstate_bonus=0.0, vae_error_bonus=0.0),
        seed=0,
    )
    assert torch.allclose(silent.policy_rewards(batch, mu, logvar)[0], without)


def test_hyperparameters_are_checked_and_the_paper_budget_is_the_authors_frames():
    with pytest.raises(ValueError, match="hyperstate_bonus must be a finite number >= 0"):
        learner_config("hyperx", SUITE, "smoke", hyperstate_bonus=-1.0)
    with pytest.raises(ValueError, match="anneal must be true or false"):
        learner_config("hyperx", SUITE, "smoke", anneal="yes")
    paper = learner_config("hyperx", SUITE, "paper")
    assert paper.num_envs * paper.iterations * 120 >= 20_000_000 > paper.num_envs * (paper.iterations - 1) * 120
    assert (paper.vae_batch, paper.elbo_subsample, paper.decode_subsample) == (10, 50, 50)
    assert learner_config("varibad", "WindNav-OOS", "default").decode_state  # tasks that change the dynamics
