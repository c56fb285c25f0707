"""Env steps per second of every family with an env, side by side.

    python benchmarks/env_throughput.py [--num-envs 256] [--repeats 5] [--seconds 2] [--mujoco-workers 2]

For every family with a native vector env, each repeat times it and Gymnasium's ``SyncVectorEnv`` back to back on
the same pre-drawn actions (so machine noise hits both alike); the table gives the median steps/s over the repeats
and the median of the per-repeat ratios. For the MuJoCo families: one meta-episode env alone, and
``gym.make_vec(..., vectorization_mode="async")`` with ``--mujoco-workers`` copies, timed the same way.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import shiftbench


def steps_per_second(envs: gym.vector.VectorEnv, actions: np.ndarray, seconds: float) -> float:
    """Env steps (copies x vector steps) per second, stepping through ``actions`` for about ``seconds``."""
    envs.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while True:
        for action in actions:
            envs.step(action)
        steps += len(actions)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps * envs.num_envs / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=2.0, help="minimum timing window per measurement")
    parser.add_argument("--mujoco-workers", type=int, default=2, help="copies (processes) of the async MuJoCo env")
    args = parser.parse_args()

    print(f"{'suite':<14} {'num_envs':>8} {'native steps/s':>15} {'sync steps/s':>13} {'ratio':>7}")
    for s in shiftbench.suites():
        if s.family.physics_entry_point is None or s.support != "OOS":
            continue
        actions = np.random.default_rng(0).uniform(-1, 1, (240, args.num_envs, s.family.action_dim))
        actions = actions.astype(np.float32)
        native = gym.make_vec(s.env_id, num_envs=args.num_envs, vectorization_mode="vector_entry_point")
        sync = gym.make_vec(s.env_id, num_envs=args.num_envs, vectorization_mode="sync")
        rates = {"native": [], "sync": []}
        for _ in range(args.repeats):
            rates["native"].append(steps_per_second(native, actions, args.seconds))
            rates["sync"].append(steps_per_second(sync, actions[:24], args.seconds))
        ratio = statistics.median(n / y for n, y in zip(rates["native"], rates["sync"], strict=True))
        print(
            f"{s.name:<14} {args.num_envs:>8} {statistics.median(rates['native']):>15,.0f} "
            f"{statistics.median(rates['sync']):>13,.0f} {ratio:>6.1f}x"
        )

    print(f"\n{'suite':<16} {'single env steps/s':>18} {f'async x{args.mujoco_workers} steps/s':>18} {'ratio':>7}")
    first_of_family = {}  # one suite per MuJoCo family: its splits share the physics
    for s in shiftbench.suites():
        if s.has_env and s.family.physics_entry_point is None:
            first_of_family.setdefault(s.family.name, s)
    for s in first_of_family.values():
        n = args.mujoco_workers
        actions = np.random.default_rng(0).uniform(-1, 1, (200, n, s.family.action_dim)).astype(np.float32)
        single = gym.vector.SyncVectorEnv([lambda s=s: gym.make(s.env_id)])
        parallel = gym.make_vec(s.env_id, num_envs=n, vectorization_mode="async")
        rates = {"single": [], "async": []}
        for _ in range(args.repeats):
            rates["single"].append(steps_per_second(single, actions[:, :1], args.seconds))
            rates["async"].append(steps_per_second(parallel, actions, args.seconds))
        parallel.close()
        ratio = statistics.median(a / b for a, b in zip(rates["async"], rates["single"], strict=True))
        print(
            f"{s.name:<16} {statistics.median(rates['single']):>18,.0f} "
            f"{statistics.median(rates['async']):>18,.0f} {ratio:>6.1f}x"
        )


if __name__ == "__main__":
    main()
