"""Result records: one JSON file per (suite, split, method, seed), versioned, written atomically, never overwritten.

A record holds the raw per-meta-episode scores (eq. 14) and successes on the split's held-out tasks, the
adaptation curve when the method adapted at test time, and provenance (code and package versions, time, run).
Summaries are recomputed from the raw scores whenever a record is read.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import pathlib
import re
import tempfile
from importlib import metadata
from typing import Any

import numpy as np

import shiftbench

__all__ = ["SCHEMA_VERSION", "RecordError", "make_record", "read_record", "record_name", "write_record"]

SCHEMA_VERSION = 1
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


class RecordError(ValueError):
    """A record that cannot be written or read as asked; the message names the field or the file."""


def record_name(suite: str, split: str, method: str, seed: int) -> str:
    """The file name of a record: ``<suite>__<split>__<method>__seed<seed>.json``."""
    if not _NAME.match(method):
        raise RecordError(f"method must be letters, digits and _.+- (it names a file), got {method!r}")
    return f"{suite}__{split}__{method}__seed{seed}.json"


def _packages() -> dict[str, str]:
    out = {}
    for name in ("shiftbench", "numpy", "torch", "gymnasium", "stable-baselines3"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def make_record(
    *,
    suite: str,
    split: str,
    method: str,
    seed: int,
    scores: np.ndarray,
    successes: np.ndarray,
    inner_returns: np.ndarray,
    budget: str,
    adaptation_curve: list[float] | None = None,
    adaptation_budget: tuple[int, int] | None = None,
    run: str | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A schema-``SCHEMA_VERSION`` record of one method's meta-episodes on one split's held-out tasks."""
    s = shiftbench.suite(suite)
    s.split(split)  # refuses a split the suite does not have
    scores = np.asarray(scores, dtype=np.float64)
    record = {
        "schema_version": SCHEMA_VERSION,
        "suite": s.name,
        "split": split,
        "method": method,
        "seed": int(seed),
        "budget": budget,
        "scores": scores.tolist(),
        "successes": np.asarray(successes, dtype=bool).tolist(),
        "inner_returns": np.asarray(inner_returns, dtype=np.float64).tolist(),
        "summary": {"score_mean": float(scores.mean()), "success_rate": float(np.mean(successes))},
        "adaptation": None
        if adaptation_curve is None
        else {
            "iterations": adaptation_budget[0],
            "meta_episodes_per_iteration": adaptation_budget[1],
            "curve": [float(v) for v in adaptation_curve],
        },
        "run": run,
        "code_version": shiftbench.__version__,
        "packages": _packages(),
        "created": dt.datetime.now(dt.timezone.utc).isoformat(),
        "extra": extra or {},
    }
    record_name(s.name, split, method, seed)
    return record


def write_record(record: dict[str, Any], results_dir: str | os.PathLike, force: bool = False) -> pathlib.Path:
    """Write ``record`` into ``results_dir`` atomically; an existing record is replaced only when ``force``."""
    results_dir = pathlib.Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    path = results_dir / record_name(record["suite"], record["split"], record["method"], record["seed"])
    fd, tmp = tempfile.mkstemp(dir=results_dir, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(record, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic, and fails if the record exists
            except FileExistsError:
                raise RecordError(
                    f"record {path.name} already exists in {results_dir}; pass --force {path.name} to replace it"
                ) from None
    finally:
        pathlib.Path(tmp).unlink(missing_ok=True)
    return path


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """A record read back, its summary recomputed from the raw scores."""
    path = pathlib.Path(path)
    record = json.loads(path.read_text())
    version = record.get("schema_version")
    if version != SCHEMA_VERSION:
        raise RecordError(f"{path.name}: schema_version must be {SCHEMA_VERSION}, got {version!r}")
    scores = np.asarray(record["scores"], dtype=np.float64)
    if scores.ndim != 1 or not np.all(np.isfinite(scores)):
        raise RecordError(f"{path.name}: scores must be a list of finite numbers")
    record["summary"] = {
        "score_mean": float(scores.mean()) if len(scores) else math.nan,
        "success_rate": float(np.mean(record["successes"])) if record["successes"] else math.nan,
    }
    return record
