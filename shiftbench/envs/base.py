"""What every ShiftBench env shares: the task drawn from a distribution, action sanitising, argument checks.

A family with a native vector env keeps its physics in a batched class (:class:`BatchedPhysics`: numpy for the
2-D navigation families, :class:`NavPhysics`; MuJoCo's batched rollouts for the MuJoCo navigation families,
:mod:`shiftbench.envs.mujoco_physics`) that the plain env steps with one row and the native vector env with
``N`` rows, so both produce the same numbers.
"""

from __future__ import annotations

import math
import numbers
import os
from abc import ABC, abstractmethod
from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.distributions import (
    MAX_TASK_NORM,
    Distribution,
    check_distribution,
    check_tasks,
    describe,
    draw_tasks,
    real_array,
)

__all__ = [
    "MAX_FRAME",
    "MAX_LENGTH",
    "BatchedPhysics",
    "NavEnv",
    "NavPhysics",
    "TaskEnv",
    "check_options",
    "check_render_mode",
    "check_seed",
    "flag",
    "frame_size",
    "headless_gl",
    "positive",
    "positive_int",
    "sanitize_action",
    "task_vector",
]

#: Largest length a physics parameter may take (world units: metres in the MuJoCo families), e.g. a step size, a
#: goal radius or the arena's half-width. The defaults are below 3; the bound keeps positions, distances and
#: float32 observations finite (with tasks of norm at most ``MAX_TASK_NORM``).
MAX_LENGTH = 1e6


def positive(name: str, value: Any, at_most: float = math.inf, *, zero: bool = False) -> float:
    """``value`` as a float if it is a finite real number in ``(0, at_most]`` (``[0, at_most]`` with ``zero``), else
    a ``ValueError`` naming ``name`` and the bound. Bools, strings and ints beyond float64 are refused."""
    lower = ">= 0" if zero else "> 0"
    bound = lower if at_most == math.inf else f"{lower} and at most {at_most:g}"
    error = f"{name} must be a finite number {bound}, got {describe(value)}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(error)
    try:
        x = float(value)
    except OverflowError as e:
        raise ValueError(error) from e
    if not (math.isfinite(x) and (x >= 0 if zero else x > 0) and x <= at_most):
        raise ValueError(error)
    return x


def positive_int(name: str, value: Any, at_most: int | None = None, why: str = "") -> int:
    """``value`` as an int if it is an integer >= 1 (not a bool) and at most ``at_most``, else a ``ValueError``
    naming ``name``, the bound and ``why`` it holds."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        bound = "" if at_most is None else f" and at most {at_most}{why}"
        raise ValueError(f"{name} must be an integer >= 1{bound}, got {describe(value)}")
    if at_most is not None and value > at_most:
        raise ValueError(f"{name} must be an integer >= 1 and at most {at_most}{why}, got {describe(value)}")
    return int(value)


def flag(name: str, value: Any) -> bool:
    """``value`` if it is a bool (``True``/``False``, or a numpy bool), else a ``ValueError`` naming ``name``: a
    string such as ``"False"`` or a number is not silently read as a truth value."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool (True or False), got {type(value).__name__} {describe(value)}")
    return bool(value)


def check_seed(value: Any, name: str = "seed") -> int | None:
    """``value`` as an int if it is ``None`` or an integer >= 0 (not a bool; numpy integers too), as Gymnasium's
    seeding takes, else a ``ValueError`` naming ``name``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name} must be None or an integer >= 0, got {describe(value)}")
    return int(value)


def check_options(value: Any, keys: tuple[str, ...]) -> dict[str, Any]:
    """``reset``'s ``options`` as a dict: ``None`` or a dict whose keys are among ``keys``, else a ``ValueError``."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(
            f"options must be None or a dict (keys {', '.join(keys)}), got {type(value).__name__} {describe(value)}"
        )
    unknown = [key for key in value if key not in keys]
    if unknown:
        raise ValueError(f"options may only hold the keys {', '.join(keys)}, got {describe(unknown)}")
    return dict(value)


def check_render_mode(value: Any, modes: list[str]) -> str | None:
    """``value`` if it is ``None`` or one of ``modes``, else a ``ValueError`` naming ``render_mode``."""
    if value is not None and not (isinstance(value, str) and value in modes):
        raise ValueError(f"render_mode must be one of {modes} or None, got {describe(value)}")
    return value


#: Largest frame side ``width``/``height`` a MuJoCo env renders, pixels (OSMesa's default buffer limit).
MAX_FRAME = 4096


def frame_size(width: Any, height: Any) -> tuple[int, int]:
    """``(width, height)`` of rendered frames if both are integers in ``[1, MAX_FRAME]`` pixels, else a
    ``ValueError`` naming the one that is not (as Gymnasium's MuJoCo envs take them)."""
    return positive_int("width", width, MAX_FRAME), positive_int("height", height, MAX_FRAME)


def headless_gl(render_mode: str | None) -> None:
    """Pick MuJoCo's OSMesa software renderer for ``rgb_array`` frames when no display and no ``MUJOCO_GL`` is set
    (machines without a GPU; Debian's ``libosmesa6``). A ``MUJOCO_GL`` the user set is kept."""
    if render_mode == "rgb_array" and "MUJOCO_GL" not in os.environ and "DISPLAY" not in os.environ:
        os.environ["MUJOCO_GL"] = "osmesa"


def task_vector(value: Any, name: str = "task", at_most: float = MAX_TASK_NORM) -> np.ndarray:
    """``value`` as a finite float64 task vector of shape ``(2,)`` and norm at most ``at_most`` (world units), else a
    ``ValueError`` naming ``name``."""
    return check_tasks(value, None, name, at_most=at_most)


def sanitize_action(action: Any, space: gym.spaces.Box, batch: int | None = None) -> np.ndarray:
    """The action as float64, NaN replaced by 0 and clipped to ``space`` (so inf reads as the bound): no input gives
    a non-finite state.

    Args:
        action: real numbers (ints or floats) of shape ``space.shape``, or ``(batch, *space.shape)`` when ``batch``
            is given.
        space: the (single-env) action space.
        batch: number of envs for a batched action.

    Raises:
        ValueError: naming ``action`` when it is not an array of real numbers (bools, complex numbers, strings,
            ``None``) or does not have the expected shape.
    """
    shape = space.shape if batch is None else (batch, *space.shape)
    a = real_array(action, "action", f"be an array of shape {shape}")
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    return np.clip(np.nan_to_num(a, nan=0.0), space.low, space.high)


class TaskEnv(gym.Env):
    """Base of every ShiftBench env: holds the task distribution and picks the task at reset.

    ``reset()`` draws the task from ``task_distribution`` with ``self.np_random``; ``reset(options={"task": x})``
    fixes it; ``info["task"]`` always reports it. ``reward_bounds`` is the range of one step's reward (the
    meta-episode's ``prev_reward`` entry lies in it).

    Every argument goes through this module's checks, which raise a ``ValueError`` naming it: physics parameters
    are finite numbers within their bounds (:func:`positive`, lengths at most :data:`MAX_LENGTH`), ``seed`` is
    ``None`` or an int >= 0, ``options`` a dict with the key ``"task"`` only, every task (given or drawn) finite,
    of shape ``(2,)`` and of norm at most ``MAX_TASK_NORM``, and actions real numbers of the action's shape
    (:func:`sanitize_action`). So every accepted input gives a finite observation, reward and ``info["task"]``.
    """

    reward_bounds: tuple[float, float] = (-np.inf, np.inf)
    #: The observation entries the reward depends on (the position of what must reach the target: a point, a
    #: chassis, a torso, a gripper, a block; x and y first): the state space in which appendix A.1's structured
    #: reward VAE places a task's rewarded states. ``None``: not declared.
    reward_dims: tuple[int, ...] | None = None

    def __init__(self, task_distribution: Distribution) -> None:
        self.task_distribution = check_distribution(task_distribution)
        self.task = np.zeros(2)

    def _reset_task(self, seed: Any, options: Any) -> int | None:
        """Seed ``self.np_random`` and set ``self.task``: ``options["task"]``, or a draw from the distribution;
        either is checked (finite, shape ``(2,)``, norm at most ``MAX_TASK_NORM``). Returns the checked seed (a
        Python int or ``None``), for the simulator's own reset."""
        seed, options = check_seed(seed), check_options(options, ("task",))
        super().reset(seed=seed)
        if options.get("task") is not None:
            self.task = task_vector(options["task"], 'options["task"]')
        else:
            self.task = draw_tasks(self.task_distribution, self.np_random, 1)[0]
        return seed


class BatchedPhysics(ABC):
    """What the native vector env (:class:`shiftbench.vector.NavVectorEnv`) steps: ``n`` copies of a family's
    physics held as arrays, the state of copy ``i`` in row ``i`` of an ``(n, state_dim)`` float64 array, the task
    of each copy in a row of ``(n, 2)``.

    A subclass gives the start states, the observation and one step (next state, reward, success); a family whose
    episodes can end early (the Ant flipping) also says when (:meth:`terminated`) and under which ``info`` key its
    plain env reports it.
    """

    obs_dim: int
    action_dim: int
    state_dim: int
    reward_bounds: tuple[float, float]
    #: Whether start states are random: :meth:`initial_state` then draws each copy's from that copy's generator.
    random_start = False
    #: The plain env's ``info`` key that reports an early end of its episode (``"flipped"``); ``None``: never ends.
    termination_key: str | None = None

    @abstractmethod
    def initial_state(self, tasks: np.ndarray, rngs: list[np.random.Generator] | None = None) -> np.ndarray:
        """Start states ``(n, state_dim)`` of copies playing ``tasks`` ``(n, 2)`` (where the task places something
        in the world: ObjectLoc's cube); with :attr:`random_start`, copy ``i``'s drawn from ``rngs[i]``."""

    @abstractmethod
    def observation_space(self) -> gym.spaces.Box:
        """The single-copy observation space (float32)."""

    @abstractmethod
    def observation(self, state: np.ndarray) -> np.ndarray:
        """The observation of each copy, shape ``(n, obs_dim)``, float32."""

    @abstractmethod
    def step(self, state: np.ndarray, action: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(next_state (n, state_dim), reward (n,), success (n,) bool)`` for sanitised actions
        ``(n, action_dim)``."""

    def terminated(self, state: np.ndarray) -> np.ndarray:
        """Whether each copy's episode ended on arriving at ``state`` ``(n, state_dim)``, ``(n,)`` bool: never,
        unless the family has a :attr:`termination_key`."""
        return np.zeros(len(state), dtype=bool)

    def goal_tasks(self, goals: np.ndarray) -> np.ndarray:
        """The tasks ``(n, 2)`` whose targets are ``goals``, points of the reward space ``(n, len(reward_dims))``.
        Here: their first two entries, where a target's position is its task (the navigation families)."""
        return np.asarray(goals)[:, :2].astype(np.float64)

    def imagined_tasks(self, tasks: np.ndarray, goals: np.ndarray | None) -> np.ndarray:
        """The tasks ``(n, 2)`` that copies playing imagined tasks (paid by a learned reward, DiAMetR's appendix A.1)
        play in this physics: ``tasks`` are their real draws, ``goals`` the reward model's decoded targets in the
        reward space (``(n, len(reward_dims))``; ``None`` for a model that decodes none). Here: the goals' tasks
        (:meth:`goal_tasks`), else the draws."""
        return tasks if goals is None else self.goal_tasks(goals)

    def close(self) -> None:
        """Release what the physics holds (a thread pool); nothing here."""
        return None


class NavPhysics(BatchedPhysics):
    """Batched physics of a 2-D navigation family: ``n`` copies stepped in a few numpy operations.

    The state has shape ``(n, state_dim)``; its first two columns are the position, kept in the square
    ``|x|, |y| <= arena_half_width``, and the observation is the position alone. The task is a vector per
    copy, shape ``(n, 2)``. Rewards are sparse, in ``reward_bounds``.
    """

    obs_dim = 2
    action_dim = 2
    #: Columns of the state: the position (2), then whatever else the physics keeps (a velocity, say).
    state_dim = 2
    reward_bounds = (0.0, 1.0)
    arena_half_width: float
    #: Largest arena half-width accepted (world units): keeps the observation bounds well inside float32.
    MAX_ARENA_HALF_WIDTH = MAX_LENGTH

    def initial_state(self, tasks: np.ndarray, rngs: list[np.random.Generator] | None = None) -> np.ndarray:
        """Start states: at ``(0, 0)`` and at rest, shape ``(n, state_dim)`` for ``tasks`` ``(n, 2)`` (no randomness:
        ``rngs`` unused)."""
        return np.zeros((len(tasks), self.state_dim))

    def observation_space(self) -> gym.spaces.Box:
        """The single-copy observation space: positions within the arena, float32."""
        w = self.arena_half_width
        return gym.spaces.Box(-w, w, (self.obs_dim,), np.float32)

    @staticmethod
    def observation(state: np.ndarray) -> np.ndarray:
        """The observation of each copy (its position), shape ``(n, 2)``, float32."""
        return state[:, :2].astype(np.float32)

    def observed_state(self, position: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """The state, ``(n, state_dim)``, as an observer of the last two positions (``(n, 2)`` each; ``previous``
        ``None`` on an inner episode's first step) reconstructs it: here the position itself."""
        return position

    goal_radius: float

    def reward(self, state: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,), success (n,) bool)`` of arriving at ``state`` ``(n, state_dim)``: 1 when its position is
        within ``goal_radius`` of the task's goal, else 0."""
        goal = self.goal(task)
        success = np.hypot(state[:, 0] - goal[:, 0], state[:, 1] - goal[:, 1]) <= self.goal_radius
        return success.astype(np.float64), success

    def clip(self, state: np.ndarray) -> np.ndarray:
        """Positions ``(n, 2)`` clipped to the arena."""
        return np.clip(state, -self.arena_half_width, self.arena_half_width)

    def settle(self, state: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        """``next_state`` ``(n, state_dim)`` as the physics keeps it after a step from ``state``: its position
        clipped to the arena (so a model's predicted step, DiAMetR's imagined dynamics, obeys the walls too)."""
        return self.clip(next_state)

    @abstractmethod
    def goal(self, task: np.ndarray) -> np.ndarray:
        """Where the reward is, per copy, shape ``(n, 2)``."""

    @abstractmethod
    def oracle_action(self, state: np.ndarray, task: np.ndarray) -> np.ndarray:
        """The action of a controller told the task in ``state`` ``(n, state_dim)``: it reaches the goal and stays
        there, shape ``(n, 2)``."""


class NavEnv(TaskEnv):
    """A plain (single-episode) 2-D navigation env over a :class:`NavPhysics`; no time limit of its own."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    physics_cls: type[NavPhysics]
    reward_dims = (0, 1)  # the observation is the position
    #: Half-width of the square the ``rgb_array`` frame shows, in world units, and its centre.
    view_half_width = 1.0
    view_centre = (0.0, 0.0)

    def __init__(self, task_distribution: Distribution, render_mode: str | None = None, **physics: Any) -> None:
        super().__init__(task_distribution)
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.physics = self.physics_cls(**physics)
        self.reward_bounds = self.physics.reward_bounds
        self.observation_space = self.physics.observation_space()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.physics.action_dim,), np.float32)
        self._state = self.physics.initial_state(self.task[None])

    def _info(self, success: bool) -> dict[str, Any]:
        return {"task": self.task.copy(), "is_success": success}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._reset_task(seed, options)
        self._state = self.physics.initial_state(self.task[None])
        return self.physics.observation(self._state)[0], self._info(False)

    def step(self, action):
        a = sanitize_action(action, self.action_space)[None]
        self._state, reward, success = self.physics.step(self._state, a, self.task[None])
        return self.physics.observation(self._state)[0], float(reward[0]), False, False, self._info(bool(success[0]))

    def oracle_action(self) -> np.ndarray:
        """What a controller told the task does now, shape ``(2,)``."""
        return self.physics.oracle_action(self._state, self.task[None])[0]

    def render(self) -> np.ndarray | None:
        """A top-down ``(256, 256, 3)`` uint8 frame: train-disc rings (grey), goal (green), agent (blue)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        from shiftbench.envs._canvas import Canvas

        canvas = Canvas(self.view_centre, self.view_half_width)
        for radius in self._rings():
            canvas.ring((0.0, 0.0), radius, (190, 190, 190))
        canvas.disc(self.physics.goal(self.task[None])[0], self.physics.goal_radius, (120, 200, 120))
        canvas.disc(self._state[0, :2], 0.03, (40, 80, 220))
        return canvas.image

    def _rings(self) -> tuple[float, ...]:
        return ()
