"""How closely the adversary's ``KL(p_train || q_phi)`` tracks its epsilon (Algorithm 3, steps 8-9), against one
fixed member of a family, for several settings of ``AdversaryConfig``.

    python benchmarks/adversary_kl.py reproduce/runs/diametr-PointNav-OOS-seed1 --member 0.6 --lr 0.02 0.005 0.002
    python benchmarks/adversary_kl.py reproduce/runs/diametr-PointNav-OOS-seed1 --member 0.6 --penalty 0 1 10

For each learning rate, each augmented-Lagrangian ``--penalty`` (``AdversaryConfig.penalty``) and each
``--epsilons``, a fresh :class:`diametr.adversary.GaussianAdversary` on the family's task model and active latent
dims plays ``--iterations`` meta-RL iterations of Table 4's schedule (3 PPO iterations of 100 imagined
meta-episodes of the fixed member, then the multiplier's step) and prints the KL's mean, std, min and max over the
last two thirds, the first iteration at which it reached 0.9 epsilon, and every tenth value. The member does not
learn here, so what moves the KL is the adversary alone. Out-of-support reward-model families only.
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import time

import numpy as np
import torch

from diametr.adversary import AdversaryConfig, GaussianAdversary
from diametr.family import load_family
from diametr.imagined import make_imagined_envs
from diametr.member import imagined_returns
from diametr.task_fit import load_task_model


def kl_trace(family_dir: pathlib.Path, member: float, epsilon: float, iterations: int, **adversary) -> list[float]:
    """The KL after each of ``iterations`` meta-RL iterations of the adversary against member ``member``."""
    family = load_family(family_dir)
    actor = family.agents[family.epsilons.index(member)].actor
    model, saved = load_task_model(family_dir)
    config = AdversaryConfig(**{**family.meta["config"]["adversary"], **adversary})
    q = GaussianAdversary(model.latent_dim, epsilon, config, dims=saved["active_dims"])
    probe = make_imagined_envs(family.suite, config.trajectories, model, q.sample, 1.0, seed=1, binary_reward=True)
    probe.reset(seed=1)
    kls = []
    try:
        for _ in range(iterations):
            for _ in range(config.iterations):
                z, returns = imagined_returns(probe, actor)
                q.update(z, returns)
            q.update_lambda()
            kls.append(q.kl())
    finally:
        probe.close()
    return kls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("family", type=pathlib.Path, help="an out-of-support family directory")
    parser.add_argument("--member", type=float, default=0.0, help="the epsilon of the fixed member (default 0)")
    parser.add_argument("--epsilons", type=float, nargs="+", default=[0.4, 0.8])
    parser.add_argument("--lr", type=float, nargs="+", default=[0.02], help="adversary learning rates to compare")
    parser.add_argument(
        "--penalty", type=float, nargs="+", default=[0.0], help="augmented-Lagrangian rho values (0: the paper's)"
    )
    parser.add_argument("--iterations", type=int, default=90)
    args = parser.parse_args()
    if args.iterations < 3:
        parser.error(f"--iterations must be >= 3, got {args.iterations}")
    family = load_family(args.family)
    if args.member not in family.epsilons:
        parser.error(f"--member must be one of the family's epsilons {family.epsilons}, got {args.member:g}")
    if family.meta["task_model"] not in ("structured", "vanilla"):
        parser.error(
            f"{args.family} has no reward model (task model {family.meta['task_model']!r}): out of support only"
        )
    torch.set_num_threads(1)
    for lr, penalty in itertools.product(args.lr, args.penalty):
        for epsilon in args.epsilons:
            start = time.perf_counter()
            kls = np.array(kl_trace(args.family, args.member, epsilon, args.iterations, lr=lr, penalty=penalty))
            tail = kls[len(kls) // 3 :]
            reached = np.flatnonzero(kls >= 0.9 * epsilon)
            print(
                f"lr {lr:g}, penalty {penalty:g}, epsilon {epsilon:g}: KL over the last 2/3 mean {tail.mean():.2f} "
                f"std {tail.std():.2f} min {tail.min():.2f} max {tail.max():.2f}; first >= 0.9 epsilon at iteration "
                f"{reached[0] + 1 if len(reached) else 'never'}; every 10th: {np.round(kls[::10], 2).tolist()} "
                f"({time.perf_counter() - start:.0f} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()
