"""AntNav and DenseAntNav: Gymnasium's Ant (v5 model) walks to an unobserved target on the floor (appendix D)."""

from __future__ import annotations

import pathlib

import gymnasium as gym
import numpy as np

from shiftbench.distributions import Distribution
from shiftbench.envs.base import MAX_LENGTH, positive
from shiftbench.envs.mujoco_physics import MujocoNavEnv, MujocoPhysics

__all__ = ["AntNavEnv", "AntNavPhysics", "DenseAntNavEnv", "DenseAntNavPhysics"]

#: Gymnasium's ant.xml with a drawn-only target site.
MODEL = pathlib.Path(__file__).parent / "assets" / "ant_nav.xml"
#: Observations are clipped to this (the simulator's state stays finite; a runaway velocity reads as the bound).
OBS_BOUND = 1e6
FRAME_SKIP = 5  # Gymnasium's Ant: with the model's 0.01 s timestep one env step is 0.05 s


class AntNavPhysics(MujocoPhysics):
    """AntNav's batched physics (see :class:`AntNavEnv` for the observation, reward, start and flip).

    Args:
        goal_radius: metres, in ``(0, MAX_LENGTH]``.
        reset_noise_scale: in ``[0, 1]``.
        num_threads: see :class:`~shiftbench.envs.mujoco_physics.MujocoPhysics`.
    """

    model_path = MODEL
    frame_skip = FRAME_SKIP
    obs_dim = 29
    action_dim = 8
    dense = False
    random_start = True
    termination_key = "flipped"

    def __init__(self, goal_radius: float = 0.2, reset_noise_scale: float = 0.1, num_threads: int | None = None):
        self.goal_radius = positive("goal_radius", goal_radius, MAX_LENGTH)
        self.reset_noise_scale = positive("reset_noise_scale", reset_noise_scale, 1.0, zero=True)
        super().__init__(num_threads)
        self.reward_bounds = (-2 * OBS_BOUND, 0.0) if self.dense else (0.0, 1.0)
        self.target_site = self.model.site("target").id
        self.model.site_size[self.target_site, 0] = self.goal_radius

    def initial_state(self, tasks: np.ndarray, rngs: list[np.random.Generator] | None = None) -> np.ndarray:
        """Gymnasium's Ant reset for copy ``i`` of ``n = len(tasks)`` from ``rngs[i]``: the model's ``qpos0`` plus
        ``U(-s, s)`` noise on every ``qpos`` entry, then ``s`` times standard normal noise on ``qvel`` (``s`` =
        ``reset_noise_scale``), drawn in that order. Shape ``(n, state_dim)``."""
        n = len(tasks)
        if rngs is None or len(rngs) != n:
            raise ValueError(f"rngs must hold one generator per copy (n={n}), got {rngs!r}")
        state = np.tile(self.reset_state, (n, 1))
        scale = self.reset_noise_scale
        for i, rng in enumerate(rngs):
            self.qpos(state)[i] += rng.uniform(low=-scale, high=scale, size=self.nq)
            self.qvel(state)[i] += scale * rng.standard_normal(self.nv)
        return state

    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (29,), np.float32)

    def observation(self, state: np.ndarray) -> np.ndarray:
        """``qpos`` (15) then ``qvel`` (14), NaN read as 0, clipped to ``OBS_BOUND``: ``(n, 29)`` float32."""
        raw = np.concatenate([self.qpos(state), self.qvel(state)], axis=1)
        return np.clip(np.nan_to_num(raw, nan=0.0), -OBS_BOUND, OBS_BOUND).astype(np.float32)

    def reward(self, state: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,), success (n,) bool)`` for targets ``task`` ``(n, 2)``: success within ``goal_radius`` of
        the torso's ``(x, y)`` as observed; reward 1 on success (sparse) or ``-distance`` in metres (dense)."""
        xy = np.clip(self.qpos(state)[:, :2], -OBS_BOUND, OBS_BOUND)
        distance = np.hypot(xy[:, 0] - task[:, 0], xy[:, 1] - task[:, 1])
        success = distance <= self.goal_radius
        return (-distance if self.dense else success.astype(np.float64)), success

    def terminated(self, state: np.ndarray) -> np.ndarray:
        """Flipped: the torso's up axis below the horizon (the world z component of its local z axis < 0), or a
        state that is not finite. ``(n,)`` bool."""
        quat = self.qpos(state)[:, 3:7]
        quat = quat / np.maximum(np.linalg.norm(quat, axis=1, keepdims=True), 1e-12)
        up_z = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)
        finite = np.isfinite(self.qpos(state)).all(axis=1) & np.isfinite(self.qvel(state)).all(axis=1)
        return (up_z < 0) | ~finite


class DenseAntNavPhysics(AntNavPhysics):
    """DenseAntNav's batched physics: :class:`AntNavPhysics` with the dense reward ``-||xy - s_T||``."""

    dense = True


class AntNavEnv(MujocoNavEnv):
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
    physics_cls: type[AntNavPhysics] = AntNavPhysics

    def __init__(
        self,
        task_distribution: Distribution,
        render_mode: str | None = None,
        goal_radius: float = 0.2,
        reset_noise_scale: float = 0.1,
        width: int = 256,
        height: int = 256,
    ) -> None:
        physics = {"goal_radius": goal_radius, "reset_noise_scale": reset_noise_scale}
        super().__init__(task_distribution, render_mode, width, height, **physics)
        self.goal_radius = self.physics.goal_radius
        self._ant = None  # Gymnasium's Ant, made on the first render: its camera follows the torso

    def flipped(self) -> bool:
        """Whether the Ant has flipped (:meth:`AntNavPhysics.terminated`)."""
        return bool(self.physics.terminated(self._state)[0])

    def render(self) -> np.ndarray | None:
        """A ``(height, width, 3)`` uint8 frame of Gymnasium's default camera following the Ant; the target is the
        translucent green disc of ``goal_radius`` on the floor (drawn only, it has no collision)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to make")
            return None
        if self._ant is None:
            from gymnasium.envs.mujoco.ant_v5 import AntEnv

            size = {"width": self.width, "height": self.height}
            self._ant = AntEnv(xml_file=str(MODEL), frame_skip=FRAME_SKIP, render_mode=self.render_mode, **size)
            self._ant.model.site_size[self.physics.target_site, 0] = self.goal_radius
        self._ant.model.site_pos[self.physics.target_site, :2] = self.task
        self.physics.set_state(self._ant.data, self._state[0], self._ant.model)
        return self._ant.render()

    def close(self) -> None:
        if self._ant is not None:
            self._ant.close()
            self._ant = None
        super().close()


class DenseAntNavEnv(AntNavEnv):
    """DenseAntNav: :class:`AntNavEnv` with the dense reward ``-||xy - s_T||`` (metres) on every step, appendix D;
    ``info["is_success"]`` is still being within ``goal_radius``. Everything else is :class:`AntNavEnv`'s."""

    physics_cls = DenseAntNavPhysics
