"""``shiftbench sweep SPEC.yaml``: a grid of suites x methods x seeds x budgets (x the families' epsilons) run as
the stages of one :class:`baselines.scheduler.Scheduler`, locally or on a Ray cluster; resumable.

The spec (YAML)::

    suites: [PointNav-OOS, WindNav-OOS]   # any registered suites (the current version unless -vN is given)
    methods: [rl2, diametr]               # from rl2, diametr, varibad, hyperx (diametr needs rl2)
    seeds: [0, 1]
    budgets: [smoke]                      # from smoke, default, paper
    epsilons: [0.0, 0.4]                  # optional: the families' members (default: each budget's)
    checkpoint_every_s: 120               # optional: a training's work between checkpoints (default 120)
    out: sweep                            # optional: the output directory (``--out`` overrides it)

Each budget is one results store with the layout of ``shiftbench reproduce`` (every suite's runs and records
side by side)::

    OUT/<budget>/runs/ results/ site/ table.md
    OUT/sweep.json                        every stage's wall time and the Ray node it ran on

A stage whose work is on disk (a finished run, a finished member, a record) is not handed to the scheduler, so a
sweep run again resumes it, and one that has finished starts nothing (no Ray either). At the end each budget's
page is built from every record of its store, and its tables are printed. On a cluster ``OUT`` must be on a
filesystem every node mounts at the same path (:mod:`baselines.scheduler` says why and checks it).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import time
from typing import Any

import shiftbench
from shiftbench.io import writable_dir

__all__ = ["SweepSpec", "load_spec", "sweep"]

_KEYS = ("suites", "methods", "seeds", "budgets", "epsilons", "checkpoint_every_s", "out")


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A sweep's grid, checked (:func:`load_spec`); ``suites`` are versioned names."""

    suites: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    budgets: tuple[str, ...]
    epsilons: tuple[float, ...] | None = None
    checkpoint_every_s: float = 120.0
    out: str = "sweep"


def load_spec(path: str | os.PathLike) -> SweepSpec:
    """Read and check a sweep's YAML file; a ``ValueError`` names the file, the key and what is allowed."""
    import yaml

    from baselines.rl2 import BUDGETS
    from baselines.runs import check_run_seed
    from diametr.config import check_epsilons
    from shiftbench_app.reproduce import check_checkpoint_every, check_methods

    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a sweep is a mapping of {', '.join(_KEYS)}, got {type(data).__name__}")
    unknown = sorted(str(k) for k in data if k not in _KEYS)
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown}; a sweep has {', '.join(_KEYS)}")

    def items(key: str, required: bool = True) -> list[Any] | None:
        value = data.get(key)
        if value is None and not required:
            return None
        if not isinstance(value, list) or not value:
            raise ValueError(f"{path}: {key} must be a non-empty list, got {value!r}")
        if len({repr(v) for v in value}) != len(value):
            raise ValueError(f"{path}: {key} must not repeat an item, got {value!r}")
        return value

    def each(key: str, check, values):
        out = []
        for v in values:
            try:
                out.append(check(v))
            except (ValueError, TypeError) as e:
                raise ValueError(f"{path}: {key}: {e}") from None
        return tuple(out)

    suites = each("suites", lambda v: shiftbench.suite(_text(v, "each suite")).versioned_name, items("suites"))
    if len(set(suites)) != len(suites):
        raise ValueError(f"{path}: suites name one suite twice: {list(suites)}")
    methods = each("methods", lambda v: _text(v, "each method"), items("methods"))
    try:
        methods = check_methods(methods)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    seeds = each("seeds", lambda v: check_run_seed(v, "each seed"), items("seeds"))
    budgets = each("budgets", lambda v: _choice(v, "each budget", BUDGETS), items("budgets"))
    epsilons = items("epsilons", required=False)
    if epsilons is not None:
        try:
            epsilons = check_epsilons([_number(v) for v in epsilons])
        except ValueError as e:
            raise ValueError(f"{path}: epsilons: {e}") from None
    try:
        every = check_checkpoint_every(data.get("checkpoint_every_s", 120.0))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    out = data.get("out", "sweep")
    if not isinstance(out, str) or not out.strip():
        raise ValueError(f"{path}: out must be a directory path, got {out!r}")
    return SweepSpec(suites, methods, seeds, budgets, epsilons, every, out)


def _text(value: Any, what: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string, got {value!r}")
    return value


def _choice(value: Any, what: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{what} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"each epsilon must be a number, got {value!r}")
    return float(value)


def sweep(
    spec: str | os.PathLike | SweepSpec,
    out: str | os.PathLike | None = None,
    workers: int = 2,
    address: str | None = None,
    reps: int = 2000,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) the sweep ``spec`` (a YAML path or a :class:`SweepSpec`) into ``out`` (default: the
    spec's); returns the stage timings and each budget's page.

    Args:
        workers: CPUs of the local Ray cluster (1: the stages run in this process); a cluster has its own.
        address: a Ray cluster (default ``RAY_ADDRESS``, else local).
        reps: bootstrap replicates of the pages' intervals.
    """
    from baselines.checkpoint import Interrupted
    from baselines.scheduler import Scheduler
    from shiftbench_app.reproduce import Plan, Timings, publish_stage

    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    out = pathlib.Path(spec.out if out is None else out).absolute()  # every node's tasks read the same files
    plans = {
        (suite, budget): Plan(
            suite,
            out / budget,
            budget,
            spec.seeds,
            spec.methods,
            epsilons=spec.epsilons,
            checkpoint_every_s=spec.checkpoint_every_s,
            prefix=f"{suite}/{budget}/",
        )
        for budget in spec.budgets
        for suite in spec.suites
    }  # every (suite, budget) checked before anything is written
    for budget in spec.budgets:
        writable_dir(out / budget / "runs", f"the sweep's {budget}/runs/")
        writable_dir(out / budget / "results", f"the sweep's {budget}/results/")
    timings = Timings(out / "sweep.json")
    began = time.perf_counter()
    scheduler = Scheduler("sweep", workers, address, progress, unit="stage", on_done=timings.record, shared=out)
    for budget in spec.budgets:
        scoring, visitation = [], []
        for suite in spec.suites:
            plan = plans[suite, budget]
            scoring += plan.add_to(scheduler)
            visitation += plan.visitation()
        title = f"ShiftBench sweep ({budget} budget)"
        publish_stage(scheduler, out / budget, spec.suites, scoring, visitation, reps, title, f"{budget}/publishing")
    outcome = scheduler.run()
    if outcome.interrupted:
        raise Interrupted(
            f"the sweep stopped: finished stages, records and checkpoints are kept in {out}; run it again to resume"
        )
    outcome.raise_failure()
    timings.total(time.perf_counter() - began)
    if progress:
        for budget in spec.budgets:
            print(f"## {budget} budget\n")
            print((out / budget / "table.md").read_text())
    return {"timings": timings.values, "sites": {b: out / b / "site" / "index.html" for b in spec.budgets}}
