"""Imagined tasks and the adversary (Algorithm 3, steps 7-9) on toy problems with known answers."""

import numpy as np
import pytest
import torch

from baselines.scripted import Oracle
from diametr.adversary import (
    AdversaryConfig,
    GaussianAdversary,
    RejectionSampler,
    ReweightingAdversary,
    kl_from_prior,
)
from diametr.imagined import make_imagined_envs, make_reweighted_envs, prior_sampler
from diametr.task_models import StructuredRewardVAE, active_dims


def test_kl_from_prior_matches_torch():
    mu, log_sigma = torch.tensor([0.3, -1.0]), torch.tensor([0.2, -0.5])
    expected = torch.distributions.kl_divergence(
        torch.distributions.Normal(torch.zeros(2), torch.ones(2)), torch.distributions.Normal(mu, log_sigma.exp())
    ).sum()
    assert float(kl_from_prior(mu, log_sigma)) == pytest.approx(float(expected))
    assert float(kl_from_prior(torch.zeros(3), torch.zeros(3))) == 0.0


@pytest.mark.parametrize("epsilon", [0.1, 0.4])
def test_the_adversary_seeks_low_return_and_stops_at_the_kl_bound(epsilon):
    rng = np.random.default_rng(0)
    adversary = GaussianAdversary(16, epsilon)
    lambdas, kls = [], []
    for _ in range(150):
        for _ in range(3):
            z = adversary.sample(100, rng)
            adversary.update(z, z[:, 0])  # a known toy return: low where z_0 is low
        kls.append(adversary.kl())
        lambdas.append(adversary.update_lambda())
    mu = adversary.mu.detach().numpy()
    assert mu[0] < -0.3 and np.abs(mu[1:]).max() < 0.25 * abs(mu[0])  # it moved along the return's slope only
    assert 0.6 * epsilon < np.mean(kls[-50:]) < 1.5 * epsilon  # and hovers at the bound, not past it
    violated = [i for i in range(1, len(kls)) if kls[i] > epsilon + 0.05]
    assert violated and all(lambdas[i] > lambdas[i - 1] for i in violated)  # lambda rises while violated


def test_the_augmented_lagrangian_pushes_back_with_the_multiplier_at_the_current_kl():
    """Its KL term's slope is ``max(0, lambda + rho (KL - epsilon))``: lambda itself at the bound, more past it,
    nothing well inside it; with ``penalty = 0`` the paper's ``lambda KL``."""
    for penalty, kl, slope in [(0.0, 0.9, 2.0), (10.0, 0.5, 2.0), (10.0, 0.7, 4.0), (10.0, 0.2, 0.0)]:
        adversary = GaussianAdversary(4, 0.5, AdversaryConfig(init_lambda=2.0, penalty=penalty))
        value = torch.tensor(kl, requires_grad=True)
        adversary._kl_term(value).backward()
        assert float(value.grad) == pytest.approx(slope)


def test_the_augmented_lagrangian_holds_the_kl_closer_to_the_bound():
    def last_kls(penalty):
        rng = np.random.default_rng(0)
        adversary = GaussianAdversary(16, 0.4, AdversaryConfig(penalty=penalty))
        kls = []
        for _ in range(150):
            for _ in range(3):
                z = adversary.sample(100, rng)
                adversary.update(z, z[:, 0])
            kls.append(adversary.kl())
            adversary.update_lambda()
        return np.array(kls[50:])

    plain, augmented = last_kls(0.0), last_kls(10.0)
    assert augmented.mean() == pytest.approx(0.4, rel=0.05) and plain.mean() == pytest.approx(0.4, rel=0.05)
    assert augmented.std() < 0.5 * plain.std() and augmented.max() < plain.max()


@pytest.mark.parametrize(
    "field, value", [("penalty", -1.0), ("penalty", float("nan")), ("lr", 0.0), ("epochs", 0), ("lambda_lr", -0.1)]
)
def test_bad_adversary_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"adversary {field} must"):
        AdversaryConfig(**{field: value})


def test_an_isotropic_adversary_on_chosen_dims_widens_them_together_and_leaves_the_rest_at_the_prior():
    """A toy return that is low far from the origin of dims 1 and 3 (a ring, as PointNav's outer targets): the
    adversary moves only dims 1 and 3, with one sigma, and the other dims keep N(0, 1) and cost no KL."""
    epsilon, rng = 0.4, np.random.default_rng(0)
    adversary = GaussianAdversary(6, epsilon, AdversaryConfig(isotropic=True), dims=[3, 1])
    assert adversary.mu.shape == (2,) and adversary.log_sigma.shape == (1,) and adversary.kl() == 0.0
    kls = []
    for _ in range(150):
        for _ in range(3):
            z = adversary.sample(100, rng)
            adversary.update(z, -np.hypot(z[:, 1], z[:, 3]))
        kls.append(adversary.kl())
        adversary.update_lambda()
    q = adversary.summary()
    assert q["dims"] == [1, 3]
    assert q["sigma"][1] == q["sigma"][3] > 1.3 and np.allclose(np.delete(q["sigma"], [1, 3]), 1.0)  # widened both
    assert np.allclose(np.delete(q["mu"], [1, 3]), 0.0)
    expected = float(kl_from_prior(torch.tensor(q["mu"]), torch.tensor(q["sigma"]).log()))
    assert adversary.kl() == pytest.approx(expected, rel=1e-5)  # the prior's dims add nothing
    assert 0.6 * epsilon < np.mean(kls[-50:]) < 1.5 * epsilon
    z = adversary.sample(20_000, rng)
    assert np.std(z[:, [0, 2, 4, 5]], axis=0) == pytest.approx(np.ones(4), abs=0.03)  # the rest: N(0, 1)
    with pytest.raises(ValueError, match="dims must be a non-empty set of latent dims in"):
        GaussianAdversary(6, epsilon, dims=[6])


def test_active_dims_are_those_whose_posterior_mean_varies_over_the_data():
    means = torch.zeros(500, 8)
    means[:, 2] = torch.linspace(-2, 2, 500)
    means[:, 5] = torch.linspace(1, -1, 500)
    means[:, 7] = 0.05 * torch.randn(500, generator=torch.Generator().manual_seed(0))  # variance 0.0025
    assert active_dims(means) == [2, 5]
    assert active_dims(torch.zeros(10, 4)) == [0]  # none varies: the most active one still


def test_the_reweighting_adversary_moves_mass_to_low_return_tasks_up_to_the_kl_bound():
    """In support (eq. 13): task i of 200 returns i / 199 (plus noise); uniform q gives 0.5 and 10% mass on the
    worst 20 tasks."""
    epsilon, rng = 0.2, np.random.default_rng(0)
    adversary = ReweightingAdversary(200, epsilon)
    assert adversary.kl() == pytest.approx(0.0, abs=1e-7) and adversary.probs() == pytest.approx(np.full(200, 0.005))
    returns, kls = np.linspace(0.0, 1.0, 200), []
    for _ in range(100):
        for _ in range(3):
            index = adversary.sample(100, rng)
            adversary.update(index, returns[index] + 0.1 * rng.standard_normal(100))
        kls.append(adversary.kl())
        adversary.update_lambda()
    p = adversary.probs()
    assert p.sum() == pytest.approx(1.0) and p[:20].sum() > 0.2 and p @ returns < 0.4
    assert 0.6 * epsilon < np.mean(kls[-30:]) < 1.5 * epsilon
    p_train = np.full(200, 1 / 200)
    assert adversary.kl() == pytest.approx(float(np.sum(p_train * np.log(p_train / p))), rel=1e-4)  # KL(p_train || q)
    with pytest.raises(ValueError, match=r"task indices must lie in \[0, 200\)"):
        adversary.update(np.array([0, 200]), np.zeros(2))
    with pytest.raises(ValueError, match="n_tasks must be a positive integer"):
        ReweightingAdversary(0, 0.1)


def test_reweighted_copies_play_the_train_tasks_their_sampler_draws():
    tasks = np.array([[0.1, 0.0], [0.0, 0.6], [-0.3, 0.3]])
    draws = iter([np.array([2, 0, 1, 2]), np.array([1, 1, 1, 1])])
    envs = make_reweighted_envs("PointNav-IS", 4, tasks, lambda n, rng: next(draws), seed=0)
    _, info = envs.reset(seed=0)
    assert (envs.draws == [2, 0, 1, 2]).all() and info["task"] == pytest.approx(tasks[[2, 0, 1, 2]])
    for _ in range(120):  # one meta-episode of k * H steps; the autoreset draws again
        envs.step(np.zeros((4, 2), dtype=np.float32))
    _, _, _, _, info = envs.step(np.zeros((4, 2), dtype=np.float32))
    assert (envs.draws == 1).all() and info["task"] == pytest.approx(np.tile(tasks[1], (4, 1)))
    with pytest.raises(ValueError, match=r"train_tasks must be a finite \(n_tasks, 2\) array"):
        make_reweighted_envs("PointNav-IS", 2, np.zeros((3, 3)), lambda n, rng: np.zeros(n, dtype=int))
    with pytest.raises(ValueError, match="sampler must return"):
        make_reweighted_envs("PointNav-IS", 2, tasks, lambda n, rng: np.zeros(n)).reset(seed=0)


def test_adapt_rs_lower_bound_raises_lambda_2_while_violated_and_keeps_kl_in_the_band():
    """Appendix I: KL in (eps_{i-1}, eps_i) = (0.3, 0.8); a strong initial lambda holds KL near 0 without the
    lower bound, and lambda_2 lifts it out."""

    def run(lower):
        rng = np.random.default_rng(0)
        adversary = GaussianAdversary(16, 0.8, AdversaryConfig(init_lambda=5.0, lambda_lr=0.5), lower_epsilon=lower)
        kls, lower_lambdas = [], []
        for _ in range(100):
            for _ in range(3):
                z = adversary.sample(100, rng)
                adversary.update(z, z[:, 0])
            adversary.update_lambda()
            kls.append(adversary.kl())
            lower_lambdas.append(adversary.lam_lower)
        return np.array(kls), np.array(lower_lambdas)

    free, _ = run(0.0)
    banded, lambda_2 = run(0.3)
    assert banded[:10].mean() > 1.3 * free[:10].mean()  # while lambda holds KL down, lambda_2 lifts it
    violated = np.flatnonzero(banded[:-1] < 0.3)
    assert len(violated) and (lambda_2[violated] > 0).all()  # lambda_2 rises while KL < eps_{i-1}
    assert 0.3 <= np.mean(banded[-30:]) <= 1.2 * 0.8
    assert run(0.0)[1].max() == 0.0  # no lower bound, no lambda_2
    with pytest.raises(ValueError, match=r"lower_epsilon must lie in \[0, epsilon=0.2\]"):
        GaussianAdversary(2, 0.2, lower_epsilon=0.3)


def test_rejection_sampling_keeps_latents_the_previous_member_finds_unlikely():
    adversary = GaussianAdversary(2, 0.5)
    prior = {"mu": [0.0, 0.0], "sigma": [1.0, 1.0]}
    beta = -np.log(2 * np.pi) - 0.5 * 1.5**2  # log N(z; 0, I) at radius 1.5
    sampler = RejectionSampler(adversary, prior, beta)
    z = sampler(50, np.random.default_rng(0))
    assert z.shape == (50, 2) and (np.hypot(z[:, 0], z[:, 1]) >= 1.5 - 1e-6).all()
    assert 0.2 < sampler.acceptance < 0.45  # P(|z| >= 1.5) = exp(-1.125) = 0.32 under q_phi = prior
    impossible = RejectionSampler(adversary, prior, beta=-1e6, max_rounds=2)
    z = impossible(10, np.random.default_rng(0))  # nothing meets it: the least likely draws fill in
    assert z.shape == (10, 2) and impossible.acceptance == 0.0
    rng = np.random.default_rng(0)
    drawn = np.concatenate([adversary.sample(10, rng), adversary.sample(10, rng)])  # the same two rounds
    farthest = np.sort(np.hypot(drawn[:, 0], drawn[:, 1]))[-10:]
    assert np.sort(np.hypot(z[:, 0], z[:, 1])) == pytest.approx(farthest)
    with pytest.raises(ValueError, match="previous must hold mu and sigma > 0"):
        RejectionSampler(adversary, {"mu": [0.0], "sigma": [1.0]}, -45.0)


def test_lambda_falls_to_zero_when_the_constraint_is_slack():
    adversary = GaussianAdversary(4, 0.5, AdversaryConfig(init_lambda=0.3, lambda_lr=1.0))
    assert adversary.update_lambda() == 0.0  # KL 0 < 0.5: lambda - 0.5 clipped at 0


def test_bad_epsilon_and_shapes_are_refused():
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="epsilon must be a finite number >= 0"):
            GaussianAdversary(2, bad)
    with pytest.raises(ValueError, match="z must be"):
        GaussianAdversary(2, 0.1).update(np.zeros((3, 5)), np.zeros(3))


class FixedGoal(torch.nn.Module):
    """A reward model whose decoder ignores z and puts every imagined target at (0.6, 0)."""

    latent_dim = 16

    def latent_goal(self, z):
        return torch.tensor([[0.6, 0.0]]).expand(len(z), 2)

    def latent_reward(self, states, z):
        return torch.exp(-((states - self.latent_goal(z)) ** 2).sum(-1) / 0.1**2)


def test_imagined_copies_get_the_models_reward_and_real_copies_the_envs():
    envs = make_imagined_envs("PointNav-OOS", 4, FixedGoal(), prior_sampler(16), imagined_fraction=0.5, seed=3)
    assert envs.imagined.tolist() == [True, True, False, False]
    obs, info = envs.reset(seed=0)
    assert np.allclose(info["task"][:2], [0.6, 0.0])  # the imagined target, for infos
    real_tasks = info["task"][2:].copy()
    agent = Oracle("PointNav-OOS")
    agent.tell(np.concatenate([info["task"][:2], real_tasks]))
    agent.reset(4)
    rewards = []
    for _ in range(59):  # the first inner episode (its last step restarts the position)
        obs, reward, *_ = envs.step(agent.act(obs))
        rewards.append(reward)
        pos = obs[:, :2]
        expected = np.exp(-((pos[:2] - [0.6, 0.0]) ** 2).sum(-1) / 0.01)
        assert np.allclose(reward[:2], expected, atol=1e-5)  # the model's reward, on the real dynamics
        assert np.allclose(obs[:2, 4], reward[:2], atol=1e-5)  # and the meta-observation carries it
        assert set(np.unique(reward[2:])) <= {0.0, 1.0}  # real copies: the env's sparse reward
    assert np.array(rewards)[-10:, :2].min() > 0.9  # the oracle told the imagined target sits on it
    assert envs.latents[:2].any(axis=1).all() and not envs.latents[2:].any()  # real copies have no latent


def test_binary_imagined_rewards_are_the_models_reward_thresholded_at_its_success():
    envs = make_imagined_envs("PointNav-OOS", 4, FixedGoal(), prior_sampler(16), 0.5, seed=3, binary_reward=True)
    obs, info = envs.reset(seed=0)
    agent = Oracle("PointNav-OOS")
    agent.tell(info["task"])
    agent.reset(4)
    seen = []
    for _ in range(59):
        obs, reward, _, _, info = envs.step(agent.act(obs))
        predicted = np.exp(-((obs[:2, :2] - [0.6, 0.0]) ** 2).sum(-1) / 0.01)
        assert np.array_equal(reward[:2], (predicted >= 0.5).astype(float))  # 1 exactly where r_hat >= 0.5
        assert np.array_equal(obs[:2, 4], reward[:2])  # and the meta-observation carries the 0/1 reward
        seen.append(predicted)
    seen = np.array(seen)
    assert ((seen > 0.01) & (seen < 0.5)).any() and (seen >= 0.5).any()  # the path crosses both sides


def test_latents_come_from_the_sampler_per_meta_episode():
    model = StructuredRewardVAE(hidden=(8,), init_log_sigma=np.log(0.15))
    calls = []

    def sampler(n, rng):
        calls.append(n)
        return np.full((n, 16), float(len(calls)), dtype=np.float32)

    envs = make_imagined_envs("PointNav-OOS", 3, model, sampler, imagined_fraction=1.0)
    envs.reset(seed=0)
    assert calls == [3] and (envs.latents == 1.0).all()
    obs, reward, *_ = envs.step(np.full((3, 2), 0.5, np.float32))
    with torch.no_grad():  # the env decodes once per meta-episode; the reward is still the model's for z
        expected = model.latent_reward(torch.from_numpy(obs[:, :2]), torch.from_numpy(envs.latents)).numpy()
    assert np.allclose(reward, expected, atol=1e-6)
    with torch.no_grad():
        goal = model.latent_goal(torch.ones(1, 16)).numpy()[0]
    for _ in range(119):  # the rest of the meta-episode of k * H steps, then the autoreset draws new latents
        _, _, terminated, truncated, info = envs.step(np.zeros((3, 2), np.float32))
    assert (terminated | truncated).all() and (envs.latents == 1.0).all()
    assert np.allclose(info["task"][0], goal, atol=1e-6)
    envs.step(np.zeros((3, 2), np.float32))
    assert calls == [3, 3] and (envs.latents == 2.0).all()
    with pytest.raises(ValueError, match="imagined_fraction must lie in"):
        make_imagined_envs("PointNav-OOS", 3, model, sampler, imagined_fraction=1.5)


class KnownDynamics(torch.nn.Module):
    """A dynamics model (appendix A.2) with ``p_dyn(s, a) = s + 0.2 a`` (WindNav's own) and ``W z = z[:2] / 10``."""

    latent_dim = 16

    def __init__(self):
        super().__init__()
        self.W = torch.nn.Linear(16, 2, bias=False)
        with torch.no_grad():
            self.W.weight.zero_()
            self.W.weight[0, 0] = self.W.weight[1, 1] = 0.1

    def dynamics(self, sa):
        return sa[:, :2] + 0.2 * sa[:, 2:]


def test_imagined_dynamics_copies_move_by_the_model_and_earn_the_real_reward():
    z = np.zeros((2, 16), dtype=np.float32)
    z[:, :2] = [0.5, -0.3]  # the imagined wind W z = (0.05, -0.03)
    envs = make_imagined_envs("WindNav-OOS", 4, KnownDynamics(), lambda n, rng: z[:n], 0.5, seed=0)
    assert envs.moves
    _, info = envs.reset(seed=0)
    assert info["task"][:2] == pytest.approx(np.tile([0.05, -0.03], (2, 1)), abs=1e-6)  # the imagined wind
    real_wind = info["task"][2:].copy()
    action = np.full((4, 2), 0.5, dtype=np.float32)
    obs, reward, *_ = envs.step(action)
    assert obs[:2, :2] == pytest.approx(np.tile([0.1 + 0.05, 0.1 - 0.03], (2, 1)), abs=1e-6)
    assert obs[2:, :2] == pytest.approx(0.1 + real_wind, abs=1e-6)  # real copies: the real wind
    target = np.array([1.0, 1.0]) / np.sqrt(2.0)
    state = np.zeros((4, 2))
    state[:2] = obs[:2, :2]
    for _ in range(30):  # walk the imagined copies onto the target: the real reward pays there
        step = np.clip((target - state[:2] - [0.05, -0.03]) / 0.2, -1, 1)
        obs, reward, terminated, truncated, _ = envs.step(np.vstack([step, np.zeros((2, 2))]).astype(np.float32))
        if terminated.any() or truncated.any():
            break
        state[:2] = obs[:2, :2]
        if np.hypot(*(state[0] - target)) <= 0.1:
            assert reward[0] == 1.0
            break
    else:
        pytest.fail("the imagined copy never reached the target")
