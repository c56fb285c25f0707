"""Test-time selection of a family member (appendix C, G, J): a bandit over the meta-policies ``pi^eps_i``.

Each pull runs one meta-episode of the chosen member on a task of the shifted split and returns its score (eq. 14).
Selectors: :class:`ThompsonSampling` (the paper's, DiAMetR (Adapt)), :class:`CEMSelector` (Algorithm 4), and the
fixed choices :class:`Mid` and :class:`Conservative`; :class:`UniformChoice` is the no-learning reference.
:func:`run_selection` spends the appendix's budget, 10 iterations x 25 meta-episodes (N = 250).
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import shiftbench
from baselines.agent import ADAPT_ITERATIONS, ADAPT_META_EPISODES, Agent, Assigned, run_meta_episodes, split_seed
from diametr import SELECTORS
from shiftbench.envs.base import positive_int

__all__ = [
    "SELECTOR_CLASSES",
    "CEMSelector",
    "Conservative",
    "Mid",
    "SelectionResult",
    "Selector",
    "ThompsonSampling",
    "UniformChoice",
    "fixed_arm",
    "make_selector",
    "meta_episode_pull",
    "run_selection",
    "select_member",
    "selection_regret",
]


class Selector(ABC):
    """A bandit over ``n_arms`` family members: ``choose() -> arm``, ``update(arm, score)``, ``best() -> arm``.

    ``choose`` may be called several times before the matching ``update`` calls (a batch of meta-episodes run
    in parallel). Scores are any finite real numbers: sparse counts (PointNav's 0..60) or dense negative returns.

    Args:
        n_arms: number of family members (>= 1).
        seed: seed of the selector's own generator.
    """

    def __init__(self, n_arms: int, seed: int | None = None) -> None:
        self.n_arms = positive_int("n_arms", n_arms)
        self.rng = np.random.default_rng(seed)
        self.counts = np.zeros(self.n_arms, dtype=np.int64)
        self.sums = np.zeros(self.n_arms)
        self.history: list[tuple[int, float]] = []

    def _check_arm(self, arm) -> int:
        if isinstance(arm, bool) or not isinstance(arm, numbers.Integral) or not 0 <= arm < self.n_arms:
            raise ValueError(f"arm must be an integer in [0, {self.n_arms - 1}], got {arm!r}")
        return int(arm)

    def update(self, arm: int, score: float) -> None:
        """Record the score of one meta-episode of ``arm``."""
        arm = self._check_arm(arm)
        if isinstance(score, bool) or not isinstance(score, numbers.Real) or not math.isfinite(score):
            raise ValueError(f"score must be a finite real number, got {score!r}")
        score = float(score)
        self.counts[arm] += 1
        self.sums[arm] += score
        self.history.append((arm, score))
        self._observe(arm, score)

    def _observe(self, arm: int, score: float) -> None:  # noqa: B027 - an optional hook
        """Hook for subclasses: called after every recorded score."""

    @property
    def means(self) -> np.ndarray:
        """Empirical mean score per arm (NaN for arms never pulled), shape ``(n_arms,)``."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.counts > 0, self.sums / np.maximum(self.counts, 1), np.nan)

    @abstractmethod
    def choose(self) -> int:
        """The arm for the next meta-episode."""

    @abstractmethod
    def best(self) -> int:
        """The arm the selector settles on now."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_arms={self.n_arms}, pulls={len(self.history)})"


class ThompsonSampling(Selector):
    """Thompson sampling with a Normal-Inverse-Gamma posterior on each arm's mean score (appendix C).

    The model: an arm's scores are i.i.d. with unknown mean ``mu_i`` and variance ``sigma_i^2``; the prior is
    ``sigma_i^2 ~ InvGamma(1, s^2)``, ``mu_i | sigma_i^2 ~ N(m, sigma_i^2 / kappa0)``, where ``m`` and ``s^2``
    are the mean and variance of all scores seen so far (an empirical-Bayes prior worth ``kappa0`` meta-episodes)
    and the posterior is the conjugate update. ``choose`` draws ``(sigma_i^2, mu_i)`` from each arm's posterior
    and plays the largest ``mu_i``.

    Why it fits meta-episode scores: the Gaussian-mean model needs no bound on the scores (a Beta-Bernoulli
    model needs them in [0, 1] and a known range); the unknown variance gives Student-t posteriors on the mean,
    whose heavy tails keep exploring while an arm has few pulls; the scores of a skewed law (mostly zero, a long
    tail) have a mean that is near-normal after the tens of pulls the budget gives each arm (central limit); and
    the prior's location and scale come from the scores, so choices do not change under an affine change of
    score units (PointNav's 0..60 counts and DenseAntNav's negative returns are treated alike).

    Until every arm has been pulled (or is pending), ``choose`` picks among the least-pulled arms at random, so
    a first batch is spread over the family. ``best`` is the arm of largest posterior mean.

    Args:
        n_arms: number of family members.
        seed: seed of the selector's generator.
        kappa0: prior strength in meta-episodes (> 0), default 1.
    """

    def __init__(self, n_arms: int, seed: int | None = None, kappa0: float = 1.0) -> None:
        super().__init__(n_arms, seed)
        if isinstance(kappa0, bool) or not isinstance(kappa0, numbers.Real) or not 0 < kappa0 < math.inf:
            raise ValueError(f"kappa0 must be a finite number > 0, got {kappa0!r}")
        self.kappa0 = float(kappa0)
        self.alpha0 = 1.0
        self._m2 = np.zeros(self.n_arms)  # per-arm sum of squared deviations (Welford)
        self._pending = np.zeros(self.n_arms, dtype=np.int64)

    def _observe(self, arm: int, score: float) -> None:
        n = self.counts[arm]
        previous_mean = (self.sums[arm] - score) / (n - 1) if n > 1 else score
        self._m2[arm] += (score - previous_mean) * (score - self.sums[arm] / n)
        self._pending[arm] = max(self._pending[arm] - 1, 0)

    def _prior(self) -> tuple[float, float]:
        scores = np.array([s for _, s in self.history])
        m = float(scores.mean())
        s2 = float(scores.var())
        if s2 <= 0.0:  # every score so far equal: a scale from the value itself
            s2 = (0.1 * m) ** 2 if m != 0.0 else 1.0
        return m, s2

    def posterior(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(mu_n, kappa_n, alpha_n, beta_n)`` of every arm's Normal-Inverse-Gamma posterior, each ``(n_arms,)``."""
        if not self.history:
            raise ValueError("posterior() needs at least one score: call update() first")
        m, s2 = self._prior()
        n = self.counts.astype(np.float64)
        mean = np.where(n > 0, self.sums / np.maximum(n, 1), m)
        kappa = self.kappa0 + n
        mu = (self.kappa0 * m + n * mean) / kappa
        alpha = self.alpha0 + n / 2
        beta = s2 + self._m2 / 2 + self.kappa0 * n * (mean - m) ** 2 / (2 * kappa)
        return mu, kappa, alpha, beta

    def choose(self) -> int:
        tried = self.counts + self._pending
        if not self.history or tried.min() == 0:
            least = np.flatnonzero(tried == tried.min())
            arm = int(self.rng.choice(least))
        else:
            mu, kappa, alpha, beta = self.posterior()
            variance = beta / self.rng.gamma(alpha)
            sample = mu + np.sqrt(variance / kappa) * self.rng.standard_normal(self.n_arms)
            arm = int(self.rng.choice(np.flatnonzero(sample == sample.max())))
        self._pending[arm] += 1
        return arm

    def best(self) -> int:
        if not self.history:
            raise ValueError("best() needs at least one score: call update() first")
        mu = np.where(self.counts > 0, self.posterior()[0], -np.inf)
        return int(np.flatnonzero(mu == mu.max())[0])


class CEMSelector(Selector):
    """Cross-entropy method over the family's epsilons (appendix J, Algorithm 4).

    The first ``batch`` meta-episodes pick members uniformly; after every ``batch`` scores, ``(mu_eps,
    sigma_eps)`` are refit to the epsilons of the top ``elite_fraction`` of that batch's meta-episodes; later
    choices sample ``eps ~ N(mu_eps, sigma_eps)`` and play the member whose epsilon is nearest.

    Args:
        n_arms: number of family members.
        seed: seed of the selector's generator.
        epsilons: each member's epsilon, increasing (default ``0, 1, ..., n_arms - 1``).
        batch: meta-episodes per CEM iteration (Algorithm 4: 25).
        elite_fraction: share of a batch refit on (Algorithm 4: 0.4, i.e. 10 of 25).
    """

    def __init__(
        self,
        n_arms: int,
        seed: int | None = None,
        epsilons: Sequence[float] | None = None,
        batch: int = ADAPT_META_EPISODES,
        elite_fraction: float = 0.4,
    ) -> None:
        super().__init__(n_arms, seed)
        eps = np.arange(self.n_arms, dtype=np.float64) if epsilons is None else np.asarray(epsilons, dtype=float)
        if eps.shape != (self.n_arms,) or not np.all(np.isfinite(eps)) or np.any(np.diff(eps) <= 0):
            raise ValueError(f"epsilons must be {self.n_arms} finite, strictly increasing numbers, got {epsilons!r}")
        self.epsilons = eps
        self.batch = positive_int("batch", batch)
        if not 0 < elite_fraction <= 1:
            raise ValueError(f"elite_fraction must be in (0, 1], got {elite_fraction!r}")
        self.n_elite = max(1, round(elite_fraction * self.batch))
        self.mu: float | None = None
        self.sigma: float | None = None
        self._batch_scores: list[tuple[int, float]] = []

    def _observe(self, arm: int, score: float) -> None:
        self._batch_scores.append((arm, score))
        if len(self._batch_scores) == self.batch:
            ranked = sorted(self._batch_scores, key=lambda pair: pair[1], reverse=True)[: self.n_elite]
            elite = self.epsilons[[a for a, _ in ranked]]
            self.mu, self.sigma = float(elite.mean()), float(elite.std())
            self._batch_scores = []

    def _nearest(self, eps: float) -> int:
        return int(np.argmin(np.abs(self.epsilons - eps)))

    def choose(self) -> int:
        if self.mu is None:
            return int(self.rng.integers(self.n_arms))
        return self._nearest(self.rng.normal(self.mu, self.sigma))

    def best(self) -> int:
        if self.mu is None:
            raise ValueError("best() needs a full CEM batch of scores first")
        return self._nearest(self.mu)


class UniformChoice(Selector):
    """Uniform random choice: the reference a selector must beat. ``best`` is the arm of best empirical mean."""

    def choose(self) -> int:
        return int(self.rng.integers(self.n_arms))

    def best(self) -> int:
        if not self.history:
            raise ValueError("best() needs at least one score: call update() first")
        return int(np.nanargmax(self.means))


class _Fixed(Selector):
    """A rule that always plays one member: the one :meth:`arm_of` names in a family of ``n_arms``."""

    arm: int

    def __init__(self, n_arms: int, seed: int | None = None) -> None:
        super().__init__(n_arms, seed)
        self.arm = self.arm_of(self.n_arms)

    @staticmethod
    def arm_of(n_arms: int) -> int:
        raise NotImplementedError

    def choose(self) -> int:
        return self.arm

    def best(self) -> int:
        return self.arm


class Mid(_Fixed):
    """DiAMetR (Mid): always the middle member of the family (``eps = 0.4`` of Table 3's OOS family)."""

    @staticmethod
    def arm_of(n_arms: int) -> int:
        return n_arms // 2


class Conservative(_Fixed):
    """DiAMetR (Conservative): always the most robust member (the largest epsilon)."""

    @staticmethod
    def arm_of(n_arms: int) -> int:
        return n_arms - 1


#: Selector classes by their name in :data:`diametr.SELECTORS`.
SELECTOR_CLASSES: dict[str, type[Selector]] = dict(
    zip(SELECTORS, (ThompsonSampling, CEMSelector, UniformChoice, Mid, Conservative), strict=True)
)


def fixed_arm(name: str, n_arms: int) -> int | None:
    """The member the fixed rule ``name`` always plays in a family of ``n_arms`` (``mid``: ``n_arms // 2``,
    ``conservative``: ``n_arms - 1``), or ``None`` for a selector that adapts."""
    if name not in SELECTORS:
        raise ValueError(f"selector must be one of {', '.join(SELECTORS)}, got {name!r}")
    rule = SELECTOR_CLASSES[name]
    return rule.arm_of(positive_int("n_arms", n_arms)) if issubclass(rule, _Fixed) else None


def make_selector(name: str, n_arms: int, seed: int | None = None, **kwargs) -> Selector:
    """The selector called ``name`` (one of :data:`SELECTORS`)."""
    if name not in SELECTORS:
        raise ValueError(f"selector must be one of {', '.join(SELECTORS)}, got {name!r}")
    return SELECTOR_CLASSES[name](n_arms, seed=seed, **kwargs)


def selection_regret(arms: np.ndarray, true_means: np.ndarray) -> float:
    """Eq. 15: ``N R* - sum_t R_{i_t}`` for pulled ``arms`` (shape ``(N,)``) and the arms' true mean scores."""
    true_means = np.asarray(true_means, dtype=np.float64)
    return float(len(arms) * true_means.max() - true_means[np.asarray(arms, dtype=np.int64)].sum())


@dataclass
class SelectionResult:
    """Everything a selection run did: every pull, the adaptation curve, the arm chosen, the regret.

    Attributes:
        arms: arm of each pull, ``(N,)``.
        scores: score of each pull (eq. 14), ``(N,)``.
        iteration_means: mean score of each iteration (the adaptation curve of Figs. 11-15), ``(iterations,)``.
        chosen: ``selector.best()`` after the last iteration.
        regret: eq. 15, when the arms' true means were given.
    """

    arms: np.ndarray
    scores: np.ndarray
    iteration_means: np.ndarray
    chosen: int
    regret: float | None = None
    selector: str = field(default="")

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "selector": self.selector,
            "arms": self.arms.tolist(),
            "scores": self.scores.tolist(),
            "iteration_means": self.iteration_means.tolist(),
            "chosen": self.chosen,
            "regret": self.regret,
        }


def run_selection(
    selector: Selector,
    pull: Callable[[np.ndarray], np.ndarray],
    iterations: int = ADAPT_ITERATIONS,
    batch: int = ADAPT_META_EPISODES,
    true_means: np.ndarray | None = None,
) -> SelectionResult:
    """Spend ``iterations x batch`` meta-episodes choosing among the family (appendix G: 10 x 25).

    Args:
        selector: the bandit.
        pull: runs one meta-episode per entry of ``arms`` (shape ``(batch,)``, in parallel) on tasks of the
            shifted split and returns their scores, shape ``(batch,)``.
        iterations: number of iterations.
        batch: meta-episodes per iteration.
        true_means: the arms' true mean scores, for the regret of eq. 15 (synthetic families).
    """
    iterations, batch = positive_int("iterations", iterations), positive_int("batch", batch)
    all_arms, all_scores, curve = [], [], []
    for _ in range(iterations):
        arms = np.array([selector.choose() for _ in range(batch)], dtype=np.int64)
        scores = np.asarray(pull(arms), dtype=np.float64)
        if scores.shape != (batch,):
            raise ValueError(f"pull(arms) must return one score per arm, shape ({batch},), got {scores.shape}")
        for arm, score in zip(arms, scores, strict=True):
            selector.update(int(arm), float(score))
        all_arms.append(arms)
        all_scores.append(scores)
        curve.append(float(scores.mean()))
    arms_pulled = np.concatenate(all_arms)
    return SelectionResult(
        arms=arms_pulled,
        scores=np.concatenate(all_scores),
        iteration_means=np.array(curve),
        chosen=selector.best(),
        regret=None if true_means is None else selection_regret(arms_pulled, true_means),
        selector=type(selector).__name__,
    )


def meta_episode_pull(
    agents: Sequence[Agent],
    suite: str,
    split: str,
    seed: int | None = None,
    batch: int = ADAPT_META_EPISODES,
) -> Callable[[np.ndarray], np.ndarray]:
    """A ``pull`` for :func:`run_selection`: one meta-episode per arm, all in parallel, on fresh tasks of ``split``.

    Tasks are drawn from the split's distribution with a generator of their own, never from its held-out tasks
    (those are for scoring only).

    Args:
        agents: the family's members, in epsilon order.
        suite: the suite (``"PointNav-OOS"``).
        split: the shifted split (``"test-3"``).
        seed: seeds the task draws and the envs.
        batch: meta-episodes per pull.
    """
    s = shiftbench.suite(suite)
    distribution = s.split(split)
    mode = "vector_entry_point" if s.family.physics_entry_point else "sync"
    envs = gym.make_vec(s.env_id, num_envs=positive_int("batch", batch), vectorization_mode=mode, split=split)
    rng = np.random.default_rng(None if seed is None else split_seed(seed, suite, split))
    heldout = {tuple(t) for t in s.heldout_tasks(split)}

    def pull(arms: np.ndarray) -> np.ndarray:
        tasks = distribution.sample(rng, len(arms))
        if heldout.intersection(map(tuple, tasks)):
            raise RuntimeError(f"a selection task of {split} coincides with a held-out task; use another seed")
        return run_meta_episodes(Assigned(agents, arms), envs, tasks, seed=int(rng.integers(2**31))).scores

    return pull


def select_member(
    agents: Sequence[Agent],
    suite: str,
    split: str,
    selector: str = "adapt",
    seed: int | None = None,
    iterations: int = ADAPT_ITERATIONS,
    batch: int = ADAPT_META_EPISODES,
    epsilons: Sequence[float] | None = None,
) -> SelectionResult:
    """Test-time selection of a family member on ``split``: the appendix's budget through the meta-episode runner.

    Args:
        agents: the family's members, in epsilon order.
        suite, split: where to select.
        selector: one of :data:`SELECTORS`.
        seed: seeds the selector, the tasks and the envs.
        iterations, batch: the budget (appendix G: 10 x 25).
        epsilons: the members' epsilons (used by CEM).
    """
    kwargs = {"epsilons": epsilons, "batch": batch} if selector == "cem" else {}
    bandit = make_selector(selector, len(agents), seed=seed, **kwargs)
    return run_selection(bandit, meta_episode_pull(agents, suite, split, seed, batch), iterations, batch)
