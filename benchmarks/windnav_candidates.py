"""RL2 on a WindNav-v1 physics candidate: how the measurements behind WindNav v1's defaults were taken.

    python benchmarks/windnav_candidates.py --thrust 0.15 --drag 0.2 --radius 0.03 --seed 100 --iterations 1200 \
        --out runs/candidate

Trains recurrent SAC (RL2, default hyperparameters but ``--iterations``) on WindNav-OOS-v1 with the physics
defaults replaced by the candidate's (in this process only), then prints one JSON line: the deterministic score of
RL2 (unadapted) and of the oracle (told the wind) on each split's 100 held-out tasks, and the minutes it took.
Choose candidates on seeds 100 and up (docs/measurements.md#windnav-v1).
"""

from __future__ import annotations

import argparse
import json
import time

from shiftbench.envs.wind_nav import WindNavV1Env, WindNavV1Physics


def use_physics(thrust: float, drag: float, radius: float) -> None:
    """Make ``(thrust, drag, goal_radius)`` the v1 env's and physics' defaults in this process."""
    for cls, first in ((WindNavV1Physics, 0), (WindNavV1Env, 2)):  # the env's first two are the distribution, mode
        defaults = list(cls.__init__.__defaults__)
        defaults[first : first + 3] = [thrust, drag, radius]
        cls.__init__.__defaults__ = tuple(defaults)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--thrust", type=float, default=0.15)
    parser.add_argument("--drag", type=float, default=0.2)
    parser.add_argument("--radius", type=float, default=0.03)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--iterations", type=int, default=1200)
    parser.add_argument("--out", required=True, help="the run directory (must not exist)")
    args = parser.parse_args()
    use_physics(args.thrust, args.drag, args.radius)

    import shiftbench
    from baselines.runs import evaluate, train_run
    from baselines.scripted import Oracle

    suite = shiftbench.suite("WindNav-OOS-v1")
    start = time.perf_counter()
    learner = train_run(suite.versioned_name, args.out, seed=args.seed, iterations=args.iterations, progress=True)
    scores = {}
    for name, agent in (("rl2", learner.agent()), ("oracle", Oracle(suite.versioned_name))):
        scores[name] = {sp: evaluate(agent, suite.versioned_name, sp)["eval/score"] for sp in suite.split_names}
    minutes = round((time.perf_counter() - start) / 60, 1)
    print(json.dumps({**vars(args), "minutes": minutes, **scores}))


if __name__ == "__main__":
    main()
