"""``shiftbench reproduce SUITE``: the main job, every stage of the paper's comparison, resumable.

For each seed: train RL2 (the epsilon = 0 policy, recurrent SAC), train the DiAMetR family from it, score RL2
(fine-tuned on each split), DiAMetR (Adapt: Thompson sampling over the family), (Mid) and (Conservative) on
every split by the protocol; score the reference agents once; then publish the leaderboard of the results
(tables, figures, the page) through :mod:`leaderboard.site`, with the visitation maps of the first seed's
family (Fig. 20). A stage that finished is reused when the command runs again; an unfinished training resumes
from its checkpoint; a record that exists is not scored again.

The stages of all seeds share one pool of ``workers`` processes, each job starting as soon as what it needs
has finished (seed 0's members train while seed 2's RL2 still does), so both cores stay busy. Every job's wall
time (measured in its process) and the whole run's go to ``OUT/reproduce.json`` (``reproduce-vanilla.json`` for
the ablation).

Layout::

    OUT/runs/rl2-sac-SUITE-seedN/      RL2 runs
    OUT/runs/diametr-SUITE-seedN/      families (diametr-vanilla-SUITE-seedN: the Fig. 8 ablation)
    OUT/results/*.json                 result records
    OUT/site/                          the leaderboard (index.html, tables/, figures/)
    OUT/table.md                       the suite's table (also printed)
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import pathlib
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import shiftbench
from shiftbench.io import atomic_write, writable_dir

if TYPE_CHECKING:
    from diametr.member import MemberJob

__all__ = ["reproduce"]


def _rl2_stage(job: tuple[str, str, int, str]) -> float:
    from baselines.rl2.train import CONFIG, load_run, run_status, train_rl2

    suite, run, seed, budget = job
    start = time.perf_counter()
    run_dir = pathlib.Path(run)
    if (run_dir / CONFIG).exists():
        load_run(run_dir, suite)
        if (run_status(run_dir) or {}).get("finished"):
            return 0.0
        train_rl2(suite, run_dir, resume=True, progress=False)
    else:
        train_rl2(suite, run_dir, seed=seed, budget=budget, progress=False)
    return time.perf_counter() - start


def _missing(results: pathlib.Path, suite: str, method: str, seed: int) -> list[str]:
    from leaderboard.records import record_name

    s = shiftbench.suite(suite)
    return [sp for sp in s.split_names if not (results / record_name(s.name, sp, method, seed)).exists()]


def _score_stage(job: tuple[str, str, str, int, str]) -> float:
    """Score one seed's RL2 run and family on every split it has no record of yet (0 s when none is missing)."""
    from diametr.family import FamilyAgent, load_family
    from leaderboard.protocol import score_family, score_run

    suite, rl2_run, family_dir, seed, results = job
    results_dir = pathlib.Path(results)
    start, scored = time.perf_counter(), False
    missing = _missing(results_dir, suite, "rl2-sac", seed)
    if missing:
        score_run(rl2_run, results_dir, splits=missing)
        scored = True
    family = load_family(family_dir, suite)
    for selector in ("thompson", "mid", "conservative"):
        missing = _missing(results_dir, suite, FamilyAgent(family, selector).method, seed)
        if missing:
            score_family(family_dir, results_dir, selector=selector, splits=missing)
            scored = True
    return time.perf_counter() - start if scored else 0.0


def _family_stage(kwargs: dict[str, Any]) -> float:
    """A family's first stages (dataset, task model or train tasks), in a worker: the
    vanilla VAE's GRU takes minutes, and the scheduler must not wait on it."""
    from diametr.build import FamilyBuild

    start = time.perf_counter()
    FamilyBuild(**kwargs).prepare()
    return time.perf_counter() - start


def _member_stage(job: MemberJob) -> float:
    from diametr.member import train_member

    start = time.perf_counter()
    train_member(job)
    return time.perf_counter() - start


def reproduce(
    suite: str,
    out: str | os.PathLike = "reproduce",
    budget: str = "default",
    seeds: Sequence[int] = (0, 1, 2),
    workers: int = 2,
    reps: int = 2000,
    progress: bool = True,
    task_model: str | None = None,
    rejection_sampling: bool = False,
) -> dict[str, Any]:
    """Run (or resume) the whole comparison on ``suite``; returns the stage wall times and the table's path.

    Args:
        workers: processes that run the jobs (RL2 trainings, family members, scoring).
        task_model: out of support, the families' reward VAE (``structured``, the default, or ``vanilla``: the
            Fig. 8 ablation, whose families ``OUT/runs/diametr-vanilla-SUITE-seedN`` reuse the RL2 runs and
            references already in ``OUT``); in support none (the adversary reweights train tasks).
        rejection_sampling: the Adapt-RS families of appendix I (``OUT/runs/diametr-rs-SUITE-seedN``), also next
            to the runs already in ``OUT``.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from tqdm.auto import tqdm

    from baselines.checkpoint import Interrupted, StopRequest, defer_sigint
    from diametr.build import FamilyBuild
    from diametr.family import FAMILY, load_family, variant_tag
    from diametr.task_fit import resolve_variant
    from leaderboard import figures
    from leaderboard.protocol import score_reference
    from leaderboard.records import read_store
    from leaderboard.site import publish

    s = shiftbench.suite(suite)
    resolve_variant(s.name, task_model, rejection_sampling)  # refuse a variant that does not apply before training
    from baselines.rl2.train import check_run_seed

    seeds = [check_run_seed(v, "each seed") for v in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct integers, got {list(seeds)}")
    out = pathlib.Path(out)
    runs, results = out / "runs", out / "results"
    writable_dir(runs, "the reproduce directory's runs/")
    writable_dir(results, "the reproduce directory's results/")
    tag = variant_tag(task_model, rejection_sampling)
    timing_path = out / f"reproduce{tag}.json"
    timings: dict[str, Any] = json.loads(timing_path.read_text()) if timing_path.exists() else {}
    began = time.perf_counter()

    def record(stage: str, seconds: float) -> None:
        if seconds > 0:  # a reused stage keeps the time it took when it ran
            timings[stage] = round(seconds, 1)
        atomic_write(timing_path, lambda f: f.write(json.dumps(timings, indent=1).encode()))
        if progress:
            tqdm.write(f"[reproduce] {stage}: {timings.get(stage, 0):.0f} s")

    rl2_runs = {seed: runs / f"rl2-sac-{s.name}-seed{seed}" for seed in seeds}
    families = {seed: runs / f"diametr{tag}-{s.name}-seed{seed}" for seed in seeds}
    builds: dict[int, FamilyBuild] = {}
    family_args: dict[int, dict[str, Any]] = {}
    left: dict[int, int] = {}
    bar = tqdm(total=2 * len(seeds), desc=f"reproduce {s.name}", unit="job", disable=not progress)
    context = mp.get_context("spawn")
    stop = StopRequest()  # Ctrl-C: no new job starts, trainings stop at their next checkpoint, the rest finish
    with stop, ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=defer_sigint) as pool:
        futures: dict[Any, tuple[str, int, str]] = {}

        def submit(kind: str, seed: int, label: str, func, arg) -> None:
            if not stop.requested:
                futures[pool.submit(func, arg)] = (kind, seed, label)

        def family_ready(seed: int) -> None:
            submit(
                "score",
                seed,
                f"scoring_seed{seed}",
                _score_stage,
                (s.name, str(rl2_runs[seed]), str(families[seed]), seed, str(results)),
            )

        def submit_members(seed: int, jobs: list[MemberJob]) -> None:
            """Submit ``jobs`` of seed's family; once none is left in flight, finish the family and score it."""
            left[seed] += len(jobs)
            bar.total += len(jobs)
            for job in jobs:
                submit("member", seed, f"diametr{tag}_member_seed{seed}_eps{job.epsilon:g}", _member_stage, job)
            if left[seed] == 0:
                builds[seed].finish()
                family_ready(seed)

        for seed in seeds:
            submit("rl2", seed, f"rl2_training_seed{seed}", _rl2_stage, (s.name, str(rl2_runs[seed]), seed, budget))
        while futures:
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in done:
                kind, seed, label = futures.pop(future)
                if stop.requested and isinstance(future.exception(), Interrupted):
                    continue  # a training stopped at its checkpoint; the rerun resumes it
                record(label, future.result())  # a failed job raises here, naming its error
                bar.update(1)
                if kind == "rl2":
                    if (families[seed] / FAMILY).is_file():
                        family_ready(seed)
                        continue
                    family_args[seed] = {
                        "suite": s.name,
                        "rl2_run": str(rl2_runs[seed]),
                        "out": str(families[seed]),
                        "budget": budget,
                        "task_model": task_model,
                        "resume": (families[seed] / "run.json").is_file(),
                        "rejection_sampling": rejection_sampling,
                        # a variant copies the structured family's epsilon = 0 member: the same training
                        "reuse_from": str(runs / f"diametr-{s.name}-seed{seed}") if tag else None,
                    }
                    bar.total += 1
                    submit("family", seed, f"diametr{tag}_task_model_seed{seed}", _family_stage, family_args[seed])
                elif kind == "family":  # its stages are on disk now: this build reuses them and hands out members
                    builds[seed] = FamilyBuild(**{**family_args[seed], "resume": True})
                    left[seed] = 0
                    submit_members(seed, builds[seed].prepare())
                elif kind == "member":
                    left[seed] -= 1
                    submit_members(seed, builds[seed].ready_jobs())  # Adapt-RS: the next member, now ready
    bar.close()
    if stop.requested:
        raise Interrupted(
            f"reproduce {s.name} stopped: finished stages, records and checkpoints are kept in {out}; "
            "run the same command again to resume"
        )

    start = time.perf_counter()
    references = ["oracle"] + (["scripted-searcher"] if s.family.name == "PointNav" else [])
    for name in references:
        missing = _missing(results, s.name, name, 0)
        if missing:
            score_reference(name, s.name, results, splits=missing)
    record("scoring_references", time.perf_counter() - start)

    start = time.perf_counter()
    records = [r for r in read_store(results) if r["suite"] == s.name]
    extra = []
    if s.family.name in figures.NAV_FAMILIES:
        family = load_family(families[seeds[0]], s.name)
        members = {f"eps = {e:g}": agent for e, agent in zip(family.epsilons, family.agents, strict=True)}
        for split in (s.split_names[0], s.split_names[-2]):
            stem = out / "figures" / f"{s.name}-{split}-family{tag}-visitation"
            variant = ("vanilla-VAE " if task_model == "vanilla" else "") + ("Adapt-RS " if rejection_sampling else "")
            caption = f"{variant}family members on {split} (seed {seeds[0]})"
            extra.append((figures.visitation(members, s.name, split, stem)[0], caption))
    publish(records, out / "site", reps=reps, title=f"ShiftBench: {s.name}", source=str(results), extra_figures=extra)
    table = (out / "site" / "tables" / f"{s.name}.md").read_text()
    atomic_write(out / "table.md", lambda f: f.write(table.encode()))
    record("publishing", time.perf_counter() - start)
    record("total_this_call", time.perf_counter() - began)
    if progress:
        print(table)
    return {"timings": timings, "table": out / "table.md", "site": out / "site" / "index.html"}
