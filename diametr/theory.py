"""The closed forms of appendix K: optimal goal visitation (Lemma K.1), the eps-robust policy (Lemma K.2) and the
excess regret of a mismatched robustness level (Proposition 4.1, eqs. 5-6 / 38).

The setting (appendix K): goals ``S = {0, ..., n_states - 1}``, the training goals ``S0 = {0, ..., n_train - 1}``
and ``S1 = S \\ S0``. A meta-policy is summarised by the distribution ``pi(g)`` of goals it visits; its regret on
the task of goal ``g`` is ``1 / pi(g)``. ``p_train`` is uniform on ``S0`` with mass ``beta`` spread uniformly on
``S1``; a test distribution ``q`` is an eps-perturbation when ``D_TV(p_train, q) <= eps``.

    python -m diametr.theory --n-states 100 --n-train 20     # the excess-regret table of docs/theory.md
"""

from __future__ import annotations

import argparse
import math
import numbers

import numpy as np

__all__ = [
    "effective_epsilon",
    "excess_regret",
    "excess_regret_table",
    "optimal_visitation",
    "regret",
    "robust_policy",
    "worst_case_distribution",
]


def _check_sizes(n_states: int, n_train: int) -> tuple[int, int]:
    for name, value in (("n_states", n_states), ("n_train", n_train)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if not n_train < n_states:
        raise ValueError(f"n_train must be < n_states (S1 = S \\ S0 must not be empty), got {n_train} >= {n_states}")
    return int(n_states), int(n_train)


def _check_unit(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


def _check_distribution(name: str, p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 1 or p.size == 0 or np.any(~np.isfinite(p)) or np.any(p < 0) or not math.isclose(p.sum(), 1.0):
        raise ValueError(f"{name} must be a 1-D array of non-negative probabilities summing to 1, got {p!r}")
    return p


def optimal_visitation(q: np.ndarray) -> np.ndarray:
    """Lemma K.1 (eq. 16): the visitation ``pi*_q(g) = sqrt(q(g)) / sum_g' sqrt(q(g'))`` minimising ``E_q[1/pi]``.

    Args:
        q: task (goal) distribution, shape ``(n_states,)``.

    Returns:
        ``pi*_q``, shape ``(n_states,)``.
    """
    root = np.sqrt(_check_distribution("q", q))
    return root / root.sum()


def regret(pi: np.ndarray, q: np.ndarray) -> float:
    """``Regret(pi, q) = E_{g ~ q}[1 / pi(g)]`` (eq. 17); ``inf`` when ``q`` puts mass on a goal ``pi`` never visits.

    Args:
        pi: visitation distribution, shape ``(n_states,)``.
        q: task distribution, shape ``(n_states,)``.
    """
    pi, q = _check_distribution("pi", pi), _check_distribution("q", q)
    if pi.shape != q.shape:
        raise ValueError(f"pi and q must have the same shape, got {pi.shape} and {q.shape}")
    support = q > 0
    if np.any(pi[support] == 0):
        return math.inf
    return float(np.sum(q[support] / pi[support]))


def effective_epsilon(n_states: int, n_train: int, epsilon: float, beta: float = 0.0) -> float:
    """``eps_bar = min(eps + beta, 1 - |S0| / |S|)`` (Proposition 4.1): the most mass an eps-perturbation can put
    on ``S1``, capped where the worst case becomes the uniform distribution."""
    n_states, n_train = _check_sizes(n_states, n_train)
    epsilon, beta = _check_unit("epsilon", epsilon), _check_unit("beta", beta)
    cap = 1.0 - n_train / n_states
    if beta > cap:
        raise ValueError(f"beta must be <= 1 - n_train / n_states = {cap:g} (p_train's mass on S1), got {beta}")
    return min(epsilon + beta, cap)


def _two_level(n_states: int, n_train: int, mass_s1: float, root: bool) -> np.ndarray:
    """Mass ``1 - mass_s1`` uniform on ``S0`` and ``mass_s1`` uniform on ``S1`` (square roots when ``root``)."""
    n_s1 = n_states - n_train
    levels = np.array([(1.0 - mass_s1) / n_train, mass_s1 / n_s1])
    if root:
        levels = np.sqrt(levels)
    return np.repeat(levels, [n_train, n_s1])


def worst_case_distribution(n_states: int, n_train: int, epsilon: float, beta: float = 0.0) -> np.ndarray:
    """``q^eps = (1 - eps_bar) Uniform(S0) + eps_bar Uniform(S1)``: the eps-perturbation the robust policy of
    Lemma K.2 is optimal for (eqs. 21-22), shape ``(n_states,)``."""
    eps_bar = effective_epsilon(n_states, n_train, epsilon, beta)
    return _two_level(n_states, n_train, eps_bar, root=False)


def robust_policy(n_states: int, n_train: int, epsilon: float, beta: float = 0.0) -> np.ndarray:
    """Lemma K.2: the eps-robust visitation ``pi^eps(g)`` proportional to ``sqrt((1 - eps_bar) / |S0|)`` on ``S0``
    and ``sqrt(eps_bar / (|S| - |S0|))`` on ``S1`` (eq. 22), shape ``(n_states,)``.

    It minimises the worst-case regret ``max_{q: TV(p_train, q) <= eps} E_q[1/pi]`` over all visitations.
    """
    pi = _two_level(n_states, n_train, effective_epsilon(n_states, n_train, epsilon, beta), root=True)
    return pi / pi.sum()


def excess_regret(n_states: int, n_train: int, epsilon1: float, epsilon2: float, beta: float = 0.0) -> float:
    """Proposition 4.1: ``Regret(pi^eps2, q^eps1) - Regret(pi^eps1, q^eps1)``, the excess regret of an
    eps2-robust policy under the eps1-perturbation ``q^eps1``.

    In the interior (``0 < eps_bar_i < 1``) this is eq. 38,
    ``(c + 1/c - 2) sqrt(eps_bar1 (1 - eps_bar1) |S0| |S1|)`` with ``c = sqrt((1/eps_bar2 - 1) / (1/eps_bar1 - 1))``.
    Computed as eq. 34 minus eq. 31, which also holds at the edges (``eps_bar2 = 0 < eps_bar1`` gives ``inf``).

    Note: the appendix's eq. 31 prints the cross term as ``2 sqrt(eps_bar1 (1 - eps_bar1)) |S0| |S1|``; expanding
    eq. 30 gives ``2 sqrt(eps_bar1 (1 - eps_bar1) |S0| |S1|)``: the square root covers ``|S0| |S1|`` too, as in
    eq. 6. The form here is the corrected one (checked against the direct difference of regrets in the tests).
    """
    e1 = effective_epsilon(n_states, n_train, epsilon1, beta)
    e2 = effective_epsilon(n_states, n_train, epsilon2, beta)
    if e1 == e2:
        return 0.0  # the same policy (eq. 38 with c = 1), without rounding noise
    s0s1 = n_train * (n_states - n_train)

    def weighted_ratio(weight: float, num: float, den: float) -> float:
        # weight * sqrt(|S0||S1| num / den), with 0 * anything = 0 and x / 0 = inf.
        if weight == 0.0:
            return 0.0
        return math.inf if den == 0.0 else weight * math.sqrt(s0s1 * num / den)

    cross_2 = weighted_ratio(e1, 1.0 - e2, e2) + weighted_ratio(1.0 - e1, e2, 1.0 - e2)  # eq. 34
    cross_1 = 2.0 * math.sqrt(e1 * (1.0 - e1) * s0s1)  # eq. 31, corrected
    return cross_2 - cross_1


def excess_regret_table(
    n_states: int, n_train: int, epsilons: list[float], beta: float = 0.0
) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a table of :func:`excess_regret`, rows eps1 (the shift), columns eps2 (the policy)."""
    header = ["eps1 \\ eps2", *(f"{e:g}" for e in epsilons)]
    rows = [
        [f"{e1:g}", *(f"{excess_regret(n_states, n_train, e1, e2, beta):.3g}" for e2 in epsilons)] for e1 in epsilons
    ]
    return header, rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Markdown table of Proposition 4.1's excess regret")
    parser.add_argument("--n-states", type=int, default=100)
    parser.add_argument("--n-train", type=int, default=20)
    parser.add_argument("--beta", type=float, default=0.0)
    parser.add_argument("--epsilons", type=str, default="0,0.05,0.1,0.2,0.4,0.8")
    args = parser.parse_args(argv)
    header, rows = excess_regret_table(
        args.n_states, args.n_train, [float(e) for e in args.epsilons.split(",")], args.beta
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
