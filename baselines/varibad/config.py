"""VariBAD's hyperparameters and its one budget table per family and budget (``smoke``, ``default``, ``paper``).

The structure and defaults follow the authors' sparse point-robot configuration (lmzintgraf/varibad,
``config/pointrobot/args_pointrobot_varibad.py``): latent 5, a 128-unit GRU over 32/16/16 embeddings of state,
action and reward, a [64, 32] reward decoder, the ELBO over the whole meta-episode with the previous posterior
as each step's prior, PPO (lr 7e-4, 2 epochs, clip 0.1, entropy 1e-3, GAE lambda 0.9) on the state and the
belief's mean and log-variance, the RL loss kept out of the encoder. ``default`` plays one whole meta-episode
per copy per iteration (256 copies), so it takes as many PPO minibatch steps and VAE steps per iteration as the
few iterations allow (64 and 10, not the authors' 8 and 3: docs/measurements.md#varibad), and subsamples the
ELBO's terms; ``paper`` is the authors' frame count (5e7) on their 16 processes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import shiftbench
from baselines.fields import check_fields
from baselines.rl2 import budget_row, family_version

__all__ = ["VariBADConfig", "varibad_config"]


@dataclass(frozen=True)
class VariBADConfig:
    """Hyperparameters of VariBAD (per-suite defaults: :func:`varibad_config`)."""

    num_envs: int = 256  # copies collecting, one meta-episode each per iteration
    iterations: int = 300
    # the belief: encoder q(m | tau_:t) and decoders
    latent_dim: int = 5
    state_embed: int = 32
    action_embed: int = 16
    reward_embed: int = 16
    gru_hidden: int = 128
    decoder_layers: tuple[int, ...] = (64, 32)
    decode_state: bool = False  # also decode s' (tasks that change the dynamics: WindNav)
    state_displacement: bool = False  # the state also holds obs_t - obs_{t-1} (a velocity left unobserved)
    vae_lr: float = 1e-3
    vae_updates: int = 10  # per iteration, after the PPO update
    vae_batch: int = 32  # meta-episodes per VAE update
    vae_buffer: int = 8192  # meta-episodes kept for the VAE (the newest)
    elbo_subsample: int | None = 40  # ELBO steps t per update (None: all T + 1)
    decode_subsample: int | None = 40  # decoded steps j per ELBO step (None: all T)
    kl_weight: float = 1.0
    # the policy pi(a | s, mu, logvar) and PPO
    embed_dim: int = 64  # the policy's state and belief embeddings (tanh)
    policy_layers: tuple[int, ...] = (128, 128, 128)
    lr: float = 7e-4
    ppo_epochs: int = 2
    minibatches: int = 64  # per epoch: 480 steps each at 256 copies x 120 steps
    clip: float = 0.1
    entropy_coef: float = 1e-3
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    gae_lambda: float = 0.9
    eval_every: int = 20  # iterations between evaluations on the train split's held-out tasks (0: never)
    torch_threads: int = 1

    def __post_init__(self) -> None:
        check_fields(self)


_SMOKE = VariBADConfig(
    num_envs=4,
    iterations=3,
    gru_hidden=16,
    decoder_layers=(16,),
    vae_updates=1,
    vae_batch=4,
    vae_buffer=64,
    elbo_subsample=8,
    decode_subsample=8,
    embed_dim=8,
    policy_layers=(16,),
    ppo_epochs=1,
    minibatches=1,
    eval_every=2,
)

#: (family, budget) -> hyperparameters; a row "<family>-v<N>" is for suites of version N only (their physics
#: changed), and families not listed use the "*" row.
_TABLE: dict[tuple[str, str], VariBADConfig] = {
    ("*", "smoke"): _SMOKE,
    ("*", "default"): VariBADConfig(),
    # WindNav v1: at 300 iterations the hover within the 0.03 radius comes and goes between evaluations, at 600
    # it holds (docs/measurements.md#varibad-windnav)
    ("WindNav-v1", "default"): VariBADConfig(iterations=600),
    ("*", "paper"): VariBADConfig(
        num_envs=16,
        minibatches=8,
        vae_updates=3,
        vae_batch=15,
        vae_buffer=10_000,
        elbo_subsample=None,
        decode_subsample=None,
    ),
}

#: Families whose tasks change the dynamics: the VAE decodes the next state too.
DYNAMICS_FAMILIES = ("WindNav",)
#: Suite versions ("<family>-v<N>") whose observation leaves out a velocity the dynamics carry (WindNav v1's point
#: mass): the policy's and the decoders' state holds the last displacement too (docs/measurements.md#varibad-windnav).
UNOBSERVED_VELOCITY = ("WindNav-v1",)
#: The authors' training frames (env steps) of the ``paper`` budget, per method.
PAPER_FRAMES = {"varibad": 50_000_000, "hyperx": 20_000_000}


def varibad_config(suite: str, budget: str, method: str = "varibad", **overrides) -> VariBADConfig:
    """VariBAD's hyperparameters of ``suite`` at ``budget``, with ``overrides`` applied (``paper``: the
    iterations of ``method``'s frame count, :data:`PAPER_FRAMES`, at one meta-episode per copy)."""
    family, config = shiftbench.suite(suite).family, budget_row(_TABLE, suite, budget)
    if family.name in DYNAMICS_FAMILIES:
        config = replace(config, decode_state=True)
    if family_version(suite) in UNOBSERVED_VELOCITY:
        config = replace(config, state_displacement=True)
    if budget == "paper":
        steps = config.num_envs * family.k * family.horizon
        config = replace(config, iterations=math.ceil(PAPER_FRAMES[method] / steps))
    return replace(config, **overrides)
