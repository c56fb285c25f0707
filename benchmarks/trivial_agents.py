"""What doing nothing scores: agents that learn nothing, on a suite's held-out tasks, the floor a trained method's
score is read against (a method that only matches the zero action has learned nothing).

``zero`` always acts 0 (the robot stays where it starts); ``random`` acts uniformly at random in ``[-1, 1]``
(seeded); both through the scoring protocol's ``run_heldout`` (one meta-episode on each of the split's 100 held-out
tasks). Prints the mean eq. 14 score and the success rate per split::

    python benchmarks/trivial_agents.py ObjectLoc-OOS --splits train,test-0
"""

from __future__ import annotations

import argparse

import numpy as np

import shiftbench
from baselines.agent import Agent, run_heldout


class ZeroAgent(Agent):
    """Acts 0 on every step."""

    def __init__(self, action_dim: int) -> None:
        self.action_dim = action_dim

    def reset(self, n: int) -> None:
        return None

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((len(obs), self.action_dim), dtype=np.float32)


class RandomAgent(Agent):
    """Acts uniformly at random in ``[-1, 1]``, from a generator seeded with ``seed``."""

    def __init__(self, action_dim: int, seed: int = 0) -> None:
        self.action_dim, self.rng = action_dim, np.random.default_rng(seed)

    def reset(self, n: int) -> None:
        return None

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (len(obs), self.action_dim)).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("suite")
    parser.add_argument("--splits", default="all", help="'all' or a comma-separated list of splits")
    args = parser.parse_args()
    try:
        s = shiftbench.suite(args.suite)
        splits = s.split_names if args.splits == "all" else tuple(args.splits.split(","))
        for split in splits:
            s.split(split)  # a bad name is refused before anything runs
    except ValueError as e:
        parser.error(str(e))
    print(f"{s.versioned_name}: mean score (success rate) on each split's held-out tasks")
    print("| agent | " + " | ".join(splits) + " |")
    print("|---|" + "---|" * len(splits))
    for name, agent in (("zero", ZeroAgent(s.family.action_dim)), ("random", RandomAgent(s.family.action_dim))):
        cells = []
        for split in splits:
            results = run_heldout(agent, s.versioned_name, split)
            cells.append(f"{results.scores.mean():.1f} ({results.successes.mean():.2f})")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
