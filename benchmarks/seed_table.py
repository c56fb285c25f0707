"""The per-seed table of a suite's results: what a results README publishes for a many-seed run.

    python benchmarks/seed_table.py reproduce/results --suite PointNav-OOS [--baseline rl2-sac] [--reps 2000]

For every method and split: the mean score over seeds with its 95% bootstrap interval over runs (whole runs
resampled, :func:`leaderboard.aggregate.aggregate`), the number of seeds and each seed's mean over the split's
held-out tasks; then, per method against ``--baseline``, the ratio of mean scores and the probability of
improvement, each with its run-bootstrap interval. Markdown, ready for a results README.
"""

from __future__ import annotations

import argparse
import pathlib
from collections import defaultdict

import shiftbench
from leaderboard.aggregate import aggregate
from leaderboard.store import read_store
from leaderboard.tables import REFERENCES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=pathlib.Path)
    parser.add_argument("--suite", required=True)
    parser.add_argument("--baseline", default="rl2-sac")
    parser.add_argument("--reps", type=int, default=2000)
    args = parser.parse_args()
    suite = shiftbench.suite(args.suite)
    records = [r for r in read_store(args.results) if r["suite"] == suite.versioned_name]
    frame = aggregate(records, reps=args.reps, baseline=args.baseline).set_index(["method", "split"])
    per_seed = defaultdict(dict)
    for r in records:
        per_seed[(r["method"], r["split"])][r["seed"]] = r["summary"]["score_mean"]
    methods = sorted({m for m, _ in frame.index}, key=lambda m: (m in REFERENCES, m))
    splits = list(suite.split_names)
    print(f"### {suite.versioned_name}: mean score over seeds [95% run-bootstrap interval] (seeds)\n")
    print("| method | " + " | ".join(splits) + " |\n|---|" + "---|" * len(splits))
    for m in methods:
        cells = []
        for s in splits:
            if (m, s) not in frame.index:
                cells.append("")
                continue
            row = frame.loc[(m, s)]
            interval = "" if row.n_seeds < 2 else f" [{row.mean_low:.1f}, {row.mean_high:.1f}]"
            cells.append(f"{row['mean']:.1f}{interval} ({row.n_seeds})")
        print(f"| {m} | " + " | ".join(cells) + " |")
    print("\n### Each seed's mean score (seed: score)\n")
    print("| method | split | per seed |\n|---|---|---|")
    for m in methods:
        for s in splits:
            if (m, s) in per_seed:
                values = ", ".join(f"{seed}: {v:.1f}" for seed, v in sorted(per_seed[(m, s)].items()))
                print(f"| {m} | {s} | {values} |")
    print(f"\n### Against {args.baseline}: ratio of mean scores; P(improvement) [95% run-bootstrap intervals]\n")
    print("| method | " + " | ".join(splits) + " |\n|---|" + "---|" * len(splits))
    for m in methods:
        if m == args.baseline or m in REFERENCES:
            continue
        cells = []
        for s in splits:
            row = frame.loc[(m, s)] if (m, s) in frame.index else None
            if row is None or row.ratio != row.ratio:  # no baseline record on this split
                cells.append("")
                continue
            cells.append(
                f"{row.ratio:.2f}x [{row.ratio_low:.2f}, {row.ratio_high:.2f}]; "
                f"P {row.p_improve:.2f} [{row.p_improve_low:.2f}, {row.p_improve_high:.2f}]"
            )
        print(f"| {m} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
