"""On-policy RL2: sb3-contrib ``RecurrentPPO`` over the meta-episode env (the option; the default is recurrent SAC).

The native vector env runs many copies through :class:`baselines.vec_env.SB3VecEnv`; RecurrentPPO zeroes its
LSTM state only when an env reports ``done``, which the meta-episode env does only at the meta-episode's end,
so the memory survives inner-episode boundaries. On sparse PointNav it tends to collapse to hovering near the start
(docs/measurements.md#rl2-ppo); it is kept, and scored, as the on-policy comparison.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecMonitor

import shiftbench
from baselines.agent import Agent, rollout
from baselines.fields import check_fields
from baselines.learner import Learner, make_envs, meta_spaces
from baselines.vec_env import SB3VecEnv

__all__ = ["PPOConfig", "RL2PPOAgent", "RecurrentPPOLearner"]


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of RecurrentPPO RL2 (per-suite defaults live in ``baselines.rl2.config``).

    LSTM 64 and 2 epochs: three times the throughput of LSTM 128 and 4 epochs (docs/measurements.md#rl2-ppo).
    """

    num_envs: int = 256
    total_timesteps: int = 3_000_000
    n_steps: int = 120  # one PointNav meta-episode per copy per rollout
    batch_size: int = 7680  # 64 sequences of 120 steps
    n_epochs: int = 2
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.01
    lstm_hidden_size: int = 64
    net_arch: tuple[int, ...] = (64,)
    torch_threads: int = 1

    def __post_init__(self) -> None:
        check_fields(self)


class RL2PPOAgent(Agent):
    """A RecurrentPPO policy as an :class:`Agent`: LSTM state from :meth:`reset` to the next reset.

    Args:
        policy: sb3-contrib's ``RecurrentActorCriticPolicy`` (or a ``RecurrentPPO``: both ``predict``).
        deterministic: act with the mode of the action distribution (scoring).
    """

    def __init__(self, policy, deterministic: bool = True) -> None:
        self.policy, self.deterministic = policy, deterministic
        self.state, self.starts = None, None

    def reset(self, n: int) -> None:
        self.state, self.starts = None, np.ones(n, dtype=bool)

    def act(self, obs: np.ndarray) -> np.ndarray:
        actions, self.state = self.policy.predict(
            obs, state=self.state, episode_start=self.starts, deterministic=self.deterministic
        )
        self.starts = np.zeros(len(obs), dtype=bool)
        return actions


class RecurrentPPOLearner(Learner):
    """On-policy RL2 on the copies of ``envs``: sb3-contrib's ``RecurrentPPO`` as a
    :class:`~baselines.learner.Learner`, one iteration being one rollout of ``n_steps`` per copy and its update.

    Args:
        suite: the suite (``"PointNav-OOS"``).
        envs: ``config.num_envs`` copies of its meta-episode env, autoreset ``SameStep`` (sb3's), seeded with
            ``seed`` (:class:`~baselines.vec_env.SB3VecEnv` adapts them, sb3's ``VecMonitor`` counts returns).
        config: hyperparameters.
        seed: seeds sb3 (torch, NumPy, the action space) and the envs.
    """

    name = "ppo"
    title = "RL2 (ppo)"
    config_class = PPOConfig
    autoreset_mode = "SameStep"
    unit = "step"

    def __init__(self, suite: str, envs: gym.vector.VectorEnv, config: PPOConfig, seed: int = 0) -> None:
        super().__init__(suite, envs, config, seed)
        torch.set_num_threads(config.torch_threads)
        self.model = RecurrentPPO(
            "MlpLstmPolicy",
            self._sb3_env(envs, seed),
            n_steps=config.n_steps,
            batch_size=config.batch_size,
            n_epochs=config.n_epochs,
            learning_rate=config.learning_rate,
            gamma=config.gamma,
            gae_lambda=config.gae_lambda,
            ent_coef=config.ent_coef,
            seed=seed,
            device="cpu",
            policy_kwargs=self._policy_kwargs(config),
            stats_window_size=max(100, 4 * config.num_envs),  # a rollout's ended meta-episodes, for its score
        )
        self.model.set_logger(Logger(folder=None, output_formats=[]))

    @staticmethod
    def _sb3_env(envs: gym.vector.VectorEnv, seed: int) -> VecMonitor:
        venv = SB3VecEnv(envs)
        venv.seed(seed)
        return VecMonitor(venv)

    def set_envs(self, envs: gym.vector.VectorEnv) -> None:
        super().set_envs(envs)
        self.model.set_env(self._sb3_env(envs, self.seed))

    @staticmethod
    def _policy_kwargs(config: PPOConfig) -> dict[str, Any]:
        return {"lstm_hidden_size": config.lstm_hidden_size, "net_arch": list(config.net_arch)}

    @property
    def progress(self) -> int:
        return int(self.model.num_timesteps)

    @property
    def total(self) -> int:
        return self.config.total_timesteps

    @property
    def env_steps(self) -> int:
        return int(self.model.num_timesteps)

    def train_iteration(self) -> dict[str, float]:
        """One rollout of ``n_steps`` on every copy, then PPO's ``n_epochs`` over it (sb3's ``learn`` for one
        rollout, its counters continued); ``rollout/score`` is eq. 14's mean over the meta-episodes that ended in
        it (NaN if none did), the losses are sb3's."""
        model = self.model
        if model.ep_info_buffer is not None:
            model.ep_info_buffer.clear()  # then it holds the meta-episodes that end in this rollout
        model.learn(self.config.n_steps * self.config.num_envs, reset_num_timesteps=False, log_interval=None)
        episodes, k = list(model.ep_info_buffer), self.suite.family.k
        logs = {key: float(value) for key, value in model.logger.name_to_value.items()}
        model.logger.dump(self.progress)  # clears what train() recorded (the logger writes nowhere)
        logs["rollout/score"] = float(np.mean([e["r"] for e in episodes])) / k if episodes else float("nan")
        return logs

    def agent(self, deterministic: bool = True) -> RL2PPOAgent:
        return RL2PPOAgent(self.model.policy, deterministic=deterministic)

    def policy_state(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.model.policy.state_dict().items()}

    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        self.model.policy.load_state_dict(state)

    @classmethod
    def policy_agent(cls, suite: str, config: PPOConfig, state: dict[str, torch.Tensor]) -> RL2PPOAgent:
        spaces = meta_spaces(shiftbench.suite(suite).versioned_name)
        policy = RecurrentActorCriticPolicy(*spaces, lambda _: config.learning_rate, **cls._policy_kwargs(config))
        policy.load_state_dict(state)
        return RL2PPOAgent(policy.eval(), deterministic=True)

    def warm_start(self, source: RecurrentPPOLearner) -> None:
        """Continue from ``source``'s policy and optimiser state (copies: ``source`` is left unchanged), with
        this learner's envs, counters and RNGs reseeded by its own seed."""
        if not isinstance(source, RecurrentPPOLearner):
            raise TypeError(f"a RecurrentPPO learner warm-starts from another, got {type(source).__name__}")
        self.model.set_parameters(copy.deepcopy(source.model.get_parameters()), exact_match=True, device="cpu")
        self.model.set_random_seed(self.seed)

    def fine_tune(self, split: str, iterations: int, meta_episodes: int, seed: int) -> tuple:
        """Test-time fine-tuning (appendix G): a copy of this learner on ``meta_episodes`` copies of ``split``,
        each iteration one meta-episode per copy and its update; this learner is left unchanged.

        Returns:
            ``(tuned, curve)``: the fine-tuned learner and the mean score of each iteration's meta-episodes.
        """
        config = replace(self.config, num_envs=meta_episodes, batch_size=meta_episodes * self.config.n_steps)
        envs = make_envs(self.suite.versioned_name, meta_episodes, split, self.autoreset_mode)
        tuned = RecurrentPPOLearner(self.suite.versioned_name, envs, config, seed=seed)
        tuned.warm_start(self)
        curve = [tuned.train_iteration()["rollout/score"] for _ in range(iterations)]
        return tuned, curve

    def dataset(self, n: int) -> dict[str, np.ndarray]:
        """``n`` meta-episodes of the stochastic policy on fresh train tasks (RecurrentPPO keeps no replay
        buffer), played ``config.num_envs`` at a time."""
        envs = make_envs(self.suite.versioned_name, self.config.num_envs, "train")
        rng, parts = np.random.default_rng(self.seed), []
        try:
            while sum(len(p["mask"]) for p in parts) < n:
                obs, _ = envs.reset(seed=int(rng.integers(2**31)))
                parts.append(rollout(self.agent(deterministic=False), envs, obs, record=True).transitions)
        finally:
            envs.close()
        keys = ("obs", "actions", "rewards", "mask")
        return {key: np.concatenate([p[key] for p in parts])[:n] for key in keys}

    def state_dict(self) -> dict[str, Any]:
        """sb3's parameters (policy, optimiser) and the step counter (a resume continues them, not the rollout
        buffer or the RNGs)."""
        return {"parameters": self.model.get_parameters(), "num_timesteps": self.model.num_timesteps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.set_parameters(state["parameters"], exact_match=True, device="cpu")
        self.model.num_timesteps = int(state["num_timesteps"])
