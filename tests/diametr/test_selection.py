"""Test-time selectors (appendix C, J) on synthetic families and on a family of scripted searchers."""

import numpy as np
import pytest

from baselines.scripted import ScriptedSearcher
from diametr.selection import (
    SELECTOR_CLASSES,
    CEMSelector,
    Conservative,
    Mid,
    ThompsonSampling,
    fixed_arm,
    make_selector,
    run_selection,
    select_member,
    selection_regret,
)

N_FAMILIES = 40


def synthetic_family(seed):
    """5 arms whose scores are Bernoulli successes times a random search cost U(0.5, 1.5); arm means are the
    success probabilities, evenly spaced over [0.15, 0.7] in a random order."""
    rng = np.random.default_rng(seed)
    means = rng.permutation(np.linspace(0.15, 0.7, 5))

    def pull(arms):
        return (rng.random(len(arms)) < means[arms]) * rng.uniform(0.5, 1.5, len(arms))

    return means, pull


def run_families(name):
    chosen_best, regrets = [], []
    for seed in range(N_FAMILIES):
        means, pull = synthetic_family(seed)
        result = run_selection(make_selector(name, 5, seed=seed), pull, true_means=means)
        chosen_best.append(result.chosen == int(np.argmax(means)))
        regrets.append(result.regret)
    return np.mean(chosen_best), np.mean(regrets)


def test_thompson_finds_the_best_arm_with_less_regret_than_cem_and_uniform():
    ts_hits, ts_regret = run_families("adapt")
    _, cem_regret = run_families("cem")
    _, uniform_regret = run_families("uniform")
    assert ts_hits >= 0.85
    assert ts_regret < cem_regret
    assert ts_regret < uniform_regret


def test_selection_records_every_pull_the_curve_the_choice_and_eq_15():
    means, pull = synthetic_family(0)
    result = run_selection(ThompsonSampling(5, seed=0), pull, true_means=means)
    assert result.arms.shape == result.scores.shape == (250,)
    np.testing.assert_allclose(result.iteration_means, result.scores.reshape(10, 25).mean(axis=1))
    assert result.regret == pytest.approx(250 * means.max() - means[result.arms].sum())
    assert result.regret == selection_regret(result.arms, means)
    assert result.to_dict()["chosen"] == result.chosen
    # the first batch is spread evenly over the family, then the pulls concentrate on the best arm
    assert np.bincount(result.arms[:25], minlength=5).tolist() == [5] * 5
    assert np.argmax(np.bincount(result.arms[-25:], minlength=5)) == np.argmax(means)


def test_thompson_is_invariant_to_the_units_of_the_scores():
    """Sparse counts and dense negative returns alike: an affine change of scores changes no choice."""
    means = np.array([10.0, 30.0, 25.0, 5.0])

    def pulls(transform):
        selector, arms = ThompsonSampling(4, seed=3), []
        noise = np.random.default_rng(7)
        for _ in range(120):
            arm = selector.choose()
            arms.append(arm)
            selector.update(arm, transform(means[arm] + 10 * noise.standard_normal()))
        return arms, selector.best()

    reference = pulls(lambda x: x)
    assert pulls(lambda x: -400.0 + 0.5 * x) == reference
    assert reference[1] == 1


def test_thompson_handles_dense_negative_returns():
    means = np.array([-320.0, -250.0, -290.0, -400.0])  # DenseAntNav-like: the best is least negative
    rng = np.random.default_rng(0)
    result = run_selection(
        ThompsonSampling(4, seed=0), lambda arms: means[arms] + 60 * rng.standard_normal(len(arms)), true_means=means
    )
    assert result.chosen == 1


def test_cem_follows_algorithm_4():
    cem = CEMSelector(5, seed=0, epsilons=[0.0, 0.1, 0.2, 0.3, 0.4])
    first = [cem.choose() for _ in range(25)]
    assert len(set(first)) > 1  # the first iteration samples members uniformly
    scores = {0: 1.0, 1: 2.0, 2: 5.0, 3: 4.0, 4: 0.0}
    for arm in first:
        cem.update(arm, scores[arm])
    elite = sorted(first, key=lambda a: scores[a], reverse=True)[:10]  # top 40% of 25
    eps = np.array([0.0, 0.1, 0.2, 0.3, 0.4])[elite]
    assert cem.mu == pytest.approx(eps.mean()) and cem.sigma == pytest.approx(eps.std())
    assert cem.best() == int(np.argmin(np.abs(cem.epsilons - eps.mean())))
    # on a deterministic family CEM settles on the best member
    for _ in range(5):
        for arm in [cem.choose() for _ in range(25)]:
            cem.update(arm, scores[arm])
    assert cem.best() == 2


def test_fixed_choices_and_registry():
    assert Mid(9).choose() == Mid(9).best() == 4  # eps = 0.4 of {0, 0.1, ..., 0.8}
    assert Conservative(9).choose() == 8
    assert set(SELECTOR_CLASSES) == {"adapt", "cem", "mid", "conservative", "uniform"}
    assert fixed_arm("mid", 9) == 4 and fixed_arm("conservative", 9) == 8 and fixed_arm("mid", 2) == 1
    assert fixed_arm("adapt", 9) is None and fixed_arm("cem", 9) is None and fixed_arm("uniform", 9) is None


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: ThompsonSampling(0), "n_arms must be an integer >= 1"),
        (lambda: CEMSelector(-1), "n_arms must be an integer >= 1"),
        (lambda: Mid(1.5), "n_arms must be an integer >= 1"),
        (lambda: ThompsonSampling(3).update(3, 1.0), r"arm must be an integer in \[0, 2\]"),
        (lambda: ThompsonSampling(3).update(-1, 1.0), "arm must be an integer in"),
        (lambda: ThompsonSampling(3).update(0, float("nan")), "score must be a finite real number"),
        (lambda: CEMSelector(3).update(0, float("inf")), "score must be a finite real number"),
        (lambda: make_selector("greedy", 3), "selector must be one of adapt, cem, uniform, mid, conservative"),
        (lambda: CEMSelector(3, epsilons=[0.2, 0.1, 0.3]), "epsilons must be 3 finite, strictly increasing"),
        (lambda: ThompsonSampling(3).best(), "best\\(\\) needs at least one score"),
        (lambda: run_selection(ThompsonSampling(2), lambda arms: np.zeros(3), batch=4), "one score per arm"),
    ],
)
def test_bad_input_raises_value_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_thompson_settles_on_larger_search_radii_as_the_shift_grows():
    """Fig. 19 in miniature: a family of scripted searchers of growing radius on PointNav-OOS; the member
    Thompson sampling chooses on each split grows with the shift level."""
    family = [ScriptedSearcher(radius) for radius in (0.3, 0.45, 0.6)]
    chosen = {
        split: select_member(family, "PointNav-OOS", split, seed=0).chosen for split in ("train", "test-1", "test-4")
    }
    assert chosen == {"train": 0, "test-1": 1, "test-4": 2}
