"""Appendix A.1's structured reward VAE on synthetic PointNav trajectories."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import shiftbench
from diametr.task_models import (
    LatentPrior,
    StructuredDynamicsVAE,
    StructuredRewardVAE,
    VanillaRewardVAE,
    active_dims,
    mean_rewarded_state,
)


def fit(vae, loss_of, steps, lr=3e-3):
    """``steps`` Adam steps on ``loss_of(vae)["loss"]``; returns the last loss terms (detached floats)."""
    optimiser = torch.optim.Adam(vae.parameters(), lr=lr)
    for _ in range(steps):
        loss = loss_of(vae)
        optimiser.zero_grad()
        loss["loss"].backward()
        optimiser.step()
    return {key: float(value.detach()) for key, value in loss.items()}


def oracle_trajectories(n=64, seed=0):
    """Positions and rewards of PointNav inner episodes that head for the target and stay (the plain env)."""
    s = shiftbench.suite("PointNav-OOS")
    env = gym.make(s.env_id, meta_episode=False)
    tasks = s.train.sample(np.random.default_rng(seed), n)
    states, rewards = np.zeros((n, 60, 2), np.float32), np.zeros((n, 60), np.float32)
    for i, task in enumerate(tasks):
        env.reset(options={"task": task})
        for t in range(60):
            obs, r, *_ = env.step(env.unwrapped.oracle_action())
            states[i, t], rewards[i, t] = obs, r
    return torch.from_numpy(states), torch.from_numpy(rewards), tasks


def test_mean_rewarded_state_is_the_mean_of_the_rewarded_states():
    states = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [3.0, 1.0]], [[5.0, 5.0], [6.0, 6.0], [7.0, 7.0]]])
    rewards = torch.tensor([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    h_bar, rewarded = mean_rewarded_state(states, rewards)
    torch.testing.assert_close(h_bar[0], torch.tensor([2.0, 1.0]))
    assert rewarded.tolist() == [True, False]


def test_vae_losses_fall_and_the_decoded_reward_lands_on_the_target():
    torch.manual_seed(0)
    states, rewards, _ = oracle_trajectories()
    # sigma starts at 0.15 (the goal radius is 0.2): from Table 3's log sigma = -5 (sigma = 0.0067) the reward
    # term stays at its initial value here (measured: 59.5 after 600 steps; see the class docstring)
    vae = StructuredRewardVAE(hidden=(64, 64), init_log_sigma=np.log(0.15))
    first = {k: float(v.detach()) for k, v in vae.loss(states, rewards).items()}
    fit(vae, lambda m: m.loss(states, rewards), 300)
    last = {k: float(v.detach()) for k, v in vae.loss(states, rewards).items()}
    assert last["reconstruction"] < 0.1 * first["reconstruction"]
    assert last["reward"] < 0.5 * first["reward"]
    # a fixed z gives the reward of one task: high at its decoded goal, zero far from it
    with torch.no_grad():
        h_bar, _ = mean_rewarded_state(states, rewards)
        mu, _ = vae.encode(h_bar[:1])
        goal = vae.decode(mu)
        probe = torch.stack([goal[0], goal[0] + torch.tensor([0.6, 0.0])]).unsqueeze(0)
        r = vae.reward(probe, goal)[0]
    assert r[0] > 0.9 and r[1] < 0.05
    assert np.linalg.norm(goal[0].numpy() - h_bar[0].numpy()) < 0.1


def test_a_standardised_vae_reads_targets_that_spread_over_centimetres():
    """PointNav's trajectories shrunk to a tenth, about the gripper's start: ObjectLoc's scale, in metres."""
    states, rewards, _ = oracle_trajectories()
    states = 0.1 * states + torch.tensor([1.35, 0.75])
    h_bar, _ = mean_rewarded_state(states, rewards)
    errors = {}
    for standardised in (False, True):
        torch.manual_seed(0)
        vae = StructuredRewardVAE(hidden=(64, 64), init_log_sigma=np.log(0.015))
        if standardised:
            vae.standardise(h_bar)
            assert torch.allclose(vae.offset, h_bar.mean(0)) and vae.scale == h_bar.var(0).mean().sqrt()
            vae.log_sigma.data -= torch.log(vae.scale)  # the same sigma in metres at the start
        fit(vae, lambda m: m.loss(states, rewards), 300)
        with torch.no_grad():
            goals = vae.decode(vae.encode(h_bar)[0])  # in metres, whatever the model's own units
            errors[standardised] = float((goals - h_bar).norm(dim=1).median())
            probe = torch.stack([goals[0], goals[0] + torch.tensor([0.06, 0.0])]).unsqueeze(0)
            reward = vae.reward(probe, goals[:1])[0]
    # in metres the KL outweighs a centimetre's squared error and q_psi stops reading h_bar
    assert errors[True] < 0.01 < errors[False]
    assert reward[0] > 0.9 and reward[1] < 0.05  # the standardised model's kernel, in metres


def test_vae_refuses_bad_input():
    with pytest.raises(ValueError, match=r"mask must have shape \(2,\)"):
        StructuredRewardVAE(mask=torch.ones(3))
    with pytest.raises(ValueError, match="at least one trajectory with a reward"):
        StructuredRewardVAE(hidden=(8,)).loss(torch.zeros(2, 5, 2), torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"h_bar must have shape \(B >= 2, 2\), got \(1, 2\)"):
        StructuredRewardVAE(hidden=(8,)).standardise(torch.zeros(1, 2))


def wind_trajectories(suite="WindNav-OOS-v0", n=64, steps=25, seed=0, scale=1.0):
    """WindNav states under random actions, winds of the train split: v0's positions (``s' = s + 0.2 a + w``),
    or v1's positions and velocities as an observer reconstructs them (:func:`diametr.task_fit.observed_states`)."""
    from diametr.task_fit import observed_states

    s = shiftbench.suite(suite)
    rng = np.random.default_rng(seed)
    winds = s.train.sample(rng, n)
    actions = rng.uniform(-scale, scale, (n, steps, 2)).astype(np.float32)
    envs = gym.make_vec(s.env_id, num_envs=n, vectorization_mode="vector_entry_point", meta_episode=False)
    obs, _ = envs.reset(seed=seed, options={"task": winds})
    positions = np.zeros((n, steps, 2), np.float32)
    for t in range(steps):
        positions[:, t] = obs
        obs, *_ = envs.step(actions[:, t])
    assert np.abs(positions).max() < 2.0  # no wall in the way: the dynamics stay those of the formula
    return torch.from_numpy(observed_states(s.versioned_name, positions)), torch.from_numpy(actions), winds


@pytest.mark.slow
@pytest.mark.parametrize(("suite", "steps", "scale"), [("WindNav-OOS-v0", 25, 1.0), ("WindNav-OOS-v1", 10, 0.3)])
def test_dynamics_vae_uses_its_latent_for_the_wind(suite, steps, scale):
    """The loss falls below what any wind-agnostic model can reach (``sum_t ||w - E w||^2`` per state component
    the wind pushes: v0's position; v1's position and velocity): only a latent that carries each trajectory's
    wind gets there."""
    torch.manual_seed(0)
    states, actions, winds = wind_trajectories(suite, steps=steps, scale=scale)
    pushed = states.shape[-1] // 2
    wind_agnostic = pushed * (steps - 1) * float(((winds - winds.mean(axis=0)) ** 2).sum(-1).mean())
    vae = StructuredDynamicsVAE(states.shape[-1], hidden=(64, 64), noise_std=0.01)  # see the class docstring
    last = fit(vae, lambda m: m.loss(states, actions), 1000)
    assert last["dynamics"] < 0.5 * wind_agnostic
    with pytest.raises(ValueError, match="noise_std must be > 0"):
        StructuredDynamicsVAE(noise_std=0.0)


def test_vanilla_vae_losses_fall():
    torch.manual_seed(0)
    states, rewards, _ = oracle_trajectories()
    vae = VanillaRewardVAE(hidden=(32, 32))
    first = float(vae.loss(states, rewards)["reward"].detach())
    assert fit(vae, lambda m: m.loss(states, rewards), 150)["reward"] < 0.5 * first


def test_active_dims_are_those_whose_posterior_mean_varies_over_the_data():
    means = torch.zeros(500, 8)
    means[:, 2] = torch.linspace(-2, 2, 500)
    means[:, 5] = torch.linspace(1, -1, 500)
    means[:, 7] = 0.05 * torch.randn(500, generator=torch.Generator().manual_seed(0))  # variance 0.0025
    assert active_dims(means) == [2, 5]
    assert active_dims(torch.zeros(10, 4)) == [0]  # none varies: the most active one still


def test_the_aggregate_posterior_matches_the_posteriors_moments_and_the_standard_prior_is_the_draws():
    """``LatentPrior.aggregate``: mean of the posterior means; covariance of the means plus the mean posterior
    variance, whole on the active dims and diagonal elsewhere; ``z = mean + scale u`` has that covariance."""
    gen = torch.Generator().manual_seed(0)
    n = 20_000
    wind = torch.randn(n, 2, generator=gen) @ torch.tensor([[0.03, 0.0], [0.02, 0.01]])  # correlated active dims
    mu = torch.zeros(n, 4)
    mu[:, 1], mu[:, 3] = wind[:, 0], wind[:, 1]
    mu[:, 0] = 0.5  # an inactive dim with an offset
    log_var = torch.full((n, 4), float(np.log(1e-4)))
    log_var[:, [0, 2]] = 0.0  # the inactive dims' posteriors are the prior's
    prior = LatentPrior.aggregate(mu, log_var, [1, 3])
    cov = np.cov(mu.double().numpy(), rowvar=False, ddof=0) + np.diag(np.exp(log_var.double().numpy()).mean(0))
    assert prior.mean == pytest.approx(mu.double().mean(0).numpy())
    sub = np.ix_([1, 3], [1, 3])
    assert (prior.scale @ prior.scale.T)[sub] == pytest.approx(cov[sub])
    assert np.diag(prior.scale)[[0, 2]] == pytest.approx(np.sqrt(np.diag(cov)[[0, 2]]))
    assert prior.scale[np.ix_([0, 2], [1, 3])].tolist() == [[0.0, 0.0], [0.0, 0.0]]  # q_phi's dims move only theirs
    z = prior(np.random.default_rng(0).standard_normal((50_000, 4)))
    assert z.dtype == np.float32 and np.cov(z, rowvar=False)[sub] == pytest.approx(cov[sub], rel=0.05)
    u = np.random.default_rng(1).standard_normal((5, 4)).astype(np.float32)
    assert np.array_equal(LatentPrior.standard(4)(u), u)  # N(0, I): the draws themselves, bit for bit


def test_a_latent_prior_refuses_bad_input():
    with pytest.raises(ValueError, match=r"mean must be \(L,\) and scale \(L, L\)"):
        LatentPrior(np.zeros(3), np.eye(2))
    with pytest.raises(ValueError, match="scale invertible"):
        LatentPrior(np.zeros(2), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="at least 1 trajectory, got none"):
        LatentPrior.aggregate(torch.zeros(0, 2), torch.zeros(0, 2), [0])
    one = LatentPrior.aggregate(torch.ones(1, 2), torch.zeros(1, 2), [0])  # a single trajectory: its posterior
    assert one.mean.tolist() == [1.0, 1.0] and np.array_equal(one.scale, np.eye(2))
