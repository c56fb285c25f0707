"""The recurrent actor and critic: the RNN state survives an inner-episode boundary."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import shiftbench
from baselines.registry import make_learner
from baselines.rl2.config import sac_config

SUITE = "PointNav-OOS"


def flat(state):
    """An RNN state (a tensor, or the LSTM's pair) as one vector."""
    return torch.cat([t.flatten() for t in (state if isinstance(state, tuple) else (state,))])


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_hidden_state_survives_the_inner_episode_boundary(cell):
    s = shiftbench.suite(SUITE)
    algo = make_learner("sac", SUITE, sac_config(SUITE, "smoke", cell=cell), seed=0)
    agent = algo.agent()
    envs = gym.make_vec(s.env_id, num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = envs.reset(seed=0)
    agent.reset(2)
    assert agent.state is None  # the zero state at a meta-episode's start
    for _ in range(s.family.horizon):
        obs, *_ = envs.step(agent.act(obs))
    assert np.all(obs[:, -1] == 1.0)  # the flag: this is the first observation of inner episode 2
    before = flat(agent.state)
    assert before.abs().sum() > 0  # the state just after step H is not the initial state
    agent.act(obs)
    # the RNN was fed the boundary observation with the carried state, not a fresh one
    _, _, fresh = algo.actor(torch.as_tensor(obs).unsqueeze(1), None)
    assert not torch.allclose(flat(agent.state), flat(fresh))
    agent.reset(2)
    assert agent.state is None
