"""The one table of RL2 budgets and hyperparameters per family and budget (``smoke``, ``default``, ``paper``).

``smoke`` finishes in seconds (tests); ``default`` is what a user runs on a 2-core laptop; ``paper`` is the
appendix's budget (section L: 1500 iterations x 25 meta-episodes, 200 updates per iteration).
"""

from __future__ import annotations

from dataclasses import replace

from baselines.rl2 import BACKBONES, budget_row
from baselines.rl2.ppo import PPOConfig
from baselines.rl2.recurrent_sac import SACConfig

__all__ = ["backbone_config", "ppo_config", "sac_config"]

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

#: (family, budget) -> hyperparameters; a row "<family>-v<N>" is for suites of version N only (their physics
#: changed), and families not listed use the "*" row.
_TABLE: dict[tuple[str, str], SACConfig] = {
    ("*", "smoke"): _SMOKE,
    ("*", "paper"): _PAPER,
    ("*", "default"): SACConfig(),
    # PointNav: about 1.5M env steps; updates sample the newest 50 iterations' meta-episodes, with which the
    # second inner episode gains on the first (docs/measurements.md#rl2-replay-window)
    ("PointNav", "default"): SACConfig(iterations=400, replay_window=1_600),
    ("WindNav", "default"): SACConfig(iterations=300),
    # WheeledNav: PointNav's row (its task units and step length are PointNav's); twice the iterations or the
    # updates gain 2-3 points on train at twice the time, what two seeds differ by
    # (docs/measurements.md#wheelednav-rl2)
    ("WheeledNav", "default"): SACConfig(iterations=400, replay_window=1_600),
    # ObjectLoc: PointNav's row, 600 iterations and an initial entropy temperature of 0.01: at the default's 0.1
    # the entropy bonus outweighs the sparse touch reward and the policy stays near uniform
    # (docs/measurements.md#objectloc-rl2)
    ("ObjectLoc", "default"): SACConfig(iterations=600, replay_window=1_600, init_alpha=0.01),
    # WindNav v1: RL2 needs about four times v0's iterations to hover on the train winds within the smaller
    # radius (docs/measurements.md#windnav-v1)
    ("WindNav-v1", "default"): SACConfig(iterations=1200),
}


def sac_config(suite: str, budget: str, **overrides) -> SACConfig:
    """The recurrent-SAC hyperparameters of ``suite`` at ``budget``, with ``overrides`` applied."""
    return replace(budget_row(_TABLE, suite, budget), **overrides)


_PPO_TABLE: dict[tuple[str, str], PPOConfig] = {
    ("*", "smoke"): PPOConfig(
        num_envs=4, total_timesteps=960, n_steps=120, batch_size=240, n_epochs=1, lstm_hidden_size=8, net_arch=(8,)
    ),
    ("*", "default"): PPOConfig(),
    # the appendix's 1500 iterations x 25 meta-episodes (of 120 steps on PointNav)
    ("*", "paper"): PPOConfig(num_envs=25, total_timesteps=1500 * 25 * 120, batch_size=3000),
}


def ppo_config(suite: str, budget: str, **overrides) -> PPOConfig:
    """The RecurrentPPO hyperparameters of ``suite`` at ``budget``, with ``overrides`` applied."""
    return replace(budget_row(_PPO_TABLE, suite, budget), **overrides)


def backbone_config(backbone: str, suite: str, budget: str, **overrides) -> SACConfig | PPOConfig:
    """The hyperparameters of RL2's ``backbone`` (``"sac"`` or ``"ppo"``)."""
    if backbone not in BACKBONES:
        raise ValueError(f"backbone must be one of {', '.join(BACKBONES)}, got {backbone!r}")
    return (sac_config if backbone == "sac" else ppo_config)(suite, budget, **overrides)
