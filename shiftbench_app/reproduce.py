"""``shiftbench reproduce SUITE``: the main job, every stage of the paper's comparison, resumable.

For each seed: train RL2 (the epsilon = 0 policy, recurrent SAC), train the DiAMetR family from it, train
VariBAD and HyperX; score RL2, VariBAD and HyperX (each fine-tuned on each split by its own learner), DiAMetR
(Adapt: Thompson sampling over the family), (Mid) and (Conservative) on every split by the protocol; score the
reference agents once; then publish the leaderboard of the results (tables, figures, the page) through
:mod:`leaderboard.site`, with the visitation maps of the first seed's family (Fig. 20). ``methods`` chooses
among ``rl2``, ``diametr``, ``varibad`` and ``hyperx`` (:data:`METHODS`; DiAMetR needs RL2). A stage that
finished is reused when the command runs again; an unfinished training resumes from its checkpoint; a record
that exists is not scored again.

Every stage is a task of one :class:`baselines.scheduler.Scheduler` (Ray: local by default, a cluster with
``address``), each starting as soon as the stages it needs have finished (seed 0's members train while seed 2's
RL2 still does), so every CPU stays busy; what is done is not handed to it again, so a rerun of a finished
reproduce starts nothing but the table. Every stage's wall time (measured in its process) and the node it ran on,
and the whole call's time, go to ``OUT/reproduce.json`` (``reproduce-vanilla.json`` for the ablation).

Layout::

    OUT/runs/rl2-sac-SUITE-seedN/      RL2 runs
    OUT/runs/diametr-SUITE-seedN/      families (diametr-vanilla-SUITE-seedN: the Fig. 8 ablation)
    OUT/runs/varibad-SUITE-seedN/      VariBAD runs (hyperx-SUITE-seedN: HyperX's)
    OUT/results/*.json                 result records
    OUT/site/                          the leaderboard (index.html, tables/, figures/)
    OUT/table.md                       the suite's table (also printed)
"""

from __future__ import annotations

import json
import os
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import shiftbench
from baselines.scripted import SEARCHED, has_oracle
from shiftbench.io import atomic_write, writable_dir

__all__ = ["METHODS", "Plan", "Timings", "check_checkpoint_every", "check_methods", "reproduce"]

#: What ``reproduce`` can train and score: RL2, the DiAMetR family (from RL2's run), VariBAD, HyperX.
METHODS = ("rl2", "diametr", "varibad", "hyperx")
#: The run directory name of each trained method (RL2: its recurrent SAC backbone).
_RUN_STEMS = {"rl2": "rl2-sac", "varibad": "varibad", "hyperx": "hyperx"}
_SELECTORS = ("adapt", "mid", "conservative")


# ---------------------------------------------------------------------------------------- the stages (tasks)
# Each runs in a scheduler's worker, takes one picklable argument and returns whether it did any work (a stage
# that found its work done returns False, and its earlier wall time is kept).
def _train_stage(job: tuple[str, str, str, int, str, float]) -> bool:
    """Train (or resume, or reuse when finished) the run of ``method`` (``rl2``: its sac backbone)."""
    from baselines.runs import CONFIG, load_run, run_status, train_run

    method, suite, run, seed, budget, every_s = job
    run_dir = pathlib.Path(run)
    if (run_dir / CONFIG).exists():
        load_run(run_dir, suite)
        if (run_status(run_dir) or {}).get("finished"):
            return False
        train_run(suite, run_dir, resume=True, checkpoint_every_s=every_s, progress=False)
    else:
        train_run(suite, run_dir, seed=seed, budget=budget, method=method, checkpoint_every_s=every_s, progress=False)
    return True


def _missing(results: pathlib.Path, suite: str, method: str, seed: int) -> list[str]:
    from leaderboard.store import record_path

    s = shiftbench.suite(suite)
    return [sp for sp in s.split_names if not record_path(results, s.versioned_name, sp, method, seed).exists()]


def _score_run_stage(job: tuple[str, str, int, str]) -> bool:
    """Score one training run on every split it has no record of yet."""
    from baselines.runs import load_run, method_name
    from leaderboard.protocol import score_run

    suite, run, seed, results = job
    missing = _missing(pathlib.Path(results), suite, method_name(load_run(run, suite)), seed)
    if missing:
        score_run(run, results, splits=missing)
    return bool(missing)


def _family_stage(settings: dict[str, Any]) -> bool:
    """A family's first stages (checks, dataset, task model or train tasks): the vanilla VAE's GRU takes minutes,
    and its members wait for it, not the other seeds."""
    from diametr.build import FamilyBuild
    from diametr.family import RUN

    FamilyBuild.from_settings(settings, resume=(pathlib.Path(settings["out"]) / RUN).is_file()).prepare()
    return True


def _finish_family_stage(settings: dict[str, Any]) -> bool:
    """Write ``family.json`` once every member has finished."""
    from diametr.build import FamilyBuild

    FamilyBuild.from_settings(settings, resume=True).finish()
    return True


def _score_family_stage(job: tuple[str, str, int, str]) -> bool:
    """Score one seed's family with each selector on every split it has no record of yet."""
    from diametr.family import FamilyAgent, load_family
    from leaderboard.protocol import score_family

    suite, family_dir, seed, results = job
    results_dir, scored = pathlib.Path(results), False
    family = load_family(family_dir, suite)
    for selector in _SELECTORS:
        missing = _missing(results_dir, suite, FamilyAgent(family, selector).method, seed)
        if missing:
            score_family(family_dir, results_dir, selector=selector, splits=missing)
            scored = True
    return scored


def references(suite: str) -> list[str]:
    """The reference agents scored beside the methods: the oracle where the family has one
    (:func:`baselines.scripted.has_oracle`), and the scripted searcher where the family has one
    (:func:`baselines.scripted.searcher`)."""
    family = shiftbench.suite(suite).family
    return (["oracle"] if has_oracle(suite) else []) + (["scripted-searcher"] if family.name in SEARCHED else [])


def _references_stage(job: tuple[str, str]) -> bool:
    """The references' records on every split (once for every seed set: they are not trained)."""
    from leaderboard.protocol import score_reference

    suite, results = job
    for name in references(suite):
        missing = _missing(pathlib.Path(results), suite, name, 0)
        if missing:
            score_reference(name, suite, results, splits=missing)
    return True


def _publish_stage(job: dict[str, Any]) -> str:
    """Build the page of every record in ``OUT/results``, with the visitation maps of the families named
    (navigation suites, Fig. 20); returns the tables (Markdown), also written to ``OUT/table.md``."""
    from diametr.family import load_family
    from leaderboard import figures
    from leaderboard.site import publish
    from leaderboard.store import read_store

    out = pathlib.Path(job["out"])
    records = [r for r in read_store(out / "results") if r["suite"] in job["suites"]]
    extra = []
    for suite, family_dir, seed, tag, variant in job["visitation"]:
        s = shiftbench.suite(suite)
        if s.family.name not in figures.NAV_FAMILIES:
            continue
        family = load_family(family_dir, suite)
        members = {f"eps = {e:g}": agent for e, agent in zip(family.epsilons, family.agents, strict=True)}
        for split in (s.split_names[0], s.split_names[-2]):
            stem = out / "figures" / f"{suite}-{split}-family{tag}-visitation"
            caption = f"{variant}family members on {split} (seed {seed})"
            extra.append((figures.visitation(members, suite, split, stem)[0], caption))
    publish(
        records,
        out / "site",
        reps=job["reps"],
        title=job["title"],
        source=f"{out.name}/results",  # not the absolute path: the page is for others to read
        extra_figures=extra,
        progress=False,
    )
    tables = "\n".join((out / "site" / "tables" / f"{suite}.md").read_text() for suite in job["suites"])
    atomic_write(out / "table.md", lambda f: f.write(tables.encode()))
    return tables


# ------------------------------------------------------------------------------------------------- timings
class Timings:
    """Every stage's wall time (seconds, measured in its process) and the Ray node it ran on, kept in ``path``
    across calls: ``{label: {"seconds": s, "node": id}}`` (files of older versions held the seconds alone)."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = path
        saved = json.loads(path.read_text()) if path.exists() else {}
        self.values: dict[str, dict[str, Any]] = {
            k: v if isinstance(v, dict) else {"seconds": v} for k, v in saved.items()
        }

    def record(self, label: str, result: dict[str, Any]) -> None:
        """Keep a finished stage's time, unless it found its work done (it keeps the time it took when it ran)."""
        if result["value"] is False:
            return
        self.values[label] = {"seconds": round(result["seconds"], 1), "node": result["node"]}
        self.save()

    def total(self, seconds: float) -> None:
        self.values["total_this_call"] = {"seconds": round(seconds, 1)}
        self.save()

    def save(self) -> None:
        atomic_write(self.path, lambda f: f.write(json.dumps(self.values, indent=1).encode()))


# ---------------------------------------------------------------------------------------------------- plan
class Plan:
    """The stages of one suite in one output directory, added to a scheduler: the trainings (RL2, VariBAD,
    HyperX), the family's first stages from RL2's run, its members, ``family.json``, each run's and family's
    scoring, and the references. A stage whose work is on disk is not added (its dependents need not wait).

    Args:
        epsilons: the families' members (default: the budget's).
        checkpoint_every_s: seconds of a training's or a member's work between two of its checkpoints (what a
            killed task loses at most).
        prefix: put before every stage label (a sweep runs several suites and budgets in one scheduler).
    """

    def __init__(
        self,
        suite,
        out,
        budget,
        seeds,
        methods,
        task_model=None,
        rejection_sampling=False,
        epsilons=None,
        checkpoint_every_s=120.0,
        prefix="",
    ):
        from baselines.registry import learner_config
        from baselines.runs import learner_name
        from diametr.config import diametr_config
        from diametr.family import variant_tag
        from diametr.task_fit import resolve_variant

        # absolute: a task on another node (or in a worker whose directory is not ours) reads the same files
        self.suite, self.out, self.budget, self.seeds = suite, pathlib.Path(out).absolute(), budget, list(seeds)
        self.methods, self.task_model, self.rejection_sampling = methods, task_model, rejection_sampling
        self.overrides = {} if epsilons is None else {"epsilons": tuple(epsilons)}
        self.prefix = prefix
        self.checkpoint_every_s = check_checkpoint_every(checkpoint_every_s)
        self.tag = variant_tag(task_model, rejection_sampling)
        self.runs, self.results = self.out / "runs", self.out / "results"
        self.trained = [m for m in ("rl2", "varibad", "hyperx") if m in methods]
        for m in self.trained:  # refuse a budget a method has no row for before anything runs
            learner_config(learner_name({"method": m, "backbone": "sac"}), suite, budget)
        if "diametr" in methods:
            resolve_variant(suite, task_model, rejection_sampling)
            diametr_config(suite, budget, **self.overrides)
        self.run_dirs = {(m, seed): self._run_dir(_RUN_STEMS[m], seed) for m in self.trained for seed in self.seeds}
        self.families = {seed: self._run_dir(f"diametr{self.tag}", seed) for seed in self.seeds}
        self.scoring: list[str] = []  # the labels the page waits for

    def _run_dir(self, stem: str, seed: int) -> pathlib.Path:
        from baselines.runs import default_run_dir

        return default_run_dir(self.runs, stem, self.suite, seed)

    def add_to(self, scheduler) -> list[str]:
        """Add the stages still to run; returns the labels of its scoring stages (all it adds end in them)."""
        for method in self.trained:
            for seed in self.seeds:
                self._run(scheduler, method, seed)
        if "diametr" in self.methods:
            for seed in self.seeds:
                self._family(scheduler, seed)
        if not self.tag and any(_missing(self.results, self.suite, r, 0) for r in references(self.suite)):
            job = (self.suite, str(self.results))
            self.scoring.append(scheduler.add(self.prefix + "scoring_references", _references_stage, job))
        return self.scoring

    def _run(self, scheduler, method: str, seed: int) -> None:
        from baselines.runs import CONFIG, run_status

        run = self.run_dirs[method, seed]
        trained = None
        if not ((run / CONFIG).is_file() and (run_status(run) or {}).get("finished")):
            job = (method, self.suite, str(run), seed, self.budget, self.checkpoint_every_s)
            trained = scheduler.add(f"{self.prefix}{method}_training_seed{seed}", _train_stage, job, long=True)
        if trained or _missing(self.results, self.suite, _RUN_STEMS[method], seed):
            job = (self.suite, str(run), seed, str(self.results))
            label = f"{self.prefix}{method}_scoring_seed{seed}"
            self.scoring.append(scheduler.add(label, _score_run_stage, job, after=[trained]))

    def family_settings(self, seed: int) -> dict[str, Any]:
        """The :class:`~diametr.build.FamilyBuild` keywords of seed's family."""
        return {
            "suite": self.suite,
            "rl2_run": str(self.run_dirs["rl2", seed]),
            "out": str(self.families[seed]),
            "budget": self.budget,
            "seed": None,
            "task_model": self.task_model,
            "checkpoint_every_s": self.checkpoint_every_s,
            "rejection_sampling": self.rejection_sampling,
            # a variant copies the structured family's epsilon = 0 member: the same training
            "reuse_from": str(self._run_dir("diametr", seed)) if self.tag else None,
            "overrides": self.overrides,
        }

    def _family(self, scheduler, seed: int) -> None:
        from diametr.build import member_stages
        from diametr.family import FAMILY, family_method

        name = f"{self.prefix}diametr{self.tag}"
        finished = None
        if not (self.families[seed] / FAMILY).is_file():
            settings = self.family_settings(seed)
            rl2 = f"{self.prefix}rl2_training_seed{seed}"
            first = scheduler.add(f"{name}_task_model_seed{seed}", _family_stage, settings, after=[rl2])
            members = member_stages(scheduler, settings, first, label=lambda e: f"{name}_member_seed{seed}_eps{e:g}")
            finished = scheduler.add(f"{name}_family_seed{seed}", _finish_family_stage, settings, after=members)
        methods = [family_method(sel, self.task_model, self.rejection_sampling) for sel in _SELECTORS]
        if finished or any(_missing(self.results, self.suite, m, seed) for m in methods):
            job = (self.suite, str(self.families[seed]), seed, str(self.results))
            label = f"{name}_scoring_seed{seed}"
            self.scoring.append(scheduler.add(label, _score_family_stage, job, after=[finished]))

    def visitation(self) -> list[tuple[str, str, int, str, str]]:
        """What the page draws the family members' visitation maps of: the first seed's family."""
        if "diametr" not in self.methods:
            return []
        variant = ("vanilla-VAE " if self.task_model == "vanilla" else "") + (
            "Adapt-RS " if self.rejection_sampling else ""
        )
        return [(self.suite, str(self.families[self.seeds[0]]), self.seeds[0], self.tag, variant)]


def publish_stage(scheduler, out: pathlib.Path, suites, after, visitation, reps: int, title: str, label: str):
    """Add the page's stage for ``out`` when any stage before it runs or the page is missing; its label or None."""
    if not after and (out / "site" / "index.html").is_file() and (out / "table.md").is_file():
        return None
    job = {"out": str(out), "suites": list(suites), "visitation": visitation, "reps": reps, "title": title}
    return scheduler.add(label, _publish_stage, job, after=after)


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
    address: str | None = None,
    checkpoint_every_s: float = 120.0,
) -> dict[str, Any]:
    """Run (or resume) the whole comparison on ``suite``; returns the stage wall times and the table's path.

    Args:
        workers: CPUs of the local Ray cluster that runs the stages (1: in this process); on a cluster
            (``address``) its own.
        task_model: out of support, the families' reward VAE (``structured``, the default, or ``vanilla``: the
            Fig. 8 ablation, whose families ``OUT/runs/diametr-vanilla-SUITE-seedN`` reuse the RL2 runs and
            references already in ``OUT``); in support none (the adversary reweights train tasks).
        rejection_sampling: the Adapt-RS families of appendix I (``OUT/runs/diametr-rs-SUITE-seedN``), also next
            to the runs already in ``OUT``.
        methods: what to train and score, from :data:`METHODS` (``diametr`` needs ``rl2``); default all, and for a
            DiAMetR variant (``task_model`` vanilla, ``rejection_sampling``) RL2 and DiAMetR.
        address: a Ray cluster (``"host:port"``, ``"ray://host:port"``; default ``RAY_ADDRESS``, else local),
            whose nodes all mount ``out`` at the same path.
        checkpoint_every_s: seconds of a training's work between two of its checkpoints.
    """
    from baselines.checkpoint import Interrupted
    from baselines.runs import check_run_seed
    from baselines.scheduler import Scheduler
    from diametr.family import variant_tag

    s = shiftbench.suite(suite)
    seeds = [check_run_seed(v, "each seed") for v in seeds]
    methods = check_methods(methods, variant=bool(variant_tag(task_model, rejection_sampling)))
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct integers, got {list(seeds)}")
    plan = Plan(  # refuses what does not apply before anything is written
        s.versioned_name,
        out,
        budget,
        seeds,
        methods,
        task_model,
        rejection_sampling,
        checkpoint_every_s=checkpoint_every_s,
    )
    out = plan.out
    writable_dir(out / "runs", "the reproduce directory's runs/")
    writable_dir(out / "results", "the reproduce directory's results/")
    timings = Timings(out / f"reproduce{plan.tag}.json")
    began = time.perf_counter()
    scheduler = Scheduler(
        f"reproduce {s.versioned_name}", workers, address, progress, unit="stage", on_done=timings.record, shared=out
    )
    scoring = plan.add_to(scheduler)
    title = f"ShiftBench: {s.versioned_name}"
    page = publish_stage(scheduler, out, [s.versioned_name], scoring, plan.visitation(), reps, title, "publishing")
    outcome = scheduler.run()
    if outcome.interrupted:
        raise Interrupted(
            f"reproduce {s.versioned_name} stopped: finished stages, records and checkpoints are kept in {out}; "
            "run the same command again to resume"
        )
    outcome.raise_failure()
    timings.total(time.perf_counter() - began)
    table = outcome.results[page]["value"] if page else (out / "table.md").read_text()
    if progress:
        print(table)
    return {"timings": timings.values, "table": out / "table.md", "site": out / "site" / "index.html"}


def check_checkpoint_every(value: Any, name: str = "checkpoint_every_s") -> float:
    """A training's seconds of work between two checkpoints, checked: a finite number >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
        raise ValueError(f"{name} must be a number of seconds >= 0, got {value!r}")
    return float(value)


def check_methods(methods: Sequence[str] | None, variant: bool = False) -> tuple[str, ...]:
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
