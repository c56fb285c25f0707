"""How often the leaderboard's 95% intervals cover the true mean, by number of seeds.

Synthetic stores shaped like ours: ``n_seeds`` runs x 100 held-out tasks, each run's scores shifted by its own
offset (a seed that is bad is bad on every task) plus per-task noise. The true mean is 0. For each seed count,
the share of trials whose interval covers 0, for the run bootstrap of :func:`leaderboard.aggregate.interval` and
for rliable's stratified bootstrap (seeds resampled separately per task), side by side, and each one's median
width.

    python benchmarks/interval_coverage.py [--trials 300] [--seeds 3 5 10] [--run-sd 1.0] [--task-sd 1.0]
"""

from __future__ import annotations

import argparse

import numpy as np
from rliable import library as rly

from leaderboard.aggregate import interval

N_TASKS = 100  # held-out tasks per split


def _mean(x: np.ndarray) -> np.ndarray:
    return np.array([x.mean()])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=300, help="synthetic stores per seed count")
    p.add_argument("--seeds", type=int, nargs="+", default=[3, 5, 10], help="seed counts to try")
    p.add_argument("--run-sd", type=float, default=1.0, help="spread of the per-run offset")
    p.add_argument("--task-sd", type=float, default=1.0, help="spread of the per-task noise")
    p.add_argument("--reps", type=int, default=1000, help="bootstrap replications per interval")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    print("| seeds | run bootstrap: coverage | width | stratified (rliable): coverage | width |")
    print("|---|---|---|---|---|")
    for n in args.seeds:
        covered, widths = np.zeros(2), [[], []]
        for trial in range(args.trials):
            scores = rng.normal(0, args.run_sd, (n, 1)) + rng.normal(0, args.task_sd, (n, N_TASKS))
            _, run = interval(scores, _mean, args.reps, trial, "coverage")
            np.random.seed(trial)  # noqa: NPY002 (rliable's stratified bootstrap draws from the global generator)
            _, stratified = rly.get_interval_estimates({"x": scores}, _mean, reps=args.reps)
            for i, (low, high) in enumerate((run[:, 0], stratified["x"][:, 0])):
                covered[i] += low <= 0 <= high
                widths[i].append(high - low)
        rate = covered / args.trials
        print(f"| {n} | {rate[0]:.2f} | {np.median(widths[0]):.2f} | {rate[1]:.2f} | {np.median(widths[1]):.2f} |")


if __name__ == "__main__":
    main()
