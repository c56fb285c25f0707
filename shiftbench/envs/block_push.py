"""BlockPush: the Fetch arm of gymnasium-robotics pushes a block to an unobserved target on the table (appendix D)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, positive, sanitize_action
from shiftbench.envs.fetch import FRAME_SKIP, FetchBatchedEnv, FetchPhysics, FetchTaskEnv

__all__ = ["BlockPushEnv", "BlockPushPhysics", "BlockPushV1Env", "push"]

#: Where the block starts (world metres, on the table's surface) and the metres one task unit spans.
BLOCK_START = np.array([1.15, 0.60])
SCALE = 0.3
#: Observation bounds (m, m per step, rad); observations are clipped to them.
_HIGH = np.array([2.0, 1.5, 1.2, 0.1, 0.1, 0.1, 2.0, 1.5, 1.2, math.pi], dtype=np.float32)
_LOW = np.array([0.5, 0.0, 0.0, -0.1, -0.1, -0.1, 0.5, 0.0, 0.0, -math.pi], dtype=np.float32)


class BlockPushEnv(FetchTaskEnv):
    """
    ## Description

    The Fetch arm of gymnasium-robotics (its ``FetchPush`` scene: the robot, a table, a 5 cm block; fingers held
    closed) must push the block to a target it never observes. The block starts at ``(1.15, 0.60)`` m, near the
    table's near-left corner (the table top spans x 1.05-1.55 m, y 0.40-1.10 m); the target lies at
    ``BLOCK_START + 0.3 * (D cos t, D sin t)`` with ``t ~ U(0, pi/2)``: **one task unit is 0.3 m**, so the
    farthest test target (D = 1) is at ``(1.45, 0.90)`` at most, at least 0.1 m inside every table edge.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``: Fetch's own: the gripper's ``dx, dy, dz`` (times 0.05 m per step, through the
    mocap weld) and a gripper command, which is ignored (the fingers stay closed, as in ``FetchPush``). Actions are
    clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(low, high, (10,), float32)`` (entries clipped to the bounds): the gripper's position (3, m) and its
    displacement over the last step (3, m), the block's position (3, m) and its yaw (1, rad). The target is never
    observed.

    ## Rewards

    1 on every step on which the block's centre lies within ``goal_radius`` (0.05 m, ``FetchPush``'s threshold)
    of the target in ``(x, y)``, else 0.

    ## Starting State

    Fetch's start pose (gripper above the table at about ``(1.34, 0.75, 0.41)`` m), the block at rest at
    ``BLOCK_START``: no noise, the task is the only randomness.

    ## Episode End

    Never terminates or truncates (``gym.make(..., meta_episode=False)`` adds ``TimeLimit(H = 60)``).

    ## Arguments

    ``gym.make("ShiftBench/BlockPush-OOS-v0", split="train", k=2, goal_radius=0.05, render_mode=None)``;
    ``render_mode="rgb_array"`` renders ``width`` x ``height`` (256 x 256) frames of Fetch's default camera, the
    target shown as Fetch's red sphere (headless through OSMesa when no display is set).

    ## Shift

    ``D`` follows Table 2 (``U(0, 0.5)`` or ``Exp(4)`` to train, rings out to 1.0 to test), ``t ~ U(0, pi/2)``.
    BlockPush-IS's ``Exp(4)`` train law is unbounded: beyond ``D = 4/3`` (0.4 m, the table's far edge along x) a
    target can be off the table, ``P(D > 4/3) = exp(-16/3) = 0.5%`` of its train tasks.

    ## Version History

    * v0: first version.
    """

    reward_dims = (6, 7)  # the block's x, y: its distance to the target is the reward

    def __init__(
        self,
        task_distribution: Distribution,
        render_mode: str | None = None,
        goal_radius: float = 0.05,
        width: int = 256,
        height: int = 256,
    ) -> None:
        super().__init__(task_distribution, render_mode, goal_radius, width, height)
        self.observation_space = gym.spaces.Box(_LOW, _HIGH, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    def object_start(self) -> np.ndarray:
        return BLOCK_START

    def target(self) -> np.ndarray:
        """The target's world ``(x, y)`` in metres."""
        return BLOCK_START + SCALE * self.task

    def _obs(self) -> np.ndarray:
        dt = self.fetch.n_substeps * self.model.opt.timestep
        grip_velp = self._utils.get_site_xvelp(self.model, self.data, "robot0:grip") * dt
        xmat = self._utils.get_site_xmat(self.model, self.data, "object0")
        yaw = math.atan2(xmat[1, 0], xmat[0, 0])
        raw = np.concatenate([self.grip(), grip_velp, self.cube(), [yaw]])
        return np.clip(np.nan_to_num(raw, nan=0.0), _LOW, _HIGH).astype(np.float32)

    def _success(self) -> bool:
        return bool(np.hypot(*(self.cube()[:2] - self.target())) <= self.goal_radius)

    def _info(self, success: bool) -> dict[str, Any]:
        return {"task": self.task.copy(), "is_success": success}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._reset_fetch(seed, options)
        self.fetch.goal = np.array([*self.target(), self.fetch.height_offset])  # drawn as Fetch's target sphere
        return self._obs(), self._info(self._success())

    def step(self, action):
        self.fetch.step(sanitize_action(action, self.action_space).astype(np.float32))
        success = self._success()
        return self._obs(), float(success), False, False, self._info(success)

    def oracle_action(self) -> np.ndarray:
        """A pusher told the task (:func:`push`), shape ``(4,)``."""
        return push(self.grip()[None], self.cube()[None], self.target()[None], self.goal_radius)[0]

    def oracle_actions(self, observations: np.ndarray, tasks: np.ndarray) -> np.ndarray:
        """The same pusher from observations alone (``(n, 10)``, this env's: the gripper's position at ``[0:3]``,
        the block's at ``[6:9]``) and the tasks ``(n, 2)``. Shape ``(n, 4)``."""
        target = BLOCK_START + SCALE * np.asarray(tasks, dtype=np.float64)
        return push(observations[:, 0:3], observations[:, 6:9], target, self.goal_radius)


def push(grip: np.ndarray, block: np.ndarray, target: np.ndarray, goal_radius: float) -> np.ndarray:
    """Actions ``(n, 4)`` of a pusher told the targets: go behind the block (above it when near, so as not to
    knock it), descend, push it along the block-to-target line while steering the contact point back onto it; stop
    once the block is within ``0.3 goal_radius`` of the target. ``grip``, ``block``: world positions ``(n, 3)``
    metres; ``target``: world ``(x, y)`` ``(n, 2)`` metres."""
    grip, block = np.asarray(grip, dtype=np.float64), np.asarray(block, dtype=np.float64)
    to_target = np.asarray(target, dtype=np.float64) - block[:, :2]
    distance = np.hypot(to_target[:, 0], to_target[:, 1])
    d = to_target / np.maximum(distance, 1e-9)[:, None]
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
    rel = grip[:, :2] - block[:, :2]
    along, across = (rel * d).sum(1), (rel * normal).sum(1)
    pushing = (along < -0.03) & (np.abs(across) < 0.015) & (grip[:, 2] < block[:, 2] + 0.02)
    # in pushing position: push on, steering back on the line
    step = np.minimum(distance, 0.05)[:, None]
    on_line = np.concatenate([grip[:, :2] + step * d - across[:, None] * normal, block[:, 2:3]], axis=1)
    # else: travel above the block to behind it, rising first when near it, then come down
    behind = block[:, :2] - 0.055 * d
    arrived = np.hypot(*(grip[:, :2] - behind).T) <= 0.01
    rise = (np.hypot(rel[:, 0], rel[:, 1]) < 0.15) & (grip[:, 2] < block[:, 2] + 0.05)
    xy = np.where(rise[:, None], grip[:, :2], behind)
    travel = np.concatenate([xy, block[:, 2:3] + 0.07], axis=1)
    descend = np.concatenate([behind, block[:, 2:3]], axis=1)
    goal = np.where(pushing[:, None], on_line, np.where(arrived[:, None], descend, travel))
    move = np.clip((goal - grip) / 0.05, -1.0, 1.0)
    move[distance < 0.3 * goal_radius] = 0.0
    return np.concatenate([move, np.zeros((len(move), 1))], axis=1).astype(np.float32)


class BlockPushPhysics(FetchPhysics):
    """BlockPush's batched physics (v1; see :class:`BlockPushEnv` for the task, the observation and the reward):
    :class:`~shiftbench.envs.fetch.FetchPhysics` with Fetch's own action (``MujocoFetchEnv``'s mocap step: the
    translation times 0.05 m in float32, Fetch's ``[1, 0, 1, 0]`` added to the gripper's quaternion, the gripper
    command ignored) and sensors for the grip site's velocity and the block's position and x axis.

    Args:
        goal_radius: metres, in ``(0, MAX_LENGTH]``.
        num_threads: see :class:`~shiftbench.envs.mujoco_physics.MujocoPhysics`.
    """

    obs_dim = 10
    action_dim = 4
    reward_bounds = (0.0, 1.0)

    def __init__(self, goal_radius: float = 0.05, num_threads: int | None = None) -> None:
        import mujoco

        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        site = mujoco.mjtObj.mjOBJ_SITE
        self.family_sensors = (
            (mujoco.mjtSensor.mjSENS_FRAMELINVEL, site, "robot0:grip"),  # world frame, m/s
            (mujoco.mjtSensor.mjSENS_FRAMEPOS, site, "object0"),
            (mujoco.mjtSensor.mjSENS_FRAMEXAXIS, site, "object0"),  # the block's x axis: its yaw
        )
        super().__init__(num_threads)
        self._dt = FRAME_SKIP * self.model.opt.timestep

    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(_LOW, _HIGH, dtype=np.float32)

    def object_start(self, tasks: np.ndarray) -> np.ndarray:
        return np.tile(BLOCK_START, (len(tasks), 1))

    def target(self, tasks: np.ndarray) -> np.ndarray:
        """The targets' world ``(x, y)`` in metres, ``(n, 2)``."""
        return BLOCK_START + SCALE * np.asarray(tasks, dtype=np.float64)

    def goal_tasks(self, goals: np.ndarray) -> np.ndarray:
        """The tasks of targets of the block's world ``x, y``: ``(goal - BLOCK_START) / SCALE``, ``(n, 2)``."""
        return (np.asarray(goals)[:, :2].astype(np.float64) - BLOCK_START) / SCALE

    def mocap(self, body: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Fetch's mocap step: the body's position plus ``0.05`` times the translation (computed in float32, as
        Fetch computes it from a float32 action), its quaternion plus ``[1, 0, 1, 0]`` (MuJoCo normalises it)."""
        move = action[:, :3].astype(np.float32) * np.float32(0.05)
        return np.concatenate([body[:, :3] + move.astype(np.float64), body[:, 3:7] + [1.0, 0.0, 1.0, 0.0]], axis=1)

    def observation(self, state: np.ndarray) -> np.ndarray:
        """The grip site's position and its displacement over a step (velocity times the step's 0.02 s), the
        block's position and yaw, clipped to the bounds: ``(n, 10)`` float32."""
        family = state[:, self._family]
        yaw = np.arctan2(family[:, 7], family[:, 6])
        raw = np.concatenate([self.grip(state), family[:, :3] * self._dt, family[:, 3:6], yaw[:, None]], axis=1)
        return np.clip(np.nan_to_num(raw, nan=0.0), _LOW, _HIGH).astype(np.float32)

    def reward(self, state: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,), success (n,) bool)``: 1 where the block's centre lies within ``goal_radius`` of the
        target in ``(x, y)``."""
        block = state[:, self._family][:, 3:5]
        target = self.target(task)
        success = np.hypot(block[:, 0] - target[:, 0], block[:, 1] - target[:, 1]) <= self.goal_radius
        return success.astype(np.float64), success

    def observed_state(self, observation: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """What an observer reconstructs of the state from observations ``(n, 10)``: the observation itself (what
        :meth:`oracle_action` takes)."""
        return observation

    def oracle_action(self, observed: np.ndarray, task: np.ndarray) -> np.ndarray:
        """The pusher told the task (:func:`push`), from observations ``(n, 10)``: ``(n, 4)``."""
        return push(observed[:, 0:3], observed[:, 6:9], self.target(task), self.goal_radius)


class BlockPushV1Env(FetchBatchedEnv):
    """
    ## Description

    BlockPush v1: the task of :class:`BlockPushEnv` (v0) on its batched physics, :class:`BlockPushPhysics`, stepped
    with one row here and with ``N`` in the native vector env (``gym.make_vec(..., vectorization_mode=
    "vector_entry_point")``), which equals ``sync`` step for step. The Fetch arm must push a block from
    ``(1.15, 0.60)`` m to a target it never observes, at ``BLOCK_START + 0.3 * (D cos t, D sin t)``.

    What differs from v0: each env step starts MuJoCo's constraint solver cold (``mujoco.rollout`` returns states,
    not the solver's warm start; docs/measurements.md#fetch-batched measures what that changes on ObjectLoc);
    the gripper's displacement and the block's pose are read by MuJoCo's sensors (frame velocity, position and x
    axis) rather than by gymnasium-robotics' helpers.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``, as v0: the gripper's ``dx, dy, dz`` (times 0.05 m per step) and a gripper
    command, which is ignored. Actions are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(low, high, (10,), float32)`` (entries clipped to the bounds), as v0: the gripper's position (3, m) and its
    displacement over the last step (3, m), the block's position (3, m) and its yaw (1, rad).

    ## Rewards

    1 on every step on which the block's centre lies within ``goal_radius`` (0.05 m) of the target in ``(x, y)``.

    ## Starting State

    Fetch's start pose, the block at rest at ``BLOCK_START``: no noise, the task is the only randomness.

    ## Episode End

    Never terminates or truncates (``gym.make(..., meta_episode=False)`` adds ``TimeLimit(H = 60)``).

    ## Arguments

    ``gym.make("ShiftBench/BlockPush-OOS-v1", split="train", k=2, goal_radius=0.05, render_mode=None)``;
    ``render_mode="rgb_array"`` renders ``width`` x ``height`` (256 x 256) frames of Fetch's default camera, the
    target shown as Fetch's red sphere.

    ## Shift

    As v0: ``D`` follows Table 2 (``U(0, 0.5)`` or ``Exp(4)`` to train, rings out to 1.0 to test), ``t ~ U(0,
    pi/2)``.

    ## Version History

    * v1: the batched physics (this class).
    * v0: :class:`BlockPushEnv`, stepped by gymnasium-robotics' ``MujocoFetchEnv``.
    """

    physics_cls = BlockPushPhysics
    reward_dims = (6, 7)  # the block's x, y: its distance to the target is the reward

    def __init__(
        self,
        task_distribution: Distribution,
        render_mode: str | None = None,
        goal_radius: float = 0.05,
        width: int = 256,
        height: int = 256,
    ) -> None:
        super().__init__(task_distribution, render_mode, width, height, goal_radius=goal_radius)
        self.goal_radius = self.physics.goal_radius

    def render_target(self) -> np.ndarray:
        """The target, drawn as Fetch's red sphere on the table: world ``(3,)`` metres."""
        return np.array([*self.physics.target(self.task[None])[0], self.physics.object_height])
