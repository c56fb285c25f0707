"""diametr.theory against brute force: numerical minimax over the TV ball and direct differences of regrets."""

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

from diametr.theory import (
    effective_epsilon,
    excess_regret,
    optimal_visitation,
    regret,
    robust_policy,
    worst_case_distribution,
)


def p_train(n_states, n_train, beta):
    return np.repeat([(1 - beta) / n_train, beta / (n_states - n_train)], [n_train, n_states - n_train])


def worst_q(pi, p, epsilon):
    """argmax_q E_q[1/pi] over {q in the simplex : TV(p, q) <= epsilon}, by linear programming.

    Goals that ``pi`` never visits get a finite stand-in cost; ``inverse_mean`` then reports ``inf`` if the
    adversary put mass there."""
    n = len(p)
    cost = np.concatenate([-1.0 / np.maximum(pi, 1e-3), np.zeros(n)])  # variables: q (n), d (n) >= |q - p|
    a_ub = np.block([[np.eye(n), -np.eye(n)], [-np.eye(n), -np.eye(n)], [np.zeros((1, n)), np.ones((1, n))]])
    b_ub = np.concatenate([p, -p, [2 * epsilon]])
    a_eq = np.concatenate([np.ones(n), np.zeros(n)])[None]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=[1.0], bounds=[(0, None)] * (2 * n), method="highs")
    assert res.status == 0
    return np.where(res.x[:n] > 1e-9, res.x[:n], 0.0)


def inverse_mean(q, pi):
    """E_q[1/pi] with 0 * (1/0) = 0."""
    visited = q > 0
    return math.inf if np.any(pi[visited] == 0) else float(np.sum(q[visited] / pi[visited]))


def numerical_minimax(p, epsilon, iterations=60):
    """min_pi max_{TV(p,q)<=eps} E_q[1/pi] by Kelley's cutting planes: the convex outer problem is solved against
    the worst distributions found so far, then the LP adds the worst distribution of the new pi."""
    n = len(p)
    cuts = [p.copy()]
    x = np.concatenate([np.full(n, 1.0 / n), [n * 10.0]])  # pi, t
    for _ in range(iterations):
        constraints = [{"type": "eq", "fun": lambda x: x[:n].sum() - 1.0}]
        constraints += [{"type": "ineq", "fun": lambda x, q=q: x[n] - np.sum(q / x[:n])} for q in cuts]
        res = minimize(
            lambda x: x[n],
            x,
            method="SLSQP",
            constraints=constraints,
            bounds=[(1e-6, 1.0)] * n + [(0, None)],
            options={"ftol": 1e-12, "maxiter": 500},
        )
        x = res.x
        q = worst_q(x[:n], p, epsilon)
        value = float(np.sum(q / x[:n]))
        if value <= x[n] * (1 + 1e-7):
            return value
        cuts.append(q)
    return value


CASES = [
    (n, n0, eps, beta)
    for n in (4, 6, 8)
    for n0 in (1, n // 2)
    for eps in (0.0, 0.1, 0.3)
    for beta in (0.0, 0.05)
    if beta <= 1 - n0 / n
]


@pytest.mark.parametrize(("n_states", "n_train", "epsilon", "beta"), CASES)
def test_robust_policy_is_the_minimax_over_the_tv_ball(n_states, n_train, epsilon, beta):
    p = p_train(n_states, n_train, beta)
    pi = robust_policy(n_states, n_train, epsilon, beta)
    assert pi.sum() == pytest.approx(1.0)
    robust_worst = inverse_mean(worst_q(pi, p, epsilon), pi)
    assert robust_worst == pytest.approx(numerical_minimax(p, epsilon), rel=1e-4)
    # ... and q^eps is a worst case for it, inside the ball
    q_eps = worst_case_distribution(n_states, n_train, epsilon, beta)
    assert 0.5 * np.abs(q_eps - p).sum() <= epsilon + 1e-12
    assert regret(pi, q_eps) == pytest.approx(robust_worst, rel=1e-9)


def test_optimal_visitation_beats_random_policies():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.dirichlet(np.ones(6))
        best = regret(optimal_visitation(q), q)
        assert best == pytest.approx(np.sqrt(q).sum() ** 2)  # (sum sqrt q)^2, eq. 20 at its minimum
        for pi in rng.dirichlet(np.ones(6), 50):
            assert regret(pi, q) >= best - 1e-9


@pytest.mark.parametrize(
    ("n_states", "n_train", "beta"), [(4, 1, 0.0), (6, 3, 0.0), (8, 2, 0.1), (100, 20, 0.0), (100, 20, 0.05)]
)
def test_excess_regret_is_the_direct_difference_and_eq_38(n_states, n_train, beta):
    for e1, e2 in itertools.product([0.0, 0.05, 0.1, 0.3, 0.6], repeat=2):
        q1 = worst_case_distribution(n_states, n_train, e1, beta)
        direct = regret(robust_policy(n_states, n_train, e2, beta), q1) - regret(
            robust_policy(n_states, n_train, e1, beta), q1
        )
        value = excess_regret(n_states, n_train, e1, e2, beta)
        if math.isinf(direct):
            assert math.isinf(value)
            continue
        assert value == pytest.approx(direct, rel=1e-9, abs=1e-9)
        assert value >= -1e-9  # the matched policy is optimal for q^eps1
        b1 = effective_epsilon(n_states, n_train, e1, beta)
        b2 = effective_epsilon(n_states, n_train, e2, beta)
        if 0 < b1 < 1 and 0 < b2 < 1:  # eq. 38 with the square root over |S0||S1| (eq. 6)
            c = math.sqrt((1 / b2 - 1) / (1 / b1 - 1))
            eq38 = (c + 1 / c - 2) * math.sqrt(b1 * (1 - b1) * n_train * (n_states - n_train))
            assert value == pytest.approx(eq38, rel=1e-9, abs=1e-9)


def test_a_train_only_policy_has_infinite_regret_under_shift():
    assert math.isinf(excess_regret(10, 3, 0.2, 0.0))
    assert excess_regret(10, 3, 0.0, 0.2) > 0


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: robust_policy(4, 4, 0.1), "n_train must be < n_states"),
        (lambda: robust_policy(0, 1, 0.1), "n_states must be an integer >= 1"),
        (lambda: robust_policy(4, 1, -0.1), r"epsilon must be a number in \[0, 1\]"),
        (lambda: robust_policy(4, 1, float("nan")), "epsilon must be a number in"),
        (lambda: robust_policy(4, 2, 0.1, beta=0.9), "beta must be <= 1 - n_train / n_states"),
        (lambda: excess_regret(4, 1, 0.1, 2.0), "epsilon must be a number in"),
        (lambda: regret(np.array([0.5, 0.5]), np.array([0.2, 0.2])), "q must be a 1-D array"),
        (lambda: optimal_visitation(np.array([1.5, -0.5])), "q must be a 1-D array"),
    ],
)
def test_bad_input_raises_value_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call()
