"""Compare the result records of two directories field by field, ignoring provenance: are the results the same?

    python benchmarks/compare_records.py DIR_A DIR_B

Each ``DIR`` is a results directory or a ``shiftbench reproduce`` output (its ``results/`` is read). Records are
read as the leaderboard reads them (an older schema's upgraded to the current one) and matched by file name; every
field is compared exactly (floats bit for bit, NaN equal to NaN): the scores, successes, inner returns, summary,
adaptation curve, selection and ``extra``, except the provenance of :data:`PROVENANCE` (and :data:`EXTRA_PROVENANCE`
inside ``extra``), which differs between any two runs. Prints every difference and exits 1 if there is one (a record
in one directory only counts), 0 otherwise.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
from typing import Any

from leaderboard.records import read_record

#: Record fields that say where and when a record was made, not what the method scored.
PROVENANCE = frozenset(
    {"schema_version", "run", "code_version", "code_commit", "code_dirty", "packages", "machine", "created"}
)
#: Fields of ``extra`` that are provenance too: the path of the family's RL2 run, the code version.
EXTRA_PROVENANCE = frozenset({"rl2_run", "code_version"})


def records(directory: pathlib.Path) -> dict[str, dict[str, Any]]:
    """The records of ``directory`` (or of its ``results/``) by file name, read as the leaderboard reads them: an
    older schema's record upgraded to the current one, so that two code versions' records compare field by field."""
    results = directory / "results" if (directory / "results").is_dir() else directory
    return {path.name: read_record(path) for path in sorted(results.glob("*.json"))}


def differences(a: Any, b: Any, where: str) -> list[str]:
    """Where ``a`` and ``b`` differ (JSON values), each as ``"<path>: <a> != <b>"``; empty when they are equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        found = [f"{where}.{k}: only in {'A' if k in a else 'B'}" for k in sorted(set(a) ^ set(b))]
        for key in sorted(set(a) & set(b)):
            found += differences(a[key], b[key], f"{where}.{key}")
        return found
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{where}[{i}]")]
    both_nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    if both_nan or (type(a) is type(b) and a == b):
        return []
    return [f"{where}: {a!r} != {b!r}"]


def compare(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The differences of two records outside their provenance."""

    def result(record: dict[str, Any]) -> dict[str, Any]:
        kept = {k: v for k, v in record.items() if k not in PROVENANCE}
        if isinstance(kept.get("extra"), dict):
            kept["extra"] = {k: v for k, v in kept["extra"].items() if k not in EXTRA_PROVENANCE}
        return kept

    return differences(result(a), result(b), "record")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir_a", type=pathlib.Path)
    parser.add_argument("dir_b", type=pathlib.Path)
    args = parser.parse_args(argv)
    a, b = records(args.dir_a), records(args.dir_b)
    if not a and not b:
        print(f"no records in {args.dir_a} or {args.dir_b}", file=sys.stderr)
        return 2
    found = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name}: only in {args.dir_a if name in a else args.dir_b}")
            found += 1
            continue
        for line in compare(a[name], b[name]):
            print(f"{name}: {line}")
            found += 1
    common = len(set(a) & set(b))
    print(f"{common} records in both, {len(set(a) ^ set(b))} in one only, {found} differences")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
