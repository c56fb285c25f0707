"""The one table of RL2 budgets and hyperparameters per family and budget (``smoke``, ``default``, ``paper``).

``smoke`` finishes in seconds (tests); ``default`` is what a user runs on a 2-core laptop; ``paper`` is the
appendix's budget (section L: 1500 iterations x 25 meta-episodes, 200 updates per iteration).
"""

from __future__ import annotations

from dataclasses import replace

import shiftbench
from baselines.rl2.recurrent_sac import SACConfig

__all__ = ["BUDGETS", "sac_config"]

BUDGETS = ("smoke", "default", "paper")

_SMOKE = SACConfig(
    num_envs=4,
    iterations=3,
    updates_per_iteration=2,
    batch_size=4,
    hidden=16,
    layers=(16,),
    warmup_iterations=1,
    eval_every=2,
    buffer_episodes=64,
)
_PAPER = SACConfig(num_envs=25, iterations=1500, updates_per_iteration=200, batch_size=32, buffer_episodes=37_500)

#: (family, budget) -> hyperparameters; families not listed use the "*" row.
_TABLE: dict[tuple[str, str], SACConfig] = {
    ("*", "smoke"): _SMOKE,
    ("*", "paper"): _PAPER,
    ("*", "default"): SACConfig(),
    ("PointNav", "default"): SACConfig(iterations=300),
    ("WindNav", "default"): SACConfig(iterations=300),
}


def sac_config(suite: str, budget: str, **overrides) -> SACConfig:
    """The recurrent-SAC hyperparameters of ``suite`` at ``budget``, with ``overrides`` applied."""
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
    family = shiftbench.suite(suite).family.name
    config = _TABLE.get((family, budget), _TABLE[("*", budget)])
    return replace(config, **overrides)
