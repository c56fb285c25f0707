"""rliable aggregation on tiny stores whose answers are worked out by hand."""

import numpy as np
import pytest
from rliable import metrics

from leaderboard.aggregate import aggregate, aggregate_overall, probability_of_improvement


def row(frame, **where):
    mask = np.ones(len(frame), dtype=bool)
    for key, value in where.items():
        mask &= frame[key] == value
    (index,) = np.flatnonzero(mask)
    return frame.iloc[index]


def test_mean_iqm_and_their_intervals_by_hand(rec):
    # 2 seeds x 4 tasks. Pooled: six 0s, a 10 and a 100. Mean 110/8; IQM trims two from each end: 0.
    store = [rec("a", 0, [0, 0, 0, 0]), rec("a", 1, [0, 0, 10, 100])]
    out = row(aggregate(store, reps=4000), method="a")
    assert out["mean"] == pytest.approx(13.75) and out["iqm"] == 0.0
    assert out["n_seeds"] == 2 and out["seeds"] == "0,1" and out["success"] == pytest.approx(2 / 8)
    # Seeds are resampled within each task: the resampled mean is 0 (both draws of tasks 2 and 3 are seed 0)
    # with probability 1/16 > 2.5%, and 27.5 (both seed 1) with 1/16, so the 95% interval is [0, 27.5].
    assert (out["mean_low"], out["mean_high"]) == (0.0, pytest.approx(27.5))


def test_one_seed_has_a_zero_width_interval(rec):
    out = row(aggregate([rec("a", 3, [1, 2, 3, 4])], reps=50), method="a")
    assert out["mean"] == out["mean_low"] == out["mean_high"] == 2.5
    assert out["iqm"] == pytest.approx(2.5) and out["n_seeds"] == 1


def test_probability_of_improvement_by_hand_and_against_rliable(rec):
    # task 0: 1 > 0 (1); task 1: a tie (1/2) -> 3/4
    assert probability_of_improvement(np.array([[1.0, 2.0]]), np.array([[0.0, 2.0]])) == 0.75
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, (3, 7)).astype(float), rng.integers(0, 4, (2, 7)).astype(float)  # many ties
    assert probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))

    store = [rec("rl2-sac", 0, [0, 1]), rec("rl2-sac", 1, [0, 1]), rec("b", 0, [1, 1])]
    frame = aggregate(store, reps=200)
    b = row(frame, method="b")
    assert b["p_improve"] == pytest.approx(0.75)  # task 0: always better; task 1: always tied
    assert b["p_improve_low"] == b["p_improve_high"] == pytest.approx(0.75)  # the baseline's seeds agree
    assert np.isnan(row(frame, method="rl2-sac")["p_improve"])  # no improvement over itself


def test_results_are_reproducible_and_independent_of_the_rest_of_the_store(rec):
    rng = np.random.default_rng(1)
    store = [rec("a", s, rng.uniform(0, 60, 20)) for s in range(3)]
    first, again = aggregate(store, reps=300, seed=7), aggregate(store, reps=300, seed=7)
    assert first.equals(again)
    bigger = aggregate([*store, rec("z", 0, rng.uniform(0, 60, 20))], reps=300, seed=7)
    assert row(bigger, method="a").equals(row(first, method="a"))
    np.random.seed(5)  # noqa: NPY002 (the global generator is what is checked)
    expected = np.random.rand()  # noqa: NPY002
    np.random.seed(5)  # noqa: NPY002 (the global generator is what is checked)
    aggregate(store, reps=10)  # rliable draws from the global generator: its state is put back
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
    assert a["suites"] == "PointNav-OOS,WindNav-OOS" and a["n_seeds"] == 1
    assert a["mean"] == pytest.approx(0.625)  # (0.5 + 1 + 1 + 0) / 4
    assert a["iqm"] == pytest.approx(0.75)  # trim one of four from each end: (0.5 + 1) / 2


def test_bad_input_is_refused(rec):
    with pytest.raises(ValueError, match="different numbers of held-out tasks"):
        aggregate([rec("a", 0, [1, 2]), rec("a", 1, [1, 2, 3])], reps=10)
    with pytest.raises(ValueError, match="reps must be a positive integer"):
        aggregate([rec("a", 0, [1])], reps=0)
    with pytest.raises(ValueError, match="confidence must lie in"):
        aggregate([rec("a", 0, [1])], confidence=95)
