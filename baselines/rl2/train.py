"""Training runs of RL2 on disk: a run directory with its config, checkpoints and logs, that resumes after a crash.

RUN_DIR/
  config.json            what was asked (suite, backbone, seed, budget, hyperparameters, code version)
  checkpoints/latest.pt  everything to continue exactly (written atomically every few minutes and at the end)
  logs/<session>/        sb3 logger output: progress.csv and TensorBoard events, one folder per (re)start
"""

from __future__ import annotations

import datetime as dt
import json
import os
import pathlib
import tempfile
import time
from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.logger import configure
from tqdm.auto import tqdm

import shiftbench
from baselines.agent import run_meta_episodes
from baselines.rl2.config import sac_config
from baselines.rl2.recurrent_sac import RecurrentSAC, SACConfig

__all__ = ["RunError", "evaluate", "load_run", "train_rl2"]

CHECKPOINT = "checkpoints/latest.pt"
CONFIG = "config.json"


class RunError(ValueError):
    """A run directory that cannot be used as asked (no run, another suite's run, a damaged checkpoint)."""


def atomic_write_bytes(path: pathlib.Path, write) -> None:
    """Write through ``write(file)`` to a temporary file beside ``path``, then rename it over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def _code_version() -> str:
    return shiftbench.__version__


def evaluate(algo: RecurrentSAC, split: str = "train") -> dict[str, float]:
    """Deterministic scores of the current actor on ``split``'s held-out tasks (eq. 14), per inner episode too."""
    tasks = algo.suite.heldout_tasks(split)
    mode = "vector_entry_point" if algo.suite.family.physics_entry_point else "async"
    envs = gym.make_vec(algo.suite.env_id, num_envs=len(tasks), vectorization_mode=mode, split=split)
    try:
        result = run_meta_episodes(algo.agent(), envs, tasks, seed=0)
    finally:
        envs.close()
    logs = {"eval/score": float(result.scores.mean()), "eval/success": float(result.successes.mean())}
    for i, value in enumerate(result.inner_returns.mean(axis=0)):
        logs[f"eval/inner_return_{i + 1}"] = float(value)
    return logs


def _save_checkpoint(run_dir: pathlib.Path, algo: RecurrentSAC, wall_time: float) -> None:
    state = algo.state_dict()
    state["wall_time"] = wall_time
    atomic_write_bytes(run_dir / CHECKPOINT, lambda f: torch.save(state, f))


def _load_checkpoint(run_dir: pathlib.Path) -> dict[str, Any]:
    path = run_dir / CHECKPOINT
    try:
        return torch.load(path, weights_only=False)
    except Exception as e:  # a truncated or corrupt file: never start afresh silently
        raise RunError(
            f"checkpoint {path} is truncated or corrupt ({type(e).__name__}: {e}); "
            "delete the run directory to start afresh"
        ) from e


def load_run(run_dir: str | os.PathLike, suite: str | None = None) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The config and (if any) checkpoint of an existing run; refuses a directory with no run or another suite's."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / CONFIG).is_file():
        raise RunError(f"{run_dir} holds no run (no {CONFIG}); drop --resume to start one")
    config = json.loads((run_dir / CONFIG).read_text())
    if suite is not None and config["suite"] != shiftbench.suite(suite).name:
        raise RunError(f"{run_dir} is a run of {config['suite']}, not of {shiftbench.suite(suite).name}")
    checkpoint = _load_checkpoint(run_dir) if (run_dir / CHECKPOINT).exists() else None
    return config, checkpoint


def train_rl2(
    suite: str,
    run_dir: str | os.PathLike,
    seed: int = 0,
    budget: str = "default",
    resume: bool = False,
    checkpoint_every_s: float = 120.0,
    progress: bool = True,
    **overrides,
) -> RecurrentSAC:
    """Train off-policy RL2 on ``suite``'s train split into ``run_dir`` (or continue it with ``resume``).

    Args:
        suite: the suite (``"PointNav-OOS"``).
        run_dir: the run directory (created; must not hold a run unless ``resume``).
        seed: the run's seed.
        budget: ``"smoke"``, ``"default"`` or ``"paper"`` (``baselines.rl2.config``).
        resume: continue the run in ``run_dir`` to its total budget.
        checkpoint_every_s: seconds of work between checkpoints.
        progress: show a progress bar.
        **overrides: hyperparameters that replace the budget table's (``SACConfig`` fields).
    """
    run_dir = pathlib.Path(run_dir)
    name = shiftbench.suite(suite).name
    if resume:
        config, checkpoint = load_run(run_dir, name)
        sac = SACConfig(**{**config["sac"], "layers": tuple(config["sac"]["layers"])})
        seed = config["seed"]
    else:
        if (run_dir / CONFIG).exists():
            raise RunError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --out")
        sac = sac_config(name, budget, **overrides)
        config = {
            "method": "rl2",
            "backbone": "sac",
            "suite": name,
            "seed": seed,
            "budget": budget,
            "sac": asdict(sac),
            "code_version": _code_version(),
            "created": dt.datetime.now(dt.timezone.utc).isoformat(),
        }
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(run_dir / CONFIG, lambda f: f.write(json.dumps(config, indent=2).encode()))
        checkpoint = None

    algo = RecurrentSAC(name, sac, seed=seed)
    wall_time = 0.0
    if checkpoint is not None:
        algo.load_state_dict(checkpoint)
        wall_time = checkpoint["wall_time"]
    sessions = run_dir / "logs"
    session = len(list(sessions.iterdir())) if sessions.exists() else 0
    logger = configure(str(sessions / str(session)), ["csv", "tensorboard"])

    start, last_checkpoint = time.perf_counter() - wall_time, time.perf_counter()
    bar = tqdm(
        total=sac.iterations, initial=algo.iteration, desc=f"RL2 {name} seed {seed}", disable=not progress, unit="it"
    )
    while algo.iteration < sac.iterations:
        logs = algo.train_iteration()
        elapsed = time.perf_counter() - start
        if sac.eval_every and (algo.iteration % sac.eval_every == 0 or algo.iteration == sac.iterations):
            logs.update(evaluate(algo))
            bar.set_postfix(score=f"{logs['eval/score']:.1f}")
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
        if time.perf_counter() - last_checkpoint >= checkpoint_every_s or algo.iteration == sac.iterations:
            _save_checkpoint(run_dir, algo, time.perf_counter() - start)
            last_checkpoint = time.perf_counter()
    bar.close()
    logger.close()
    return algo


def scores_so_far(run_dir: str | os.PathLike) -> np.ndarray:
    """``(env_steps, wall_s, eval/score)`` rows of every evaluation logged in the run's sessions, in order."""
    import pandas as pd

    frames = [pd.read_csv(p) for p in sorted(pathlib.Path(run_dir, "logs").glob("*/progress.csv"))]
    frame = pd.concat(frames, ignore_index=True)
    frame = frame.dropna(subset=["eval/score"])
    return frame[["time/env_steps", "time/wall_s", "eval/score"]].to_numpy()
