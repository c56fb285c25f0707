"""What the Fetch families (BlockPush, ObjectLoc) share: gymnasium-robotics' Fetch arm in its push scene (robot,
table, a 5 cm cube), fingers held closed, stepped with frame skip 10 (Table 1), the cube placed by the task."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, TaskEnv, check_render_mode, frame_size, headless_gl, positive

__all__ = ["FRAME_SKIP", "FetchTaskEnv"]

FRAME_SKIP = 10  # Table 1; with the model's 0.002 s timestep one env step is 0.02 s
#: The table top (world metres): x and y extent and height (gymnasium-robotics' push scene).
TABLE_X, TABLE_Y, TABLE_Z = (1.05, 1.55), (0.40, 1.10), 0.40


class FetchTaskEnv(TaskEnv):
    """Base of the Fetch envs: ``self.fetch`` (a ``MujocoFetchEnv``), the gripper and cube positions, the cube
    placed at :meth:`object_start` on every reset, frames and closing. Subclasses define the task's meaning."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    reward_bounds = (0.0, 1.0)

    def __init__(
        self, task_distribution: Distribution, render_mode: str | None, goal_radius: float, width: int, height: int
    ) -> None:
        super().__init__(task_distribution)
        width, height = frame_size(width, height)
        from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv
        from gymnasium_robotics.envs.fetch.push import MODEL_XML_PATH

        class Fetch(MujocoFetchEnv):  # Fetch checks render_fps against 1 / dt: 50 at frame skip 10
            metadata = {**MujocoFetchEnv.metadata, "render_fps": round(1 / (FRAME_SKIP * 0.002))}

        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        headless_gl(render_mode)
        self.fetch = Fetch(
            model_path=MODEL_XML_PATH,
            has_object=True,
            block_gripper=True,
            n_substeps=FRAME_SKIP,
            gripper_extra_height=0.0,
            target_in_the_air=False,
            target_offset=0.0,
            obj_range=0.15,
            target_range=0.15,
            distance_threshold=self.goal_radius,
            initial_qpos={
                "robot0:slide0": 0.405,
                "robot0:slide1": 0.48,
                "robot0:slide2": 0.0,
                "object0:joint": [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0],
            },
            reward_type="sparse",
            render_mode=render_mode,
            width=width,
            height=height,
        )
        self._utils, self._mujoco = self.fetch._utils, self.fetch._mujoco
        self.model, self.data = self.fetch.model, self.fetch.data

    def object_start(self) -> np.ndarray:
        """Where the cube starts this episode, world ``(x, y)`` metres."""
        raise NotImplementedError

    def grip(self) -> np.ndarray:
        """The gripper's world position (between the fingertips), ``(3,)`` metres."""
        return self._utils.get_site_xpos(self.model, self.data, "robot0:grip").copy()

    def cube(self) -> np.ndarray:
        """The cube's world position, ``(3,)`` metres."""
        return self._utils.get_site_xpos(self.model, self.data, "object0").copy()

    def _place_cube(self, xy: np.ndarray, z: float | None = None) -> None:
        """The cube at rest at ``xy`` (and height ``z``: its joint's, if not given), unrotated."""
        qpos = self._utils.get_joint_qpos(self.model, self.data, "object0:joint").copy()
        qpos[:2], qpos[3:] = xy, [1.0, 0.0, 0.0, 0.0]
        if z is not None:
            qpos[2] = z
        self._utils.set_joint_qpos(self.model, self.data, "object0:joint", qpos)
        self._utils.set_joint_qvel(self.model, self.data, "object0:joint", np.zeros(6))

    def _reset_fetch(self, seed: int | None, options: dict[str, Any] | None) -> None:
        """Draw the task, reset the robot to Fetch's start pose and put the cube at :meth:`object_start`."""
        seed = self._reset_task(seed, options)
        self.fetch.reset(seed=seed)  # Fetch draws a cube position of its own; ours replaces it
        self._place_cube(self.object_start())
        self._mujoco.mj_forward(self.model, self.data)

    def render(self) -> np.ndarray | None:
        """A ``(height, width, 3)`` uint8 frame of Fetch's default camera: the robot, the table, the cube (and Fetch's
        red target sphere where the env puts it)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        return self.fetch.render()

    def close(self) -> None:
        self.fetch.close()
