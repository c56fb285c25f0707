import gymnasium as gym
import numpy as np
import pytest

import shiftbench
from baselines.agent import run_meta_episodes
from baselines.scripted import ScriptedSearcher


def _play(agent, tasks):
    envs = gym.make_vec("ShiftBench/PointNav-OOS-v0", num_envs=len(tasks), vectorization_mode="vector_entry_point")
    try:
        return run_meta_episodes(agent, envs, np.asarray(tasks, dtype=np.float64), seed=0, trace=True)
    finally:
        envs.close()


def test_inside_out_rings_find_far_targets_and_near_ones_as_soon_as_one_ring():
    near = [[0.45, 0.0], [0.0, -0.4], [-0.3, 0.2]]
    far = [[0.65, 0.0], [0.0, -0.66], [-0.45, 0.45]]
    one, two = ScriptedSearcher(0.3), ScriptedSearcher([0.3, 0.6])
    one_near, two_near = _play(one, near), _play(two, near)
    # The inner circle comes first, so on targets within it the two searchers walk the same path.
    np.testing.assert_array_equal(one_near.scores, two_near.scores)
    assert one_near.successes.all()
    one_far, two_far = _play(one, far), _play(two, far)
    assert not one_far.successes.any()
    assert two_far.successes.all() and (two_far.scores > 0).all()


def test_the_second_ring_is_searched_after_one_full_turn_of_the_first():
    # No target within reach: the path is the search itself. Observations are (k * H, n, 6): x, y first.
    result = _play(ScriptedSearcher([0.3, 0.6]), [[2.0, 2.0]])
    xy = result.observations[:, 0, :2]
    radius = np.hypot(xy[:, 0], xy[:, 1])[:60]  # the first inner episode
    on_first = np.flatnonzero(np.isclose(radius, 0.3, atol=1e-3))
    on_second = np.flatnonzero(np.isclose(radius, 0.6, atol=1e-3))
    assert len(on_first) >= int(2 * np.pi * 0.3 / 0.1)  # a full turn: about 19 steps
    assert len(on_second) > 0 and on_second[0] > on_first[-1]
    assert radius.max() <= 0.6 + 1e-3


@pytest.mark.parametrize("radius", [[], [0.6, 0.3], [0.3, 0.3], [0.3, -0.1], [[0.3]]])
def test_bad_radii_are_refused_by_name(radius):
    with pytest.raises(ValueError, match="radius"):
        ScriptedSearcher(radius)


@pytest.mark.parametrize("suite", ["WindNav-OOS-v0", "WindNav-OOS-v1", "WindNav-IS-v1"])
def test_the_oracle_agent_hovers_on_the_target_from_observations_alone(suite):
    """The Oracle acts on the meta-episode observations: on v1 it recovers the velocity it does not observe from
    the last two positions, and still scores within 10% of its still-air score on every split."""
    from baselines.agent import run_heldout
    from baselines.scripted import Oracle

    s = shiftbench.suite(suite)
    scores = {split: run_heldout(Oracle(suite), suite, split).scores for split in s.split_names}
    best = max(float(v.mean()) for v in scores.values())
    assert best >= 20.0  # at most 5 of the 25 steps spent reaching the target
    for split, values in scores.items():
        assert values.mean() >= 0.9 * best, split


def test_the_wheeled_searcher_finds_every_train_target_and_drives_straight_back_to_it():
    from baselines.scripted import WheeledSearcher

    s = shiftbench.suite("WheeledNav-OOS")
    tasks = s.heldout_tasks("train")[:24]
    envs = gym.make_vec(s.env_id, num_envs=len(tasks), vectorization_mode="vector_entry_point")
    try:
        result = run_meta_episodes(WheeledSearcher(), envs, tasks, seed=0)
    finally:
        envs.close()
    first, second = result.inner_returns[:, 0], result.inner_returns[:, 1]
    assert result.successes.all()  # reached in the last inner episode, every task
    assert (second >= first).all() and second.mean() > first.mean() + 5  # no search the second time


def test_the_scripted_searcher_reference_is_the_familys_and_other_families_have_none():
    from baselines.scripted import ScriptedSearcher, TouchSearcher, WheeledSearcher, searcher
    from leaderboard.protocol import reference_agent

    assert isinstance(searcher("PointNav-IS"), ScriptedSearcher)
    assert isinstance(reference_agent("scripted-searcher", "WheeledNav-OOS"), WheeledSearcher)
    assert searcher("AntNav-OOS") is None
    assert isinstance(searcher("ObjectLoc-IS"), TouchSearcher)
    with pytest.raises(ValueError, match="plays PointNav, WheeledNav and ObjectLoc suites only"):
        reference_agent("scripted-searcher", "WindNav-OOS")
    with pytest.raises(ValueError, match="radius must be"):
        WheeledSearcher(radius=0.0)


def test_the_touch_searcher_finds_each_train_cube_and_the_oracle_touches_it_from_observations_alone():
    from baselines.scripted import Oracle, TouchSearcher, has_oracle

    s = shiftbench.suite("ObjectLoc-OOS")
    angles = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    tasks = np.stack([0.08 * np.cos(angles), 0.08 * np.sin(angles)], axis=1)  # beyond the 4 cm touched at the start
    envs = gym.make_vec(s.env_id, num_envs=len(tasks), vectorization_mode="sync")
    try:
        searched = run_meta_episodes(TouchSearcher(), envs, tasks, seed=0)
        told = run_meta_episodes(Oracle("ObjectLoc-OOS"), envs, tasks, seed=0)
    finally:
        envs.close()
    first, second = searched.inner_returns[:, 0], searched.inner_returns[:, 1]
    assert (first > 0).all() and second.mean() > first.mean()  # found while sweeping; straight back to it after
    assert (told.inner_returns > 0.6 * s.family.horizon).all()  # touching for most of each inner episode
    assert told.scores.mean() > searched.scores.mean()
    assert has_oracle("ObjectLoc-IS") and has_oracle("BlockPush-OOS") and not has_oracle("AntNav-OOS")
    with pytest.raises(ValueError, match="radius must increase"):
        TouchSearcher(radius=[0.1, 0.05])


@pytest.mark.parametrize("family", ["ObjectLoc", "BlockPush"])
def test_the_fetch_oracles_act_on_observations_as_the_env_does_on_its_state(family):
    env = gym.make(f"ShiftBench/{family}-OOS-v0", meta_episode=False)
    obs, info = env.reset(seed=3)
    for _ in range(40):
        action = env.unwrapped.oracle_action()
        np.testing.assert_allclose(env.unwrapped.oracle_actions(obs[None], info["task"][None])[0], action, atol=1e-3)
        obs, *_, info = env.step(action)
    env.close()


def test_the_oracle_agent_pushes_the_block_to_each_target_from_observations_alone():
    from baselines.scripted import Oracle

    s = shiftbench.suite("BlockPush-OOS")
    tasks = s.heldout_tasks("test-2")[:4]
    envs = gym.make_vec(s.env_id, num_envs=len(tasks), vectorization_mode="sync", split="test-2")
    try:
        result = run_meta_episodes(Oracle("BlockPush-OOS"), envs, tasks, seed=0)
    finally:
        envs.close()
    assert result.successes.all() and (result.inner_returns > 0).all()
