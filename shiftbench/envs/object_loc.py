"""ObjectLoc: the Fetch arm must find and touch a cube at an unobserved place on the table (appendix D)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import sanitize_action
from shiftbench.envs.fetch import (
    FRAME_SKIP,
    FetchBatchedEnv,
    FetchPhysics,
    FetchTaskEnv,
    quat_mul,
    quat_to_rotation,
    rotation_to_quat,
)

__all__ = ["ObjectLocEnv", "ObjectLocPhysics", "ObjectLocV1Env", "approach"]

#: Largest gripper translation (m) and rotation (rad) per step at a full action.
MAX_MOVE, MAX_TURN = 0.05, 0.1
#: Observation bounds: positions (m), the quaternion, per-step displacements (m, rad), fingers (m, m per step).
_HIGH = np.array([2.0, 1.5, 1.2, *[1.0] * 4, *[0.1] * 3, *[0.2] * 3, 0.06, 0.06, 0.01, 0.01], dtype=np.float32)
_LOW = np.array([0.5, 0.0, 0.0, *[-1.0] * 4, *[-0.1] * 3, *[-0.2] * 3, -0.01, -0.01, -0.01, -0.01], dtype=np.float32)
#: How a controller keeps touching the cube: full moves until the gripper is ``STANDOFF`` metres from the cube's
#: centre (about where their sides meet), then ``PRESS`` of a full move a step (1 mm), which pushes the sliding cube
#: slowly enough to stay in contact (a faster push knocks it away and ends the reward).
STANDOFF, PRESS = 0.035, 0.02
#: The task of an imagined copy (:meth:`ObjectLocPhysics.imagined_tasks`): the cube 0.5 m beyond the start in
#: ``y``, past the table's edge (0.35 m from the start).
PARKED = np.array([0.0, 0.5])


def approach(grip: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Actions ``(n, 6)`` that drive grippers at world ``grip`` ``(n, 2)`` metres to touch cubes centred at
    ``centre`` ``(n, 2)`` and stay touching (:data:`STANDOFF`, :data:`PRESS`): a translation in the table's
    plane, no height change, no rotation."""
    offset = np.asarray(centre, dtype=np.float64) - np.asarray(grip, dtype=np.float64)
    distance = np.linalg.norm(offset, axis=1, keepdims=True)
    heading = np.divide(offset, distance, out=np.zeros_like(offset), where=distance > 1e-9)
    move = heading * np.clip((distance - STANDOFF) / MAX_MOVE, PRESS, 1.0)
    return np.concatenate([move, np.zeros((len(offset), 4))], axis=1).astype(np.float32)


class ObjectLocEnv(FetchTaskEnv):
    """
    ## Description

    The Fetch arm of gymnasium-robotics (its push scene: robot, table, a 5 cm cube; fingers held closed) must
    find a cube it never observes, at ``(D cos t, D sin t)`` metres from the gripper's start ``(1.349, 0.749)`` on
    the table, and touch it. The cube is FetchPush's (free to slide: a push moves it, and the reward lasts while
    the gripper stays in contact); every inner episode puts it back at the task's place, so the second inner
    episode finds it where the first began. The gripper
    starts with its fingertips 1.3 cm above the table, below the cube's top (5 cm): moving sideways at that height
    sweeps the cube's side. A cube closer than about 4 cm overlaps the gripper at the start and counts as
    touched at once.

    ## Action Space

    ``Box(-1, 1, (6,), float32)``: the gripper's translation ``dx, dy, dz`` (times 0.05 m per step) and rotation
    about the world ``x, y, z`` axes (times 0.1 rad per step), through Fetch's mocap weld. Table 1 gives 6 action
    dimensions; Fetch's own action is 4 (translation and a finger command), and its fingers are of no use here
    (touching needs no grasp), so the nearest honest 6 is the gripper's full pose change: 3 translations and 3
    rotations. Actions are clipped to ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(low, high, (17,), float32)`` (entries clipped to the bounds), Table 1's 17: the gripper's position (3,
    m), its orientation quaternion (4), its translation and rotation (about the world axes) over the last step
    (3 + 3; m, rad) and the
    two finger joints' positions and per-step changes (2 + 2; m), which stay near 0 since the fingers are held
    closed. The cube is never observed.

    ## Rewards

    1 on every step on which a gripper geom (either finger or the gripper body) touches the cube, else 0.

    ## Starting State

    Fetch's start pose, the cube at rest at its task's place: no noise, the task is the only randomness.

    ## Episode End

    Never terminates or truncates (``gym.make(..., meta_episode=False)`` adds ``TimeLimit(H = 50)``).

    ## Arguments

    ``gym.make("ShiftBench/ObjectLoc-OOS-v0", split="train", k=2, render_mode=None)``; ``render_mode="rgb_array"``
    renders ``width`` x ``height`` (256 x 256) frames of Fetch's default camera, the cube visible (headless through
    OSMesa when no display is set).

    ## Shift

    ``D`` follows Table 2 (``U(0, 0.1)`` or ``Exp(20)`` to train, rings out to 0.2 m to test), ``t ~ U(0, 2 pi)``:
    every test split lies on the table (at most 0.2 m from the gripper's start, which is 0.201 m from the nearest
    table edge, at +x; 0.30 m from the -x edge, 0.35 m from the y edges; with mujoco 3.3.7-3.6, see pyproject's
    bound). ObjectLoc-IS's ``Exp(20)`` train law is unbounded: a train task beyond 0.2 m (``P(D > 0.2) = exp(-4)
    = 1.8%``) may put the cube over an edge, where it falls to the floor (such a task cannot be solved).

    ## Version History

    * v0: first version.
    """

    reward_dims = (0, 1, 2)  # the gripper's position: touching the cube is the reward

    def __init__(
        self, task_distribution: Distribution, render_mode: str | None = None, width: int = 256, height: int = 256
    ) -> None:
        super().__init__(task_distribution, render_mode, 0.05, width, height)
        self.observation_space = gym.spaces.Box(_LOW, _HIGH, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        names = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link", "robot0:gripper_link")
        bodies = {self.model.body(name).id for name in names}
        self._gripper_geoms = {g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] in bodies}
        self._cube_geom = self.model.geom("object0").id
        self._fingers = [self.model.joint(f"robot0:{side}_gripper_finger_joint").qposadr[0] for side in "rl"]

    def object_start(self) -> np.ndarray:
        return self.fetch.initial_gripper_xpos[:2] + self.task

    def touching(self) -> bool:
        """Whether a gripper geom is in contact with the cube now."""
        for contact in self.data.contact[: self.data.ncon]:
            pair = {contact.geom1, contact.geom2}
            if self._cube_geom in pair and pair & self._gripper_geoms:
                return True
        return False

    def _pose(self) -> np.ndarray:
        """The gripper's position and orientation quaternion, ``(7,)``."""
        quat = np.empty(4)
        self._mujoco.mju_mat2Quat(quat, self.data.site("robot0:grip").xmat)
        return np.concatenate([self.grip(), quat])

    def _obs(self) -> np.ndarray:
        pose = self._pose()
        fingers = self.data.qpos[self._fingers]
        move = pose[:3] - self._previous[:3]
        inverse, change, turn = np.empty(4), np.empty(4), np.empty(3)
        self._mujoco.mju_negQuat(inverse, self._previous[3:7])
        self._mujoco.mju_mulQuat(change, pose[3:], inverse)
        self._mujoco.mju_quat2Vel(turn, change, 1.0)  # the last step's rotation about the world axes, rad
        raw = np.concatenate([pose, move, turn, fingers, fingers - self._previous_fingers])
        self._previous, self._previous_fingers = pose, fingers.copy()
        return np.clip(np.nan_to_num(raw, nan=0.0), _LOW, _HIGH).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._reset_fetch(seed, options)
        self.fetch.goal = np.array([*self.object_start(), -1.0])  # Fetch's target sphere: out of sight
        self._previous, self._previous_fingers = self._pose(), self.data.qpos[self._fingers].copy()
        success = self.touching()
        return self._obs(), {"task": self.task.copy(), "is_success": success}

    def step(self, action):
        a = sanitize_action(action, self.action_space)
        self._utils.reset_mocap2body_xpos(self.model, self.data)
        self.data.mocap_pos[0] += MAX_MOVE * a[:3]
        angle = MAX_TURN * a[3:]
        theta = float(np.linalg.norm(angle))
        if theta > 0:
            half = 0.5 * theta
            turn = np.array([math.cos(half), *(math.sin(half) * angle / theta)])
            self.data.mocap_quat[0] = quat_mul(turn[None], self.data.mocap_quat[0][None])[0]
        self._mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        self.fetch._step_callback()  # the fingers stay closed
        success = self.touching()
        return self._obs(), float(success), False, False, {"task": self.task.copy(), "is_success": success}

    def oracle_action(self) -> np.ndarray:
        """A controller told the task (:func:`approach`, at the cube's start): shape ``(6,)``."""
        return approach(self.grip()[None, :2], self.object_start()[None])[0]

    def oracle_actions(self, observations: np.ndarray, tasks: np.ndarray) -> np.ndarray:
        """The same controller from observations alone: :func:`approach` for grippers at ``observations[:, :2]``
        (``(n, 17)``, this env's) and cubes at the places of ``tasks`` ``(n, 2)``. Shape ``(n, 6)``."""
        return approach(observations[:, :2], self.fetch.initial_gripper_xpos[:2] + tasks)


class ObjectLocPhysics(FetchPhysics):
    """ObjectLoc's batched physics (v1; see :class:`ObjectLocEnv` for the task, the observation and the reward):
    :class:`~shiftbench.envs.fetch.FetchPhysics` with the gripper's full pose change as the action and a contact
    sensor between the gripper (the subtree of its body: both fingers and the gripper link) and the cube.

    Args:
        num_threads: see :class:`~shiftbench.envs.mujoco_physics.MujocoPhysics`.
    """

    obs_dim = 17
    action_dim = 6
    reward_bounds = (0.0, 1.0)

    def __init__(self, num_threads: int | None = None) -> None:
        import mujoco

        found = [1, 0, 1]  # data "found" (the number of matching contacts), no reduction, one slot
        self.family_sensors = (
            (
                mujoco.mjtSensor.mjSENS_CONTACT,
                mujoco.mjtObj.mjOBJ_XBODY,  # subtree1: the gripper link and everything it carries
                "robot0:gripper_link",
                mujoco.mjtObj.mjOBJ_GEOM,
                "object0",
                found,
            ),
        )
        super().__init__(num_threads)

    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(_LOW, _HIGH, dtype=np.float32)

    def object_start(self, tasks: np.ndarray) -> np.ndarray:
        return self.initial_grip[:2] + tasks

    def goal_tasks(self, goals: np.ndarray) -> np.ndarray:
        """The tasks of targets of the gripper's world position: their ``x, y`` offset from its start, ``(n, 2)``."""
        return np.asarray(goals)[:, :2].astype(np.float64) - self.initial_grip[:2]

    def imagined_tasks(self, tasks: np.ndarray, goals: np.ndarray | None) -> np.ndarray:
        """An imagined task's reward is the learned model's alone, and no real cube is of it: its copies play
        :data:`PARKED`, whose cube starts beyond the table's far ``y`` edge and falls to the floor, out of the
        gripper's reach."""
        return np.tile(PARKED, (len(tasks), 1))

    def mocap(self, body: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The gripper body's pose moved by ``MAX_MOVE`` times the first three action entries and turned by
        ``MAX_TURN`` times the last three about the world axes: ``(n, 7)``."""
        turn = rotation_to_quat(MAX_TURN * np.asarray(action[:, 3:6], dtype=np.float64))
        return np.concatenate([body[:, :3] + MAX_MOVE * action[:, :3], quat_mul(turn, body[:, 3:7])], axis=1)

    def observation(self, state: np.ndarray) -> np.ndarray:
        """The grip site's position and quaternion, their change over the last step (translation, rotation about
        the world axes), the finger joints and their change, clipped to the bounds: ``(n, 17)`` float32."""
        pose, previous = state[:, self._grip], state[:, self._previous_grip]
        fingers = state[:, self._fingers]
        inverse = previous[:, 3:] * np.array([1.0, -1.0, -1.0, -1.0])
        turn = quat_to_rotation(quat_mul(pose[:, 3:], inverse))
        raw = np.concatenate(
            [pose, pose[:, :3] - previous[:, :3], turn, fingers, fingers - state[:, self._previous_fingers]], axis=1
        )
        return np.clip(np.nan_to_num(raw, nan=0.0), _LOW, _HIGH).astype(np.float32)

    def reward(self, state: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,), success (n,) bool)``: 1 where a gripper geom touches the cube."""
        touching = state[:, self._family][:, 0] > 0
        return touching.astype(np.float64), touching

    def observed_state(self, observation: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """What an observer reconstructs of the state from observations ``(n, 17)``: the observation itself (what
        :meth:`oracle_action` takes)."""
        return observation

    def oracle_action(self, observed: np.ndarray, task: np.ndarray) -> np.ndarray:
        """The controller told the task (:func:`approach` at the cube's start), from observations ``(n, 17)``:
        ``(n, 6)``."""
        return approach(observed[:, :2], self.object_start(np.asarray(task, dtype=np.float64)))


class ObjectLocV1Env(FetchBatchedEnv):
    """
    ## Description

    ObjectLoc v1: the task of :class:`ObjectLocEnv` (v0) on its batched physics, :class:`ObjectLocPhysics`, stepped
    with one row here and with ``N`` in the native vector env (``gym.make_vec(..., vectorization_mode=
    "vector_entry_point")``), which equals ``sync`` step for step. The Fetch arm must find and touch a cube it
    never observes, at ``(D cos t, D sin t)`` metres from the gripper's start ``(1.349, 0.749)`` on the table.

    What differs from v0: each env step starts MuJoCo's constraint solver cold (``mujoco.rollout`` returns
    states, not the solver's warm start; docs/measurements.md#fetch-batched measures what that changes); the
    gripper's orientation is the quaternion MuJoCo composes along the arm (``framequat``), not one recovered from
    its rotation matrix; ``info["is_success"]`` at a reset is ``False`` (success is a step's), where v0 reported
    a cube overlapping the gripper at the start.

    ## Action Space

    ``Box(-1, 1, (6,), float32)``: the gripper's translation ``dx, dy, dz`` (times 0.05 m per step) and rotation
    about the world ``x, y, z`` axes (times 0.1 rad per step), through Fetch's mocap weld. Actions are clipped to
    ``[-1, 1]`` and NaN entries are treated as 0.

    ## Observation Space

    ``Box(low, high, (17,), float32)`` (entries clipped to the bounds), as v0: the gripper's position (3, m), its
    orientation quaternion (4), its translation and rotation over the last step (3 + 3; m, rad) and the two finger
    joints' positions and per-step changes (2 + 2; m). The cube is never observed.

    ## Rewards

    1 on every step on which a gripper geom (either finger or the gripper body) touches the cube, else 0 (a
    contact sensor between the gripper's subtree and the cube).

    ## Starting State

    Fetch's start pose, the cube at rest at its task's place: no noise, the task is the only randomness.

    ## Episode End

    Never terminates or truncates (``gym.make(..., meta_episode=False)`` adds ``TimeLimit(H = 50)``).

    ## Arguments

    ``gym.make("ShiftBench/ObjectLoc-OOS-v1", split="train", k=2, render_mode=None)``; ``render_mode="rgb_array"``
    renders ``width`` x ``height`` (256 x 256) frames of Fetch's default camera (headless through OSMesa when no
    display is set).

    ## Shift

    As v0: ``D`` follows Table 2 (``U(0, 0.1)`` or ``Exp(20)`` to train, rings out to 0.2 m to test), ``t ~ U(0, 2
    pi)``.

    ## Version History

    * v1: the batched physics (this class).
    * v0: :class:`ObjectLocEnv`, stepped by gymnasium-robotics' ``MujocoFetchEnv``.
    """

    physics_cls = ObjectLocPhysics
    reward_dims = (0, 1, 2)  # the gripper's position: touching the cube is the reward

    def __init__(
        self, task_distribution: Distribution, render_mode: str | None = None, width: int = 256, height: int = 256
    ) -> None:
        super().__init__(task_distribution, render_mode, width, height)
