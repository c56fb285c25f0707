"""An sb3 ``VecEnv`` over a Gymnasium vector env: ShiftBench's native vector envs under stable-baselines3.

sb3 resets a finished env in the same step and hands back its last observation as
``infos[i]["terminal_observation"]``: exactly Gymnasium's ``AutoresetMode.SAME_STEP``, which the adapter
requires.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """sb3 ``VecEnv`` adapter for a Gymnasium ``VectorEnv`` in ``SAME_STEP`` autoreset mode.

    ``infos[i]`` is empty while env ``i`` runs (building 256 dicts a step would cost more than the step);
    when it finishes, it holds that env's final info (``task``, ``inner_returns``, ``success``, ``score``, ...),
    ``terminal_observation``, ``TimeLimit.truncated`` and ``is_success`` (sb3's success-rate key, the
    meta-episode's ``success``). Wrap in sb3's ``VecMonitor`` for episode returns and lengths.

    Args:
        venv: e.g. ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point",
            autoreset_mode="SameStep")``.
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"venv must use autoreset_mode=SameStep (sb3 resets finished envs in the same step), got {mode}; "
                'pass autoreset_mode="SameStep" to gym.make_vec'
            )
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        options = self._options[0] if all(o == self._options[0] for o in self._options) else None
        if options is None and any(self._options):
            raise ValueError("SB3VecEnv passes one options dict to every env: set_options(dict) with a single dict")
        obs, self.reset_infos = self.venv.reset(seed=seeds, options=options or None)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = info["final_info"]
            for i in np.flatnonzero(dones):
                env_info = {key: value[i] for key, value in final.items() if not key.startswith("_")}
                env_info["terminal_observation"] = info["final_obs"][i]
                env_info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                if "success" in env_info:
                    env_info["is_success"] = bool(env_info["success"])
                infos[i] = env_info
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if indices is not None and len(self._get_indices(indices)) != self.num_envs:
            raise ValueError("set_attr on a native vector env sets the attribute for all envs: pass indices=None")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
