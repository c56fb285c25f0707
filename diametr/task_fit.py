"""Stages 1-2 of a family out of support (Algorithm 3, steps 2-3): the RL2 run's meta-episodes, and the task model
fitted to them (appendix A: eq. 11's structured reward VAE, its vanilla ablation of Fig. 8, eq. 12's dynamics VAE).

Which task model a family learns is its variant (:func:`resolve_variant`): in support none is learned, the
adversary reweights the empirical train tasks (appendix B).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any

import numpy as np
import torch
from gymnasium.envs.registration import load_env_creator

import shiftbench
from diametr import TASK_MODELS, rejection
from diametr.config import DiAMetRConfig, stored_config
from diametr.family import TASK_MODEL, FamilyError, load_family_checkpoint, load_rl2_learner
from diametr.task_models import (
    LatentPrior,
    StructuredDynamicsVAE,
    StructuredRewardVAE,
    VanillaRewardVAE,
    active_dims,
    mean_rewarded_state,
)
from shiftbench.envs.base import NavPhysics
from shiftbench.io import atomic_write
from shiftbench.suites import stored_suite

__all__ = [
    "REWEIGHTING",
    "TASK_MODELS",
    "extract_dataset",
    "imagined_prior",
    "latent_summary",
    "load_task_model",
    "make_task_model",
    "model_inputs",
    "resolve_variant",
    "reward_dims",
    "task_model_state",
    "task_models_of",
    "train_task_model",
]

#: The task model of in-support families: none, the adversary reweights train tasks (appendix B).
REWEIGHTING = "reweighting"
TaskModel = StructuredRewardVAE | VanillaRewardVAE | StructuredDynamicsVAE
#: Trajectories :func:`train_task_model` reads the active latent dims over.
ACTIVE_DIMS_TRAJECTORIES = 4096
#: Steps between two losses kept by :func:`train_task_model`.
LOSS_EVERY = 50


def extract_dataset(rl2_run: str | os.PathLike, path: str | os.PathLike, max_episodes: int) -> dict[str, np.ndarray]:
    """Stage 1: ``max_episodes`` meta-episodes of the RL2 run saved to ``path`` (npz): the newest of recurrent
    SAC's replay buffer, or RecurrentPPO's policy played afresh (:meth:`~baselines.learner.Learner.dataset`).

    Returns:
        ``obs (N, T+1, meta_obs_dim)``, ``actions (N, T, A)``, ``rewards (N, T)``, ``mask (N, T)``.
    """
    learner = load_rl2_learner(rl2_run)
    data = learner.dataset(max_episodes)
    learner.close()
    atomic_write(pathlib.Path(path), lambda f: np.savez_compressed(f, **data))
    return data


def reward_dims(suite: str) -> tuple[int, ...]:
    """The observation entries a reward model of ``suite`` sees (:attr:`shiftbench.suites.Family.reward_dims`);
    a :class:`FamilyError` names a suite whose env declares none."""
    s = shiftbench.suite(suite)
    dims = s.family.reward_dims
    if not dims:
        raise FamilyError(
            f"{s.versioned_name} declares no reward space (reward_dims of its env {s.family.entry_point}: the "
            "observation entries its reward depends on), so no reward model can place its tasks"
        )
    return tuple(dims)


def _physics(suite: str):
    """The suite's batched physics with its defaults (:class:`shiftbench.envs.base.BatchedPhysics`)."""
    return load_env_creator(shiftbench.suite(suite).family.physics_entry_point)()


def observed_states(suite: str, positions: np.ndarray) -> np.ndarray:
    """The physics' state at every step of trajectories of positions ``(N, T+1, 2)``, as an observer of them
    reconstructs it (:meth:`~shiftbench.envs.base.NavPhysics.observed_state`: the position, and on WindNav v1 the
    velocity, the last displacement), ``(N, T+1, state_dim)`` float32. Each trajectory starts at rest."""
    n, steps, _ = positions.shape
    previous = np.concatenate([positions[:, :1], positions[:, :-1]], axis=1)  # at rest at t = 0
    flat = _physics(suite).observed_state(positions.reshape(-1, 2), previous.reshape(-1, 2))
    return np.ascontiguousarray(flat.reshape(n, steps, -1), dtype=np.float32)


def task_models_of(suite: str) -> tuple[str, ...]:
    """The task models an out-of-support family of ``suite`` can learn, the default first: the structured
    reward VAE (A.1) or its vanilla ablation where tasks differ in reward, the dynamics VAE (A.2) where they
    differ in dynamics."""
    return ("dynamics",) if shiftbench.suite(suite).family.shifts == "dynamics" else ("structured", "vanilla")


def resolve_variant(suite: str, task_model: str | None, rejection_sampling: bool = False) -> str:
    """The task model a family of ``suite`` learns (``None``: the suite's default), checked with the Adapt-RS
    switch; a :class:`FamilyError` names what does not apply (cheap: ``shiftbench reproduce`` calls it first)."""
    s = shiftbench.suite(suite)
    entry = s.family.physics_entry_point
    if entry is None:
        raise FamilyError(
            f"DiAMetR's members train on a native vector env, whose batched physics plays their tasks; "
            f"{s.versioned_name} has none yet (its env steps one simulator per copy), so it has no family"
        )
    if s.family.shifts == "dynamics" and not issubclass(load_env_creator(entry), NavPhysics):
        raise FamilyError(f"the dynamics VAE's imagined steps are played by a 2-D navigation physics; not {suite}")
    if rejection_sampling and not rejection.applies_to(s.versioned_name):
        raise FamilyError(
            f"Adapt-RS (rejection sampling, appendix I) is built for {rejection.APPLIES_TO}; not {s.versioned_name}"
        )
    if s.support == "IS":
        if task_model not in (None, REWEIGHTING):
            raise FamilyError(
                f"{s.versioned_name} is an in-support suite: its adversary reweights train tasks and learns no task "
                f"model (appendix B), so task model {task_model!r} does not apply"
            )
        return REWEIGHTING
    models = task_models_of(s.versioned_name)
    if task_model is None:
        task_model = models[0]
    if task_model not in models:
        raise FamilyError(f"task model for {s.versioned_name} must be one of {', '.join(models)}, got {task_model!r}")
    if task_model != "dynamics":
        reward_dims(s.versioned_name)
    return task_model


def make_task_model(kind: str, suite: str, config: DiAMetRConfig) -> TaskModel:
    """A fresh task model of ``kind`` (one of :data:`TASK_MODELS`) for ``suite``, sized by ``config``."""
    if kind == "dynamics":
        family = shiftbench.suite(suite).family
        return StructuredDynamicsVAE(
            _physics(suite).state_dim,
            family.action_dim,
            config.latent_dim,
            config.vae_hidden,
            config.dynamics_noise_std,
        )
    if kind == "structured":
        return StructuredRewardVAE(
            len(reward_dims(suite)), config.latent_dim, config.vae_hidden, init_log_sigma=config.init_log_sigma
        )
    if kind == "vanilla":
        return VanillaRewardVAE(len(reward_dims(suite)), config.latent_dim, config.vae_hidden)
    raise FamilyError(f"task model must be one of {', '.join(TASK_MODELS)}, got {kind!r}")


def model_inputs(data: dict[str, np.ndarray], suite: str, kind: str) -> tuple[torch.Tensor, ...]:
    """What a task model of ``kind`` fits to in ``data`` (a family's dataset), one row per usable meta-episode (see
    :func:`train_task_model`): a reward model's ``(states (B, T, d), rewards (B, T))``, the structured one's only
    of meta-episodes that earned a reward; the dynamics model's ``(states (B, T+1, state_dim), actions)``."""
    if kind == "dynamics":
        family = shiftbench.suite(suite).family
        if family.k != 1:
            raise FamilyError(f"the dynamics VAE needs one inner episode per meta-episode; {suite} has more")
        full = data["mask"].all(1)  # whole trajectories only
        states = torch.from_numpy(observed_states(suite, data["obs"][full, :, : family.obs_dim]))
        actions = torch.from_numpy(data["actions"][full])
        return states, torch.cat([actions, torch.zeros_like(actions[:, :1])], dim=1)
    states = torch.from_numpy(np.ascontiguousarray(data["obs"][:, 1:, list(reward_dims(suite))]))
    rewards = torch.from_numpy(data["rewards"] * data["mask"])
    if kind == "structured":  # eq. 11 needs a rewarded state; meta-episodes without a reward carry no h_bar
        keep = rewards.sum(1) > 0
        states, rewards = states[keep], rewards[keep]
    return states, rewards


def train_task_model(
    data: dict[str, np.ndarray], suite: str, config: DiAMetRConfig, kind: str = "structured", seed: int = 0
) -> tuple[torch.nn.Module, list[float], list[int], LatentPrior]:
    """Stage 2: fit the task model to the dataset's meta-episodes (eq. 11 for ``structured``, eq. 12 for
    ``dynamics``) with Adam, ``config.vae_steps`` minibatches of ``config.vae_batch``.

    A reward model sees the observations' reward entries after each step (``obs[:, 1:, reward_dims]``, where the
    reward was earned: :func:`reward_dims`) and the rewards; the dynamics model sees every state as
    :func:`observed_states` reconstructs it from the positions ``obs[:, :, :obs_dim]`` (``(N, T+1, state_dim)``: eq.
    12's ``s`` must be Markov, which on WindNav v1 needs the velocity) and the action taken in it (the last state's
    is a zero pad that no transition uses).
    Its suites have one inner episode per meta-episode, so no transition crosses an inner reset.

    Returns:
        The trained model (eval mode), its loss every :data:`LOSS_EVERY` steps (and the last), its active
        latent dims (:func:`diametr.task_models.active_dims`) and its aggregate posterior
        (:meth:`LatentPrior.aggregate <diametr.task_models.LatentPrior.aggregate>`), both over up to
        :data:`ACTIVE_DIMS_TRAJECTORIES` of the dataset's trajectories.
    """
    torch.manual_seed(seed)
    inputs = model_inputs(data, suite, kind)
    n = len(inputs[0])
    if n == 0:
        raise FamilyError(
            f"the RL2 dataset holds no meta-episode the {kind} task model can learn from (none rewarded, or none "
            "whole): it cannot be fitted"
        )
    model = make_task_model(kind, suite, config)
    if kind == "structured" and config.standardise_reward_space:
        model.standardise(mean_rewarded_state(*inputs)[0])
    opt = torch.optim.Adam(model.parameters(), lr=config.vae_lr)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    for step in range(config.vae_steps):
        idx = torch.randint(n, (min(config.vae_batch, n),), generator=gen)
        loss = model.loss(*(x[idx] for x in inputs))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % LOSS_EVERY == 0 or step == config.vae_steps - 1:
            losses.append(float(loss.detach()))
    model.eval()
    return model, losses, *_latent_summary(model, inputs)


def _latent_summary(model: TaskModel, inputs: tuple[torch.Tensor, ...]) -> tuple[list[int], LatentPrior]:
    with torch.no_grad():
        mu, log_var = model.posterior(*(x[:ACTIVE_DIMS_TRAJECTORIES] for x in inputs))
    dims = active_dims(mu)
    return dims, LatentPrior.aggregate(mu, log_var, dims)


def latent_summary(
    model: TaskModel, data: dict[str, np.ndarray], suite: str, kind: str
) -> tuple[list[int], LatentPrior]:
    """A fitted task model's active latent dims (:func:`diametr.task_models.active_dims`) and aggregate posterior
    (:meth:`LatentPrior.aggregate <diametr.task_models.LatentPrior.aggregate>`) over up to
    :data:`ACTIVE_DIMS_TRAJECTORIES` of ``data``'s meta-episodes (a family's ``dataset.npz``), as
    :func:`train_task_model` returns them."""
    return _latent_summary(model, model_inputs(data, suite, kind))


def task_model_state(
    model: torch.nn.Module,
    kind: str,
    suite: str,
    config: DiAMetRConfig,
    losses: list[float],
    dims: list[int],
    aggregate: LatentPrior,
) -> dict[str, Any]:
    """What ``task_model.json`` holds: the model's kind, suite, config and weights, its losses, active dims and
    aggregate posterior."""
    return {
        "kind": kind,
        "suite": suite,
        "config": dataclasses.asdict(config),
        "state": model.state_dict(),
        "losses": losses,
        "active_dims": dims,
        "aggregate_posterior": aggregate.state(),
    }


def imagined_prior(saved: dict[str, Any]) -> LatentPrior:
    """The Gaussian the members of a family draw their imagined latents relative to (its config's
    ``imagined_prior``, a field the family's ``task_model.json`` holds, as :func:`load_task_model` returns it):
    ``N(0, I)``, or the aggregate posterior saved with the task model; a :class:`FamilyError` for a task model
    saved without one."""
    config = saved["config"]
    if config.get("imagined_prior", "prior") == "prior":  # families written before the field: the prior
        return LatentPrior.standard(int(config["latent_dim"]))
    if "aggregate_posterior" not in saved:
        raise FamilyError(
            "imagined_prior 'aggregate' needs the aggregate posterior saved with the task model, and this family's "
            "task model was fitted before it was saved: fit the task model again (a new family directory)"
        )
    return LatentPrior(**saved["aggregate_posterior"])


def load_task_model(family_dir: pathlib.Path) -> tuple[torch.nn.Module, dict[str, Any]]:
    """A family's fitted task model (eval mode) and what ``task_model.json`` holds beside it (``active_dims`` ...)."""
    saved = load_family_checkpoint(pathlib.Path(family_dir) / TASK_MODEL)
    config = stored_config(saved["config"])
    model = make_task_model(saved["kind"], stored_suite(saved["suite"]).versioned_name, config)
    # a reward VAE's state without ``offset`` and ``scale`` is in the env's units: their defaults, 0 and 1
    defaults = {k: v for k, v in model.state_dict().items() if k in ("offset", "scale")}
    model.load_state_dict({**defaults, **saved["state"]})
    return model.eval(), saved
