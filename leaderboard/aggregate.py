"""Aggregation of a results store: mean and IQM over seeds, run-bootstrap intervals, P(improve), ratio over RL2.

For one (suite, split, method) the score matrix is ``(n_seeds, n_tasks)``: entry ``[i, j]`` is the eq. 14 score
of seed ``i`` on held-out task ``j`` (records keep scores in the order of ``Suite.heldout_tasks(split)``, so
column ``j`` is the same target for every seed and every method). The unit of replication is the run: one
training run (one seed) plays all of a split's held-out tasks, so a bad seed is bad on every task. Every interval
is a percentile bootstrap that resamples whole rows (runs, with replacement; arch's bootstrap, which rliable
builds on), the held-out tasks kept together inside each run; two methods' runs are resampled independently.
rliable's stratified bootstrap, which resamples runs separately for each task, is right when each task is a
separate training run (Atari games) and about ``sqrt(n_tasks)`` too narrow here. With one seed there is no
interval (NaN bounds; ``n_seeds`` says how many seeds stand behind each row).

- ``mean``: mean over seeds and tasks; ``iqm``: the 25%-trimmed mean of all ``n_seeds * n_tasks`` scores
  (rliable's ``aggregate_iqm``); ``success``: the mean success rate.
- ``p_improve``: rliable's probability of improvement of the method over a baseline (default RL2) on the same
  split: the mean over tasks of ``P(X > Y) + P(X = Y) / 2`` over pairs of seeds.
- ``ratio``: the method's mean score over the baseline's on the same split (``inf`` over a baseline scoring 0).
- :func:`aggregate_normalized`: a method's one-number summary per suite and overall, the IQM of its scores
  divided by the oracle's mean on each split and pooled over the splits; :func:`aggregate_improvement`: P(improve)
  over the baseline pooled the same way (scale-free, so not normalised).

Every bootstrap draws from its own generator seeded by ``seed`` and the group's name, so a result does not
depend on which other records are in the store, and the same call gives the same numbers.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd
from arch.bootstrap import IndependentSamplesBootstrap
from rliable import metrics

import shiftbench

__all__ = [
    "BASELINE",
    "OVERALL",
    "aggregate",
    "aggregate_improvement",
    "aggregate_normalized",
    "aggregate_overall",
    "grouped",
    "interval",
    "normalized_matrix",
    "normalized_runs",
    "performance_profile",
    "pooled_matrix",
    "probability_of_improvement",
    "ratio_of_means",
    "records_frame",
    "score_matrix",
]

#: The method every other is compared with (``p_improve``): RL2 is where DiAMetR's members start.
BASELINE = "rl2-sac"


def records_frame(records: Iterable[Mapping[str, Any]]) -> pd.DataFrame:
    """One row per record: suite, split, method, seed, score_mean, success_rate, n_tasks, budget, provenance."""
    rows = [
        {
            "suite": r["suite"],
            "split": r["split"],
            "method": r["method"],
            "seed": r["seed"],
            "score_mean": float(np.mean(r["scores"])),
            "success_rate": float(np.mean(r["successes"])),
            "n_tasks": len(r["scores"]),
            "budget": r["budget"],
            "code_version": r["code_version"],
            "created": r["created"],
        }
        for r in records
    ]
    columns = ["suite", "split", "method", "seed", "score_mean", "success_rate", "n_tasks", "budget"]
    return pd.DataFrame(rows, columns=[*columns, "code_version", "created"])


def grouped(records: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str, str], list[Mapping[str, Any]]]:
    """Records by (suite, split, method), each group sorted by seed."""
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["suite"], r["split"], r["method"]), []).append(r)
    return {key: sorted(group, key=lambda r: r["seed"]) for key, group in sorted(groups.items())}


def score_matrix(group: list[Mapping[str, Any]], field: str = "scores") -> np.ndarray:
    """The ``(n_seeds, n_tasks)`` matrix of one group's records (``field``: ``"scores"`` or ``"successes"``).

    Raises:
        ValueError: the records do not all hold the same number of held-out tasks, or one seed appears twice.
    """
    seeds = [r["seed"] for r in group]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{_where(group)}: seed appears twice: {seeds}")
    lengths = {len(r[field]) for r in group}
    if len(lengths) != 1:
        raise ValueError(
            f"{_where(group)}: records hold different numbers of held-out tasks {sorted(lengths)}; "
            "the seeds of one method must be scored on the same tasks"
        )
    return np.asarray([r[field] for r in group], dtype=np.float64)


def _where(group: list[Mapping[str, Any]]) -> str:
    r = group[0]
    return f"({r['suite']}, {r['split']}, {r['method']})"


def _generator(seed: int, *names: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32("/".join(names).encode())])


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement``, vectorised (same value; about 400x faster on 100 tasks).

    Args:
        x: ``(n_x, n_tasks)`` scores of method X; y: ``(n_y, n_tasks)`` of method Y.

    Returns:
        ``mean_j [P(X_j > Y_j) + P(X_j = Y_j) / 2]`` over pairs of runs (the Mann-Whitney U of task ``j`` over
        ``n_x * n_y``), averaged over tasks.
    """
    diff = x[:, None, :] - y[None, :, :]
    return float(((diff > 0) + 0.5 * (diff == 0)).mean())


def _estimates(mean: float, iqm: float, bounds: np.ndarray) -> dict[str, float]:
    """The row fields of :func:`_mean_iqm`'s point estimates and ``(2, 2)`` interval."""
    return {
        "mean": mean,
        "mean_low": bounds[0, 0],
        "mean_high": bounds[1, 0],
        "iqm": iqm,
        "iqm_low": bounds[0, 1],
        "iqm_high": bounds[1, 1],
    }


def _mean_iqm(scores: np.ndarray) -> np.ndarray:
    return np.array([metrics.aggregate_mean(scores), metrics.aggregate_iqm(scores)])


def performance_profile(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """rliable's performance profile: the fraction of ``(n_runs, n_tasks)`` scores above each of ``taus`` ``(m,)``."""
    flat = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    return 1.0 - np.searchsorted(flat, taus, side="right") / flat.size


def ratio_of_means(x: np.ndarray, y: np.ndarray) -> float:
    """``mean(x) / mean(y)`` of ``(n_x, n_tasks)`` and ``(n_y, n_tasks)`` scores: ``inf`` (unbounded, not unknown)
    over a baseline that scores nothing (``mean(y) <= 0``) under a method that scores; NaN where neither does."""
    mean, base = float(np.mean(x)), float(np.mean(y))
    return mean / base if base > 0 else float("inf") if mean > 0 else float("nan")


def _percentile_bounds(replicates: np.ndarray, confidence: float) -> np.ndarray:
    """``(2, m)`` percentile interval of ``(reps, m)`` bootstrap replicates (NumPy's, and so arch's, linear one).

    NaN replicates (a ratio of 0 / 0) are left out of their column; ``+inf`` ones (an unbounded ratio) are the
    largest, so a bound reaching them is ``+inf``, where NumPy's interpolation gives NaN (``inf - inf``)."""
    tail, bounds = 50 * (1 - confidence), np.full((2, replicates.shape[1]), np.nan)
    for j, column in enumerate(replicates.T):
        if (defined := column[~np.isnan(column)]).size:
            with np.errstate(invalid="ignore"):
                low_high = np.percentile(defined, [tail, 100 - tail])
            bounds[:, j] = np.where(np.isnan(low_high), np.inf, low_high)
    return bounds


def interval(
    samples: np.ndarray | list[np.ndarray],
    func,
    reps: int,
    seed: int,
    *names: str,
    confidence: float = 0.95,
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of ``func`` over runs: each sample's rows resampled whole, with replacement.

    Args:
        samples: one ``(n_runs, ...)`` array, or several (e.g. a method's and its baseline's scores), each
            resampled independently of the others; a row is one run (seed).
        func: ``func(*samples) -> (m,)``.
        reps, seed, names: bootstrap replications; the generator is seeded by ``seed`` and ``names``.
        confidence: coverage of the interval.

    Returns:
        point ``(m,)`` and interval ``(2, m)`` (low, high). The interval is NaN when a sample has a single run:
        one seed says nothing about seed-to-seed variation.
    """
    samples = [samples] if isinstance(samples, np.ndarray) else list(samples)
    point = np.atleast_1d(np.asarray(func(*samples), dtype=np.float64))
    if min(len(x) for x in samples) < 2:
        return point, np.full((2, point.size), np.nan)
    bootstrap = IndependentSamplesBootstrap(*samples, seed=_generator(seed, *names))
    replicates = bootstrap.apply(lambda *x: np.atleast_1d(func(*x)), reps=reps)
    return point, _percentile_bounds(np.asarray(replicates, dtype=np.float64).reshape(reps, -1), confidence)


def _against(scores, base, reps, seed, key, confidence) -> dict[str, float]:
    """P(improvement) of ``scores`` over ``base`` and the ratio of their means, with their run-bootstrap intervals
    (``key`` seeds them); nothing when the two score different numbers of tasks."""
    if base.shape[1] != scores.shape[1]:
        return {}

    def statistics(x, y):
        return np.array([probability_of_improvement(x, y), ratio_of_means(x, y)])

    point, b = interval([scores, base], statistics, reps, seed, *key, confidence=confidence)
    return {
        "p_improve": point[0],
        "p_improve_low": b[0, 0],
        "p_improve_high": b[1, 0],
        "ratio": point[1],
        "ratio_low": b[0, 1],
        "ratio_high": b[1, 1],
    }


def aggregate(
    records: Iterable[Mapping[str, Any]],
    reps: int = 2000,
    seed: int = 0,
    baseline: str = BASELINE,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Mean, IQM, P(improve over ``baseline``) and the ratio of means to it, per (suite, split, method).

    Args:
        records: validated records (e.g. :func:`leaderboard.store.read_store`).
        reps: bootstrap replications per interval.
        seed: seeds every bootstrap (see the module docstring).
        baseline: the method ``p_improve`` and ``ratio`` compare with; NaN where the split has no record of it.
        confidence: coverage of the intervals.

    Returns:
        One row per group: suite, split, split_index (position in the suite's shift order), method, n_seeds,
        seeds, mean, mean_low, mean_high, iqm, iqm_low, iqm_high, success, p_improve, p_improve_low,
        p_improve_high, ratio, ratio_low, ratio_high (intervals NaN with a single seed).
    """
    if not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    groups = grouped(records)
    rows = []
    for (suite, split, method), group in groups.items():
        scores = score_matrix(group)
        (mean, iqm), bounds = interval(scores, _mean_iqm, reps, seed, suite, split, method, confidence=confidence)
        row = {
            "suite": suite,
            "split": split,
            "split_index": shiftbench.suite(suite).split_names.index(split),
            "method": method,
            "n_seeds": len(group),
            "seeds": ",".join(str(r["seed"]) for r in group),
            **_estimates(mean, iqm, bounds),
            "success": float(score_matrix(group, "successes").mean()),
            **dict.fromkeys(
                ["p_improve", "p_improve_low", "p_improve_high", "ratio", "ratio_low", "ratio_high"], np.nan
            ),
        }
        base = groups.get((suite, split, baseline))
        if base is not None and method != baseline:
            row.update(_against(scores, score_matrix(base), reps, seed, (suite, split, method, baseline), confidence))
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return frame
    return frame.sort_values(["suite", "split_index", "method"], ignore_index=True)


def pooled_matrix(
    groups: Mapping[tuple[str, str, str], list[Mapping[str, Any]]],
    method: str,
    cells: Iterable[tuple[str, str]],
    reference: str | None = None,
) -> np.ndarray | None:
    """One method's scores on several (suite, split) cells side by side, a row per seed they all have.

    Args:
        groups: :func:`grouped` records.
        cells: ``(suite, split)`` pairs, in the order their tasks are concatenated.
        reference: when given, each cell's scores are divided by the ``reference``'s mean on that cell (1 = its
            level), so cells on different scales pool.

    Returns:
        The ``(n_common_seeds, total_tasks)`` matrix, or ``None`` when the method misses a cell or no seed is
        common to all of them.

    Raises:
        ValueError: the reference's mean on a cell is not positive.
    """
    cells = list(cells)
    if not cells or any((s, sp, method) not in groups for s, sp in cells):
        return None
    common = set.intersection(*({r["seed"] for r in groups[(s, sp, method)]} for s, sp in cells))
    if not common:
        return None
    blocks = []
    for s, sp in cells:
        scale = 1.0
        if reference is not None:
            scale = float(score_matrix(groups[(s, sp, reference)]).mean())
            if scale <= 0:
                raise ValueError(f"({s}, {sp}, {reference}) scores {scale} on average: cannot normalise by it")
        chosen = [r for r in groups[(s, sp, method)] if r["seed"] in common]
        blocks.append(score_matrix(chosen) / scale)
    return np.concatenate(blocks, axis=1)


def normalized_matrix(
    groups: Mapping[tuple[str, str, str], list[Mapping[str, Any]]],
    method: str,
    split: str,
    suites: list[str],
    reference: str = "oracle",
) -> np.ndarray | None:
    """One method's scores on ``split`` in ``suites`` as fractions of the ``reference``'s mean there.

    Returns:
        The ``(n_common_seeds, total_tasks)`` matrix (the seeds the method has in every one of ``suites``, the
        suites' tasks side by side), or ``None`` when the method misses a suite or no seed is common to all.
    """
    return pooled_matrix(groups, method, [(s, split) for s in suites], reference)


#: The scope of :func:`normalized_runs` that pools every suite.
OVERALL = "overall"


def _scopes(groups: Mapping[tuple[str, str, str], Any], anchor: str) -> dict[str, list[tuple[str, str]]]:
    """The (suite, split) cells that hold records of ``anchor``, per suite (splits in shift order) and, under
    :data:`OVERALL`, all of them; empty when ``anchor`` has no record."""
    cells = sorted(
        {(s, sp) for (s, sp, m) in groups if m == anchor},
        key=lambda c: (c[0], shiftbench.suite(c[0]).split_names.index(c[1])),
    )
    scopes = {suite: [c for c in cells if c[0] == suite] for suite in sorted({c[0] for c in cells})}
    if cells:
        scopes[OVERALL] = cells
    return scopes


def normalized_runs(
    records: Iterable[Mapping[str, Any]], reference: str = "oracle"
) -> dict[tuple[str, str], np.ndarray]:
    """Oracle-normalised score matrices per (scope, method): a scope is a suite or :data:`OVERALL`.

    A suite's cells are its splits that hold a ``reference`` record; the overall scope's cells are every suite's
    such splits. A method enters a scope only when it has a record on every one of the scope's cells (so every
    method of a scope pools the same tasks); the ``reference`` itself is left out (1 by construction).

    Returns:
        ``(scope, method) -> (n_common_seeds, total_tasks)`` (:func:`pooled_matrix` with the reference), suites
        in name order, then the overall scope.
    """
    groups = grouped(records)
    scopes = _scopes(groups, reference)
    methods = sorted({m for (_, _, m) in groups if m != reference})
    out = {}
    for scope, scope_cells in scopes.items():
        for method in methods:
            matrix = pooled_matrix(groups, method, scope_cells, reference)
            if matrix is not None:
                out[(scope, method)] = matrix
    return out


def aggregate_normalized(
    records: Iterable[Mapping[str, Any]],
    reps: int = 2000,
    seed: int = 0,
    reference: str = "oracle",
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Mean and IQM of oracle-normalised scores pooled over the splits, per suite and overall, per method.

    This is the one-number summary of a method (the tables' ``overall`` column and rank, the interval-estimate
    figure): the matrices of :func:`normalized_runs`, a row per seed, intervals by :func:`interval` (whole
    runs resampled).

    Returns:
        One row per (scope, method): scope (a suite or ``"overall"``), method, n_seeds, n_tasks, mean, mean_low,
        mean_high, iqm, iqm_low, iqm_high. Empty when no record of the ``reference`` exists.
    """
    columns = ["scope", "method", "n_seeds", "n_tasks", "mean", "mean_low", "mean_high", "iqm", "iqm_low", "iqm_high"]
    rows = []
    for (scope, method), matrix in normalized_runs(records, reference).items():
        (mean, iqm), b = interval(matrix, _mean_iqm, reps, seed, "normalized", scope, method, confidence=confidence)
        rows.append(
            {"scope": scope, "method": method, "n_seeds": matrix.shape[0], "n_tasks": matrix.shape[1]}
            | _estimates(mean, iqm, b)
        )
    return pd.DataFrame(rows, columns=columns)


def aggregate_improvement(
    records: Iterable[Mapping[str, Any]],
    reps: int = 2000,
    seed: int = 0,
    baseline: str = BASELINE,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """P(method > ``baseline``) pooled over the splits, per suite and overall (rliable's probability of improvement).

    A scope's cells are the (suite, split) pairs of the baseline's records (a suite's, or every suite's for the
    overall scope); a method enters a scope when it has a record on every one of them. Each method's scores pool
    over those cells with a row per seed (:func:`pooled_matrix`); the interval resamples both methods' runs
    independently.

    Returns:
        One row per (scope, method): scope (a suite or ``"overall"``), method, n_seeds, n_baseline_seeds,
        n_tasks, p_improve, p_improve_low, p_improve_high. Empty when the baseline has no record.
    """
    columns = ["scope", "method", "n_seeds", "n_baseline_seeds", "n_tasks", "p_improve", "p_improve_low"]
    columns.append("p_improve_high")
    groups = grouped(records)
    scopes = _scopes(groups, baseline)
    methods = sorted({m for (_, _, m) in groups if m != baseline})
    rows = []
    for scope, scope_cells in scopes.items():
        y = pooled_matrix(groups, baseline, scope_cells)
        for method in methods:
            x = pooled_matrix(groups, method, scope_cells)
            if x is None or y is None:
                continue
            point, b = interval(
                [x, y],
                probability_of_improvement,
                reps,
                seed,
                "improvement",
                scope,
                method,
                baseline,
                confidence=confidence,
            )
            rows.append(
                {
                    "scope": scope,
                    "method": method,
                    "n_seeds": x.shape[0],
                    "n_baseline_seeds": y.shape[0],
                    "n_tasks": x.shape[1],
                    "p_improve": point[0],
                    "p_improve_low": b[0, 0],
                    "p_improve_high": b[1, 0],
                }
            )
    return pd.DataFrame(rows, columns=columns)


def aggregate_overall(
    records: Iterable[Mapping[str, Any]],
    reps: int = 2000,
    seed: int = 0,
    reference: str = "oracle",
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Across suites, per (split, method): IQM and mean of oracle-normalised scores (:func:`normalized_matrix`).

    Scores of different suites are on different scales (PointNav ~60, WindNav ~22 per meta-episode); each
    suite's scores are divided by the ``reference``'s mean on the same split, so 1 is the ceiling. A split's
    row set covers the suites that have a ``reference`` record on it, and only the methods scored on every one
    of them (so all rows of a split average over the same suites); the reference itself is left out (it is 1
    by construction). A seed's row holds its runs on every suite, so the bootstrap resamples them jointly.

    Returns:
        One row per (split, method): split, split_index, method, n_seeds, suites, mean, mean_low, mean_high, iqm,
        iqm_low, iqm_high. Empty when no suite has a reference record.
    """
    groups = grouped(records)
    order = {}
    for suite, split, _ in groups:
        order.setdefault(split, shiftbench.suite(suite).split_names.index(split))
    rows = []
    for split in sorted(order, key=order.get):
        suites = sorted(s for (s, sp, m) in groups if sp == split and m == reference)
        for method in sorted({m for (_, sp, m) in groups if sp == split and m != reference}):
            matrix = normalized_matrix(groups, method, split, suites, reference)
            if matrix is None:
                continue
            (mean, iqm), b = interval(matrix, _mean_iqm, reps, seed, "overall", split, method, confidence=confidence)
            rows.append(
                {
                    "split": split,
                    "split_index": order[split],
                    "method": method,
                    "n_seeds": matrix.shape[0],
                    "suites": ",".join(suites),
                    **_estimates(mean, iqm, b),
                }
            )
    return pd.DataFrame(rows)
