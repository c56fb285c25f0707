"""Training runs of RL2 on disk: a run directory with its config, checkpoints and logs, that resumes after a crash.

RUN_DIR/
  config.json              what was asked (suite, backbone, seed, budget, hyperparameters, code version)
  checkpoints/latest.json  the checkpoint's manifest (:mod:`baselines.checkpoint`): its file and SHA-256, and the
                           run's status (suite, backbone, progress, total, finished), read without loading it
  checkpoints/latest.*.pt  the state, tensors only, written every few minutes and at the end; recurrent SAC:
                           everything to continue exactly (networks, optimisers, replay buffer, RNG states,
                           counters); RecurrentPPO: sb3's parameters (policy, optimiser) and its step counter
  logs/<session>/          progress.csv and TensorBoard events, one folder per (re)start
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
from tqdm.auto import tqdm

import shiftbench
from baselines.agent import Agent, run_heldout, split_seed
from baselines.checkpoint import (
    CheckpointError,
    Interrupted,
    StopRequest,
    checkpoint_status,
    load_checkpoint,
    save_checkpoint,
)
from baselines.rl2.config import BACKBONES, backbone_config
from baselines.rl2.ppo import PPOConfig, RL2PPOAgent, learn, load_ppo_state, make_ppo, ppo_envs
from baselines.rl2.recurrent_sac import RecurrentSAC, SACConfig
from shiftbench.io import FileFormatError, atomic_write, read_json, writable_dir

__all__ = [
    "MAX_SEED",
    "RunError",
    "agent_of",
    "check_run_seed",
    "evaluate",
    "fine_tune",
    "load_learner",
    "load_run",
    "method_name",
    "run_status",
    "train_rl2",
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


def _hyperparameters(config: dict[str, Any]) -> SACConfig | PPOConfig:
    backbone = config["backbone"]
    cls = SACConfig if backbone == "sac" else PPOConfig
    values = dict(config[backbone])
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:  # named by repr: a key may hold any character
        raise ValueError(f"{backbone} hyperparameters {unknown!r} are not fields of {cls.__name__}")
    for key in ("layers", "net_arch"):
        if isinstance(values.get(key), list):
            values[key] = tuple(values[key])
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
    for field in ("suite", "backbone", "seed", "budget"):
        if field not in config:
            raise RunError(f"{path}: field {field!r} is missing")
    try:
        name = shiftbench.suite(config["suite"]).name
        if config["backbone"] not in BACKBONES:
            raise ValueError(f"backbone must be one of {', '.join(BACKBONES)}, got {config['backbone']!r}")
        check_run_seed(config["seed"])
        if not isinstance(config.get(config["backbone"]), dict):
            raise ValueError(f"field {config['backbone']!r} must hold the {config['backbone']} hyperparameters")
        _hyperparameters(config)
    except (TypeError, ValueError) as e:
        raise RunError(f"{path}: {e}") from None
    if suite is not None and name != shiftbench.suite(suite).name:
        raise RunError(f"{run_dir} is a run of {name}, not of {shiftbench.suite(suite).name}")
    return config


def run_status(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The status saved with the run's checkpoint (suite, backbone, progress, total, finished), or None when it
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
        "backbone": config["backbone"],
        "progress": progress,
        "total": total,
        "finished": progress >= total,
    }


def load_learner(run_dir: str | os.PathLike, config: dict[str, Any], split: str = "train"):
    """The run's learner restored from its checkpoint (a fresh one if it has none yet), and whether it finished.

    Returns:
        ``(learner, finished)``: a :class:`RecurrentSAC` or an sb3 ``RecurrentPPO``.

    Raises:
        RunError: the checkpoint is damaged, corrupt or holds more than tensors (nothing in it is run).
    """
    path = pathlib.Path(run_dir) / CHECKPOINT
    hp = _hyperparameters(config)
    try:
        state = load_checkpoint(path) if checkpoint_status(path) is not None else None
    except CheckpointError as e:
        raise RunError(str(e)) from None
    if config["backbone"] == "sac":
        learner = RecurrentSAC(config["suite"], hp, seed=config["seed"], split=split)
        if state is not None:
            learner.load_state_dict(state)
            learner.wall_time = state["wall_time"]
        return learner, learner.iteration >= hp.iterations
    learner = make_ppo(config["suite"], hp, config["seed"], split)
    if state is not None:
        load_ppo_state(learner, state)
    return learner, learner.num_timesteps >= hp.total_timesteps


def method_name(config: dict[str, Any]) -> str:
    """The method's name in result records: ``rl2-sac``, ``rl2-ppo``, or ``sac-memoryless`` (the control)."""
    if config["backbone"] == "sac" and config["sac"].get("cell", "lstm") is None:
        return "sac-memoryless"
    return f"rl2-{config['backbone']}"


def agent_of(learner) -> Agent:
    """The deterministic scoring agent of a learner of either backbone."""
    return learner.agent() if isinstance(learner, RecurrentSAC) else RL2PPOAgent(learner)


class TrainedRL2(Agent):
    """A trained run as an :class:`Agent`: acts with the deterministic policy, adapts by fine-tuning its learner."""

    def __init__(self, learner, config: dict[str, Any]) -> None:
        self.learner, self.config = learner, config
        self._agent = agent_of(learner)

    def reset(self, n: int) -> None:
        self._agent.reset(n)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._agent.act(obs)

    def adapt(self, suite: str, split: str, iterations: int, meta_episodes: int, seed: int):
        return fine_tune(self.learner, self.config, split, iterations, meta_episodes, seed)


def _train_sac(algo: RecurrentSAC, config: dict[str, Any], run_dir: pathlib.Path, log_dir, every_s: float, progress):
    hp = algo.config
    logger = configure(str(log_dir), ["csv", "tensorboard"])
    start = time.perf_counter() - getattr(algo, "wall_time", 0.0)
    last_checkpoint = time.perf_counter()
    bar = tqdm(
        total=hp.iterations,
        initial=algo.iteration,
        desc=f"RL2 {algo.suite.name} seed {algo.seed}",
        disable=not progress,
        unit="it",
    )
    with StopRequest() as stop:
        while algo.iteration < hp.iterations:
            logs = algo.train_iteration()
            if hp.eval_every and (algo.iteration % hp.eval_every == 0 or algo.iteration == hp.iterations):
                logs.update(evaluate(algo.agent(), algo.suite.name))
                bar.set_postfix(score=f"{logs['eval/score']:.1f}")
            elapsed = time.perf_counter() - start
            logs.update(
                {
                    "time/iterations": algo.iteration,
                    "time/env_steps": algo.env_steps,
                    "time/wall_s": elapsed,
                    "time/fps": algo.env_steps / max(elapsed, 1e-9),
                }
            )
            for key, value in logs.items():
                logger.record(key, value)
            logger.dump(algo.env_steps)
            bar.update(1)
            if stop.requested or time.perf_counter() - last_checkpoint >= every_s or algo.iteration == hp.iterations:
                state = algo.state_dict()
                state["wall_time"] = time.perf_counter() - start
                save_checkpoint(run_dir / CHECKPOINT, state, **_status(config, algo.iteration, hp.iterations))
                last_checkpoint = time.perf_counter()
            if stop.requested and algo.iteration < hp.iterations:
                bar.close()
                logger.close()
                raise Interrupted(f"stopped at iteration {algo.iteration} of {hp.iterations}, checkpoint saved")
    bar.close()
    logger.close()


def train_rl2(
    suite: str,
    run_dir: str | os.PathLike,
    seed: int = 0,
    budget: str = "default",
    backbone: str = "sac",
    resume: bool = False,
    checkpoint_every_s: float = 120.0,
    progress: bool = True,
    **overrides,
):
    """Train RL2 on ``suite``'s train split into ``run_dir`` (or continue it with ``resume``).

    Args:
        suite: the suite (``"PointNav-OOS"``).
        run_dir: the run directory (created; must not hold a run unless ``resume``).
        seed: the run's seed.
        budget: ``"smoke"``, ``"default"`` or ``"paper"`` (``baselines.rl2.config``).
        backbone: ``"sac"`` (off-policy recurrent SAC, the default) or ``"ppo"`` (sb3-contrib RecurrentPPO).
        resume: continue the run in ``run_dir`` to its total budget (its own config, seed and backbone).
        checkpoint_every_s: seconds of work between checkpoints.
        progress: show a progress bar.
        **overrides: hyperparameters that replace the budget table's.

    Returns:
        The trained learner (:class:`RecurrentSAC` or ``RecurrentPPO``).
    """
    run_dir = pathlib.Path(run_dir)
    name = shiftbench.suite(suite).name
    if resume:
        if not (run_dir / CONFIG).is_file():
            raise RunError(f"{run_dir} holds no run (no {CONFIG}) to resume; drop --resume to start one")
        config = load_run(run_dir, name)
    else:
        if (run_dir / CONFIG).exists():
            raise RunError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --out")
        check_run_seed(seed)
        hp = backbone_config(backbone, name, budget, **overrides)
        config = {
            "method": "rl2",
            "backbone": backbone,
            "suite": name,
            "seed": seed,
            "budget": budget,
            backbone: asdict(hp),
            "code_version": shiftbench.__version__,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(),
        }
        writable_dir(run_dir, "the run directory")
        atomic_write(run_dir / CONFIG, lambda f: f.write(json.dumps(config, indent=2).encode()))
    learner, _ = load_learner(run_dir, config)
    sessions = run_dir / "logs"
    log_dir = sessions / str(len(list(sessions.iterdir())) if sessions.exists() else 0)
    try:
        if config["backbone"] == "sac":
            _train_sac(learner, config, run_dir, log_dir, checkpoint_every_s, progress)
        else:
            total = _hyperparameters(config).total_timesteps

            def save(model) -> None:
                state = {"parameters": model.get_parameters(), "num_timesteps": model.num_timesteps}
                save_checkpoint(run_dir / CHECKPOINT, state, **_status(config, model.num_timesteps, total))

            learn(learner, total, log_dir, save, checkpoint_every_s, progress)
    except Interrupted as e:
        raise Interrupted(
            f"RL2 on {name} {e}; resume with: shiftbench train rl2 {name} --out {run_dir} --resume"
        ) from None
    return learner


def fine_tune(learner, config: dict[str, Any], split: str, iterations: int, meta_episodes: int, seed: int):
    """Test-time fine-tuning of RL2 with its own learner (appendix G), from the trained weights, which it leaves
    unchanged; its randomness comes from :func:`~baselines.agent.split_seed` of (``seed``, suite, split) only.

    Returns:
        ``(agent, curve)``: the fine-tuned scoring agent and the mean score of each iteration's meta-episodes.
    """
    tuning_seed = int(np.random.SeedSequence(split_seed(seed, config["suite"], split)).generate_state(1)[0] >> 1)
    if isinstance(learner, RecurrentSAC):
        tuned, curve = learner.fine_tune(split, iterations, meta_episodes, seed=tuning_seed)
        return tuned.agent(), curve
    return _fine_tune_ppo(learner, config, split, iterations, meta_episodes, tuning_seed)


def _fine_tune_ppo(model, config, split, iterations, meta_episodes, seed):
    import io

    from sb3_contrib import RecurrentPPO

    buffer = io.BytesIO()
    model.save(buffer)  # in memory: a copy of this process's own model, nothing read from disk
    buffer.seek(0)
    tuned = RecurrentPPO.load(
        buffer,
        env=ppo_envs(config["suite"], meta_episodes, split, seed),
        device="cpu",
        batch_size=meta_episodes * model.n_steps,
    )
    tuned.set_random_seed(seed)
    k = shiftbench.suite(config["suite"]).family.k
    curve = []
    for _ in range(iterations):
        tuned.learn(meta_episodes * tuned.n_steps, reset_num_timesteps=False)
        returns = [info["r"] for info in list(tuned.ep_info_buffer)[-meta_episodes:]]
        curve.append(float(np.mean(returns)) / k if returns else float("nan"))
    return RL2PPOAgent(tuned), curve
