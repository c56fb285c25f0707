"""How much room each split of a suite leaves a robust method, and how much RL2 loses there: the gap audit.

    python benchmarks/suite_gaps.py PointNav-OOS --results docs/results/pointnav-oos-ablations \
        [--methods rl2-sac,diametr-adapt]

Per split, on its 100 held-out tasks (eq. 14's score): the oracle (told the task); the best scripted agent told the
split's distribution but not the task (PointNav and WheeledNav: the searcher circling at the radius that scores best
on 100 fresh draws of the split, radii 0.1-0.9 (``ScriptedSearcher``, ``WheeledSearcher``); ObjectLoc: the gripper
sweeping one circle, radii 0.02-0.2 m (``TouchSearcher``); WindNav: a controller
that infers the wind from its last step's displacement (v1: its velocity's response) and cancels it, which needs no
distribution, and beside it the controller that ignores the wind); then every method's mean over seeds in
``--results``.
``room`` is the oracle's score minus the scripted agent's (what no search of the split can close without
adapting to the task), ``RL2 loss`` the oracle's minus RL2's.
"""

from __future__ import annotations

import argparse
import pathlib

import gymnasium as gym
import numpy as np

import shiftbench
from baselines.agent import run_heldout, run_meta_episodes
from baselines.scripted import Oracle, ScriptedSearcher, TouchSearcher, WheeledSearcher
from leaderboard.store import read_store

#: The circle searcher of each family that has one and the radii it is tried at (units of the family's task).
SEARCHERS = {
    "PointNav": (ScriptedSearcher, np.round(np.arange(0.1, 0.95, 0.05), 2)),
    "WheeledNav": (WheeledSearcher, np.round(np.arange(0.1, 0.95, 0.05), 2)),
    "ObjectLoc": (TouchSearcher, np.round(np.arange(0.02, 0.205, 0.01), 2)),
}


class WindBlind(Oracle):
    """WindNav's controller that ignores the wind: the oracle's action for no wind, on the state reconstructed
    from the last two positions. Where it ties the oracle, the suite asks for no adaptation."""

    told_task = False

    def reset(self, n: int) -> None:
        self.tasks = np.zeros((n, 2))
        super().reset(n)


class WindInference(Oracle):
    """WindNav's controller that is not told the wind: the wind that explains the last step (``physics.wind`` of
    the states reconstructed from the last positions; 0 before the first step), then the oracle's action for it.
    On v0 one step shows the wind; on v1 the first step's response does too, with the velocity recovered."""

    told_task = False

    def reset(self, n: int) -> None:
        self.tasks, self.state = np.zeros((n, 2)), None
        super().reset(n)

    def act(self, obs: np.ndarray) -> np.ndarray:
        state = self.observe(obs)
        if self.state is not None:
            applied = obs[:, self.obs_dim : self.obs_dim + self.physics.action_dim].astype(np.float64)
            self.tasks = self.physics.wind(self.state, applied, state)
        self.state = state
        return self.physics.oracle_action(state, self.tasks).astype(np.float32)


def best_searcher(s: shiftbench.Suite, split: str, seed: int = 0) -> tuple[float, float]:
    """``(radius, held-out score)`` of the searcher whose radius scores best on 100 fresh draws of ``split``."""
    searcher, radii = SEARCHERS[s.family.name]
    tasks = s.split(split).sample(np.random.default_rng(seed), 100)
    envs = gym.make_vec(s.env_id, num_envs=len(tasks), vectorization_mode="vector_entry_point", split=split)
    try:
        fresh = [run_meta_episodes(searcher(r), envs, tasks, seed=seed).scores.mean() for r in radii]
    finally:
        envs.close()
    radius = float(radii[int(np.argmax(fresh))])
    return radius, float(run_heldout(searcher(radius), s.versioned_name, split).scores.mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("suite")
    parser.add_argument("--results", nargs="*", default=[], help="results directories (records of the methods)")
    parser.add_argument("--methods", help="comma-separated methods to list (default: every one with records)")
    args = parser.parse_args()
    s = shiftbench.suite(args.suite)
    if s.family.name not in ("WindNav", *SEARCHERS):
        raise SystemExit(
            f"suite must be a PointNav, WheeledNav, ObjectLoc or WindNav suite (scripted agents exist for them), "
            f"got {s.versioned_name}"
        )
    records = [r for d in args.results for r in read_store(pathlib.Path(d)) if r["suite"] == s.versioned_name]
    methods = sorted({r["method"] for r in records} - {"oracle", "scripted-searcher"})
    if args.methods:
        methods = [m for m in args.methods.split(",") if m in methods]
    wind = s.family.name == "WindNav"
    scripted = "wind-inferring controller" if wind else "searcher told the split (radius)"
    head = ["split", "oracle", *(["wind-blind controller"] if wind else []), scripted, "room", *methods, "RL2 loss"]
    print(f"### {s.versioned_name}: score per split (eq. 14), methods' means over seeds\n")
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for split in s.split_names:
        oracle = float(run_heldout(Oracle(s.versioned_name), s.versioned_name, split).scores.mean())
        if wind:
            blind = float(run_heldout(WindBlind(s.versioned_name), s.versioned_name, split).scores.mean())
            score = float(run_heldout(WindInference(s.versioned_name), s.versioned_name, split).scores.mean())
            told = f"{blind:.1f} | {score:.1f}"
        else:
            radius, score = best_searcher(s, split)
            told = f"{score:.1f} ({radius:g})"
        here = [r for r in records if r["split"] == split]
        means = {m: [r["summary"]["score_mean"] for r in here if r["method"] == m] for m in methods}
        cells = [f"{np.mean(v):.1f} ({len(v)})" if v else "-" for v in means.values()]
        loss = f"{oracle - np.mean(means['rl2-sac']):.1f}" if means.get("rl2-sac") else "-"
        row = [split, f"{oracle:.1f}", told, f"{oracle - score:.1f}", *cells, loss]
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
