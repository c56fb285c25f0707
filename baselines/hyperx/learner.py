"""HyperX's learner: VariBAD's (:class:`~baselines.varibad.learner.VariBADLearner`) with the exploration bonuses
added to the rewards PPO maximises.

For the transition ``t -> t+1`` of a meta-episode, with the belief ``b_{t+1} = (mu, logvar)`` that already
includes it:

* hyper-state novelty: the error of :class:`~baselines.hyperx.rnd.RandomNetworkDistillation` on
  ``(s_{t+1}, b_{t+1})``, high on hyper-states the agent has rarely been in;
* VAE error: ``(R(z_{t+1}, s_t, a_t, s_{t+1}) - r_t)^2`` with ``z_{t+1} ~ q_{t+1}``, high where the belief cannot
  yet explain the reward just seen.

Each is divided by the running standard deviation of its discounted return, weighted
(``hyperstate_bonus``, ``vae_error_bonus``), and the sum scaled by ``1 - iteration / iterations`` (annealed to
zero at the end of the budget, and zero after it: test-time fine-tuning explores with no bonus), then added to
VariBAD's scaled env reward. After each iteration's PPO and VAE updates the novelty network takes
``rnd_updates`` steps on hyper-states of the buffer's meta-episodes, their beliefs recomputed by the current
encoder. Scores and ``rollout/score`` are the env's rewards alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from baselines.hyperx.config import HyperXConfig
from baselines.hyperx.rnd import RandomNetworkDistillation
from baselines.normalizer import Normalizer
from baselines.varibad.learner import VariBADLearner, discounted_scale
from baselines.varibad.networks import markov_state, markov_state_dim, split_meta_obs

__all__ = ["HyperXLearner"]


class HyperXLearner(VariBADLearner):
    """HyperX on the copies of ``envs`` (arguments as :class:`~baselines.varibad.learner.VariBADLearner`)."""

    name = "hyperx"
    title = "HyperX"
    config_class = HyperXConfig

    def __init__(self, suite: str, envs: gym.vector.VectorEnv, config: HyperXConfig, seed: int = 0) -> None:
        super().__init__(suite, envs, config, seed)
        hyperstate = markov_state_dim(self.suite.family.obs_dim, config.state_displacement) + 2 * config.latent_dim
        self.rnd = RandomNetworkDistillation(hyperstate, config.rnd_layers, config.rnd_output, config.rnd_target_scale)
        self.rnd_opt = torch.optim.Adam(self.rnd.predictor.parameters(), lr=config.rnd_lr)
        self.hyperstate_norm, self.vae_error_norm = Normalizer(1), Normalizer(1)

    def _modules(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        return {
            **super()._modules(),
            "rnd": self.rnd,
            "rnd_opt": self.rnd_opt,
            "hyperstate_norm": self.hyperstate_norm,
            "vae_error_norm": self.vae_error_norm,
        }

    def bonus_weight(self) -> float:
        """The bonuses' annealing factor now: ``1 - iteration / iterations``, at least 0 (1 without ``anneal``)."""
        if not self.config.anneal:
            return 1.0
        return max(0.0, 1.0 - self.iteration / self.config.iterations)

    @torch.no_grad()
    def bonuses(
        self, batch: dict[str, torch.Tensor], mu: torch.Tensor, logvar: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The raw hyper-state novelty and VAE error of every transition, each ``(N, T)`` (0 past the end)."""
        obs, mask = batch["obs"], batch["mask"]
        actions = split_meta_obs(obs, self.encoder.action_dim)[1]
        state = markov_state(obs, self.encoder.action_dim, self.config.state_displacement)
        belief = torch.cat([mu, logvar], -1)
        novelty = self.rnd(torch.cat([state[:, 1:], belief[:, 1:]], -1))
        noise = torch.randn(mu[:, 1:].shape, generator=self.torch_rng)
        z = mu[:, 1:] + (0.5 * logvar[:, 1:]).exp() * noise
        predicted = self.reward_decoder(z, state[:, :-1], actions[:, 1:], state[:, 1:])[..., 0]
        return novelty * mask, (predicted - batch["rewards"]) ** 2 * mask

    def policy_rewards(
        self, batch: dict[str, torch.Tensor], mu: torch.Tensor, logvar: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """VariBAD's scaled env reward plus the weighted, scaled, annealed bonuses."""
        rewards, logs = super().policy_rewards(batch, mu, logvar)
        novelty, vae_error = self.bonuses(batch, mu, logvar)
        gamma, mask, weight = self.config.gamma, batch["mask"], self.bonus_weight()
        bonus = self.config.hyperstate_bonus * discounted_scale(novelty, mask, gamma, self.hyperstate_norm)
        bonus = bonus + self.config.vae_error_bonus * discounted_scale(vae_error, mask, gamma, self.vae_error_norm)
        valid = mask > 0
        logs.update(
            {
                "bonus/hyperstate": float(novelty[valid].mean()),
                "bonus/vae_error": float(vae_error[valid].mean()),
                "bonus/weight": weight,
                "bonus/added": float((weight * bonus)[valid].mean()),
            }
        )
        return rewards + weight * bonus, logs

    def after_update(self) -> dict[str, float]:
        """``rnd_updates`` steps of the novelty network, each on ``rnd_batch`` hyper-states: one random step of as
        many meta-episodes drawn from the buffer, their beliefs by the current encoder."""
        n = self.config.rnd_updates * self.config.rnd_batch
        batch = self.buffer.sample(self.rng, n)
        lengths = np.maximum(batch["mask"].sum(1).long().numpy(), 1)
        t = torch.from_numpy(self.rng.integers(1, lengths + 1))  # steps 1..length: after a transition
        rows = torch.arange(n)
        with torch.no_grad():
            mu, logvar = self.encoder(batch["obs"])
            state = markov_state(batch["obs"], self.encoder.action_dim, self.config.state_displacement)[rows, t]
            x = torch.cat([state, mu[rows, t], logvar[rows, t]], -1)
        losses = []
        for chunk in x.chunk(self.config.rnd_updates):
            loss = self.rnd(chunk).mean()
            self.rnd_opt.zero_grad()
            loss.backward()
            self.rnd_opt.step()
            losses.append(float(loss.detach()))
        return {"bonus/rnd_loss": float(np.mean(losses))}
