"""Result records: one JSON file per (suite, split, method, seed), versioned; :mod:`leaderboard.store` writes them
atomically, never overwriting one unless asked, and reads them back.

A record holds the raw per-meta-episode scores (eq. 14) and successes on the split's held-out tasks (in the
order of ``Suite.heldout_tasks(split)``), the adaptation curve when the method adapted at test time, what a
test-time selector did when the method is a family (DiAMetR(Adapt)), and provenance (code and package versions,
time, run). Summaries are recomputed from the raw scores whenever a record is read.

Schema history: 1; 2 adds ``selection``; 3 adds ``code_commit`` and ``code_dirty`` (the git commit of the code
that made the record and whether its tracked files had changes); 4 adds ``suite_fingerprint``
(:attr:`shiftbench.suites.Suite.fingerprint`); 5 names the suite version in ``suite`` (``"WindNav-OOS-v1"``,
:attr:`~shiftbench.suites.Suite.versioned_name`); 6 adds ``machine`` (:func:`shiftbench.provenance.machine`
of the machine that scored: a seed's scores can differ from one CPU to another). Records of earlier schemas are
read and upgraded (``selection``, ``code_commit``, ``code_dirty``, ``machine``: null; ``suite_fingerprint``: that
of version 0 of their suite; ``suite``: version 0's name: before schema 5 every suite had that one version); new
records are always written in the current schema.
"""

from __future__ import annotations

import datetime as dt
import functools
import math
import os
import pathlib
import urllib.parse
from typing import Any

import numpy as np

import shiftbench
from shiftbench.io import FileFormatError, read_json
from shiftbench.provenance import code_commit, machine, packages
from shiftbench.suites import PINNED_FINGERPRINTS, stored_suite

__all__ = [
    "FIELDS",
    "READABLE_VERSIONS",
    "SCHEMA_VERSION",
    "RecordError",
    "make_record",
    "read_record",
    "record_name",
    "score_bounds",
    "validate_record",
]

SCHEMA_VERSION = 6
#: Every schema version this reader knows.
READABLE_VERSIONS = (1, 2, 3, 4, 5, 6)
_MAX_METHOD = 100


class RecordError(ValueError):
    """A record that cannot be written or read as asked; the message names the field or the file."""


def record_name(suite: str, split: str, method: str, seed: int) -> str:
    """The file name of a record: ``<suite>__<split>__<method>__seed<seed>.json``.

    A method is any name of 1 to 100 printable characters; in the file name it is percent-encoded (letters,
    digits and ``_.-~`` stay as they are), so no name can leave the results directory or clash with another.
    """
    if not isinstance(method, str) or not 0 < len(method) <= _MAX_METHOD or not method.isprintable():
        raise RecordError(f"method must be 1 to {_MAX_METHOD} printable characters, got {method!r}")
    return f"{suite}__{split}__{urllib.parse.quote(method, safe='')}__seed{seed}.json"


@functools.cache
def score_bounds(suite: str) -> tuple[float, float]:
    """The range of one meta-episode's eq. 14 score (and of one inner episode's return) on ``suite``:
    ``[H * low, H * high]`` for a step reward in the env's ``reward_bounds`` ``[low, high]``."""
    import gymnasium as gym

    s = shiftbench.suite(suite)
    env = gym.make(s.env_id, meta_episode=False)
    try:
        low, high = env.unwrapped.reward_bounds
    finally:
        env.close()
    return s.family.horizon * float(low), s.family.horizon * float(high)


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
    selection: dict[str, Any] | None = None,
    run: str | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A schema-``SCHEMA_VERSION`` record of one method's meta-episodes on one split's held-out tasks (validated).

    ``selection``, for a family scored with a test-time selector: ``{"selector", "epsilons" (one per member, in
    member order), "arms" (member of each adaptation meta-episode), "scores" (their eq. 14 scores), "chosen"}``.
    """
    s = shiftbench.suite(suite)
    s.split(split)  # refuses a split the suite does not have
    commit, dirty = code_commit()
    scores = np.asarray(scores, dtype=np.float64)
    record = {
        "schema_version": SCHEMA_VERSION,
        "suite": s.versioned_name,
        "suite_fingerprint": s.fingerprint,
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
        "selection": selection,
        "run": run,
        "code_version": shiftbench.__version__,
        "code_commit": commit,
        "code_dirty": dirty,
        "packages": packages(),
        "machine": machine(),
        "created": dt.datetime.now(dt.timezone.utc).isoformat(),
        "extra": extra or {},
    }
    return validate_record(record)


_STR, _INT, _NUM, _BOOL = "a string", "an integer", "a number", "a boolean"
_HEX = "0123456789abcdef"

#: Schema 6: field -> what it must be. ``None`` allowed where the description says "or null".
FIELDS: dict[str, str] = {
    "schema_version": _INT,
    "suite": "a string, the suite's versioned name (NAME-vN; NAME before schema 5, meaning version 0)",
    "suite_fingerprint": "16 hexadecimal digits, the fingerprint of the suite version it was measured on",
    "split": _STR,
    "method": _STR,
    "seed": _INT,
    "budget": _STR,
    "scores": "a list of finite numbers",
    "successes": "a list of booleans",
    "inner_returns": "a list of lists of finite numbers",
    "summary": "an object with score_mean and success_rate",
    "adaptation": "an object with iterations, meta_episodes_per_iteration and curve, or null",
    "selection": "an object with selector, epsilons, arms, scores and chosen, or null",
    "run": "a string or null",
    "code_version": _STR,
    "code_commit": "a 40-digit hexadecimal git commit, or null",
    "code_dirty": "a boolean or null",
    "packages": "an object of strings",
    "machine": "an object of strings (shiftbench.provenance.machine), or null",
    "created": "an ISO-8601 time string",
    "extra": "an object",
}
#: The fields of each readable schema version.
_ADDED_IN_3 = ("code_commit", "code_dirty")
_ADDED_IN_4 = ("suite_fingerprint",)
_ADDED_IN_6 = ("machine",)
_FIELDS_OF = {
    1: [f for f in FIELDS if f != "selection" and f not in _ADDED_IN_3 + _ADDED_IN_4 + _ADDED_IN_6],
    2: [f for f in FIELDS if f not in _ADDED_IN_3 + _ADDED_IN_4 + _ADDED_IN_6],
    3: [f for f in FIELDS if f not in _ADDED_IN_4 + _ADDED_IN_6],
    4: [f for f in FIELDS if f not in _ADDED_IN_6],
    5: [f for f in FIELDS if f not in _ADDED_IN_6],
    6: list(FIELDS),
}


def _is(value: Any, kind: str) -> bool:
    if kind == _STR:
        return isinstance(value, str)
    if kind == _INT:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == _NUM:
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    return isinstance(value, bool)


def _numbers(value: Any) -> bool:
    return isinstance(value, list) and all(_is(v, _NUM) for v in value)


def validate_record(record: Any, where: str = "record") -> dict[str, Any]:
    """``record`` if it is a valid record, else a :class:`RecordError` naming the field.

    Checks the fields (none missing, none extra), their types, the schema version, that the suite and split
    exist, that the per-meta-episode arrays agree in length (and ``inner_returns`` has the suite's ``k``
    columns), that the stored summary equals the one recomputed from the raw scores, and that a selection's
    arms and chosen member exist. A schema-1 record comes back upgraded to the current schema (a new dict).
    """

    def fail(field: str, message: str) -> RecordError:
        return RecordError(f"{where}: field {field!r} {message}")

    if not isinstance(record, dict):
        raise RecordError(f"{where}: a record must be a JSON object, got {type(record).__name__}")
    version = record.get("schema_version")
    if not _is(version, _INT) or version not in READABLE_VERSIONS:
        known = ", ".join(map(str, READABLE_VERSIONS))
        raise fail("schema_version", f"must be one of {known} (the versions this reader knows), got {version!r}")
    _check_fields(record, version, fail)
    suite = _check_suite(record, version, fail)
    bounds = _check_scores(record, suite, fail)
    _check_summary(record, fail)
    _check_adaptation(record["adaptation"], bounds, fail)
    upgraded = {"selection": None} if version == 1 else {}
    if version < 3:
        upgraded.update(dict.fromkeys(_ADDED_IN_3))
    if version < 4:  # measured before suites had versions: on version 0
        upgraded["suite_fingerprint"] = PINNED_FINGERPRINTS[suite.env_id]
    if version < 5:
        upgraded["suite"] = suite.versioned_name
    if version < 6:
        upgraded["machine"] = None
    selection = record.get("selection")
    if isinstance(selection, dict) and selection.get("selector") == "thompson":
        upgraded["selection"] = {**selection, "selector": "adapt"}  # the rule's name before it took the method's
    if upgraded:
        record = {**record, "schema_version": SCHEMA_VERSION, **upgraded}
    if record["selection"] is not None:
        _validate_selection(record["selection"], fail, bounds)
    return record


def _check_fields(record: dict[str, Any], version: int, fail) -> None:
    """Every field of schema ``version`` present, no other, and the plain ones of their types."""
    fields = _FIELDS_OF[version]
    missing = [f for f in fields if f not in record]
    if missing:
        raise fail(missing[0], "is missing" + (f" (also missing: {', '.join(missing[1:])})" if missing[1:] else ""))
    extra = [f for f in record if f not in fields]
    if extra:
        raise fail(extra[0], f"is not a field of schema {version} (allowed: {', '.join(fields)})")
    for field in ("suite", "split", "method", "budget", "code_version", "created"):
        if not _is(record[field], _STR):
            raise fail(field, f"must be {FIELDS[field]}, got {record[field]!r}")
    if not _is(record["seed"], _INT):
        raise fail("seed", f"must be an integer, got {record['seed']!r}")
    if record["run"] is not None and not _is(record["run"], _STR):
        raise fail("run", f"must be {FIELDS['run']}, got {record['run']!r}")
    for field in ("packages", "extra"):
        if not isinstance(record[field], dict):
            raise fail(field, f"must be {FIELDS[field]}")
    if version >= 6 and record["machine"] is not None:
        found = record["machine"]
        if not (isinstance(found, dict) and all(_is(k, _STR) and _is(v, _STR) for k, v in found.items())):
            raise fail("machine", f"must be {FIELDS['machine']}, got {found!r}")
    if version >= 4:
        value = record["suite_fingerprint"]
        if not (_is(value, _STR) and len(value) == 16 and set(value) <= set(_HEX)):
            raise fail("suite_fingerprint", f"must be {FIELDS['suite_fingerprint']}, got {value!r}")
    if version >= 3:
        commit = record["code_commit"]
        if commit is not None and not (_is(commit, _STR) and len(commit) == 40 and set(commit) <= set(_HEX)):
            raise fail("code_commit", f"must be {FIELDS['code_commit']}, got {commit!r}")
        if record["code_dirty"] is not None and not _is(record["code_dirty"], _BOOL):
            raise fail("code_dirty", f"must be {FIELDS['code_dirty']}, got {record['code_dirty']!r}")
    try:
        dt.datetime.fromisoformat(record["created"])
    except ValueError:
        raise fail("created", f"must be {FIELDS['created']}, got {record['created']!r}") from None


def _check_suite(record: dict[str, Any], version: int, fail):
    """The record's suite version (schema 5 names it, ``NAME-vN``; earlier schemas name the suite, whose version 0
    they were measured on), with its split and a method name a file can carry."""
    try:
        suite = stored_suite(record["suite"])
    except ValueError as e:
        raise fail("suite", str(e)) from None
    expected = suite.versioned_name if version >= 5 else suite.name
    if record["suite"] != expected:
        what = "suite version's name" if version >= 5 else "suite's name (before schema 5, without a version)"
        raise fail("suite", f"must be the {what} {expected!r}, got {record['suite']!r}")
    if record["split"] not in suite.split_names:
        raise fail(
            "split",
            f"must be a split of {suite.versioned_name} ({', '.join(suite.split_names)}), got {record['split']!r}",
        )
    try:
        record_name(suite.versioned_name, record["split"], record["method"], record["seed"])
    except RecordError as e:
        raise fail("method", str(e)) from None
    return suite


def _check_scores(record: dict[str, Any], suite, fail) -> tuple[float, float]:
    """One score, success and row of ``k`` inner returns per held-out task, all within the suite's score bounds
    (returned)."""
    scores, successes, inner = record["scores"], record["successes"], record["inner_returns"]
    if not _numbers(scores) or not scores:
        raise fail("scores", f"must be {FIELDS['scores']}, and not empty")
    if not isinstance(successes, list) or not all(_is(v, _BOOL) for v in successes):
        raise fail("successes", f"must be {FIELDS['successes']}")
    if not isinstance(inner, list) or not all(_numbers(row) for row in inner):
        raise fail("inner_returns", f"must be {FIELDS['inner_returns']}")
    if not len(scores) == len(successes) == len(inner):
        raise fail(
            "successes",
            f"and inner_returns must have one entry per score ({len(scores)}), got {len(successes)} and {len(inner)}",
        )
    n_heldout = len(suite.heldout_tasks(record["split"]))
    if len(scores) != n_heldout:
        raise fail(
            "scores", f"must hold one score per held-out task of {record['split']} ({n_heldout}), got {len(scores)}"
        )
    k = suite.family.k
    if any(len(row) != k for row in inner):
        raise fail("inner_returns", f"rows must have k = {k} inner-episode returns ({suite.versioned_name})")
    low, high = score_bounds(suite.versioned_name)
    for field, values in (("scores", scores), ("inner_returns", [v for row in inner for v in row])):
        outside = [v for v in values if not low <= v <= high]
        if outside:
            raise fail(
                field,
                f"must lie in [{low:g}, {high:g}] on {suite.versioned_name} (H x the step reward's bounds), got "
                f"{outside[0]!r}",
            )
    return low, high


def _check_summary(record: dict[str, Any], fail) -> None:
    """The stored summary equals the one recomputed from the raw scores."""
    summary = record["summary"]
    expected = {"score_mean": float(np.mean(record["scores"])), "success_rate": float(np.mean(record["successes"]))}
    if not isinstance(summary, dict) or set(summary) != set(expected):
        raise fail("summary", f"must be {FIELDS['summary']}")
    for key, value in expected.items():
        if not _is(summary[key], _NUM) or not math.isclose(summary[key], value, rel_tol=1e-9, abs_tol=1e-9):
            raise fail("summary", f"{key} = {summary[key]!r} disagrees with the raw scores ({value!r})")


def _check_adaptation(adaptation: Any, bounds: tuple[float, float], fail) -> None:
    """None, or the counts (integers >= 1) and one curve point per iteration within ``bounds``."""
    if adaptation is None:
        return
    low, high = bounds
    keys = {"iterations", "meta_episodes_per_iteration", "curve"}
    if not isinstance(adaptation, dict) or set(adaptation) != keys:
        raise fail("adaptation", f"must be {FIELDS['adaptation']}")
    counts = adaptation["iterations"], adaptation["meta_episodes_per_iteration"]
    if not all(_is(n, _INT) and n >= 1 for n in counts):
        raise fail("adaptation", f"iterations and meta_episodes_per_iteration must be integers >= 1, got {counts}")
    curve = adaptation["curve"]
    if not _numbers(curve) or len(curve) != adaptation["iterations"] or not all(low <= v <= high for v in curve):
        raise fail("adaptation", f"curve must hold one number in [{low:g}, {high:g}] per iteration")


def _validate_selection(selection: Any, fail, bounds: tuple[float, float]) -> None:
    keys = {"selector", "epsilons", "arms", "scores", "chosen"}
    if not isinstance(selection, dict) or set(selection) != keys:
        raise fail("selection", f"must be {FIELDS['selection']}")
    if not _is(selection["selector"], _STR):
        raise fail("selection", "selector must be a string")
    epsilons, arms = selection["epsilons"], selection["arms"]
    if not _numbers(epsilons) or not epsilons or any(e < 0 for e in epsilons):
        raise fail("selection", "epsilons must be a non-empty list of finite numbers >= 0, one per member")
    members = range(len(epsilons))
    if not isinstance(arms, list) or not all(_is(a, _INT) and a in members for a in arms):
        raise fail("selection", f"arms must be a list of member indices in 0..{len(epsilons) - 1}")
    low, high = bounds
    pulled = selection["scores"]
    if not _numbers(pulled) or len(pulled) != len(arms) or not all(low <= v <= high for v in pulled):
        raise fail("selection", f"scores must hold one number in [{low:g}, {high:g}] per arm pulled ({len(arms)})")
    if not _is(selection["chosen"], _INT) or selection["chosen"] not in members:
        raise fail("selection", f"chosen must be a member index in 0..{len(epsilons) - 1}")


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """A validated record read back (JSON only: nothing in it is ever executed or unpickled)."""
    path = pathlib.Path(path)
    try:
        record = read_json(path, kind=object)  # any JSON value: validate_record names what is wrong with it
    except FileFormatError as e:
        raise RecordError(f"{path.name}: {e.reason}") from None
    return validate_record(record, where=path.name)
