"""VariBAD's learner: PPO on the state and the belief, the belief's VAE trained beside it on recent meta-episodes.

One iteration plays one meta-episode on every copy (the belief starts at the prior and is never reset inside
it), runs PPO on it (GAE; the meta-episode's end is the end of the task: no bootstrap), then ``vae_updates``
ELBO steps (:mod:`baselines.varibad.vae`) on meta-episodes drawn from the newest ``vae_buffer``. The policy's
loss does not reach the encoder: the beliefs it learns from are recomputed, detached, from the encoder that
played them. :class:`~baselines.hyperx.learner.HyperXLearner` adds its bonuses through
:meth:`VariBADLearner.policy_rewards` and :meth:`VariBADLearner.after_update`.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from baselines.agent import Agent
from baselines.learner import MetaEpisodeLearner, SequenceReplayBuffer
from baselines.normalizer import Normalizer
from baselines.varibad.config import VariBADConfig
from baselines.varibad.networks import BeliefEncoder, BeliefPolicy, Decoder, markov_state, markov_state_dim
from baselines.varibad.vae import elbo_loss

__all__ = ["VariBADAgent", "VariBADLearner", "discounted_scale"]


class VariBADAgent(Agent):
    """A VariBAD policy as an :class:`Agent`: the encoder's belief, from the prior at :meth:`reset` on, and the
    policy's action for the state (:func:`~baselines.varibad.networks.markov_state`, with ``displacement``) and
    the belief (its mean: deterministic; else a sample, which the env clips).
    """

    def __init__(
        self, encoder: BeliefEncoder, policy: BeliefPolicy, deterministic: bool = True,
        generator: torch.Generator | None = None, displacement: bool = False,
    ) -> None:  # fmt: skip
        self.encoder, self.policy, self.deterministic, self.generator = encoder, policy, deterministic, generator
        self.displacement = displacement
        self.h, self.last = None, None

    def reset(self, n: int) -> None:
        self.h, self.last = None, None

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(obs, dtype=torch.float32)
        if self.h is None:  # the meta-episode's first observation: the prior
            mu, logvar, self.h = self.encoder.prior(len(x))
            self.last = x
        else:
            mu, logvar, self.h = self.encoder.step(x, self.h)
        window = torch.stack([self.last, x], 1) if self.displacement else x.unsqueeze(1)  # (n, 2 or 1, D+A+2)
        state = markov_state(window, self.encoder.action_dim, self.displacement)[:, -1]
        self.last = x
        mean, _ = self.policy(state, torch.cat([mu, logvar], -1))
        if self.deterministic:
            return mean.numpy()
        noise = torch.randn(mean.shape, generator=self.generator)
        return (mean + self.policy.log_std.exp() * noise).numpy()


def discounted_scale(rewards: torch.Tensor, mask: torch.Tensor, gamma: float, norm: Normalizer) -> torch.Tensor:
    """``rewards (N, T)`` divided by the running standard deviation of their discounted return (sb3's
    ``VecNormalize`` for rewards; ``norm`` is updated with this batch's returns first)."""
    returns, running = torch.zeros_like(rewards), torch.zeros(len(rewards))
    for t in range(rewards.shape[1]):
        running = gamma * running + rewards[:, t]
        returns[:, t] = running
    norm.update(returns[mask > 0].unsqueeze(-1))
    return rewards / norm.std()


def _load_policy(state: dict[str, torch.Tensor], encoder: BeliefEncoder, policy: BeliefPolicy) -> None:
    """Set ``encoder`` and ``policy`` to a :meth:`VariBADLearner.policy_state` (``encoder.*``, ``policy.*``)."""
    for prefix, module in (("encoder.", encoder), ("policy.", policy)):
        module.load_state_dict({k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)})


class VariBADLearner(MetaEpisodeLearner):
    """VariBAD on the copies of ``envs`` (a :class:`~baselines.learner.Learner`).

    Args:
        suite: the suite (``"PointNav-OOS"``).
        envs: ``config.num_envs`` copies of its meta-episode env, autoreset ``NextStep``.
        config: hyperparameters.
        seed: seeds torch, the VAE's sampling and the envs.
    """

    name = "varibad"
    title = "VariBAD"
    config_class = VariBADConfig

    def __init__(self, suite: str, envs: gym.vector.VectorEnv, config: VariBADConfig, seed: int = 0) -> None:
        super().__init__(suite, envs, config, seed)
        family = self.suite.family
        self.encoder, self.policy = self._policy_nets(self.suite, config)
        s, a, latent = markov_state_dim(family.obs_dim, config.state_displacement), family.action_dim, config.latent_dim
        self.reward_decoder = Decoder(latent + 2 * s + a, config.decoder_layers, 1)
        self.state_decoder = None
        if config.decode_state:
            self.state_decoder = Decoder(latent + s + a, config.decoder_layers, family.obs_dim)
        vae_params = [*self.encoder.parameters(), *self.reward_decoder.parameters()]
        if self.state_decoder is not None:
            vae_params += list(self.state_decoder.parameters())
        self.vae_opt = torch.optim.Adam(vae_params, lr=config.vae_lr)
        self.policy_opt = torch.optim.Adam(self.policy.parameters(), lr=config.lr, eps=1e-8)
        self.return_norm = Normalizer(1)
        self.buffer = SequenceReplayBuffer(config.vae_buffer, self.horizon, family.meta_obs_dim, a)

    @staticmethod
    def _policy_nets(suite, config: VariBADConfig) -> tuple[BeliefEncoder, BeliefPolicy]:
        family = suite.family
        a, latent = family.action_dim, config.latent_dim
        encoder = BeliefEncoder(
            family.obs_dim + 1,
            a,
            latent,
            config.state_embed,
            config.action_embed,
            config.reward_embed,
            config.gru_hidden,
        )
        s = markov_state_dim(family.obs_dim, config.state_displacement)
        return encoder, BeliefPolicy(s, 2 * latent, a, config.embed_dim, config.policy_layers)

    def _modules(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        """What a checkpoint and a warm start carry, by name."""
        modules = {
            "encoder": self.encoder,
            "reward_decoder": self.reward_decoder,
            "policy": self.policy,
            "return_norm": self.return_norm,
            "vae_opt": self.vae_opt,
            "policy_opt": self.policy_opt,
        }
        if self.state_decoder is not None:
            modules["state_decoder"] = self.state_decoder
        return modules

    # ----------------------------------------------------------------------------------------------- collect
    def collect(self) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """One meta-episode per copy with the stochastic policy (:meth:`collect_episodes`); the buffer keeps
        them."""
        episodes, result = self.collect_episodes(self.agent(deterministic=False))
        logs = {"rollout/score": float(result.scores.mean())}
        for i, value in enumerate(result.inner_returns.mean(axis=0)):
            logs[f"rollout/inner_return_{i + 1}"] = float(value)
        return episodes, logs

    # -------------------------------------------------------------------------------------------------- PPO
    def policy_rewards(
        self, batch: dict[str, torch.Tensor], mu: torch.Tensor, logvar: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The rewards PPO maximises, ``(N, T)``: the env's, scaled by their discounted return's running
        standard deviation and clipped to [-10, 10] (HyperX adds its bonuses); and what to log of them."""
        scaled = discounted_scale(batch["rewards"], batch["mask"], self.config.gamma, self.return_norm)
        return torch.clamp(scaled, -10, 10), {}

    def _ppo_batch(self, episodes: dict[str, np.ndarray]) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        """The valid steps of ``episodes`` as PPO's samples: state, belief, action, log-probability, value,
        advantage (GAE, normalised over the batch) and return."""
        batch = {k: torch.from_numpy(v) for k, v in episodes.items()}
        obs, mask, cfg = batch["obs"], batch["mask"], self.config
        with torch.no_grad():
            mu, logvar = self.encoder(obs)
            belief = torch.cat([mu, logvar], -1)
            state = markov_state(obs, self.encoder.action_dim, cfg.state_displacement)
            mean, value = self.policy(state, belief)
            logp = self.policy.distribution(mean[:, :-1]).log_prob(batch["actions"]).sum(-1)
            rewards, logs = self.policy_rewards(batch, mu, logvar)
            advantages, last = torch.zeros_like(rewards), torch.zeros(len(rewards))
            for t in reversed(range(rewards.shape[1])):
                going = mask[:, t + 1] if t + 1 < rewards.shape[1] else torch.zeros(len(rewards))
                delta = rewards[:, t] + cfg.gamma * value[:, t + 1] * going - value[:, t]
                last = delta + cfg.gamma * cfg.gae_lambda * going * last
                advantages[:, t] = last
            returns = advantages + value[:, :-1]
        valid = mask > 0
        adv = advantages[valid]
        samples = {
            "state": state[:, :-1][valid],
            "belief": belief[:, :-1][valid],
            "actions": batch["actions"][valid],
            "logp": logp[valid],
            "value": value[:, :-1][valid],
            "advantage": (adv - adv.mean()) / (adv.std() + 1e-8),
            "return": returns[valid],
        }
        return samples, logs

    def _ppo_update(self, samples: dict[str, torch.Tensor]) -> dict[str, float]:
        """PPO's clipped surrogate, a clipped Huber value loss and the entropy bonus, ``ppo_epochs`` passes of
        ``minibatches`` minibatches; then the policy's input statistics take in this batch."""
        cfg, n = self.config, len(samples["logp"])
        stats: dict[str, list[float]] = {"policy": [], "value": [], "entropy": [], "approx_kl": [], "clip_fraction": []}
        for _ in range(cfg.ppo_epochs):
            order = torch.randperm(n, generator=self.torch_rng)
            for rows in order.chunk(cfg.minibatches):
                mean, value = self.policy(samples["state"][rows], samples["belief"][rows])
                dist = self.policy.distribution(mean)
                logp = dist.log_prob(samples["actions"][rows]).sum(-1)
                ratio = (logp - samples["logp"][rows]).exp()
                adv = samples["advantage"][rows]
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
                old, target = samples["value"][rows], samples["return"][rows]
                clipped = old + (value - old).clamp(-cfg.clip, cfg.clip)
                huber = nn.functional.smooth_l1_loss
                value_loss = torch.max(huber(value, target, reduction="none"), huber(clipped, target, reduction="none"))
                entropy = dist.entropy().sum(-1).mean()
                loss = policy_loss + cfg.value_coef * value_loss.mean() - cfg.entropy_coef * entropy
                self.policy_opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.max_grad_norm)
                self.policy_opt.step()
                with torch.no_grad():
                    stats["policy"].append(float(policy_loss))
                    stats["value"].append(float(value_loss.mean()))
                    stats["entropy"].append(float(entropy))
                    stats["approx_kl"].append(float((samples["logp"][rows] - logp).mean()))
                    stats["clip_fraction"].append(float(((ratio - 1).abs() > cfg.clip).float().mean()))
        self.policy.update_normalizers(samples["state"], samples["belief"])
        return {f"losses/{k}": float(np.mean(v)) for k, v in stats.items()}

    # -------------------------------------------------------------------------------------------------- VAE
    def vae_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """The negative ELBO of ``batch`` (:func:`~baselines.varibad.vae.elbo_loss` with this config)."""
        cfg = self.config
        return elbo_loss(
            self.encoder, self.reward_decoder, self.state_decoder, batch, self.torch_rng,
            cfg.elbo_subsample, cfg.decode_subsample, cfg.kl_weight, cfg.state_displacement,
        )  # fmt: skip

    def _vae_update(self) -> dict[str, float]:
        logs: list[dict[str, float]] = []
        for _ in range(self.config.vae_updates):
            loss, parts = self.vae_loss(self.buffer.sample(self.rng, self.config.vae_batch))
            self.vae_opt.zero_grad()
            loss.backward()
            self.vae_opt.step()
            logs.append({"vae/loss": float(loss.detach()), **parts})
        return {key: float(np.mean([d[key] for d in logs])) for key in logs[0]}

    def after_update(self) -> dict[str, float]:
        """Work after the iteration's PPO and VAE updates (HyperX: its novelty network's); what to log."""
        return {}

    def train_iteration(self) -> dict[str, float]:
        """Collect, PPO on the meta-episodes, VAE updates; returns the iteration's logged values."""
        episodes, logs = self.collect()
        samples, reward_logs = self._ppo_batch(episodes)
        logs.update(reward_logs)
        logs.update(self._ppo_update(samples))
        logs.update(self._vae_update())
        logs.update(self.after_update())
        self.iteration += 1
        return logs

    # ------------------------------------------------------------------------------------------ the policy
    def agent(self, deterministic: bool = True) -> VariBADAgent:
        generator = None if deterministic else self.torch_rng
        return VariBADAgent(
            self.encoder, self.policy, deterministic, generator, displacement=self.config.state_displacement
        )

    def policy_state(self) -> dict[str, torch.Tensor]:
        """The encoder's and the policy's tensors (``encoder.*``, ``policy.*``): what acting needs."""
        state = {f"encoder.{k}": v.clone() for k, v in self.encoder.state_dict().items()}
        state.update({f"policy.{k}": v.clone() for k, v in self.policy.state_dict().items()})
        return state

    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        _load_policy(state, self.encoder, self.policy)

    @classmethod
    def policy_agent(cls, suite: str, config: VariBADConfig, state: dict[str, torch.Tensor]) -> VariBADAgent:
        import shiftbench

        encoder, policy = cls._policy_nets(shiftbench.suite(suite), config)
        _load_policy(state, encoder, policy)
        return VariBADAgent(encoder.eval(), policy.eval(), displacement=config.state_displacement)

    def warm_start(self, source: VariBADLearner) -> None:
        """Continue from ``source``'s networks, statistics, optimiser states and iteration count (HyperX's
        annealed bonuses go on from where they were), with this learner's own buffer, envs and RNGs."""
        if not isinstance(source, type(self)):
            raise TypeError(f"a {self.title} learner warm-starts from another, got {type(source).__name__}")
        theirs = source._modules()
        for name, module in self._modules().items():
            # an optimiser's load_state_dict keeps the tensors it is given: copy them, or training this
            # learner would move the source's Adam moments too
            module.load_state_dict(copy.deepcopy(theirs[name].state_dict()))
        self.iteration = source.iteration

    def fine_tune_config(self, iterations: int, meta_episodes: int) -> VariBADConfig:
        """Test-time fine-tuning (the protocol of appendix G) trains PPO and the VAE on the split's meta-episodes
        alone (its VAE buffer holds only them)."""
        return replace(
            self.config,
            num_envs=meta_episodes,
            vae_buffer=iterations * meta_episodes,
            vae_batch=min(self.config.vae_batch, meta_episodes),
            minibatches=min(self.config.minibatches, meta_episodes),
        )

    # ------------------------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs to continue exactly: networks, statistics, optimisers, buffer, RNGs,
        counters."""
        return {
            "suite": self.suite.versioned_name,
            "config": asdict(self.config),
            "seed": self.seed,
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            **{name: module.state_dict() for name, module in self._modules().items()},
            "buffer": self.buffer.state_dict(),
            **self.rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iteration, self.env_steps = int(state["iteration"]), int(state["env_steps"])
        for name, module in self._modules().items():
            module.load_state_dict(state[name])
        self.buffer.load_state_dict(state["buffer"])
        self.load_rng_state(state)
