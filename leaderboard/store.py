"""A results directory (a store): records written into it atomically and read back validated, the key that
identifies a record in it, and the checks a set of records must pass before they aggregate.

One JSON file per record (:func:`leaderboard.records.record_name`); nothing in a store is executed or unpickled.
"""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Iterable
from typing import Any

from leaderboard.records import RecordError, read_record, record_name
from shiftbench.io import atomic_write
from shiftbench.suites import stored_path

__all__ = ["check_fingerprints", "read_store", "record_key", "record_path", "validate_files", "write_record"]


def record_path(results_dir: str | os.PathLike, suite: str, split: str, method: str, seed: int) -> pathlib.Path:
    """Where the record of ``(suite, split, method, seed)`` lives in ``results_dir``: the file named after the
    suite version (:func:`record_name` of its versioned name), or, for a version 0 suite, the file such a record
    had before suites had versions (``PointNav-OOS__...``) when that is the one there."""
    return stored_path(results_dir, suite, lambda name: record_name(name, split, method, seed))


def write_record(record: dict[str, Any], results_dir: str | os.PathLike, force: bool = False) -> pathlib.Path:
    """Write ``record`` into ``results_dir`` atomically; an existing record is replaced only when ``force``."""
    results_dir = pathlib.Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    path = record_path(results_dir, *record_key(record))
    try:
        atomic_write(path, lambda f: f.write(json.dumps(record, indent=1).encode()), overwrite=force)
    except FileExistsError:
        raise RecordError(
            f"record {path.name} already exists in {results_dir}; pass --force {path.name} to replace it"
        ) from None
    return path


def check_fingerprints(records: Iterable[dict[str, Any]]) -> None:
    """Refuse records of one suite measured on different definitions of it (different ``suite_fingerprint``s):
    a :class:`RecordError` naming the suite, both fingerprints and a record of each."""
    seen: dict[str, tuple[str, str]] = {}
    for r in records:
        fingerprint, which = r["suite_fingerprint"], f"{r['method']} seed {r['seed']} on {r['split']}"
        first = seen.setdefault(r["suite"], (fingerprint, which))
        if first[0] != fingerprint:
            raise RecordError(
                f"records of {r['suite']} were measured on two definitions of it: fingerprint {first[0]} "
                f"({first[1]}) and {fingerprint} ({which}); aggregate one of them"
            )


def record_key(record: dict[str, Any]) -> tuple[str, str, str, int]:
    """What identifies a record in a store: ``(suite, split, method, seed)``."""
    return record["suite"], record["split"], record["method"], record["seed"]


def read_store(store: str | os.PathLike, refused: list[str] | None = None) -> list[dict[str, Any]]:
    """Every record of a results directory (``*.json``), validated.

    Args:
        refused: where to put one line per invalid file (which is then left out); without it the first invalid
            file stops the read, named.
    """
    store = pathlib.Path(store)
    if not store.is_dir():
        raise RecordError(f"results directory {store} does not exist or is not a directory")
    records = []
    for path in sorted(store.glob("*.json")):
        try:
            records.append(read_record(path))
        except RecordError as e:
            if refused is None:
                raise
            refused.append(f"{store / path.name}: {str(e).removeprefix(path.name + ': ')}")
    return records


def validate_files(paths: list[str | os.PathLike], store: str | os.PathLike | None = None) -> list[str]:
    """Problems of the record files ``paths`` (empty when all are valid), one line each.

    With ``store``, a record whose (suite, split, method, seed) is already in the store is refused as a duplicate,
    whatever its file is called.
    """
    problems, seen = [], set()
    existing = {} if store is None else {record_key(r): name for r, name in _named(read_store(store))}
    for path in map(pathlib.Path, paths):
        try:
            record = read_record(path)
        except RecordError as e:
            problems.append(str(e))
            continue
        key = record_key(record)
        what = f"({key[0]}, {key[1]}, {key[2]}, seed {key[3]})"
        if key in existing:
            problems.append(f"{path.name}: a record of {what} is already in the store ({existing[key]})")
        elif key in seen:
            problems.append(f"{path.name}: a record of {what} appears twice in these files")
        seen.add(key)
    return problems


def _named(records: list[dict[str, Any]]):
    return [(r, record_name(*record_key(r))) for r in records]
