"""HyperX's hyperparameters: VariBAD's (:mod:`baselines.varibad.config`, the same budget table) and the bonuses of
the authors' sparse point-robot configuration (lmzintgraf/hyperx, ``config/pointrobot/
args_pointrobot_sparse_hyperx.py``): the hyper-state novelty weighted 0.01, the reward-decoder error 0.1, both
linearly annealed to zero over the training budget; the novelty network a [256, 256] MLP to 128 outputs whose
fixed random target has its weights scaled by 10, trained with Adam at 1e-4 on batches of 128 hyper-states.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from baselines.fields import check_fields
from baselines.varibad.config import VariBADConfig, varibad_config

__all__ = ["HyperXConfig", "hyperx_config"]


@dataclass(frozen=True)
class HyperXConfig(VariBADConfig):
    """VariBAD's hyperparameters and HyperX's bonuses."""

    hyperstate_bonus: float = 0.01  # weight of the RND novelty of (s, mu, logvar)
    vae_error_bonus: float = 0.1  # weight of the reward decoder's error on the reward just observed
    anneal: bool = True  # weights times 1 - iteration / iterations
    rnd_layers: tuple[int, ...] = (256, 256)
    rnd_output: int = 128
    rnd_target_scale: float = 10.0  # the random target network's weights times this
    rnd_lr: float = 1e-4
    rnd_batch: int = 128
    rnd_updates: int = 8  # per iteration (the authors' 1: docs/measurements.md#varibad)

    def __post_init__(self) -> None:
        check_fields(self)


_SMOKE_RND = {"rnd_layers": (16,), "rnd_output": 8, "rnd_batch": 16, "rnd_updates": 1}


def hyperx_config(suite: str, budget: str, **overrides) -> HyperXConfig:
    """HyperX's hyperparameters of ``suite`` at ``budget`` (VariBAD's table; ``paper``: HyperX's frame count,
    50 ELBO x 50 decode steps per update and 10 meta-episodes per VAE batch, as the authors'), with
    ``overrides`` applied."""
    values = asdict(varibad_config(suite, budget, method="hyperx"))
    if budget == "smoke":
        values.update(_SMOKE_RND)
    if budget == "paper":
        values.update(vae_batch=10, elbo_subsample=50, decode_subsample=50)
    return replace(HyperXConfig(**values), **overrides)
