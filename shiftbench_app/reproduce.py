"""``shiftbench reproduce SUITE``: the main job, every stage of the paper's comparison, resumable.

For each seed: train RL2 (the epsilon = 0 policy, recurrent SAC), train the DiAMetR family from it, train
VariBAD and HyperX; score RL2, VariBAD and HyperX (each fine-tuned on each split by its own learner), DiAMetR
(Adapt: Thompson sampling over the family), (Mid) and (Conservative) on every split by the protocol; score the
reference agents once; then publish the leaderboard of the results (tables, figures, the page) through
:mod:`leaderboard.site`, with the visitation maps of the first seed's family (Fig. 20). ``methods`` chooses
among ``rl2``, ``diametr``, ``varibad`` and ``hyperx`` (:data:`METHODS`; DiAMetR needs RL2). A stage that
finished is reused when the command runs again; an unfinished training resumes from its checkpoint; a record
that exists is not scored again.

The stages of all seeds share one pool of ``workers`` processes, each job starting as soon as what it needs
has finished (seed 0's members train while seed 2's RL2 still does), so both cores stay busy. Every job's wall
time (measured in its process) and the whole run's go to ``OUT/reproduce.json`` (``reproduce-vanilla.json`` for
the ablation).

Layout::

    OUT/runs/rl2-sac-SUITE-seedN/      RL2 runs
    OUT/runs/diametr-SUITE-seedN/      families (diametr-vanilla-SUITE-seedN: the Fig. 8 ablation)
    OUT/runs/varibad-SUITE-seedN/      VariBAD runs (hyperx-SUITE-seedN: HyperX's)
    OUT/results/*.json                 result records
    OUT/site/                          the leaderboard (index.html, tables/, figures/)
    OUT/table.md                       the suite's table (also printed)
"""

from __future__ import annotations

import collections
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

__all__ = ["METHODS", "reproduce"]

#: What ``reproduce`` can train and score: RL2, the DiAMetR family (from RL2's run), VariBAD, HyperX.
METHODS = ("rl2", "diametr", "varibad", "hyperx")


def _train_stage(job: tuple[str, str, str, int, str]) -> float:
    """Train (or resume, or reuse when finished) the run of ``method`` (``rl2``: its sac backbone)."""
    from baselines.runs import CONFIG, load_run, run_status, train_run

    method, suite, run, seed, budget = job
    start = time.perf_counter()
    run_dir = pathlib.Path(run)
    if (run_dir / CONFIG).exists():
        load_run(run_dir, suite)
        if (run_status(run_dir) or {}).get("finished"):
            return 0.0
        train_run(suite, run_dir, resume=True, progress=False)
    else:
        train_run(suite, run_dir, seed=seed, budget=budget, method=method, progress=False)
    return time.perf_counter() - start


def _missing(results: pathlib.Path, suite: str, method: str, seed: int) -> list[str]:
    from leaderboard.store import record_path

    s = shiftbench.suite(suite)
    return [sp for sp in s.split_names if not record_path(results, s.versioned_name, sp, method, seed).exists()]


def _score_run_stage(job: tuple[str, str, int, str]) -> float:
    """Score one training run on every split it has no record of yet (0 s when none is missing)."""
    from baselines.runs import load_run, method_name
    from leaderboard.protocol import score_run

    suite, run, seed, results = job
    start = time.perf_counter()
    missing = _missing(pathlib.Path(results), suite, method_name(load_run(run, suite)), seed)
    if not missing:
        return 0.0
    score_run(run, results, splits=missing)
    return time.perf_counter() - start


def _score_family_stage(job: tuple[str, str, int, str]) -> float:
    """Score one seed's family with each selector on every split it has no record of yet (0 s when none is)."""
    from diametr.family import FamilyAgent, load_family
    from leaderboard.protocol import score_family

    suite, family_dir, seed, results = job
    results_dir = pathlib.Path(results)
    start, scored = time.perf_counter(), False
    family = load_family(family_dir, suite)
    for selector in ("adapt", "mid", "conservative"):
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


class _Timings:
    """Every job's wall time (seconds, measured in its process), kept in ``path`` across calls."""

    def __init__(self, path: pathlib.Path, progress: bool) -> None:
        self.path, self.progress = path, progress
        self.values: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}

    def record(self, stage: str, seconds: float) -> None:
        from tqdm.auto import tqdm

        if seconds > 0:  # a reused stage keeps the time it took when it ran
            self.values[stage] = round(seconds, 1)
        atomic_write(self.path, lambda f: f.write(json.dumps(self.values, indent=1).encode()))
        if self.progress:
            tqdm.write(f"[reproduce] {stage}: {self.values.get(stage, 0):.0f} s")


class _Pipeline:
    """The jobs of every seed in one pool: the trainings (RL2, VariBAD, HyperX), then the family's first stages
    from RL2's run, its members (each as soon as it is ready), and each run's and family's scoring; each job is
    queued when what it needs has finished, and handed to the pool only when a worker is free, so that after
    Ctrl-C no queued job starts."""

    def __init__(self, suite, out, budget, seeds, methods, task_model, rejection_sampling, timings, progress):
        from baselines.progress import Progress
        from diametr.family import variant_tag

        self.suite, self.budget, self.seeds, self.timings = suite, budget, seeds, timings
        self.methods, self.task_model, self.rejection_sampling = methods, task_model, rejection_sampling
        self.tag = variant_tag(task_model, rejection_sampling)
        self.runs, self.results = out / "runs", out / "results"
        self.trained = [m for m in ("rl2", "varibad", "hyperx") if m in methods]
        names = {"rl2": "rl2-sac", "varibad": "varibad", "hyperx": "hyperx"}
        self.run_dirs = {(m, seed): self._run_dir(names[m], seed) for m in self.trained for seed in seeds}
        self.families = {seed: self._run_dir(f"diametr{self.tag}", seed) for seed in seeds}
        self.builds, self.family_args, self.left, self.futures = {}, {}, {}, {}
        self.queued: collections.deque = collections.deque()  # (kind, seed, label, func, arg) not yet in the pool
        self.bar = Progress(0, f"reproduce {suite}", "job", enabled=progress, every_s=0)

    def _run_dir(self, stem: str, seed: int) -> pathlib.Path:
        from baselines.runs import default_run_dir

        return default_run_dir(self.runs, stem, self.suite, seed)

    def run(self, workers: int) -> bool:
        """Run every job in ``workers`` processes; whether Ctrl-C stopped them (trainings at their checkpoints)."""
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        from baselines.checkpoint import Interrupted, StopRequest, defer_sigint

        self.stop = StopRequest()  # Ctrl-C: no new job starts, trainings stop at their next checkpoint
        context = mp.get_context("spawn")
        with self.stop, ProcessPoolExecutor(workers, mp_context=context, initializer=defer_sigint) as self.pool:
            self.workers = workers
            for method in self.trained:
                for seed in self.seeds:
                    job = (method, self.suite, str(self.run_dirs[method, seed]), seed, self.budget)
                    self._submit(method, seed, f"{method}_training_seed{seed}", _train_stage, job)
            while self.futures:
                done, _ = wait(self.futures, return_when=FIRST_COMPLETED)
                for future in done:
                    kind, seed, label = self.futures.pop(future)
                    if self.stop.requested and isinstance(future.exception(), Interrupted):
                        continue  # a training stopped at its checkpoint; the rerun resumes it
                    self.timings.record(label, future.result())  # a failed job raises here, naming its error
                    self.bar.update(1, done=label)
                    self._finished(kind, seed)
                self._fill()
        self.bar.close()
        return self.stop.requested

    def _submit(self, kind: str, seed: int, label: str, func, arg) -> None:
        self.bar.grow(1)
        self.queued.append((kind, seed, label, func, arg))
        self._fill()

    def _fill(self) -> None:
        """Hand queued jobs to the pool while a worker is free; after Ctrl-C, drop them (a rerun resumes)."""
        if self.stop.requested:
            self.queued.clear()
        while self.queued and len(self.futures) < self.workers:
            kind, seed, label, func, arg = self.queued.popleft()
            self.futures[self.pool.submit(func, arg)] = (kind, seed, label)

    def _finished(self, kind: str, seed: int) -> None:
        """Submit what a finished job of ``kind`` makes ready."""
        from diametr.build import FamilyBuild

        if kind in self.trained:
            job = (self.suite, str(self.run_dirs[kind, seed]), seed, str(self.results))
            self._submit("score", seed, f"{kind}_scoring_seed{seed}", _score_run_stage, job)
            if kind == "rl2" and "diametr" in self.methods:
                self._family(seed)
        elif kind == "family":  # its stages are on disk now: this build reuses them and hands out members
            self.builds[seed] = FamilyBuild(**{**self.family_args[seed], "resume": True})
            self.left[seed] = 0
            self._members(seed, self.builds[seed].prepare())
        elif kind == "member":
            self.left[seed] -= 1
            self._members(seed, self.builds[seed].ready_jobs())  # Adapt-RS: the next member, now ready

    def _family(self, seed: int) -> None:
        """Score seed's family if it is built, else submit its first stages."""
        from diametr.family import FAMILY

        if (self.families[seed] / FAMILY).is_file():
            self._score_family(seed)
            return
        self.family_args[seed] = {
            "suite": self.suite,
            "rl2_run": str(self.run_dirs["rl2", seed]),
            "out": str(self.families[seed]),
            "budget": self.budget,
            "task_model": self.task_model,
            "resume": (self.families[seed] / "run.json").is_file(),
            "rejection_sampling": self.rejection_sampling,
            # a variant copies the structured family's epsilon = 0 member: the same training
            "reuse_from": str(self._run_dir("diametr", seed)) if self.tag else None,
        }
        label = f"diametr{self.tag}_task_model_seed{seed}"
        self._submit("family", seed, label, _family_stage, self.family_args[seed])

    def _members(self, seed: int, jobs: list[MemberJob]) -> None:
        """Submit ``jobs`` of seed's family; once none is left in flight, finish the family and score it."""
        self.left[seed] += len(jobs)
        for job in jobs:
            self._submit("member", seed, f"diametr{self.tag}_member_seed{seed}_eps{job.epsilon:g}", _member_stage, job)
        if self.left[seed] == 0:
            self.builds[seed].finish()
            self._score_family(seed)

    def _score_family(self, seed: int) -> None:
        job = (self.suite, str(self.families[seed]), seed, str(self.results))
        self._submit("score", seed, f"diametr{self.tag}_scoring_seed{seed}", _score_family_stage, job)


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
    methods: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run (or resume) the whole comparison on ``suite``; returns the stage wall times and the table's path.

    Args:
        workers: processes that run the jobs (RL2 trainings, family members, scoring).
        task_model: out of support, the families' reward VAE (``structured``, the default, or ``vanilla``: the
            Fig. 8 ablation, whose families ``OUT/runs/diametr-vanilla-SUITE-seedN`` reuse the RL2 runs and
            references already in ``OUT``); in support none (the adversary reweights train tasks).
        rejection_sampling: the Adapt-RS families of appendix I (``OUT/runs/diametr-rs-SUITE-seedN``), also next
            to the runs already in ``OUT``.
        methods: what to train and score, from :data:`METHODS` (``diametr`` needs ``rl2``); default all, and for a
            DiAMetR variant (``task_model`` vanilla, ``rejection_sampling``) RL2 and DiAMetR.
    """
    from baselines.checkpoint import Interrupted
    from baselines.runs import check_run_seed
    from diametr.family import variant_tag
    from diametr.task_fit import resolve_variant

    s = shiftbench.suite(suite)
    resolve_variant(
        s.versioned_name, task_model, rejection_sampling
    )  # refuse a variant that does not apply before training
    seeds = [check_run_seed(v, "each seed") for v in seeds]
    methods = _check_methods(methods, variant=bool(variant_tag(task_model, rejection_sampling)))
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct integers, got {list(seeds)}")
    out = pathlib.Path(out)
    writable_dir(out / "runs", "the reproduce directory's runs/")
    writable_dir(out / "results", "the reproduce directory's results/")
    tag = variant_tag(task_model, rejection_sampling)
    timings = _Timings(out / f"reproduce{tag}.json", progress)
    began = time.perf_counter()
    pipeline = _Pipeline(
        s.versioned_name, out, budget, seeds, methods, task_model, rejection_sampling, timings, progress
    )
    if pipeline.run(workers):
        raise Interrupted(
            f"reproduce {s.versioned_name} stopped: finished stages, records and checkpoints are kept in {out}; "
            "run the same command again to resume"
        )
    _score_references(s, out / "results", timings)
    family = pipeline.families[seeds[0]] if "diametr" in methods else None
    table = _publish(s, out, family, seeds[0], reps, task_model, rejection_sampling, timings)
    timings.record("total_this_call", time.perf_counter() - began)
    if progress:
        print(table)
    return {"timings": timings.values, "table": out / "table.md", "site": out / "site" / "index.html"}


def _check_methods(methods: Sequence[str] | None, variant: bool) -> tuple[str, ...]:
    """``methods`` in :data:`METHODS` order, checked (a ValueError names what is allowed)."""
    if methods is None:
        return ("rl2", "diametr") if variant else METHODS
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"methods must be a non-empty list of {', '.join(METHODS)}, got {list(methods)}")
    if "diametr" in methods and "rl2" not in methods:
        raise ValueError("methods: diametr needs rl2 (a family starts from the RL2 run); add rl2")
    if variant and set(methods) != {"rl2", "diametr"}:
        raise ValueError("methods: a DiAMetR variant (--task-model, --rejection-sampling) trains rl2,diametr only")
    return tuple(m for m in METHODS if m in methods)


def _score_references(s, results: pathlib.Path, timings: _Timings) -> None:
    """The references' records (the oracle; on PointNav the scripted searcher), once for every seed set."""
    from leaderboard.protocol import score_reference

    start = time.perf_counter()
    references = ["oracle"] + (["scripted-searcher"] if s.family.name == "PointNav" else [])
    for name in references:
        missing = _missing(results, s.versioned_name, name, 0)
        if missing:
            score_reference(name, s.versioned_name, results, splits=missing)
    timings.record("scoring_references", time.perf_counter() - start)


def _publish(s, out, family_dir, seed, reps, task_model, rejection_sampling, timings: _Timings) -> str:
    """Build the page from the suite's records, with the visitation maps of ``family_dir`` (navigation suites);
    returns the suite's table (Markdown), also written to ``OUT/table.md``."""
    from diametr.family import load_family, variant_tag
    from leaderboard import figures
    from leaderboard.site import publish
    from leaderboard.store import read_store

    start = time.perf_counter()
    results = out / "results"
    records = [r for r in read_store(results) if r["suite"] == s.versioned_name]
    extra = []
    if s.family.name in figures.NAV_FAMILIES and family_dir is not None:
        family = load_family(family_dir, s.versioned_name)
        members = {f"eps = {e:g}": agent for e, agent in zip(family.epsilons, family.agents, strict=True)}
        tag = variant_tag(task_model, rejection_sampling)
        for split in (s.split_names[0], s.split_names[-2]):
            stem = out / "figures" / f"{s.versioned_name}-{split}-family{tag}-visitation"
            variant = ("vanilla-VAE " if task_model == "vanilla" else "") + ("Adapt-RS " if rejection_sampling else "")
            caption = f"{variant}family members on {split} (seed {seed})"
            extra.append((figures.visitation(members, s.versioned_name, split, stem)[0], caption))
    title = f"ShiftBench: {s.versioned_name}"
    publish(records, out / "site", reps=reps, title=title, source=str(results), extra_figures=extra, progress=True)
    table = (out / "site" / "tables" / f"{s.versioned_name}.md").read_text()
    atomic_write(out / "table.md", lambda f: f.write(table.encode()))
    timings.record("publishing", time.perf_counter() - start)
    return table
