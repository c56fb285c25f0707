"""Env steps per second of training: our learners against a plain sb3 set-up, side by side.

    python benchmarks/train_throughput.py [--suite PointNav-OOS] [--repeats 3]

* plain sb3: sb3-contrib RecurrentPPO with its defaults on the meta-episode env as 8 copies in a DummyVecEnv;
* ours, RL2 RecurrentPPO: the default budget's PPOConfig (256 native copies through the sb3 adapter);
* ours, RL2 recurrent SAC: the default budget's SACConfig (collection and updates, as in training);
* ours, VariBAD and HyperX: their default budgets (collection, PPO, VAE and, HyperX, novelty updates).

Each repeat times all of them back to back (so machine noise hits them alike); the table gives medians over the
repeats and the median of the per-repeat ratios to plain sb3.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.vec_env import DummyVecEnv

import shiftbench
from baselines.registry import learner_config, make_learner
from baselines.rl2.config import sac_config


def plain_sb3(suite: str, steps: int) -> float:
    torch.set_num_threads(1)
    env_id = shiftbench.suite(suite).env_id
    model = RecurrentPPO("MlpLstmPolicy", DummyVecEnv([lambda: gym.make(env_id)] * 8), seed=0, device="cpu")
    start = time.perf_counter()
    model.learn(steps)
    return model.num_timesteps / (time.perf_counter() - start)


def ours(name: str, suite: str, iterations: int) -> float:
    """A learner whose every iteration costs the same from the first on: RecurrentPPO, VariBAD, HyperX."""
    learner = make_learner(name, suite, learner_config(name, suite, "default"), seed=0)
    start = time.perf_counter()
    for _ in range(iterations):
        learner.train_iteration()
    return learner.env_steps / (time.perf_counter() - start)


def ours_sac(suite: str, iterations: int) -> float:
    algo = make_learner("sac", suite, sac_config(suite, "default", warmup_iterations=0), seed=0)
    algo.train_iteration()  # fill the buffer once so every timed iteration updates as in training
    steps, start = algo.env_steps, time.perf_counter()
    for _ in range(iterations):
        algo.train_iteration()
    return (algo.env_steps - steps) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="PointNav-OOS")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--plain-steps", type=int, default=4096, help="env steps of the plain sb3 set-up per repeat")
    parser.add_argument("--ppo-rollouts", type=int, default=2)
    parser.add_argument("--sac-iterations", type=int, default=5)
    parser.add_argument("--varibad-iterations", type=int, default=3, help="VariBAD's and HyperX's, per repeat")
    args = parser.parse_args()
    rates: dict[str, list[float]] = {
        "plain sb3 RecurrentPPO (8 x DummyVecEnv)": [],
        "ours: RL2 RecurrentPPO": [],
        "ours: RL2 recurrent SAC": [],
        "ours: VariBAD": [],
        "ours: HyperX": [],
    }
    for _ in range(args.repeats):
        plain, ppo, sac, varibad, hyperx = rates.values()
        plain.append(plain_sb3(args.suite, args.plain_steps))
        ppo.append(ours("ppo", args.suite, args.ppo_rollouts))
        sac.append(ours_sac(args.suite, args.sac_iterations))
        varibad.append(ours("varibad", args.suite, args.varibad_iterations))
        hyperx.append(ours("hyperx", args.suite, args.varibad_iterations))
    base = rates["plain sb3 RecurrentPPO (8 x DummyVecEnv)"]
    print(f"{args.suite}, {args.repeats} repeats, torch threads 1")
    print("| set-up | env steps/s (median) | ratio to plain sb3 (median) |\n|---|---|---|")
    for name, values in rates.items():
        ratio = statistics.median(v / b for v, b in zip(values, base, strict=True))
        print(f"| {name} | {statistics.median(values):,.0f} | {ratio:.1f}x |")


if __name__ == "__main__":
    main()
