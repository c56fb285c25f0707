"""SAC on single tasks (Fig. 16): the task stays fixed, curves are scored by eq. 14, fine-tuning leaves its start
unchanged."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import shiftbench
from baselines.sac import FixedTask, SingleTaskSACConfig, learning_curve, pretrain

SUITE = "PointNav-OOS"
TINY = SingleTaskSACConfig(
    num_envs=2, steps=400, eval_every=200, pretrain_steps=200, net_arch=(8,), batch_size=16, learning_starts=50
)


def test_the_task_is_the_same_at_every_reset():
    task = np.array([0.3, -0.2])
    env = FixedTask(gym.make(shiftbench.suite(SUITE).env_id, split="test-3"), task)
    for seed in (0, 1, 2):
        _, info = env.reset(seed=seed)
        assert np.allclose(info["task"], task)
    env.close()


def test_curves_from_scratch_and_from_a_pretrained_sac_leave_the_start_unchanged():
    task = shiftbench.suite(SUITE).heldout_tasks("test-3")[0]
    scratch = learning_curve(SUITE, "test-3", task, TINY, seed=0)
    assert [s for s, _ in scratch] == [0, 200, 400] and all(0 <= v <= 60 for _, v in scratch)
    start = pretrain(SUITE, TINY, seed=0)
    before = {k: v.clone() for k, v in start.policy.state_dict().items()}
    tuned = learning_curve(SUITE, "test-3", task, TINY, seed=0, start=start)
    env = Monitor(FixedTask(gym.make(shiftbench.suite(SUITE).env_id, split="test-3"), task))
    start_return, _ = evaluate_policy(start, env, n_eval_episodes=1, deterministic=True)
    assert len(tuned) == 3 and tuned[0][1] == pytest.approx(start_return / 2)  # it starts as the pre-trained SAC
    assert all(torch.equal(v, start.policy.state_dict()[k]) for k, v in before.items())


def test_settings_are_checked():
    with pytest.raises(ValueError, match="steps must be an integer >= 1"):
        SingleTaskSACConfig(steps=0)
