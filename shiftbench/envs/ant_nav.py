"""AntNav and DenseAntNav: Gymnasium's Ant (v5 model) walks to an unobserved target on the floor (appendix D)."""

from __future__ import annotations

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

__all__ = ["AntNavEnv", "DenseAntNavEnv"]

#: Gymnasium's ant.xml with a drawn-only target site.
MODEL = pathlib.Path(__file__).parent / "assets" / "ant_nav.xml"
#: Observations are clipped to this (the simulator's state stays finite; a runaway velocity reads as the bound).
OBS_BOUND = 1e6


class AntNavEnv(TaskEnv):
    """
    ## Description

    Gymnasium's Ant (the v5 model: a torso and four two-joint legs, 8 actuators) starts at the origin and must walk
    to a target on the floor at ``s_T = (D cos t, D sin t)`` metres, which it never observes. Reward is sparse: 1 on
    every step whose torso ``(x, y)`` lies within ``goal_radius`` (0.2 m) of the target. With ``k = 2`` inner
    episodes of 200 steps (10 s of simulated time each: frame skip 5 of the model's 0.01 s) the agent must find
    the target in the first and return to it in the second. The whole train disc (D <= 0.5 m) lies within the
    Ant's own span (in the model's nominal pose each foot tip is about 1.1 m from the torso's centre); no gait is
    scripted, so how fast a policy covers the disc is not measured here.

    ## Action Space

    ``Box(-1, 1, (8,), float32)``: the torques of the eight hip and ankle actuators (the Ant model's control
    range). Actions are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(-1e6, 1e6, (29,), float32)`` (entries clipped to that): ``qpos`` (15: torso ``x, y, z``, its orientation
    quaternion, the eight joint angles) then ``qvel`` (14). Unlike Gymnasium's Ant, ``x, y`` are kept (the agent
    must know where it is) and the contact forces are left out. The target is never observed.

    ## Rewards

    Sparse (``AntNav``): 1 when ``||xy - s_T|| <= goal_radius``, else 0. Dense (``DenseAntNav``):
    ``-||xy - s_T||`` every step (metres). No control or contact cost: the task reward only.

    ## Starting State

    Gymnasium's Ant reset: the nominal pose at the origin, torso at height 0.75 m, with uniform noise of
    ``reset_noise_scale`` (0.1) on every ``qpos`` entry and Gaussian noise of the same scale on ``qvel``.

    ## Episode End

    The plain env never truncates (``gym.make(..., meta_episode=False)`` adds ``TimeLimit(H = 200)``). It
    **terminates when the Ant flips**: the torso's up axis points below the horizon (its world z component < 0: on
    its back the Ant cannot right itself) or the state is not finite. ``info["flipped"]`` says which step that was.
    Unlike Gymnasium's Ant it does not end when the torso leaves (0.2, 1.0) m: a jump is not a fall
    (docs/measurements.md#ant-termination). In a meta-episode
    the flip ends the *inner* episode only: the meta-episode wrapper starts the next inner episode from a fresh
    start pose, with the inner-done flag set to 1 in that observation (the agent can tell), and the reward of the
    lost steps is simply not earned. A flip in the last inner episode ends the meta-episode with ``terminated =
    True``.

    ## Arguments

    ``gym.make("ShiftBench/AntNav-OOS-v0", split="train", k=2, goal_radius=0.2, reset_noise_scale=0.1,
    render_mode=None)``: ``goal_radius`` in metres (in ``(0, 1e6]``), ``reset_noise_scale`` in [0, 1];
    ``render_mode="rgb_array"`` renders ``width`` x ``height`` frames (256 x 256 by default) (headless through
    OSMesa when no display is set, see :func:`shiftbench.envs.base.headless_gl`).

    ## Shift

    The target's distance ``D`` follows Table 2 (``U(0, 0.5)`` or ``Exp(5)`` to train, rings out to 0.7 m to
    test), its angle ``t ~ U(0, 2 pi)``.

    ## Version History

    * v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    dense = False

    def __init__(
        self,
        task_distribution: Distribution,
        render_mode: str | None = None,
        goal_radius: float = 0.2,
        reset_noise_scale: float = 0.1,
        width: int = 256,
        height: int = 256,
    ) -> None:
        super().__init__(task_distribution)
        width, height = frame_size(width, height)
        from gymnasium.envs.mujoco.ant_v5 import AntEnv

        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        noise = positive("reset_noise_scale", reset_noise_scale, 1.0, zero=True)
        headless_gl(render_mode)
        self.ant = AntEnv(
            xml_file=str(MODEL),
            frame_skip=5,
            exclude_current_positions_from_observation=False,
            include_cfrc_ext_in_observation=False,
            reset_noise_scale=noise,
            terminate_when_unhealthy=False,
            render_mode=render_mode,
            width=width,
            height=height,
        )
        self._target_site = self.ant.model.site("target").id
        self.ant.model.site_size[self._target_site, 0] = self.goal_radius
        self.reward_bounds = (-2 * OBS_BOUND, 0.0) if self.dense else (0.0, 1.0)
        self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (29,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (8,), np.float32)

    def _reward(self) -> tuple[float, bool]:
        xy = np.clip(self.ant.data.qpos[:2], -OBS_BOUND, OBS_BOUND)  # as observed
        distance = float(np.hypot(*(xy - self.task)))
        success = distance <= self.goal_radius
        return (-distance if self.dense else float(success)), success

    def flipped(self) -> bool:
        """Whether the Ant has flipped: its up axis below the horizon, or a non-finite state."""
        state = self.ant.state_vector()
        _, x, y, _ = state[3:7] / max(np.linalg.norm(state[3:7]), 1e-12)
        up_z = 1.0 - 2.0 * (x * x + y * y)  # the world z component of the torso's up axis
        return bool(up_z < 0 or not np.isfinite(state).all())

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(np.nan_to_num(obs, nan=0.0), -OBS_BOUND, OBS_BOUND).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        seed = self._reset_task(seed, options)
        self.ant.model.site_pos[self._target_site, :2] = self.task
        obs, _ = self.ant.reset(seed=seed)
        _, success = self._reward()
        return self._obs(obs), {"task": self.task.copy(), "is_success": success, "flipped": False}

    def step(self, action):
        a = sanitize_action(action, self.action_space)
        obs, _, _, _, _ = self.ant.step(a)
        reward, success = self._reward()
        flipped = self.flipped()
        info = {"task": self.task.copy(), "is_success": success, "flipped": flipped}
        return self._obs(obs), reward, flipped, False, info

    def render(self) -> np.ndarray | None:
        """A ``(height, width, 3)`` uint8 frame of Gymnasium's default camera following the Ant; the target is the
        translucent green disc of ``goal_radius`` on the floor (drawn only, it has no collision)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        return self.ant.render()

    def close(self) -> None:
        self.ant.close()


class DenseAntNavEnv(AntNavEnv):
    """DenseAntNav: :class:`AntNavEnv` with the dense reward ``-||xy - s_T||`` (metres) on every step, appendix D;
    ``info["is_success"]`` is still being within ``goal_radius``. Everything else is :class:`AntNavEnv`'s."""

    dense = True
