"""A Fetch suite's v1 (the batched physics) against its v0 (gymnasium-robotics' Fetch env) on the same tasks and
actions: ObjectLoc or BlockPush.

For each of ``--tasks`` train tasks drawn from ``--seed`` (not the held-out ones), one inner episode (``H`` steps)
of the oracle's controller then ``--random`` steps of uniform random actions, played three ways with the
same actions (those v1's oracle chose): v0 as it ships (its solver warm-started from the last step), v0 with the
solver started cold at every env step (as v1 starts it) and v1. Prints the rewarded steps of each, how often each
step's reward agrees with v0's, and the largest observation difference::

    python benchmarks/fetch_versions.py ObjectLoc-OOS --tasks 40 --seed 100
    python benchmarks/fetch_versions.py BlockPush-OOS --tasks 40 --seed 100
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import shiftbench


def play(suite: str, task: np.ndarray, random_steps: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Observations ``(T, obs_dim)`` and rewards ``(T,)`` of v0 (warm), v0 (cold) and v1 on one task."""
    name = shiftbench.suite(suite).name
    v1 = gym.make(f"ShiftBench/{name}-v1", meta_episode=False).unwrapped
    v1.reset(options={"task": task})
    horizon = shiftbench.suite(suite).family.horizon
    actions = []
    for t in range(horizon + random_steps):
        action = v1.oracle_action() if t < horizon else rng.uniform(-1, 1, v1.action_space.shape).astype(np.float32)
        actions.append(action)
        v1.step(action)
    out = {}
    for label in ("v0 warm", "v0 cold", "v1"):
        env = gym.make(f"ShiftBench/{name}-v{1 if label == 'v1' else 0}", meta_episode=False).unwrapped
        env.reset(options={"task": task})
        observations, rewards = [], []
        for action in actions:
            if label == "v0 cold":
                env.data.qacc_warmstart[:] = 0.0
            obs, reward, *_ = env.step(action)
            observations.append(obs)
            rewards.append(reward)
        env.close()
        out[label] = (np.array(observations), np.array(rewards))
    v1.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("suite", help="ObjectLoc-OOS, ObjectLoc-IS, BlockPush-OOS or BlockPush-IS")
    parser.add_argument("--tasks", type=int, default=40, help="train tasks to play")
    parser.add_argument("--seed", type=int, default=100, help="seeds the tasks and the random actions")
    parser.add_argument("--random", type=int, default=50, help="random-action steps after the oracle's episode")
    args = parser.parse_args()
    try:
        family = shiftbench.suite(args.suite).family.name
    except ValueError as e:
        parser.error(str(e))
    if family not in ("ObjectLoc", "BlockPush"):
        parser.error(f"suite must be an ObjectLoc or BlockPush suite, got {args.suite!r}")
    rng = np.random.default_rng(args.seed)
    tasks = shiftbench.suite(args.suite).train.sample(rng, args.tasks)
    touching = {label: [] for label in ("v0 warm", "v0 cold", "v1")}
    agree = {label: [] for label in ("v0 cold", "v1")}
    worst = {label: 0.0 for label in ("v0 cold", "v1")}
    for task in tasks:
        runs = play(args.suite, task, args.random, rng)
        reference_obs, reference_rewards = runs["v0 warm"]
        for label, (obs, rewards) in runs.items():
            touching[label].append(rewards.sum())
            if label != "v0 warm":
                agree[label].append(np.mean(rewards == reference_rewards))
                worst[label] = max(worst[label], float(np.abs(obs - reference_obs).max()))
    print(f"{args.suite}: {args.tasks} train tasks of seed {args.seed}, {args.random} random steps after the oracle's")
    print("| play | rewarded steps (mean) | rewards equal to v0's | largest observation difference from v0 |")
    print("|---|---|---|---|")
    for label in touching:
        equal = f"{np.mean(agree[label]):.4f}" if label in agree else "-"
        difference = f"{worst[label]:.2e}" if label in worst else "-"
        print(f"| {label} | {np.mean(touching[label]):.2f} | {equal} | {difference} |")


if __name__ == "__main__":
    main()
