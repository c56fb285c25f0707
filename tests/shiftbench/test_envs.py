"""Every registered env and split: both env checkers, determinism, solvability, bad input, rendering."""

import inspect
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import shiftbench
from shiftbench import Distribution, TaskDistribution, Uniform
from shiftbench.envs.base import NavPhysics

SUITES = [s for s in shiftbench.suites(all_versions=True) if s.has_env]
SPLITS = [(s, split) for s in SUITES for split in s.split_names]
#: The 2-D navigation families (numpy physics, a scripted oracle, a drawn frame); the rest run on MuJoCo.
NAV = [s for s in SUITES if issubclass(load_env_creator(s.family.physics_entry_point or "builtins:object"), NavPhysics)]
MUJOCO = [s for s in SUITES if s not in NAV]
#: Every family with a scripted controller told the task (all but the Ant, which is owed no gait).
ORACLE_SPLITS = [(s, split) for s, split in SPLITS if hasattr(gym.make(s.env_id).unwrapped, "oracle_action")]


def by_cost(pairs):
    """``(suite, split)`` pairs, those of a MuJoCo family between train and its farthest split marked ``slow`` (each
    check of theirs takes about a second: the default run keeps train and the farthest split, CI runs them all)."""
    return [
        pytest.param(s, split, marks=pytest.mark.slow)
        if s in MUJOCO and split not in ("train", s.split_names[-1])
        else pytest.param(s, split)
        for s, split in pairs
    ]


def ids(param):
    return param.name if isinstance(param, shiftbench.Suite) else str(param)


def checked_without_warnings(check, env):
    """Run an env checker and return the warnings it raised, less Gymnasium's note that ``env`` is wrapped."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check(env)
    return [str(w.message) for w in caught if "different from the unwrapped version" not in str(w.message)]


@pytest.mark.parametrize(("s", "split"), by_cost(SPLITS), ids=ids)
@pytest.mark.parametrize("meta_episode", [True, False], ids=["meta", "plain"])
def test_env_checkers_pass_without_warnings(s, split, meta_episode):
    env = gym.make(s.env_id, split=split, meta_episode=meta_episode)
    assert checked_without_warnings(gym_check_env, env) == []
    assert checked_without_warnings(sb3_check_env, env) == []
    assert checked_without_warnings(gym_check_env, env.unwrapped) == []


@pytest.mark.parametrize("s", SUITES, ids=ids)
def test_spaces_follow_table_1(s):
    f = s.family
    meta = gym.make(s.env_id)
    plain = gym.make(s.env_id, meta_episode=False)
    assert meta.observation_space.shape == (f.obs_dim + f.action_dim + 2,)
    assert plain.observation_space.shape == (f.obs_dim,)
    assert meta.action_space.shape == plain.action_space.shape == (f.action_dim,)
    assert plain.spec.max_episode_steps == f.horizon


def rollout(env, seed, steps):
    """Observations, rewards, flags and infos of ``steps`` steps with actions from a seeded generator."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            out.append(env.reset())
    return out


def assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("s", SUITES, ids=ids)
def test_same_seed_same_trajectory(s):
    steps = 2 * s.family.k * s.family.horizon + 3
    a = rollout(gym.make(s.env_id, split="test-2"), 7, steps)
    b = rollout(gym.make(s.env_id, split="test-2"), 7, steps)
    assert_same(a, b)
    c = rollout(gym.make(s.env_id, split="test-2"), 8, steps)
    assert not np.array_equal(a[0][1]["task"], c[0][1]["task"])


@pytest.mark.parametrize(("s", "split"), by_cost(ORACLE_SPLITS), ids=ids)
def test_oracle_told_the_task_reaches_every_heldout_task(s, split):
    """Proof that every split is solvable within H steps, on the plain env."""
    env = gym.make(s.env_id, split=split, meta_episode=False)
    steps_needed = []
    for task in s.heldout_tasks(split):
        env.reset(options={"task": task})
        for t in range(s.family.horizon):
            *_, info = env.step(env.unwrapped.oracle_action())
            if info["is_success"]:
                steps_needed.append(t + 1)
                break
    assert len(steps_needed) == len(s.heldout_tasks(split))
    assert max(steps_needed) < s.family.horizon


@pytest.mark.parametrize("s", NAV, ids=ids)
def test_meta_episode_semantics(s):
    f = s.family
    env = gym.make(s.env_id, split="test-4")
    task = s.heldout_tasks("test-4")[0]
    obs, info = env.reset(seed=0, options={"task": task})
    np.testing.assert_array_equal(obs, np.zeros(f.meta_obs_dim))
    assert info["inner_episode"] == 0 and not info["success"]
    np.testing.assert_array_equal(info["task"], task)
    returns = np.zeros(f.k)
    reached = np.zeros(f.k, dtype=bool)
    for episode in range(f.k):
        for t in range(f.horizon):
            action = env.unwrapped.oracle_action() if episode == f.k - 1 else np.array([0.7, -0.3])
            obs, reward, terminated, truncated, info = env.step(action)
            returns[episode] += reward
            reached[episode] |= reward > 0
            last_step = episode == f.k - 1 and t == f.horizon - 1
            assert terminated is False
            assert truncated is last_step
            np.testing.assert_allclose(obs[f.obs_dim : f.obs_dim + f.action_dim], np.clip(action, -1, 1), atol=1e-6)
            assert obs[-2] == reward  # prev_reward
            boundary = t == f.horizon - 1
            assert obs[-1] == float(boundary)  # inner-done flag
            if boundary and not last_step:
                # the next inner episode's first observation: the agent is back at the start, same task
                np.testing.assert_array_equal(obs[: f.obs_dim], np.zeros(f.obs_dim))
                assert info["inner_episode"] == episode + 1
            else:
                assert info["inner_episode"] == episode
            np.testing.assert_array_equal(info["task"], task)
            np.testing.assert_allclose(info["inner_returns"], returns)
            np.testing.assert_array_equal(info["inner_successes"], reached)
    assert info["success"] and info["is_success"] and reached[-1]  # is_success: what sb3's loggers read
    assert info["score"] == pytest.approx(returns.sum() / f.k)  # appendix eq. 14
    assert returns[-1] > 0.5 * f.horizon  # the oracle stays on the goal
    # the next meta-episode starts afresh, with a new task drawn
    obs, info = env.reset()
    assert info["inner_episode"] == 0 and info["score"] == 0.0
    np.testing.assert_array_equal(obs, np.zeros(f.meta_obs_dim))


@pytest.mark.parametrize("s", SUITES, ids=ids)
def test_k_is_a_keyword_and_sets_the_meta_episode_length(s):
    env = gym.make(s.env_id, k=3)
    env.reset(seed=0)
    calm = s in MUJOCO  # at rest the Ant does not flip, so no inner episode ends early
    for t in range(3 * s.family.horizon):
        action = np.zeros(env.action_space.shape) if calm else env.action_space.sample()
        *_, truncated, info = env.step(action)
        assert truncated is (t == 3 * s.family.horizon - 1)
    assert info["inner_returns"].shape == (3,)


def test_a_made_env_states_its_episode_length_and_the_registry_leaves_it_to_k():
    s = shiftbench.suite("PointNav-OOS")
    h = s.family.horizon
    assert gym.spec(s.env_id).max_episode_steps is None  # a static limit would cut k > the default short
    assert gym.make(s.env_id).spec.max_episode_steps == s.family.k * h
    assert gym.make(s.env_id, meta_episode=False).spec.max_episode_steps == h
    longer = gym.make(s.env_id, k=s.family.k + 3)
    assert longer.spec.max_episode_steps == (s.family.k + 3) * h
    again = gym.make(longer.spec)  # the spec recreates the same env, with a TimeLimit at its true length
    again.reset(seed=0)
    steps = 1
    while not any(again.step(again.action_space.sample())[2:4]):
        steps += 1
    assert steps == (s.family.k + 3) * h


@pytest.mark.parametrize("s", SUITES, ids=ids)
def test_the_task_is_hidden_fixed_by_options_and_reported(s):
    env = gym.make(s.env_id, meta_episode=False)
    obs_a, info = env.reset(seed=0, options={"task": [0.3, -0.2]})
    np.testing.assert_array_equal(info["task"], [0.3, -0.2])
    obs_b, _ = env.reset(seed=0, options={"task": [-0.5, 0.1]})
    np.testing.assert_array_equal(obs_a, obs_b)  # nothing of the task is in the observation
    *_, info = env.step(np.zeros(s.family.action_dim))
    np.testing.assert_array_equal(info["task"], [-0.5, 0.1])


def test_a_user_distribution_is_used():
    class Ring(Distribution):
        def sample(self, rng, n):
            theta = rng.uniform(0, 2 * np.pi, n)
            return 0.9 * np.stack([np.cos(theta), np.sin(theta)], axis=-1)

        def log_prob(self, x):
            raise NotImplementedError

        def contains(self, x):
            return np.isclose(np.hypot(x[..., 0], x[..., 1]), 0.9)

    env = gym.make("ShiftBench/PointNav-OOS-v0", task_distribution=Ring())
    for seed in range(5):
        assert np.hypot(*env.reset(seed=seed)[1]["task"]) == pytest.approx(0.9)
    env = gym.make("ShiftBench/PointNav-OOS-v0", task_distribution=TaskDistribution(Uniform(1.0, 1.1)))
    assert 1.0 <= np.hypot(*env.reset(seed=0)[1]["task"]) <= 1.1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"split": "test-9"}, "split must be one of train, test-0"),
        ({"split": "valid"}, "split must be one of"),
        ({"k": 0}, "k must be an integer >= 1"),
        ({"k": -2}, "k must be an integer >= 1"),
        ({"k": 1.5}, "k must be an integer >= 1"),
        ({"task_distribution": "U(0, 0.5)"}, "task_distribution must be a shiftbench.Distribution"),
        ({"task_distribution": Uniform(0, 0.5)}, "task_distribution must be a shiftbench.Distribution"),
        (
            {"task_distribution": TaskDistribution(Uniform(0, 0.5)), "split": "test-1"},
            "pass split or task_distribution, not both",
        ),
        ({"render_mode": "human"}, "render_mode must be one of"),
    ],
)
@pytest.mark.parametrize("s", SUITES, ids=ids)
def test_bad_keywords_raise_value_errors_naming_them(s, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(s.env_id, **kwargs)


def _first_physics_keyword(s) -> str:
    """The env's first physical keyword (``step_size``; WindNav v1's ``thrust``)."""
    parameters = inspect.signature(load_env_creator(s.family.entry_point)).parameters
    return next(p for p in parameters if p not in ("task_distribution", "render_mode"))


@pytest.mark.parametrize("s", NAV, ids=ids)
def test_bad_physics_keywords_raise_value_errors_naming_them(s):
    first = _first_physics_keyword(s)
    with pytest.raises(ValueError, match=f"{first} must be a finite number > 0"):
        gym.make(s.env_id, **{first: -0.1})
    with pytest.raises(ValueError, match=r"arena_half_width must be a finite number > 0 and at most 1e\+06"):
        gym.make(s.env_id, arena_half_width=0)


@pytest.mark.parametrize("s", [s for s in NAV if s.family.name == "WindNav" and s.version >= 1], ids=ids)
@pytest.mark.parametrize("value", [0.0, 1.5, float("nan")])
def test_windnav_v1_refuses_a_drag_outside_0_1(s, value):
    with pytest.raises(ValueError, match="drag must be a finite number > 0 and at most 1"):
        gym.make(s.env_id, drag=value)


@pytest.mark.parametrize("s", [s for s in SUITES if s.family.name != "ObjectLoc"], ids=ids)  # its reward is contact
@pytest.mark.parametrize("value", [float("nan"), -0.1, 0.0, "wide"])
def test_a_bad_goal_radius_is_refused(s, value):
    with pytest.raises(ValueError, match="goal_radius must be a finite number > 0"):
        gym.make(s.env_id, goal_radius=value)


@pytest.mark.parametrize("s", SUITES, ids=ids)
def test_bad_tasks_and_actions_raise_value_errors(s):
    env = gym.make(s.env_id, meta_episode=False)
    for task in ([0.1], [[0.1, 0.2]], [np.nan, 0.0], "north"):
        with pytest.raises(ValueError, match=r'options\["task"\] must be a finite array of shape \(2,\)'):
            env.reset(options={"task": task})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"action must have shape \({s.family.action_dim},\)"):
        env.step(np.zeros(s.family.action_dim + 1))


def test_wind_target_must_fit_in_the_arena():
    with pytest.raises(ValueError, match="target must lie inside the arena"):
        gym.make("ShiftBench/WindNav-OOS-v0", target=(1.95, 0.0))
    with pytest.raises(ValueError, match=r"target must be a finite array of shape \(2,\)"):
        gym.make("ShiftBench/WindNav-OOS-v0", target=(1.0,))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    suite_index=st.integers(0, len(SUITES) - 1),
    actions=hnp.arrays(np.float64, (40, 8), elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
)
def test_nan_or_huge_actions_never_give_a_non_finite_observation(suite_index, actions):
    s = SUITES[suite_index]
    env = gym.make(s.env_id)
    obs, _ = env.reset(seed=0)
    for action in actions[:, : s.family.action_dim]:
        obs, reward, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert env.observation_space.contains(obs)


@pytest.mark.parametrize("s", NAV, ids=ids)
def test_rgb_array_frame_shows_goal_and_agent(s):
    env = gym.make(s.env_id, meta_episode=False, render_mode="rgb_array")
    env.reset(seed=0, options={"task": [0.4, 0.0]})
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    unwrapped = env.unwrapped

    def pixel(point):
        centre, half = unwrapped.view_centre, unwrapped.view_half_width
        col = int((point[0] - centre[0] + half) / (2 * half) * 256)
        row = int((centre[1] + half - point[1]) / (2 * half) * 256)
        return tuple(frame[row, col])

    goal = unwrapped.physics.goal(unwrapped.task[None])[0]
    assert pixel(goal + np.array([unwrapped.physics.goal_radius * 0.5, 0.0])) == (120, 200, 120)
    assert pixel((0.0, 0.0)) == (40, 80, 220)
    assert pixel((unwrapped.view_centre[0] - 0.95 * unwrapped.view_half_width, unwrapped.view_centre[1])) == (
        255,
        255,
        255,
    )


def test_async_vector_env_runs_the_meta_episode():
    envs = gym.make_vec("ShiftBench/PointNav-OOS-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (2, 6)
        for _ in range(120):
            obs, _, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert truncated.all() and not terminated.any()
    finally:
        envs.close()


@settings(max_examples=80, deadline=None)
@given(
    suite_index=st.integers(0, len(NAV) - 1),
    name=st.sampled_from(["step_size", "goal_radius", "arena_half_width", "k"]),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True), st.integers(-3, 5), st.booleans(), st.text(max_size=3)
    ),
)
def test_fuzz_env_constructor_keywords(suite_index, name, value):
    """Any value either builds a working env or raises a ValueError that names the keyword."""
    try:
        env = gym.make(NAV[suite_index].env_id, **{name: value})
    except ValueError as e:
        assert name in str(e)
        return
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    assert np.all(np.isfinite(obs))
