"""WheeledNav: a differential-drive robot of our own, in MuJoCo, drives to an unobserved target (appendix D)."""

from __future__ import annotations

import math
import pathlib
from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import (
    MAX_LENGTH,
    TaskEnv,
    check_render_mode,
    frame_size,
    headless_gl,
    positive,
    sanitize_action,
)

__all__ = ["WheeledNavEnv"]

MODEL = pathlib.Path(__file__).parent / "assets" / "wheeled_nav.xml"
FRAME_SKIP = 10  # Table 1; with the model's 0.01 s timestep one env step is 0.1 s
#: Observation bounds: positions (m), the quaternion, velocities (m/s, rad/s); observations are clipped to them.
_HIGH = np.array([10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0, 5.0, 5.0, 20.0, 40.0, 40.0], dtype=np.float32)
_LOW = -_HIGH
_LOW[2] = 0.0


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class WheeledNavEnv(TaskEnv):
    """
    ## Description

    A differential-drive robot (MJCF of our own, ``shiftbench/envs/assets/wheeled_nav.xml``): a 0.2 x 0.14 m
    chassis of 1 kg, two driven rear wheels of radius 0.05 m on an 0.18 m track, and a frictionless front caster
    ball. It starts at the origin facing +x and must reach a target on the floor at ``s_T = (D cos t, D sin t)``,
    which it never observes. **One task unit is one metre.** Full forward command drives it at 0.9 m/s, i.e.
    0.09 m per env step (0.1 s: the model's 0.01 s timestep, frame skip 10), close to PointNav's 0.1 per step;
    opposite commands spin it in place at about 6 rad/s (a half turn in 5 steps). So, as in PointNav, a circle of
    radius 0.3 m (about 25 steps with the way out) covers the train disc within the 60 steps of an inner episode,
    while covering the 0.7 m disc takes most of them: the coverage trade-off holds.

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
    reward_bounds = (0.0, 1.0)

    def __init__(
        self,
        task_distribution: Distribution,
        render_mode: str | None = None,
        goal_radius: float = 0.2,
        width: int = 256,
        height: int = 256,
    ) -> None:
        super().__init__(task_distribution)
        self.width, self.height = frame_size(width, height)
        import mujoco

        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        headless_gl(render_mode)
        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(MODEL))
        self.data = mujoco.MjData(self.model)
        self._target_site = self.model.site("target").id
        self.model.site_size[self._target_site, 0] = self.goal_radius
        self._wheels = [self.model.joint(name).dofadr[0] for name in ("left", "right")]
        self.observation_space = gym.spaces.Box(_LOW, _HIGH, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._renderer = None

    def _obs(self) -> np.ndarray:
        qpos, qvel = self.data.qpos, self.data.qvel
        raw = np.concatenate([qpos[:7], qvel[:2], qvel[5:6], qvel[self._wheels]])
        return np.clip(np.nan_to_num(raw, nan=0.0), _LOW, _HIGH).astype(np.float32)

    def _success(self) -> bool:
        return bool(np.hypot(*(self.data.qpos[:2] - self.task)) <= self.goal_radius)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._reset_task(seed, options)
        self._mujoco.mj_resetData(self.model, self.data)
        self.model.site_pos[self._target_site, :2] = self.task
        self._mujoco.mj_forward(self.model, self.data)
        return self._obs(), {"task": self.task.copy(), "is_success": self._success()}

    def step(self, action):
        self.data.ctrl[:] = sanitize_action(action, self.action_space)
        self._mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        success = self._success()
        return self._obs(), float(success), False, False, {"task": self.task.copy(), "is_success": success}

    def oracle_action(self) -> np.ndarray:
        """A controller told the task: turn toward the target, drive at it (slower when facing away or close),
        stop on it. Shape ``(2,)``."""
        dx, dy = self.task - self.data.qpos[:2]
        distance = math.hypot(dx, dy)
        if distance < 0.5 * self.goal_radius:
            return np.zeros(2, dtype=np.float32)
        error = (math.atan2(dy, dx) - _yaw(self.data.qpos[3:7]) + math.pi) % (2 * math.pi) - math.pi
        turn = float(np.clip(1.5 * error, -1.0, 1.0))
        forward = min(1.0, distance / 0.2) * max(math.cos(error), 0.0)
        return np.clip([forward - turn, forward + turn], -1.0, 1.0).astype(np.float32)

    def render(self) -> np.ndarray | None:
        """A ``(height, width, 3)`` uint8 top-down frame (``x`` to the right, ``y`` up, +-0.9 m around the origin): the
        robot (blue chassis, red nose at its front) and the target (the translucent green disc of
        ``goal_radius``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        if self._renderer is None:  # Gymnasium's renderer: it makes the GL context MUJOCO_GL names (OSMesa here)
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            size = {"width": self.width, "height": self.height}
            self._renderer = MujocoRenderer(self.model, self.data, **size, camera_name="top")
        return self._renderer.render("rgb_array")

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
