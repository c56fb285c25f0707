"""On-policy RL2: sb3-contrib ``RecurrentPPO`` over the meta-episode env (the option; the default is recurrent SAC).

The native vector env runs many copies through :class:`baselines.vec_env.SB3VecEnv`; RecurrentPPO zeroes its
LSTM state only when an env reports ``done``, which the meta-episode env does only at the meta-episode's end,
so the memory survives inner-episode boundaries. Measured on sparse PointNav (issue 4): it tends to collapse to
hovering near the start; it is kept, and scored, as the on-policy comparison.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecMonitor

import shiftbench
from baselines.agent import Agent
from baselines.checkpoint import Interrupted, StopRequest
from baselines.fields import check_fields
from baselines.vec_env import SB3VecEnv

__all__ = ["PPOConfig", "RL2PPOAgent", "learn", "load_ppo_state", "make_ppo", "ppo_envs"]


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of RecurrentPPO RL2 (per-suite defaults live in ``baselines.rl2.config``).

    LSTM 64 and 2 epochs: 21k env steps/s here against 6.7-7.2k for LSTM 128 and 4 epochs (measured side by side,
    PointNav-OOS, 256 copies, one thread); on sparse PointNav both hover near the start (issue 4's note).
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


def ppo_envs(suite: str, num_envs: int, split: str = "train", seed: int | None = None) -> VecMonitor:
    """The sb3 vector env of ``suite``: native copies through the adapter (2-D nav), else sb3's subprocesses."""
    s = shiftbench.suite(suite)
    if s.family.physics_entry_point is not None:
        venv = SB3VecEnv(
            gym.make_vec(
                s.env_id,
                num_envs=num_envs,
                vectorization_mode="vector_entry_point",
                autoreset_mode="SameStep",
                split=split,
            )
        )
    else:
        from stable_baselines3.common.vec_env import SubprocVecEnv

        venv = SubprocVecEnv([lambda: gym.make(s.env_id, split=split) for _ in range(num_envs)])
    venv.seed(seed)
    return VecMonitor(venv)


def make_ppo(suite: str, config: PPOConfig, seed: int, split: str = "train") -> RecurrentPPO:
    """A fresh RecurrentPPO learner on ``suite``'s ``split``."""
    torch.set_num_threads(config.torch_threads)
    return RecurrentPPO(
        "MlpLstmPolicy",
        ppo_envs(suite, config.num_envs, split, seed),
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        learning_rate=config.learning_rate,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        ent_coef=config.ent_coef,
        seed=seed,
        device="cpu",
        policy_kwargs={"lstm_hidden_size": config.lstm_hidden_size, "net_arch": list(config.net_arch)},
    )


class RL2PPOAgent(Agent):
    """A RecurrentPPO policy as an :class:`Agent`: LSTM state from :meth:`reset` to the next reset."""

    def __init__(self, model: RecurrentPPO, deterministic: bool = True) -> None:
        self.model, self.deterministic = model, deterministic
        self.state, self.starts = None, None

    def reset(self, n: int) -> None:
        self.state, self.starts = None, np.ones(n, dtype=bool)

    def act(self, obs: np.ndarray) -> np.ndarray:
        actions, self.state = self.model.predict(
            obs, state=self.state, episode_start=self.starts, deterministic=self.deterministic
        )
        self.starts = np.zeros(len(obs), dtype=bool)
        return actions


def load_ppo_state(model: RecurrentPPO, state: dict[str, Any]) -> None:
    """Restore a checkpoint's ``{"parameters": model.get_parameters(), "num_timesteps": int}`` into ``model``."""
    model.set_parameters(state["parameters"], exact_match=True, device="cpu")
    model.num_timesteps = int(state["num_timesteps"])


class CheckpointEvery(BaseCallback):
    """Call ``save(model)`` every ``seconds`` of training; stop training (after a save) once ``stop`` is requested."""

    def __init__(self, save: Callable[[RecurrentPPO], None], seconds: float, stop: StopRequest) -> None:
        super().__init__()
        self.save, self.seconds, self.stop = save, seconds, stop
        self._last = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self._last >= self.seconds:
            self.save(self.model)
            self._last = time.perf_counter()
        return not self.stop.requested


def learn(
    model: RecurrentPPO,
    total_timesteps: int,
    log_dir: pathlib.Path,
    save: Callable[[RecurrentPPO], None],
    checkpoint_every_s: float,
    progress: bool,
) -> RecurrentPPO:
    """Train ``model`` up to ``total_timesteps`` in all (continuing its counter), logging, and checkpointing with
    ``save(model)`` every ``checkpoint_every_s`` seconds and at the end."""
    model.set_logger(configure(str(log_dir), ["csv", "tensorboard"]))
    remaining = total_timesteps - model.num_timesteps
    with StopRequest() as stop:
        if remaining > 0:
            model.learn(
                remaining,
                callback=CheckpointEvery(save, checkpoint_every_s, stop),
                reset_num_timesteps=False,
                progress_bar=progress,
            )
        save(model)
    if stop.requested and model.num_timesteps < total_timesteps:
        raise Interrupted(f"stopped at step {model.num_timesteps} of {total_timesteps}, checkpoint saved")
    return model
