"""Summarise training runs (RL2, VariBAD, HyperX) and their result records.

    python benchmarks/rl2_report.py --runs runs/rl2-sac-PointNav-OOS-seed* --results results

For each method in ``--results``: score and success per split (mean and spread over seeds), the inner-episode
returns on the train split (does episode 2 exploit what episode 1 found? the last episode's gain over the first,
with its 95% bootstrap interval over seeds; then, over the held-out tasks of all seeds, the share paid in episode
1, the mean return of the last episode on those tasks against the first's, and on the others the last episode's
mean return and the share it pays: a method that returns to what it found keeps the first figure; one that plays
other paths in the last episode loses some of it and finds some of the rest), and, from each run's logs, the wall
time of training and the wall time at which the train-split evaluation first reached ``--threshold``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections import defaultdict

import numpy as np
import pandas as pd

from leaderboard.records import read_record


def run_times(run_dir: pathlib.Path, threshold: float) -> tuple[float, float | None, float]:
    """``(wall_s of training, wall_s when eval/score first >= threshold or None, last eval/score)``."""
    frames = [pd.read_csv(p) for p in sorted(run_dir.glob("logs/*/progress.csv"))]
    frame = pd.concat(frames, ignore_index=True)
    wall = float(frame["time/wall_s"].max())
    evals = frame.dropna(subset=["eval/score"])
    reached = evals[evals["eval/score"] >= threshold]
    first = float(reached["time/wall_s"].iloc[0]) if len(reached) else None
    return wall, first, float(evals["eval/score"].iloc[-1])


def found_then(inner_returns: np.ndarray) -> str:
    """What the last inner episode does after the first was paid or not, over ``(n_tasks, episodes)`` returns."""
    paid = inner_returns[:, 0] > 0
    text = f"paid in episode 1 on {paid.mean():.0%} of {len(paid)} tasks"
    if paid.any():
        text += (
            f"; there the last episode {inner_returns[paid, -1].mean():.1f} against {inner_returns[paid, 0].mean():.1f}"
        )
    if (~paid).any():
        rest = inner_returns[~paid, -1]
        text += f"; elsewhere the last episode {rest.mean():.1f}, paid on {(rest > 0).mean():.0%}"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="*", default=[], help="run directories to time")
    parser.add_argument("--results", required=True, help="results directory with the records")
    parser.add_argument("--threshold", type=float, default=40.0)
    args = parser.parse_args()

    by = defaultdict(list)
    for path in sorted(pathlib.Path(args.results).glob("*.json")):
        record = read_record(path)
        by[(record["suite"], record["method"], record["split"])].append(record)
    suites = sorted({k[0] for k in by})
    for suite in suites:
        methods = sorted({k[1] for k in by if k[0] == suite})
        splits = sorted({k[2] for k in by if k[0] == suite}, key=lambda s: (s != "train", s))
        print(f"\n### {suite}: score (eq. 14), mean +- std over seeds [success rate]; n = seeds\n")
        print("| method | " + " | ".join(splits) + " |")
        print("|---" * (len(splits) + 1) + "|")
        for method in methods:
            cells = []
            for split in splits:
                records = by.get((suite, method, split), [])
                if not records:
                    cells.append("")
                    continue
                scores = np.array([r["summary"]["score_mean"] for r in records])
                success = np.mean([r["summary"]["success_rate"] for r in records])
                cells.append(f"{scores.mean():.1f} +- {scores.std():.1f} [{success:.2f}] n={len(records)}")
            print(f"| {method} | " + " | ".join(cells) + " |")
        print(f"\nInner-episode returns on train (mean over seeds and held-out tasks), {suite}:")
        for method in methods:
            records = by.get((suite, method, "train"), [])
            if records:
                per_seed = np.array([np.mean(r["inner_returns"], axis=0) for r in records])
                inner = per_seed.mean(axis=0)
                line = f"  {method}: " + ", ".join(f"episode {i + 1}: {v:.1f}" for i, v in enumerate(inner))
                if per_seed.shape[1] > 1 and len(records) > 1:  # the last episode's gain, run-bootstrap interval
                    gain = per_seed[:, -1] - per_seed[:, 0]
                    rng = np.random.default_rng(0)
                    means = [rng.choice(gain, len(gain)).mean() for _ in range(5000)]
                    low, high = np.percentile(means, [2.5, 97.5])
                    line += f"; gain {gain.mean():+.1f} [{low:+.1f}, {high:+.1f}] over {len(gain)} seeds"
                print(line)
                if per_seed.shape[1] > 1:
                    print(f"    {found_then(np.concatenate([r['inner_returns'] for r in records]))}")
    for run in args.runs:
        run = pathlib.Path(run)
        config = json.loads((run / "config.json").read_text())
        wall, first, last = run_times(run, args.threshold)
        first_text = f"{first / 60:.1f} min" if first is not None else "never"
        print(
            f"{run.name}: trained {wall / 60:.1f} min; train eval first >= {args.threshold:g} at {first_text}; "
            f"last train eval {last:.1f} ({config.get('backbone', config['method'])}, budget {config['budget']})"
        )


if __name__ == "__main__":
    main()
