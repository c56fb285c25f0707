"""Batched MuJoCo physics: ``n`` copies of one ``MjModel`` stepped by ``mujoco.rollout`` on a thread pool.

The state of a copy is its ``mjSTATE_FULLPHYSICS`` vector (time, ``qpos``, ``qvel``, ``act``, plugin state), one
row of an ``(n, state_dim)`` float64 array. One env step sets the copy's state, starts MuJoCo's constraint solver
cold (``qacc_warmstart = 0``) and takes ``frame_skip`` ``mj_step``\\ s with the action held as ``ctrl``: so a
copy's next state is a function of its state and action alone, the plain env (one row, on the calling thread)
and the native vector env (``N`` rows, all threads) compute the same numbers bit for bit, and the physics of
every copy runs in C without a Python loop over the copies. A cold start changes a step's result by about
``1e-14`` against a solver warm-started from the last step (docs/measurements.md#mujoco-batched).
"""

from __future__ import annotations

import os
import pathlib
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from shiftbench.distributions import Distribution, real_array
from shiftbench.envs.base import (
    BatchedPhysics,
    TaskEnv,
    check_render_mode,
    frame_size,
    headless_gl,
    positive_int,
    sanitize_action,
)

__all__ = ["MAX_THREADS", "MujocoNavEnv", "MujocoPhysics", "default_threads"]

#: Most threads one physics' pool may run (far above any machine this targets; a typo such as 10**6 is refused).
MAX_THREADS = 1024


def default_threads() -> int:
    """The threads a batched physics steps with when not told: the CPUs this process may run on, at most
    ``OMP_NUM_THREADS`` where that is set (Ray sets it to a task's ``num_cpus``, so two one-CPU trainings on a
    two-core machine do not both start two threads)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        omp = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        omp = 0
    return max(1, min(cpus, omp) if omp > 0 else cpus)


class MujocoPhysics(BatchedPhysics):
    """The batched physics of a MuJoCo family (its subclass names the model, the frame skip, the observation and
    the reward).

    Args:
        num_threads: threads of the rollout pool, in ``[1, MAX_THREADS]`` (default :func:`default_threads`); 1 steps
            on the calling thread.

    Attributes:
        model: the family's ``MjModel`` (the plain env renders it).
        nq, nv: sizes of ``qpos`` and ``qvel``.
    """

    model_path: pathlib.Path
    frame_skip: int
    #: Columns a family keeps after the MuJoCo state, what its observation needs beyond ``qpos`` and ``qvel``
    #: (ObjectLoc's poses, read by sensors); a row is ``physics_dim`` MuJoCo columns, then these.
    extra_dim = 0

    def __init__(self, num_threads: int | None = None) -> None:
        import mujoco
        from mujoco import rollout

        self._mujoco = mujoco
        self.num_threads = (
            default_threads() if num_threads is None else positive_int("num_threads", num_threads, MAX_THREADS)
        )
        self.model = self.load_model()
        self.nq, self.nv = self.model.nq, self.model.nv
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
        #: What a control row sets at every physics step (a ``mjtState`` bit mask): the actuators' ``ctrl``.
        self.control_spec = mujoco.mjtState.mjSTATE_CTRL.value
        self.physics_dim = mujoco.mj_stateSize(self.model, self._spec)
        self.state_dim = self.physics_dim + self.extra_dim
        self._datas = [mujoco.MjData(self.model) for _ in range(self.num_threads)]
        self._pool = rollout.Rollout(nthread=self.num_threads if self.num_threads > 1 else 0)
        self.reset_state = self.start_state(self._datas[0])

    def load_model(self) -> Any:
        """The family's ``MjModel``: its MJCF at :attr:`model_path`."""
        return self._mujoco.MjModel.from_xml_path(str(self.model_path))

    def start_state(self, data: Any) -> np.ndarray:
        """The state every copy starts from (before a family's random start or task placement), ``(state_dim,)``:
        the model's reset state (``mj_resetData``)."""
        self._mujoco.mj_resetData(self.model, data)
        self._mujoco.mj_forward(self.model, data)
        return self.get_state(data)

    # ------------------------------------------------------------------------------------------------ state
    def get_state(self, data: Any) -> np.ndarray:
        """``data``'s full physics state, shape ``(physics_dim,)``."""
        state = np.empty(self.physics_dim)
        self._mujoco.mj_getState(self.model, data, state, self._spec)
        return state

    def set_state(self, data: Any, state: np.ndarray, model: Any = None) -> None:
        """Put one copy's ``state`` (its first ``physics_dim`` entries) into ``data`` and compute its derived
        quantities (what a renderer draws) with ``model`` (default: this physics' own; a renderer's copy of the same
        model, where its drawn-only sites were moved)."""
        model = self.model if model is None else model
        physics = np.ascontiguousarray(state[: self.physics_dim], dtype=np.float64)
        self._mujoco.mj_setState(model, data, physics, self._spec)
        self._mujoco.mj_forward(model, data)

    def qpos(self, state: np.ndarray) -> np.ndarray:
        """The ``qpos`` columns of states ``(n, state_dim)``: ``(n, nq)`` (a view)."""
        return state[:, 1 : 1 + self.nq]

    def qvel(self, state: np.ndarray) -> np.ndarray:
        """The ``qvel`` columns of states ``(n, state_dim)``: ``(n, nv)`` (a view)."""
        return state[:, 1 + self.nq : 1 + self.nq + self.nv]

    def initial_state(self, tasks: np.ndarray, rngs: list[np.random.Generator] | None = None) -> np.ndarray:
        """Start states ``(n, state_dim)`` of copies playing ``tasks`` ``(n, 2)``: the start state
        (:meth:`start_state`), the same for every copy."""
        return np.tile(self.reset_state, (len(tasks), 1))

    # ------------------------------------------------------------------------------------------------- step
    def controls(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The control rows ``(n, ncontrol)`` (under :attr:`control_spec`) that actions ``(n, action_dim)`` set in
        states ``(n, state_dim)``, held for the step's ``frame_skip`` physics steps: the actions as ``ctrl``."""
        return action

    def rollout(self, state: np.ndarray, control: np.ndarray, nstep: int) -> tuple[np.ndarray, np.ndarray]:
        """``nstep`` physics steps of every copy from MuJoCo states ``(n, physics_dim)`` with ``control``
        ``(n, ncontrol)`` held, each copy's solver started cold, on the thread pool.

        Returns:
            ``(states (n, nstep, physics_dim), sensordata (n, nstep, nsensordata))``; MuJoCo computes a step's
            sensors before integrating it, so ``sensordata[:, j]`` reads the state before step ``j``.
        """
        n = len(state)
        out = np.empty((n, nstep, self.physics_dim))
        sensors = np.empty((n, nstep, self.model.nsensordata))
        if n == 0:
            return out, sensors
        self._pool.rollout(
            [self.model] * n,
            self._datas,
            np.ascontiguousarray(state, dtype=np.float64),
            np.ascontiguousarray(np.repeat(control[:, None, :], nstep, axis=1), dtype=np.float64),
            control_spec=self.control_spec,
            nstep=nstep,
            initial_warmstart=None,
            state=out,
            sensordata=sensors,
            skip_checks=True,
        )
        return out, sensors

    def simulate(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The states ``(n, state_dim)`` one env step (``frame_skip`` physics steps with :meth:`controls` held)
        after ``state``, every copy's solver started cold."""
        if len(state) == 0:
            return state.copy()
        return self.rollout(state[:, : self.physics_dim], self.controls(state, action), self.frame_skip)[0][
            :, -1
        ].copy()

    def step(self, state: np.ndarray, action: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, ...]:
        next_state = self.simulate(state, action)
        return (next_state, *self.reward(next_state, task))

    def reward(self, state: np.ndarray, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,), success (n,) bool)`` of arriving at ``state`` for targets ``task`` ``(n, 2)``: the
        family's."""
        raise NotImplementedError

    def close(self) -> None:
        """Stop the rollout pool's threads."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: mujoco may be gone
            pass


class MujocoNavEnv(TaskEnv):
    """A plain (single-episode) env over a :class:`MujocoPhysics`, stepped with one row on the calling thread;
    no time limit of its own. A subclass names its physics class, passes its keywords and renders.

    The start state's noise (where the physics has :attr:`~MujocoPhysics.random_start`) comes from a generator of
    its own, seeded with the same seed as the task's, as Gymnasium's MuJoCo envs seed theirs.
    """

    metadata = {"render_modes": ["rgb_array"]}
    physics_cls: type[MujocoPhysics]
    reward_dims = (0, 1)  # the chassis' or torso's x, y: the observation's first entries

    def __init__(
        self, task_distribution: Distribution, render_mode: str | None, width: int, height: int, **physics: Any
    ) -> None:
        super().__init__(task_distribution)
        self.width, self.height = frame_size(width, height)
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        headless_gl(render_mode)
        self.physics = self.physics_cls(**physics, num_threads=1)
        self.model = self.physics.model
        self.reward_bounds = self.physics.reward_bounds
        self.observation_space = self.physics.observation_space()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.physics.action_dim,), np.float32)
        self._start_rng: np.random.Generator | None = None
        self._state = self.physics.reset_state[None].copy()  # until reset draws the start
        self._ended = False

    def _info(self, success: bool) -> dict[str, Any]:
        info = {"task": self.task.copy(), "is_success": success}
        if self.physics.termination_key is not None:
            info[self.physics.termination_key] = self._ended
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        seed = self._reset_task(seed, options)
        if seed is not None or self._start_rng is None:
            self._start_rng, _ = seeding.np_random(seed)
        self._state = self.physics.initial_state(self.task[None], [self._start_rng])
        self._ended = False
        return self.physics.observation(self._state)[0], self._info(False)  # success is a step's: none taken yet

    def step(self, action):
        a = sanitize_action(action, self.action_space)[None]
        self._state, reward, success = self.physics.step(self._state, a, self.task[None])
        self._ended = bool(self.physics.terminated(self._state)[0])
        obs = self.physics.observation(self._state)[0]
        return obs, float(reward[0]), self._ended, False, self._info(bool(success[0]))

    def set_state(self, qpos: Any, qvel: Any) -> None:
        """Put the body at ``qpos`` ``(nq,)`` and ``qvel`` ``(nv,)`` (finite reals), as Gymnasium's
        ``MujocoEnv.set_state``; the next step starts there."""
        for name, value, size in (("qpos", qpos, self.physics.nq), ("qvel", qvel, self.physics.nv)):
            array = real_array(value, name, f"be an array of shape ({size},)")
            if array.shape != (size,) or not np.isfinite(array).all():
                raise ValueError(f"{name} must be a finite array of shape ({size},), got shape {array.shape}")
            (self.physics.qpos if name == "qpos" else self.physics.qvel)(self._state)[0] = array

    def close(self) -> None:
        self.physics.close()
