"""How often a scripted controller told the task reaches it, per split of every suite that has one.

    python benchmarks/scripted_controllers.py

For each suite whose env has ``oracle_action`` (every family but the Ant), the plain env runs the controller on
each of the split's 100 held-out tasks for one inner episode of ``H`` steps; the table gives the share of tasks
reached and the most steps any of them took.
"""

from __future__ import annotations

import gymnasium as gym

import shiftbench


def main() -> None:
    print(f"{'suite':<16} {'split':<7} {'reached':>8} {'max steps':>9} {'H':>4}")
    for s in shiftbench.suites():
        if not s.has_env or not hasattr(gym.make(s.env_id).unwrapped, "oracle_action"):
            continue
        for split in s.split_names:
            env = gym.make(s.env_id, split=split, meta_episode=False)
            steps = []
            for task in s.heldout_tasks(split):
                env.reset(options={"task": task})
                for t in range(s.family.horizon):
                    *_, info = env.step(env.unwrapped.oracle_action())
                    if info["is_success"]:
                        steps.append(t + 1)
                        break
            n = len(s.heldout_tasks(split))
            print(f"{s.name:<16} {split:<7} {len(steps) / n:>8.0%} {max(steps, default=0):>9} {s.family.horizon:>4}")
            env.close()


if __name__ == "__main__":
    main()
