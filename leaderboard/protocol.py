"""The scoring protocol (DESIGN.md, Leaderboard/Protocol): adapt on a split (optional), score on its held-out tasks.

For a trained run and each split: the method's test-time adaptation if it has one (appendix G's budget, 10
iterations x 25 meta-episodes on fresh tasks of the split, never its held-out tasks), then one deterministic
meta-episode on each of the split's 100 held-out tasks: per-meta-episode score ``(1/k) sum_i sum_t r_t``
(eq. 14) and success. One record per (suite, split, method, seed).
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence

import shiftbench
from baselines.agent import ADAPT_ITERATIONS, ADAPT_META_EPISODES, Agent, run_heldout
from baselines.progress import Progress
from leaderboard.records import RecordError, make_record
from leaderboard.store import record_path, write_record
from shiftbench.io import writable_dir

__all__ = [
    "load_agent",
    "reference_agent",
    "run_path",
    "score_family",
    "score_reference",
    "score_run",
    "score_splits",
]

#: Appendix G: test-time adaptation budget.


def _splits(suite: shiftbench.Suite, splits: str | Sequence[str]) -> list[str]:
    if splits == "all":
        return list(suite.split_names)
    chosen = [splits] if isinstance(splits, str) else list(splits)
    for split in chosen:
        suite.split(split)
    return chosen


def _check_free(results_dir: pathlib.Path, names: list[str], force: Sequence[str]) -> None:
    """Refuse before any work when a record to be written exists and ``force`` does not name it."""
    unknown = set(force) - set(names)
    if unknown:
        raise RecordError(f"--force names records this scoring does not write: {', '.join(sorted(unknown))}")
    taken = [n for n in names if (results_dir / n).exists() and n not in force]
    if taken:
        raise RecordError(
            f"records already exist in {results_dir}: {', '.join(taken)}; pass --force NAME for each to replace"
        )


def score_splits(
    agent: Agent,
    suite: str,
    method: str,
    results_dir: str | os.PathLike,
    seed: int = 0,
    budget: str = "none",
    splits: str | Sequence[str] = "all",
    adapt: bool = True,
    force: Sequence[str] = (),
    run: str | None = None,
    adapt_iterations: int = ADAPT_ITERATIONS,
    adapt_meta_episodes: int = ADAPT_META_EPISODES,
    extra: dict | None = None,
    progress: bool = False,
) -> list[pathlib.Path]:
    """The protocol for any :class:`Agent`: per split, ``agent.adapt`` (if ``adapt`` and the method adapts,
    always from the agent as given), then one meta-episode per held-out task; one record per split.

    Every record this call would write is checked first: an existing one stops the call before any work,
    unless ``force`` names it. ``progress`` shows each split as it is scored (:class:`baselines.progress.Progress`).
    """
    s = shiftbench.suite(suite)
    chosen = _splits(s, splits)
    results_dir = pathlib.Path(results_dir)
    names = [record_path(results_dir, s.versioned_name, split, method, seed).name for split in chosen]
    _check_free(results_dir, names, force)
    writable_dir(results_dir, "the results directory")
    paths = []
    bar = Progress(
        len(chosen), f"score {method} seed {seed} on {s.versioned_name}", "split", enabled=progress, every_s=0
    )
    for split, name in zip(chosen, names, strict=True):
        adapted = agent.adapt(s.versioned_name, split, adapt_iterations, adapt_meta_episodes, seed) if adapt else None
        player, curve, *chosen = (agent, None) if adapted is None else adapted
        result = run_heldout(player, s.versioned_name, split)
        record = make_record(
            suite=s.versioned_name,
            split=split,
            method=method,
            seed=seed,
            scores=result.scores,
            successes=result.successes,
            inner_returns=result.inner_returns,
            budget=budget,
            adaptation_curve=curve,
            adaptation_budget=None if curve is None else (adapt_iterations, adapt_meta_episodes),
            selection=chosen[0] if chosen else None,
            run=run,
            extra=extra,
        )
        paths.append(write_record(record, results_dir, force=name in force))
        bar.update(1, split=split, score=float(result.scores.mean()))
    bar.close()
    return paths


def run_path(run_dir: str | os.PathLike, results_dir: str | os.PathLike) -> str:
    """A record's ``run``: the run directory relative to the results directory's parent (``runs/rl2-...`` when
    both sit in one folder, as ``shiftbench reproduce`` lays them out), so a record names no path of the machine
    that made it."""
    base = pathlib.Path(results_dir).resolve().parent
    return pathlib.Path(os.path.relpath(pathlib.Path(run_dir).resolve(), base)).as_posix()


def _finished_learner(run_dir: str | os.PathLike, config: dict):
    """The learner of a finished run (its status is read first: an unfinished run builds nothing)."""
    from baselines.runs import load_learner, run_status

    if not (run_status(run_dir) or {}).get("finished"):
        raise RecordError(f"{run_dir} is not finished: resume its training (shiftbench train --resume) first")
    return load_learner(run_dir, config)[0]


def score_run(
    run_dir: str | os.PathLike,
    results_dir: str | os.PathLike,
    splits: str | Sequence[str] = "all",
    adapt: bool = True,
    force: Sequence[str] = (),
    adapt_iterations: int = ADAPT_ITERATIONS,
    adapt_meta_episodes: int = ADAPT_META_EPISODES,
    progress: bool = False,
) -> list[pathlib.Path]:
    """Score a finished training run (RL2, VariBAD, HyperX) on ``splits`` by :func:`score_splits`; it adapts by
    fine-tuning its own learner."""
    from baselines.runs import TrainedRun, learner_name, load_run, method_name

    config = load_run(run_dir)
    learner = _finished_learner(run_dir, config)
    return score_splits(
        TrainedRun(learner, config),
        config["suite"],
        method_name(config),
        results_dir,
        seed=config["seed"],
        budget=config["budget"],
        splits=splits,
        adapt=adapt,
        force=force,
        run=run_path(run_dir, results_dir),
        adapt_iterations=adapt_iterations,
        adapt_meta_episodes=adapt_meta_episodes,
        extra={"hyperparameters": config[learner_name(config)], "code_version": config["code_version"]},
        progress=progress,
    )


def score_family(
    family_dir: str | os.PathLike,
    results_dir: str | os.PathLike,
    selector: str = "adapt",
    splits: str | Sequence[str] = "all",
    force: Sequence[str] = (),
    adapt_iterations: int = ADAPT_ITERATIONS,
    adapt_meta_episodes: int = ADAPT_META_EPISODES,
    progress: bool = False,
) -> list[pathlib.Path]:
    """Score a DiAMetR family with a test-time ``selector`` by :func:`score_splits` (method ``diametr-adapt``
    for Thompson sampling, ``diametr-mid``, ``diametr-conservative``, ...); records keep what the selector did."""
    from diametr.family import FamilyAgent, load_family

    family = load_family(family_dir)
    agent = FamilyAgent(family, selector)
    return score_splits(
        agent,
        family.suite,
        agent.method,
        results_dir,
        seed=family.meta["seed"],
        budget=family.meta["budget"],
        splits=splits,
        adapt=True,
        force=force,
        run=run_path(family_dir, results_dir),
        adapt_iterations=adapt_iterations,
        adapt_meta_episodes=adapt_meta_episodes,
        extra={"epsilons": family.epsilons, "task_model": family.meta["task_model"], "rl2_run": family.meta["rl2_run"]},
        progress=progress,
    )


def reference_agent(name: str, suite: str) -> Agent:
    """A reference agent of ``suite``: ``"scripted-searcher"`` (PointNav, WheeledNav and ObjectLoc suites,
    :func:`baselines.scripted.searcher`) or ``"oracle"``."""
    from baselines.scripted import Oracle, searcher

    s = shiftbench.suite(suite)
    if name == "scripted-searcher":
        agent = searcher(s.versioned_name)
        if agent is None:
            raise ValueError(
                f"the scripted searcher plays PointNav, WheeledNav and ObjectLoc suites only, got suite "
                f"{s.versioned_name!r}"
            )
        return agent
    if name == "oracle":
        return Oracle(s.versioned_name)
    raise ValueError(f"reference must be one of scripted-searcher, oracle, got {name!r}")


def load_agent(spec: str, suite: str) -> tuple[str, Agent]:
    """``(label, agent)`` for a reference name or a finished run directory of ``suite``."""
    if spec in ("scripted-searcher", "oracle"):
        return spec, reference_agent(spec, suite)
    from baselines.runs import TrainedRun, load_run, method_name

    config = load_run(spec)
    if config["suite"] != shiftbench.suite(suite).versioned_name:
        raise RecordError(f"{spec} is a run of {config['suite']}, not of {suite}")
    learner = _finished_learner(spec, config)
    return f"{method_name(config)} seed {config['seed']}", TrainedRun(learner, config)


def score_reference(
    name: str,
    suite: str,
    results_dir: str | os.PathLike,
    splits: str | Sequence[str] = "all",
    force: Sequence[str] = (),
    progress: bool = False,
) -> list[pathlib.Path]:
    """Score a reference agent (``"scripted-searcher"`` or ``"oracle"``) by the same protocol (they do not adapt)."""
    agent = reference_agent(name, suite)
    s = shiftbench.suite(suite).versioned_name
    return score_splits(agent, s, name, results_dir, splits=splits, force=force, progress=progress)
