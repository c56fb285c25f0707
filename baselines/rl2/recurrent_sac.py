"""Off-policy RL2: recurrent SAC over whole meta-episodes (the paper's backbone, after pomdp-baselines).

One iteration collects one meta-episode on each of ``num_envs`` copies with the current stochastic actor, stores
them whole in a sequence replay buffer, then takes ``updates_per_iteration`` gradient steps on batches of whole
meta-episodes: the RNNs are unrolled from the meta-episode's first step, so the memory is trained end to end.
SAC's losses (Haarnoja et al. 2018) with twin critics, target critic (Polyak ``tau``) and an auto-tuned entropy
temperature; sb3's ``polyak_update`` does the target update.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
import pink
import torch
from stable_baselines3.common.utils import polyak_update

import shiftbench
from baselines.agent import Agent
from baselines.fields import check_fields
from baselines.learner import MetaEpisodeLearner, SequenceReplayBuffer
from baselines.rl2.networks import RecurrentActor, RecurrentCritic

__all__ = ["RL2Agent", "RecurrentSAC", "SACConfig", "SequenceReplayBuffer"]


@dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of recurrent SAC (defaults per suite and budget live in ``baselines.rl2.config``)."""

    num_envs: int = 32  # copies collecting, one meta-episode each per iteration
    iterations: int = 300
    updates_per_iteration: int = 20
    batch_size: int = 32  # meta-episodes per gradient step
    gamma: float = 0.9
    lr: float = 3e-4
    tau: float = 0.005
    init_alpha: float = 0.1  # initial entropy temperature (auto-tuned from there)
    hidden: int = 64
    layers: tuple[int, ...] = (64, 64)
    buffer_episodes: int = 10_000  # meta-episodes kept (also DiAMetR's trajectory dataset, appendix L)
    replay_window: int | None = None  # updates sample the newest this many of them (None: all that are kept)
    warmup_iterations: int = 2  # iterations of uniform random actions before the actor acts
    eval_every: int = 10  # iterations between evaluations on the train split's held-out tasks (0: never)
    torch_threads: int = 1  # small recurrent nets: one thread is as fast; run seeds in parallel instead
    cell: str | None = "lstm"  # "lstm", "gru", or None: the memoryless control (sees only the current observation)
    normalize_obs: bool = False  # standardise the env's observation by running statistics (sb3's VecNormalize)
    # exponent of the collection's action-noise spectrum, 1/f**noise_beta (0: white, independent per step, as
    # SAC; 1: pink, Eberhard et al. 2023): correlated noise moves a robot along curved paths instead of jittering
    noise_beta: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self)


class RL2Agent(Agent):
    """A trained recurrent actor as an :class:`Agent`: its GRU state lives from :meth:`reset` to the next reset.

    Sampled actions are ``tanh(mean + std * noise)``, the noise standard normal at every step: white (from
    ``generator``) or, given ``colored``, temporally correlated with a ``1/f**beta`` spectrum over the meta-episode
    (``pink.ColoredNoiseProcess``), which keeps SAC's per-step marginal and so its off-policy losses.

    Args:
        actor: the recurrent actor.
        deterministic: act with ``tanh(mean)`` (scoring) instead of sampling (collection).
        generator: torch generator for white noise.
        colored: ``(beta, horizon, rng)``: the spectrum's exponent (> 0), the steps of one meta-episode and the
            NumPy generator the noise is drawn from; one process per copy is drawn at each :meth:`reset`.
    """

    def __init__(
        self,
        actor: RecurrentActor,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        colored: tuple[float, int, np.random.Generator] | None = None,
    ):
        self.actor, self.deterministic, self.generator, self.colored = actor, deterministic, generator, colored
        self.state = self.noise = None

    def reset(self, n: int) -> None:
        self.state = self.noise = None  # the RNN's zero state; a fresh noise series

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        mean, log_std, self.state = self.actor(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(1), self.state)
        mean, log_std = mean[:, 0], log_std[:, 0]
        if self.deterministic:
            return torch.tanh(mean).numpy()
        if self.colored is None:
            noise = torch.randn(mean.shape, generator=self.generator)
        else:
            if self.noise is None:
                beta, horizon, rng = self.colored
                self.noise = pink.ColoredNoiseProcess(beta, (*mean.shape, horizon), rng=rng)
            noise = torch.as_tensor(self.noise.sample(), dtype=torch.float32)  # (n, action_dim)
        return torch.tanh(mean + log_std.exp() * noise).numpy()


class _UniformAgent(Agent):
    """Uniform random actions in ``[-1, 1]`` from ``rng``: recurrent SAC's warm-up iterations."""

    def __init__(self, rng: np.random.Generator, action_dim: int) -> None:
        self.rng, self.action_dim = rng, action_dim

    def reset(self, n: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1, 1, (len(obs), self.action_dim)).astype(np.float32)


class RecurrentSAC(MetaEpisodeLearner):
    """Off-policy RL2 on the copies of ``envs`` (a :class:`~baselines.learner.Learner`).

    Args:
        suite: the suite (``"PointNav-OOS"``).
        envs: ``config.num_envs`` copies of its meta-episode env, autoreset ``NextStep``
            (:func:`~baselines.learner.make_envs`: the train split; a test split when fine-tuning).
        config: hyperparameters.
        seed: seeds torch, the replay sampling and the envs.
    """

    name = "sac"
    title = "RL2 (sac)"
    config_class = SACConfig

    def __init__(self, suite: str, envs: gym.vector.VectorEnv, config: SACConfig, seed: int = 0) -> None:
        super().__init__(suite, envs, config, seed)
        family = self.suite.family
        obs_dim, action_dim = family.meta_obs_dim, family.action_dim
        self.actor = RecurrentActor(*self._net_args(self.suite, config))
        self.critic = RecurrentCritic(*self._net_args(self.suite, config))
        self.critic_target = RecurrentCritic(*self._net_args(self.suite, config))
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.full((1,), float(np.log(config.init_alpha)), requires_grad=True)
        self.target_entropy = -float(action_dim)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=config.lr)
        self.buffer = SequenceReplayBuffer(config.buffer_episodes, self.horizon, obs_dim, action_dim)

    @staticmethod
    def _net_args(suite, config: SACConfig) -> tuple:
        family = suite.family
        normalized = family.obs_dim if config.normalize_obs else 0
        return family.meta_obs_dim, family.action_dim, config.hidden, tuple(config.layers), config.cell, normalized

    # ----------------------------------------------------------------------------------------------- collect
    def collect(self) -> dict[str, float]:
        """One meta-episode per copy with the current actor (uniform actions during warm-up); fills the buffer
        and, with ``normalize_obs``, adds the observations of its valid steps to the networks' statistics."""
        if self.iteration < self.config.warmup_iterations:
            agent: Agent = _UniformAgent(self.rng, self.buffer.data["actions"].shape[-1])
        else:
            agent = self.agent(deterministic=False)
        episodes, result = self.collect_episodes(agent)
        if self.config.normalize_obs:
            seen = torch.from_numpy(episodes["obs"][:, :-1][episodes["mask"] > 0])  # (steps, meta_obs_dim)
            for net in (self.actor, self.critic, self.critic_target):
                net.normalizer.update(seen[:, : net.normalizer.mean.shape[0]])
        return {"rollout/score": float(result.scores.mean())}

    # -------------------------------------------------------------------------------------------------- update
    def update(self) -> dict[str, float]:
        """One SAC gradient step on a batch of whole meta-episodes."""
        batch = self.buffer.sample(self.rng, self.config.batch_size, self.config.replay_window)
        x, a, r = batch["obs"], batch["actions"], batch["rewards"]
        terminal, m = batch["terminals"], batch["mask"]
        alpha = self.log_alpha.exp().detach()
        weight = m / m.sum()

        mean, log_std, _ = self.actor(x)  # (B, T+1, A): one pass serves the target and the actor loss
        with torch.no_grad():
            a_next, logp_next = RecurrentActor.sample(mean[:, 1:].detach(), log_std[:, 1:].detach())
            q1_t, q2_t = self.critic_target.heads(self.critic_target.encode(x)[:, 1:], x[:, 1:], a_next)
            target = r + self.config.gamma * (1 - terminal) * (torch.min(q1_t, q2_t) - alpha * logp_next)
        h = self.critic.encode(x)
        q1, q2 = self.critic.heads(h[:, :-1], x[:, :-1], a)
        critic_loss = (((q1 - target) ** 2 + (q2 - target) ** 2) * weight).sum()
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()

        a_pi, logp = RecurrentActor.sample(mean[:, :-1], log_std[:, :-1])
        q1_pi, q2_pi = self.critic.heads(h[:, :-1].detach(), x[:, :-1], a_pi)
        actor_loss = ((alpha * logp - torch.min(q1_pi, q2_pi)) * weight).sum()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * ((logp.detach() + self.target_entropy) * weight).sum())
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.config.tau)
        return {
            "losses/critic": float(critic_loss.detach()),
            "losses/actor": float(actor_loss.detach()),
            "losses/alpha": float(alpha),
            "losses/entropy": float(-(logp.detach() * weight).sum()),
        }

    def train_iteration(self) -> dict[str, float]:
        """Collect, then update ``updates_per_iteration`` times; returns the iteration's logged values."""
        logs = self.collect()
        losses = [self.update() for _ in range(self.config.updates_per_iteration)]
        logs.update({key: float(np.mean([loss[key] for loss in losses])) for key in losses[0]})
        self.iteration += 1
        return logs

    def fine_tune_config(self, iterations: int, meta_episodes: int) -> SACConfig:
        """Test-time fine-tuning (appendix G): ``meta_episodes`` copies of the split, ``updates_per_iteration``
        SAC steps after each iteration's collection, on the trained replay buffer with the split's meta-episodes
        added (:meth:`fine_tune_start`)."""
        return replace(self.config, num_envs=meta_episodes)

    def fine_tune_start(self, source: RecurrentSAC) -> None:
        """The trained networks, temperature and optimiser states (:meth:`warm_start`) and a copy of the trained
        replay buffer: updates on the split's 25 to 250 meta-episodes alone overfit the critic, and on WindNav v1
        the fine-tuned policy then loses the target on some splits (docs/measurements.md#rl2-fine-tuning)."""
        self.warm_start(source)
        self.buffer.load_state_dict(source.buffer.state_dict())  # copies of its arrays

    def warm_start(self, source: RecurrentSAC) -> None:
        """Continue from ``source``'s networks, temperature and optimiser states, with this learner's own (empty)
        replay buffer, envs and RNGs; no random warm-up iterations, since the policy is already trained."""
        if not isinstance(source, RecurrentSAC):
            raise TypeError(f"a recurrent-SAC learner warm-starts from another, got {type(source).__name__}")
        for name in ("actor", "critic", "critic_target", "actor_opt", "critic_opt", "alpha_opt"):
            # an optimiser's load_state_dict keeps the tensors it is given: copy them, or training this
            # learner would move the source's Adam moments too
            getattr(self, name).load_state_dict(copy.deepcopy(getattr(source, name).state_dict()))
        with torch.no_grad():
            self.log_alpha.copy_(source.log_alpha)
        self.iteration = self.config.warmup_iterations

    def agent(self, deterministic: bool = True) -> RL2Agent:
        """The current actor as an agent (deterministic: the scoring agent; else :attr:`config`'s noise)."""
        if deterministic:
            return RL2Agent(self.actor)
        beta = self.config.noise_beta
        colored = (beta, self.horizon, self.rng) if beta > 0 else None
        return RL2Agent(self.actor, deterministic=False, generator=self.torch_rng, colored=colored)

    def policy_state(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.actor.state_dict().items()}

    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        self.actor.load_state_dict(state)

    @classmethod
    def policy_agent(cls, suite: str, config: SACConfig, state: dict[str, torch.Tensor]) -> RL2Agent:
        actor = RecurrentActor(*cls._net_args(shiftbench.suite(suite), config))
        actor.load_state_dict(state)
        return RL2Agent(actor.eval(), deterministic=True)

    # ------------------------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs to continue exactly: networks, optimisers, buffer, RNGs, counters."""
        return {
            "suite": self.suite.versioned_name,
            "config": asdict(self.config),
            "seed": self.seed,
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "buffer": self.buffer.state_dict(),
            **self.rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iteration, self.env_steps = state["iteration"], state["env_steps"]
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.buffer.load_state_dict(state["buffer"])
        self.load_rng_state(state)
