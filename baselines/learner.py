"""The learner interface that training runs, scoring, fine-tuning and DiAMetR's members call: RL2 on its two
backbones (recurrent SAC, RecurrentPPO), VariBAD and HyperX.

A :class:`Learner` takes the vector env it collects on, as stable-baselines3's algorithms do, so that a caller
decides where its tasks come from (the train split, a test split when fine-tuning, a DiAMetR member's imagined
tasks); :func:`make_envs` builds the envs it collects on by default. :class:`MetaEpisodeLearner` is what the
learners that keep whole meta-episodes share. :mod:`baselines.registry` builds a learner by name.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

import shiftbench
from baselines.agent import Agent, MetaEpisodeResults, rollout

__all__ = ["Learner", "MetaEpisodeLearner", "SequenceReplayBuffer", "make_envs", "meta_spaces"]


@functools.cache
def meta_spaces(suite: str) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """``(observation_space, action_space)`` of ``suite``'s meta-episode env, read once per process from one env
    (a policy rebuilt from a saved state needs them; a MuJoCo env is slow to make)."""
    env = gym.make(shiftbench.suite(suite).env_id)
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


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
        name: its name in :data:`baselines.registry.LEARNERS`, the key of its hyperparameters in a run's
            ``config.json``.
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


class SequenceReplayBuffer:
    """Whole meta-episodes, FIFO: observations ``(T+1, obs_dim)``, actions ``(T, A)``, rewards, terminals, mask.

    ``mask`` marks the valid steps of a meta-episode shorter than ``T``; ``terminal`` marks a last step that
    terminated (no bootstrap); a truncated end bootstraps from the final observation.
    """

    FIELDS = ("obs", "actions", "rewards", "terminals", "mask")

    def __init__(self, capacity: int, horizon: int, obs_dim: int, action_dim: int) -> None:
        self.capacity, self.size, self.pos = capacity, 0, 0
        shapes = {
            "obs": (horizon + 1, obs_dim),
            "actions": (horizon, action_dim),
            "rewards": (horizon,),
            "terminals": (horizon,),
            "mask": (horizon,),
        }
        self.data = {name: np.zeros((capacity, *shapes[name]), dtype=np.float32) for name in self.FIELDS}

    def add(self, **episodes: np.ndarray) -> None:
        """Store ``n`` meta-episodes: one array per field, each with a leading dimension ``n``."""
        n = len(episodes["obs"])
        rows = (self.pos + np.arange(n)) % self.capacity
        for name in self.FIELDS:
            self.data[name][rows] = episodes[name]
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, rng: np.random.Generator, batch: int, window: int | None = None) -> dict[str, torch.Tensor]:
        """``batch`` meta-episodes drawn uniformly from the newest ``window`` stored (all stored if None)."""
        if window is None or window >= self.size:
            rows = rng.integers(self.size, size=batch)
        else:
            rows = (self.pos - 1 - rng.integers(window, size=batch)) % self.capacity
        return {name: torch.from_numpy(self.data[name][rows]) for name in self.FIELDS}

    def newest(self, n: int) -> dict[str, np.ndarray]:
        """Copies of the newest ``min(n, size)`` meta-episodes, oldest first: one array per field."""
        n = min(n, self.size)
        rows = (self.pos - n + np.arange(n)) % self.capacity  # pos is one past the newest (pos = size until full)
        return {name: self.data[name][rows].copy() for name in self.FIELDS}

    def state_dict(self) -> dict[str, Any]:
        return {"size": self.size, "pos": self.pos, **{n: self.data[n][: self.size].copy() for n in self.FIELDS}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size, self.pos = int(state["size"]), int(state["pos"])
        for name in self.FIELDS:
            self.data[name][: self.size] = np.asarray(state[name])


class MetaEpisodeLearner(Learner):
    """A learner that plays one whole meta-episode per copy per iteration and keeps them in :attr:`buffer`
    (recurrent SAC, VariBAD, HyperX): its own generators, its iteration count, its collection, its checkpoints'
    RNG states.

    Attributes:
        rng: NumPy generator (env seeds, buffer sampling); ``torch_rng``: torch generator (sampled actions).
        horizon: steps of one meta-episode, ``k * H``.
        iteration: iterations done (:attr:`progress`); the budget is ``config.iterations``.
        buffer: a :class:`SequenceReplayBuffer` the subclass makes.
    """

    buffer: SequenceReplayBuffer

    def __init__(self, suite: str, envs: gym.vector.VectorEnv, config: Any, seed: int) -> None:
        super().__init__(suite, envs, config, seed)
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.torch_rng = torch.Generator().manual_seed(seed)
        family = self.suite.family
        self.horizon = family.k * family.horizon
        self.iteration = 0
        self.env_steps = 0

    @property
    def progress(self) -> int:
        return self.iteration

    @property
    def total(self) -> int:
        return self.config.iterations

    def collect_episodes(self, agent: Agent) -> tuple[dict[str, np.ndarray], MetaEpisodeResults]:
        """One meta-episode of ``agent`` on every copy, padded to :attr:`horizon` and added to the buffer.

        Every call reseeds the copies from :attr:`rng`: a checkpoint of it then fixes the next tasks and start
        states exactly, also for subprocess (MuJoCo) copies."""
        obs, _ = self.envs.reset(seed=int(self.rng.integers(2**31)))
        result = rollout(agent, self.envs, obs, record=True)
        episodes = result.transitions
        pad = self.horizon - episodes["mask"].shape[1]
        if pad:  # every copy's meta-episode ended early: pad to the buffer's length
            episodes = {k: np.pad(v, [(0, 0), (0, pad)] + [(0, 0)] * (v.ndim - 2)) for k, v in episodes.items()}
        self.buffer.add(**episodes)
        self.env_steps += int(episodes["mask"].sum())
        return episodes, result

    @abstractmethod
    def fine_tune_config(self, iterations: int, meta_episodes: int) -> Any:
        """The hyperparameters of a fine-tuned copy: ``meta_episodes`` copies, and the data it learns from."""

    def fine_tune_start(self, source: MetaEpisodeLearner) -> None:
        """How a fine-tuned copy starts from ``source``: its weights and optimiser states (:meth:`warm_start`)."""
        self.warm_start(source)

    def fine_tune(self, split: str, iterations: int, meta_episodes: int, seed: int) -> tuple[Learner, list[float]]:
        """Test-time fine-tuning with the method's own learner (appendix G): a copy of this learner
        (:meth:`fine_tune_start`, :meth:`fine_tune_config`) trained ``iterations`` times on ``meta_episodes``
        fresh meta-episodes of ``split``; this learner is left unchanged.

        Returns:
            ``(tuned, curve)``: the fine-tuned learner and the mean score of each iteration's meta-episodes.
        """
        config = self.fine_tune_config(iterations, meta_episodes)
        tuned = type(self)(
            self.suite.versioned_name, make_envs(self.suite.versioned_name, meta_episodes, split), config, seed=seed
        )
        tuned.fine_tune_start(self)
        curve = [tuned.train_iteration()["rollout/score"] for _ in range(iterations)]
        return tuned, curve

    def dataset(self, n: int) -> dict[str, np.ndarray]:
        """The newest ``n`` meta-episodes of the buffer (appendix L: DiAMetR's trajectories come from RL2's)."""
        newest = self.buffer.newest(n)
        return {name: newest[name] for name in ("obs", "actions", "rewards", "mask")}

    def rng_state(self) -> dict[str, Any]:
        """The generators' states, for :meth:`state_dict`."""
        return {
            "rng": self.rng.bit_generator.state,
            "torch_rng": self.torch_rng.get_state(),
            "torch_global_rng": torch.get_rng_state(),
        }

    def load_rng_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.torch_rng.set_state(state["torch_rng"])
        torch.set_rng_state(state["torch_global_rng"])
