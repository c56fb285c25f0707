"""Fuzzing every registered ID: ``make`` keywords, ``reset(seed, options)``, ``step(action)`` and the native vector
env's ``num_envs``, seeds, options and batched actions.

The property, for every input: either a ``ValueError``/``TypeError`` whose message names the argument, or a
result whose observation, reward and ``info["task"]`` are all finite (and the observation lies in its space).
``CASES`` counts the inputs each test tries (per test and ID), ``OUTCOMES`` how many of its calls were accepted or
refused; nothing is printed.
"""

import collections
import inspect
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import shiftbench
from shiftbench import Distribution, TaskDistribution, Uniform
from shiftbench.distributions import MAX_TASK_NORM
from shiftbench.meta_episode import MAX_K
from shiftbench.vector import MAX_NUM_ENVS

SUITES = [s for s in shiftbench.suites(all_versions=True) if s.has_env]
IDS = [s.env_id for s in SUITES]
NATIVE = [s.env_id for s in SUITES if s.family.physics_entry_point is not None]
BY_ID = {s.env_id: s for s in SUITES}
#: Inputs tried, by ``(test, env ID[, meta_episode])``.
CASES: collections.Counter = collections.Counter()
#: Calls accepted or refused, by ``(test, "accepted" | "refused")``.
OUTCOMES: collections.Counter = collections.Counter()

#: Ints beyond int64 and float64 (10**4000 stays below the 4300 digits Python prints, so a failure can be shown).
HUGE_INTS = st.sampled_from([10**15, 2**63, 2**64 + 1, 10**308, 10**400, -(10**400), 10**4000])
#: Anything a number-valued keyword might be given.
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-3, 10**7),
    HUGE_INTS,
    st.booleans(),
    st.text(max_size=3),
    st.none(),
    st.complex_numbers(max_magnitude=10),
    st.sampled_from([np.float64(np.nan), np.float32(0.3), np.int64(2), np.bool_(True), [0.1], "0.1"]),
)
#: Anything a task might be given: valid ones (some at the norm bound), and every kind of bad one.
TASKS = st.one_of(
    hnp.arrays(np.float64, 2, elements=st.floats(-1, 1)),
    hnp.arrays(np.float64, 2, elements=st.floats(allow_nan=True, allow_infinity=True)),
    st.lists(st.one_of(st.integers(), HUGE_INTS, st.floats()), max_size=3),
    st.sampled_from(
        [
            [MAX_TASK_NORM, 0.0],
            [0.0, -MAX_TASK_NORM],
            [MAX_TASK_NORM, MAX_TASK_NORM],
            [1e39, 0.0],
            [10**400, 0],
            [np.nan, 0.0],
            [np.inf, 0.0],
            "north",
            ["0.1", "0.2"],
            [1 + 1j, 0.0],
            [True, False],
            [None, None],
            None,
            [[0.1, 0.2]],
            [[0.1, 0.2], [0.3]],
            np.zeros((2, 2)),
            0.3,
            np.float32([0.1, 0.2]),
            np.int64([1, 0]),
        ]
    ),
)
SEEDS = st.one_of(
    st.none(),
    st.integers(0, 2**32),
    st.integers(-5, -1),
    HUGE_INTS,
    st.booleans(),
    st.floats(),
    st.text(max_size=2),
    st.sampled_from([np.int64(3), np.uint8(7), [1], (0,)]),
)
OPTIONS = st.one_of(
    st.none(),
    st.just({}),
    st.builds(lambda task: {"task": task}, TASKS),
    st.dictionaries(st.sampled_from(["task", "tasks", "reset_mask", 1]), TASKS, max_size=2),
    st.sampled_from(["task", [("task", [0.1, 0.2])], 3, ("task",)]),
)


# ------------------------------------------------------------------------------ distributions a user might write
class _Law(Distribution):
    """A user distribution: ``tasks(rng, n)`` is what ``sample`` returns."""

    def sample(self, rng, n):
        return self.tasks(rng, n)

    def log_prob(self, x):
        return np.zeros(np.shape(x)[:-1])

    def contains(self, x):
        return np.ones(np.shape(x)[:-1], dtype=bool)

    def __repr__(self):
        return type(self).__name__


class Scalar(_Law):
    def tasks(self, rng, n):
        return 0.1


class ScalarForOne(_Law):
    def tasks(self, rng, n):
        return 0.1 if n == 1 else np.full((n, 2), 0.1)


class WrongShape(_Law):
    def tasks(self, rng, n):
        return np.zeros((n, 3))


class Transposed(_Law):
    def tasks(self, rng, n):
        return np.zeros((2, n))


class NaNForMany(_Law):
    def tasks(self, rng, n):
        return np.full((n, 2), np.nan if n > 1 else 0.1)


class NaNForSomeSeeds(_Law):
    """Finite for the probe's generator (its first draw is 0.64), NaN for about half the seeds."""

    def tasks(self, rng, n):
        return np.full((n, 2), np.nan if rng.random() < 0.5 else 0.1)


class Huge(_Law):
    def tasks(self, rng, n):
        return np.full((n, 2), 1e39)


class HugeInt(_Law):
    def tasks(self, rng, n):
        return [[10**400, 0]] * n


class HugeForSomeSeeds(_Law):
    def tasks(self, rng, n):
        return np.full((n, 2), 1e39 if rng.random() < 0.5 else 0.1)


class Strings(_Law):
    def tasks(self, rng, n):
        return [["0.1", "0.2"]] * n


class Complex(_Law):
    def tasks(self, rng, n):
        return np.full((n, 2), 0.1 + 0.1j)


class Lists(_Law):
    """Valid: nested lists of floats."""

    def tasks(self, rng, n):
        return [[0.1, -0.2]] * n


class AtTheBound(_Law):
    """Valid: tasks of norm ``MAX_TASK_NORM``, far outside every arena."""

    def tasks(self, rng, n):
        return np.tile([MAX_TASK_NORM, 0.0], (n, 1))


#: Laws whose tasks are refused for some seeds and not others.
SEED_DEPENDENT = (NaNForSomeSeeds, HugeForSomeSeeds)
DISTRIBUTIONS = st.one_of(
    st.sampled_from(
        [
            Scalar(),
            ScalarForOne(),
            WrongShape(),
            Transposed(),
            NaNForMany(),
            NaNForSomeSeeds(),
            Huge(),
            HugeInt(),
            HugeForSomeSeeds(),
            Strings(),
            Complex(),
            Lists(),
            AtTheBound(),
            TaskDistribution(Uniform(0, 0.5)),
            TaskDistribution(Uniform(0, 1e39)),
            Uniform(0, 0.5),
            "U(0, 0.5)",
        ]
    ),
    st.none(),
)


# ------------------------------------------------------------------------------------------------------- helpers
def physics_names(env_id: str) -> list[str]:
    """The physics keywords of the ID's env class (its constructor's, less the task distribution and render mode)."""
    parameters = inspect.signature(load_env_creator(BY_ID[env_id].family.entry_point)).parameters
    return [name for name in parameters if name not in ("self", "task_distribution", "render_mode")]


def is_mujoco(env_id: str) -> bool:
    return BY_ID[env_id].family.name not in ("PointNav", "WindNav")


def examples(env_id: str, nav: int, mujoco: int) -> int:
    return mujoco if is_mujoco(env_id) else nav


def names_one_of(message: str, names) -> bool:
    """Whether ``message`` names one of ``names`` as a word (``k`` in "k must be", not in "task")."""
    return any(re.search(rf"(?<!\w){re.escape(name)}(?!\w)", message) for name in names)


def attempt(test: str, call, names):
    """``call()``'s result, or ``None`` when it raised a ValueError/TypeError that names one of ``names``; any
    other exception fails the test."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Gymnasium's passive checker warns about values we refuse anyway
            result = call()
    except (ValueError, TypeError) as e:
        assert names_one_of(str(e), names), f"the message names none of {names}: {e!r}"
        OUTCOMES[test, "refused"] += 1
        return None
    OUTCOMES[test, "accepted"] += 1
    return result


def assert_finite(space, obs, reward, info):
    assert np.all(np.isfinite(np.asarray(obs, dtype=np.float64))), obs
    assert space.contains(np.asarray(obs, dtype=np.float32)), obs
    assert np.all(np.isfinite(reward)), reward
    assert np.all(np.isfinite(info["task"])), info["task"]


def actions(shape: tuple[int, ...]):
    """Anything an action might be given for an action space of ``shape`` (batched or not)."""
    wrong = [(*shape[:-1], shape[-1] + 1), (*shape[:-1], shape[-1] - 1), (1, *shape), (*shape, 1), ()]
    return st.one_of(
        hnp.arrays(np.float64, shape, elements=st.floats(-1, 1)),
        hnp.arrays(np.float64, shape, elements=st.floats(allow_nan=True, allow_infinity=True)),
        hnp.arrays(np.float32, shape, elements=st.floats(width=32, allow_nan=True, allow_infinity=True)),
        hnp.arrays(np.int64, shape),
        hnp.arrays(np.complex128, shape, elements=st.complex_numbers(max_magnitude=2)),
        hnp.arrays(np.bool_, shape),
        hnp.arrays(np.float64, st.sampled_from(wrong)),
        st.builds(
            lambda values: np.array(values, dtype=object).reshape(shape).tolist(),
            st.lists(
                st.one_of(st.floats(), st.integers(), HUGE_INTS),
                min_size=int(np.prod(shape)),
                max_size=int(np.prod(shape)),
            ),
        ),
        st.sampled_from([None, np.full(shape, None).tolist(), "forward", np.full(shape, "1").tolist(), 1.0, []]),
    )


_ENVS: dict[tuple[str, bool], gym.Env] = {}


def env_of(env_id: str, meta_episode: bool) -> gym.Env:
    """One env per (ID, meta_episode), reused across examples and tests."""
    key = (env_id, meta_episode)
    if key not in _ENVS:
        _ENVS[key] = gym.make(env_id, meta_episode=meta_episode)
        _ENVS[key].reset(seed=0)
    return _ENVS[key]


def test_every_registered_shiftbench_id_is_fuzzed():
    assert sorted(IDS) == sorted(env_id for env_id in gym.registry if env_id.startswith("ShiftBench/"))


# ------------------------------------------------------------------------------------------------------ make(id)
def make_kwargs(env_id: str):
    s = BY_ID[env_id]
    physics = physics_names(env_id)
    values = {
        "k": st.one_of(st.integers(-3, 4), HUGE_INTS, st.sampled_from([MAX_K, MAX_K + 1]), NUMBERS),
        "split": st.one_of(st.sampled_from(s.split_names), st.text(max_size=6), NUMBERS, st.just(["train"])),
        "task_distribution": DISTRIBUTIONS,
        "meta_episode": st.one_of(st.booleans(), NUMBERS, st.sampled_from(["False", "True", np.bool_(False)])),
        "suite_name": st.one_of(st.sampled_from([x.name for x in shiftbench.suites()]), st.text(max_size=4), NUMBERS),
        "render_mode": st.sampled_from([None, "human", "rgb_array_list", 3, ["rgb_array"]]),
        "not_a_parameter": NUMBERS,
        **{name: st.one_of(NUMBERS, TASKS) if name == "target" else NUMBERS for name in physics},
    }
    return st.lists(st.sampled_from(sorted(values)), min_size=1, max_size=3, unique=True).flatmap(
        lambda names: st.fixed_dictionaries({name: values[name] for name in names})
    )


@pytest.mark.parametrize("env_id", IDS)
def test_fuzz_make_keywords(env_id):
    strategy = make_kwargs(env_id)

    @settings(
        max_examples=examples(env_id, nav=200, mujoco=30),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(kwargs=strategy, seed=st.integers(0, 20))
    def run(kwargs, seed):
        CASES["make", env_id] += 1
        env = attempt("make", lambda: gym.make(env_id, **kwargs), list(kwargs))
        if env is None:
            return
        try:
            # A distribution that misbehaves only for some seeds is caught at reset, by name.
            reset = attempt("make: reset", lambda: env.reset(seed=seed), ["task_distribution"])
            if reset is None:
                return
            obs, info = reset
            assert_finite(env.observation_space, obs, 0.0, info)
            for _ in range(2):
                obs, reward, *_, info = env.step(env.action_space.sample())
                assert_finite(env.observation_space, obs, reward, info)
        finally:
            env.close()

    run()


# ------------------------------------------------------------------------------------------- reset(seed, options)
@pytest.mark.parametrize("meta_episode", [True, False], ids=["meta", "plain"])
@pytest.mark.parametrize("env_id", IDS)
def test_fuzz_reset_seed_and_options(env_id, meta_episode):
    env = env_of(env_id, meta_episode)

    @settings(
        max_examples=examples(env_id, nav=100, mujoco=30),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(seed=SEEDS, options=OPTIONS)
    def run(seed, options):
        CASES["reset", env_id, meta_episode] += 1
        reset = attempt("reset", lambda: env.reset(seed=seed, options=options), ["seed", "options"])
        if reset is None:
            env.reset(seed=0)  # a refused reset leaves no half-reset env behind for the next example
            return
        obs, info = reset
        assert_finite(env.observation_space, obs, 0.0, info)
        obs, reward, *_, info = env.step(np.zeros(env.action_space.shape))
        assert_finite(env.observation_space, obs, reward, info)

    run()


# ------------------------------------------------------------------------------------------------- step(action)
@pytest.mark.parametrize("env_id", IDS)
def test_fuzz_step_actions(env_id):
    env = env_of(env_id, True)
    env.reset(seed=0)

    @settings(
        max_examples=examples(env_id, nav=150, mujoco=60),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(action=actions(env.action_space.shape))
    def run(action):
        CASES["step", env_id] += 1
        result = attempt("step", lambda: env.step(action), ["action"])
        if result is None:
            return
        obs, reward, terminated, truncated, info = result
        assert_finite(env.observation_space, obs, reward, info)
        if terminated or truncated:
            env.reset()

    run()


# ------------------------------------------------------------------------------------------- the native vector env
VECTOR_KWARGS = {
    "k": st.one_of(st.integers(-1, 3), HUGE_INTS, st.sampled_from([MAX_K, MAX_K + 1]), NUMBERS),
    "meta_episode": st.one_of(st.booleans(), st.sampled_from(["False", 0, 1, None])),
    "task_distribution": DISTRIBUTIONS,
    "autoreset_mode": st.sampled_from(["NextStep", "SameStep", "Disabled", "Sometimes", None, 3, ["NextStep"]]),
}
#: Numbers of copies: small accepted ones (a copy's reset is a Python loop) and refused ones around the bounds.
NUM_ENVS = st.one_of(
    st.integers(1, 6),
    st.integers(-2, 0),
    HUGE_INTS,
    st.sampled_from([MAX_NUM_ENVS + 1, 1.0, 2.5, "3", True, None, np.int64(3)]),
)


@pytest.mark.parametrize("env_id", NATIVE)
def test_fuzz_native_vector_env(env_id):
    @settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(data=st.data())
    def run(data):
        CASES["vector", env_id] += 1
        num_envs = data.draw(NUM_ENVS, label="num_envs")
        names = data.draw(st.lists(st.sampled_from(sorted(VECTOR_KWARGS)), max_size=2, unique=True), label="names")
        kwargs = {name: data.draw(VECTOR_KWARGS[name], label=name) for name in names}
        envs = attempt(
            "vector: make_vec",
            lambda: gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs),
            ["num_envs", *kwargs],
        )
        if envs is None:
            return
        n = envs.num_envs
        per_copy = st.one_of(
            hnp.arrays(np.float64, (n, 2), elements=st.floats(allow_nan=True, allow_infinity=True)),
            hnp.arrays(np.float64, (n, 2), elements=st.floats(-1, 1)),
            st.just(np.full((n, 2), MAX_TASK_NORM / 2)),
        )
        masks = st.one_of(hnp.arrays(np.bool_, n), hnp.arrays(np.bool_, n + 1), st.just([True] * n))
        options = st.one_of(
            st.none(),
            OPTIONS,
            st.builds(lambda task: {"task": task}, per_copy),
            st.builds(lambda mask, task: {"reset_mask": mask, "task": task}, masks, st.one_of(TASKS, per_copy)),
        )
        seeds = st.one_of(
            st.none(),
            st.integers(0, 2**32),
            st.lists(st.one_of(st.none(), st.integers(0, 100)), min_size=n, max_size=n),
            SEEDS,
            st.lists(SEEDS, min_size=n, max_size=n),
            st.lists(SEEDS),
        )
        if isinstance(kwargs.get("task_distribution"), SEED_DEPENDENT):
            # an unseeded copy draws from fresh entropy: whether its law refuses would differ when Hypothesis
            # replays the example, so these laws get seeds only
            seeds = st.one_of(st.integers(0, 2**32), st.lists(st.integers(0, 100), min_size=n, max_size=n))
        seed = data.draw(seeds, label="seed")
        reset = attempt(
            "vector: reset",
            lambda: envs.reset(seed=seed, options=data.draw(options, label="options")),
            ["seed", "options", "task_distribution"],
        )
        if reset is None:
            return
        obs, info = reset
        assert_finite(envs.observation_space, obs, 0.0, info)
        for _ in range(2):
            action = data.draw(actions(envs.action_space.shape), label="actions")
            step = attempt("vector: step", lambda action=action: envs.step(action), ["action"])
            if step is None:
                continue
            obs, reward, *_, info = step
            assert_finite(envs.observation_space, obs, reward, info)

    run()


# ---------------------------------------------------------------------------------- the fuzzer's findings, by name
POINT, WIND, DENSE = "ShiftBench/PointNav-OOS-v0", "ShiftBench/WindNav-OOS-v0", "ShiftBench/DenseAntNav-IS-v0"


def native(env_id, **kwargs):
    return gym.make_vec(env_id, vectorization_mode="vector_entry_point", **kwargs)


def stepped(env_id, action):
    env = gym.make(env_id)
    env.reset(seed=0)
    return env.step(action)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: gym.make(POINT, step_size=10**400), "step_size must be a finite number > 0 and at most 1e+06"),
        (lambda: gym.make(POINT, goal_radius=1e300), "goal_radius must be a finite number > 0 and at most 1e+06"),
        (lambda: gym.make(DENSE, reset_noise_scale=2), "reset_noise_scale must be a finite number >= 0 and at most 1"),
        (lambda: gym.make(POINT, k=10**15), f"k must be an integer >= 1 and at most {MAX_K}"),
        (lambda: native(POINT, num_envs=10**15), f"num_envs must be an integer >= 1 and at most {MAX_NUM_ENVS}"),
        (  # num_envs * k * 9 bytes of returns and successes over 1 GiB
            lambda: native(POINT, num_envs=2000, k=MAX_K),
            f"num_envs must be an integer >= 1 and at most {2**30 // (9 * MAX_K)} for k={MAX_K}",
        ),
        (lambda: gym.make(POINT).reset(options="task"), "options must be None or a dict"),
        (lambda: gym.make(POINT).reset(options={"tasks": [0.1, 0.2]}), "options may only hold the keys task"),
        (lambda: gym.make(POINT).reset(seed=-1), "seed must be None or an integer >= 0"),
        (lambda: gym.make(POINT, task_distribution=ScalarForOne()), "task_distribution (ScalarForOne) must return"),
        (lambda: gym.make(WIND, task_distribution=NaNForMany()), "task_distribution (NaNForMany) must return"),
        (
            lambda: gym.make(DENSE).reset(options={"task": [1e39, 0.0]}),
            'options["task"] must be a finite array of shape (2,) with norms at most 100000',
        ),
        (lambda: gym.make(POINT, suite_name="AntNav-OOS"), "suite_name is fixed by the ID ShiftBench/PointNav-OOS-v0"),
        (lambda: native(POINT, suite_name="WindNav-OOS"), "suite_name is fixed by the ID ShiftBench/PointNav-OOS-v0"),
        (lambda: gym.make(POINT, meta_episode="False"), "meta_episode must be a bool"),
        (lambda: native(POINT, meta_episode=0), "meta_episode must be a bool"),
        (lambda: gym.make(POINT, not_a_parameter=10**4000), "unknown keyword 'not_a_parameter'"),
        (lambda: stepped(POINT, np.array([1 + 1j, 0.0])), "action must be an array of shape"),
        (lambda: stepped(POINT, None), "action must be an array of shape"),
        (lambda: stepped(POINT, [None, None]), "action must be an array of shape"),
        (lambda: stepped(POINT, ["1", "0"]), "action must be an array of shape"),
        (lambda: stepped(DENSE, [10**400] * 8), "action must be an array of shape"),
    ],
)
def test_the_fuzzers_findings_are_refused_by_name(call, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        call()


@pytest.mark.parametrize("env_id", [POINT, WIND, DENSE])
def test_a_distribution_that_goes_bad_for_some_seeds_is_caught_at_every_reset(env_id):
    """The probe at ``make`` passes; each env checks every task it draws, naming the distribution."""
    envs = [gym.make(env_id, task_distribution=HugeForSomeSeeds(), meta_episode=meta) for meta in (True, False)]
    if env_id in NATIVE:
        envs.append(native(env_id, num_envs=3, task_distribution=HugeForSomeSeeds()))
    for env in envs:
        refusals = 0
        for seed in range(20):
            try:
                _, info = env.reset(seed=seed)
            except ValueError as e:
                assert "task_distribution (HugeForSomeSeeds) must return finite tasks" in str(e)
                refusals += 1
            else:
                assert np.all(np.abs(info["task"]) <= 0.1)
        assert 0 < refusals < 20


def test_valid_extremes_are_accepted_and_stay_finite():
    """The bounds themselves are accepted: a task at the norm bound, the longest step, the same suite_name."""
    env = gym.make(DENSE, suite_name="DenseAntNav-IS")
    env.reset(seed=0, options={"task": [MAX_TASK_NORM, 0.0]})
    obs, reward, *_ = env.step(np.ones(8))
    assert np.isfinite(obs).all() and -2e6 <= reward <= -0.9 * MAX_TASK_NORM
    assert env.observation_space.contains(obs)
    assert gym.make(env.spec).unwrapped.physics.dense  # the spec still makes the same suite's env
    env = gym.make(WIND, step_size=1e6, arena_half_width=1e6, meta_episode=np.bool_(False))
    env.reset(seed=0, options={"task": [0.6 * MAX_TASK_NORM, -0.7 * MAX_TASK_NORM]})
    obs, reward, *_ = env.step(np.ones(2))
    assert np.isfinite(obs).all() and env.observation_space.contains(obs)
