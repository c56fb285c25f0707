"""How well a family's structured reward VAE places the train targets, fitted in the env's units and standardised.

    python benchmarks/reward_space.py reproduce/runs/diametr-ObjectLoc-OOS-v1-seed*

For each family directory (a reward-shift out-of-support family, ``shiftbench train diametr``'s output) this fits
the structured reward VAE (appendix A.1, eq. 11) to the family's own ``dataset.npz`` twice with its ``run.json``
config and seed: with its states in the env's units (``standardise_reward_space=False``) and in units of the
rewarded means' spread about their mean (``True``, :meth:`diametr.task_models.StructuredRewardVAE.standardise`). Per
fit, one row: its ``scale`` and learned ``sigma`` (env units), its active latent dims, the error of ``h_hat =
r^h_omega(E[z | h_bar])`` against each rewarded trajectory's ``h_bar`` (median and 90th percentile), and the tasks
(the physics' ``goal_tasks``, in task units) of the targets decoded from 4,000 draws of the prior ``z ~ N(0, I)``:
their median radius, the share within the train split's largest radius, on the test rings, and beyond; the first row
of each family gives the same for the ``h_bar`` themselves, what the decoded targets should look like. The fits
leave the family directory as it was.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

import numpy as np
import torch
from gymnasium.envs.registration import load_env_creator

import shiftbench
from diametr.config import stored_config
from diametr.family import DATASET
from diametr.task_fit import model_inputs, train_task_model
from diametr.task_models import mean_rewarded_state

DRAWS = 4000


def radii_cells(tasks: np.ndarray, train_hi: float, rings: tuple[float, float]) -> str:
    """Markdown cells for the radii of ``tasks`` ``(n, 2)``: median, share within ``train_hi``, on ``rings``,
    beyond them."""
    r = np.linalg.norm(tasks, axis=1)
    inside, beyond = np.mean(r <= train_hi), np.mean(r > rings[1])
    return f"{np.median(r):.3f} | {inside:.2f} | {1 - inside - beyond:.2f} | {beyond:.2f} |"


def report(family: pathlib.Path) -> str:
    """The table of one family directory (see the module docstring)."""
    run = json.loads((family / "run.json").read_text())
    suite = shiftbench.suite(run["suite"])
    if run["task_model"] != "structured":
        raise SystemExit(f"{family}: its task model is {run['task_model']!r}; this reads structured reward VAEs")
    physics = load_env_creator(suite.family.physics_entry_point)()
    with np.load(family / DATASET) as saved:
        data = {k: saved[k] for k in saved.files}
    h_bar = mean_rewarded_state(*model_inputs(data, suite.versioned_name, "structured"))[0]
    train_hi = suite.split("train").magnitude.hi
    rings = suite.split("test-1").magnitude.lo, suite.split(suite.split_names[-1]).magnitude.hi
    saved = stored_config(run["config"])
    lines = [
        f"{family} ({suite.versioned_name}, seed {run['seed']}; {len(h_bar)} of {len(data['rewards'])} meta-episodes "
        f"rewarded; train radius <= {train_hi}, test rings {rings[0]}-{rings[1]}):\n",
        "| fit | scale | sigma | active dims | error median | error q90 | target radius median | within train "
        "| on the rings | beyond |",
        "|---|---|---|---|---|---|---|---|---|---|",
        "| the rewarded means h_bar | | | | | | " + radii_cells(physics.goal_tasks(h_bar.numpy()), train_hi, rings),
    ]
    for standardise in (False, True):
        config = dataclasses.replace(saved, standardise_reward_space=standardise)
        model, _, dims, _ = train_task_model(data, suite.versioned_name, config, "structured", seed=run["seed"])
        with torch.no_grad():
            error = (model.decode(model.encode(h_bar)[0]) - h_bar).norm(dim=1).numpy()
            z = torch.randn(DRAWS, config.latent_dim, generator=torch.Generator().manual_seed(0))
            goals = model.latent_goal(z).numpy()
            sigma = float(torch.exp(model.log_sigma) * model.scale)
        name = "standardised" if standardise else "env units"
        lines.append(
            f"| {name} | {float(model.scale):.4f} | {sigma:.3f} | {len(dims)} | {np.median(error):.3f} | "
            f"{np.quantile(error, 0.9):.3f} | " + radii_cells(physics.goal_tasks(goals), train_hi, rings)
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("families", nargs="+", type=pathlib.Path, help="family directories (train diametr's out)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for family in args.families:
        print(report(family), end="\n\n")


if __name__ == "__main__":
    main()
