"""Choosing ObjectLoc's scripted searcher: its mean score (eq. 14) beside the oracle's, per setting, on fresh tasks.

    python benchmarks/objectloc_searcher.py ObjectLoc-OOS --split train --seed 100 --tasks 40 \
        --settings '{"radius": 0.055, "speed": 0.4, "reach": 0.045}' '{"radius": [0.055, 0.11]}'

The tasks are ``--tasks`` draws of ``--split`` from ``--seed`` (not the held-out tasks the leaderboard scores),
played in parallel as one meta-episode each; a setting is a JSON object of
:class:`baselines.scripted.TouchSearcher`'s keyword arguments (``{}``: its defaults). ``near`` and ``far``: the
mean score on the tasks whose cube starts within :data:`NEAR` of the gripper (touched at the start) and beyond.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import shiftbench
from baselines.agent import run_meta_episodes
from baselines.scripted import Oracle, TouchSearcher

#: Metres from the gripper's start within which the cube overlaps it at the start.
NEAR = 0.04


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("suite", choices=["ObjectLoc-OOS", "ObjectLoc-IS"])
    parser.add_argument("--split", default="train")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--tasks", type=int, default=40)
    parser.add_argument("--settings", nargs="+", default=["{}"], help="JSON objects of TouchSearcher's arguments")
    args = parser.parse_args()
    s = shiftbench.suite(args.suite)
    tasks = s.split(args.split).sample(np.random.default_rng(args.seed), args.tasks)
    envs = gym.make_vec(s.env_id, num_envs=len(tasks), vectorization_mode="sync", split=args.split)
    try:
        agents = [("oracle", Oracle(args.suite))]
        agents += [(setting, TouchSearcher(**json.loads(setting))) for setting in args.settings]
        near = np.hypot(tasks[:, 0], tasks[:, 1]) < NEAR
        print(f"{s.versioned_name} {args.split}, {len(tasks)} tasks of seed {args.seed} ({near.sum()} near)")
        print(f"{'agent':<50} {'score':>6} {'1st ep':>7} {'2nd ep':>7} {'near':>6} {'far':>6} {'s':>5}")
        for name, agent in agents:
            start = time.perf_counter()
            result = run_meta_episodes(agent, envs, tasks, seed=0)
            first, second = result.inner_returns.mean(axis=0)
            seconds = time.perf_counter() - start
            split = f"{result.scores[near].mean():>6.2f} {result.scores[~near].mean():>6.2f}"
            print(f"{name:<50} {result.scores.mean():>6.2f} {first:>7.2f} {second:>7.2f} {split} {seconds:>5.1f}")
    finally:
        envs.close()


if __name__ == "__main__":
    main()
