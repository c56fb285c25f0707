"""rliable aggregation on tiny stores whose answers are worked out by hand."""

import numpy as np
import pytest
from arch.bootstrap import IndependentSamplesBootstrap
from rliable import library as rly
from rliable import metrics

from leaderboard.aggregate import (
    _generator,
    aggregate,
    aggregate_improvement,
    aggregate_normalized,
    aggregate_overall,
    interval,
    probability_of_improvement,
    ratio_of_means,
)


def row(frame, **where):
    mask = np.ones(len(frame), dtype=bool)
    for key, value in where.items():
        mask &= frame[key] == value
    (index,) = np.flatnonzero(mask)
    return frame.iloc[index]


def test_mean_iqm_and_their_intervals_by_hand(rec):
    # 2 seeds x 4 tasks (repeated to 100). Pooled: six 0s, a 10 and a 50. Mean 60/8; IQM trims two from each
    # end: 0.
    store = [rec("a", 0, [0, 0, 0, 0]), rec("a", 1, [0, 0, 10, 50])]
    out = row(aggregate(store, reps=4000), method="a")
    assert out["mean"] == pytest.approx(7.5) and out["iqm"] == 0.0
    assert out["n_seeds"] == 2 and out["seeds"] == "0,1" and out["success"] == pytest.approx(2 / 8)
    # Whole runs are resampled: the resampled mean is 0 (seed 0 twice) with probability 1/4, 7.5 with 1/2 and
    # 15 (seed 1 twice) with 1/4, so the 95% interval is [0, 15].
    assert (out["mean_low"], out["mean_high"]) == (0.0, pytest.approx(15.0))


def test_one_seed_has_no_interval(rec):
    out = row(aggregate([rec("a", 3, [1, 2, 3, 4])], reps=50), method="a")
    assert out["mean"] == 2.5 and np.isnan(out["mean_low"]) and np.isnan(out["mean_high"])
    assert out["iqm"] == pytest.approx(2.5) and np.isnan(out["iqm_low"]) and out["n_seeds"] == 1


def test_a_seed_shifted_on_every_task_widens_the_interval_to_the_seed_spread(rec):
    # Seeds 0 and 1 score 10 on each of 100 tasks, seed 2 scores 30 on each: per-seed means 10, 10, 30. A resample
    # of 3 runs never holds seed 2 with probability (2/3)^3 > 2.5% (mean 10) and only seed 2 with 1/27 > 2.5%
    # (mean 30), so the 95% interval is [10, 30]: the spread of the seeds.
    rng = np.random.default_rng(0)
    noise = rng.uniform(-0.01, 0.01, (3, 100))  # distinct scores per task, as real records have
    store = [rec("a", s, base + noise[s]) for s, base in enumerate((10.0, 10.0, 30.0))]
    out = row(aggregate(store, reps=4000), method="a")
    assert out["mean_low"] == pytest.approx(10, abs=0.01) and out["mean_high"] == pytest.approx(30, abs=0.01)
    assert out["iqm_low"] <= 10.01 and out["iqm_high"] >= 29.99
    # Resampling the seeds separately for each task (rliable's stratified bootstrap) would average the bad seed
    # away: its interval is a small part of the spread.
    scores = np.stack([r["scores"] for r in store])
    _, stratified = rly.get_interval_estimates({"a": scores}, lambda x: np.array([x.mean()]), reps=2000)
    assert stratified["a"][1, 0] - stratified["a"][0, 0] < 5


def test_probability_of_improvement_by_hand_and_against_rliable(rec):
    # task 0: 1 > 0 (1); task 1: a tie (1/2) -> 3/4
    assert probability_of_improvement(np.array([[1.0, 2.0]]), np.array([[0.0, 2.0]])) == 0.75
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, (3, 7)).astype(float), rng.integers(0, 4, (2, 7)).astype(float)  # many ties
    assert probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))

    store = [rec("rl2-sac", 0, [0, 1]), rec("rl2-sac", 1, [0, 1]), rec("b", 0, [1, 1]), rec("b", 1, [1, 1])]
    frame = aggregate(store, reps=200)
    b = row(frame, method="b")
    assert b["p_improve"] == pytest.approx(0.75)  # task 0: always better; task 1: always tied
    assert b["p_improve_low"] == b["p_improve_high"] == pytest.approx(0.75)  # every seed of each method agrees
    assert np.isnan(row(frame, method="rl2-sac")["p_improve"])  # no improvement over itself


def test_ratio_over_the_baseline_resamples_both_methods_runs(rec):
    # RL2's seeds mean 10 and 20, b's 30 and 30: ratio 30 / 15 = 2; resampled, RL2's mean is 10, 15 or 20
    # (1/4, 1/2, 1/4), so the ratio's 95% interval is [30 / 20, 30 / 10] = [1.5, 3].
    store = [rec("rl2-sac", 0, [10, 10]), rec("rl2-sac", 1, [20, 20]), rec("b", 0, [30, 30]), rec("b", 1, [30, 30])]
    b = row(aggregate(store, reps=4000), method="b")
    assert b["ratio"] == pytest.approx(2.0) and (b["ratio_low"], b["ratio_high"]) == (1.5, 3.0)
    one = row(aggregate(store[:3], reps=50), method="b")  # one seed of b: the ratio, no interval
    assert one["ratio"] == pytest.approx(2.0) and np.isnan(one["ratio_low"])


def test_a_baseline_that_scores_nothing_in_some_resamples_leaves_the_ratio_unbounded_above(rec):
    # RL2's seeds mean 0, 0 and 3; b's 4, 5 and 6. Resampled, RL2's mean is 0 (seed 2 never drawn) with probability
    # (2/3)^3 = 0.30 > 2.5%: those ratios are unbounded, so the interval has no upper end, and its lower end is
    # still the ratio's low percentile (b at 4 over RL2 at 3: 4/3 is the smallest ratio a resample can give).
    store = [rec("rl2-sac", s, [m, m]) for s, m in enumerate((0.0, 0.0, 3.0))]
    store += [rec("b", s, [m, m]) for s, m in enumerate((4.0, 5.0, 6.0))]
    b = row(aggregate(store, reps=2000), method="b")
    assert b["ratio"] == pytest.approx(5.0) and b["ratio_high"] == np.inf
    assert 4 / 3 <= b["ratio_low"] < 5.0
    assert not np.isnan(b["p_improve_low"])  # the other statistic of the same bootstrap keeps its interval
    # A baseline at zero on every seed: the ratio itself is unbounded; where neither scores it is undefined.
    zero = [rec("rl2-sac", s, [0.0, 0.0]) for s in range(2)]
    b = row(aggregate([*zero, *(rec("b", s, [1.0, 2.0]) for s in range(2))], reps=200), method="b")
    assert b["ratio"] == b["ratio_low"] == b["ratio_high"] == np.inf
    c = row(aggregate([*zero, *(rec("c", s, [0.0, 0.0]) for s in range(2))], reps=200), method="c")
    assert np.isnan(c["ratio"]) and np.isnan(c["ratio_low"]) and np.isnan(c["ratio_high"])


def test_finite_intervals_are_archs_percentile_intervals():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 50, (4, 30)), rng.uniform(0, 50, (6, 30))

    def statistics(a, b):
        return np.array([probability_of_improvement(a, b), ratio_of_means(a, b), a.mean()])

    _, bounds = interval([x, y], statistics, 300, 0, "a", "b")
    arch = IndependentSamplesBootstrap(x, y, seed=_generator(0, "a", "b"))
    expected = arch.conf_int(lambda *z: statistics(*z), reps=300, method="percentile")
    np.testing.assert_array_equal(bounds, expected)


def test_results_are_reproducible_and_independent_of_the_rest_of_the_store(rec):
    rng = np.random.default_rng(1)
    store = [rec("a", s, rng.uniform(0, 60, 20)) for s in range(8)]
    first, again = aggregate(store, reps=300, seed=7), aggregate(store, reps=300, seed=7)
    assert first.equals(again)
    bigger = aggregate([*store, rec("z", 0, rng.uniform(0, 60, 20))], reps=300, seed=7)
    assert row(bigger, method="a").equals(row(first, method="a"))
    np.random.seed(5)  # noqa: NPY002 (the global generator is what is checked)
    expected = np.random.rand()  # noqa: NPY002
    np.random.seed(5)  # noqa: NPY002 (the global generator is what is checked)
    aggregate(store, reps=10)  # every bootstrap has its own generator: the global one is untouched
    assert np.random.rand() == expected  # noqa: NPY002
    other = aggregate(store, reps=300, seed=8)
    assert row(other, method="a")["mean_low"] != row(first, method="a")["mean_low"]


def test_rows_follow_the_suites_shift_order(rec):
    store = [rec("a", 0, [1.0], split=split) for split in ("test-4", "train", "test-0")]
    frame = aggregate(store, reps=20)
    assert frame["split"].tolist() == ["train", "test-0", "test-4"] and frame["split_index"].tolist() == [0, 1, 5]


def test_overall_normalises_by_the_oracle_and_keeps_methods_scored_on_every_suite(rec):
    store = [
        rec("oracle", 0, [10, 10]),
        rec("oracle", 0, [20, 20], suite="WindNav-OOS"),
        rec("a", 0, [5, 10]),  # 0.5, 1.0
        rec("a", 0, [20, 0], suite="WindNav-OOS"),  # 1.0, 0.0
        rec("a", 1, [0, 0]),  # seed 1 only on PointNav: not common, left out
        rec("b", 0, [10, 10]),  # PointNav only: left out of the overall table
    ]
    overall = aggregate_overall(store, reps=50)
    assert overall["method"].tolist() == ["a"]
    a = overall.iloc[0]
    assert a["suites"] == "PointNav-OOS-v0,WindNav-OOS-v1" and a["n_seeds"] == 1
    assert a["mean"] == pytest.approx(0.625)  # (0.5 + 1 + 1 + 0) / 4
    assert a["iqm"] == pytest.approx(0.75)  # trim one of four from each end: (0.5 + 1) / 2


def test_bad_input_is_refused(rec):
    with pytest.raises(ValueError, match="different numbers of held-out tasks"):
        short = {**rec("a", 1, [1, 2]), "scores": [1.0, 2.0, 3.0]}  # not a valid record: aggregate checks too
        aggregate([rec("a", 0, [1, 2]), short], reps=10)
    with pytest.raises(ValueError, match="reps must be a positive integer"):
        aggregate([rec("a", 0, [1])], reps=0)
    with pytest.raises(ValueError, match="confidence must lie in"):
        aggregate([rec("a", 0, [1])], confidence=95)


def test_normalized_summary_pools_every_split_with_an_oracle_by_hand(rec):
    store = [
        rec("oracle", 0, [10, 10]),
        rec("oracle", 0, [20, 20], split="test-0"),
        rec("oracle", 0, [20, 20], suite="WindNav-OOS"),
        rec("a", 0, [5, 10]),  # 0.5, 1.0
        rec("a", 0, [20, 0], split="test-0"),  # 1.0, 0.0
        rec("a", 0, [20, 20], suite="WindNav-OOS"),  # 1.0, 1.0
        rec("b", 0, [10, 10]),  # no test-0 record: in no scope that holds test-0
        rec("b", 0, [10, 10], suite="WindNav-OOS"),  # 0.5, 0.5
    ]
    summary = aggregate_normalized(store, reps=50)
    assert sorted(zip(summary["scope"], summary["method"], strict=True)) == [
        ("PointNav-OOS-v0", "a"),
        ("WindNav-OOS-v1", "a"),
        ("WindNav-OOS-v1", "b"),
        ("overall", "a"),
    ]
    a = row(summary, scope="PointNav-OOS-v0", method="a")
    assert a["n_tasks"] == 200 and a["mean"] == pytest.approx(0.625)  # (0.5 + 1 + 1 + 0) / 4
    assert a["iqm"] == pytest.approx(0.75) and np.isnan(a["iqm_low"])  # trim a quarter each end; one seed
    # overall: 300 tasks, 50 at 0, 50 at 0.5, 200 at 1; mean 225 / 300; the IQM drops 75 from each end, keeping
    # 25 at 0.5 and 125 at 1: 137.5 / 150
    a = row(summary, scope="overall", method="a")
    assert a["mean"] == pytest.approx(0.75) and a["iqm"] == pytest.approx(137.5 / 150)
    assert row(summary, scope="WindNav-OOS-v1", method="b")["iqm"] == pytest.approx(0.5)


def test_improvement_pools_the_splits_of_the_baseline_by_hand(rec):
    # train: task 0 b wins (1), task 1 a tie (1/2); test-0: task 0 b wins, task 1 a tie: 3/4, every seed alike
    store = [rec("rl2-sac", s, [0, 1]) for s in (0, 1)] + [rec("rl2-sac", s, [0, 0], split="test-0") for s in (0, 1)]
    store += [rec("b", s, [1, 1]) for s in (0, 1)] + [rec("b", s, [1, 0], split="test-0") for s in (0, 1)]
    store.append(rec("c", 0, [1, 1]))  # no test-0 record: left out
    gains = aggregate_improvement(store, reps=200)
    assert sorted(zip(gains["scope"], gains["method"], strict=True)) == [("PointNav-OOS-v0", "b"), ("overall", "b")]
    b = row(gains, scope="overall", method="b")
    assert b["p_improve"] == pytest.approx(0.75) and b["n_tasks"] == 200 and b["n_baseline_seeds"] == 2
    assert b["p_improve_low"] == b["p_improve_high"] == pytest.approx(0.75)
