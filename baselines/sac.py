"""SAC (stable-baselines3's, the library itself) on single tasks of a split: Fig. 16's "SAC scratch" and "SAC
finetune", the cost of learning a shifted task without meta-learning.

"Scratch" trains a fresh SAC on one task; "finetune" starts from a SAC pre-trained on the train split's task
distribution (a memoryless policy over all train tasks) and trains it on the one task. Each plays the suite's
meta-episode env with its task fixed at every reset (:class:`FixedTask`), ``num_envs`` copies at a time, and is
scored every ``eval_every`` env steps by one deterministic meta-episode on that task (eq. 14). DiAMetR's
test-time budget (appendix G: 10 x 25 meta-episodes, 30k steps on PointNav) marks the same axis in the figure of
``benchmarks/sac_single_task.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import shiftbench
from baselines.fields import check_fields
from baselines.progress import Progress

__all__ = ["FixedTask", "SingleTaskSACConfig", "learning_curve", "pretrain"]


class FixedTask(gym.Wrapper):
    """The meta-episode env with ``task`` at every reset (the options' task replaced)."""

    def __init__(self, env: gym.Env, task: np.ndarray) -> None:
        super().__init__(env)
        self.task = np.asarray(task, dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self.env.reset(seed=seed, options={**(options or {}), "task": self.task})


@dataclass(frozen=True)
class SingleTaskSACConfig:
    """sb3 SAC's settings for Fig. 16: ``num_envs`` copies per step and one gradient step per vector step (one per
    ``num_envs`` env steps, where sb3's default takes one per env step), so that a curve of ``steps`` fits a
    2-core machine."""

    num_envs: int = 8
    steps: int = 60_000  # env steps per task
    eval_every: int = 3_000
    pretrain_steps: int = 120_000  # "finetune": env steps on the train split first
    net_arch: tuple[int, ...] = (64, 64)
    learning_rate: float = 3e-4
    batch_size: int = 256
    gradient_steps: int = 1
    learning_starts: int = 1_000
    gamma: float = 0.99
    torch_threads: int = 1

    def __post_init__(self) -> None:
        check_fields(self)


def _vec(suite: str, split: str, task: np.ndarray | None, n: int) -> DummyVecEnv:
    env_id = shiftbench.suite(suite).env_id

    def make() -> gym.Env:
        env = gym.make(env_id, split=split)
        return env if task is None else FixedTask(env, task)

    return DummyVecEnv([make] * n)


def _sac(env: DummyVecEnv, config: SingleTaskSACConfig, seed: int) -> SAC:
    torch.set_num_threads(config.torch_threads)
    return SAC(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        batch_size=config.batch_size,
        gradient_steps=config.gradient_steps,
        learning_starts=config.learning_starts,
        gamma=config.gamma,
        policy_kwargs={"net_arch": list(config.net_arch)},
        seed=seed,
        device="cpu",
    )


def pretrain(suite: str, config: SingleTaskSACConfig, seed: int = 0, progress: bool = False) -> SAC:
    """A SAC trained ``pretrain_steps`` on the train split's tasks (a new task at every reset)."""
    model = _sac(_vec(suite, "train", None, config.num_envs), config, seed)
    model.learn(config.pretrain_steps, progress_bar=progress)
    return model


def learning_curve(
    suite: str,
    split: str,
    task: np.ndarray,
    config: SingleTaskSACConfig,
    seed: int = 0,
    start: SAC | None = None,
    progress: bool = False,
) -> list[tuple[int, float]]:
    """``(env steps, score)`` of SAC on one ``task`` of ``split``, every ``eval_every`` steps from 0 to ``steps``:
    from scratch, or from ``start``'s networks (its replay buffer is not carried over; ``start`` is unchanged).
    The score is eq. 14's: the return of one deterministic meta-episode over its ``k`` inner episodes."""
    s = shiftbench.suite(suite)
    model = _sac(_vec(suite, split, task, config.num_envs), config, seed)
    if start is not None:
        model.set_parameters(start.get_parameters(), exact_match=True, device="cpu")
    evaluation = Monitor(FixedTask(gym.make(s.env_id, split=split), task))
    bar = Progress(config.steps, f"SAC on {suite} {split}", "step", enabled=progress, every_s=10)

    def score() -> float:
        mean, _ = evaluate_policy(model, evaluation, n_eval_episodes=1, deterministic=True)
        return float(mean) / s.family.k

    curve = [(0, score())]
    while model.num_timesteps < config.steps:
        before = model.num_timesteps
        model.learn(config.eval_every, reset_num_timesteps=False)
        curve.append((int(model.num_timesteps), score()))
        bar.update(model.num_timesteps - before, score=curve[-1][1])
    bar.close()
    evaluation.close()
    model.get_env().close()
    return curve
