"""VariBAD's learner: the belief lives across inner episodes, fine-tuning leaves the trained learner unchanged,
a saved policy plays as its learner does, and a run is scored under its own method name."""

import json

import numpy as np
import torch

import shiftbench
from baselines.learner import make_envs
from baselines.registry import learner_config, make_learner
from baselines.runs import train_run
from baselines.varibad.networks import markov_state, markov_state_dim

SUITE = "PointNav-OOS"


def test_the_belief_is_carried_across_the_inner_episode_boundary_and_reset_only_by_reset():
    learner = make_learner("varibad", SUITE, learner_config("varibad", SUITE, "smoke"), seed=0)
    episodes, _ = learner.collect()
    obs = torch.from_numpy(episodes["obs"])
    with torch.no_grad():
        mu, _ = learner.encoder(obs)
    agent, envs = learner.agent(), make_envs(SUITE, 4)
    first, _ = envs.reset(seed=0)
    agent.reset(4)
    agent.act(episodes["obs"][:, 0])
    for t in range(1, 70):  # past the first inner episode's 60 steps
        agent.act(episodes["obs"][:, t])
    assert episodes["obs"][:, 60, -1].all()  # the flag: the second inner episode starts here
    online_mu = learner.encoder.mu(agent.h[0])
    assert torch.allclose(online_mu, mu[:, 69], atol=1e-5)  # the batch encoding equals the online one
    agent.reset(4)
    agent.act(first)
    prior_mu, _, _ = learner.encoder.prior(4)
    assert torch.allclose(learner.encoder.mu(agent.h[0]), prior_mu)
    envs.close()


def test_fine_tuning_adapts_a_copy_and_a_saved_policy_acts_as_the_learner(tmp_path):
    learner = make_learner("varibad", SUITE, learner_config("varibad", SUITE, "smoke"), seed=0)
    learner.train_iteration()
    before = {k: v.clone() for k, v in learner.policy_state().items()}
    tuned, curve = learner.fine_tune("test-3", 2, 5, seed=0)
    assert len(curve) == 2 and tuned.iteration == learner.iteration + 2
    after = learner.policy_state()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert any(not torch.equal(before[k], tuned.policy_state()[k]) for k in before)
    saved, live = type(learner).policy_agent(SUITE, learner.config, learner.policy_state()), learner.agent()
    obs = np.random.default_rng(0).uniform(-1, 1, (3, 4, shiftbench.suite(SUITE).family.meta_obs_dim))
    saved.reset(4)
    live.reset(4)
    for step in obs:  # the prior's action, then two steps of the belief
        assert np.array_equal(saved.act(step.astype(np.float32)), live.act(step.astype(np.float32)))


def test_a_varibad_run_is_scored_with_its_inner_returns_under_its_name(tmp_path):
    from leaderboard.protocol import score_run
    from leaderboard.records import read_record

    train_run(SUITE, tmp_path / "run", budget="smoke", method="varibad", progress=False)
    paths = score_run(tmp_path / "run", tmp_path / "results", splits=["train"], adapt_iterations=1,
                      adapt_meta_episodes=4)  # fmt: skip
    record = read_record(paths[0])
    assert record["method"] == "varibad" and record["split"] == "train"
    assert record["extra"]["hyperparameters"]["latent_dim"] == 5
    assert len(record["adaptation"]["curve"]) == 1 and len(record["inner_returns"][0]) == 2
    assert json.loads((tmp_path / "run" / "config.json").read_text())["method"] == "varibad"


def test_the_displacement_is_the_last_move_zero_where_an_inner_episode_starts():
    steps = [[0.0, 0.0, 9, 9, 9, 1], [0.5, 1.0, 9, 9, 9, 0], [0.7, 1.5, 9, 9, 9, 0], [0.1, 0.1, 9, 9, 9, 1]]
    obs = torch.tensor([steps])
    state = markov_state(obs, action_dim=2, displacement=True)  # D = 2, A = 2: [obs, a, r, flag]
    assert state.shape == (1, 4, markov_state_dim(2, displacement=True))
    assert torch.allclose(state[0, :, 2:4], torch.tensor([[0.0, 0.0], [0.5, 1.0], [0.2, 0.5], [0.0, 0.0]]))
    assert torch.equal(state[..., :2], obs[..., :2]) and torch.equal(state[..., -1], obs[..., -1])
    assert torch.equal(markov_state(obs, action_dim=2), torch.cat([obs[..., :2], obs[..., -1:]], -1))


def test_windnav_v1_states_hold_the_displacement_and_acting_sees_what_training_sees():
    """The policy acting step by step and the PPO batch built from the same meta-episodes give the same action
    means: both see the displacement (WindNav v1 hides the point mass's velocity; v0 has none to hide)."""
    assert not learner_config("varibad", "WindNav-OOS-v0", "smoke").state_displacement
    learner = make_learner("hyperx", "WindNav-OOS", learner_config("hyperx", "WindNav-OOS", "smoke"), seed=0)
    assert learner.config.state_displacement
    episodes, _ = learner.collect()
    obs = torch.from_numpy(episodes["obs"])
    with torch.no_grad():
        mu, logvar = learner.encoder(obs)
        means, _ = learner.policy(markov_state(obs, 2, displacement=True), torch.cat([mu, logvar], -1))
    agent = learner.agent()
    agent.reset(len(obs))
    for t in range(obs.shape[1]):
        assert np.allclose(agent.act(episodes["obs"][:, t]), means[:, t].numpy(), atol=1e-5)
    learner.train_iteration()  # the VAE's and the novelty network's states are as wide as the policy's


def test_the_state_holds_the_displacement_exactly_where_the_physics_observes_more_and_as_the_physics_does():
    """The suite rule of ``varibad_config`` agrees with the envs: on every registered navigation suite whose
    physics reconstructs a wider state from the last two positions than it observes (WindNav v1: the velocity),
    VariBAD's state holds the displacement, and that displacement is the physics' own reconstruction."""
    from gymnasium.envs.registration import load_env_creator

    from shiftbench.envs.base import NavPhysics

    rng, checked = np.random.default_rng(0), []
    for s in shiftbench.suites(all_versions=True):
        entry = s.family.physics_entry_point
        if entry is None or not issubclass(load_env_creator(entry), NavPhysics):
            continue
        physics, d = load_env_creator(entry)(), s.family.obs_dim
        previous, position = rng.uniform(-1, 1, (2, 5, d))
        observed = physics.observed_state(position, previous)
        wider = observed.shape[1] > d
        assert learner_config("varibad", s.versioned_name, "default").state_displacement == wider, s.versioned_name
        steps = np.zeros((5, 2, s.family.meta_obs_dim), np.float32)
        steps[:, 0, :d], steps[:, 1, :d] = previous, position
        state = markov_state(torch.from_numpy(steps), s.family.action_dim, displacement=wider)[:, 1, :-1]
        assert np.allclose(state.numpy(), observed, atol=1e-6), s.versioned_name
        checked.append(wider)
    assert True in checked and False in checked  # WindNav v1, and PointNav / WindNav v0
