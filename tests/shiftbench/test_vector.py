"""The native vector env produces exactly what Gymnasium's SyncVectorEnv produces, in every autoreset mode."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import shiftbench

#: Every suite with a native vector env; of the MuJoCo families one suite each (their suites share the physics and
#: differ in the task laws alone, which the 2-D families' suites already cover, and each costs seconds).
NATIVE = [
    s
    for s in shiftbench.suites(all_versions=True)
    if s.family.physics_entry_point is not None
    and (s.family.name in ("PointNav", "WindNav") or s is next(t for t in shiftbench.suites() if t.family == s.family))
]
MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP]


def ids(param):
    return param.name if isinstance(param, shiftbench.Suite) else str(param)


def pair(s, num_envs, mode, **kwargs):
    native = gym.make_vec(
        s.env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    sync = gym.make_vec(
        s.env_id, num_envs=num_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )
    return native, sync


def assert_identical(a, b, where=""):
    """Equal values, shapes and dtypes, recursively through info dicts and object arrays."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_identical(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_identical(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert b.dtype == object and a.shape == b.shape, where
        for x, y in zip(a, b, strict=True):
            assert (x is None) == (y is None), where
            if x is not None:
                assert_identical(x, y, where)
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        np.testing.assert_array_equal(a, b, err_msg=where)


def random_actions(rng, steps, num_envs, action_dim=2):
    actions = rng.uniform(-1.5, 1.5, (steps, num_envs, action_dim))
    actions[rng.random((steps, num_envs)) < 0.02] = np.nan  # NaN entries are sanitised the same way
    return actions.astype(np.float32)


def short(s):
    """Keywords that keep a MuJoCo family's test short: one inner episode per meta-episode (the Ant's is 200
    steps), still crossing meta-episode ends; the 2-D families keep Table 1's k."""
    return {"k": 1} if s.family.k * s.family.horizon > 150 else {}


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.value)
@pytest.mark.parametrize("meta_episode", [True, False], ids=["meta", "plain"])
@pytest.mark.parametrize("s", NATIVE, ids=ids)
def test_native_equals_sync(s, meta_episode, mode):
    num_envs = 5
    kwargs = short(s) if meta_episode else {}
    native, sync = pair(s, num_envs, mode, split="test-3", meta_episode=meta_episode, **kwargs)
    assert native.single_observation_space == sync.single_observation_space
    assert native.single_action_space == sync.single_action_space
    assert_identical(native.reset(seed=11), sync.reset(seed=11), "reset")
    steps = int(2.5 * kwargs.get("k", s.family.k if meta_episode else 1) * s.family.horizon)
    for t, action in enumerate(random_actions(np.random.default_rng(0), steps, num_envs, s.family.action_dim)):
        assert_identical(native.step(action), sync.step(action), f"step {t}")
    # A second reset with a list of seeds and one task for all copies.
    options = {"task": np.array([0.2, -0.1])}
    assert_identical(
        native.reset(seed=list(range(num_envs)), options=options), sync.reset(seed=list(range(5)), options=options)
    )


@pytest.mark.parametrize("s", NATIVE, ids=ids)
def test_native_equals_sync_with_reset_mask_when_autoreset_is_disabled(s):
    kwargs = short(s)
    native, sync = pair(s, 4, AutoresetMode.DISABLED, **kwargs)
    assert_identical(native.reset(seed=3), sync.reset(seed=3))
    rng = np.random.default_rng(1)
    mask = np.array([True, False, True, False])
    steps = kwargs.get("k", s.family.k) * s.family.horizon + 7
    for t, action in enumerate(random_actions(rng, steps, 4, s.family.action_dim)):
        if t == 5:
            assert_identical(
                native.reset(options={"reset_mask": mask.copy()}), sync.reset(options={"reset_mask": mask.copy()})
            )
        out_native, out_sync = native.step(action), sync.step(action)
        assert_identical(out_native, out_sync, f"step {t}")
        done = out_native[2] | out_native[3]
        if done.any():
            assert_identical(
                native.reset(options={"reset_mask": done}), sync.reset(options={"reset_mask": done.copy()})
            )
    with pytest.raises(ValueError, match="reset_mask"):
        native.reset(options={"reset_mask": np.zeros(4, dtype=bool)})
    fresh = pair(s, 4, AutoresetMode.DISABLED, **kwargs)[0]
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        fresh.step(np.zeros((4, s.family.action_dim), dtype=np.float32))
    with pytest.raises(
        ValueError, match=r'options\["reset_mask"\] must be True for every copy not yet reset.*\[1, 3\]'
    ):
        fresh.reset(options={"reset_mask": mask.copy()})
    fresh.reset(seed=0)
    fresh.reset(options={"reset_mask": mask.copy()})  # once started, any copies may be reset


class AntFlipsEarly:
    """The Ant's physics and plain env, ``flipped`` as soon as the torso is 2 cm from the start: an early end every
    few steps, each followed by a fresh noisy start."""

    @staticmethod
    def classes():
        from shiftbench.envs.ant_nav import AntNavEnv, AntNavPhysics

        class Physics(AntNavPhysics):
            def terminated(self, state):
                return super().terminated(state) | (np.hypot(*self.qpos(state)[:, :2].T) > 0.02)

        class Env(AntNavEnv):
            physics_cls = Physics

        return Physics, Env


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.value)
@pytest.mark.parametrize("meta_episode", [True, False], ids=["meta", "plain"])
def test_early_ends_and_their_fresh_starts_equal_sync(meta_episode, mode):
    from shiftbench.meta_episode import MetaEpisode
    from shiftbench.vector import NavVectorEnv

    physics_cls, env_cls = AntFlipsEarly.classes()
    s, num_envs = shiftbench.suite("AntNav-OOS"), 3
    dist, horizon = s.split("train"), s.family.horizon

    def make():
        env = env_cls(dist)
        return MetaEpisode(env, k=2, horizon=horizon) if meta_episode else gym.wrappers.TimeLimit(env, horizon)

    sync = gym.vector.SyncVectorEnv([make] * num_envs, autoreset_mode=mode)
    native = NavVectorEnv(physics_cls(), num_envs, dist, 2, horizon, meta_episode, mode)
    assert_identical(native.reset(seed=4), sync.reset(seed=4), "reset")
    ends = 0
    for t, action in enumerate(random_actions(np.random.default_rng(2), 60, num_envs, 8)):
        out = native.step(action)
        assert_identical(out, sync.step(action), f"step {t}")
        ends += int(out[-1]["inner_episode"].sum()) if meta_episode else int(out[2].sum())  # within 60 < H steps
    assert ends > 0  # early ends happened, and matched


def test_one_task_per_copy_can_be_given():
    s = shiftbench.suite("PointNav-OOS")
    tasks = s.heldout_tasks("test-1")[:8]
    envs = gym.make_vec(s.env_id, num_envs=8, vectorization_mode="vector_entry_point")
    _, info = envs.reset(seed=0, options={"task": tasks})
    np.testing.assert_array_equal(info["task"], tasks)


def test_a_subclass_changes_what_copies_play_through_the_public_hooks():
    """``on_start`` may replace the tasks of the copies that just started; ``transition`` is each step's physics."""
    from shiftbench.vector import NavVectorEnv

    class Shifted(NavVectorEnv):
        def on_start(self, rows):
            self.started.append(list(rows))
            self.tasks[rows] = [0.25, 0.0]

        def transition(self, rows, state, action):
            next_state, reward, success = super().transition(rows, state, action)
            return next_state, reward + 1.0, success

    s = shiftbench.suite("PointNav-OOS")
    base = gym.make_vec(s.env_id, num_envs=3, vectorization_mode="vector_entry_point").unwrapped
    envs = Shifted(base.physics, 3, base.task_distribution, base.k, base.horizon)
    envs.started = []
    _, info = envs.reset(seed=0)
    assert envs.started == [[0, 1, 2]] and np.array_equal(info["task"], np.tile([0.25, 0.0], (3, 1)))
    plain = gym.make_vec(s.env_id, num_envs=3, vectorization_mode="vector_entry_point")
    plain.reset(seed=0, options={"task": np.tile([0.25, 0.0], (3, 1))})
    action = np.full((3, 2), 0.5, dtype=np.float32)
    obs, reward, *_ = envs.step(action)
    plain_obs, plain_reward, *_ = plain.step(action)
    assert np.array_equal(reward, plain_reward + 1.0) and np.array_equal(obs[:, :2], plain_obs[:, :2])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_envs": 0}, "num_envs must be an integer >= 1"),
        ({"autoreset_mode": "Sometimes"}, "autoreset_mode must be one of NextStep, SameStep, Disabled"),
        ({"split": "test-7"}, "split must be one of"),
        ({"k": 0}, "k must be an integer >= 1"),
        ({"render_mode": "rgb_array"}, "render_mode must be None for the native vector env"),
    ],
)
def test_bad_vector_arguments_raise_value_errors(kwargs, message):
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=message):
        gym.make_vec("ShiftBench/PointNav-OOS-v0", vectorization_mode="vector_entry_point", **kwargs)


def test_bad_actions_and_tasks_raise_value_errors():
    envs = gym.make_vec("ShiftBench/WindNav-OOS-v0", num_envs=3, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(3, 2\)"):
        envs.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r'options\["task"\] must be a finite array of shape \(2,\)'):
        envs.reset(options={"task": np.ones((2, 2))})
    with pytest.raises(ValueError, match="seed must be an int or a list of num_envs=3 seeds"):
        envs.reset(seed=[1, 2])


def test_disabled_mode_refuses_to_step_a_finished_env():
    envs = gym.make_vec(
        "ShiftBench/WindNav-OOS-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="Disabled"
    )
    envs.reset(seed=0)
    for _ in range(25):
        envs.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="autoreset_mode is DISABLED"):
        envs.step(np.zeros((2, 2)))
