"""WindNav: a robot reaches a fixed target against an unobserved wind (appendix D, Tables 1 and 2).

v0 (:class:`WindNavEnv`) is the linear system ``s' = s + 0.2 a + w_T``; v1 (:class:`WindNavV1Env`), the current
version, a point mass pushed by the wind whose velocity is not observed.
"""

from __future__ import annotations

import math

import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, NavEnv, NavPhysics, positive, task_vector

__all__ = ["WindNavEnv", "WindNavPhysics", "WindNavV1Env", "WindNavV1Physics"]

DEFAULT_TARGET = (1.0 / math.sqrt(2.0), 1.0 / math.sqrt(2.0))


class _TargetPhysics(NavPhysics):
    """What every WindNav physics shares: one fixed target, inside the arena with its success radius."""

    def _place_target(self, goal_radius: float, target: tuple[float, float], arena_half_width: float) -> None:
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        self.target = task_vector(target, "target", at_most=MAX_LENGTH)
        self.arena_half_width = positive("arena_half_width", arena_half_width, self.MAX_ARENA_HALF_WIDTH)
        if np.any(np.abs(self.target) + self.goal_radius > self.arena_half_width):
            raise ValueError(
                f"target must lie inside the arena with its goal radius (|target| + goal_radius <= arena_half_width="
                f"{self.arena_half_width}), got target={tuple(self.target)}"
            )

    def goal(self, task: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.target, task.shape)


class _WindNavEnv(NavEnv):
    """What every WindNav env shares: the view of its frames and, by default, WindNav-OOS's train winds."""

    view_half_width = 0.85
    view_centre = (0.35, 0.35)

    def __init__(self, task_distribution: Distribution | None, render_mode: str | None, **physics) -> None:
        if task_distribution is None:
            from shiftbench.suites import suite

            task_distribution = suite("WindNav-OOS").train
        super().__init__(task_distribution, render_mode, **physics)


class WindNavPhysics(_TargetPhysics):
    """``s' = s + step_size * a + w_T``; reward 1 when ``||s' - target|| <= goal_radius``.

    Args:
        step_size: distance moved per unit action per step (world units), default 0.2.
        goal_radius: success radius around the target (world units), default 0.1.
        target: the fixed target (world units), default ``(1/sqrt 2, 1/sqrt 2)``.
        arena_half_width: positions are clipped to ``|x|, |y| <=`` this (world units), default 2.0.

    The lengths are finite numbers in ``(0, MAX_LENGTH = 1e6]``; the target lies inside the arena with its radius.
    """

    def __init__(
        self,
        step_size: float = 0.2,
        goal_radius: float = 0.1,
        target: tuple[float, float] = DEFAULT_TARGET,
        arena_half_width: float = 2.0,
    ) -> None:
        self.step_size = positive("step_size", step_size, MAX_LENGTH)
        self._place_target(goal_radius, target, arena_half_width)

    def step(self, state: np.ndarray, action: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, ...]:
        next_state = self.clip(state + self.step_size * action + task)
        return (next_state, *self.reward(next_state, task))

    def wind(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        """The wind ``(n, 2)`` that took ``state`` to ``next_state`` under ``action`` (away from the walls)."""
        return next_state - state - self.step_size * action

    def oracle_action(self, state: np.ndarray, task: np.ndarray) -> np.ndarray:
        # Cancel the wind and head for the target; lands on it exactly once within one step's reach.
        return np.clip((self.target - state - task) / self.step_size, -1.0, 1.0)


class WindNavEnv(_WindNavEnv):
    """
    ## Description

    A linear-system robot starts at the origin and must reach the fixed target ``(1/sqrt 2, 1/sqrt 2)`` and
    stay there, while an unobserved wind ``w_T`` pushes it every step. With one episode per meta-episode
    (``k = 1``) the agent must infer the wind from its own drift within the episode and cancel it. The action
    scale makes every task solvable: against the strongest test wind (0.09) the robot still gains at least
    0.11 per step along each axis toward the target, and reaches it in under 10 of the 25 steps.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the velocity command; the robot moves ``step_size * a + w_T`` per step.
    Actions are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(-2, 2, (2,), float32)``: positions stay in the arena ``|x|, |y| <= arena_half_width``; the wind
    is never observed.

    | Num | Observation | Min  | Max |
    |-----|-------------|------|-----|
    | 0   | x position  | -2.0 | 2.0 |
    | 1   | y position  | -2.0 | 2.0 |

    ## Rewards

    1 on every step whose next position is within ``goal_radius`` of the target, else 0 (sparse).
    ``info["is_success"]`` is that same test.

    ## Starting State

    The robot starts at ``(0, 0)``. The wind is drawn from ``task_distribution`` with ``self.np_random`` at every
    ``reset()``, unless ``reset(options={"task": w_T})`` fixes it; ``info["task"]`` reports it.

    ## Episode End

    The env never terminates. Registered IDs add the time limit ``H = 25`` (``meta_episode=False``), or the
    meta-episode of ``k = 1`` inner episode (the default).

    ## Arguments

    ```python
    import gymnasium as gym
    import shiftbench

    env = gym.make("ShiftBench/WindNav-OOS-v0", split="test-4")
    plain = gym.make("ShiftBench/WindNav-IS-v0", meta_episode=False, step_size=0.2, goal_radius=0.1)
    ```

    * ``task_distribution``: a :class:`shiftbench.Distribution` of winds (world units per step).
    * ``step_size`` = 0.2: world units per step per unit action.
    * ``goal_radius`` = 0.1: success radius in world units.
    * ``target`` = ``(1/sqrt 2, 1/sqrt 2)``: the fixed target in world units.
    * ``arena_half_width`` = 2.0: positions are clipped to ``|x|, |y| <=`` this (world units); the target and its
      radius lie more than 1.1 inside the walls.
    * ``render_mode``: ``None`` or ``"rgb_array"``.

    ## Shift

    The wind ``w_T = (D cos t, D sin t)``, ``t ~ U(0, 2 pi)``, a dynamics shift. Train: ``D ~ U(0, 0.05)`` (OOS)
    or ``D ~ Exp(40)`` (IS); test splits: ``D ~ U(0, 0.05), U(0.05, 0.06), U(0.06, 0.07), U(0.07, 0.08),
    U(0.08, 0.09)``.

    ## Version History

    * v0: initial version; superseded by v1 (:class:`WindNavV1Env`): plain position feedback cancelled every
      wind, so no method fell short of the oracle. It stays registered so that its records can be reproduced.
    """

    physics_cls = WindNavPhysics

    def __init__(
        self,
        task_distribution: Distribution | None = None,
        render_mode: str | None = None,
        step_size: float = 0.2,
        goal_radius: float = 0.1,
        target: tuple[float, float] = DEFAULT_TARGET,
        arena_half_width: float = 2.0,
    ) -> None:
        super().__init__(
            task_distribution,
            render_mode,
            step_size=step_size,
            goal_radius=goal_radius,
            target=target,
            arena_half_width=arena_half_width,
        )


class WindNavV1Physics(_TargetPhysics):
    """A point mass pushed by the wind (WindNav v1): velocity in the state, not in the observation.

    ``v' = (1 - drag) * v + thrust * a + w_T``, ``s' = clip(s + v')``, and then ``v' = s' - s`` (a wall stops
    the motion into it, so the velocity is always the last displacement); reward 1 when
    ``||s' - target|| <= goal_radius``. The state is ``[x, y, v_x, v_y]``, ``(n, 4)``; the observation the
    position. The wind is an acceleration (world units per step squared): it builds up a drift the agent
    only sees in how its position responds over several steps.

    Args:
        thrust: acceleration per unit action per step (world units / step^2), default 0.15.
        drag: fraction of the velocity lost per step, in ``(0, 1]``, default 0.2.
        goal_radius: success radius around the target (world units), default 0.03.
        target: the fixed target (world units), default ``(1/sqrt 2, 1/sqrt 2)``.
        arena_half_width: positions are clipped to ``|x|, |y| <=`` this (world units), default 2.0.
    """

    state_dim = 4

    def __init__(
        self,
        thrust: float = 0.15,
        drag: float = 0.2,
        goal_radius: float = 0.03,
        target: tuple[float, float] = DEFAULT_TARGET,
        arena_half_width: float = 2.0,
    ) -> None:
        self.thrust = positive("thrust", thrust, MAX_LENGTH)
        self.drag = positive("drag", drag, 1.0)
        self._place_target(goal_radius, target, arena_half_width)

    def step(self, state: np.ndarray, action: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, ...]:
        velocity = (1.0 - self.drag) * state[:, 2:] + self.thrust * action + task
        next_state = self.settle(state, np.concatenate([state[:, :2] + velocity, velocity], axis=1))
        return (next_state, *self.reward(next_state, task))

    def settle(self, state: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        """The position clipped to the arena, and the velocity the displacement that made it."""
        moved = self.clip(next_state[:, :2])
        return np.concatenate([moved, moved - state[:, :2]], axis=1)

    def observed_state(self, position: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """``[position, position - previous]``: the velocity is the last displacement (0 at an episode's start)."""
        velocity = np.zeros_like(position) if previous is None else position - previous
        return np.concatenate([position, velocity], axis=1)

    def wind(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        """The wind ``(n, 2)`` that took ``state`` to ``next_state`` under ``action`` (away from the walls)."""
        return next_state[:, 2:] - (1.0 - self.drag) * state[:, 2:] - self.thrust * action

    def oracle_action(self, state: np.ndarray, task: np.ndarray) -> np.ndarray:
        # Pick the next velocity: toward the target, no faster than braking at 70% of the thrust can stop within
        # the remaining distance, and at most the distance itself; then the action that gives it against the drag
        # and the (known) wind.
        error = self.target - state[:, :2]
        distance = np.linalg.norm(error, axis=1, keepdims=True)
        braking = np.sqrt(2.0 * 0.7 * self.thrust * np.maximum(distance - 0.3 * self.goal_radius, 0.0))
        wanted = error / np.maximum(distance, 1e-12) * np.minimum(braking, distance)
        return np.clip((wanted - (1.0 - self.drag) * state[:, 2:] - task) / self.thrust, -1.0, 1.0)


class WindNavV1Env(_WindNavEnv):
    """
    ## Description

    A point mass starts at rest at the origin and must reach the fixed target ``(1/sqrt 2, 1/sqrt 2)`` and hover
    there, while an unobserved wind ``w_T`` accelerates it every step. With one episode per meta-episode
    (``k = 1``) the agent must infer the wind from how its position responds over the first steps and cancel it.

    Why this physics (v0 did not separate methods): in v0 the action moved the robot 0.2 per step against a wind
    of at most 0.09, so plain position feedback cancelled any wind, seen in training or not. Here the wind is a
    force on a mass whose velocity the agent does not observe, so a wind builds up a drift that shows only in
    the response over several steps; the thrust (0.15 per axis per step squared) is little more than the
    strongest wind it must hold against (0.09 on the test rings, 0.137 on the in-support train split's held-out
    tasks); and the success radius (0.03) is small enough that hovering on the target needs the wind cancelled
    accurately, not roughly. A controller told the wind still reaches every held-out task of every split, in
    about 4 steps in still air (the oracle's score is 22 of the 25 steps there).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the thrust command per axis; the velocity changes by ``thrust * a`` per step.
    Actions are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(-2, 2, (2,), float32)``: the position, in the arena ``|x|, |y| <= arena_half_width``; neither the
    velocity nor the wind is observed (the velocity is the last displacement, so a memory recovers it).

    | Num | Observation | Min  | Max |
    |-----|-------------|------|-----|
    | 0   | x position  | -2.0 | 2.0 |
    | 1   | y position  | -2.0 | 2.0 |

    ## Rewards

    1 on every step whose next position is within ``goal_radius`` of the target, else 0 (sparse).
    ``info["is_success"]`` is that same test.

    ## Starting State

    At rest at ``(0, 0)``. The wind is drawn from ``task_distribution`` with ``self.np_random`` at every
    ``reset()``, unless ``reset(options={"task": w_T})`` fixes it; ``info["task"]`` reports it.

    ## Episode End

    The env never terminates. Registered IDs add the time limit ``H = 25`` (``meta_episode=False``), or the
    meta-episode of ``k = 1`` inner episode (the default).

    ## Arguments

    ```python
    import gymnasium as gym
    import shiftbench

    env = gym.make("ShiftBench/WindNav-OOS-v1", split="test-4")
    plain = gym.make("ShiftBench/WindNav-IS-v1", meta_episode=False, thrust=0.15, drag=0.2, goal_radius=0.03)
    ```

    * ``task_distribution``: a :class:`shiftbench.Distribution` of winds (world units per step squared).
    * ``thrust`` = 0.15: the velocity change per step per unit action (world units per step squared).
    * ``drag`` = 0.2: the fraction of the velocity lost per step, in ``(0, 1]``.
    * ``goal_radius`` = 0.03: success radius in world units.
    * ``target`` = ``(1/sqrt 2, 1/sqrt 2)``: the fixed target in world units.
    * ``arena_half_width`` = 2.0: positions are clipped to ``|x|, |y| <=`` this (world units); a wall stops the
      motion into it.
    * ``render_mode``: ``None`` or ``"rgb_array"``.

    ## Shift

    The wind ``w_T = (D cos t, D sin t)``, ``t ~ U(0, 2 pi)``, a dynamics shift, with Table 2's laws as in v0.
    Train: ``D ~ U(0, 0.05)`` (OOS) or ``D ~ Exp(40)`` (IS); test splits: ``D ~ U(0, 0.05), U(0.05, 0.06),
    U(0.06, 0.07), U(0.07, 0.08), U(0.08, 0.09)``.

    ## Version History

    * v1: the wind a force on a point mass with unobserved velocity, thrust 0.15, drag 0.2, success radius 0.03.
    * v0: ``s' = s + 0.2 a + w_T``, success radius 0.1 (:class:`WindNavEnv`); superseded: it did not separate
      methods.
    """

    physics_cls = WindNavV1Physics

    def __init__(
        self,
        task_distribution: Distribution | None = None,
        render_mode: str | None = None,
        thrust: float = 0.15,
        drag: float = 0.2,
        goal_radius: float = 0.03,
        target: tuple[float, float] = DEFAULT_TARGET,
        arena_half_width: float = 2.0,
    ) -> None:
        super().__init__(
            task_distribution,
            render_mode,
            thrust=thrust,
            drag=drag,
            goal_radius=goal_radius,
            target=target,
            arena_half_width=arena_half_width,
        )
