"""Choose ``AdversaryConfig.learn_mean`` on seeds nobody publishes: members with and without a moving ``q_phi`` mean.

    python benchmarks/choose_adversary_mean.py --out /tmp/choose --seeds 100,101,102,103

Per seed: RL2 on PointNav-OOS (default budget) into ``OUT/rl2-seedN``; from it two DiAMetR families of members
``--epsilons`` (default 0, 0.6, 0.8; default budget): the default (``q_phi``'s mean moves, eq. 10) into
``OUT/mean-seedN`` and ``learn_mean=False`` (``q_phi`` only widens) into ``OUT/no-mean-seedN``. Every stage resumes
where a previous call stopped (run it again after an interruption). Then each member with epsilon > 0 alone
(deterministic) on train, test-3 and test-4's held-out tasks, with its largest half-plane gap on test-3 and test-4
(``benchmarks/family_members.py``'s measure of how direction-bound it is); last, per epsilon and split, the mean
over seeds of each variant and the paired difference (no-mean minus mean) with a 95% bootstrap interval over seeds.
"""

from __future__ import annotations

import argparse
import pathlib
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from family_members import half_plane_gap

import shiftbench
from baselines.agent import run_heldout
from baselines.runs import CONFIG, run_status, train_run
from diametr.adversary import AdversaryConfig
from diametr.build import train_family
from diametr.family import FAMILY, RUN, load_family

SUITE = "PointNav-OOS"
SPLITS = ("train", "test-3", "test-4")
VARIANTS = {"mean": AdversaryConfig(), "no-mean": AdversaryConfig(learn_mean=False)}


def rl2(job: tuple[pathlib.Path, int]) -> None:
    run, seed = job
    if (run / CONFIG).is_file():
        if not (run_status(run) or {}).get("finished"):
            train_run(SUITE, run, resume=True, progress=False)
    else:
        train_run(SUITE, run, seed=seed, budget="default", progress=False)


def family(out: pathlib.Path, run: pathlib.Path, epsilons: tuple[float, ...], adversary: AdversaryConfig) -> None:
    if (out / FAMILY).is_file():
        return
    resume = (out / RUN).is_file()
    train_family(SUITE, run, out, budget="default", resume=resume, epsilons=epsilons, adversary=adversary)


def member_scores(out: pathlib.Path) -> dict[float, dict[str, float]]:
    """Per member with epsilon > 0: its mean score per split and its half-plane gaps on the shifted splits."""
    fam, s = load_family(out, SUITE), shiftbench.suite(SUITE)
    rows = {}
    for epsilon, agent in zip(fam.epsilons, fam.agents, strict=True):
        if epsilon == 0:
            continue
        row = {}
        for split in SPLITS:
            scores = run_heldout(agent, SUITE, split).scores
            row[split] = float(scores.mean())
            if split != "train":
                row[f"{split} gap"] = half_plane_gap(scores, s.heldout_tasks(split))[0]
        rows[epsilon] = row
    return rows


def paired_interval(diffs: np.ndarray, reps: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of ``diffs`` (one per seed)."""
    rng = np.random.default_rng(seed)
    means = diffs[rng.integers(len(diffs), size=(reps, len(diffs)))].mean(axis=1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--seeds", default="100,101,102,103")
    parser.add_argument("--epsilons", default="0,0.6,0.8")
    args = parser.parse_args()
    seeds = [int(v) for v in args.seeds.split(",")]
    epsilons = tuple(float(v) for v in args.epsilons.split(","))
    if any(s < 100 for s in seeds):
        parser.error("settings are chosen on seeds 100 and up (0-9 are published)")
    runs = {seed: args.out / f"rl2-seed{seed}" for seed in seeds}
    with ProcessPoolExecutor(2) as pool:
        list(pool.map(rl2, [(runs[seed], seed) for seed in seeds]))
    table = {}
    for seed in seeds:
        for name, adversary in VARIANTS.items():
            out = args.out / f"{name}-seed{seed}"
            family(out, runs[seed], epsilons, adversary)
            table[(name, seed)] = member_scores(out)
    columns = [*SPLITS, "test-3 gap", "test-4 gap"]
    print("| variant | seed | epsilon | " + " | ".join(columns) + " |\n|---|---|---|" + "---|" * len(columns))
    for (name, seed), rows in table.items():
        for epsilon, row in rows.items():
            print(f"| {name} | {seed} | {epsilon:g} | " + " | ".join(f"{row[c]:.1f}" for c in columns) + " |")
    print(f"\nmean over {len(seeds)} seeds; no-mean - mean, paired by seed [95% bootstrap interval over seeds]\n")
    print("| epsilon | column | mean | no-mean | difference |\n|---|---|---|---|---|")
    for epsilon in epsilons[1:]:
        for c in columns:
            a = np.array([table[("mean", s)][epsilon][c] for s in seeds])
            b = np.array([table[("no-mean", s)][epsilon][c] for s in seeds])
            low, high = paired_interval(b - a)
            difference = f"{(b - a).mean():+.1f} [{low:+.1f}, {high:+.1f}]"
            print(f"| {epsilon:g} | {c} | {a.mean():.1f} | {b.mean():.1f} | {difference} |")


if __name__ == "__main__":
    main()
