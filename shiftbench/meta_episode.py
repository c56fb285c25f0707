"""The meta-episode: ``k`` inner episodes of ``H`` steps on one task, seen as ``[obs, prev_action, prev_reward, flag]``.

One batched bookkeeping class, :class:`MetaEpisodeTracker`, implements the semantics; the
:class:`MetaEpisode` wrapper (any env) and the native vector env (``N`` copies) both run on it.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.envs.base import positive_int, sanitize_action, task_vector

__all__ = [
    "BOOKKEEPING_BUDGET",
    "BYTES_PER_INNER_EPISODE",
    "MAX_K",
    "MetaEpisode",
    "MetaEpisodeTracker",
    "check_count",
    "check_k",
    "meta_observation_space",
]

#: Bytes of bookkeeping per copy and inner episode: its return (float64) and its success (bool).
BYTES_PER_INNER_EPISODE = 9
#: Most inner episodes per meta-episode (Table 1's are 1 and 2). Every step's ``info`` carries fresh copies of
#: the ``k`` returns and successes: at this bound 576 KiB a step.
MAX_K = 2**16
#: Memory budget of a tracker's per-inner-episode bookkeeping over all its copies (bytes): 1 GiB, so
#: ``n * k * BYTES_PER_INNER_EPISODE <= BOOKKEEPING_BUDGET``.
BOOKKEEPING_BUDGET = 2**30

#: ``value`` as an int if it is an integer >= 1 (optionally at most a bound), else a ``ValueError`` naming it:
#: :func:`shiftbench.envs.base.positive_int`.
check_count = positive_int


def check_k(value: Any) -> int:
    """``k`` (inner episodes per meta-episode) as an int in ``[1, MAX_K]``, else a ``ValueError`` naming ``k``."""
    why = f" (every step's info copies the k inner returns and successes, {BYTES_PER_INNER_EPISODE} bytes each)"
    return positive_int("k", value, MAX_K, why)


def meta_observation_space(
    observation_space: gym.spaces.Box,
    action_space: gym.spaces.Box,
    reward_bounds: tuple[float, float] = (-np.inf, np.inf),
) -> gym.spaces.Box:
    """The space of ``[obs, prev_action, prev_reward, inner_done_flag]``, float32."""
    low = np.concatenate([observation_space.low, action_space.low, [reward_bounds[0], 0.0]])
    high = np.concatenate([observation_space.high, action_space.high, [reward_bounds[1], 1.0]])
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class MetaEpisodeTracker:
    """Bookkeeping of ``n`` meta-episodes at once: counters, returns, successes and the observation extras.

    Semantics (DESIGN.md, "The meta-episode"): an inner episode ends after ``horizon`` steps or when the inner
    env terminates or truncates; the step that ends it returns the *next* inner episode's first observation
    with the flag set to 1 and that step's action and reward as ``prev_action``/``prev_reward``. The
    meta-episode ends with the ``k``-th inner episode: ``terminated`` if that inner episode terminated,
    else ``truncated``.

    Args:
        n: number of meta-episodes tracked, at most ``BOOKKEEPING_BUDGET // (BYTES_PER_INNER_EPISODE * k)``.
        k: inner episodes per meta-episode, in ``[1, MAX_K]``.
        horizon: ``H``, steps of one inner episode.
        action_dim: dimension of the action.
    """

    def __init__(self, n: int, k: int, horizon: int, action_dim: int) -> None:
        self.k, self.horizon = check_k(k), check_count("horizon", horizon)
        most = BOOKKEEPING_BUDGET // (BYTES_PER_INNER_EPISODE * self.k)
        why = (
            f" for k={self.k} (num_envs * k * {BYTES_PER_INNER_EPISODE} bytes of per-inner-episode bookkeeping must fit"
            f" {BOOKKEEPING_BUDGET / 2**30:g} GiB)"
        )
        self.n = check_count("num_envs", n, most, why)
        self.inner_episode = np.zeros(n, dtype=np.int64)
        self.inner_step = np.zeros(n, dtype=np.int64)
        self.inner_returns = np.zeros((n, self.k))
        self.inner_successes = np.zeros((n, self.k), dtype=bool)
        self.prev_action = np.zeros((n, action_dim))
        self.prev_reward = np.zeros(n)
        self.flag = np.zeros(n)
        self._rows = np.arange(n)

    def start(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Begin new meta-episodes for ``rows``."""
        for array in (self.inner_episode, self.inner_step, self.inner_returns, self.inner_successes):
            array[rows] = 0
        for array in (self.prev_action, self.prev_reward, self.flag):
            array[rows] = 0.0

    def record(
        self,
        action: np.ndarray,
        reward: np.ndarray,
        success: np.ndarray,
        inner_end: np.ndarray,
        inner_terminated: np.ndarray,
        rows: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Record one step of ``rows`` (all when ``None``).

        Args:
            action: sanitised actions, ``(len(rows), action_dim)``.
            reward, success, inner_end, inner_terminated: ``(len(rows),)``; ``inner_end`` is the inner env's
                ``terminated | truncated``.

        Returns:
            ``(next_inner, terminated, truncated)``, each ``(len(rows),)`` bool: whether the caller must reset
            the inner env (same task) for the next inner episode, and the meta-episode's end flags.
        """
        rows = self._rows if rows is None else rows
        episode = self.inner_episode[rows]
        self.inner_returns[rows, episode] += reward
        self.inner_successes[rows, episode] |= success
        self.inner_step[rows] += 1
        self.prev_action[rows] = action
        self.prev_reward[rows] = reward
        inner_done = (self.inner_step[rows] >= self.horizon) | inner_end
        meta_done = inner_done & (episode == self.k - 1)
        next_inner = inner_done & ~meta_done
        self.inner_episode[rows] = episode + next_inner
        self.inner_step[rows] = np.where(inner_done, 0, self.inner_step[rows])
        self.flag[rows] = inner_done
        terminated = meta_done & inner_terminated
        return next_inner, terminated, meta_done & ~terminated

    def observation(self, obs: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """``[obs, prev_action, prev_reward, flag]`` of ``rows`` for inner observations ``obs``, float32."""
        extras = (self.prev_action[rows], self.prev_reward[rows, None], self.flag[rows, None])
        return np.concatenate([np.asarray(obs, dtype=np.float32), *(e.astype(np.float32) for e in extras)], axis=1)

    def info(self, row: int, task: np.ndarray) -> dict[str, Any]:
        """The ``info`` of one meta-episode: task, inner-episode index, per-inner-episode returns/successes,
        ``success`` (target reached in the last inner episode; also as ``is_success``, the key sb3's loggers read) and
        ``score`` (eq. 14, so far)."""
        returns = self.inner_returns[row].copy()
        successes = self.inner_successes[row].copy()
        return {
            "task": np.array(task, dtype=np.float64),
            "inner_episode": int(self.inner_episode[row]),
            "inner_returns": returns,
            "inner_successes": successes,
            "success": bool(successes[-1]),
            "is_success": bool(successes[-1]),  # Gymnasium's and sb3's key for the same (success-rate logging)
            "score": float(returns.sum() / self.k),
        }

    def infos(self, task: np.ndarray) -> dict[str, Any]:
        """:meth:`info` of every row, batched as Gymnasium's vector envs batch infos (``_key`` masks)."""
        out = {
            "task": np.array(task, dtype=np.float64),
            "inner_episode": self.inner_episode.copy(),
            "inner_returns": self.inner_returns.copy(),
            "inner_successes": self.inner_successes.copy(),
            "success": self.inner_successes[:, -1].copy(),
            "is_success": self.inner_successes[:, -1].copy(),
            "score": self.inner_returns.sum(axis=1) / self.k,
        }
        for key in list(out):
            out[f"_{key}"] = np.ones(self.n, dtype=bool)
        return out


class MetaEpisode(gym.Wrapper):
    """Turns a ShiftBench env into its meta-episode env (what ``gym.make`` returns by default).

    ``k`` inner episodes of ``horizon`` steps on one task; the inner env is reset with
    ``options={"task": task}`` between them, so its state resets and the task does not. The observation is
    ``[obs, prev_action, prev_reward, inner_done_flag]`` (float32); ``terminated``/``truncated`` are only
    reported at the meta-episode's end. See :class:`MetaEpisodeTracker` for the exact semantics.

    Args:
        env: a plain ShiftBench env (no time limit; reports ``info["task"]`` and ``info["is_success"]``).
        k: inner episodes per meta-episode, in ``[1, MAX_K]``.
        horizon: ``H``, steps of one inner episode (>= 1).
    """

    def __init__(self, env: gym.Env, k: int, horizon: int) -> None:
        super().__init__(env)
        self.k, self.horizon = check_k(k), check_count("horizon", horizon)
        self.observation_space = meta_observation_space(
            env.observation_space, env.action_space, getattr(env.unwrapped, "reward_bounds", (-np.inf, np.inf))
        )
        self._tracker = MetaEpisodeTracker(1, self.k, self.horizon, env.action_space.shape[0])
        self._task = np.zeros(2)

    @property
    def spec(self):
        """The inner spec (the registered entry point applies this wrapper itself, so it recreates it) with
        ``max_episode_steps = k * H``, where this env truncates, as Gymnasium's ``TimeLimit`` states its own.

        The registered specs leave ``max_episode_steps`` unset: the length follows the ``k`` keyword, and the
        ``TimeLimit`` that ``gym.make`` would add from a static value would cut a meta-episode of a larger ``k``
        short (MiniGrid's ``max_steps`` keyword is handled the same way)."""
        inner = self.env.spec
        if inner is None:
            return None
        spec = copy.deepcopy(inner)
        spec.max_episode_steps = self.k * self.horizon
        return spec

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)  # the inner env checks seed and options
        self._task = task_vector(info["task"], 'info["task"] of the inner env')
        self._tracker.start()
        return self._tracker.observation(obs[None])[0], self._tracker.info(0, self._task)

    def step(self, action):
        a = sanitize_action(action, self.env.action_space)
        obs, reward, terminated, truncated, inner_info = self.env.step(a)
        next_inner, meta_terminated, meta_truncated = self._tracker.record(
            a[None],
            np.array([reward]),
            np.array([bool(inner_info.get("is_success", False))]),
            np.array([terminated or truncated]),
            np.array([terminated]),
        )
        if next_inner[0]:
            obs, _ = self.env.reset(options={"task": self._task})
        info = self._tracker.info(0, self._task)
        return self._tracker.observation(obs[None])[0], reward, bool(meta_terminated[0]), bool(meta_truncated[0]), info
