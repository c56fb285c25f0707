"""Every learner by name: RL2's backbones (``sac``, ``ppo``), ``varibad``, ``hyperx``; their classes, budget
tables and scoring agents, imported only when asked for (the names are cheap to import)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch

from baselines.agent import Agent
from baselines.learner import Learner, make_envs
from baselines.rl2 import BACKBONES

__all__ = ["LEARNERS", "learner_class", "learner_config", "make_learner", "policy_agent"]

#: Every learner by name: RL2's backbones, then the methods that have one learner each.
LEARNERS = (*BACKBONES, "varibad", "hyperx")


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
