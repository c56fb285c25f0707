"""Digests of what a short training at the default settings produces, to show that a change left training unchanged.

    python benchmarks/training_digest.py OUT [--rl2-iterations 30] [--member-iterations 8]

Trains RL2 on PointNav-OOS (seed 0, the default budget's hyperparameters, ``--rl2-iterations`` iterations) into
``OUT/rl2`` and from it a DiAMetR family of members epsilon = 0 and 0.6 (the default budget's settings,
``--member-iterations`` each) into ``OUT/fam``, then prints, as JSON, a SHA-256 prefix of the RL2 checkpoint's actor
and replay buffer, of each member's kept policy, and of member 0.6's scores on test-3's held-out tasks. Run it
with the code before a change and after it (e.g. from a ``git worktree`` of the older commit, with ``PYTHONPATH``
set to it) into two directories: equal digests mean the training and scoring are bit for bit the same.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib

import numpy as np
import torch

from baselines.agent import run_heldout
from baselines.checkpoint import load_checkpoint
from baselines.runs import train_run
from diametr.build import train_family
from diametr.family import load_family, member_dir

SUITE = "PointNav-OOS"
EPSILONS = (0.0, 0.6)


def digest(value) -> str:
    """16 hex digits of a SHA-256 over the tensors, arrays and plain values of ``value`` (dicts by sorted key)."""
    h = hashlib.sha256()

    def walk(x) -> None:
        if isinstance(x, torch.Tensor):
            h.update(x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, np.ndarray):
            h.update(np.ascontiguousarray(x).tobytes())
        elif isinstance(x, dict):
            for key in sorted(x, key=str):
                h.update(str(key).encode())
                walk(x[key])
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)
        else:
            h.update(repr(x).encode())

    walk(value)
    return h.hexdigest()[:16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=pathlib.Path, help="a new directory for the two trainings")
    parser.add_argument("--rl2-iterations", type=int, default=30)
    parser.add_argument("--member-iterations", type=int, default=8)
    args = parser.parse_args()
    rl2, fam = args.out / "rl2", args.out / "fam"
    train_run(SUITE, rl2, seed=0, budget="default", iterations=args.rl2_iterations, progress=False)
    train_family(
        SUITE,
        rl2,
        fam,
        budget="default",
        epsilons=EPSILONS,
        member_iterations=args.member_iterations,
        snapshots=3,
        workers=1,
        progress=False,
    )
    state = load_checkpoint(rl2 / "checkpoints" / "latest")
    members = {f"{e:g}": load_checkpoint(member_dir(fam, e) / "actor.json")["actor"] for e in EPSILONS}
    scores = run_heldout(load_family(fam).agents[-1], SUITE, "test-3").scores
    print(
        json.dumps(
            {
                "rl2_actor": digest(state["actor"]),
                "rl2_buffer": digest(state["buffer"]),
                "members": {e: digest(policy) for e, policy in members.items()},
                "member_0.6_test_3": {"mean": float(scores.mean()), "digest": digest(scores)},
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
