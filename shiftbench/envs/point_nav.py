"""PointNav: a point robot searches the plane for an unobserved target (appendix D, Tables 1 and 2)."""

from __future__ import annotations

import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, NavEnv, NavPhysics, positive

__all__ = ["PointNavEnv", "PointNavPhysics"]


class PointNavPhysics(NavPhysics):
    """``s' = s + step_size * a``; reward 1 when ``||s' - s_T|| <= goal_radius``.

    Args:
        step_size: distance moved per unit action per step (world units), default 0.1.
        goal_radius: success radius around the target (world units), default 0.2.
        arena_half_width: positions are clipped to ``|x|, |y| <=`` this (world units), default 2.0.

    Each is a finite number in ``(0, MAX_LENGTH = 1e6]``.
    """

    def __init__(self, step_size: float = 0.1, goal_radius: float = 0.2, arena_half_width: float = 2.0) -> None:
        self.step_size = positive("step_size", step_size, MAX_LENGTH)
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        self.arena_half_width = positive("arena_half_width", arena_half_width, self.MAX_ARENA_HALF_WIDTH)

    def step(self, state: np.ndarray, action: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, ...]:
        next_state = self.clip(state + self.step_size * action)
        return (next_state, *self.reward(next_state, task))

    def goal(self, task: np.ndarray) -> np.ndarray:
        return task

    def oracle_action(self, state: np.ndarray, task: np.ndarray) -> np.ndarray:
        return np.clip((task - state) / self.step_size, -1.0, 1.0)


class PointNavEnv(NavEnv):
    """
    ## Description

    A point robot starts at the origin of the plane and must find a target ``s_T`` it cannot see. It is
    rewarded on every step it spends within ``goal_radius`` of the target, so an agent that does not know the
    target must search: one circle of radius 0.3 (about 22 steps) covers the train disc ``||s_T|| <= 0.5``,
    two circles (about 58 of the 60 steps) are needed to cover the outermost test ring at 0.7. Robustness to
    the shift therefore costs return on the train tasks: the trade-off DiAMetR studies. The varibad /
    pomdp-baselines point robot with the task distributions of Table 2 of the DiAMetR appendix.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the velocity command; the robot moves ``step_size * a`` per step. Actions
    are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(-2, 2, (2,), float32)``: positions stay in the arena ``|x|, |y| <= arena_half_width``; the target
    is never observed.

    | Num | Observation | Min  | Max |
    |-----|-------------|------|-----|
    | 0   | x position  | -2.0 | 2.0 |
    | 1   | y position  | -2.0 | 2.0 |

    ## Rewards

    1 on every step whose next position is within ``goal_radius`` of ``s_T``, else 0 (sparse).
    ``info["is_success"]`` is that same test.

    ## Starting State

    The robot starts at ``(0, 0)``. The task is drawn from ``task_distribution`` with ``self.np_random`` at
    every ``reset()``, unless ``reset(options={"task": s_T})`` fixes it; ``info["task"]`` reports it.

    ## Episode End

    The env never terminates. Registered IDs add the time limit ``H = 60`` (``meta_episode=False``), or the
    meta-episode of ``k = 2`` inner episodes (the default).

    ## Arguments

    ```python
    import gymnasium as gym
    import shiftbench

    env = gym.make("ShiftBench/PointNav-OOS-v0", split="test-2")  # meta-episode, k * H = 120 steps
    plain = gym.make("ShiftBench/PointNav-OOS-v0", meta_episode=False, step_size=0.1, goal_radius=0.2)
    ```

    * ``task_distribution``: a :class:`shiftbench.Distribution` of targets (world units).
    * ``step_size`` = 0.1: world units per step per unit action.
    * ``goal_radius`` = 0.2: success radius in world units.
    * ``arena_half_width`` = 2.0: positions are clipped to ``|x|, |y| <=`` this (world units); every goal lies
      well inside (the farthest test target plus its radius is 0.9 from the start).
    * ``render_mode``: ``None`` or ``"rgb_array"`` (a top-down frame of the unit square around the origin).

    ## Shift

    The target ``s_T = (D cos t, D sin t)``, ``t ~ U(0, 2 pi)``. Train: ``D ~ U(0, 0.5)`` (OOS) or
    ``D ~ Exp(5)`` (IS); test splits: ``D ~ U(0, 0.5), U(0.5, 0.55), U(0.55, 0.6), U(0.6, 0.65), U(0.65, 0.7)``.

    ## Version History

    * v0: initial version.
    """

    physics_cls = PointNavPhysics

    def __init__(
        self,
        task_distribution: Distribution | None = None,
        render_mode: str | None = None,
        step_size: float = 0.1,
        goal_radius: float = 0.2,
        arena_half_width: float = 2.0,
    ) -> None:
        if task_distribution is None:
            from shiftbench.suites import suite

            task_distribution = suite("PointNav-OOS").train
        super().__init__(
            task_distribution,
            render_mode,
            step_size=step_size,
            goal_radius=goal_radius,
            arena_half_width=arena_half_width,
        )

    def _rings(self) -> tuple[float, ...]:
        return (0.5, 0.7)  # the train disc and the outermost test ring (Table 2)
