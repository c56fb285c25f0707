"""What each member of a DiAMetR family does alone: its score on every split, and where its q_phi sends the targets.

    python benchmarks/family_members.py reproduce/runs/diametr-PointNav-OOS-seed*

For each family directory this prints one row per member (epsilon): the member's mean score (eq. 14) on each
split's 100 held-out tasks, deterministic and without test-time selection (so the rows show what Thompson sampling
chooses between, and whether the members trade train performance for robustness, Fig. 9), the KL its adversary
reached, and for a reward model (appendix A.1) the radius quantiles of the targets ``r^h_omega(z)`` decoded from
4,000 draws ``z ~ q_phi``, with the share that falls on PointNav-OOS's test rings (radius 0.5 to 0.7) and beyond.
With several directories, a last table gives the mean over them.

``--directions`` adds, per member and shifted split, how direction-bound it is: the largest difference of its mean
score between two opposite half-planes of targets (over 16 orientations), and its mean score on the half-plane
toward its final ``q_phi``'s mean target and on the one away from it (a member trained against a ``q_phi`` whose
mean moved learns some directions better than others).

``--thompson R`` adds, per split, the epsilon that Thompson sampling settles on when it is run ``R`` times with
the appendix's budget (10 x 25 meta-episodes) over these members, each pull's score drawn (with replacement) from
the chosen member's held-out scores: what the selection would choose in expectation over its own randomness,
where ``shiftbench reproduce`` runs it once per seed (Fig. 19).
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
import torch

import shiftbench
from baselines.agent import run_heldout
from diametr.family import TASK_MODEL, load_family
from diametr.selection import ThompsonSampling, run_selection
from diametr.task_fit import load_task_model

RING = (0.5, 0.7)  # the radii of PointNav-OOS's test-1..4 targets (ENVIRONMENTS.md)


def target_radii(model, q_phi: dict, n: int = 4000, seed: int = 0) -> np.ndarray | None:
    """Radii of the targets the reward model decodes from ``n`` draws of ``q_phi``; ``None`` without a decoder."""
    if not hasattr(model, "latent_goal") or not q_phi or "mu" not in q_phi:
        return None
    mu, sigma = np.asarray(q_phi["mu"]), np.asarray(q_phi["sigma"])
    z = mu + sigma * np.random.default_rng(seed).standard_normal((n, len(mu)))
    with torch.no_grad():
        goals = model.latent_goal(torch.as_tensor(z, dtype=torch.float32)).numpy()
    return np.linalg.norm(goals[:, :2], axis=1)


def half_plane_gap(scores: np.ndarray, tasks: np.ndarray, n: int = 16) -> tuple[float, float]:
    """The largest ``mean(scores toward theta) - mean(scores away)`` over ``n`` orientations ``theta`` of a
    half-plane through the origin, and its ``theta`` (radians); tasks ``(N, 2)``, scores ``(N,)``."""
    angles = np.arctan2(tasks[:, 1], tasks[:, 0])
    best = (-np.inf, 0.0)
    for theta in np.linspace(0, 2 * np.pi, n, endpoint=False):
        toward = np.cos(angles - theta) > 0
        if toward.any() and (~toward).any():
            best = max(best, (float(scores[toward].mean() - scores[~toward].mean()), float(theta)))
    return best


def toward_and_away(scores: np.ndarray, tasks: np.ndarray, model, q_phi: dict) -> tuple[float, float] | None:
    """Mean score on the half-plane toward the mean target decoded from ``q_phi`` and on the other half."""
    if model is None or not q_phi or "mu" not in q_phi:
        return None
    mu, sigma = np.asarray(q_phi["mu"]), np.asarray(q_phi["sigma"])
    z = mu + sigma * np.random.default_rng(0).standard_normal((4000, len(mu)))
    with torch.no_grad():
        goal = model.latent_goal(torch.as_tensor(z, dtype=torch.float32)).numpy()[:, :2].mean(axis=0)
    toward = tasks @ goal > 0
    return float(scores[toward].mean()), float(scores[~toward].mean())


def settled_epsilons(epsilons: list[float], scores: list[np.ndarray], repeats: int, seed: int = 0) -> np.ndarray:
    """The epsilon Thompson sampling settles on in each of ``repeats`` selections (appendix C, 10 x 25 pulls), a
    pull of member ``i`` scoring a draw from ``scores[i]`` (its held-out scores); ``(repeats,)``."""
    rng = np.random.default_rng(seed)

    def pull(arms: np.ndarray) -> np.ndarray:
        return np.array([rng.choice(scores[a]) for a in arms])

    chosen = [run_selection(ThompsonSampling(len(epsilons), seed=seed + r), pull).chosen for r in range(repeats)]
    return np.asarray(epsilons)[chosen]


def member_rows(
    directory: pathlib.Path, directions: bool = False
) -> tuple[list[str], list[tuple[float, list[np.ndarray], str]]]:
    family = load_family(directory)
    splits = list(shiftbench.suite(family.suite).split_names)
    model = load_task_model(directory)[0] if (directory / TASK_MODEL).is_file() else None
    prior = {"mu": [0.0] * getattr(model, "latent_dim", 0), "sigma": [1.0] * getattr(model, "latent_dim", 0)}
    rows = []
    for epsilon, agent, member in zip(family.epsilons, family.agents, family.meta["members"], strict=True):
        scores = [run_heldout(agent, family.suite, split).scores for split in splits]
        radii = None if model is None else target_radii(model, member["q_phi"] or prior)
        extra = f"KL {member['kl']:.2f}"
        if radii is not None:
            q50, q90, q99 = np.quantile(radii, [0.5, 0.9, 0.99])
            on_ring = np.mean((radii >= RING[0]) & (radii < RING[1]))
            extra += f"; radius q50/q90/q99 {q50:.2f}/{q90:.2f}/{q99:.2f}, on the rings {on_ring:.2f}, "
            extra += f"beyond {np.mean(radii >= RING[1]):.2f}"
        if directions:
            for split, split_scores in zip(splits, scores, strict=True):
                if split in ("test-3", "test-4"):
                    tasks = shiftbench.suite(family.suite).heldout_tasks(split)
                    gap, theta = half_plane_gap(split_scores, tasks)
                    extra += f"; {split}: half-plane gap {gap:.1f} at {np.degrees(theta):.0f} deg"
                    sides = toward_and_away(split_scores, tasks, model, member["q_phi"])
                    if sides is not None:
                        extra += f", toward / away from q_phi {sides[0]:.1f} / {sides[1]:.1f}"
        rows.append((epsilon, scores, extra))
    return splits, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("families", nargs="+", type=pathlib.Path, help="family directories")
    parser.add_argument(
        "--thompson", type=int, default=0, metavar="R", help="also run Thompson sampling R times per split"
    )
    parser.add_argument("--directions", action="store_true", help="also how direction-bound each member is")
    args = parser.parse_args()
    if args.thompson < 0:
        parser.error(f"--thompson must be >= 0, got {args.thompson}")
    torch.set_num_threads(1)
    tables, settled = {}, {}
    for directory in args.families:
        splits, rows = member_rows(directory, args.directions)
        tables[directory] = rows
        print(
            f"\n### {directory}\n\n| epsilon | "
            + " | ".join(splits)
            + " | q_phi |\n"
            + "|---" * (len(splits) + 2)
            + "|"
        )
        for epsilon, scores, extra in rows:
            print(f"| {epsilon:g} | " + " | ".join(f"{s.mean():.1f}" for s in scores) + f" | {extra} |")
        if args.thompson:
            epsilons = [row[0] for row in rows]
            settled[directory] = [
                settled_epsilons(epsilons, [row[1][j] for row in rows], args.thompson) for j in range(len(splits))
            ]
            print(f"| Thompson settles on (mean of {args.thompson}) | ", end="")
            print(" | ".join(f"{e.mean():.2f}" for e in settled[directory]) + " | |")
    if len(tables) > 1:
        by_epsilon: dict[float, list[list[float]]] = {}
        for rows in tables.values():
            for epsilon, scores, _ in rows:
                by_epsilon.setdefault(epsilon, []).append([float(s.mean()) for s in scores])
        print(f"\n### mean over {len(tables)} families\n\n| epsilon | n | " + " | ".join(splits) + " |")
        print("|---" * (len(splits) + 2) + "|")
        for epsilon in sorted(by_epsilon):
            mean = np.mean(by_epsilon[epsilon], axis=0)
            print(f"| {epsilon:g} | {len(by_epsilon[epsilon])} | " + " | ".join(f"{s:.1f}" for s in mean) + " |")
        if settled:
            mean = np.mean([[e.mean() for e in per_split] for per_split in settled.values()], axis=0)
            print(
                f"| Thompson settles on | {len(settled)} x {args.thompson} | "
                + " | ".join(f"{e:.2f}" for e in mean)
                + " |"
            )


if __name__ == "__main__":
    main()
