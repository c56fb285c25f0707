"""Gymnasium registration of every suite with an env: ``ShiftBench/<Family>-<OOS|IS>-v0``.

``gym.make(id)`` gives the meta-episode env on the train split; ``split=``, ``k=``, ``task_distribution=``,
``meta_episode=`` and the env's physical parameters are keyword arguments. Entry points are strings, so
nothing heavy is imported until ``make``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from shiftbench.distributions import Distribution, check_distribution
from shiftbench.meta_episode import MetaEpisode, check_count
from shiftbench.suites import Suite, suite, suites

__all__ = ["make_env", "make_vector_env", "register_all", "resolve_task_distribution"]


def resolve_task_distribution(s: Suite, split: str | None, task_distribution: Distribution | None) -> Distribution:
    """The distribution an env draws its tasks from: ``task_distribution`` if given, else ``split``'s (train)."""
    if task_distribution is not None:
        if split is not None:
            raise ValueError(
                f"pass split or task_distribution, not both (got split={split!r} and task_distribution="
                f"{task_distribution!r})"
            )
        return check_distribution(task_distribution)
    return s.split("train" if split is None else split)


def _resolve(suite_name: str, split: str | None, k: int | None, task_distribution: Distribution | None):
    s = suite(suite_name)
    dist = resolve_task_distribution(s, split, task_distribution)
    return s, dist, s.family.k if k is None else check_count("k", k)


def make_env(
    suite_name: str,
    split: str | None = None,
    k: int | None = None,
    task_distribution: Distribution | None = None,
    meta_episode: bool = True,
    render_mode: str | None = None,
    **physics: Any,
) -> gym.Env:
    """The env behind a registered ID: the meta-episode env, or the plain env limited to ``H`` steps.

    Args:
        suite_name: the suite (``"PointNav-OOS"``).
        split: ``"train"`` (default), ``"test-0"``, ...; exclusive with ``task_distribution``.
        k: inner episodes per meta-episode (default: Table 1's).
        task_distribution: a :class:`shiftbench.Distribution` to draw tasks from instead of a split.
        meta_episode: ``False`` gives the plain env with ``max_episode_steps = H``.
        render_mode: ``None`` or ``"rgb_array"``.
        **physics: the env's physical parameters (see its docstring).
    """
    s, dist, k = _resolve(suite_name, split, k, task_distribution)
    env = load_env_creator(s.family.entry_point)(task_distribution=dist, render_mode=render_mode, **physics)
    if meta_episode:
        return MetaEpisode(env, k=k, horizon=s.family.horizon)
    return gym.wrappers.TimeLimit(env, s.family.horizon)


def make_vector_env(
    suite_name: str,
    num_envs: int = 1,
    split: str | None = None,
    k: int | None = None,
    task_distribution: Distribution | None = None,
    meta_episode: bool = True,
    autoreset_mode: str = "NextStep",
    render_mode: str | None = None,
    **physics: Any,
) -> gym.vector.VectorEnv:
    """The native vector env behind ``gym.make_vec(id, vectorization_mode="vector_entry_point")``.

    Same arguments as :func:`make_env`, plus ``num_envs`` and ``autoreset_mode`` (``"NextStep"``,
    ``"SameStep"`` or ``"Disabled"``). It does not render: use ``vectorization_mode="sync"`` for frames.
    """
    from shiftbench.vector import NavVectorEnv

    s, dist, k = _resolve(suite_name, split, k, task_distribution)
    if render_mode is not None:
        raise ValueError(
            f"render_mode must be None for the native vector env (use vectorization_mode='sync'), got {render_mode!r}"
        )
    physics_model = load_env_creator(s.family.physics_entry_point)(**physics)
    return NavVectorEnv(physics_model, num_envs, dist, k, s.family.horizon, meta_episode, autoreset_mode)


def register_all() -> None:
    """Register every suite whose family has an env (idempotent)."""
    for s in suites():
        if not s.has_env or s.env_id in gym.registry:
            continue
        gym.register(
            id=s.env_id,
            entry_point="shiftbench.registration:make_env",
            vector_entry_point=("shiftbench.registration:make_vector_env" if s.family.physics_entry_point else None),
            kwargs={"suite_name": s.name},
        )
