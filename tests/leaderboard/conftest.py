"""Tiny result records for the leaderboard tests."""

import numpy as np
import pytest

from leaderboard.records import make_record


def _record(method, seed, scores, split="train", suite="PointNav-OOS", curve=None, selection=None):
    """Scores for a few tasks are repeated to fill the split's 100 held-out tasks (means, IQMs and P(improve)
    stay those of the few: 100 is a multiple of their count)."""
    scores = np.asarray(scores, dtype=float)
    assert 100 % len(scores) == 0, "give 1, 2, 4, 5, 10, 20, 25, 50 or 100 scores"
    scores = np.tile(scores, 100 // len(scores))
    k = 2 if suite.startswith("PointNav") else 1
    return make_record(
        suite=suite,
        split=split,
        method=method,
        seed=seed,
        scores=scores,
        successes=scores > 0,
        inner_returns=np.repeat(scores[:, None], k, axis=1),
        budget="smoke",
        adaptation_curve=curve,
        adaptation_budget=None if curve is None else (len(curve), 25),
        selection=selection,
    )


@pytest.fixture
def rec():
    """``rec(method, seed, scores, split="train", suite="PointNav-OOS", curve=None, selection=None)``: a record."""
    return _record


@pytest.fixture
def store(tmp_path):
    """A results directory: PointNav-OOS (rl2-sac x 2 seeds with adaptation curves, a DiAMetR family with
    selections, a method named like a script, the oracle) on every split, WindNav-OOS (rl2-sac, oracle) on two."""
    from leaderboard.store import write_record

    rng = np.random.default_rng(0)
    out = tmp_path / "results"
    splits = ["train", "test-0", "test-1", "test-2", "test-3", "test-4"]
    for i, split in enumerate(splits):
        for seed in (0, 1):
            scores = rng.uniform(0, 60 - 8 * i, 10)
            write_record(_record("rl2-sac", seed, scores, split, curve=list(rng.uniform(0, 50, 3))), out)
            sel = {
                "selector": "adapt",
                "epsilons": [0.0, 0.4, 0.8],
                "arms": [0, 1, 2, min(2, i // 2)],
                "scores": [1.0, 2.0, 3.0, 4.0],
                "chosen": min(2, i // 2),
            }
            write_record(_record("diametr-adapt", seed, scores + i, split, selection=sel), out)
        write_record(_record("<script>window.pwned=1</script>", 0, rng.uniform(0, 9, 10), split), out)
        write_record(_record("oracle", 0, np.full(10, 59.0), split), out)
    for split in ("train", "test-0"):
        write_record(_record("rl2-sac", 0, rng.uniform(0, 22, 5), split, suite="WindNav-OOS"), out)
        write_record(_record("oracle", 0, np.full(5, 22.0), split, suite="WindNav-OOS"), out)
    return out


#: Every method the project trains (leaderboard.styles.KNOWN without the references).
KNOWN_METHODS = [
    "rl2-sac",
    "rl2-ppo",
    "varibad",
    "hyperx",
    "sac-memoryless",
    "sac-scratch",
    "sac-finetune",
    "diametr-adapt",
    "diametr-mid",
    "diametr-conservative",
    "diametr-cem",
    "diametr-uniform",
    "diametr-vanilla-adapt",
    "diametr-vanilla-mid",
    "diametr-vanilla-conservative",
    "diametr-adapt-rs",
    "diametr-mid-rs",
    "diametr-conservative-rs",
]
#: Users' agents: a plain name, one of 100 characters (the longest a record takes), one with markup.
USER_METHODS = ["my-agent", "a" * 40 + "-very-long-agent-name-" + "z" * 38, "x|<b>$y$"]


@pytest.fixture
def known_methods():
    """Every method the project trains, by name (:data:`KNOWN_METHODS`)."""
    return list(KNOWN_METHODS)


@pytest.fixture
def board_store(tmp_path):
    """A full board: every known method, users' agents and both references on PointNav-OOS's six splits (3 seeds,
    the users' agents 1), rl2-sac and diametr-adapt adapting, diametr-adapt selecting; WindNav-OOS (scores near
    22) with the main comparison and the oracle on train and test-0."""
    from leaderboard.store import write_record

    rng = np.random.default_rng(1)
    out = tmp_path / "board"
    splits = ["train", "test-0", "test-1", "test-2", "test-3", "test-4"]
    for i, split in enumerate(splits):
        for j, method in enumerate(KNOWN_METHODS + USER_METHODS):
            level = 50 - 5 * i - 0.8 * j
            for seed in range(1 if method in USER_METHODS else 3):
                scores = np.clip(rng.normal(level, 6, 10), 0, 60)
                curve = (
                    list(level + rng.uniform(-5, 5) + np.arange(4)) if method in ("rl2-sac", "diametr-adapt") else None
                )
                sel = None
                if method == "diametr-adapt":
                    sel = {
                        "selector": "adapt",
                        "epsilons": [0.0, 0.4, 0.8],
                        "arms": [0, 1, 2],
                        "scores": [1.0, 2.0, 3.0],
                    }
                    sel["chosen"] = min(2, (i + seed) // 2)
                write_record(_record(method, seed, scores, split, curve=curve, selection=sel), out)
        write_record(_record("oracle", 0, np.full(10, 59.0), split), out)
        write_record(_record("scripted-searcher", 0, np.full(10, 40.0 - 3 * i), split), out)
    for split in ("train", "test-0"):
        for method in ("rl2-sac", "varibad", "hyperx", "diametr-adapt"):
            for seed in range(3):
                write_record(_record(method, seed, rng.uniform(21.0, 22.0, 5), split, suite="WindNav-OOS"), out)
        write_record(_record("oracle", 0, np.full(5, 22.0), split, suite="WindNav-OOS"), out)
    return out
