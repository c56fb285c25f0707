"""The native vector env of the families with a batched physics: ``N`` copies stepped in a few array operations
(numpy for the 2-D navigation families, ``mujoco.rollout`` on a thread pool for the MuJoCo navigation families).

``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` builds it. For the same seed and
actions it produces exactly what ``vectorization_mode="sync"`` produces (observations, rewards, flags and
infos), in each of Gymnasium's autoreset modes, at a fraction of the cost.
"""

from __future__ import annotations

import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from shiftbench.distributions import Distribution, check_distribution, check_draws, check_tasks, describe
from shiftbench.envs.base import BatchedPhysics, check_options, check_seed, flag, sanitize_action, task_vector
from shiftbench.meta_episode import MetaEpisodeTracker, check_count, check_k, meta_observation_space

__all__ = ["BYTES_PER_COPY", "MAX_NUM_ENVS", "MEMORY_BUDGET", "NavVectorEnv"]

#: Memory budget of one native vector env's per-copy state (bytes): 1 GiB.
MEMORY_BUDGET = 2**30
#: What one copy costs beyond its inner-episode bookkeeping (bytes, rounded up): its own numpy Generator (about
#: 0.9 KB) and its rows of the state, task, observation and tracker arrays.
BYTES_PER_COPY = 2048
#: Most copies in one native vector env: 524,288 (its per-inner-episode bookkeeping is bounded on its own, see
#: :class:`shiftbench.meta_episode.MetaEpisodeTracker`).
MAX_NUM_ENVS = MEMORY_BUDGET // BYTES_PER_COPY


class NavVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` meta-episodes (or plain episodes) of a family with a :class:`BatchedPhysics`, batched.

    Copy ``i`` owns its own generator, seeded with ``seed + i`` exactly as ``SyncVectorEnv`` seeds its
    ``i``-th env, and draws its tasks from it (and, where the physics' start is random, a second generator of the
    same seed for its start states, as the plain env keeps); everything else is one array operation for all
    copies. Where the physics ends an episode early (:meth:`BatchedPhysics.terminated`), that inner episode ends
    as the meta-episode wrapper ends it.

    Args:
        physics: the family's batched physics.
        num_envs: number of copies, in ``[1, MAX_NUM_ENVS]`` (and ``num_envs * k`` within the tracker's budget).
        task_distribution: the distribution tasks are drawn from at every (auto)reset; every draw is checked
            (finite, shape ``(2,)``, norm at most ``MAX_TASK_NORM``).
        k: inner episodes per meta-episode, in ``[1, MAX_K]``.
        horizon: ``H``, steps of one inner episode.
        meta_episode: ``False`` gives plain episodes of ``horizon`` steps (observation without the extras).
        autoreset_mode: a ``gymnasium.vector.AutoresetMode`` (or its string value), as for ``SyncVectorEnv``.

    ``reset(options={"task": x})`` accepts one task ``(2,)`` for every copy (as ``SyncVectorEnv``) or one per
    copy ``(num_envs, 2)``; with ``options["reset_mask"]``, rows of the mask. Unlike ``SyncVectorEnv``, a copy's
    first reset cannot be left out of a mask and ``step`` refuses to run before every copy was reset: a copy that
    never started has no state (``SyncVectorEnv`` reports zeros for it, outside some observation spaces).

    Attributes:
        tasks: the task parameters of each copy's current (meta-)episode, ``(num_envs, 2)``.

    Subclasses change what copies play through two hooks, :meth:`on_start` and :meth:`transition` (DiAMetR's
    imagined and reweighted tasks, :mod:`diametr.imagined`).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        physics: BatchedPhysics,
        num_envs: int,
        task_distribution: Distribution,
        k: int,
        horizon: int,
        meta_episode: bool = True,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        why = f" (a {MEMORY_BUDGET / 2**30:g} GiB memory budget at {BYTES_PER_COPY} bytes per copy)"
        self.num_envs = check_count("num_envs", num_envs, MAX_NUM_ENVS, why)
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except (TypeError, ValueError) as e:
            allowed = ", ".join(m.value for m in AutoresetMode)
            raise ValueError(f"autoreset_mode must be one of {allowed}, got {describe(autoreset_mode)}") from e
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        if not isinstance(physics, BatchedPhysics):
            raise ValueError(f"physics must be a shiftbench.envs.base.BatchedPhysics, got {describe(physics)}")
        self.physics = physics
        self.task_distribution = check_distribution(task_distribution)
        self.meta_episode = flag("meta_episode", meta_episode)
        self.k = check_k(k) if self.meta_episode else 1
        self.horizon = check_count("horizon", horizon)
        self.render_mode = None
        n = self.num_envs
        self._tracker = MetaEpisodeTracker(n, self.k, self.horizon, physics.action_dim)  # checks num_envs * k

        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (physics.action_dim,), np.float32)
        inner_space = physics.observation_space()
        self.single_observation_space = (
            meta_observation_space(inner_space, self.single_action_space, physics.reward_bounds)
            if self.meta_episode
            else inner_space
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        self._rngs: list[np.random.Generator | None] = [None] * n
        self._start_rngs: list[np.random.Generator | None] = [None] * n
        self.tasks = np.zeros((n, 2))
        self._state = np.zeros((n, physics.state_dim))
        self._autoreset = np.zeros(n, dtype=bool)
        self._obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        self._reward = np.zeros(n)
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)
        self._success = np.zeros(n, dtype=bool)
        self._ended = np.zeros(n, dtype=bool)  # the inner episode ended early (the physics' termination_key)
        self._started = np.zeros(n, dtype=bool)  # the copy has a (meta-)episode: its first reset was taken

    # ----------------------------------------------------------------------------------------------- resets
    def _seeds(self, seed: int | list[int | None] | None) -> list[int | None]:
        """One seed per copy: ``None``, ``seed + i`` for an int ``seed`` (as ``SyncVectorEnv``), or the list's."""
        if seed is None or isinstance(seed, numbers.Integral):
            first = check_seed(seed)
            return [None if first is None else first + i for i in range(self.num_envs)]
        if not isinstance(seed, (list, tuple, np.ndarray)) or len(seed) != self.num_envs:
            got = f"{len(seed)} seeds" if isinstance(seed, (list, tuple, np.ndarray)) else type(seed).__name__
            raise ValueError(
                f"seed must be an int or a list of num_envs={self.num_envs} seeds, got {got}: {describe(seed)}"
            )
        return [check_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]

    def _given_tasks(self, options: dict[str, Any]) -> np.ndarray | None:
        """``options["task"]`` as one task per copy ``(num_envs, 2)``: given per copy, or one ``(2,)`` for all."""
        task = options.get("task")
        if task is None:
            return None
        try:
            per_copy = np.shape(task) == (self.num_envs, 2)
        except ValueError:  # a ragged nest: task_vector refuses it
            per_copy = False
        if per_copy:
            return check_tasks(task, self.num_envs, 'options["task"]')
        return np.broadcast_to(task_vector(task, 'options["task"]'), (self.num_envs, 2)).copy()

    def _start(self, rows: np.ndarray, seeds: list[int | None], tasks: np.ndarray | None) -> None:
        """Start new (meta-)episodes for ``rows``: (re)seed, draw or set the task, reset physics and counters."""
        draws = []
        random_start = self.physics.random_start
        for i in rows:
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
                if random_start:
                    self._start_rngs[i], _ = seeding.np_random(seeds[i])
            if tasks is None:
                draws.append(self.task_distribution.sample(self._rngs[i], 1))  # each copy's own generator
        self.tasks[rows] = check_draws(self.task_distribution, draws) if tasks is None else tasks[rows]
        self.on_start(rows)
        self._state[rows] = self._initial_state(rows)
        self._tracker.start(rows)
        self._success[rows] = False
        self._ended[rows] = False
        self._started[rows] = True

    def _initial_state(self, rows: np.ndarray) -> np.ndarray:
        """Start states of copies ``rows``, ``(len(rows), state_dim)``: random ones from each copy's start
        generator."""
        rngs = [self._start_rngs[i] for i in rows] if self.physics.random_start else None
        return self.physics.initial_state(self.tasks[rows], rngs)

    def on_start(self, rows: np.ndarray) -> None:
        """Hook for subclasses, called once copies ``rows`` (indices) start a new (meta-)episode, their task drawn
        (or given), before their start states are made: a subclass may replace ``self.tasks[rows]`` here (and the
        start is then the replaced task's, where the physics places something by the task)."""

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        options = check_options(options, ("task", "reset_mask"))
        seeds = self._seeds(seed)
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)):
            raise ValueError(f'options["reset_mask"] must be a bool numpy array of shape ({self.num_envs},)')
        elif not mask.any():
            raise ValueError('options["reset_mask"] must contain at least one True value')
        never = np.flatnonzero(~mask & ~self._started)
        if len(never):  # such a copy has no state to observe or step (ObjectLoc's would have no arm pose)
            raise ValueError(
                f'options["reset_mask"] must be True for every copy not yet reset (a first reset starts it), got False '
                f"for copies {never.tolist()}"
            )
        rows = np.flatnonzero(mask)
        self._start(rows, seeds, self._given_tasks(options))
        for array in (self._terminated, self._truncated, self._autoreset):
            array[rows] = False
        self._obs[rows] = self._observe()[rows]
        return self._obs.copy(), self._masked(self._infos(), mask)

    # ------------------------------------------------------------------------------------------------- step
    def close_extras(self, **kwargs: Any) -> None:
        """Stop the physics' threads, where it has any."""
        self.physics.close()

    def step(self, actions):
        n = self.num_envs
        if not self._started.all():
            raise gym.error.ResetNeeded("step() before reset(): reset every copy first (a first reset starts it)")
        action = sanitize_action(actions, self.single_action_space, batch=n)
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise ValueError("autoreset_mode is DISABLED: reset the finished envs (options['reset_mask']) first")
        restart = self._autoreset if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, dtype=bool)
        stepping = np.flatnonzero(~restart)

        state, reward, success = self.transition(stepping, self._state[stepping], action[stepping])
        self._state[stepping] = state
        ended = self.physics.terminated(state)
        next_inner, terminated, truncated = self._tracker.record(
            action[stepping], reward, success, ended, ended, rows=stepping
        )
        self._reward[:] = 0.0
        self._reward[stepping] = reward
        self._success[stepping] = success
        self._terminated[:] = False
        self._truncated[:] = False
        self._terminated[stepping] = terminated
        self._truncated[stepping] = truncated
        self._ended[:] = False
        self._ended[stepping] = ended
        self._state[stepping[next_inner]] = self._initial_state(stepping[next_inner])

        restart_rows = np.flatnonzero(restart)
        if len(restart_rows):
            self._start(restart_rows, [None] * n, None)
        done = self._terminated | self._truncated
        infos = self._infos()
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            done_rows = np.flatnonzero(done)
            final_obs = np.full(n, None, dtype=object)
            observed = self._observe()
            for i in done_rows:
                final_obs[i] = observed[i]
            final_info = self._masked(infos, done)
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"], infos["_final_info"] = final_info, done.copy()
            self._start(done_rows, [None] * n, None)
            infos.update(self._infos())
        self._obs[:] = self._observe()
        self._autoreset = done
        return self._obs.copy(), self._reward.copy(), self._terminated.copy(), self._truncated.copy(), infos

    def transition(
        self, rows: np.ndarray, state: np.ndarray, action: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(next_state, reward, success)`` of copies ``rows`` taking ``action`` in ``state`` (``(len(rows), d)``,
        ``(len(rows), action_dim)``): the family's physics. A hook for subclasses, e.g. DiAMetR's imagined tasks,
        which reward or move by a learned model."""
        return self.physics.step(state, action, self.tasks[rows])

    # ------------------------------------------------------------------------------------------- observing
    def _observe(self) -> np.ndarray:
        obs = self.physics.observation(self._state)
        return self._tracker.observation(obs) if self.meta_episode else obs

    def _infos(self) -> dict[str, Any]:
        if self.meta_episode:
            return self._tracker.infos(self.tasks)
        ones = np.ones(self.num_envs, dtype=bool)
        infos = {
            "task": self.tasks.copy(),
            "_task": ones,
            "is_success": self._success.copy(),
            "_is_success": ones.copy(),
        }
        key = self.physics.termination_key
        if key is not None:
            infos[key], infos[f"_{key}"] = self._ended.copy(), ones.copy()
        return infos

    @staticmethod
    def _masked(infos: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
        """``infos`` as ``SyncVectorEnv`` batches them when only the envs in ``mask`` reported: zeros elsewhere."""
        if mask.all():
            return dict(infos)
        out = {}
        for key, value in infos.items():
            if key.startswith("_"):
                out[key] = mask.copy()
            else:
                zeroed = np.zeros_like(value)
                zeroed[mask] = value[mask]
                out[key] = zeroed
        return out
