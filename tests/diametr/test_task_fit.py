"""Stages 1-2 out of support: the RL2 dataset, the task model fitted to it, and which task model a family learns."""

import dataclasses

import numpy as np
import pytest
import torch

from baselines.checkpoint import load_checkpoint
from diametr import task_fit
from diametr.config import diametr_config
from diametr.family import FamilyError
from diametr.task_fit import (
    REWEIGHTING,
    extract_dataset,
    imagined_prior,
    load_task_model,
    resolve_variant,
    reward_dims,
    task_models_of,
    train_task_model,
)
from diametr.task_models import StructuredRewardVAE, mean_rewarded_state


def test_each_suite_resolves_to_its_task_model_and_refuses_the_others():
    assert resolve_variant("PointNav-OOS", None) == task_models_of("PointNav-OOS")[0] == "structured"
    assert resolve_variant("PointNav-OOS", "vanilla", rejection_sampling=True) == "vanilla"
    assert resolve_variant("WindNav-OOS", None) == "dynamics"  # tasks differ in dynamics: appendix A.2
    assert resolve_variant("PointNav-IS", None) == resolve_variant("PointNav-IS", REWEIGHTING) == REWEIGHTING
    with pytest.raises(FamilyError, match="task model for PointNav-OOS-v0 must be one of structured, vanilla"):
        resolve_variant("PointNav-OOS", "dynamics")
    with pytest.raises(FamilyError, match="Adapt-RS .* reward-shift OOS suites; not WindNav-OOS"):
        resolve_variant("WindNav-OOS", None, rejection_sampling=True)
    with pytest.raises(FamilyError, match="BlockPush-OOS-v0 has none yet"):  # no batched physics to play its tasks
        resolve_variant("BlockPush-OOS-v0", None)
    assert resolve_variant("ObjectLoc-OOS", None) == "structured"  # v1's batched physics plays its members' tasks
    assert resolve_variant("ObjectLoc-IS", None) == REWEIGHTING
    with pytest.raises(FamilyError, match="ObjectLoc-OOS-v0 has none yet"):
        resolve_variant("ObjectLoc-OOS-v0", None)
    assert resolve_variant("BlockPush-OOS", None) == "structured"  # the block's target: not placed at the start
    assert reward_dims("BlockPush-OOS") == (6, 7)


def test_the_mujoco_navigation_suites_resolve_as_the_2d_ones_do():
    assert resolve_variant("WheeledNav-OOS", None) == resolve_variant("AntNav-OOS", None) == "structured"
    assert resolve_variant("WheeledNav-OOS", "vanilla") == "vanilla"
    assert resolve_variant("WheeledNav-IS", None) == resolve_variant("DenseAntNav-IS", None) == REWEIGHTING
    assert reward_dims("WheeledNav-OOS") == reward_dims("AntNav-OOS") == (0, 1)  # the chassis', the torso's x, y


def test_a_suite_that_declares_no_reward_space_gets_no_reward_model(monkeypatch):
    from shiftbench.envs.wheeled_nav import WheeledNavEnv

    monkeypatch.setattr(WheeledNavEnv, "reward_dims", None)
    with pytest.raises(FamilyError, match=r"WheeledNav-OOS-v0 declares no reward space \(reward_dims of its env"):
        resolve_variant("WheeledNav-OOS", None)
    assert resolve_variant("WheeledNav-IS", None) == REWEIGHTING  # reweighting train tasks needs none


def wheeled_dataset(n=64, steps=120, seed=0):
    """A WheeledNav RL2 dataset of random chassis positions, paid within 0.2 of each meta-episode's target."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-0.5, 0.5, (n, steps + 1, 16)).astype(np.float32)  # meta-observations: 12 + 2 + 1 + 1
    targets = rng.uniform(-0.4, 0.4, (n, 1, 2))
    rewards = (np.linalg.norm(obs[:, 1:, :2] - targets, axis=-1) < 0.2).astype(np.float32)
    return {
        "obs": obs,
        "actions": np.zeros((n, steps, 2), np.float32),
        "rewards": rewards,
        "mask": np.ones_like(rewards),
    }


def test_a_reward_model_sees_the_suites_reward_entries_of_the_observation():
    """WheeledNav's observation is 12 numbers; its reward model places targets in the chassis' (x, y)."""
    data = wheeled_dataset()
    config = diametr_config("WheeledNav-OOS", "smoke")
    model, losses, *_ = train_task_model(data, "WheeledNav-OOS", config, "structured", seed=0)
    assert model.encoder[0].in_features == 2 and model.decode(torch.zeros(1, config.latent_dim)).shape == (1, 2)
    assert np.isfinite(losses).all()


def test_the_reward_space_is_measured_from_the_rewarded_means_where_the_config_says(monkeypatch, tmp_path):
    data = wheeled_dataset()
    states, rewards = torch.from_numpy(data["obs"][:, 1:, :2]), torch.from_numpy(data["rewards"])
    h_bar, rewarded = mean_rewarded_state(states, rewards)
    config = diametr_config("WheeledNav-OOS", "smoke", standardise_reward_space=True)
    model = train_task_model(data, "WheeledNav-OOS", config, "structured", seed=0)[0]
    assert torch.allclose(model.offset, h_bar[rewarded].mean(0))
    assert torch.allclose(model.scale, h_bar[rewarded].var(0).mean().sqrt())
    with torch.no_grad():  # states go in and targets come out in the env's units
        assert model.decode(torch.zeros(1, config.latent_dim)).abs().max() < 1.0
    raw = train_task_model(data, "WheeledNav-OOS", diametr_config("WheeledNav-OOS", "smoke"), "structured")[0]
    assert raw.offset.tolist() == [0.0, 0.0] and float(raw.scale) == 1.0
    # a task model whose state has no offset or scale loads in the env's units
    saved = {"kind": "structured", "suite": "WheeledNav-OOS-v0", "config": dataclasses.asdict(config)}
    state = {k: v for k, v in model.state_dict().items() if k not in ("offset", "scale")}
    monkeypatch.setattr(task_fit, "load_family_checkpoint", lambda path: {**saved, "state": state})
    loaded, _ = load_task_model(tmp_path)
    assert float(loaded.scale) == 1.0 and torch.equal(loaded.decoder[0].weight, model.decoder[0].weight)


def test_the_task_model_is_fitted_to_the_rl2_runs_newest_meta_episodes(rl2_run, tmp_path):
    config = diametr_config("PointNav-OOS", "smoke")
    data = extract_dataset(rl2_run, tmp_path / "dataset.npz", max_episodes=8)  # the smoke buffer holds more
    assert data["obs"].shape == (8, 121, 6) and data["actions"].shape == (8, 120, 2)
    assert data["rewards"].shape == data["mask"].shape == (8, 120)
    with np.load(tmp_path / "dataset.npz") as saved:
        assert all(np.array_equal(saved[k], data[k]) for k in data)
    model, losses, dims, aggregate = train_task_model(data, "PointNav-OOS", config, "structured", seed=0)
    assert isinstance(model, StructuredRewardVAE) and not model.training
    assert len(losses) == len(range(0, config.vae_steps, 50)) + 1 and np.isfinite(losses).all()  # every 50, the last
    assert dims and set(dims) <= set(range(config.latent_dim))
    states, rewards = torch.from_numpy(data["obs"][:, 1:, :2]), torch.from_numpy(data["rewards"] * data["mask"])
    with torch.no_grad():
        mu, _ = model.posterior(states, rewards)
    assert aggregate.mean == pytest.approx(mu.double().mean(0).numpy(), abs=1e-6)  # the posteriors' mean
    again = train_task_model(data, "PointNav-OOS", config, "structured", seed=0)
    assert again[1] == losses and all(
        torch.equal(a, b) for a, b in zip(model.state_dict().values(), again[0].state_dict().values(), strict=True)
    )


def test_a_familys_task_model_loads_as_it_was_saved(family_dir):
    model, saved = load_task_model(family_dir)
    stored = load_checkpoint(family_dir / "task_model.json")
    assert saved["kind"] == "structured" and saved["active_dims"] == stored["active_dims"]
    assert all(torch.equal(model.state_dict()[k], stored["state"][k]) for k in stored["state"])
    standard = imagined_prior(saved)
    assert np.array_equal(standard.mean, np.zeros(16)) and np.array_equal(standard.scale, np.eye(16))
    aggregate = imagined_prior({**saved, "config": {**saved["config"], "imagined_prior": "aggregate"}})
    assert aggregate.mean.tolist() == stored["aggregate_posterior"]["mean"]


def test_a_task_model_saved_without_its_aggregate_posterior_draws_from_the_prior_only(family_dir):
    _, saved = load_task_model(family_dir)
    del saved["aggregate_posterior"]  # as a family written before it was saved
    del saved["config"]["imagined_prior"]
    assert np.array_equal(imagined_prior(saved).scale, np.eye(16))
    with pytest.raises(FamilyError, match="imagined_prior 'aggregate' needs the aggregate posterior"):
        imagined_prior({**saved, "config": {**saved["config"], "imagined_prior": "aggregate"}})
    with pytest.raises(ValueError, match="imagined_prior must be one of prior, aggregate, got 'posterior'"):
        diametr_config("PointNav-OOS", "smoke", imagined_prior="posterior")
    with pytest.raises(ValueError, match="imagined_prior 'aggregate' applies out of support only: PointNav-IS-v0"):
        diametr_config("PointNav-IS", "smoke", imagined_prior="aggregate")
