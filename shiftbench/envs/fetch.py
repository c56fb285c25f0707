"""What the Fetch families (BlockPush, ObjectLoc) share: gymnasium-robotics' Fetch arm in its push scene (robot,
table, a 5 cm cube), fingers held closed, stepped with frame skip 10 (Table 1), the cube placed by the task.

Two ways to step it: :class:`FetchTaskEnv`, the plain env over gymnasium-robotics' ``MujocoFetchEnv`` (one copy,
its own ``MjData``), which the v0 suites are; and :class:`FetchPhysics`, the batched physics of the v1 suites,
whose copies step together in ``mujoco.rollout`` (:mod:`shiftbench.envs.mujoco_physics`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, TaskEnv, check_render_mode, frame_size, headless_gl, positive
from shiftbench.envs.mujoco_physics import MujocoNavEnv, MujocoPhysics

__all__ = [
    "FRAME_SKIP",
    "FetchBatchedEnv",
    "FetchPhysics",
    "FetchTaskEnv",
    "make_fetch",
    "quat_mul",
    "quat_to_rotation",
    "rotation_to_quat",
]

FRAME_SKIP = 10  # Table 1; with the model's 0.002 s timestep one env step is 0.02 s
#: The table top (world metres): x and y extent and height (gymnasium-robotics' push scene).
TABLE_X, TABLE_Y, TABLE_Z = (1.05, 1.55), (0.40, 1.10), 0.40
#: Fetch's start: the joints it sets before moving the gripper into place (``FetchTaskEnv``'s ``initial_qpos``).
INITIAL_QPOS = {
    "robot0:slide0": 0.405,
    "robot0:slide1": 0.48,
    "robot0:slide2": 0.0,
    "object0:joint": [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0],
}
#: Where Fetch's set-up drives the gripper, relative to its grip site at ``INITIAL_QPOS``, and how it turns it
#: (``MujocoFetchEnv._env_setup`` with ``gripper_extra_height = 0``); it steps ``SETUP_STEPS`` env steps there.
SETUP_OFFSET, SETUP_QUAT, SETUP_STEPS = np.array([-0.498, 0.005, -0.431]), np.array([1.0, 0.0, 1.0, 0.0]), 10


def fetch_model_path() -> str:
    """The MJCF of gymnasium-robotics' Fetch push scene."""
    import os

    from gymnasium_robotics.envs import robot_env
    from gymnasium_robotics.envs.fetch.push import MODEL_XML_PATH

    return os.path.join(os.path.dirname(robot_env.__file__), "assets", MODEL_XML_PATH)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a b`` of quaternions ``(n, 4)`` (``w, x, y, z``), as ``mju_mulQuat``: ``(n, 4)``."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def rotation_to_quat(angle: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(n, 4)`` of rotations by rotation vectors ``angle`` ``(n, 3)`` (axis times radians;
    the identity for a zero vector)."""
    theta = np.linalg.norm(angle, axis=1)
    axis = np.divide(angle, theta[:, None], out=np.zeros_like(angle), where=theta[:, None] > 0)
    half = 0.5 * theta
    return np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axis], axis=1)


def quat_to_rotation(quat: np.ndarray) -> np.ndarray:
    """The rotation vectors ``(n, 3)`` (axis times radians, in ``[-pi, pi]``) of quaternions ``(n, 4)``, as
    ``mju_quat2Vel`` with ``dt = 1``."""
    sine = np.linalg.norm(quat[:, 1:], axis=1)
    axis = np.divide(quat[:, 1:], sine[:, None], out=np.zeros_like(quat[:, 1:]), where=sine[:, None] > 1e-15)
    axis[sine <= 1e-15, 0] = 1.0  # mju_normalize3's axis for a zero vector
    speed = 2.0 * np.arctan2(sine, quat[:, 0])
    speed = np.where(speed > np.pi, speed - 2.0 * np.pi, speed)
    return axis * speed[:, None]


class FetchPhysics(MujocoPhysics):
    """The batched physics of a Fetch family: gymnasium-robotics' push scene stepped by ``mujoco.rollout``.

    One env step does what ``MujocoFetchEnv.step`` does, for every copy at once: the mocap target starts at the
    gripper body's current pose (``reset_mocap2body_xpos``) and the action moves it (:meth:`mocap`); ``frame_skip``
    physics steps follow with the mocap held (rollout's mocap controls, each copy's solver started cold); then
    the fingers are put back closed (``_step_callback``). The poses this needs and the observation reads (the
    gripper body's, for the next mocap; the grip site's) and the contacts come from sensors added to the model,
    read by one more physics step from the settled state whose state is dropped (MuJoCo computes a step's sensors
    before integrating it): so no Python runs per copy. A row of the state is the MuJoCo state, then
    ``extra_dim`` columns: the grip site's pose now and one step ago, the gripper body's pose, the fingers one step
    ago and the family's own sensors.

    The start is Fetch's: its set-up (``INITIAL_QPOS``, the gripper driven ``SETUP_STEPS`` env steps to
    ``SETUP_OFFSET``) computed once, every copy's cube at rest at its task's place (:meth:`object_start`).
    """

    frame_skip = FRAME_SKIP
    #: The family's sensors after the gripper's: ``(type, objtype, objname)`` each, or ``(type, objtype, objname,
    #: reftype, refname, intprm)`` for one that relates two objects, as ``mujoco.MjSpec`` names a sensor's fields;
    #: their data follow the poses in a row's extra columns.
    family_sensors: tuple[tuple, ...] = ()
    #: Entries of ``sensordata`` the gripper's poses take (grip site and gripper body, 7 each); the family's follow.
    GRIPPER_SENSORS = 14

    def __init__(self, num_threads: int | None = None) -> None:
        super().__init__(num_threads)
        mujoco = self._mujoco
        self.control_spec = mujoco.mjtState.mjSTATE_MOCAP_POS.value | mujoco.mjtState.mjSTATE_MOCAP_QUAT.value

    def _layout(self) -> None:
        """The columns of a row: the extras after the MuJoCo state, the finger joints' and the cube's ``qpos``."""
        p = self.physics_dim
        self._grip, self._previous_grip = slice(p, p + 7), slice(p + 7, p + 14)
        self._body, self._previous_fingers = slice(p + 14, p + 21), slice(p + 21, p + 23)
        self._family = slice(p + 23, self.state_dim)
        self._fingers = [1 + self.model.joint(f"robot0:{side}_gripper_finger_joint").qposadr[0] for side in "rl"]
        cube = self.model.joint("object0:joint")
        self._cube = 1 + cube.qposadr[0]  # its x column; y, z, the quaternion follow
        self._cube_velocity = 1 + self.nq + cube.dofadr[0]  # its 6 velocities' first column

    def load_model(self) -> Any:
        """Fetch's push scene with the sensors added (the grip site's and the gripper body's poses, then
        :attr:`family_sensors`) and its mocap weld reset to the identity (``reset_mocap_welds``)."""
        mujoco = self._mujoco
        spec = mujoco.MjSpec.from_file(fetch_model_path())
        site, xbody = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_XBODY
        gripper = [
            (mujoco.mjtSensor.mjSENS_FRAMEPOS, site, "robot0:grip"),
            (mujoco.mjtSensor.mjSENS_FRAMEQUAT, site, "robot0:grip"),
            (mujoco.mjtSensor.mjSENS_FRAMEPOS, xbody, "robot0:gripper_link"),
            (mujoco.mjtSensor.mjSENS_FRAMEQUAT, xbody, "robot0:gripper_link"),
        ]
        for kind, objtype, objname in gripper:
            spec.add_sensor(type=kind, objtype=objtype, objname=objname)
        for kind, objtype, objname, *reference in self.family_sensors:
            sensor = spec.add_sensor(type=kind, objtype=objtype, objname=objname)
            if reference:
                reftype, refname, intprm = reference
                sensor.reftype, sensor.refname = reftype, refname
                sensor.intprm[: len(intprm)] = intprm
        model = spec.compile()
        # the extra columns: the grip pose now and one step ago, the body pose, the fingers, the family's sensors
        self.extra_dim = 7 + 7 + 7 + 2 + model.nsensordata - self.GRIPPER_SENSORS
        for i in range(model.neq):
            if model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                model.eq_data[i, :7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        return model

    def start_state(self, data: Any) -> np.ndarray:
        """Fetch's start (``MujocoFetchEnv``'s set-up, then its reset), the cube at rest at the place of the task
        ``(0, 0)``, with its extra columns (the sensors there; the last step's pose is the start's):
        ``(state_dim,)``."""
        self._layout()
        mujoco, model = self._mujoco, self.model
        mujoco.mj_resetData(model, data)
        for name, value in INITIAL_QPOS.items():
            address = model.joint(name).qposadr[0]
            data.qpos[address : address + np.size(value)] = value
        mujoco.mj_forward(model, data)
        data.mocap_pos[0] = SETUP_OFFSET + data.site("robot0:grip").xpos
        data.mocap_quat[0] = SETUP_QUAT
        for _ in range(SETUP_STEPS):
            mujoco.mj_step(model, data, nstep=self.frame_skip)
        #: The grip site's world position at the start, ``(3,)`` metres, where tasks are measured from, as Fetch
        #: reads it: after the set-up's last ``mj_step``, whose kinematics precede its integration.
        self.initial_grip = data.site("robot0:grip").xpos.copy()
        #: The cube's height at rest on the table (its centre, metres; Fetch's ``height_offset``).
        self.object_height = float(data.site("object0").xpos[2])
        time, qpos, qvel = data.time, data.qpos.copy(), data.qvel.copy()
        mujoco.mj_resetData(model, data)  # Fetch's reset: fresh buffers, the set-up's time and joints
        data.time, data.qpos[:], data.qvel[:] = time, qpos, qvel
        address, velocity = self._cube - 1, self._cube_velocity - 1 - self.nq
        data.qpos[address : address + 2] = self.object_start(np.zeros((1, 2)))[0]
        data.qpos[address + 3 : address + 7] = [1.0, 0.0, 0.0, 0.0]
        data.qvel[velocity : velocity + 6] = 0.0
        mujoco.mj_forward(model, data)
        row = np.empty((1, self.state_dim))
        row[:, : self.physics_dim] = self.get_state(data)
        sensors = data.sensordata[None].copy()
        row[:, self._grip] = sensors[:, :7]  # the step before the start: the start itself
        self._fill(row, sensors, row)
        return row[0]

    def _fill(self, next_state: np.ndarray, sensors: np.ndarray, state: np.ndarray) -> None:
        """Write the extra columns of ``next_state`` ``(n, state_dim)`` from its ``sensors`` ``(n, nsensordata)``
        and the step's start ``state`` (its grip pose and fingers become the last step's)."""
        next_state[:, self._previous_grip] = state[:, self._grip]
        next_state[:, self._previous_fingers] = state[:, self._fingers]
        next_state[:, self._grip] = sensors[:, :7]
        next_state[:, self._body] = sensors[:, 7 : self.GRIPPER_SENSORS]
        next_state[:, self._family] = sensors[:, self.GRIPPER_SENSORS :]

    def object_start(self, tasks: np.ndarray) -> np.ndarray:
        """Where the cube starts for ``tasks`` ``(n, 2)``: world ``(x, y)`` metres, ``(n, 2)``."""
        raise NotImplementedError

    def initial_state(self, tasks: np.ndarray, rngs: list[np.random.Generator] | None = None) -> np.ndarray:
        """The start of copies playing ``tasks`` ``(n, 2)``: Fetch's, each cube at rest, unrotated, at
        :meth:`object_start`: ``(n, state_dim)``."""
        state = np.tile(self.reset_state, (len(tasks), 1))
        state[:, self._cube : self._cube + 2] = self.object_start(np.asarray(tasks, dtype=np.float64))
        state[:, self._cube + 3 : self._cube + 7] = [1.0, 0.0, 0.0, 0.0]
        state[:, self._cube_velocity : self._cube_velocity + 6] = 0.0
        return state

    def mocap(self, body: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The mocap target ``(n, 7)`` (position, quaternion) that actions ``(n, action_dim)`` set from the gripper
        body's poses ``body`` ``(n, 7)``."""
        raise NotImplementedError

    def controls(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        return self.mocap(state[:, self._body], action)

    def grip(self, state: np.ndarray) -> np.ndarray:
        """The grip site's (between the fingertips) world position, ``(n, 3)`` metres."""
        return state[:, self._grip][:, :3]

    def simulate(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """One env step of every copy (see the class): the states ``(n, state_dim)`` after it."""
        if len(state) == 0:
            return state.copy()
        control = self.controls(state, action)
        settled = self.rollout(state[:, : self.physics_dim], control, self.frame_skip)[0][:, -1]
        settled[:, self._fingers] = 0.0  # the fingers held closed
        sensors = self.rollout(settled, control, 1)[1][:, 0]  # read at the settled state, before the dropped step
        next_state = np.empty_like(state)
        next_state[:, : self.physics_dim] = settled
        self._fill(next_state, sensors, state)
        return next_state


def make_fetch(goal_radius: float, render_mode: str | None, width: int, height: int) -> Any:
    """gymnasium-robotics' ``MujocoFetchEnv`` in the push scene as the Fetch families set it up: the cube on, the
    fingers blocked, frame skip :data:`FRAME_SKIP`, the start of :data:`INITIAL_QPOS`, success within
    ``goal_radius`` metres, frames of ``width`` x ``height``."""
    from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv
    from gymnasium_robotics.envs.fetch.push import MODEL_XML_PATH

    class Fetch(MujocoFetchEnv):  # Fetch checks render_fps against 1 / dt: 50 at frame skip 10
        metadata = {**MujocoFetchEnv.metadata, "render_fps": round(1 / (FRAME_SKIP * 0.002))}

    return Fetch(
        model_path=MODEL_XML_PATH,
        has_object=True,
        block_gripper=True,
        n_substeps=FRAME_SKIP,
        gripper_extra_height=0.0,
        target_in_the_air=False,
        target_offset=0.0,
        obj_range=0.15,
        target_range=0.15,
        distance_threshold=goal_radius,
        initial_qpos=INITIAL_QPOS,
        reward_type="sparse",
        render_mode=render_mode,
        width=width,
        height=height,
    )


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
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        headless_gl(render_mode)
        self.fetch = make_fetch(self.goal_radius, render_mode, width, height)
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


class FetchBatchedEnv(MujocoNavEnv):
    """The plain env of a Fetch family's batched physics (v1): one row of its :class:`FetchPhysics` on the calling
    thread, rendered through gymnasium-robotics' Fetch with the state copied in (its camera and scene)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    physics_cls: type[FetchPhysics]

    def __init__(self, task_distribution: Distribution, render_mode: str | None, width: int, height: int, **physics):
        super().__init__(task_distribution, render_mode, width, height, **physics)
        self._fetch = None  # gymnasium-robotics' Fetch, made on the first render

    def render_target(self) -> np.ndarray:
        """Where Fetch's red target sphere is drawn, world ``(3,)`` metres: below the table (out of sight)."""
        return np.array([*self.physics.initial_grip[:2], -1.0])

    def oracle_action(self) -> np.ndarray:
        """What the family's controller told the task does now (its physics' ``oracle_action``), ``(action_dim,)``."""
        observed = self.physics.observation(self._state)
        return self.physics.oracle_action(observed, self.task[None])[0]

    def render(self) -> np.ndarray | None:
        """A ``(height, width, 3)`` uint8 frame of Fetch's default camera: the robot, the table, the cube (and the
        target sphere at :meth:`render_target`)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        if self._fetch is None:
            self._fetch = make_fetch(0.05, self.render_mode, self.width, self.height)
            self._fetch.reset(seed=0)
        self._fetch.goal = self.render_target()
        self.physics.set_state(self._fetch.data, self._state[0], self._fetch.model)
        return self._fetch.render()

    def close(self) -> None:
        if self._fetch is not None:
            self._fetch.close()
            self._fetch = None
        super().close()
