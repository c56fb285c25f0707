"""The adversarial task distribution and its multiplier (Algorithm 3, steps 8-9; appendix L, Table 4).

``q_phi(z) = N(mu, diag sigma^2)`` over the task model's latent. It is updated by PPO (REINFORCE with a trust
region) to lower the meta-policy's return on the imagined tasks it samples, plus ``lambda`` times
``KL(p_train(z) || q_phi(z))`` in closed form with ``p_train = N(0, I)``; ``lambda`` is the Lagrange multiplier of
the constraint ``KL <= epsilon`` and follows ``lambda <- max(0, lambda + alpha (KL - epsilon))`` (step 9).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["AdversaryConfig", "GaussianAdversary", "kl_from_prior"]


def kl_from_prior(mu: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """``KL(N(0, I) || N(mu, diag exp(log_sigma)^2))`` in nats:
    ``sum_j [log sigma_j + (1 + mu_j^2) / (2 sigma_j^2) - 1/2]``."""
    return (log_sigma + (1.0 + mu**2) / (2.0 * torch.exp(2.0 * log_sigma)) - 0.5).sum()


@dataclass(frozen=True)
class AdversaryConfig:
    """Hyperparameters of ``q_phi`` and ``lambda`` (Table 4: 10 PPO epochs, 3 iterations per meta-RL iteration,
    100 trajectories each)."""

    iterations: int = 3  # PPO iterations per meta-RL iteration
    trajectories: int = 100  # imagined meta-episodes per PPO iteration
    epochs: int = 10
    lr: float = 0.02  # Adam on (mu, log sigma)
    clip: float = 0.2
    init_lambda: float = 1.0
    lambda_lr: float = 1.0  # alpha of step 9, per unit of KL excess (nats)
    min_log_sigma: float = -3.0


class GaussianAdversary:
    """``q_phi(z) = N(mu, diag sigma^2)``, starting at the prior ``N(0, I)`` (KL 0), with its multiplier.

    Args:
        latent_dim: dimension of ``z``.
        epsilon: the KL budget of this member (Table 3's epsilons), nats.
        config: hyperparameters.
        seed: seeds nothing here (sampling takes a generator); kept in the state for provenance.
    """

    def __init__(self, latent_dim: int, epsilon: float, config: AdversaryConfig = AdversaryConfig()) -> None:
        if not (np.isfinite(epsilon) and epsilon >= 0):
            raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon!r}")
        self.latent_dim, self.epsilon, self.config = latent_dim, float(epsilon), config
        self.mu = torch.zeros(latent_dim, requires_grad=True)
        self.log_sigma = torch.zeros(latent_dim, requires_grad=True)
        self.optimizer = torch.optim.Adam([self.mu, self.log_sigma], lr=config.lr)
        self.lam = float(config.init_lambda)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` latents from ``q_phi``, ``(n, latent_dim)`` float32."""
        mu, sigma = self.mu.detach().numpy(), np.exp(self.log_sigma.detach().numpy())
        return (mu + sigma * rng.standard_normal((n, self.latent_dim))).astype(np.float32)

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """``log q_phi(z)`` of ``(n, latent_dim)`` latents, ``(n,)``."""
        dist = torch.distributions.Normal(self.mu, self.log_sigma.exp())
        return dist.log_prob(z).sum(-1)

    def kl(self) -> float:
        """``KL(p_train(z) || q_phi(z))``, nats."""
        with torch.no_grad():
            return float(kl_from_prior(self.mu, self.log_sigma))

    def update(self, z: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        """One PPO iteration (step 8) on imagined meta-episodes: latents ``(n, L)`` and their returns ``(n,)``.

        Minimises ``-E[min(ratio A, clip(ratio) A)] + lambda KL`` over ``epochs`` full-batch epochs, with
        ``A = -(R - mean R) / std R`` (the adversary gains where the policy's return is low).
        """
        z = torch.as_tensor(z, dtype=torch.float32)
        returns = torch.as_tensor(returns, dtype=torch.float32)
        if z.ndim != 2 or z.shape[1] != self.latent_dim or returns.shape != (z.shape[0],):
            raise ValueError(
                f"z must be (n, {self.latent_dim}) and returns (n,), got {tuple(z.shape)}, {tuple(returns.shape)}"
            )
        advantage = -(returns - returns.mean()) / (returns.std() + 1e-8) if len(returns) > 1 else torch.zeros(1)
        with torch.no_grad():
            old = self.log_prob(z)
        c = self.config.clip
        for _ in range(self.config.epochs):
            ratio = torch.exp(self.log_prob(z) - old)
            surrogate = torch.min(ratio * advantage, ratio.clamp(1 - c, 1 + c) * advantage).mean()
            loss = -surrogate + self.lam * kl_from_prior(self.mu, self.log_sigma)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            with torch.no_grad():
                self.log_sigma.clamp_(min=self.config.min_log_sigma)
        return {"adversary/kl": self.kl(), "adversary/return": float(returns.mean()), "adversary/lambda": self.lam}

    def update_lambda(self) -> float:
        """Step 9: ``lambda <- max(0, lambda + alpha (KL - epsilon))``; returns the new ``lambda``."""
        self.lam = max(0.0, self.lam + self.config.lambda_lr * (self.kl() - self.epsilon))
        return self.lam

    def state_dict(self) -> dict[str, Any]:
        return {
            "latent_dim": self.latent_dim,
            "epsilon": self.epsilon,
            "config": asdict(self.config),
            "mu": self.mu.detach().clone(),
            "log_sigma": self.log_sigma.detach().clone(),
            "optimizer": self.optimizer.state_dict(),
            "lambda": self.lam,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        with torch.no_grad():
            self.mu.copy_(state["mu"])
            self.log_sigma.copy_(state["log_sigma"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.lam = float(state["lambda"])
