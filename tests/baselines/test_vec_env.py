"""The sb3 VecEnv adapter over the native vector env."""

import gymnasium as gym
import numpy as np
import pytest
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.vec_env import VecMonitor

import shiftbench
from baselines.vec_env import SB3VecEnv

#: The 2-D navigation suites: their meta-episodes never end early, so every copy's ends at k * H.
NATIVE = [s for s in shiftbench.suites(all_versions=True) if s.family.name in ("PointNav", "WindNav")]


def native(s, num_envs, **kwargs):
    return gym.make_vec(
        s.env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode="SameStep", **kwargs
    )


@pytest.mark.parametrize("s", NATIVE, ids=lambda s: s.name)
def test_adapter_follows_sb3_semantics(s):
    f = s.family
    venv = SB3VecEnv(native(s, 4))
    reference = native(s, 4)
    venv.seed(5)
    np.testing.assert_array_equal(venv.reset(), reference.reset(seed=5)[0])
    rng = np.random.default_rng(0)
    total = np.zeros(4)
    for t in range(f.k * f.horizon):
        actions = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        ref_obs, *_, ref_info = reference.step(actions)
        total += rewards
        assert rewards.dtype == np.float32
        np.testing.assert_array_equal(obs, ref_obs)  # already the next meta-episode's first observation
        last = t == f.k * f.horizon - 1
        assert dones.tolist() == [last] * 4
        if not last:
            assert infos == [{}] * 4
    for i, info in enumerate(infos):
        np.testing.assert_array_equal(info["terminal_observation"], ref_info["final_obs"][i])
        assert info["TimeLimit.truncated"] is True
        assert info["is_success"] == info["success"]
        assert info["score"] == pytest.approx(total[i] / f.k)
        np.testing.assert_array_equal(info["task"], ref_info["final_info"]["task"][i])


def test_adapter_requires_same_step_autoreset():
    s = shiftbench.suite("PointNav-OOS")
    with pytest.raises(ValueError, match="autoreset_mode=SameStep"):
        SB3VecEnv(gym.make_vec(s.env_id, num_envs=2, vectorization_mode="vector_entry_point"))


def test_options_reach_the_vector_env():
    s = shiftbench.suite("PointNav-OOS")
    venv = SB3VecEnv(native(s, 3))
    venv.set_options({"task": [0.1, 0.2]})
    venv.reset()
    np.testing.assert_array_equal(venv.reset_infos["task"], np.tile([0.1, 0.2], (3, 1)))


def test_recurrent_ppo_runs_on_the_adapter_and_vec_monitor_counts_meta_episodes():
    s = shiftbench.suite("WindNav-OOS")
    venv = VecMonitor(SB3VecEnv(native(s, 8)))
    model = RecurrentPPO(
        "MlpLstmPolicy",
        venv,
        n_steps=25,
        batch_size=50,
        n_epochs=1,
        seed=0,
        policy_kwargs={"lstm_hidden_size": 8, "net_arch": [8]},
        device="cpu",
    )
    model.learn(total_timesteps=400)
    assert model.num_timesteps >= 400
    episodes = list(model.ep_info_buffer)
    assert len(episodes) == 16  # 8 copies x 2 meta-episodes of k * H = 25 steps
    assert all(e["l"] == 25 for e in episodes)
    actions, _ = model.predict(venv.reset(), deterministic=True)
    assert actions.shape == (8, 2)


def test_sb3_logs_the_meta_episodes_success_rate():
    """sb3's off-policy loop reads ``info["is_success"]`` at an episode's end into ``ep_success_buffer``."""
    from stable_baselines3 import SAC

    env = gym.make("ShiftBench/PointNav-OOS-v0")
    model = SAC("MlpPolicy", env, learning_starts=10_000, policy_kwargs={"net_arch": [8]}, seed=0)
    model.learn(2 * 120)  # two meta-episodes, random actions
    assert len(model.ep_success_buffer) == 2 and set(model.ep_success_buffer) <= {0.0, 1.0}
    env.close()
