"""Task models of DiAMetR (appendix A): VAEs whose latent ``z ~ N(0, I)`` indexes tasks, so that an adversary
``q_phi(z)`` can imagine tasks outside the training support.

:class:`StructuredRewardVAE` is appendix A.1 (eq. 11) for sparse 0/1 rewards. The dynamics VAE (A.2) and the
vanilla reward VAE of the Fig. 8 ablation are still to come (DiAMetR family issue).
"""

from __future__ import annotations

import torch
from torch import nn

from baselines.rl2.networks import mlp

__all__ = ["StructuredRewardVAE", "mean_rewarded_state"]


def mean_rewarded_state(states: torch.Tensor, rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``h_bar = sum_t r_t s_t / sum_t r_t`` (appendix A.1): the mean of the states that earned a reward.

    Args:
        states: ``(B, T, d)``.
        rewards: ``(B, T)``, 0/1.

    Returns:
        ``(h_bar (B, d), rewarded (B,) bool)``; ``h_bar`` is 0 for trajectories without any reward.
    """
    total = rewards.sum(dim=1)
    rewarded = total > 0
    h_bar = (rewards.unsqueeze(-1) * states).sum(dim=1) / total.clamp_min(1e-8).unsqueeze(-1)
    return h_bar, rewarded


class StructuredRewardVAE(nn.Module):
    """Appendix A.1: encoder ``q_psi(z | h_bar)``, latent decoder ``h_hat = r^h_omega(z)`` and the reward predictor
    ``r^rew(s, h_hat) = exp(-||M * (s - h_hat)||^2 / sigma^2)`` with a learned ``sigma``.

    Args:
        state_dim: dimension ``d`` of the states whose rewarded mean is encoded (PointNav: the 2-D position).
        latent_dim: dimension of ``z`` (Table 3: 16).
        hidden: hidden layers of the encoder and the decoder (Table 3: 256, 256, 256).
        mask: ``M``, shape ``(d,)`` (default all ones).
        init_log_sigma: initial ``log sigma`` (Table 3: -5). Measured on PointNav positions (oracle trajectories,
            64 of them, 600 Adam steps): from -5 (sigma = 0.0067, far below the 0.2 goal radius) the predicted
            reward stays 0 and the reward term does not fall; from log 0.15 it falls from 59 to 1.0. Table 3's
            value may belong to another state scale; pass ``init_log_sigma`` to suit yours.
    """

    def __init__(
        self,
        state_dim: int = 2,
        latent_dim: int = 16,
        hidden: tuple[int, ...] = (256, 256, 256),
        mask: torch.Tensor | None = None,
        init_log_sigma: float = -5.0,
    ) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.encoder = mlp([state_dim, *hidden, 2 * latent_dim])
        self.decoder = mlp([latent_dim, *hidden, state_dim])
        self.log_sigma = nn.Parameter(torch.tensor(float(init_log_sigma)))
        mask = torch.ones(state_dim) if mask is None else torch.as_tensor(mask, dtype=torch.float32)
        if mask.shape != (state_dim,):
            raise ValueError(f"mask must have shape ({state_dim},), got {tuple(mask.shape)}")
        self.register_buffer("mask", mask)

    def encode(self, h_bar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of ``q_psi(z | h_bar)``, each ``(B, latent_dim)``."""
        mu, log_var = self.encoder(h_bar).chunk(2, dim=-1)
        return mu, log_var.clamp(-10.0, 5.0)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """``h_hat = r^h_omega(z)``, ``(..., d)``."""
        return self.decoder(z)

    def reward(self, states: torch.Tensor, h_hat: torch.Tensor) -> torch.Tensor:
        """``exp(-||M * (s - h_hat)||^2 / sigma^2)`` for states ``(..., T, d)`` and ``h_hat`` ``(..., d)``."""
        diff = self.mask * (states - h_hat.unsqueeze(-2))
        return torch.exp(-(diff**2).sum(-1) / torch.exp(2 * self.log_sigma))

    def loss(self, states: torch.Tensor, rewards: torch.Tensor) -> dict[str, torch.Tensor]:
        """Eq. 11 on a batch of trajectories that earned a reward: ``||h_bar - h_hat||^2 +
        sum_t (r^rew(s_t, h_hat) - r_t)^2 + KL(q_psi(z | h_bar) || N(0, I))``, averaged over trajectories.

        Args:
            states: ``(B, T, d)``.
            rewards: ``(B, T)``, 0/1; trajectories without a reward carry no ``h_bar`` and are left out.
        """
        h_bar, rewarded = mean_rewarded_state(states, rewards)
        if not rewarded.any():
            raise ValueError("loss needs at least one trajectory with a reward (h_bar is undefined without one)")
        states, rewards, h_bar = states[rewarded], rewards[rewarded], h_bar[rewarded]
        mu, log_var = self.encode(h_bar)
        z = mu + torch.exp(0.5 * log_var) * torch.randn_like(mu)
        h_hat = self.decode(z)
        reconstruction = ((h_bar - h_hat) ** 2).sum(-1).mean()
        reward = ((self.reward(states, h_hat) - rewards) ** 2).sum(-1).mean()
        kl = (0.5 * (mu**2 + log_var.exp() - 1.0 - log_var)).sum(-1).mean()
        return {"loss": reconstruction + reward + kl, "reconstruction": reconstruction, "reward": reward, "kl": kl}
