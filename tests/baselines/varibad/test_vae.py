"""VariBAD's ELBO: it falls on a synthetic task set, the belief it trains narrows as rewards arrive, its KL is
the Gaussians' and its subsampled estimate is unbiased."""

import torch

from baselines.varibad.networks import BeliefEncoder, Decoder
from baselines.varibad.vae import elbo_loss, gaussian_kl

T, B = 20, 64


def synthetic_batch(generator: torch.Generator) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Meta-episodes of a 1-D task set: each task is a slope ``w ~ U(-1, 1)``, the reward of a step is
    ``w * x'`` at the next state ``x' ~ U(-1, 1)``; meta observations ``[x, prev_action, prev_reward, flag]``."""
    w = torch.rand(B, 1, generator=generator) * 2 - 1
    x = torch.rand(B, T + 1, generator=generator) * 2 - 1
    actions = torch.rand(B, T, generator=generator) * 2 - 1
    rewards = w * x[:, 1:]
    obs = torch.zeros(B, T + 1, 4)
    obs[:, :, 0] = x
    obs[:, 1:, 1], obs[:, 1:, 2] = actions, rewards
    return {"obs": obs, "rewards": rewards, "mask": torch.ones(B, T)}, w[:, 0]


def nets():
    torch.manual_seed(0)
    encoder = BeliefEncoder(2, 1, 2, 8, 4, 8, 32)
    return encoder, Decoder(2 + 2 * 2 + 1, (32,), 1)


def test_the_elbo_falls_and_the_posterior_narrows_as_rewards_arrive():
    generator = torch.Generator().manual_seed(0)
    encoder, decoder = nets()
    opt = torch.optim.Adam([*encoder.parameters(), *decoder.parameters()], lr=3e-3)
    losses = []
    for _ in range(300):
        batch, _ = synthetic_batch(generator)
        loss, _ = elbo_loss(encoder, decoder, None, batch, generator, elbo_subsample=8, decode_subsample=8)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-20:]) < 0.3 * sum(losses[:20])
    batch, w = synthetic_batch(generator)
    with torch.no_grad():
        mu, logvar = encoder(batch["obs"])
    variance = logvar.exp().mean((0, 2))  # (T + 1,): the posterior's variance after t rewards
    assert variance[T] < 0.5 * variance[0] and variance[5] < variance[0]
    # the posterior after the meta-episode tells the tasks apart: some latent dimension tracks the slope
    correlation = torch.stack([torch.corrcoef(torch.stack([mu[:, T, i], w]))[0, 1] for i in range(2)])
    assert correlation.abs().max() > 0.8


def test_the_kl_is_the_gaussians_kl():
    generator = torch.Generator().manual_seed(1)
    mu, mu_p, logvar, logvar_p = (torch.randn(10, 3, generator=generator) for _ in range(4))
    q = torch.distributions.Normal(mu, (0.5 * logvar).exp())
    p = torch.distributions.Normal(mu_p, (0.5 * logvar_p).exp())
    expected = torch.distributions.kl_divergence(q, p).sum(-1)
    assert torch.allclose(gaussian_kl(mu, logvar, mu_p, logvar_p), expected, atol=1e-5)


def test_the_subsampled_elbo_estimates_the_full_one_without_bias():
    generator = torch.Generator().manual_seed(2)
    encoder, decoder = nets()
    batch, _ = synthetic_batch(generator)
    with torch.no_grad():
        full = torch.stack([elbo_loss(encoder, decoder, None, batch, generator)[0] for _ in range(50)]).mean()
        sub = [elbo_loss(encoder, decoder, None, batch, generator, 5, 5)[0] for _ in range(800)]
    sub = torch.stack(sub).mean()
    assert abs(float(sub - full)) < 0.05 * float(full)


def test_masked_steps_and_ended_meta_episodes_do_not_count():
    generator = torch.Generator().manual_seed(3)
    encoder, decoder = nets()
    batch, _ = synthetic_batch(generator)
    short = {k: v.clone() for k, v in batch.items()}
    short["mask"][:, 10:] = 0  # every meta-episode ends after 10 steps: later rewards are noise
    noisy = {k: v.clone() for k, v in short.items()}
    noisy["rewards"][:, 10:] = 100.0
    noisy["obs"][:, 11:] = 7.0
    with torch.no_grad():
        a = elbo_loss(encoder, decoder, None, short, torch.Generator().manual_seed(4))[0]
        b = elbo_loss(encoder, decoder, None, noisy, torch.Generator().manual_seed(4))[0]
    assert torch.allclose(a, b)
