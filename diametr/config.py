"""The one table of DiAMetR budgets (``smoke``, ``default``, ``paper``): epsilons, member training, task model.

``paper`` is appendix L (Tables 3 and 4): nine epsilons per shift type, 1500 meta-RL iterations per member.
``default`` is what a 2-core laptop runs: five OOS epsilons spanning Table 3's range (0, 0.2, 0.4, 0.6, 0.8; Mid
is 0.4 as in the paper), 180 iterations per member (epsilon = 0 too) warm-started from the RL2 policy: as many as
one ``shiftbench reproduce`` of PointNav-OOS fits in its 45 minutes (see
docs/results/pointnav-oos-ablations/README.md); a family's own row changes what its physics makes too costly.
The RL2 hyperparameters of a member are its RL2 run's.
Every budget trains the members with epsilon > 0 on imagined tasks only, paid 0/1, with an isotropic ``q_phi`` on
the task model's active latent dims (the fields' notes say why).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

from baselines.rl2 import budget_row
from diametr import IMAGINED_PRIORS
from diametr.adversary import AdversaryConfig
from shiftbench.envs.base import positive_int
from shiftbench.suites import N_EMPIRICAL_TRAIN

__all__ = ["IS_EPSILONS", "OOS_EPSILONS", "DiAMetRConfig", "check_epsilons", "diametr_config", "stored_config"]

ADVERSARY_DIMS = ("active", "all")
#: ``imagined_fraction`` where tasks differ in dynamics (WindNav): the dynamics VAE is not accurate enough to train
#: on alone (docs/measurements.md#dynamics-imagined-fraction).
DYNAMICS_IMAGINED_FRACTION = 0.5
#: Table 3.
OOS_EPSILONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
IS_EPSILONS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4)


@dataclass(frozen=True)
class DiAMetRConfig:
    """Hyperparameters of one family.

    Attributes:
        epsilons: the members' KL budgets, sorted, starting at 0 (RL2 continued on the train tasks).
        member_iterations: meta-RL iterations of each member after its warm start from RL2 (epsilon = 0 too).
        imagined_fraction: share of the collecting copies that play imagined tasks (step 7's mix); the rest play
            real train tasks. 1 is Algorithm 3's step 7 out of support (the update is over ``z ~ q_phi`` only,
            whose draws near the prior are the train tasks' model), the more robust of 1 and 0.5
            (docs/measurements.md#imagined-fraction). Suites whose tasks differ in dynamics get
            :data:`DYNAMICS_IMAGINED_FRACTION` instead.
        binary_imagined_reward: imagined steps of a reward model earn 0/1 (its predicted reward thresholded at
            0.5, the navigation suites' sparse reward) rather than the predicted value
            (docs/measurements.md#binary-imagined-reward).
        latent_dim, vae_hidden: Table 3 (16; 256, 256, 256).
        init_log_sigma: initial log sigma of the reward model. Table 3 says -5; on PointNav's positions that
            leaves the reward term flat, so log 0.15 is used (docs/measurements.md#reward-vae-init-log-sigma).
        standardise_reward_space: the structured reward VAE measures its states from the train trajectories'
            rewarded means, in units of their spread (:meth:`diametr.task_models.StructuredRewardVAE.standardise`),
            rather than in the env's units; on for ObjectLoc, whose targets spread over centimetres
            (docs/measurements.md#objectloc-reward-space).
        vae_steps, vae_batch, vae_lr: Adam steps on the dataset's rewarded meta-episodes.
        dataset_episodes: meta-episodes kept from the RL2 replay buffer (appendix L keeps 1e6 / H).
        dynamics_noise_std: the dynamics VAE's likelihood scale (``StructuredDynamicsVAE``): eq. 12 as printed
            is ``1/sqrt 2``, under which the posterior collapses on WindNav's small winds
            (docs/measurements.md#dynamics-vae-noise-std).
        adversary_dims: ``"active"``: ``q_phi`` moves only the task model's active latent dims
            (:func:`diametr.task_models.active_dims`), the prior stays on the rest; ``"all"``: every dim.
        imagined_prior: the Gaussian that ``q_phi``'s KL is taken against and whose draws ``q_phi`` moves:
            ``"prior"``, eq. 10's ``p_train = N(0, I)``; ``"aggregate"``, the task model's aggregate posterior
            over the train trajectories (:meth:`diametr.task_models.LatentPrior.aggregate`), which is where
            train tasks lie when the posteriors fill only part of ``N(0, I)``, as WindNav's dynamics VAE's do
            (docs/measurements.md#aggregate-imagined-prior).
        rs_beta: Adapt-RS's threshold on ``log q^{i-1}(z)`` (appendix I: -45).
        n_train_tasks: in support, the empirical train tasks that ``q_phi`` reweights (appendix B; 200).
        adversary: q_phi and lambda (Table 4).
        snapshots: a member keeps the best of its policies after the last ``snapshots`` iterations (1: the last),
            each scored, deterministic, on the same ``snapshot_tasks`` fresh meta-episodes of the member's own
            training distribution (the real train split for epsilon = 0, ``q_phi`` otherwise), as sb3's
            ``EvalCallback`` keeps a best model; not in the paper: a member's last update can land in a trough
            that recurrent SAC climbs out of (see docs/results/pointnav-oos-ablations/README.md).
        snapshot_tasks: meta-episodes each snapshot plays.
        workers: member trainings run side by side, each a Ray task (1: one after another in this process).
    """

    epsilons: tuple[float, ...]
    member_iterations: int
    imagined_fraction: float = 1.0
    binary_imagined_reward: bool = True
    latent_dim: int = 16
    vae_hidden: tuple[int, ...] = (256, 256, 256)
    init_log_sigma: float = math.log(0.15)
    standardise_reward_space: bool = False
    vae_steps: int = 1500
    vae_batch: int = 128
    vae_lr: float = 1e-3
    dataset_episodes: int = 10_000
    dynamics_noise_std: float = 0.01
    n_train_tasks: int = N_EMPIRICAL_TRAIN
    rs_beta: float = -45.0
    adversary_dims: str = "active"
    imagined_prior: str = "prior"
    adversary: AdversaryConfig = field(default_factory=AdversaryConfig)
    snapshots: int = 10
    snapshot_tasks: int = 200
    workers: int = 2


_DEFAULT = DiAMetRConfig(epsilons=(0.0, 0.2, 0.4, 0.6, 0.8), member_iterations=180)
_PAPER = DiAMetRConfig(
    epsilons=OOS_EPSILONS, member_iterations=1500, vae_steps=20_000, dataset_episodes=1_000_000 // 60
)

#: (family, budget) -> hyperparameters, as :mod:`baselines.rl2.config`'s table: a row "<family>-v<N>" is for suites
#: of version N only, and families not listed use the "*" row.
_TABLE: dict[tuple[str, str], DiAMetRConfig] = {
    ("*", "smoke"): DiAMetRConfig(
        epsilons=(0.0, 0.4),
        member_iterations=2,
        vae_hidden=(16,),
        vae_steps=20,
        vae_batch=8,
        dataset_episodes=64,
        n_train_tasks=16,
        adversary=AdversaryConfig(iterations=1, trajectories=4, epochs=2),
        snapshots=2,
        snapshot_tasks=4,
        workers=1,
    ),
    ("*", "default"): _DEFAULT,
    # ObjectLoc: most of an epsilon > 0 member's time is MuJoCo stepping the Fetch arm through the adversary's
    # 3 x 100 imagined meta-episodes per iteration (Table 4); it plays 32 per PPO iteration, the learner's own
    # number of copies (what that changes: docs/measurements.md#objectloc-family-cost)
    ("ObjectLoc", "default"): replace(
        _DEFAULT, adversary=AdversaryConfig(trajectories=32), standardise_reward_space=True
    ),
    ("*", "paper"): _PAPER,
    ("ObjectLoc", "paper"): replace(_PAPER, standardise_reward_space=True),
}


def check_epsilons(epsilons) -> tuple[float, ...]:
    """``epsilons`` as a tuple if they are finite, >= 0, strictly increasing and start at 0; else a ValueError."""
    try:
        values = tuple(float(e) for e in epsilons)
    except (TypeError, ValueError):
        raise ValueError(f"epsilons must be a list of numbers, got {epsilons!r}") from None
    if not values:
        raise ValueError("epsilons must not be empty")
    bad = [e for e in values if not math.isfinite(e) or e < 0]
    if bad:
        raise ValueError(f"epsilons must be finite numbers >= 0, got {bad[0]!r} in {list(values)}")
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise ValueError(f"epsilons must be strictly increasing, got {list(values)}")
    if values[0] != 0.0:
        raise ValueError(f"epsilons must start at 0 (the RL2 member), got {list(values)}")
    return values


def stored_config(fields: dict) -> DiAMetRConfig:
    """The config a family saved as a dict (``run.json``, ``task_model.json``: :func:`dataclasses.asdict`); fields
    it predates take their defaults."""
    return DiAMetRConfig(**{**fields, "adversary": AdversaryConfig(**fields["adversary"])})


def diametr_config(suite: str, budget: str, **overrides) -> DiAMetRConfig:
    """The family hyperparameters of ``suite`` at ``budget``; in-support suites use Table 3's IS epsilons, and
    dynamics-shift suites keep half the copies on real train tasks (:data:`DYNAMICS_IMAGINED_FRACTION`)."""
    import shiftbench

    config = budget_row(_TABLE, suite, budget)
    s = shiftbench.suite(suite)
    if s.support == "IS" and budget != "smoke":
        scale = 0.5  # Table 3: the IS epsilons are half the OOS ones
        config = replace(config, epsilons=tuple(e * scale for e in config.epsilons))
    if s.family.shifts == "dynamics":
        config = replace(config, imagined_fraction=DYNAMICS_IMAGINED_FRACTION)
    config = replace(config, **overrides)
    check_epsilons(config.epsilons)
    for name in ("member_iterations", "snapshots", "snapshot_tasks"):
        positive_int(name, getattr(config, name))
    if config.adversary_dims not in ADVERSARY_DIMS:
        raise ValueError(f"adversary_dims must be one of {', '.join(ADVERSARY_DIMS)}, got {config.adversary_dims!r}")
    if config.imagined_prior not in IMAGINED_PRIORS:
        raise ValueError(f"imagined_prior must be one of {', '.join(IMAGINED_PRIORS)}, got {config.imagined_prior!r}")
    if s.support == "IS" and config.imagined_prior != "prior":
        raise ValueError(
            f"imagined_prior {config.imagined_prior!r} applies out of support only: {s.versioned_name}'s members "
            "reweight train tasks and imagine none (appendix B)"
        )
    return config
