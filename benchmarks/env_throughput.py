"""Env steps per second of every family with an env, side by side.

    python benchmarks/env_throughput.py [--num-envs 256] [--mujoco-num-envs 64] [--repeats 5] [--seconds 2]
                                        [--mujoco-workers 2] [--families PointNav,WheeledNav,...]

2-D navigation families (numpy physics): each repeat times the native vector env and Gymnasium's
``SyncVectorEnv`` back to back on the same pre-drawn actions (so machine noise hits both alike); the table gives
the median steps/s over the repeats and the median of the per-repeat ratios.

MuJoCo families, timed the same way within each repeat: one meta-episode env alone; ``vectorization_mode="sync"``
and, where the family has one, the batched native vector env (``vector_entry_point``) with ``--mujoco-num-envs``
copies; ``vectorization_mode="async"`` with ``--mujoco-workers`` processes; and the physics alone (``mj_step`` x
frame skip on one ``MjData`` with random controls, no Python env: the limit of one core). Ratios: batched over
async, and batched over physics alone times the batched env's thread count.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import shiftbench
from shiftbench.envs.base import NavPhysics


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


def physics_alone(env_id: str, frame_skip: int, seconds: float) -> float:
    """Env steps per second of the family's MuJoCo model alone: ``mj_step`` x ``frame_skip`` on one ``MjData``,
    from the start state of the env's batched physics where it has one (a Fetch arm with its mocap held at the
    gripper's start pose, where the weld holds it still)."""
    import mujoco

    from shiftbench.envs.fetch import FetchPhysics

    env = gym.make(env_id, meta_episode=False).unwrapped
    model, data = env.model, mujoco.MjData(env.model)
    controls = np.random.default_rng(0).uniform(-1, 1, (256, model.nu))
    physics = getattr(env, "physics", None)
    if physics is None:
        mujoco.mj_forward(model, data)
    else:
        start = physics.initial_state(np.zeros((1, 2)), [np.random.default_rng(0)])  # a random start draws from it
        physics.set_state(data, start[0])
        if isinstance(physics, FetchPhysics):
            data.mocap_pos[0], data.mocap_quat[0] = np.split(
                physics.controls(start, np.zeros((1, physics.action_dim)))[0], [3]
            )
    steps, start = 0, time.perf_counter()
    while True:
        for ctrl in controls:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=frame_skip)
        steps += len(controls)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            env.close()
            return steps / elapsed


def _is_nav(s: shiftbench.Suite) -> bool:
    from gymnasium.envs.registration import load_env_creator

    entry = s.family.physics_entry_point
    return entry is not None and issubclass(load_env_creator(entry), NavPhysics)


def nav_table(args: argparse.Namespace, families: set[str]) -> None:
    print(f"{'suite':<14} {'num_envs':>8} {'native steps/s':>15} {'sync steps/s':>13} {'ratio':>7}")
    for s in shiftbench.suites():
        if not _is_nav(s) or s.support != "OOS" or s.family.name not in families:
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


def mujoco_table(args: argparse.Namespace, families: set[str]) -> None:
    n, workers = args.mujoco_num_envs, args.mujoco_workers
    header = ["single", f"sync x{n}", f"async x{workers}", f"batched x{n}", "physics", "batched/async", "b/(p*thr)"]
    print(f"\n{'family':<12} {'threads':>7} " + " ".join(f"{h:>13}" for h in header))
    first_of_family = {}  # one suite per MuJoCo family: its splits share the physics
    for s in shiftbench.suites():
        if s.has_env and not _is_nav(s) and s.family.name in families:
            first_of_family.setdefault(s.family.name, s)
    for s in first_of_family.values():
        dim = s.family.action_dim
        actions = np.random.default_rng(0).uniform(-1, 1, (200, n, dim)).astype(np.float32)
        envs = {
            "single": (gym.vector.SyncVectorEnv([lambda s=s: gym.make(s.env_id)]), actions[:, :1]),
            "sync": (gym.make_vec(s.env_id, num_envs=n, vectorization_mode="sync"), actions[:20]),
            "async": (gym.make_vec(s.env_id, num_envs=workers, vectorization_mode="async"), actions[:, :workers]),
        }
        if s.family.physics_entry_point is not None:
            batched = gym.make_vec(s.env_id, num_envs=n, vectorization_mode="vector_entry_point")
            envs["batched"] = (batched, actions)
        rates: dict[str, list[float]] = {key: [] for key in [*envs, "physics"]}
        for _ in range(args.repeats):
            for key, (env, acts) in envs.items():
                rates[key].append(steps_per_second(env, acts, args.seconds))
            rates["physics"].append(physics_alone(s.env_id, s.family.frame_skip, args.seconds))
        for env, _ in envs.values():
            env.close()
        median = {key: statistics.median(values) for key, values in rates.items()}
        threads = envs["batched"][0].unwrapped.physics.num_threads if "batched" in envs else 0
        cells = [f"{median[k]:>13,.0f}" if k in median else f"{'-':>13}" for k in ("single", "sync", "async")]
        cells.append(f"{median['batched']:>13,.0f}" if "batched" in median else f"{'-':>13}")
        cells.append(f"{median['physics']:>13,.0f}")
        if "batched" in rates:
            over_async = statistics.median(b / a for b, a in zip(rates["batched"], rates["async"], strict=True))
            limit = statistics.median(
                b / (p * threads) for b, p in zip(rates["batched"], rates["physics"], strict=True)
            )
            cells += [f"{over_async:>12.1f}x", f"{limit:>12.2f}x"]
        else:
            cells += [f"{'-':>13}", f"{'-':>13}"]
        print(f"{s.family.name:<12} {threads or '-':>7} " + " ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=256, help="copies of the 2-D navigation envs")
    parser.add_argument("--mujoco-num-envs", type=int, default=64, help="copies of the sync and batched MuJoCo envs")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=2.0, help="minimum timing window per measurement")
    parser.add_argument("--mujoco-workers", type=int, default=2, help="copies (processes) of the async MuJoCo env")
    parser.add_argument("--families", default=None, help="comma-separated family names (default: all)")
    args = parser.parse_args()
    every = {s.family.name for s in shiftbench.suites() if s.has_env}
    families = every if args.families is None else set(args.families.split(","))
    if not families <= every:
        parser.error(f"--families must name families of {', '.join(sorted(every))}, got {args.families}")
    nav_table(args, families)
    mujoco_table(args, families)


if __name__ == "__main__":
    main()
