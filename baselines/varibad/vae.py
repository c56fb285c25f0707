"""VariBAD's ELBO over whole meta-episodes (Zintgraf et al. 2020, eq. 10).

For each step ``t = 0..T`` of a meta-episode the posterior ``q_t = q(m | tau_:t)`` (``t = 0``: the prior) is
asked to explain the *whole* meta-episode, past and future: with ``z_t ~ q_t``,

    ELBO_t = sum_j log p(r_j | z_t, s_j, a_j, s_{j+1}) [+ log p(s_{j+1} | z_t, s_j, a_j)] - KL(q_t || q_{t-1}),

with ``q_{-1} = N(0, I)``: the previous posterior is each step's prior. The decoders are Gaussians of fixed
variance, so the log-likelihoods are squared errors. The loss is ``-sum_t ELBO_t``, averaged over meta-episodes
(the authors sum the KL over meta-episodes instead, which weighs it by the batch size). With ``elbo_subsample``
and ``decode_subsample`` the double sum runs over random steps, scaled to an unbiased estimate of the full sum.
State decoding skips the transitions into an inner episode's first state (a reset, not the dynamics).
"""

from __future__ import annotations

import torch

from baselines.varibad.networks import BeliefEncoder, Decoder, markov_state, split_meta_obs

__all__ = ["elbo_loss", "gaussian_kl"]


def gaussian_kl(mu: torch.Tensor, logvar: torch.Tensor, mu_p: torch.Tensor, logvar_p: torch.Tensor) -> torch.Tensor:
    """``KL(N(mu, e^logvar) || N(mu_p, e^logvar_p))`` of diagonal Gaussians, summed over the last axis."""
    var, var_p = logvar.exp(), logvar_p.exp()
    return 0.5 * (logvar_p - logvar + (var + (mu - mu_p) ** 2) / var_p - 1).sum(-1)


def _steps(n: int, k: int | None, generator: torch.Generator) -> tuple[torch.Tensor, float]:
    """All of ``0..n-1`` (scale 1) or ``k`` of them drawn uniformly with replacement (scale ``n / k``)."""
    if k is None or k >= n:
        return torch.arange(n), 1.0
    return torch.randint(n, (k,), generator=generator), n / k


def elbo_loss(
    encoder: BeliefEncoder,
    reward_decoder: Decoder,
    state_decoder: Decoder | None,
    batch: dict[str, torch.Tensor],
    generator: torch.Generator,
    elbo_subsample: int | None = None,
    decode_subsample: int | None = None,
    kl_weight: float = 1.0,
    displacement: bool = False,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The negative ELBO of a batch of meta-episodes, and its parts per meta-episode.

    Args:
        batch: ``obs (B, T+1, D+A+2)``, ``rewards (B, T)``, ``mask (B, T)`` (a replay buffer's sample); the
            actions are read from the observations (the env's clipped actions).
        generator: draws the latent samples and the subsampled steps.
        displacement: the decoders' state holds the last displacement
            (:func:`~baselines.varibad.networks.markov_state`).

    Returns:
        ``(loss, logs)``: the loss to minimise (a scalar) and ``vae/reward_error``, ``vae/state_error``,
        ``vae/kl`` (each summed over steps, averaged over meta-episodes).
    """
    obs, rewards, mask = batch["obs"], batch["rewards"], batch["mask"]
    n, horizon = rewards.shape
    actions = split_meta_obs(obs, encoder.action_dim)[1][:, 1:]  # a_j, as the observation after it shows
    state = markov_state(obs, encoder.action_dim, displacement)  # (B, T+1, S)
    mu, logvar = encoder(obs)  # (B, T+1, L)
    lengths = mask.sum(1, keepdim=True)  # q_t exists for t <= the meta-episode's length
    live = torch.arange(horizon + 1).unsqueeze(0) <= lengths  # (B, T+1)
    prior_mu = torch.cat([torch.zeros_like(mu[:, :1]), mu[:, :-1]], 1)
    prior_logvar = torch.cat([torch.zeros_like(logvar[:, :1]), logvar[:, :-1]], 1)
    kl = (gaussian_kl(mu, logvar, prior_mu, prior_logvar) * live).sum(1)

    t, t_scale = _steps(horizon + 1, elbo_subsample, generator)
    j, j_scale = _steps(horizon, decode_subsample, generator)
    noise = torch.randn(mu[:, t].shape, generator=generator)
    z = (mu[:, t] + (0.5 * logvar[:, t]).exp() * noise).unsqueeze(2)  # (B, E, 1, L)
    shape = (n, len(t), len(j), -1)
    s_j, a_j, s_next = (x[:, j].unsqueeze(1).expand(shape) for x in (state[:, :-1], actions, state[:, 1:]))
    z = z.expand(n, len(t), len(j), -1)
    weight = (live[:, t].unsqueeze(2) * mask[:, j].unsqueeze(1)) * (t_scale * j_scale)  # (B, E, D)
    reward_error = (reward_decoder(z, s_j, a_j, s_next)[..., 0] - rewards[:, j].unsqueeze(1)) ** 2 * weight
    reward_error = reward_error.sum((1, 2))
    loss = reward_error + kl_weight * kl
    logs = {"vae/reward_error": float(reward_error.detach().mean()), "vae/kl": float(kl.detach().mean())}
    if state_decoder is not None:
        d = obs.shape[-1] - encoder.action_dim - 2
        dynamics = (1 - s_next[..., -1]) * weight  # not into a reset state (flag 1)
        error = ((state_decoder(z, s_j, a_j) - s_next[..., :d]) ** 2).sum(-1)
        state_error = (error * dynamics).sum((1, 2))
        loss = loss + state_error
        logs["vae/state_error"] = float(state_error.detach().mean())
    return loss.mean(), logs
