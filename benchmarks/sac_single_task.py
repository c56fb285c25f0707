"""Fig. 16: stable-baselines3's SAC on single tasks of a shifted split, from scratch and fine-tuned from a SAC
pre-trained on the train split, against DiAMetR's test-time budget and score.

    python benchmarks/sac_single_task.py --results reproduce/results --out docs/results/PointNav-OOS/sac \\
        [--suite PointNav-OOS] [--split test-3] [--tasks 5] [--seed 0]

Each curve is written to OUT/curves/VARIANT-taskI.json when it is done (a rerun skips those), then
OUT/sac-SPLIT.png/.svg (mean over the tasks, each task's curve thin; DiAMetR's test-time budget as a vertical
line, DiAMetR's and RL2's mean scores on the split from ``--results`` as horizontal ones) and OUT/README.md, the
env steps each variant needs on each task to reach DiAMetR's score ("not within N" where it does not).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

import shiftbench
from baselines.agent import ADAPT_ITERATIONS, ADAPT_META_EPISODES
from baselines.sac import SingleTaskSACConfig, learning_curve, pretrain
from leaderboard import figures
from leaderboard.store import read_store
from shiftbench.io import atomic_write

VARIANTS = ("scratch", "finetune")


def curves(args, config: SingleTaskSACConfig, out: pathlib.Path) -> dict[str, list[list[tuple[int, float]]]]:
    """Every (variant, task) curve, read where done, else trained (the pre-trained SAC once, when needed)."""
    tasks = shiftbench.suite(args.suite).heldout_tasks(args.split)[: args.tasks]
    result, start = {v: [] for v in VARIANTS}, None
    for variant in VARIANTS:
        for i, task in enumerate(tasks):
            path = out / "curves" / f"{variant}-task{i}.json"
            if not path.exists():
                if variant == "finetune" and start is None:
                    start = pretrain(args.suite, config, seed=args.seed, progress=True)
                curve = learning_curve(
                    args.suite, args.split, task, config, args.seed, start if variant == "finetune" else None, True
                )
                payload = {"suite": args.suite, "split": args.split, "task": task.tolist(), "curve": curve}
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write(path, lambda f, p=payload: f.write(json.dumps(p).encode()))
            result[variant].append([tuple(x) for x in json.loads(path.read_text())["curve"]])
    return result


def reference_scores(results: pathlib.Path, suite: str, split: str) -> dict[str, tuple[float, int]]:
    """``(mean score over seeds, seeds)`` of DiAMetR (Adapt) and RL2 on ``split``."""
    name = shiftbench.suite(suite).versioned_name
    records = [r for r in read_store(results) if r["suite"] == name and r["split"] == split]
    scores = {}
    for method in ("diametr-adapt", "rl2-sac"):
        means = [r["summary"]["score_mean"] for r in records if r["method"] == method]
        if means:
            scores[method] = (float(np.mean(means)), len(means))
    return scores


def figure(found, references: dict[str, float], budget: int, title: str, stem: pathlib.Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for variant, color in zip(VARIANTS, ("tab:gray", "tab:blue"), strict=True):
        steps = np.array([s for s, _ in found[variant][0]])
        values = np.array([[v for _, v in curve] for curve in found[variant]])
        for row in values:
            ax.plot(steps, row, color=color, alpha=0.25, lw=0.8)
        ax.plot(steps, values.mean(0), color=color, lw=2, label=f"SAC {variant} (mean of {len(values)} tasks)")
    for (method, (value, seeds)), style in zip(references.items(), ("-", ":"), strict=False):
        ax.axhline(value, color="tab:red", ls=style, lw=1.2, label=f"{method} (mean over {seeds} seeds)")
    ax.axvline(budget, color="black", ls="--", lw=1, label=f"DiAMetR's test-time budget ({budget:,} steps)")
    ax.set(xlabel="env steps on the task", ylabel="score (eq. 14)", title=title)
    ax.legend(fontsize=7, loc="best")
    figures.save(fig, stem)
    plt.close(fig)


def steps_to(curve: list[tuple[int, float]], target: float) -> int | None:
    return next((s for s, v in curve if v >= target), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", required=True, help="records with DiAMetR's and RL2's scores on the split")
    parser.add_argument("--out", required=True)
    parser.add_argument("--suite", default="PointNav-OOS")
    parser.add_argument("--split", default="test-3")
    parser.add_argument("--tasks", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out, config = pathlib.Path(args.out), SingleTaskSACConfig()
    found = curves(args, config, out)
    s = shiftbench.suite(args.suite)
    budget = ADAPT_ITERATIONS * ADAPT_META_EPISODES * s.family.k * s.family.horizon
    references = reference_scores(pathlib.Path(args.results), s.versioned_name, args.split)
    figure(found, references, budget, f"{s.versioned_name} {args.split}: SAC per task", out / f"sac-{args.split}")
    target = references["diametr-adapt"][0] if "diametr-adapt" in references else None
    said = {m: f"{v:.1f} ({n} seeds)" for m, (v, n) in references.items()}
    lines = [
        f"# SAC on single tasks of {s.versioned_name} {args.split} (Fig. 16)",
        "",
        f"`python benchmarks/sac_single_task.py --results {args.results} --out {args.out} --suite {s.versioned_name} "
        f"--split {args.split} --tasks {args.tasks} --seed {args.seed}`",
        "",
        f"sb3 SAC, {config.num_envs} copies, one gradient step per vector step, nets {list(config.net_arch)}; "
        f"finetune: pre-trained {config.pretrain_steps:,} steps on the train split. DiAMetR's test-time budget: "
        f"{budget:,} steps. DiAMetR (Adapt)'s mean score on {args.split}: "
        + said.get("diametr-adapt", "no records")
        + "; RL2's: "
        + said.get("rl2-sac", "no records")
        + ".",
        "",
        "| variant | task | score at 0 | best by DiAMetR's budget | at the end | steps to DiAMetR's score |",
        "|---|---|---|---|---|---|",
    ]
    for variant in VARIANTS:
        for i, curve in enumerate(found[variant]):
            at_budget = max((v for st, v in curve if st <= budget), default=float("nan"))
            reached = steps_to(curve, target) if target is not None else None
            text = f"{reached:,}" if reached is not None else f"not within {curve[-1][0]:,}"
            lines.append(f"| {variant} | {i} | {curve[0][1]:.1f} | {at_budget:.1f} | {curve[-1][1]:.1f} | {text} |")
    atomic_write(out / "README.md", lambda f: f.write(("\n".join(lines) + "\n").encode()))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
