"""Gymnasium registration of every version of every suite with an env: ``ShiftBench/<Family>-<OOS|IS>-v<N>``.

``gym.make(id)`` gives the meta-episode env on the train split; ``split=``, ``k=``, ``task_distribution=``,
``meta_episode=`` and the env's physical parameters are keyword arguments. The suite belongs to the ID: each ID's
entry point is a :class:`RegisteredEntryPoint` of this module that refuses a ``suite_name`` naming another suite
(or another version of it); superseded versions stay registered, so records measured on them can be reproduced.
Entry points are strings, so nothing heavy is imported until ``make``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from shiftbench.distributions import Distribution, check_distribution, describe
from shiftbench.envs.base import flag
from shiftbench.meta_episode import MetaEpisode, check_k
from shiftbench.suites import Suite, suite, suites

__all__ = ["RegisteredEntryPoint", "make_env", "make_vector_env", "register_all", "resolve_task_distribution"]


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


def _physics(creator: Any, physics: dict[str, Any], s: Suite, keywords: str) -> dict[str, Any]:
    """``physics`` if each of its keywords is a parameter of ``creator`` (the env or physics class), else a
    ``ValueError`` naming the unknown ones (a ``ValueError``: Gymnasium rewrites an env creator's ``TypeError``)."""
    accepted = [p for p in inspect.signature(creator).parameters if p not in ("task_distribution", "render_mode")]
    unknown = [name for name in physics if name not in accepted]
    if unknown:
        raise ValueError(
            f"unknown keyword {', '.join(map(repr, unknown))} for {s.env_id}: it takes {keywords} and the physics "
            f"keywords {', '.join(accepted) if accepted else '(none)'}"
        )
    return physics


def _resolve(suite_name: str, split: str | None, k: int | None, task_distribution: Distribution | None):
    s = suite(suite_name)
    dist = resolve_task_distribution(s, split, task_distribution)
    return s, dist, s.family.k if k is None else check_k(k)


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
        k: inner episodes per meta-episode (default: Table 1's), in ``[1, MAX_K]``.
        task_distribution: a :class:`shiftbench.Distribution` to draw tasks from instead of a split.
        meta_episode: ``False`` (a bool) gives the plain env with ``max_episode_steps = H``.
        render_mode: ``None`` or ``"rgb_array"``.
        **physics: the env's physical parameters (see its docstring).

    Raises:
        ValueError: naming the argument that is out of its domain, or an unknown keyword.
    """
    meta_episode = flag("meta_episode", meta_episode)
    s, dist, k = _resolve(suite_name, split, k, task_distribution)
    creator = load_env_creator(s.family.entry_point)
    physics = _physics(creator, physics, s, "split, k, task_distribution, meta_episode, render_mode")
    env = creator(task_distribution=dist, render_mode=render_mode, **physics)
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

    meta_episode = flag("meta_episode", meta_episode)
    s, dist, k = _resolve(suite_name, split, k, task_distribution)
    if render_mode is not None:
        raise ValueError(
            "render_mode must be None for the native vector env (use vectorization_mode='sync'), "
            f"got {describe(render_mode)}"
        )
    creator = load_env_creator(s.family.physics_entry_point)
    keywords = "num_envs, split, k, task_distribution, meta_episode, autoreset_mode"
    physics_model = creator(**_physics(creator, physics, s, keywords))
    return NavVectorEnv(physics_model, num_envs, dist, k, s.family.horizon, meta_episode, autoreset_mode)


@dataclass(frozen=True)
class RegisteredEntryPoint:
    """The entry point of one registered ID: :func:`make_env` (:func:`make_vector_env` when ``vector``) for the
    ID's suite version (``suite_name`` is its versioned name, ``"WindNav-OOS-v1"``). Gymnasium lets ``make``'s
    keywords override the registered ones; this refuses a ``suite_name`` other than the ID's, which would build
    another suite's env under this ID's spec."""

    suite_name: str
    vector: bool = False

    def __call__(self, **kwargs: Any) -> gym.Env | gym.vector.VectorEnv:
        given = kwargs.pop("suite_name", self.suite_name)
        if not (isinstance(given, str) and _names(given, self.suite_name)):
            raise ValueError(
                f"suite_name is fixed by the ID {suite(self.suite_name).env_id} (it is {self.suite_name!r}), got "
                f"{describe(given)}: make that suite's own ID instead"
            )
        return (make_vector_env if self.vector else make_env)(self.suite_name, **kwargs)

    @property
    def attribute(self) -> str:
        """This entry point's name in this module, as the ID's registered entry-point string ends."""
        return f"{'make_vector' if self.vector else 'make'}_{self.suite_name.replace('-', '_')}"


def _names(given: str, versioned_name: str) -> bool:
    """Whether ``given`` names the suite version ``versioned_name`` (``"PointNav-OOS"`` does while v0 is current)."""
    try:
        return suite(given) is suite(versioned_name)
    except ValueError:
        return False


def _entry_points() -> dict[str, RegisteredEntryPoint]:
    every = suites(all_versions=True)
    points = [RegisteredEntryPoint(s.versioned_name) for s in every if s.has_env]
    points += [RegisteredEntryPoint(s.versioned_name, vector=True) for s in every if s.family.physics_entry_point]
    return {p.attribute: p for p in points}


#: ``make_PointNav_OOS_v0``, ``make_vector_PointNav_OOS_v0``, ...: the registered IDs' entry points, module
#: attributes so that Gymnasium's ``"module:attribute"`` strings (and processes of ``AsyncVectorEnv``) find them.
ENTRY_POINTS: dict[str, RegisteredEntryPoint] = _entry_points()
globals().update(ENTRY_POINTS)


def register_all() -> None:
    """Register every version of every suite whose family has an env (idempotent)."""
    for s in suites(all_versions=True):
        if not s.has_env or s.env_id in gym.registry:
            continue
        point = RegisteredEntryPoint(s.versioned_name)
        vector = RegisteredEntryPoint(s.versioned_name, vector=True).attribute if s.family.physics_entry_point else None
        gym.register(
            id=s.env_id,
            entry_point=f"{__name__}:{point.attribute}",
            vector_entry_point=None if vector is None else f"{__name__}:{vector}",
            kwargs={"suite_name": s.versioned_name},
        )
