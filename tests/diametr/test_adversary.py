"""The adversary and its multipliers (Algorithm 3, steps 8-9) on toy problems with known answers."""

import numpy as np
import pytest
import torch

from diametr.adversary import AdversaryConfig, GaussianAdversary, ReweightingAdversary, kl_from_prior


def test_kl_from_prior_matches_torch():
    mu, log_sigma = torch.tensor([0.3, -1.0]), torch.tensor([0.2, -0.5])
    expected = torch.distributions.kl_divergence(
        torch.distributions.Normal(torch.zeros(2), torch.ones(2)), torch.distributions.Normal(mu, log_sigma.exp())
    ).sum()
    assert float(kl_from_prior(mu, log_sigma)) == pytest.approx(float(expected))
    assert float(kl_from_prior(torch.zeros(3), torch.zeros(3))) == 0.0


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


def test_lambda_falls_to_zero_when_the_constraint_is_slack():
    adversary = GaussianAdversary(4, 0.5, AdversaryConfig(init_lambda=0.3, lambda_lr=1.0))
    assert adversary.update_lambda() == 0.0  # KL 0 < 0.5: lambda - 0.5 clipped at 0


def test_bad_epsilon_and_shapes_are_refused():
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="epsilon must be a finite number >= 0"):
            GaussianAdversary(2, bad)
    with pytest.raises(ValueError, match="z must be"):
        GaussianAdversary(2, 0.1).update(np.zeros((3, 5)), np.zeros(3))


def test_an_adversary_without_a_mean_only_widens_and_still_holds_the_kl_at_its_bound():
    """``learn_mean=False``: mu stays at 0 and the KL budget goes into sigma alone, every direction widened together
    (here against a return that is low far out on both sides); the default's mean chases a low side."""
    epsilon, rng = 0.4, np.random.default_rng(0)
    adversary = GaussianAdversary(4, epsilon, AdversaryConfig(learn_mean=False), dims=[0, 2])
    chasing = GaussianAdversary(4, epsilon, AdversaryConfig(), dims=[0, 2])
    kls = []
    for _ in range(120):
        for q, returns in ((adversary, lambda z: -np.abs(z[:, 0])), (chasing, lambda z: -z[:, 0])):
            for _ in range(3):
                z = q.sample(100, rng)
                q.update(z, returns(z))
            q.update_lambda()
        kls.append(adversary.kl())
    assert np.all(np.asarray(adversary.summary()["mu"]) == 0.0) and adversary.summary()["sigma"][0] > 1.3
    assert chasing.summary()["mu"][0] > 0.5  # the default moves its mean to the low side (+x)
    assert 0.6 * epsilon < np.mean(kls[-40:]) < 1.5 * epsilon
    with pytest.raises(ValueError, match="adversary learn_mean must be a bool"):
        AdversaryConfig(learn_mean="False")
