"""The agent interface every method implements and the scorer calls, and the batched meta-episode runner.

An :class:`Agent` acts on a batch of meta-episode observations ``[obs, prev_action, prev_reward, flag]``; its
memory (a recurrent state, a belief) lives from :meth:`Agent.reset` to the next reset, across inner-episode
boundaries. :func:`run_meta_episodes` runs one meta-episode per task, all in parallel, and returns the scores
of appendix eq. 14.
"""

from __future__ import annotations

import zlib
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import shiftbench

__all__ = [
    "ADAPT_ITERATIONS",
    "ADAPT_META_EPISODES",
    "Agent",
    "Assigned",
    "MetaEpisodeResults",
    "rollout",
    "run_heldout",
    "run_meta_episodes",
    "split_seed",
]


#: The test-time budget of appendix G, for every method that adapts (fine-tuning, DiAMetR's selection):
#: iterations x meta-episodes per iteration, on fresh tasks of the split.
ADAPT_ITERATIONS, ADAPT_META_EPISODES = 10, 25


def split_seed(seed: int, suite: str, split: str) -> list[int]:
    """The entropy of a run's test-time work on one split, ``[seed, crc32("SUITE/SPLIT")]`` for NumPy's
    ``default_rng`` / ``SeedSequence``: every split gets its own stream, fixed by (run seed, suite, split) alone,
    whatever else is scored in the same call. ``SUITE`` is the suite's name without its version: every spelling
    of ``suite`` gives the same stream, and a new version of a suite keeps the streams of the version before."""
    return [seed, zlib.crc32(f"{shiftbench.suite(suite).name}/{split}".encode())]


class Agent(ABC):
    """What the scoring protocol and DiAMetR's selection call.

    * :meth:`reset` starts ``n`` meta-episodes (clears the memory of all ``n``).
    * :meth:`act` maps observations ``(n, obs_dim)`` to actions ``(n, action_dim)``.
    * :meth:`adapt` (optional) is test-time adaptation on meta-episodes of the shifted split; by default a
      method does not adapt.
    """

    @abstractmethod
    def reset(self, n: int) -> None:
        """Start ``n`` new meta-episodes."""

    @abstractmethod
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``(n, action_dim)`` for meta-episode observations ``(n, obs_dim)``."""

    def adapt(
        self, suite: str, split: str, iterations: int, meta_episodes: int, seed: int
    ) -> tuple[Agent, list[float]] | None:
        """Test-time adaptation: ``iterations`` x ``meta_episodes`` meta-episodes on fresh tasks of ``split``
        (never its held-out tasks). The result depends on (the agent, ``split``, ``seed``) only: draw randomness
        from :func:`split_seed`, and leave this agent unchanged (adapt a copy).

        Returns:
            ``(adapted agent, adaptation curve)`` (the mean score of each iteration), or ``None`` for a method
            that does not adapt (the default). A family that selects a member may add a third element, what its
            selector did (the record's ``selection``: selector, epsilons, arms, scores, chosen).
        """
        return None


class Assigned(Agent):
    """Copy ``i`` of a batch is played by ``agents[arms[i]]``: a family's members side by side in one batch.

    Args:
        agents: the members.
        arms: member index per copy, ``(n,)``.
    """

    def __init__(self, agents: Sequence[Agent], arms: np.ndarray) -> None:
        self.agents = list(agents)
        self.arms = np.asarray(arms, dtype=np.int64)
        if self.arms.ndim != 1 or np.any(self.arms < 0) or np.any(self.arms >= len(self.agents)):
            raise ValueError(f"arms must be a 1-D array of member indices in [0, {len(self.agents) - 1}]")
        self._rows = [np.flatnonzero(self.arms == i) for i in range(len(self.agents))]

    def reset(self, n: int) -> None:
        if n != len(self.arms):
            raise ValueError(f"n must equal the number of assigned copies ({len(self.arms)}), got {n}")
        for agent, rows in zip(self.agents, self._rows, strict=True):
            if len(rows):
                agent.reset(len(rows))

    def act(self, obs: np.ndarray) -> np.ndarray:
        actions = None
        for agent, rows in zip(self.agents, self._rows, strict=True):
            if len(rows):
                a = agent.act(obs[rows])
                if actions is None:
                    actions = np.zeros((len(obs), a.shape[1]), dtype=np.float32)
                actions[rows] = a
        return actions


@dataclass
class MetaEpisodeResults:
    """Per-meta-episode outcomes of :func:`rollout`, one row per copy.

    Attributes:
        scores: ``(1/k) sum_i sum_t r_t`` (appendix eq. 14), ``(n,)``.
        successes: target reached in the last inner episode, ``(n,)`` bool.
        inner_returns: return of each inner episode, ``(n, k)``.
        tasks: the task of each copy where they were given (:func:`run_meta_episodes`), ``(n, 2)``; else None.
        observations: with ``trace``, the meta-observation each copy acted on at every step, ``(T, n,
            meta_obs_dim)`` (a copy's rows after its meta-episode ended are not kept: all copies run ``T``).
        transitions: with ``record``, each copy's meta-episode as a replay buffer stores it: ``obs (n, T+1, D)``,
            ``actions (n, T, A)``, ``rewards (n, T)``, ``terminals (n, T)`` (the step terminated: no bootstrap) and
            ``mask (n, T)`` (the step belongs to the copy's meta-episode), ``T`` the longest meta-episode's steps.
    """

    scores: np.ndarray
    successes: np.ndarray
    inner_returns: np.ndarray
    tasks: np.ndarray | None = None
    observations: np.ndarray | None = None
    transitions: dict[str, np.ndarray] | None = None


def rollout(
    agent: Agent, envs: gym.vector.VectorEnv, obs: np.ndarray, trace: bool = False, record: bool = False
) -> MetaEpisodeResults:
    """Play one meta-episode on every copy of ``envs``, just reset to ``obs``, with ``agent`` (reset here).

    The one loop that scoring, test-time selection, DiAMetR's probes and snapshots, and recurrent SAC's collection
    run: it steps until every copy's meta-episode has ended (``terminated | truncated``, autoreset ``NextStep``) and
    reads each copy's eq. 14 score, success and inner returns from the step's info.

    Args:
        agent: the agent; reset for ``envs.num_envs`` meta-episodes.
        envs: a meta-episode vector env (native, sync or async), autoreset ``NextStep``.
        obs: the observations of ``envs.reset``, ``(n, meta_obs_dim)``.
        trace: keep every observation (``MetaEpisodeResults.observations``), e.g. for visitation maps.
        record: keep the transitions (``MetaEpisodeResults.transitions``), e.g. for a replay buffer.
    """
    n, first = envs.num_envs, obs
    agent.reset(n)
    done = np.zeros(n, dtype=bool)
    scores, successes, inner_returns = np.zeros(n), np.zeros(n, dtype=bool), None
    seen, steps = [], []
    while not done.all():
        live = ~done
        if trace:
            seen.append(np.array(obs, dtype=np.float32))
        action = agent.act(obs)
        obs, reward, terminated, truncated, info = envs.step(action)
        if record:
            steps.append((live, action, reward, terminated, obs))
        finished = (terminated | truncated) & live
        if finished.any():
            if inner_returns is None:
                inner_returns = np.zeros((n, info["inner_returns"].shape[1]))
            scores[finished] = info["score"][finished]
            successes[finished] = info["success"][finished]
            inner_returns[finished] = info["inner_returns"][finished]
            done |= finished
    observations = np.stack(seen) if trace else None
    transitions = _transitions(first, steps) if record else None
    return MetaEpisodeResults(scores, successes, inner_returns, observations=observations, transitions=transitions)


def _transitions(first: np.ndarray, steps: list[tuple]) -> dict[str, np.ndarray]:
    """:attr:`MetaEpisodeResults.transitions` from the first observations and each step's ``(live, action,
    reward, terminated, next obs)``; a copy's rows after its meta-episode ended stay zero (masked)."""
    n, horizon = len(first), len(steps)
    obs = np.zeros((n, horizon + 1, first.shape[-1]), dtype=np.float32)
    actions = np.zeros((n, horizon, steps[0][1].shape[-1]), dtype=np.float32)
    rewards, terminals, mask = (np.zeros((n, horizon), dtype=np.float32) for _ in range(3))
    obs[:, 0] = first
    for t, (live, action, reward, terminated, next_obs) in enumerate(steps):
        actions[live, t], rewards[live, t], mask[live, t] = action[live], reward[live], 1.0
        terminals[live, t] = terminated[live]
        obs[live, t + 1] = next_obs[live]
    return {"obs": obs, "actions": actions, "rewards": rewards, "terminals": terminals, "mask": mask}


def _reset_with_tasks(envs: gym.vector.VectorEnv, tasks: np.ndarray, seed: int | None):
    from shiftbench.vector import NavVectorEnv

    if isinstance(envs.unwrapped, NavVectorEnv):
        return envs.reset(seed=seed, options={"task": tasks})
    # Gymnasium's sync/async vector envs pass one options dict to all copies: set the tasks one copy at a time.
    obs, info = envs.reset(seed=seed)
    for i, task in enumerate(tasks):
        mask = np.zeros(envs.num_envs, dtype=bool)
        mask[i] = True
        obs_i, _ = envs.reset(options={"reset_mask": mask, "task": task})
        obs[i] = obs_i[i]
    return obs, info


def run_meta_episodes(
    agent: Agent, envs: gym.vector.VectorEnv, tasks: np.ndarray, seed: int | None = None, trace: bool = False
) -> MetaEpisodeResults:
    """Run one meta-episode per task, ``envs.num_envs == len(tasks)`` copies in parallel (:func:`rollout`).

    Args:
        agent: the agent; it is reset for ``len(tasks)`` meta-episodes.
        envs: a meta-episode vector env of the suite (native, sync or async), autoreset ``NextStep``.
        tasks: one task per copy, ``(num_envs, 2)``.
        seed: seeds the envs' own randomness (start states of the MuJoCo families).
        trace: keep every observation (``MetaEpisodeResults.observations``), e.g. for visitation maps.
    """
    tasks = np.asarray(tasks, dtype=np.float64)
    if tasks.shape != (envs.num_envs, 2):
        raise ValueError(f"tasks must have shape (num_envs, 2) = ({envs.num_envs}, 2), got {tasks.shape}")
    obs, _ = _reset_with_tasks(envs, tasks, seed)
    if getattr(agent, "told_task", False):  # only the Oracle reference is told the tasks
        agent.tell(tasks)
    result = rollout(agent, envs, obs, trace=trace)
    result.tasks = tasks
    return result


def run_heldout(agent: Agent, suite: str, split: str, trace: bool = False) -> MetaEpisodeResults:
    """One meta-episode of ``agent`` on each of ``split``'s held-out tasks, all in parallel (scoring)."""
    import shiftbench

    s = shiftbench.suite(suite)
    tasks = s.heldout_tasks(split)
    # one process for the copies without a batched physics: a subprocess per held-out task would not fit in memory
    mode = "vector_entry_point" if s.family.physics_entry_point else "sync"
    envs = gym.make_vec(s.env_id, num_envs=len(tasks), vectorization_mode=mode, split=split)
    try:
        return run_meta_episodes(agent, envs, tasks, seed=0, trace=trace)
    finally:
        envs.close()
