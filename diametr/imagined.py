"""The tasks a DiAMetR member trains on (Algorithm 3, step 7), drawn from the adversary ``q_phi``.

- Out of support: :class:`ImaginedNavVectorEnv` is the native navigation vector env in which chosen copies play
  imagined tasks: at the start of each of their meta-episodes they draw ``z`` from a sampler (the adversary
  ``q_phi``) and are rewarded by a reward model, ``r_omega(s', z)``, on the real dynamics (appendix A.1), or
  moved by a dynamics model, ``s' = p_dyn(s, a) + W z``, and rewarded by the real reward (appendix A.2); the
  other copies play real tasks of the suite's split. Everything else, the meta-observation included (its
  previous reward is the imagined task's), is the real env's.
- In support: :class:`ReweightedNavVectorEnv` plays real tasks only, each meta-episode's task drawn from
  ``q_phi`` over a fixed set of empirical train tasks (appendix B, eq. 13).

Both record what each copy drew for its current meta-episode in ``draws`` (what the adversary's update takes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch

import shiftbench
from diametr.task_models import LatentPrior
from shiftbench.vector import NavVectorEnv

__all__ = [
    "ImaginedNavVectorEnv",
    "LatentRewardModel",
    "ReweightedNavVectorEnv",
    "make_imagined_envs",
    "make_reweighted_envs",
]


class LatentRewardModel(Protocol):
    """A task model whose latent indexes reward functions (``StructuredRewardVAE``, ``VanillaRewardVAE``)."""

    latent_dim: int

    def latent_reward(self, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor: ...


class LatentDynamicsModel(Protocol):
    """A task model whose latent indexes additive dynamics (``StructuredDynamicsVAE``, appendix A.2)."""

    latent_dim: int
    W: torch.nn.Linear
    dynamics: torch.nn.Module


#: ``sampler(n, rng) -> z`` with shape ``(n, latent_dim)``.
Sampler = Callable[[int, np.random.Generator], np.ndarray]


def prior_sampler(latent_dim: int) -> Sampler:
    """``z ~ N(0, I)``, the train prior of the task models (Table 3)."""
    return lambda n, rng: rng.standard_normal((n, latent_dim)).astype(np.float32)


class ImaginedNavVectorEnv(NavVectorEnv):
    """A :class:`NavVectorEnv` whose copies in ``imagined`` play tasks imagined by ``model``.

    Args:
        model: the task model (a reward model, or a dynamics model: one with ``W`` and ``dynamics``); called
            without gradients, on CPU.
        sampler: draws the latents of imagined meta-episodes; ``self.sampler`` may be replaced between
            meta-episodes (the adversary after each update).
        imagined: ``(num_envs,)`` bool, the copies that play imagined tasks.
        prior: maps the sampler's draws ``u`` to the tasks' latents ``z = prior(u)``
            (:class:`~diametr.task_models.LatentPrior`; default ``N(0, I)``: ``z = u``).
        success_threshold: an imagined step counts as a success when its learned reward is at least this.
        reward_dims: the observation entries a reward model sees (the suite's
            :attr:`~shiftbench.suites.Family.reward_dims`).
        binary_reward: a reward model's imagined step earns ``1`` where its predicted reward is at least
            ``success_threshold`` and ``0`` elsewhere, the 0/1 form of the real rewards that appendix A.1's model
            is built for, instead of the predicted value itself, which pays little at the goal's edge and makes
            imagined tasks unlike every real one (docs/measurements.md#binary-imagined-reward).
        seed: seeds the latent draws.
        **kwargs: as :class:`NavVectorEnv`.

    Attributes:
        latents: the draw ``u`` of each imagined copy's current meta-episode, ``(num_envs, latent_dim)`` (zeros for
            real copies). After a meta-episode ends it keeps that meta-episode's draw until the copy restarts.
        task_latents: the task model's latents ``z = prior(u)`` of those draws, the same shape.
    """

    def __init__(
        self,
        *args,
        model: LatentRewardModel | LatentDynamicsModel,
        sampler: Sampler,
        imagined: np.ndarray,
        reward_dims: tuple[int, ...],
        prior: LatentPrior | None = None,
        success_threshold: float = 0.5,
        binary_reward: bool = False,
        seed: int = 0,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        imagined = np.asarray(imagined)
        if imagined.dtype != np.bool_ or imagined.shape != (self.num_envs,):
            raise ValueError(f"imagined must be a bool array of shape ({self.num_envs},), got {imagined!r}")
        self.model, self.sampler, self.imagined = model, sampler, imagined.copy()
        self.reward_dims = list(reward_dims)
        self.success_threshold, self.binary_reward = float(success_threshold), bool(binary_reward)
        self.prior = LatentPrior.standard(model.latent_dim) if prior is None else prior
        if len(self.prior.mean) != model.latent_dim:
            raise ValueError(
                f"prior must be over the model's {model.latent_dim} latent dims, got {len(self.prior.mean)}"
            )
        self.latents = np.zeros((self.num_envs, model.latent_dim), dtype=np.float32)
        self.task_latents = self.latents.copy()
        self.moves = hasattr(model, "W") and hasattr(model, "dynamics")  # imagined dynamics, real reward
        self._shift = np.zeros((self.num_envs, self.physics.state_dim))  # W z of a dynamics model's imagined copies
        self._goals = np.zeros((self.num_envs, len(self.reward_dims)), dtype=np.float32)  # decoded targets
        self._latent_rng = np.random.default_rng(seed)

    @property
    def draws(self) -> np.ndarray:
        """The latents, ``(num_envs, latent_dim)``."""
        return self.latents

    def on_start(self, rows: np.ndarray) -> None:
        """Draw the latents of the imagined copies among ``rows`` (their real tasks were drawn first, so the real
        copies' draws do not depend on which copies imagine) and set their ``tasks``: ``W z``, or what the physics
        plays for an imagined reward (:meth:`~shiftbench.envs.base.BatchedPhysics.imagined_tasks`: the decoded
        target's task on the navigation families)."""
        rows = np.asarray(rows)[self.imagined[rows]]
        if len(rows):
            u = np.asarray(self.sampler(len(rows), self._latent_rng), dtype=np.float32)
            if u.shape != (len(rows), self.model.latent_dim):
                raise ValueError(f"sampler must return ({len(rows)}, {self.model.latent_dim}) latents, got {u.shape}")
            self.latents[rows] = u
            self.task_latents[rows] = z = self.prior(u)
            if self.moves:  # the imagined additive term W z (a wind, on WindNav), computed once per meta-episode
                with torch.no_grad():
                    self._shift[rows] = self.model.W(torch.from_numpy(z)).double().numpy()
                self.tasks[rows] = self._shift[rows, :2]  # its push on the position: the imagined wind
                return
            goal = getattr(self.model, "latent_goal", None)
            if goal is not None:  # the imagined target, decoded once per meta-episode
                with torch.no_grad():
                    self._goals[rows] = goal(torch.from_numpy(z)).numpy()
            # what the physics plays for it (the target's task where it has one, for infos and plots)
            self.tasks[rows] = self.physics.imagined_tasks(
                self.tasks[rows], None if goal is None else self._goals[rows]
            )

    def transition(self, rows, state, action):
        """The real physics for real copies; for imagined ones the model's reward (0/1 with ``binary_reward``) on
        the real dynamics, or the dynamics model's step ``p_dyn(s, a) + W z`` (eq. 12) with the real reward."""
        next_state, reward, success = super().transition(rows, state, action)
        mine = self.imagined[rows]
        if not mine.any():
            return next_state, reward, success
        if self.moves:  # eq. 12's model: s' = p_dyn(s, a) + W z, clipped to the arena; the real reward there
            with torch.no_grad():
                sa = torch.as_tensor(np.concatenate([state[mine], action[mine]], axis=1), dtype=torch.float32)
                moved = self.model.dynamics(sa).double().numpy() + self._shift[rows[mine]]
            next_state[mine] = self.physics.settle(state[mine], moved)
            reward[mine], success[mine] = self.physics.reward(next_state[mine], self.tasks[rows[mine]])
            return next_state, reward, success
        obs = torch.as_tensor(self.physics.observation(next_state[mine])[:, self.reward_dims], dtype=torch.float32)
        with torch.no_grad():
            if hasattr(self.model, "goal_reward"):
                r = self.model.goal_reward(obs, torch.from_numpy(self._goals[rows[mine]]))
            else:
                r = self.model.latent_reward(obs, torch.from_numpy(self.task_latents[rows[mine]]))
        predicted = r.numpy().astype(np.float64)
        success[mine] = predicted >= self.success_threshold
        reward[mine] = success[mine].astype(np.float64) if self.binary_reward else predicted
        return next_state, reward, success


class ReweightedNavVectorEnv(NavVectorEnv):
    """A :class:`NavVectorEnv` whose every meta-episode plays one of ``train_tasks``, drawn by ``sampler``.

    Args:
        train_tasks: ``(n_tasks, 2)`` the empirical train tasks (the suite's task parameters).
        sampler: ``sampler(n, rng)`` returns ``(n,)`` indices into ``train_tasks`` (the adversary ``q_phi``);
            ``self.sampler`` may be replaced between meta-episodes.
        seed: seeds the draws.
        **kwargs: as :class:`NavVectorEnv`.

    Attributes:
        draws: the index of each copy's current task, ``(num_envs,)`` int64 (kept after its meta-episode ends
            until the copy restarts).
    """

    def __init__(self, *args, train_tasks: np.ndarray, sampler: Sampler, seed: int = 0, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        tasks = np.asarray(train_tasks, dtype=np.float64)
        if tasks.ndim != 2 or tasks.shape[1] != 2 or len(tasks) == 0 or not np.isfinite(tasks).all():
            raise ValueError(f"train_tasks must be a finite (n_tasks, 2) array, got shape {tasks.shape}")
        self.train_tasks, self.sampler = tasks.copy(), sampler
        self.draws = np.zeros(self.num_envs, dtype=np.int64)
        self._draw_rng = np.random.default_rng(seed)

    def on_start(self, rows: np.ndarray) -> None:
        """Draw a train task from ``sampler`` for each copy in ``rows`` (after the real draw, which it replaces)."""
        rows = np.asarray(rows)
        index = np.asarray(self.sampler(len(rows), self._draw_rng))
        if index.shape != (len(rows),) or not np.issubdtype(index.dtype, np.integer):
            raise ValueError(
                f"sampler must return ({len(rows)},) integer task indices, got {index.dtype} {index.shape}"
            )
        if len(index) and (index.min() < 0 or index.max() >= len(self.train_tasks)):
            raise ValueError(f"sampler returned task indices outside [0, {len(self.train_tasks)})")
        self.draws[rows] = index
        self.tasks[rows] = self.train_tasks[index]


def _native(suite: str, split: str) -> NavVectorEnv:
    """A one-copy native env of ``split``, whose physics, task law, ``k`` and ``H`` the member's env takes over:
    it is not closed, so the physics (MuJoCo's thread pool) stays open until the env built on it closes."""
    native = gym.make_vec(
        shiftbench.suite(suite).env_id, num_envs=1, vectorization_mode="vector_entry_point", split=split
    )
    base = native.unwrapped
    if not isinstance(base, NavVectorEnv):
        raise ValueError(f"DiAMetR's member envs need a native navigation env, got {suite}")
    return base


def make_reweighted_envs(
    suite: str,
    num_envs: int,
    train_tasks: np.ndarray,
    sampler: Sampler,
    seed: int = 0,
    autoreset_mode: str = "NextStep",
) -> ReweightedNavVectorEnv:
    """``num_envs`` copies of ``suite``'s meta-episode env playing ``train_tasks`` drawn by ``sampler`` (in
    Gymnasium's ``autoreset_mode``: a member's learner names the one it needs)."""
    base = _native(suite, "train")
    return ReweightedNavVectorEnv(
        base.physics,
        num_envs,
        base.task_distribution,
        base.k,
        base.horizon,
        train_tasks=train_tasks,
        sampler=sampler,
        seed=seed,
        autoreset_mode=autoreset_mode,
    )


def make_imagined_envs(
    suite: str,
    num_envs: int,
    model: LatentRewardModel,
    sampler: Sampler,
    imagined_fraction: float,
    split: str = "train",
    seed: int = 0,
    binary_reward: bool = False,
    autoreset_mode: str = "NextStep",
    prior: LatentPrior | None = None,
) -> ImaginedNavVectorEnv:
    """``num_envs`` copies of ``suite``'s meta-episode env, the first ``round(imagined_fraction * num_envs)``
    playing imagined tasks, the rest real tasks of ``split`` (``binary_reward``, ``prior``: see
    :class:`ImaginedNavVectorEnv`), in Gymnasium's ``autoreset_mode``.

    Raises:
        ValueError: the suite has no native navigation physics, or ``imagined_fraction`` is outside [0, 1].
    """
    if not 0.0 <= imagined_fraction <= 1.0:
        raise ValueError(f"imagined_fraction must lie in [0, 1], got {imagined_fraction!r}")
    base = _native(suite, split)
    imagined = np.arange(num_envs) < round(imagined_fraction * num_envs)
    env = ImaginedNavVectorEnv(
        base.physics,
        num_envs,
        base.task_distribution,
        base.k,
        base.horizon,
        model=model,
        sampler=sampler,
        imagined=imagined,
        reward_dims=shiftbench.suite(suite).family.reward_dims,
        prior=prior,
        binary_reward=binary_reward,
        seed=seed,
        autoreset_mode=autoreset_mode,
    )
    return env
