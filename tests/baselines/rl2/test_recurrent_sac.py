"""Off-policy RL2's learner: the replay window, exact resumption on subprocess copies."""

import numpy as np
import pytest
import torch

from baselines.checkpoint import load_checkpoint, save_checkpoint
from baselines.learner import SequenceReplayBuffer
from baselines.registry import make_learner
from baselines.rl2.config import sac_config
from baselines.runs import load_learner, load_run, train_run

SUITE = "PointNav-OOS"


def params(algo):
    return torch.cat([p.detach().flatten() for p in algo.actor.parameters()])


def test_updates_sample_only_the_replay_window_of_newest_meta_episodes():
    buffer = SequenceReplayBuffer(capacity=10, horizon=3, obs_dim=2, action_dim=1)
    rng = np.random.default_rng(0)
    for start in (0, 8):  # 8 meta-episodes, then 5 more: the FIFO wraps around
        n = 8 if start == 0 else 5
        ids = np.arange(start, start + n, dtype=np.float32)
        buffer.add(
            obs=np.zeros((n, 4, 2)),
            actions=np.zeros((n, 3, 1)),
            rewards=np.repeat(ids[:, None], 3, axis=1),
            terminals=np.zeros((n, 3)),
            mask=np.ones((n, 3)),
        )
        newest = set(range(start + n - 3, start + n))
        drawn = set(buffer.sample(rng, 200, window=3)["rewards"][:, 0].int().tolist())
        assert drawn == newest
        assert buffer.newest(3)["rewards"][:, 0].tolist() == sorted(newest)  # oldest first, across the wrap
    assert buffer.newest(100)["rewards"][:, 0].tolist() == list(range(3, 13))  # at most what is kept
    assert set(buffer.sample(rng, 500)["rewards"][:, 0].int().tolist()) == set(range(3, 13))  # all kept
    with pytest.raises(ValueError, match="replay_window must be an integer >= 1 or None, got 0"):
        sac_config(SUITE, "smoke", replay_window=0)


def test_a_mujoco_run_resumes_exactly_from_its_checkpoint(tmp_path):
    """Subprocess (MuJoCo) copies keep their RNGs out of reach: the learner reseeds them each iteration."""
    suite, overrides = "WheeledNav-OOS", {"num_envs": 2, "eval_every": 0, "buffer_episodes": 8}
    straight = train_run(suite, tmp_path / "straight", seed=5, budget="smoke", progress=False, **overrides)
    half = make_learner("sac", suite, sac_config(suite, "smoke", **overrides), seed=5)
    for _ in range(2):
        half.train_iteration()
    save_checkpoint(tmp_path / "half", half.state_dict())  # before a new learner reseeds torch
    half.close()
    resumed = make_learner("sac", suite, sac_config(suite, "smoke", **overrides), seed=5)
    resumed.load_state_dict(load_checkpoint(tmp_path / "half"))
    resumed.train_iteration()
    assert resumed.iteration == straight.iteration == 3 and resumed.env_steps == straight.env_steps
    assert torch.equal(params(resumed), params(straight))
    np.testing.assert_array_equal(resumed.buffer.data["obs"], straight.buffer.data["obs"])
    config = load_run(tmp_path / "straight", suite)
    loaded, finished = load_learner(tmp_path / "straight", config)  # what `shiftbench score` loads
    assert finished and torch.equal(params(loaded), params(straight))
    for learner in (resumed, straight, loaded):
        learner.close()


def test_fine_tuning_continues_on_the_trained_replay_buffer_and_leaves_the_run_unchanged(tmp_path):
    """The fine-tuned copy starts with the trained meta-episodes and adds the split's to them (appendix G's 10 x
    25 here 2 x 3); the trained learner's weights and buffer stay as they were."""
    learner = train_run(SUITE, tmp_path / "run", seed=0, budget="smoke", progress=False)
    before, stored = params(learner), learner.buffer.state_dict()
    tuned, curve = learner.fine_tune("test-3", iterations=2, meta_episodes=3, seed=5)
    assert len(curve) == 2 and tuned.config.num_envs == 3
    assert tuned.buffer.capacity == learner.buffer.capacity == 64 and stored["size"] == 12  # smoke: 3 x 4
    assert tuned.buffer.size == 12 + 2 * 3
    for name in SequenceReplayBuffer.FIELDS:  # the trained meta-episodes first, then the split's
        assert np.array_equal(tuned.buffer.data[name][:12], stored[name])
    assert torch.equal(params(learner), before) and not torch.equal(params(tuned), before)
    for name in SequenceReplayBuffer.FIELDS:  # the trained run's buffer is untouched
        assert np.array_equal(learner.buffer.state_dict()[name], stored[name])
    tuned.close()


def test_normalize_obs_standardises_the_observation_by_what_was_collected_and_the_policy_carries_it(tmp_path):
    learner = train_run(SUITE, tmp_path / "run", seed=3, budget="smoke", progress=False, normalize_obs=True)
    stored = learner.buffer.newest(learner.buffer.size)
    d = learner.suite.family.obs_dim
    seen = stored["obs"][:, :-1][stored["mask"] > 0][:, :d]  # every valid step collected (the buffer keeps all)
    for net in (learner.actor, learner.critic, learner.critic_target):
        np.testing.assert_allclose(net.normalizer.mean.numpy(), seen.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(net.normalizer.var.numpy(), seen.var(0), rtol=1e-4, atol=1e-6)
    x = torch.from_numpy(stored["obs"])
    standardised = learner.actor.inputs(x)
    np.testing.assert_allclose(standardised[:, :-1][torch.from_numpy(stored["mask"]) > 0][:, :d].mean(0), 0, atol=1e-4)
    assert torch.equal(standardised[..., d:], x[..., d:])  # action, reward and flag as given
    loaded, finished = load_learner(tmp_path / "run", load_run(tmp_path / "run", SUITE))
    assert finished and torch.equal(loaded.actor.normalizer.mean, learner.actor.normalizer.mean)
    obs = x[:5, 0].numpy()
    agent = learner.agent()
    agent.reset(5)
    np.testing.assert_array_equal(loaded.agent().act(obs), agent.act(obs))
    plain = make_learner("sac", SUITE, sac_config(SUITE, "smoke"), seed=3)
    assert plain.actor.normalizer is None and not any("normalizer" in k for k in plain.actor.state_dict())
    for each in (learner, loaded, plain):
        each.close()


@pytest.mark.parametrize("beta", [0.0, 2.0])
def test_colored_noise_correlates_the_collections_noise_over_time_and_keeps_it_standard_normal(beta):
    config = sac_config(SUITE, "smoke", num_envs=16, warmup_iterations=0, noise_beta=beta)
    learner = make_learner("sac", SUITE, config, seed=5)
    learner.collect()  # one meta-episode per copy with the initial actor, which no update has moved yet
    stored = learner.buffer.newest(16)
    with torch.no_grad():
        mean, log_std, _ = learner.actor(torch.from_numpy(stored["obs"]))
    a = np.clip(stored["actions"], -1 + 1e-6, 1 - 1e-6)
    noise = (np.arctanh(a) - mean[:, :-1].numpy()) / log_std[:, :-1].exp().numpy()  # (copies, steps, action_dim)
    valid = noise[stored["mask"] > 0]
    assert abs(valid.mean()) < 0.3 and 0.8 < valid.std() < 1.3  # SAC's per-step marginal either way
    lag1 = np.mean([np.corrcoef(ep[:-1, d], ep[1:, d])[0, 1] for ep in noise for d in range(noise.shape[-1])])
    if beta == 0:
        assert abs(lag1) < 0.1  # white: independent steps
    else:
        assert lag1 > 0.8  # red noise: a step's noise is mostly the last one's
    learner.close()
