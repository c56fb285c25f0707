"""The learner interface that training runs, scoring, fine-tuning and DiAMetR's members call: RL2 on its two
backbones (recurrent SAC, RecurrentPPO), VariBAD and HyperX.

A :class:`Learner` takes the vector env it collects on, as stable-baselines3's algorithms do, so that a caller
decides where its tasks come from (the train split, a test split when fine-tuning, a DiAMetR member's imagined
tasks). :func:`make_learner` builds one by name (:data:`LEARNERS`); :func:`make_envs` builds the envs it collects
on by default; :func:`policy_agent` rebuilds a saved policy (a family member) as a scoring agent without a learner.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

import shiftbench
from baselines.agent import Agent
from baselines.rl2 import BACKBONES

__all__ = ["LEARNERS", "Learner", "learner_class", "learner_config", "make_envs", "make_learner", "policy_agent"]

#: Every learner by name: RL2's backbones, then the methods that have one learner each.
LEARNERS = (*BACKBONES, "varibad", "hyperx")


def make_envs(
    suite: str, num_envs: int, split: str = "train", autoreset_mode: str = "NextStep"
) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``suite``'s meta-episode env on ``split``: the native vector env where the suite has
    one (2-D navigation), else Gymnasium's subprocess vector env (MuJoCo)."""
    s = shiftbench.suite(suite)
    if s.family.physics_entry_point is not None:
        return gym.make_vec(
            s.env_id,
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            split=split,
            autoreset_mode=autoreset_mode,
        )
    vector_kwargs = {"autoreset_mode": gym.vector.AutoresetMode(autoreset_mode)}
    return gym.make_vec(
        s.env_id, num_envs=num_envs, vectorization_mode="async", split=split, vector_kwargs=vector_kwargs
    )


class Learner(ABC):
    """A meta-RL learner on the copies of ``envs``.

    Attributes:
        name: its name in :data:`LEARNERS`, the key of its hyperparameters in a run's ``config.json``.
        title: how progress bars and messages name it (``RL2 (sac)``, ``VariBAD``).
        config_class: the dataclass of its hyperparameters.
        autoreset_mode: the autoreset mode its envs must use (Gymnasium's ``NextStep``; sb3's ``SameStep``).
        unit: what :attr:`progress` and :attr:`total` count (``iteration``, ``step``).
        suite: the suite it learns.
        config: its hyperparameters (``SACConfig`` or ``PPOConfig``).
        seed: seeds its networks, its sampling and its envs.
        envs: the copies it collects on.
        env_steps: steps collected so far, over all copies.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    config_class: ClassVar[type]
    autoreset_mode: ClassVar[str] = "NextStep"
    unit: ClassVar[str] = "iteration"
    env_steps: int

    def __init__(self, suite: str, envs: gym.vector.VectorEnv, config: Any, seed: int) -> None:
        self.suite, self.envs, self.config, self.seed = shiftbench.suite(suite), envs, config, seed
        self._check_envs(envs)

    def _check_envs(self, envs: gym.vector.VectorEnv) -> None:
        if envs.num_envs != self.config.num_envs:
            raise ValueError(f"envs must have config.num_envs = {self.config.num_envs} copies, got {envs.num_envs}")
        mode = envs.metadata.get("autoreset_mode")
        if mode is not None and gym.vector.AutoresetMode(mode) != gym.vector.AutoresetMode(self.autoreset_mode):
            raise ValueError(f"envs must use autoreset_mode={self.autoreset_mode} ({self.name}), got {mode}")

    def set_envs(self, envs: gym.vector.VectorEnv) -> None:
        """Collect on ``envs`` from the next iteration on (as sb3's ``set_env``); the old envs are closed."""
        self._check_envs(envs)
        self.envs.close()
        self.envs = envs

    @property
    @abstractmethod
    def progress(self) -> int:
        """Training done, in the unit of :attr:`total` (iterations for SAC, env steps for PPO)."""

    @property
    @abstractmethod
    def total(self) -> int:
        """The training budget of :attr:`config`, in the unit of :attr:`progress`."""

    @property
    def finished(self) -> bool:
        return self.progress >= self.total

    @abstractmethod
    def train_iteration(self) -> dict[str, float]:
        """Collect on :attr:`envs` and update once; the logged values, ``rollout/score`` (eq. 14's mean) among them."""

    @abstractmethod
    def agent(self, deterministic: bool = True) -> Agent:
        """The current policy as an :class:`Agent` (deterministic: scoring)."""

    @abstractmethod
    def policy_state(self) -> dict[str, torch.Tensor]:
        """The policy's tensors: what :func:`policy_agent` rebuilds a scoring agent from."""

    @abstractmethod
    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        """Set the policy to one of :meth:`policy_state`'s."""

    @abstractmethod
    def warm_start(self, source: Learner) -> None:
        """Continue from ``source``'s networks and optimiser states (``source`` is left unchanged), with this
        learner's own envs, data and RNGs."""

    @abstractmethod
    def fine_tune(self, split: str, iterations: int, meta_episodes: int, seed: int) -> tuple[Learner, list[float]]:
        """Test-time fine-tuning (appendix G): a copy of this learner trained ``iterations`` times on
        ``meta_episodes`` fresh meta-episodes of ``split``; returns it and each iteration's mean score."""

    @abstractmethod
    def dataset(self, n: int) -> dict[str, np.ndarray]:
        """``n`` meta-episodes of the trained policy on the train split (DiAMetR's stage 1): ``obs (N, T+1, D)``,
        ``actions (N, T, A)``, ``rewards (N, T)``, ``mask (N, T)``."""

    @abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs (tensors and plain containers only: :mod:`baselines.checkpoint`)."""

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict`."""

    @classmethod
    @abstractmethod
    def policy_agent(cls, suite: str, config: Any, state: dict[str, torch.Tensor]) -> Agent:
        """A deterministic scoring agent of :meth:`policy_state`'s ``state``, built without envs or a learner."""

    def close(self) -> None:
        """Close :attr:`envs`."""
        self.envs.close()


def learner_class(name: str) -> type[Learner]:
    """The :class:`Learner` named ``name`` (a ValueError naming :data:`LEARNERS` otherwise)."""
    if name == "sac":
        from baselines.rl2.recurrent_sac import RecurrentSAC

        return RecurrentSAC
    if name == "ppo":
        from baselines.rl2.ppo import RecurrentPPOLearner

        return RecurrentPPOLearner
    if name == "varibad":
        from baselines.varibad.learner import VariBADLearner

        return VariBADLearner
    if name == "hyperx":
        from baselines.hyperx.learner import HyperXLearner

        return HyperXLearner
    raise ValueError(f"learner must be one of {', '.join(LEARNERS)}, got {name!r}")


def learner_config(name: str, suite: str, budget: str, **overrides) -> Any:
    """The hyperparameters of learner ``name`` on ``suite`` at ``budget`` (its method's budget table), with
    ``overrides`` applied."""
    if name in BACKBONES:
        from baselines.rl2.config import backbone_config

        return backbone_config(name, suite, budget, **overrides)
    if name == "varibad":
        from baselines.varibad.config import varibad_config

        return varibad_config(suite, budget, **overrides)
    if name == "hyperx":
        from baselines.hyperx.config import hyperx_config

        return hyperx_config(suite, budget, **overrides)
    learner_class(name)  # a ValueError naming the learners


def make_learner(
    name: str,
    suite: str,
    config: Any,
    seed: int,
    split: str = "train",
    envs: gym.vector.VectorEnv | None = None,
) -> Learner:
    """A fresh learner ``name`` on ``envs`` (default: ``config.num_envs`` copies of ``split``)."""
    cls = learner_class(name)
    if envs is None:
        envs = make_envs(suite, config.num_envs, split, cls.autoreset_mode)
    return cls(suite, envs, config, seed)


def policy_agent(backbone: str, suite: str, config: Any, state: dict[str, torch.Tensor]) -> Agent:
    """A deterministic scoring agent of a saved policy (:meth:`Learner.policy_state`) of ``backbone`` with
    hyperparameters ``config``, built without envs or a learner."""
    return learner_class(backbone).policy_agent(suite, config, state)
