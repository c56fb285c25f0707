"""How well can any agent that is not told the target score on each split? And what ratio over RL2 can it reach?

    python benchmarks/shift_ceiling.py --suite PointNav-OOS --results docs/results/* --methods rl2-sac diametr-adapt

A searcher told the split's *distribution* (not the target) circles the origin at one radius until the reward
comes, stays, and goes straight back in episode 2 (``baselines.scripted.ScriptedSearcher``). For each split this
prints the best such searcher over a grid of radii, scored on the split's 100 held-out tasks by eq. 14: an
estimate of the Bayes ceiling of a policy that knows the shift level (what the best member of a robust family
can at most do after selection), next to the oracle (told the target). With ``--results``, it also prints, per
split, each method's mean score over seeds and the largest ratio over RL2 (``--baseline``) the ceiling allows.

Then, for each of ``--rings`` (circles searched inside out, e.g. ``0.3,0.6``), one searcher's score on every
split: what robustness to a larger shift costs on the train distribution when the search goes inside out.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

import shiftbench
from baselines.agent import run_heldout
from baselines.scripted import Oracle, ScriptedSearcher
from leaderboard.store import read_store, record_key


def ceilings(suite: str, radii: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """``split -> (best searcher score, its radius, oracle score)`` on the held-out tasks of every split."""
    out = {}
    for split in shiftbench.suite(suite).split_names:
        scores = [run_heldout(ScriptedSearcher(float(r)), suite, split).scores.mean() for r in radii]
        best = int(np.argmax(scores))
        out[split] = (
            float(scores[best]),
            float(radii[best]),
            float(run_heldout(Oracle(suite), suite, split).scores.mean()),
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="PointNav-OOS", help="a PointNav suite (the searcher is 2-D)")
    parser.add_argument("--results", nargs="*", default=[], help="results directories: methods' scores, ratios allowed")
    parser.add_argument("--methods", nargs="*", help="only these methods of --results (default: all)")
    parser.add_argument("--baseline", default="rl2-sac", help="the method the ratios are taken over")
    parser.add_argument("--radii", default="0.2:0.75:0.025", help="start:stop:step of the searcher's radii")
    parser.add_argument(
        "--rings",
        nargs="*",
        default=["0.3", "0.3,0.5", "0.3,0.6", "0.35,0.6", "0.5"],
        help="searchers that circle these radii inside out, each a comma-separated list",
    )
    args = parser.parse_args()
    suite = shiftbench.suite(args.suite)
    if suite.family.name != "PointNav":
        parser.error(
            f"--suite must be a PointNav suite (the scripted searcher is 2-D point control), got {suite.versioned_name}"
        )
    start, stop, step = (float(v) for v in args.radii.split(":"))
    table = ceilings(suite.versioned_name, np.arange(start, stop + 1e-9, step))
    records = {record_key(r): r for results in args.results for r in read_store(results)}  # a record once
    means: dict[tuple[str, str], list[float]] = defaultdict(list)
    for record in records.values():
        if record["suite"] == suite.versioned_name and (not args.methods or record["method"] in args.methods):
            means[(record["method"], record["split"])].append(record["summary"]["score_mean"])
    methods = sorted({m for m, _ in means})
    print(f"### {suite.versioned_name}: score per meta-episode (eq. 14), mean over seeds\n")
    header = ["split", "searcher told the split (radius)", "oracle", *methods]
    if args.baseline in methods:
        header.append(f"ceiling / {args.baseline}")
    print("| " + " | ".join(header) + " |")
    print("|---" * len(header) + "|")
    for split, (best, radius, oracle) in table.items():
        cells = [split, f"{best:.1f} ({radius:.3f})", f"{oracle:.1f}"]
        cells += [f"{np.mean(means[(m, split)]):.1f}" if means[(m, split)] else "" for m in methods]
        if args.baseline in methods and means[(args.baseline, split)]:
            cells.append(f"{best / np.mean(means[(args.baseline, split)]):.2f}x")
        print("| " + " | ".join(cells) + " |")

    rings = []
    for text in args.rings:
        try:
            rings.append(ScriptedSearcher([float(r) for r in text.split(",")]))
        except ValueError as error:
            parser.error(f"--rings {text!r}: {error}")
    if rings:
        print(f"\n### {suite.versioned_name}: one searcher on every split (circles searched inside out)\n")
        print("| circles | " + " | ".join(suite.split_names) + " |")
        print("|---" * (len(suite.split_names) + 1) + "|")
        for agent in rings:
            row = [run_heldout(agent, suite.versioned_name, split).scores.mean() for split in suite.split_names]
            circles = ", ".join(f"{r:g}" for r in agent.radii)
            print(f"| {circles} | " + " | ".join(f"{v:.1f}" for v in row) + " |")


if __name__ == "__main__":
    main()
