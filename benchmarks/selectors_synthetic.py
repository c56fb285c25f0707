"""Selectors on synthetic families (issue: test-time selection): best-arm rate and regret (eq. 15).

    python benchmarks/selectors_synthetic.py [--families 40]

A family has 5 arms; a pull scores Bernoulli(p_arm) x U(0.5, 1.5) (a success times a random search cost), so the
arm means are the p_arm. Two kinds of family: means evenly spaced over [0.15, 0.7] in random order (the test's),
and means drawn i.i.d. U(0.15, 0.7) (near-ties included). Budget: 10 iterations x 25 pulls (N = 250).
"""

from __future__ import annotations

import argparse

import numpy as np

from diametr.selection import make_selector, run_selection


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--families", type=int, default=40)
    args = parser.parse_args()
    print("| family means | selector | chosen = best | mean regret | mean gap of chosen arm |")
    print("|---|---|---|---|---|")
    for kind in ("evenly spaced", "i.i.d. uniform"):
        for name in ("adapt", "cem", "uniform"):
            hits, regrets, gaps = [], [], []
            for seed in range(args.families):
                rng = np.random.default_rng(seed)
                grid = np.linspace(0.15, 0.7, 5)
                means = rng.permutation(grid) if kind == "evenly spaced" else rng.uniform(0.15, 0.7, 5)

                def pull(arms, rng=rng, means=means):
                    return (rng.random(len(arms)) < means[arms]) * rng.uniform(0.5, 1.5, len(arms))

                result = run_selection(make_selector(name, 5, seed=seed), pull, true_means=means)
                hits.append(result.chosen == int(np.argmax(means)))
                regrets.append(result.regret)
                gaps.append(means.max() - means[result.chosen])
            print(f"| {kind} | {name} | {np.mean(hits):.1%} | {np.mean(regrets):.1f} | {np.mean(gaps):.3f} |")


if __name__ == "__main__":
    main()
