"""WheeledNav: a differential-drive robot of our own, in MuJoCo, drives to an unobserved target (appendix D)."""

from __future__ import annotations

import math
import pathlib

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, positive
from shiftbench.envs.mujoco_physics import MujocoNavEnv, MujocoPhysics

__all__ = ["WheeledNavEnv", "WheeledNavPhysics"]

MODEL = pathlib.Path(__file__).parent / "assets" / "wheeled_nav.xml"
FRAME_SKIP = 10  # Table 1; with the model's 0.01 s timestep one env step is 0.1 s
#: Observation bounds: positions (m), the quaternion, velocities (m/s, rad/s); observations are clipped to them.
_HIGH = np.array([10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0, 5.0, 5.0, 20.0, 40.0, 40.0], dtype=np.float32)
_LOW = -_HIGH
_LOW[2] = 0.0


def _yaw(quat: np.ndarray) -> np.ndarray:
    """The heading (rad) of orientation quaternions ``(n, 4)`` (``w, x, y, z``): ``(n,)``."""
    w, x, y, z = quat.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class WheeledNavPhysics(MujocoPhysics):
    """WheeledNav's batched physics (see :class:`WheeledNavEnv` for the robot, its observation and reward).

    Args:
        goal_radius: metres, in ``(0, MAX_LENGTH]``.
        num_threads: see :class:`~shiftbench.envs.mujoco_physics.MujocoPhysics`.
    """

    model_path = MODEL
    frame_skip = FRAME_SKIP
    obs_dim = 12
    action_dim = 2
    reward_bounds = (0.0, 1.0)

    def __init__(self, goal_radius: float = 0.2, num_threads: int | None = None) -> None:
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        super().__init__(num_threads)
        self.target_site = self.model.site("target").id
        self.model.site_size[self.target_site, 0] = self.goal_radius
        self._wheels = [self.model.joint(name).dofadr[0] for name in ("left", "right")]

    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(_LOW, _HIGH, dtype=np.float32)

    def observation(self, state: np.ndarray) -> np.ndarray:
        """Chassis position and quaternion, its linear velocity and yaw rate, the wheel speeds, clipped to the
        bounds: ``(n, 12)`` float32."""
        qpos, qvel = self.qpos(state), self.qvel(state)
        raw = np.concatenate([qpos[:, :7], qvel[:, :2], qvel[:, 5:6], qvel[:, self._wheels]], axis=1)
        return np.clip(np.nan_to_num(raw, nan=0.0), _LOW, _HIGH).astype(np.float32)

    def reward(self, state: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,), success (n,) bool)``: 1 where the chassis ``(x, y)`` is within ``goal_radius`` of the
        target ``task`` ``(n, 2)``."""
        xy = self.qpos(state)[:, :2]
        success = np.hypot(xy[:, 0] - task[:, 0], xy[:, 1] - task[:, 1]) <= self.goal_radius
        return success.astype(np.float64), success

    def observed_state(self, observation: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """What an observer reconstructs of the state from the observations ``(n, 12)``: the observation itself
        (the pose and the velocities are observed); what :meth:`oracle_action` takes."""
        return observation

    def oracle_action(self, observed: np.ndarray, task: np.ndarray) -> np.ndarray:
        """A controller told the task, from observations ``(n, 12)``: turn toward the target, drive at it (slower
        when facing away or close), stop on it. Shape ``(n, 2)``."""
        delta = task - observed[:, :2]
        distance = np.hypot(delta[:, 0], delta[:, 1])
        error = (np.arctan2(delta[:, 1], delta[:, 0]) - _yaw(observed[:, 3:7]) + math.pi) % (2 * math.pi) - math.pi
        turn = np.clip(1.5 * error, -1.0, 1.0)
        forward = np.minimum(1.0, distance / 0.2) * np.maximum(np.cos(error), 0.0)
        action = np.clip(np.stack([forward - turn, forward + turn], axis=1), -1.0, 1.0)
        return np.where((distance < 0.5 * self.goal_radius)[:, None], 0.0, action)


class WheeledNavEnv(MujocoNavEnv):
    """
    ## Description

    A differential-drive robot (MJCF of our own, ``shiftbench/envs/assets/wheeled_nav.xml``): a 0.2 x 0.14 m
    chassis of 1 kg, two driven rear wheels of radius 0.05 m on an 0.18 m track, and a frictionless front caster
    ball. It starts at the origin facing +x and must reach a target on the floor at ``s_T = (D cos t, D sin t)``,
    which it never observes. **One task unit is one metre.** Full forward command drives it at 0.9 m/s, i.e.
    0.09 m per env step (0.1 s: the model's 0.01 s timestep, frame skip 10), close to PointNav's 0.1 per step;
    opposite commands spin it in place at about 6 rad/s (a half turn in 5 steps). So, as in PointNav, a circle of
    radius 0.3 m (about 25 steps with the way out) covers the train disc within the 60 steps of an inner episode,
    while covering the 0.7 m disc takes most of them: the coverage trade-off holds. The physics is
    :class:`WheeledNavPhysics`, stepped with one row here and with ``N`` in the native vector env (each step
    starts MuJoCo's solver cold: :mod:`shiftbench.envs.mujoco_physics`).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the left and right wheel speed targets as fractions of 20 rad/s (velocity
    servos). Actions are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(low, high, (12,), float32)``: chassis ``x, y, z`` (m), its orientation quaternion ``w, x, y, z``, its
    world linear velocity ``vx, vy`` (m/s) and yaw rate (rad/s), and the two wheel speeds (rad/s). Entries are
    clipped to the bounds (|x|, |y| <= 10 m, speeds <= 5 m/s, <= 40 rad/s). The target is never observed.

    ## Rewards

    1 on every step whose chassis ``(x, y)`` lies within ``goal_radius`` (0.2 m) of the target, else 0.

    ## Starting State

    At the origin, facing +x, at rest (no noise: the task is the only randomness).

    ## Episode End

    The plain env never terminates or truncates (``gym.make(..., meta_episode=False)`` adds
    ``TimeLimit(H = 60)``); the robot does not flip on flat ground (docs/measurements.md#wheeled-flip).

    ## Arguments

    ``gym.make("ShiftBench/WheeledNav-OOS-v0", split="train", k=2, goal_radius=0.2, render_mode=None)``;
    ``render_mode="rgb_array"`` renders ``width`` x ``height`` (256 x 256) top-down frames of the +-0.9 m square
    around the origin (headless through OSMesa when no display is set).

    ## Shift

    ``D`` follows Table 2 (``U(0, 0.5)`` or ``Exp(5)`` to train, rings out to 0.7 m to test), ``t ~ U(0, 2 pi)``.

    ## Version History

    * v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    physics_cls = WheeledNavPhysics

    def __init__(
        self,
        task_distribution: Distribution,
        render_mode: str | None = None,
        goal_radius: float = 0.2,
        width: int = 256,
        height: int = 256,
    ) -> None:
        super().__init__(task_distribution, render_mode, width, height, goal_radius=goal_radius)
        self.goal_radius = self.physics.goal_radius
        self._renderer = None
        self._data = None

    def oracle_action(self) -> np.ndarray:
        """What a controller told the task does now (:meth:`WheeledNavPhysics.oracle_action`), shape ``(2,)``."""
        observed = self.physics.observation(self._state)
        return self.physics.oracle_action(observed, self.task[None])[0].astype(np.float32)

    def render(self) -> np.ndarray | None:
        """A ``(height, width, 3)`` uint8 top-down frame (``x`` to the right, ``y`` up, +-0.9 m around the origin): the
        robot (blue chassis, red nose at its front) and the target (the translucent green disc of
        ``goal_radius``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        if self._renderer is None:  # Gymnasium's renderer: it makes the GL context MUJOCO_GL names (OSMesa here)
            import mujoco
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self._data = mujoco.MjData(self.model)
            size = {"width": self.width, "height": self.height}
            self._renderer = MujocoRenderer(self.model, self._data, **size, camera_name="top")
        self.model.site_pos[self.physics.target_site, :2] = self.task
        self.physics.set_state(self._data, self._state[0])
        return self._renderer.render("rgb_array")

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
