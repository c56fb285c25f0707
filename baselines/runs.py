"""Training runs on disk (RL2 on either backbone, VariBAD, HyperX): a run directory with its config, checkpoints
and logs, that resumes after a crash.

RUN_DIR/
  config.json              what was asked (method, RL2's backbone, suite, seed, budget, hyperparameters under the
                           learner's name, code version)
  checkpoints/latest.json  the checkpoint's manifest (:mod:`baselines.checkpoint`): its file and SHA-256, and the
                           run's status (suite, method, backbone, progress, total, finished), read without loading it
  checkpoints/latest.*.pt  the state, tensors only, written every few minutes and at the end; recurrent SAC,
                           VariBAD and HyperX: everything to continue exactly (networks, optimisers, buffers, RNG
                           states, counters); RecurrentPPO: sb3's parameters (policy, optimiser) and its step counter
  logs/<session>/          progress.csv and TensorBoard events, one folder per (re)start, and provenance.json: the
                           code, packages and machine of that session (:func:`shiftbench.provenance.start_session`)
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import numbers
import os
import pathlib
import time
from dataclasses import asdict
from typing import Any

import numpy as np
from stable_baselines3.common.logger import configure

import shiftbench
from baselines import METHODS
from baselines.agent import Agent, run_heldout, split_seed
from baselines.checkpoint import (
    CheckpointError,
    Interrupted,
    StopRequest,
    checkpoint_status,
    load_checkpoint,
    save_checkpoint,
)
from baselines.learner import Learner
from baselines.progress import Progress
from baselines.registry import learner_class, learner_config, make_learner
from baselines.rl2 import BACKBONES
from shiftbench.io import FileFormatError, atomic_write, read_json, writable_dir
from shiftbench.provenance import start_session
from shiftbench.suites import stored_path, stored_suite

__all__ = [
    "MAX_SEED",
    "RunError",
    "check_run_seed",
    "default_run_dir",
    "evaluate",
    "fine_tune",
    "hyperparameters",
    "learner_name",
    "load_learner",
    "load_run",
    "method_name",
    "run_status",
    "train_run",
]

CONFIG = "config.json"
CHECKPOINT = "checkpoints/latest"


class RunError(ValueError):
    """A run directory that cannot be used as asked (no run, another suite's run, a damaged checkpoint)."""


def evaluate(agent: Agent, suite: str, split: str = "train") -> dict[str, float]:
    """Deterministic scores of ``agent`` on ``split``'s held-out tasks (eq. 14), per inner episode too."""
    result = run_heldout(agent, suite, split)
    logs = {"eval/score": float(result.scores.mean()), "eval/success": float(result.successes.mean())}
    for i, value in enumerate(result.inner_returns.mean(axis=0)):
        logs[f"eval/inner_return_{i + 1}"] = float(value)
    return logs


def learner_name(config: dict[str, Any]) -> str:
    """The name of a run's learner (:func:`~baselines.registry.learner_class`), under which ``config.json`` holds
    its hyperparameters: RL2's backbone (``sac``, ``ppo``), else the method (``varibad``, ``hyperx``)."""
    return config["backbone"] if config.get("method", "rl2") == "rl2" else config["method"]


def hyperparameters(config: dict[str, Any]) -> Any:
    """The learner's hyperparameters of a run's ``config.json`` (a ValueError names an unknown field)."""
    name = learner_name(config)
    cls = learner_class(name).config_class
    values = dict(config[name])
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:  # named by repr: a key may hold any character
        raise ValueError(f"{name} hyperparameters {unknown!r} are not fields of {cls.__name__}")
    for key, value in values.items():  # JSON has lists where the dataclasses hold tuples
        if isinstance(value, list):
            values[key] = tuple(value)
    return cls(**values)


#: Largest seed a run accepts: every generator it seeds (NumPy, torch, the envs) takes it.
MAX_SEED = 2**31 - 1


def check_run_seed(seed: Any, name: str = "seed") -> int:
    """A run's seed: ``seed`` if it is an integer in ``[0, MAX_SEED]`` (not a bool), else a ``ValueError`` naming
    ``name`` (an env's reset seed is checked by :func:`shiftbench.envs.base.check_seed`)."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"{name} must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return int(seed)


def load_run(run_dir: str | os.PathLike, suite: str | None = None) -> dict[str, Any]:
    """The config of an existing run, checked; refuses a directory with no run, or with another suite's run.

    Raises:
        RunError: no ``config.json``, or one that is not JSON, lacks a field, names an unknown suite or backbone,
            or holds hyperparameters this code does not know; the message names the file and the field.
    """
    run_dir = pathlib.Path(run_dir)
    path = run_dir / CONFIG
    if not path.is_file():
        raise RunError(f"{run_dir} holds no run (no {CONFIG})")
    try:
        config = read_json(path)
    except FileFormatError as e:
        raise RunError(str(e)) from None
    config.setdefault("method", "rl2")  # runs made before VariBAD and HyperX were RL2's
    for field in ("suite", "seed", "budget") + (("backbone",) if config["method"] == "rl2" else ()):
        if field not in config:
            raise RunError(f"{path}: field {field!r} is missing")
    try:
        name = config["suite"] = stored_suite(config["suite"]).versioned_name  # configs before versions: v0
        if config["method"] not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {config['method']!r}")
        if config["method"] == "rl2" and config["backbone"] not in BACKBONES:
            raise ValueError(f"backbone must be one of {', '.join(BACKBONES)}, got {config['backbone']!r}")
        check_run_seed(config["seed"])
        learner = learner_name(config)
        if not isinstance(config.get(learner), dict):
            raise ValueError(f"field {learner!r} must hold the {learner} hyperparameters")
        hyperparameters(config)
    except (TypeError, ValueError) as e:
        raise RunError(f"{path}: {e}") from None
    if suite is not None and name != shiftbench.suite(suite).versioned_name:
        raise RunError(f"{run_dir} is a run of {name}, not of {shiftbench.suite(suite).versioned_name}")
    return config


def default_run_dir(parent: str | os.PathLike, stem: str, suite: str, seed: int) -> pathlib.Path:
    """``parent/<stem>-<suite>-v<N>-seed<seed>`` (``runs/rl2-sac-WindNav-OOS-v1-seed0``); for a version 0 suite,
    the directory named before suites had versions (``runs/rl2-sac-PointNav-OOS-seed0``) when that is the one on
    disk, so that it resumes and scores."""
    return stored_path(parent, suite, lambda name: f"{stem}-{name}-seed{seed}")


def run_status(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The status saved with the run's checkpoint (suite, method, backbone, progress, total, finished), or None when it
    has none yet; reads the manifest only, not the state.

    Raises:
        RunError: the checkpoint's manifest is damaged.
    """
    try:
        return checkpoint_status(pathlib.Path(run_dir) / CHECKPOINT)
    except CheckpointError as e:
        raise RunError(str(e)) from None


def _status(config: dict[str, Any], progress: int, total: int) -> dict[str, Any]:
    return {
        "suite": config["suite"],
        "method": config["method"],
        "backbone": config.get("backbone"),
        "progress": progress,
        "total": total,
        "finished": progress >= total,
    }


def load_learner(run_dir: str | os.PathLike, config: dict[str, Any], split: str = "train") -> tuple[Learner, bool]:
    """The run's learner restored from its checkpoint (a fresh one if it has none yet), and whether it finished.

    Returns:
        ``(learner, finished)``: a :class:`~baselines.learner.Learner` of the run's method (and backbone).

    Raises:
        RunError: the checkpoint is damaged, corrupt or holds more than tensors (nothing in it is run).
    """
    path = pathlib.Path(run_dir) / CHECKPOINT
    try:
        state = load_checkpoint(path) if checkpoint_status(path) is not None else None
    except CheckpointError as e:
        raise RunError(str(e)) from None
    learner = make_learner(learner_name(config), config["suite"], hyperparameters(config), config["seed"], split)
    if state is not None:
        learner.load_state_dict(state)
        learner.wall_time = state.get("wall_time", 0.0)
    return learner, learner.finished


def method_name(config: dict[str, Any]) -> str:
    """The method's name in result records: ``rl2-sac``, ``rl2-ppo``, ``sac-memoryless`` (the control),
    ``varibad``, ``hyperx``."""
    if config["method"] != "rl2":
        return config["method"]
    if config["backbone"] == "sac" and config["sac"].get("cell", "lstm") is None:
        return "sac-memoryless"
    return f"rl2-{config['backbone']}"


class TrainedRun(Agent):
    """A trained run as an :class:`Agent`: acts with the deterministic policy, adapts by fine-tuning its learner."""

    def __init__(self, learner: Learner, config: dict[str, Any]) -> None:
        self.learner, self.config = learner, config
        self._agent = learner.agent()

    def reset(self, n: int) -> None:
        self._agent.reset(n)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._agent.act(obs)

    def adapt(self, suite: str, split: str, iterations: int, meta_episodes: int, seed: int):
        return fine_tune(self.learner, split, iterations, meta_episodes, seed)


def _train(learner: Learner, config: dict[str, Any], run_dir: pathlib.Path, log_dir, every_s: float, progress):
    """Train ``learner`` to its budget: per iteration its logs (and an evaluation every ``eval_every``
    iterations, recurrent SAC), a checkpoint every ``every_s`` seconds, at the end and on Ctrl-C."""
    logger = configure(str(log_dir), ["csv", "tensorboard"])
    start = time.perf_counter() - getattr(learner, "wall_time", 0.0)
    last_checkpoint = time.perf_counter()
    eval_every = getattr(learner.config, "eval_every", 0)
    desc = f"{learner.title} {learner.suite.versioned_name} seed {learner.seed}"
    bar = Progress(learner.total, desc, learner.unit, initial=learner.progress, enabled=progress, every_s=0)
    with StopRequest() as stop:
        while not learner.finished:
            before = learner.progress
            logs = learner.train_iteration()
            if eval_every and (learner.progress % eval_every == 0 or learner.finished):
                logs.update(evaluate(learner.agent(), learner.suite.versioned_name))
            elapsed = time.perf_counter() - start
            logs.update(
                {
                    "time/progress": learner.progress,
                    "time/env_steps": learner.env_steps,
                    "time/wall_s": elapsed,
                    "time/fps": learner.env_steps / max(elapsed, 1e-9),
                }
            )
            for key, value in logs.items():
                logger.record(key, value)
            logger.dump(learner.env_steps)
            shown = {"score": logs["rollout/score"], **({"eval": logs["eval/score"]} if "eval/score" in logs else {})}
            bar.update(learner.progress - before, **shown)
            if stop.requested or time.perf_counter() - last_checkpoint >= every_s or learner.finished:
                state = learner.state_dict()
                state["wall_time"] = time.perf_counter() - start
                save_checkpoint(run_dir / CHECKPOINT, state, **_status(config, learner.progress, learner.total))
                last_checkpoint = time.perf_counter()
            if stop.requested and not learner.finished:
                bar.close()
                logger.close()
                raise Interrupted(f"stopped at {learner.unit} {learner.progress} of {learner.total}, checkpoint saved")
    bar.close()
    logger.close()


def train_run(
    suite: str,
    run_dir: str | os.PathLike,
    seed: int = 0,
    budget: str = "default",
    backbone: str = "sac",
    resume: bool = False,
    checkpoint_every_s: float = 120.0,
    progress: bool = True,
    method: str = "rl2",
    **overrides,
):
    """Train ``method`` on ``suite``'s train split into ``run_dir`` (or continue it with ``resume``).

    Args:
        suite: the suite (``"PointNav-OOS"``).
        run_dir: the run directory (created; must not hold a run unless ``resume``).
        seed: the run's seed.
        budget: ``"smoke"``, ``"default"`` or ``"paper"`` (each learner's budget table).
        backbone: RL2's learner, ``"sac"`` (off-policy recurrent SAC, the default) or ``"ppo"`` (sb3-contrib
            RecurrentPPO); the other methods have their own.
        resume: continue the run in ``run_dir`` to its total budget (its own config, method and seed).
        checkpoint_every_s: seconds of work between checkpoints.
        progress: show a progress bar.
        method: ``"rl2"``, ``"varibad"`` or ``"hyperx"`` (:data:`baselines.METHODS`).
        **overrides: hyperparameters that replace the budget table's.

    Returns:
        The trained :class:`~baselines.learner.Learner`.
    """
    run_dir = pathlib.Path(run_dir)
    name = shiftbench.suite(suite).versioned_name
    if resume:
        if not (run_dir / CONFIG).is_file():
            raise RunError(f"{run_dir} holds no run (no {CONFIG}) to resume; drop --resume to start one")
        config = load_run(run_dir, name)
    else:
        if (run_dir / CONFIG).exists():
            raise RunError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --out")
        check_run_seed(seed)
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        learner = learner_name({"method": method, "backbone": backbone})
        hp = learner_config(learner, name, budget, **overrides)
        config = {
            "method": method,
            **({"backbone": backbone} if method == "rl2" else {}),
            "suite": name,
            "seed": seed,
            "budget": budget,
            learner: asdict(hp),
            "code_version": shiftbench.__version__,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(),
        }
        writable_dir(run_dir, "the run directory")
        atomic_write(run_dir / CONFIG, lambda f: f.write(json.dumps(config, indent=2).encode()))
    learner, _ = load_learner(run_dir, config)
    log_dir = start_session(run_dir / "logs")
    try:
        _train(learner, config, run_dir, log_dir, checkpoint_every_s, progress)
    except Interrupted as e:
        raise Interrupted(
            f"{learner.title} on {name} {e}; resume with: shiftbench train {config['method']} {name} --out {run_dir} "
            "--resume"
        ) from None
    return learner


def fine_tune(learner: Learner, split: str, iterations: int, meta_episodes: int, seed: int):
    """Test-time fine-tuning of a trained run with its own learner (appendix G), from the trained weights, which
    it leaves unchanged; its randomness comes from :func:`~baselines.agent.split_seed` of (``seed``, suite, split) only.

    Returns:
        ``(agent, curve)``: the fine-tuned scoring agent and the mean score of each iteration's meta-episodes.
    """
    entropy = split_seed(seed, learner.suite.name, split)
    tuning_seed = int(np.random.SeedSequence(entropy).generate_state(1)[0] >> 1)
    tuned, curve = learner.fine_tune(split, iterations, meta_episodes, seed=tuning_seed)
    agent = tuned.agent()
    tuned.close()
    return agent, curve
