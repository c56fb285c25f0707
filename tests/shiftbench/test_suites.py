"""The suites/splits registry against Table 2 of the appendix, and the tasks each split really draws."""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import shiftbench
from shiftbench import Exponential, Uniform

# Table 2, transcribed independently of the registry: suite -> (train, tests, theta_max).
NAV = ["U(0, 0.5)", "U(0.5, 0.55)", "U(0.55, 0.6)", "U(0.6, 0.65)", "U(0.65, 0.7)"]
WIND = ["U(0, 0.05)", "U(0.05, 0.06)", "U(0.06, 0.07)", "U(0.07, 0.08)", "U(0.08, 0.09)"]
PUSH = ["U(0, 0.5)", "U(0.5, 0.6)", "U(0.6, 0.7)", "U(0.7, 0.8)", "U(0.8, 0.9)", "U(0.9, 1)"]
OBJ = ["U(0, 0.1)", "U(0.1, 0.12)", "U(0.12, 0.14)", "U(0.14, 0.16)", "U(0.16, 0.18)", "U(0.18, 0.2)"]
TABLE_2 = {
    "PointNav-OOS": ("U(0, 0.5)", NAV, 2 * math.pi),
    "PointNav-IS": ("Exp(5)", NAV, 2 * math.pi),
    "WheeledNav-OOS": ("U(0, 0.5)", NAV, 2 * math.pi),
    "WheeledNav-IS": ("Exp(5)", NAV, 2 * math.pi),
    "AntNav-OOS": ("U(0, 0.5)", NAV, 2 * math.pi),
    "AntNav-IS": ("Exp(5)", NAV, 2 * math.pi),
    "DenseAntNav-IS": ("Exp(5)", NAV, 2 * math.pi),
    "WindNav-OOS": ("U(0, 0.05)", WIND, 2 * math.pi),
    "WindNav-IS": ("Exp(40)", WIND, 2 * math.pi),
    "ObjectLoc-OOS": ("U(0, 0.1)", OBJ, 2 * math.pi),
    "ObjectLoc-IS": ("Exp(20)", OBJ[:5], 2 * math.pi),
    "BlockPush-OOS": ("U(0, 0.5)", PUSH, math.pi / 2),
    "BlockPush-IS": ("Exp(4)", PUSH, math.pi / 2),
}
SPLITS = [(s, name) for s in shiftbench.suites() for name in s.split_names]
ENV_SPLITS = [(s, name) for s, name in SPLITS if s.has_env]


def split_id(param):
    return param.name if isinstance(param, shiftbench.Suite) else str(param)


def scipy_law(text):
    """The scipy distribution of a Table 2 law written as ``U(lo, hi)`` or ``Exp(rate)``."""
    kind, args = text.split("(")
    values = [float(v) for v in args.rstrip(")").split(",")]
    if kind == "U":
        return stats.uniform(values[0], values[1] - values[0])
    return stats.expon(scale=1.0 / values[0])


def test_registry_is_table_2():
    assert [s.name for s in shiftbench.suites()] == list(TABLE_2)
    for s in shiftbench.suites():
        train, tests, theta_max = TABLE_2[s.name]
        assert str(s.train.magnitude) == train
        assert [str(t.magnitude) for t in s.tests] == tests
        assert all(d.theta_max == pytest.approx(theta_max) for d in (s.train, *s.tests))
        assert s.env_id == f"ShiftBench/{s.name}-v{1 if s.family.name in ('WindNav', 'ObjectLoc', 'BlockPush') else 0}"
        assert not s.superseded


def test_windnav_and_the_fetch_suites_have_two_versions_and_names_resolve_to_the_current_one():
    from shiftbench.suites import stored_suite

    every = shiftbench.suites(all_versions=True)
    assert len(every) == len(shiftbench.suites()) + 6
    families = ("WindNav", "ObjectLoc", "BlockPush")
    for family, name in [(f, f"{f}-{support}") for f in families for support in ("OOS", "IS")]:
        v0, v1 = (s for s in every if s.name == name)
        assert (v0.version, v1.version) == (0, 1) and v0.superseded and not v1.superseded
        assert shiftbench.suite(name) is v1 is shiftbench.suite(f"{name}-v1") is shiftbench.suite(v1.env_id)
        assert shiftbench.suite(f"{name}-v0") is v0 is shiftbench.suite(v0.env_id)
        assert stored_suite(name) is v0  # a stored name without a version was written before versions existed
        assert stored_suite(f"{name}-v1") is v1
        assert v1.versioned_name == f"{name}-v1" and v1.changes and not v0.changes
        assert v0.family.entry_point.endswith(f":{family}Env") and v1.family.entry_point.endswith(f":{family}V1Env")
        assert all(
            (a.magnitude, a.theta_max) == (b.magnitude, b.theta_max) for a, b in zip(v0.tests, v1.tests, strict=True)
        )
        assert np.array_equal(v0.heldout_tasks("test-4"), v1.heldout_tasks("test-4"))  # Table 2 and its tasks kept
        assert shiftbench.FAMILIES[family] is shiftbench.suite(name).family
    for bad in ("WindNav-OOS-v2", "WindNav-OOS-v01", "WindNav-OOS-v", "ShiftBench/WindNav-OOS"):
        with pytest.raises(ValueError, match="WindNav-OOS"):
            shiftbench.suite(bad)


def test_families_are_table_1():
    table_1 = {  # obs, action, H, frame skip, k
        "PointNav": (2, 2, 60, 1, 2),
        "WindNav": (2, 2, 25, 1, 1),
        "WheeledNav": (12, 2, 60, 10, 2),
        "AntNav": (29, 8, 200, 5, 2),
        "DenseAntNav": (29, 8, 200, 5, 2),
        "ObjectLoc": (17, 6, 50, 10, 2),
        "BlockPush": (10, 4, 60, 10, 2),
    }
    got = {f.name: (f.obs_dim, f.action_dim, f.horizon, f.frame_skip, f.k) for f in shiftbench.FAMILIES.values()}
    assert got == table_1


def test_suite_lookup_by_name_or_id_and_bad_names():
    assert shiftbench.suite("ShiftBench/PointNav-IS-v0") is shiftbench.suite("PointNav-IS")
    with pytest.raises(ValueError, match=r"suite must be one of PointNav-OOS \(versions 0\), PointNav-IS"):
        shiftbench.suite("PointNav")
    s = shiftbench.suite("PointNav-OOS")
    assert s.split_names == ("train", "test-0", "test-1", "test-2", "test-3", "test-4")
    assert s.split("test-1").magnitude == Uniform(0.5, 0.55)
    assert shiftbench.suite("WindNav-IS").train.magnitude == Exponential(40)
    with pytest.raises(ValueError, match="split must be one of train, test-0, .*test-4 for PointNav-OOS, got 'test-5'"):
        s.split("test-5")


@pytest.mark.parametrize(("s", "split"), SPLITS, ids=split_id)
def test_heldout_tasks_are_fixed_seeded_and_follow_the_split(s, split):
    tasks = s.heldout_tasks(split)
    assert tasks.shape == (100, 2)
    np.testing.assert_array_equal(tasks, s.heldout_tasks(split))
    assert s.split(split).contains(tasks).all()
    r = np.hypot(tasks[:, 0], tasks[:, 1])
    assert stats.kstest(r, scipy_law(str(s.split(split).magnitude)).cdf).pvalue > 0.001


def test_heldout_tasks_differ_between_splits_and_suites_and_are_stable():
    a = shiftbench.suite("PointNav-OOS")
    assert not np.array_equal(a.heldout_tasks("train"), a.heldout_tasks("test-0"))
    assert not np.array_equal(a.heldout_tasks("train"), shiftbench.suite("WheeledNav-OOS").heldout_tasks("train"))
    # Regression guard: the published held-out tasks must not move between releases.
    np.testing.assert_allclose(a.heldout_tasks("test-4")[0], GOLDEN_POINTNAV_OOS_TEST4_FIRST, rtol=1e-12)


GOLDEN_POINTNAV_OOS_TEST4_FIRST = [-0.16570713308253485, -0.6456291525408242]


@pytest.mark.parametrize("s", shiftbench.suites(), ids=split_id)
def test_empirical_train_tasks_are_n_tr_draws_of_p_train(s):
    tasks = s.empirical_train_tasks()
    assert tasks.shape == (200, 2)
    np.testing.assert_array_equal(tasks, s.empirical_train_tasks())
    assert s.train.contains(tasks).all()
    r = np.hypot(tasks[:, 0], tasks[:, 1])
    assert stats.kstest(r, scipy_law(TABLE_2[s.name][0]).cdf).pvalue > 0.001


@pytest.mark.parametrize(("s", "split"), ENV_SPLITS, ids=split_id)
def test_env_resets_draw_tasks_that_follow_table_2(s, split):
    """Kolmogorov-Smirnov, at a fixed seed, of 400 tasks the env itself draws against the transcribed Table 2."""
    env = gym.make(s.env_id, split=split, meta_episode=False)
    env.reset(seed=123)
    tasks = np.array([env.reset()[1]["task"] for _ in range(400)])
    train, tests, theta_max = TABLE_2[s.name]
    law = train if split == "train" else tests[int(split.split("-")[1])]
    r = np.hypot(tasks[:, 0], tasks[:, 1])
    theta = np.mod(np.arctan2(tasks[:, 1], tasks[:, 0]), 2 * math.pi)
    assert stats.kstest(r, scipy_law(law).cdf).pvalue > 0.001
    assert stats.kstest(theta, stats.uniform(0, theta_max).cdf).pvalue > 0.001


def test_every_suite_version_has_its_pinned_fingerprint():
    """A change to a suite's laws, physics defaults or tasks fails here until its version is bumped on purpose."""
    from shiftbench.suites import PINNED_FINGERPRINTS

    every = shiftbench.suites(all_versions=True)
    for s in every:
        assert len(s.fingerprint) == 16 and int(s.fingerprint, 16) >= 0
        assert PINNED_FINGERPRINTS.get(s.env_id) == s.fingerprint, f"{s.env_id}: bump its version"
    assert len({s.fingerprint for s in every}) == len(every) == len(PINNED_FINGERPRINTS)


def test_the_fingerprint_changes_with_a_physics_default_a_law_or_the_version(monkeypatch):
    import dataclasses
    import sys
    import types

    from shiftbench.distributions import TaskDistribution, Uniform
    from shiftbench.envs.point_nav import PointNavEnv

    s = shiftbench.suite("PointNav-OOS")

    class WiderGoal(PointNavEnv):  # the same env, one physics default changed
        def __init__(self, task_distribution=None, render_mode=None, step_size=0.1, goal_radius=0.25, **kwargs):
            super().__init__(task_distribution, render_mode, step_size, goal_radius, **kwargs)

    module = types.ModuleType("wider_goal")
    module.WiderGoal = WiderGoal
    monkeypatch.setitem(sys.modules, "wider_goal", module)
    wider = dataclasses.replace(s, family=dataclasses.replace(s.family, entry_point="wider_goal:WiderGoal"))
    farther = dataclasses.replace(s, tests=(*s.tests[:-1], TaskDistribution(Uniform(0.65, 0.75), 2 * math.pi)))
    bumped = dataclasses.replace(s, version=1)
    prints = {x.fingerprint for x in (s, wider, farther, bumped)}
    assert len(prints) == 4
    assert bumped.env_id == "ShiftBench/PointNav-OOS-v1"
    assert shiftbench.suite("ShiftBench/PointNav-OOS-v0") is s
    with pytest.raises(ValueError, match="suite PointNav-OOS has versions v0"):
        shiftbench.suite("ShiftBench/PointNav-OOS-v1")  # no such version registered
