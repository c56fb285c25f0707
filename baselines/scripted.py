"""Scripted reference agents that anchor every leaderboard table.

The scripted searchers know the train region, not the task: :class:`ScriptedSearcher` (PointNav),
:class:`WheeledSearcher` (WheeledNav) and :class:`TouchSearcher` (ObjectLoc) search circles about the start, keep
the reward where it comes, and go straight back there in the next inner episodes. They are what a meta-learner
should at least match. :class:`Oracle` is told the task: the ceiling.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from baselines.agent import Agent
from shiftbench.envs.base import positive

__all__ = ["SEARCHED", "Oracle", "ScriptedSearcher", "TouchSearcher", "WheeledSearcher", "has_oracle", "searcher"]

#: The families with a scripted searcher (the ``scripted-searcher`` reference).
SEARCHED = ("PointNav", "WheeledNav", "ObjectLoc")


def searcher(suite: str) -> Agent | None:
    """The scripted searcher of ``suite``'s family, scored as the ``scripted-searcher`` reference: PointNav's
    :class:`ScriptedSearcher`, WheeledNav's :class:`WheeledSearcher`, ObjectLoc's :class:`TouchSearcher`; ``None``
    for the other families."""
    import shiftbench

    name = shiftbench.suite(suite).family.name
    searchers = {"PointNav": ScriptedSearcher, "WheeledNav": WheeledSearcher, "ObjectLoc": TouchSearcher}
    return searchers[name]() if name in searchers else None


def has_oracle(suite: str) -> bool:
    """Whether :class:`Oracle` plays ``suite``: its family has a controller told the task that acts on
    observations, in its batched physics (an ``oracle_action``: PointNav, WindNav, WheeledNav) or in its env (an
    ``oracle_actions``: ObjectLoc, BlockPush). The Ant families have none (no gait is scripted)."""
    from gymnasium.envs.registration import load_env_creator

    import shiftbench

    family = shiftbench.suite(suite).family
    physics = family.physics_entry_point
    if physics is not None and hasattr(load_env_creator(physics), "oracle_action"):
        return True
    return family.entry_point is not None and hasattr(load_env_creator(family.entry_point), "oracle_actions")


def _search_radii(radius: float | Sequence[float], at_most: float = math.inf) -> np.ndarray:
    """A searcher's ``radius`` argument checked: one number or a non-empty increasing list, each in
    ``(0, at_most]``. Returns the radii, ``(n,)`` float64."""
    values = [radius] if isinstance(radius, numbers.Real) else radius
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence | np.ndarray) or len(values) == 0:
        raise ValueError(f"radius must be a number or a non-empty list of numbers, got {radius!r}")
    radii = np.array([positive("radius", r, at_most) for r in values], dtype=np.float64)
    if np.any(np.diff(radii) <= 0):
        raise ValueError(f"radius must increase from circle to circle, got {radii.tolist()}")
    return radii


class ScriptedSearcher(Agent):
    """Circle search for PointNav-like meta-episodes (observation ``[x, y, prev_action (2), prev_reward, flag]``).

    Each inner episode: head out along +x to the first radius, circle the origin once at it, step out to the
    next radius and circle it, and so on inside out; the last circle is followed until a reward comes, then the
    searcher stays. Once a reward has been found, later inner episodes go straight to where it came.
    A circle of radius 0.3 (about 22 steps) covers PointNav's train disc (targets within 0.5, goal radius 0.2);
    circles of 0.3 and then 0.6 cover the 0.7 disc of PointNav-OOS's test-4 within the 60 steps (the last targets
    are met at step 58-59, the goal radius reaching across the part of the outer circle left unwalked).

    Args:
        radius: radius of the search circle (world units), default 0.3, or increasing radii searched in turn.
        step_size: the env's distance per step per unit action (PointNav: 0.1).
    """

    def __init__(self, radius: float | Sequence[float] = 0.3, step_size: float = 0.1) -> None:
        self.radii = _search_radii(radius)
        self.radius = float(self.radii[0]) if len(self.radii) == 1 else self.radii.tolist()
        self.step_size = positive("step_size", step_size)
        self.reset(1)

    def reset(self, n: int) -> None:
        self.found = np.zeros(n, dtype=bool)
        self.found_pos = np.zeros((n, 2))
        self._last_pos = np.zeros((n, 2))
        self._ring = np.zeros(n, dtype=np.int64)  # the circle being searched this inner episode
        self._swept = np.zeros(n)  # angle swept on it so far (radians)

    def act(self, obs: np.ndarray) -> np.ndarray:
        pos, prev_action, prev_reward = obs[:, 0:2].astype(np.float64), obs[:, 2:4], obs[:, 4]
        # Where the last step landed: ``pos`` itself, unless an inner episode just ended and reset the position.
        boundary = obs[:, 5] > 0.5
        landed = np.where(boundary[:, None], self._last_pos + self.step_size * prev_action, pos)
        newly = (prev_reward > 0) & ~self.found
        self.found_pos[newly] = landed[newly]
        self.found |= newly
        self._ring[boundary] = 0
        self._swept[boundary] = 0.0

        r = np.hypot(pos[:, 0], pos[:, 1])
        radius = self.radii[self._ring]
        outside = r >= radius - 1e-6
        # A full turn on a circle that is not the last: on to the next one.
        done = outside & (self._swept >= 2 * np.pi) & (self._ring < len(self.radii) - 1)
        self._ring[done] += 1
        self._swept[done] = 0.0
        radius = self.radii[self._ring]
        outside = r >= radius - 1e-6
        heading = np.where((r > 1e-9)[:, None], pos / np.maximum(r, 1e-9)[:, None], [1.0, 0.0])
        outward = heading * np.minimum(1.0, (radius - r) / self.step_size)[:, None]
        dtheta = self.step_size / radius
        theta = np.arctan2(pos[:, 1], pos[:, 0]) + dtheta
        on_circle = radius[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        search = np.where(outside[:, None], (on_circle - pos) / self.step_size, outward)
        self._swept += np.where(outside, dtheta, 0.0)
        # Stay while on the reward, go back to it in later inner episodes.
        exploit = (self.found_pos - pos) / self.step_size
        stay = (prev_reward > 0) & ~boundary
        action = np.where((self.found | stay)[:, None], exploit, search)
        action[stay] = 0.0
        self._last_pos = pos
        return np.clip(action, -1.0, 1.0).astype(np.float32)


class Oracle(Agent):
    """Told the task: heads straight for the goal and stays (the ceiling of every table).

    The runner tells it each meta-episode's task (``told_task``); no other agent is told. Works for every family
    whose batched physics has an ``oracle_action`` (:func:`has_oracle`): the action is that controller's.

    Args:
        suite: the suite it plays (its default physics).
    """

    told_task = True

    def __init__(self, suite: str) -> None:
        from gymnasium.envs.registration import load_env_creator

        import shiftbench

        s = shiftbench.suite(suite)
        if not has_oracle(suite):
            raise ValueError(
                f"suite must be one whose family has an oracle controller (PointNav, WindNav, WheeledNav, ObjectLoc, "
                f"BlockPush) for the Oracle, got {suite!r}"
            )
        entry = s.family.physics_entry_point
        physics = None if entry is None else load_env_creator(entry)()
        self.physics = physics if hasattr(physics, "oracle_action") else None
        self.env = None if self.physics is not None else gym.make(s.env_id, split="train", meta_episode=False)
        self.obs_dim = s.family.obs_dim
        self.tasks = np.zeros((1, 2))

    def tell(self, tasks: np.ndarray) -> None:
        """The tasks of the meta-episodes about to start, ``(n, 2)``."""
        self.tasks = np.asarray(tasks, dtype=np.float64)

    def reset(self, n: int) -> None:
        if len(self.tasks) != n:
            raise ValueError(f"the Oracle must be told the {n} tasks before reset(n), got {len(self.tasks)}")
        self._previous: np.ndarray | None = None

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The physics' state ``(n, state_dim)`` from this step's and the last step's positions (a velocity,
        where the physics has one); call it once per step. An inner episode starts at rest, so a set flag (the
        first step of the next inner episode) forgets the last position."""
        position = obs[:, : self.obs_dim].astype(np.float64)
        previous = self._previous
        if previous is not None:
            previous = np.where(obs[:, -1:] > 0.5, position, previous)
        self._previous = position
        return self.physics.observed_state(position, previous)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.physics is None:  # the env's controller reads its observation as it is
            return self.env.unwrapped.oracle_actions(obs[:, : self.obs_dim], self.tasks).astype(np.float32)
        return self.physics.oracle_action(self.observe(obs), self.tasks).astype(np.float32)


class WheeledSearcher(Agent):
    """Circle search for WheeledNav's meta-episodes (observation ``[pose and velocities (12), prev_action (2),
    prev_reward, flag]``): the robot drives out to a circle of ``radius`` metres about the start and follows it,
    steering at a point ``lookahead`` metres ahead on the circle (the oracle's controller,
    :meth:`shiftbench.envs.wheeled_nav.WheeledNavPhysics.oracle_action`, told that point); when a reward comes it
    stops there, and later inner episodes drive straight back to the last place it came (stopping within 2.5 cm).

    The default circle (0.3 m, about 2 m of driving with the way out, 25-30 of the 60 steps) passes within the 0.2 m
    goal radius of every target of the train disc (D <= 0.5 m); the start covers D < 0.2 m at once.

    Args:
        radius: radius of the search circle, metres, in ``(0, 5]``.
        lookahead: how far ahead on the circle the robot steers, metres, in ``(0, 1]``.
    """

    def __init__(self, radius: float = 0.3, lookahead: float = 0.15) -> None:
        from shiftbench.envs.wheeled_nav import WheeledNavPhysics

        self.radius = positive("radius", radius, 5.0)
        self.lookahead = positive("lookahead", lookahead, 1.0)
        self.physics = WheeledNavPhysics(goal_radius=0.05, num_threads=1)  # steers; stops within 2.5 cm of a point
        self.reset(1)

    def reset(self, n: int) -> None:
        self.found = np.zeros(n, dtype=bool)
        self.found_pos = np.zeros((n, 2))
        self._last_pos = np.zeros((n, 2))

    def act(self, obs: np.ndarray) -> np.ndarray:
        observed = obs[:, :12].astype(np.float64)
        pos, prev_reward, boundary = observed[:, :2], obs[:, 14], obs[:, 15] > 0.5
        # Where the reward came (the last such place, deepest into the goal disc the robot coasted): here, or where
        # it last was when an inner episode just ended and put it back at the start.
        paid = prev_reward > 0
        self.found_pos[paid] = np.where(boundary[paid, None], self._last_pos[paid], pos[paid])
        self.found |= paid
        angle = np.arctan2(pos[:, 1], pos[:, 0]) + self.lookahead / self.radius
        angle = np.where(np.hypot(pos[:, 0], pos[:, 1]) < 0.5 * self.radius, 0.0, angle)  # out along +x first
        ahead = self.radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        target = np.where(self.found[:, None], self.found_pos, ahead)
        action = self.physics.oracle_action(observed, target)
        action[(prev_reward > 0) & ~boundary] = 0.0  # on the reward: stay
        self._last_pos = pos
        return action.astype(np.float32)


class TouchSearcher(Agent):
    """Circle search for ObjectLoc's meta-episodes (observation ``[gripper position (3), quaternion (4), last
    move (3), last turn (3), fingers (4), prev_action (6), prev_reward, flag]``): the gripper sweeps circles of
    ``radius`` metres about its start at its start height, inside out, ``speed`` of a full move a step (a full
    move is 5 cm), until it touches the cube; it takes the cube's centre to be ``reach`` metres ahead along the
    move that touched it, presses on towards it with the oracle's controller
    (:func:`~shiftbench.envs.object_loc.approach`), and later inner episodes drive straight there. A cube within
    about 4 cm of the start is touched at once and pushed off to where the searcher does not know.

    The defaults (one 5.5 cm circle, 2 cm a step) sweep the cube's side for every train place of ObjectLoc-OOS
    (``D <= 0.1`` m; the gripper's and the cube's half-widths reach about 4 cm): docs/measurements.md#objectloc.

    Args:
        radius: the circles' radii, metres, each in ``(0, 0.5]``, increasing (one number: one circle).
        speed: fraction of a full move per search step, in ``(0, 1]``.
        reach: metres from the touching gripper to the cube's centre, in ``(0, 0.2]``.
    """

    def __init__(self, radius: float | Sequence[float] = 0.055, speed: float = 0.4, reach: float = 0.045) -> None:
        self.radii = _search_radii(radius, 0.5)
        self.speed = positive("speed", speed, 1.0)
        self.reach = positive("reach", reach, 0.2)
        self.reset(1)

    def reset(self, n: int) -> None:
        self.found = np.zeros(n, dtype=bool)
        self.centre = np.zeros((n, 2))  # where the cube's centre must be, world metres, once touched
        self._start: np.ndarray | None = None
        self._last = np.zeros((n, 4))  # the last step's position and move (x, y each)
        self._ring = np.zeros(n, dtype=np.int64)
        self._swept = np.zeros(n)

    def act(self, obs: np.ndarray) -> np.ndarray:
        from shiftbench.envs.object_loc import MAX_MOVE, approach

        pos, move = obs[:, 0:2].astype(np.float64), obs[:, 7:9].astype(np.float64)
        prev_reward, boundary = obs[:, 23], obs[:, 24] > 0.5
        if self._start is None:  # every inner episode starts from Fetch's one start pose
            self._start = pos.copy()
        # The touch the last step made: here, or, when an inner episode just began, where the last one ended.
        touched_at = np.where(boundary[:, None], self._last, np.concatenate([pos, move], axis=1))
        newly = (prev_reward > 0) & ~self.found
        length = np.linalg.norm(touched_at[:, 2:], axis=1, keepdims=True)
        ahead = np.divide(touched_at[:, 2:], length, out=np.zeros_like(pos), where=length > 1e-6)
        self.centre[newly] = (touched_at[:, :2] + self.reach * ahead)[newly]
        self.found |= newly
        self._ring[boundary], self._swept[boundary] = 0, 0.0

        step = self.speed * MAX_MOVE
        rel = pos - self._start
        r = np.hypot(rel[:, 0], rel[:, 1])
        done = (self._swept >= 2 * np.pi) & (self._ring < len(self.radii) - 1)  # a full turn: the next circle
        self._ring[done], self._swept[done] = self._ring[done] + 1, 0.0
        radius = self.radii[self._ring]
        on = r >= radius - 0.5 * step
        angle = np.where(r > 1e-3, np.arctan2(rel[:, 1], rel[:, 0]), 0.0)  # out along +x from the start
        theta = angle + np.where(on, step / radius, 0.0)
        target = self._start + radius[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        self._swept += np.where(on, step / radius, 0.0)
        offset = target - pos
        norm = np.linalg.norm(offset, axis=1, keepdims=True)
        search = offset * np.minimum(1.0, step / np.maximum(norm, 1e-9)) / MAX_MOVE
        action = np.zeros((len(obs), 6), dtype=np.float32)
        action[:, :2] = search
        action[self.found] = approach(pos[self.found], self.centre[self.found])
        self._last = np.concatenate([pos, move], axis=1)
        return action
